"""Batched stepping: many independent controllers stepped by one call.

>>> import numpy as np, nmpc_vpc as nv
>>> sc = nv.scenarios.paper_figure8()
>>> batch = nv.ControllerBatch.replicate(4, sc.model, sc.reference, **sc.controller,
...                                      solver="vpcdnn")
>>> U, info = batch.step(np.tile(sc.x0, (4, 1)), 0.0)
>>> U.shape, bool(info.success.all())
((4, 2), True)

A fleet of robots, Monte Carlo runs, a sweep of parameters or initial states: the
controllers of a batch share nothing but the compiled code. Each is an ordinary
:class:`~nmpc_vpc.NMPC` with its own memory, build buffers and solver workspace, and a
batch step gives each the step it would take alone (the same numbers, bit for bit, and
the same failure policy). What the batch changes is how the steps run: every controller
whose step is its compiled kernel alone (:attr:`NMPC.kernel_step`) runs in one call of
:func:`nmpc_vpc.step.batched.batch_kernel`, spread over the machine's cores, with no
Python between them; the others (a first step, a plan to remake, a controller without a
compiled step, a QP that no longer fits its solver's workspace) take their step through
:meth:`NMPC.step` as usual. docs/nmpc.md, "Batched stepping", says more.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from time import perf_counter
from typing import Any

import numpy as np

from .checks import is_integer
from .controller import NMPC
from .errors import BatchStepError, ModelError
from .step import CompiledStep, StepInfo
from .step.batched import STEP_NOT_READY, load_batch_kernel, max_threads, run_batch
from .step.compiled import STEP_RESTRUCTURED, STEP_SOLVED
from .step.info import RecordStepInfo

#: Controllers per thread, at least, when the batch chooses its threads.
PER_THREAD = 64


@dataclass(eq=False)
class BatchStepInfo:
    """What one batch step did (``B`` controllers).

    Attributes
    ----------
    t : (B,) array
        Each controller's time.
    success : (B,) bool array
        Whether each controller's QP was solved (our residual check, as
        :attr:`StepInfo.result`); False means its failure policy chose the input.
    batched : (B,) bool array
        Whether the controller's step ran in the batch kernel (else through
        :meth:`NMPC.step`: a first step, a remade plan, no compiled step).
    step_time : (B,) array
        Seconds of each controller's own step (its kernel's time on its thread, or its
        :meth:`NMPC.step`).
    wall_time : float
        Seconds of the whole batch call.
    threads : int
        Threads the kernels ran on.
    """

    t: np.ndarray
    success: np.ndarray
    batched: np.ndarray
    step_time: np.ndarray
    wall_time: float
    threads: int
    _steps: list[CompiledStep | None] = field(repr=False)
    _records: np.ndarray = field(repr=False)
    _inputs: np.ndarray = field(repr=False)
    _infos: dict[int, StepInfo] = field(repr=False)

    def __len__(self) -> int:
        return self.t.shape[0]

    def __getitem__(self, b: int) -> StepInfo:
        """Controller ``b``'s :class:`~nmpc_vpc.StepInfo` (read from its record on first
        access, as after a step alone)."""
        if not -len(self) <= b < len(self):
            raise IndexError(f"controller {b} of a batch of {len(self)}")
        b %= len(self)
        info = self._infos.get(b)
        if info is None:  # a solved batched step: its report is its record
            cs = self._steps[b]
            if cs is None:
                raise LookupError(f"controller {b} has no report: its step raised "
                                  "(BatchStepError.failed)")
            info = RecordStepInfo(float(self.t[b]), self._inputs[b], None,
                                  float(self.step_time[b]), cs, self._records[b])
            self._infos[b] = info
        return info

    def __iter__(self) -> Iterator[StepInfo]:
        return (self[b] for b in range(len(self)))

    @property
    def throughput(self) -> float:
        """Control steps per second of this call: ``B / wall_time``."""
        return len(self) / self.wall_time if self.wall_time > 0 else float("inf")


class ControllerBatch:
    """``B`` independent controllers stepped by one call (see the module docstring).

    Parameters
    ----------
    controllers : sequence of NMPC
        The controllers, all of the same state and input sizes (they may differ in
        anything else: problem, parameters, solver, horizon). Each keeps being an
        ordinary controller (its :attr:`NMPC.fallbacks`, :attr:`NMPC.last_qp`, ...).
    threads : int, optional
        Threads for the kernels. Default: one per :data:`PER_THREAD` controllers, at
        most numba's (the number of cores): waking a thread costs more than a few
        controllers' steps, and much more on a loaded machine.

    Notes
    -----
    A batch step has a fixed cost of about 20-30 us (checks, the record array, the
    kernel's launch): batching pays from about 16 controllers.

    Raises
    ------
    ModelError
        No controllers, one given twice, or sizes that differ (naming the first
        controller that differs).
    """

    def __init__(self, controllers: Sequence[NMPC], threads: int | None = None) -> None:
        self._controllers = tuple(controllers)
        if not self._controllers:
            raise ModelError("ControllerBatch needs at least one controller.")
        first = self._controllers[0]
        seen: set[int] = set()
        for b, c in enumerate(self._controllers):
            if not isinstance(c, NMPC):
                raise ModelError(f"controllers[{b}] is a {type(c).__name__}, not an NMPC.")
            if id(c) in seen:
                raise ModelError(f"controllers[{b}] is given twice: a controller has one "
                                 "state; make a controller per member of the batch.")
            seen.add(id(c))
            if (c.model.nx, c.model.nu) != (first.model.nx, first.model.nu):
                raise ModelError(
                    f"controllers[{b}] has nx = {c.model.nx}, nu = {c.model.nu}, and "
                    f"controllers[0] nx = {first.model.nx}, nu = {first.model.nu}: a batch "
                    "steps controllers of one state and input size.")
        self.nx, self.nu = first.model.nx, first.model.nu
        B = len(self._controllers)
        self.threads = threads if threads is not None else min(max_threads(),
                                                                 max(1, B // PER_THREAD))
        # Per controller, the compiled step the batch kernel runs (None: none yet) and
        # its context's address (0); a controller's kernel runs only while the memory
        # says that step is its current one (nmpc_vpc.step.compiled.ready).
        self._steps: list[CompiledStep | None] = [None] * B
        self._ctxs = np.zeros(B, dtype=np.int64)
        self._regions = np.zeros((B, 2), dtype=np.int64)  # each step's, flat (batched.py)
        self._rec_len = self.nu
        self._any_compiled = False
        for b in range(B):
            self._refresh(b)
        if any(c.compiled_step for c in self._controllers):
            load_batch_kernel()  # compile (or load) now, not in a step

    @classmethod
    def replicate(cls, size: int, *args: Any, threads: int | None = None,
                  **options: Any) -> ControllerBatch:
        """``size`` controllers ``NMPC(*args, **options)`` (they share the build
        function, compiled once; each has buffers of its own)."""
        if not is_integer(size) or size < 1:
            raise ModelError(f"size = {size!r}: give the number of controllers, a positive "
                             "integer.")
        return cls([NMPC(*args, **options) for _ in range(int(size))], threads=threads)

    @property
    def controllers(self) -> tuple[NMPC, ...]:
        """The controllers, in order (fixed: make another batch for other members)."""
        return self._controllers

    @property
    def threads(self) -> int:
        """Threads the kernels run on (settable: a positive integer, at most numba's)."""
        return self._threads

    @threads.setter
    def threads(self, value: int) -> None:
        self._threads = _threads(value)

    def __len__(self) -> int:
        return len(self._controllers)

    def __getitem__(self, b: int) -> NMPC:
        """Controller ``b``."""
        return self._controllers[b]

    def __iter__(self) -> Iterator[NMPC]:
        return iter(self._controllers)

    def reset(self, u0: Any = None) -> None:
        """:meth:`NMPC.reset` every controller (``u0``: one input for all, or one row
        per controller)."""
        if u0 is None:
            for c in self._controllers:
                c.reset()
            return
        try:
            rows = np.broadcast_to(np.asarray(u0, dtype=float), (len(self), self.nu))
        except (TypeError, ValueError) as exc:
            raise ModelError(f"u0 = {u0!r}: give {self.nu} inputs, or a ({len(self)}, "
                             f"{self.nu}) array (one row per controller).") from exc
        bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))
        if bad.size:  # checked before any controller is reset
            raise ModelError(f"u0[{bad[0]}] = {rows[bad[0]]!r}: inputs must be finite.")
        for b, c in enumerate(self._controllers):
            c.reset(rows[b].copy())

    def step(self, X: Any, t: Any) -> tuple[np.ndarray, BatchStepInfo]:
        """One step of every controller.

        Parameters
        ----------
        X : (B, nx) array_like
            Each controller's measured state.
        t : float or (B,) array_like
            The time of the step, one for all or one per controller.

        Returns
        -------
        U : (B, nu) ndarray
            Each controller's input, what its :meth:`NMPC.step` would return (finite and
            within its limits: its failure policy's input when its QP is not solved).
        info : BatchStepInfo
            Per controller: success, whether it ran batched, its step time; ``info[b]``
            is its :class:`~nmpc_vpc.StepInfo`.

        Raises
        ------
        ModelError
            ``X`` not ``(B, nx)`` finite real numbers (naming the first bad row), or
            ``t`` not finite.
        BatchStepError
            Some controllers' steps raised (a reference or parameter callable, say): the
            others took their step, and the error carries their inputs and the info. A
            batch step is atomic per controller, not for the batch.
        """
        start = perf_counter()
        X = self._states(X)
        T = self._times(t)
        records = np.zeros((len(self), self._rec_len))
        if self._any_compiled:
            codes, step_time = run_batch(self._ctxs, self._regions, X, T, records,
                                         self.threads)
        else:
            codes, step_time = np.full(len(self), STEP_NOT_READY), np.zeros(len(self))
        steps = list(self._steps)  # the steps that wrote the records
        solved = codes == STEP_SOLVED
        U = records[:, :self.nu].copy()  # a record starts with its input
        success = solved.copy()
        infos: dict[int, StepInfo] = {}
        failed: dict[int, Exception] = {}
        for b in np.flatnonzero(~solved).tolist():  # each as its own step would
            c, t0 = self._controllers[b], perf_counter()
            try:
                if codes[b] == STEP_NOT_READY:  # the whole step, Python's work first
                    U[b], info = c.step(X[b].copy(), float(T[b]))
                    step_time[b] = info.total_time
                else:
                    U[b], info = c.finish_kernel_step(steps[b], int(codes[b]),
                                                      X[b].copy(), float(T[b]),
                                                      t0 - step_time[b], records[b])
                    step_time[b] += perf_counter() - t0
            except Exception as exc:  # the others still take their step
                failed[b] = exc
                U[b] = np.nan
                steps[b] = None  # no report
                continue
            finally:
                self._refresh(b)
            infos[b] = info
            success[b] = info.result is not None and info.result.success
        # A kernel that found its QP restructured handed the step to Python.
        batched = (codes != STEP_NOT_READY) & (codes != STEP_RESTRUCTURED)
        out = BatchStepInfo(T, success, batched, step_time, perf_counter() - start,
                            self.threads, steps, records, U, infos)
        if failed:
            b, exc = next(iter(failed.items()))
            raise BatchStepError(
                f"{len(failed)} of {len(self)} controllers raised in this batch step "
                f"(controllers {sorted(failed)}); the others took their step. "
                f"controllers[{b}]: {type(exc).__name__}: {exc}", failed, U, out) from exc
        return U, out

    def _refresh(self, b: int) -> None:
        """Take controller ``b``'s current compiled step into the batch (after a step
        through Python, which may have set one up or dropped it)."""
        cs = self._controllers[b].kernel_step
        if cs is None or cs is self._steps[b]:
            return
        self._steps[b] = cs  # keeps its context alive while the batch points at it
        self._ctxs[b] = cs.ctx.ctypes.data
        flat = cs.regions.ravel()
        if flat.size > self._regions.shape[1]:  # room for a pair of zeros after the row
            wider = np.zeros((len(self), flat.size + 2), dtype=np.int64)
            wider[:, :self._regions.shape[1]] = self._regions
            self._regions = wider
        self._regions[b] = 0
        self._regions[b, :flat.size] = flat
        self._rec_len = max(self._rec_len, cs.record_length)
        self._any_compiled = True

    def _states(self, X: Any) -> np.ndarray:
        B, nx = len(self), self.nx
        if (type(X) is np.ndarray and X.dtype == np.float64 and X.shape == (B, nx)
                and X.flags.c_contiguous and X.flags.writeable and np.isfinite(X).all()):
            return X  # what a loop passes: read as it is (no step writes it)
        if np.iscomplexobj(X):
            raise ModelError("X is complex: each row is a state of real numbers.")
        try:
            arr = np.array(X, dtype=float, order="C")
        except (TypeError, ValueError) as exc:
            raise ModelError(f"X: give a ({B}, {nx}) array of states.") from exc
        if arr.shape != (B, nx):
            raise ModelError(f"X has shape {arr.shape}; a batch of {B} controllers with "
                             f"{nx} states takes ({B}, {nx}).")
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if bad.size:
            raise ModelError(f"X[{bad[0]}] = {arr[bad[0]]!r}: every state must be finite "
                             f"({bad.size} row(s) are not).")
        return arr

    def _times(self, t: Any) -> np.ndarray:
        if type(t) is float and math.isfinite(t):
            return np.full(len(self), t)
        given = np.asarray(t)
        if given.dtype.kind not in "iuf":  # as NMPC.step: not a string, a bool, complex
            raise ModelError(f"t = {t!r}: give a time in seconds (a real number), or one "
                             f"per controller ({len(self)}).")
        try:
            T = np.broadcast_to(given.astype(float), (len(self),)).copy()
        except (TypeError, ValueError) as exc:
            raise ModelError(f"t = {t!r}: give one time, or one per controller "
                             f"({len(self)}).") from exc
        if not np.isfinite(T).all():
            raise ModelError(f"t[{np.flatnonzero(~np.isfinite(T))[0]}] is not finite.")
        return T


def _threads(threads: int) -> int:
    available = max_threads()
    if not is_integer(threads) or threads < 1:
        raise ModelError(f"threads = {threads!r}: give a positive integer (at most "
                         f"{available} here).")
    if threads > available:
        raise ModelError(f"threads = {threads}: numba has {available} here "
                         "(NUMBA_NUM_THREADS sets it).")
    return int(threads)


__all__ = ["PER_THREAD", "BatchStepInfo", "ControllerBatch"]
