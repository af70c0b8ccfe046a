"""The stage parameters of a controller: their values, and who writes them when.

What they are is docs/formulation.md §11.2.

Every stage ``k = 0..N`` of a step's QP has a parameter vector (the problem's
parameters, its references), made of the blocks a formulation declares
(:class:`~nmpc_vpc.formulations.base.StageParameterBlock`). A block's values come from

- a CasADi function of time, compiled into the build function: nothing to do per step;
- a Python callable of time, evaluated here before each step at ``t + k dt``;
- its values, the defaults until the user sets others (:meth:`StageParameters.set`),
  written once into the build function's input and kept there.

The matrix this class writes is a view of the build function's parameter input (the
condensed QP) or of the structured step's, so a step pays only for the callables it has.
"""

from __future__ import annotations

import numpy as np

from ..errors import ModelError
from ..formulations.base import Formulation, StageParameterBlock


class StageParameters:
    """The stage parameters of one controller (see the module docstring).

    Parameters
    ----------
    formulation : Formulation
        The controller's transcribed problem (its blocks).
    buffer : ndarray
        Where the values live, flat (``(N + 1) n_params``): the condensed build
        function's parameter input (written in place, no copy per step), or an array of
        the structured step's.

    Attributes
    ----------
    names : tuple of str
        The blocks, in the order of the stage vector.
    dynamic : bool
        Whether some block is a Python callable (evaluated before every step).
    """

    def __init__(self, formulation: Formulation, buffer: np.ndarray) -> None:
        f = self.formulation = formulation
        self.N, self.dt = f.N, f.dt
        n = f.n_params
        self.values = buffer.reshape(self.N + 1, n)
        self.blocks: dict[str, tuple[StageParameterBlock, slice]] = {}
        o = 0
        for b in f.blocks:
            self.blocks[b.name] = (b, slice(o, o + b.size))
            o += b.size
        self.names = tuple(self.blocks)
        self._callables = [(b, cols) for b, cols in self.blocks.values()
                           if b.callable is not None]
        self.dynamic = bool(self._callables)
        self._offsets = np.arange(self.N + 1) * self.dt
        self.restore_defaults()

    def restore_defaults(self) -> None:
        """Every block back to its defaults (a callable's are overwritten per step)."""
        for b, cols in self.blocks.values():
            self.values[:, cols] = b.default

    def source(self, name: str) -> str:
        """Where block ``name`` comes from: ``"compiled"``, ``"callable"`` or
        ``"values"``."""
        b = self._block(name)[0]
        if b.function is not None:
            return "compiled"
        return "callable" if b.callable is not None else "values"

    def _block(self, name: str) -> tuple[StageParameterBlock, slice]:
        if name not in self.blocks:
            raise ModelError(f"no stage parameters named {name!r}; this controller has "
                             f"{', '.join(self.names) or 'none'}.")
        return self.blocks[name]

    def size(self, name: str) -> int:
        """The length of block ``name`` in one stage's vector."""
        return self._block(name)[0].size

    def columns(self, name: str) -> slice:
        """Where block ``name`` sits in one stage's vector."""
        return self._block(name)[1]

    def block(self, matrix: np.ndarray, name: str) -> np.ndarray:
        """Block ``name`` of a ``(N + 1, n_params)`` matrix of stage parameters (a view)."""
        return matrix[:, self._block(name)[1]]

    def set(self, name: str, values: object) -> None:
        """Set block ``name`` for the next steps: ``(size,)`` for every stage, or
        ``(N + 1, size)`` one row per stage ``0..N``; kept until set again."""
        b, cols = self._block(name)
        if b.function is not None or b.callable is not None:
            kind = "a CasADi expression of time" if b.function is not None else "a callable"
            raise ModelError(f"stage parameters {name!r} are given by {kind}; give the "
                             "problem values instead to set them step by step.")
        try:
            arr = np.asarray(values, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{name} = {values!r}: give {b.size} real numbers per stage."
                             ) from exc
        if arr.ndim == 0 and b.size == 1:
            arr = arr.reshape(1)
        if arr.shape == (b.size,):
            arr = np.broadcast_to(arr, (self.N + 1, b.size))
        if arr.shape != (self.N + 1, b.size):
            raise ModelError(f"{name} has shape {np.shape(values)}; give ({b.size},) or "
                             f"({self.N + 1}, {b.size}) (one row per stage 0..N).")
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            k, i = bad[0]
            raise ModelError(f"{name}[{k}, {i}] is {float(arr[k, i])}: stage parameters "
                             "must be finite.")
        self.values[:, cols] = arr

    def refresh(self, t: float) -> None:
        """Evaluate the callables at the stage times ``t + k dt`` (before a step)."""
        times = t + self._offsets
        for b, cols in self._callables:
            if b.vectorized:
                out = b.callable(times)
            else:
                out = [b.callable(tk) for tk in times]
            arr = np.asarray(out, dtype=float).reshape(self.N + 1, -1)
            if arr.shape[1] != b.size or not np.isfinite(arr).all():
                raise ModelError(f"the callable giving {b.name!r} returned "
                                 f"{np.shape(out)} values (or non-finite ones) at t = "
                                 f"{t:g}; it must give {b.size} finite values per stage.")
            self.values[:, cols] = arr

    def at(self, t: float) -> np.ndarray:
        """The full ``(N + 1, n_params)`` stage parameters of a step at ``t``, the
        compiled-in blocks evaluated in Python (for a first step's plan; not per step)."""
        out = self.values.copy()
        times = t + self._offsets
        for b, cols in self.blocks.values():
            if b.function is not None:
                out[:, cols] = np.asarray(b.function.map(self.N + 1)(times.reshape(1, -1))).T
        return out
