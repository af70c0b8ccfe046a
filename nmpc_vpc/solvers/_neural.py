"""Machinery shared by the neural-dynamic back-ends (:mod:`.vpcdnn`, :mod:`.grnn`).

- :class:`NeuralTrace`: the per-step record returned with ``record=True``;
- :class:`Option` and the validators behind every back-end's ``native_options``;
- :class:`Packed`: a QP packed for the compiled kernels (one float buffer, one index
  buffer), updated in place between QPs of the same structure;
- :class:`NeuralBackend`: setup / update / solve around a kernel of
  :mod:`._neural_kernels` or its numpy twin in :mod:`._neural_numpy`, with the chunked
  driver that enforces ``time_limit`` and collects traces.

The fast path (no time limit, no trace) is one kernel call per solve: everything
that depends only on the QP is built in ``setup`` / ``update``, which the
:class:`~nmpc_vpc.solvers.Solver` times separately from the solve.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from time import perf_counter
from typing import Any, ClassVar

import numpy as np

from ..checks import is_real
from ..errors import SolverOptionError
from ..qp import QP
from . import _neural_kernels as K
from . import _neural_numpy as NP
from .base import Backend, RawSolution
from .result import Status, WarmStart

_EMPTY = np.zeros(0)
_NO_REC = np.zeros((0, 1))
#: Steps of the first chunk when running in chunks (time limit or trace); chunks then
#: double, up to ``MAX_CHUNK`` (and, under a time limit, to what the remaining time allows).
FIRST_CHUNK = 8
MAX_CHUNK = 4096
#: The paper variants stop when a step moves no state entry by more than
#: ``STALL_FACTOR * tol * max(1, ||p||_inf)``.
STALL_FACTOR = 1e-3
_CONVERGED = "converged: residuals <= tol after %d steps"
_CONVERGED_TEXTS: dict[int, str] = {}


def _converged_text(k: int) -> str:
    text = _CONVERGED_TEXTS[k] = _CONVERGED % k
    return text


# --------------------------------------------------------------------------- trace
@dataclass(frozen=True)
class NeuralTrace:
    """Per-step record of a neural solve (``record=True``), for convergence plots.

    Row ``k`` describes the network after ``k`` Euler steps (row 0: the initial state).
    The last row is always the returned point: when a corrected network stops without
    converging and an earlier state had smaller residuals, that state is returned and
    repeated as the last row (its ``step`` entry says which one it was).

    Attributes
    ----------
    solver : str
        Registry name of the network.
    step : ndarray of int, shape (K,)
        Step index of each row.
    tau : ndarray, shape (K,)
        Network time ``tau_k = k h``.
    state : ndarray, shape (K, nv)
        Network state, laid out as ``blocks``.
    error_norm : ndarray, shape (K,)
        ``||e||_2`` of the network's own error function (§6.1).
    primal, dual, gap, dual_sign : ndarray, shape (K,)
        Our residuals (§4.3) at each state.
    blocks : tuple of (str, int)
        Names and lengths of the consecutive blocks of ``state``, first ``("d", n)``.
    """

    solver: str
    step: np.ndarray
    tau: np.ndarray
    state: np.ndarray
    error_norm: np.ndarray
    primal: np.ndarray
    dual: np.ndarray
    gap: np.ndarray
    dual_sign: np.ndarray
    blocks: tuple[tuple[str, int], ...]

    def __len__(self) -> int:
        return self.tau.shape[0]

    def block(self, name: str) -> np.ndarray:
        """The columns of ``state`` holding block ``name`` (e.g. ``"d"``, ``"y_G"``)."""
        start = 0
        for label, size in self.blocks:
            if label == name:
                return self.state[:, start:start + size]
            start += size
        raise KeyError(f"no block {name!r}; blocks: {[b for b, _ in self.blocks]}")

    @property
    def x(self) -> np.ndarray:
        """The primal part ``d`` of the state, one row per step."""
        return self.block("d")

    @property
    def residual_max(self) -> np.ndarray:
        """The largest of our four residuals per row."""
        return np.maximum.reduce([self.primal, self.dual, self.gap, self.dual_sign])


# --------------------------------------------------------------------------- options
def positive(v: Any) -> bool:
    """A positive finite real."""
    return is_real(v) and math.isfinite(v) and v > 0


def nonnegative(v: Any) -> bool:
    """A nonnegative finite real."""
    return is_real(v) and math.isfinite(v) and v >= 0


def positive_or_inf(v: Any) -> bool:
    """A positive real, ``inf`` allowed."""
    return is_real(v) and not math.isnan(v) and v > 0


def boolean(v: Any) -> bool:
    """True or False."""
    return isinstance(v, (bool, np.bool_))


@dataclass(frozen=True)
class Option:
    """A back-end specific option: default, validity test and documentation."""

    default: Any
    valid: Callable[[Any], bool]
    requirement: str
    doc: str
    choices: tuple[str, ...] = ()

    def check(self, solver: str, name: str, value: Any) -> None:
        """Raise :class:`SolverOptionError` naming the option, value and legal range."""
        ok = value in self.choices if self.choices else self.valid(value)
        if not ok:
            need = ("one of " + ", ".join(repr(c) for c in self.choices) if self.choices
                    else self.requirement)
            raise SolverOptionError(f"{solver} option {name} = {value!r}: it must be {need} "
                                    f"({self.doc}; default {self.default!r}).")


def choice(default: str, choices: tuple[str, ...], doc: str) -> Option:
    """An option taking one of ``choices``."""
    return Option(default, lambda v: v in choices, "", doc, choices)


JIT_OPTION = Option(K.HAVE_NUMBA, boolean, "True or False",
                    "compiled numba kernel (True) or the pure-numpy twin (False)")
RECORD_OPTION = Option(False, boolean, "True or False",
                       "return a NeuralTrace of every step in QPResult.trace")
GAINS = {"exp": K.GAIN_EXP, "power": K.GAIN_POWER, "constant": K.GAIN_CONSTANT}
ACTIVATIONS = {"linear": K.ACT_LINEAR, "power-sigmoid": K.ACT_POWER_SIGMOID}


# --------------------------------------------------------------------------- packing
class Packed:
    """A dense QP packed for the kernels (layouts in :mod:`._neural_kernels.core`).

    ``G`` rows with ``h = +inf`` and infinite bounds are dropped from the network's rows
    (docs/formulation.md §7.1: finite entries only) but stay in ``data``, which is what
    our residual check reads. :meth:`refill` copies a QP of the same structure into the
    same buffer (:func:`._neural_kernels.core.refill`): the in-place update of a stateful
    solver.
    """

    def __init__(self, qp: QP) -> None:
        qp = qp.dense()
        n, m, pe = qp.n, qp.m_ineq, qp.m_eq
        self.n, self.m, self.pe = n, m, pe
        self.has_bounds = qp.lb is not None or qp.ub is not None
        finite = (np.isfinite(qp.h) if qp.h is not None else np.zeros(0, dtype=bool),
                  np.isfinite(qp.ub) if qp.ub is not None else np.zeros(n, dtype=bool),
                  np.isfinite(qp.lb) if qp.lb is not None else np.zeros(n, dtype=bool))
        self.gidx, self.uidx, self.lidx = (np.flatnonzero(v) for v in finite)
        mg = self.gidx.size
        self.all_rows = mg == m
        self.ints = np.concatenate([
            np.array([n, m, pe, mg, self.uidx.size, self.lidx.size]),
            self.gidx, self.uidx, self.lidx]).astype(np.int64)
        shapes = {"P": (n, n), "q": (n,), "G": (m, n), "h": (m,), "A": (pe, n), "b": (pe,),
                  "lb": (n,), "ub": (n,), "GT": (n, mg), "hk": (mg,)}
        size = K.N_PAR + sum(math.prod(s) for s in shapes.values())  # not np.prod: 5 us a call
        self.data = np.zeros(size)
        self.views: dict[str, np.ndarray] = {}
        o = K.N_PAR
        for name, shape in shapes.items():
            k = math.prod(shape)
            self.views[name] = self.data[o:o + k].reshape(shape)
            o += k
        if not self._refill(qp):  # pragma: no cover - the pattern is qp's own
            raise AssertionError("a QP does not fit its own packing")

    def _refill(self, qp: QP) -> bool:
        empty_rows = np.zeros((0, self.n))
        if not K.refill(self.data, self.ints, qp.P, qp.q,
                        empty_rows if qp.G is None else qp.G,
                        _EMPTY if qp.h is None else qp.h,
                        empty_rows if qp.A is None else qp.A,
                        _EMPTY if qp.b is None else qp.b,
                        qp.lower_bounds(), qp.upper_bounds()):
            return False
        self.qp = qp
        return True

    def refill(self, qp: QP) -> bool:
        """Copy a QP of the same structure in place; False if its pattern of finite
        ``h``, ``lb``, ``ub`` (hence the rows of ``Gt``) differs."""
        qp = qp.dense()
        if (qp.n, qp.m_ineq, qp.m_eq) != (self.n, self.m, self.pe) or \
                (qp.lb is not None or qp.ub is not None) != self.has_bounds:
            return False
        return self._refill(qp)

    def blocks(self) -> dict[str, np.ndarray]:
        """``P, q, G, h, A, b, lb, ub`` as views of ``data``."""
        return {k: self.views[k] for k in ("P", "q", "G", "h", "A", "b", "lb", "ub")}

    def numpy_problem(self) -> NP.Problem:
        """The numpy twins' view of the problem."""
        return NP.Problem(self.qp, **self.blocks(), gidx=self.gidx, uidx=self.uidx,
                          lidx=self.lidx)


def _block(v: Any, zero: np.ndarray) -> Any:
    """A warm-start multiplier block, or ``zero`` (its stand-in) if absent or misshapen."""
    if v is None:
        return zero
    shape = v.shape if isinstance(v, np.ndarray) else np.shape(v)
    return v if shape == zero.shape else zero


# --------------------------------------------------------------------------- backend
class NeuralBackend(Backend):
    """Setup, update and the chunked solve driver shared by the four networks.

    Subclasses declare ``OPTIONS``, ``PRESETS``, ``DEFAULT_MAX_ITER``, ``KEEPS_BEST``
    and ``KERNEL`` and implement :meth:`_make_network` (kernel, numpy twin, ``par``) and
    :meth:`_claim`.
    """

    OPTIONS: ClassVar[dict[str, Option]]
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {}
    DEFAULT_MAX_ITER: ClassVar[int]
    #: Return the state with the smallest residual when not converged (corrected
    #: networks); the faithful paper networks return their final state.
    KEEPS_BEST: ClassVar[bool] = True
    #: The name of the compiled kernel the network runs (:func:`.compile_kernels`).
    KERNEL: ClassVar[str]

    @classmethod
    def native_options(cls) -> Mapping[str, str]:
        return {name: opt.doc for name, opt in cls.OPTIONS.items()}

    def validate_native(self, native: dict[str, Any]) -> None:
        name = self.info.name
        for key, value in native.items():
            opt = self.OPTIONS.get(key)
            if opt is None:
                raise SolverOptionError(f"unknown option {key!r} for solver {name!r}; "
                                        f"{name}-specific options: {', '.join(self.OPTIONS)}.")
            opt.check(name, key, value)
        settings = {key: opt.default for key, opt in self.OPTIONS.items()}
        if "preset" in native:
            settings.update(self.PRESETS[native["preset"]])
        settings.update(native)
        if settings.get("jit") and not K.HAVE_NUMBA:
            raise SolverOptionError(f"{name} option jit = True: numba is unavailable here "
                                    "(not installed, or NMPC_VPC_NO_JIT is set); use jit=False.")
        self.settings = settings
        self.max_iter = (self.options.max_iter if self.options.max_iter is not None
                         else self.DEFAULT_MAX_ITER)

    # ------------------------------------------------------------------ workspace
    def setup(self, qp: QP) -> None:
        if self.settings["jit"]:
            K.compile_kernels([self.KERNEL])  # now, never inside a timed solve
        self.pack(qp)

    def pack(self, qp: QP) -> None:
        """Pack ``qp`` and make the network, compiling nothing: :meth:`setup` but for the
        kernel's compilation (the compiled step's stage runs a kernel of its own,
        docs/formulation.md §7.9)."""
        self.packed = Packed(qp)
        self._last_buf: np.ndarray | None = None  # the buf of the previous solve
        self._make_network()

    def update(self, qp: QP) -> bool:
        if not self.packed.refill(qp):
            return False
        if self.settings["jit"]:
            self._refresh()
        else:
            self._make_network()  # the numpy twins hold the QP itself
        return True

    def _make_network(self) -> None:
        """Fill ``self.par`` and bind the network (:meth:`_bind`)."""
        raise NotImplementedError

    def _refresh(self) -> None:
        """Recompute what depends on the QP's data after an in-place :meth:`update`
        (nothing for vpcdnn, whose parameters depend on the options only)."""

    def _bind(self, kernel: Callable, twin: Any, work: int,
              extra: np.ndarray | None = None) -> None:
        """Bind the compiled kernel or the numpy twin as ``self._run(buf, warm, rec, ctl)``.

        ``self.par`` (filled by the caller) is copied into the head of the kernel's
        data; ``extra`` is appended to it (the ``W`` networks). ``work``: the kernel's
        scratch entries, which ``buf`` makes room for (:func:`.core.buffer_size`).
        """
        pk = self.packed
        data = pk.data if extra is None else np.concatenate([pk.data, extra])
        data[:K.N_PAR] = self.par
        self.data = data
        if self.settings["jit"]:
            self._run = functools.partial(kernel, data, pk.ints)
        else:
            self._run = functools.partial(twin.run, self.par)
        n, m, pe = pk.n, pk.m, pk.pe
        no = K.out_size(n, m, pe)
        self.buf_size = K.buffer_size(n, m, pe, self.nv, work if self.settings["jit"] else 0)
        self.chunked = self.options.time_limit is not None or bool(self.settings["record"])
        self._ctl = np.array([0, self.max_iter, 1], dtype=np.int64)  # the fast path
        # Slices of y, z, z_box in buf (None: the QP has no such block), and zeros to
        # stand in for absent warm-start blocks.
        self._slices = (slice(n, n + pe) if pe else None, slice(n + pe, n + pe + m) if m
                        else None, slice(n + pe + m, no) if pk.has_bounds else None)
        self._zeros = (np.zeros(pe), np.zeros(m), np.zeros(n))
        self._wbuf = np.zeros(no)  # the warm start in the layout of buf's head

    def base_par(self) -> np.ndarray:
        """``par`` with the entries every network reads."""
        par = np.zeros(K.N_PAR)
        par[K.P_TOL] = self.options.tol
        par[K.P_BEST] = float(self.KEEPS_BEST)
        par[K.P_CLIP] = np.inf
        return par

    # ------------------------------------------------------------------ solve
    def solve(self, warm: WarmStart | None) -> RawSolution:
        n = self.packed.n
        buf = np.empty(self.buf_size)  # the kernels write everything they read
        wbuf = _EMPTY if warm is None else self._warm_buffer(warm)
        if self.chunked:
            k, code, timed_out, trace = self._chunked(buf, wbuf)
        else:  # the fast path: one kernel call
            k, code = self._run(buf, wbuf, _NO_REC, self._ctl)
            timed_out, trace = False, None
        claim, text = self.claim(code, k, timed_out)
        if self.options.verbose:
            print(f"{self.info.name}: {text}")
        ys, zs, bs = self._slices
        self._last_buf = buf
        return RawSolution(buf[:n], buf[ys] if ys else None, buf[zs] if zs else None,
                           buf[bs] if bs else None, claim, text, k,
                           warm_started=warm is not None, trace=trace)

    def _warm_buffer(self, warm: WarmStart) -> np.ndarray:
        """The warm start in the layout of the head of ``buf``.

        When it is the unmodified result of this workspace's previous solve (an MPC
        loop passing the previous result), its arrays are views of that solve's ``buf``,
        which already has this layout: it is passed as it is, without a copy. Edits made
        in place to those arrays (a shifted plan) are seen, since they are the buffer.
        """
        last = self._last_buf
        if last is not None and getattr(warm.x, "base", None) is last:
            ys, zs, bs = self._slices  # spelled out: this runs in every warm-started solve
            if (((getattr(warm.y, "base", None) is last) if ys else warm.y is None)
                    and ((getattr(warm.z, "base", None) is last) if zs else warm.z is None)
                    and ((getattr(warm.z_box, "base", None) is last) if bs
                         else warm.z_box is None)):
                return last
        zy, zz, zb = self._zeros
        ys, zs, bs = self._slices
        n = self.packed.n
        wbuf = self._wbuf  # filled block by block: no concatenation per solve
        wbuf[:n] = warm.x
        for sl, v, zero in ((ys, warm.y, zy), (zs, warm.z, zz), (bs, warm.z_box, zb)):
            if sl is not None:
                wbuf[sl] = _block(v, zero)
        return wbuf

    def _chunked(self, buf: np.ndarray, wbuf: np.ndarray
                 ) -> tuple[int, int, bool, NeuralTrace | None]:
        """Run in chunks, checking the clock between them and collecting trace rows."""
        record = self.settings["record"]
        limit = self.options.time_limit
        ncols = K.R_STATE + self.nv
        rows: list[np.ndarray] = []
        ctl = np.zeros(3, dtype=np.int64)
        t0 = perf_counter()
        k, code, chunk, timed_out = 0, K.RUNNING, FIRST_CHUNK, False
        while True:
            k0 = k
            k1 = min(self.max_iter, k0 + chunk)
            rec = np.empty((k1 - k0 + 1, ncols)) if record else _NO_REC
            ctl[:] = k0, k1, int(k1 >= self.max_iter)
            k, code = self._run(buf, wbuf, rec, ctl)
            if record:
                kbase = 0 if k0 == 0 else k0 + 1
                rows.append(rec[:k - kbase + 1])
            if code != K.RUNNING or k >= self.max_iter:
                break
            if limit is not None:
                elapsed = perf_counter() - t0
                if elapsed > limit:
                    timed_out = True
                    ctl[:] = k, k, 1
                    self._run(buf, wbuf, _NO_REC, ctl)  # zero steps: return the best
                    break
                per_step = elapsed / max(k, 1)
                chunk = max(1, min(2 * chunk, MAX_CHUNK,
                                   int(0.5 * (limit - elapsed) / max(per_step, 1e-9)) + 1))
            else:
                chunk = min(2 * chunk, MAX_CHUNK)
        trace = self._trace(np.concatenate(rows), buf, k, code) if record else None
        return k, code, timed_out, trace

    def _trace(self, rec: np.ndarray, buf: np.ndarray, k: int, code: int) -> NeuralTrace:
        steps = np.arange(rec.shape[0])
        nv = self.nv
        pk = self.packed
        st = buf[K.out_size(pk.n, pk.m, pk.pe):]
        sc = st[2 * nv:]
        if self.KEEPS_BEST and code != K.CONVERGED and int(sc[K.S_BEST_K]) != k:
            best = np.empty((1, rec.shape[1]))
            best[0, :K.R_STATE] = sc[[K.S_BEST_TAU, K.S_BEST_ERR, K.S_BEST_PRI, K.S_BEST_DUAL,
                                      K.S_BEST_GAP, K.S_BEST_SIGN]]
            best[0, K.R_STATE:] = st[nv:2 * nv]
            rec = np.vstack([rec, best])
            steps = np.append(steps, int(sc[K.S_BEST_K]))
        return NeuralTrace(self.info.name, steps, rec[:, K.R_TAU].copy(), rec[:, K.R_STATE:],
                           rec[:, K.R_ERR].copy(), rec[:, K.R_PRI].copy(),
                           rec[:, K.R_DUAL].copy(), rec[:, K.R_GAP].copy(),
                           rec[:, K.R_SIGN].copy(), self.state_blocks)

    def claim(self, code: int, k: int, timed_out: bool) -> tuple[Status, str]:
        """The back-end's claim and raw status for a kernel's exit ``code`` after ``k``
        steps (also used by the compiled control step, which runs the kernel itself)."""
        if code == K.CONVERGED:  # the common case, without formatting a string
            return Status.SOLVED, _CONVERGED_TEXTS.get(k) or _converged_text(k)
        return self._claim(code, k, timed_out)

    def _claim(self, code: int, k: int, timed_out: bool) -> tuple[Status, str]:
        """The back-end's claim and raw status for a kernel's exit code."""
        if code == K.CONVERGED:
            return Status.SOLVED, _CONVERGED % k
        if code == K.DIVERGED:
            return Status.NUMERICAL_ERROR, f"diverged: the state left the finite range at step {k}"
        if code == K.MISFIT:
            return (Status.NUMERICAL_ERROR,
                    "not run: the kernel was compiled for a problem of other sizes")
        if timed_out:
            return Status.TIME_LIMIT, f"time limit after {k} steps"
        return Status.MAX_ITER, f"max_iter: {k} steps without meeting tol"
