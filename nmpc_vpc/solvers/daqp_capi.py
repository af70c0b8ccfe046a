"""DAQP's C API: one workspace, and the update and solve every caller shares.

The ``daqp`` Python package is a Cython extension that also exports DAQP's C
functions. This module mirrors the C structures of DAQP 0.11 with ``ctypes`` (as the
Julia interface, DAQP.jl, mirrors them in Julia) and owns one DAQP workspace. The two
things done to it per QP, :func:`update` and :func:`solve`, are compiled functions over
the workspace's :attr:`DAQPWorkspace.handle` (an int64 array of addresses and flags):
the back-end (:mod:`.daqp_backend`) calls them from Python, the compiled control
step's DAQP stage (:mod:`nmpc_vpc.step.stages.daqp`) from its kernel, so both run the
same code. Without numba they run as Python over ctypes.

The mirror is only trusted after a check of the workspace DAQP filled in (its sizes,
its problem pointer and the settings read back); a ``daqp`` whose layout differs is
refused with :class:`LayoutError` (the project pins the DAQP release it mirrors).

Sequence (as ``daqp.Model`` does it): :meth:`DAQPWorkspace.setup` once, then per QP
``daqp_update_ldp(UPDATE_ALL, work, problem)`` and ``daqp_solve(result, work)``, with
``problem.sense`` pointing at the workspace's own constraint states so that each
update keeps the previous active set: the warm start of a stateful DAQP.
"""

from __future__ import annotations

import ctypes
import functools
from typing import Any

import numpy as np

from .. import _native
from .._native import address, call_int_ptr_ptr, call_void_ptr_ptr, load_int32
from ..jit import njit, refresh_stale_caches

_D = ctypes.c_double
_I = ctypes.c_int
_P = ctypes.c_void_p

#: The layout below is DAQP 0.11's (csrc/include/types.h and api.h).
SUPPORTED_VERSIONS = ("0.11.",)

# daqp_update_ldp's mask (constants.h): Rinv | M | v | d | sense.
UPDATE_ALL = 1 | 2 | 4 | 8 | 16
#: DAQP's sense flag of an equality row (constants.h).
EQUALITY = 5

# Slots of DAQPWorkspace.handle: the two functions, the three structures, where the
# result's exit flag and iteration count are, the result arrays and sizes; whether
# the setup was warm-started, whether no solve followed it yet.
(DAQP_UPDATE, DAQP_SOLVE, DAQP_WORK, DAQP_PROBLEM, DAQP_RESULT, DAQP_EXITFLAG, DAQP_ITER,
 DAQP_X, DAQP_LAM, DAQP_N, DAQP_M, DAQP_MS, DAQP_SETUP_WARM, DAQP_FRESH) = range(14)
DAQP_HANDLE_LEN = 14


class LayoutError(RuntimeError):
    """The installed DAQP's C structures do not match this mirror."""


class Problem(ctypes.Structure):
    """``DAQPProblem``: ``min 1/2 x'Hx + f'x`` s.t. ``blower <= [x_s; A x] <= bupper``."""

    _fields_ = [("n", _I), ("m", _I), ("ms", _I), ("H", _P), ("f", _P), ("A", _P),
                ("bupper", _P), ("blower", _P), ("sense", _P), ("break_points", _P),
                ("nh", _I), ("problem_type", _I)]


class Settings(ctypes.Structure):
    """``DAQPSettings``."""

    _fields_ = [("primal_tol", _D), ("dual_tol", _D), ("zero_tol", _D), ("pivot_tol", _D),
                ("progress_tol", _D), ("cycle_tol", _I), ("iter_limit", _I),
                ("fval_bound", _D), ("eps_prox", _D), ("eta_prox", _D), ("rho_soft", _D),
                ("rel_subopt", _D), ("abs_subopt", _D), ("sing_tol", _D),
                ("refactor_tol", _D), ("time_limit", _D), ("w_soft", _D),
                ("eq_reduction", _I), ("presolve", _I)]


class Result(ctypes.Structure):
    """``DAQPResult``: ``x`` and ``lam`` point at caller-owned arrays."""

    _fields_ = [("x", _P), ("lam", _P), ("fval", _D), ("soft_slack", _D), ("exitflag", _I),
                ("iter", _I), ("nodes", _I), ("solve_time", _D), ("setup_time", _D)]


class Workspace(ctypes.Structure):
    """``DAQPWorkspace`` (allocated here, filled by DAQP)."""

    _fields_ = [("qp", _P), ("n", _I), ("m", _I), ("ms", _I),
                *[(f, _P) for f in ("M", "dupper", "dlower", "Rinv", "v", "sense", "scaling",
                                    "RinvD", "x", "xold", "lam", "lam_star", "u")],
                ("fval", _D), ("L", _P), ("D", _P), ("xldl", _P), ("zldl", _P),
                ("reuse_ind", _I), ("WS", _P), ("n_active", _I), ("iterations", _I),
                ("sing_ind", _I), ("prox_mask", _P), ("n_prox", _I), ("soft_slack", _D),
                ("settings", _P), ("bnb", _P), ("outer_iter", _I), ("hierarchy", _P),
                ("avi", _P), ("eq", _P), ("timer", _P), ("Mu", _P), ("rho_ls", _P),
                ("rho_us", _P), ("w_ls", _P), ("w_us", _P), ("state", _I)]


@functools.cache
def _library() -> ctypes.CDLL:
    import daqp

    lib = ctypes.CDLL(daqp.__file__)  # already loaded by the import: same handle
    lib.setup_daqp_main.argtypes = [_P, _P, _P, _I]
    lib.allocate_daqp_settings.argtypes = [_P]
    lib.free_daqp_workspace.argtypes = [_P]
    lib.free_daqp_ldp.argtypes = [_P]
    lib.daqp_solve.argtypes = [_P, _P]
    lib.daqp_update_ldp.argtypes = [_I, _P, _P]
    lib.daqp_dual_init_active.argtypes = [_P, _P]
    lib.daqp_primal_init_active.argtypes = [_P, _P]
    lib.daqp_set_primal_start.argtypes = [_P, _P]
    return lib


@functools.cache
def installed_version() -> str:
    """The installed DAQP's version, read once per process (reading the package metadata
    costs about 0.3 ms: every cold solve paid it three times)."""
    from importlib.metadata import version

    return version("daqp")


def check_version() -> None:
    """Raise :class:`LayoutError` unless the installed DAQP has the mirrored layout."""
    v = installed_version()
    if not v.startswith(SUPPORTED_VERSIONS):
        raise LayoutError(f"daqp {v}: the C-structure mirror is DAQP "
                          f"{', '.join(s + 'x' for s in SUPPORTED_VERSIONS)}'s")


class DAQPWorkspace:
    """One DAQP workspace over caller-owned, persistent problem arrays.

    Parameters
    ----------
    H : (n, n) array
        Hessian, C order.
    f : (n,) array
    A : (m - ms, n) array
        Constraint rows, C order.
    bupper, blower : (m,) arrays
        ``[bounds on x[:ms]; rows]``.
    ms : int
        Number of simple bounds (the first ``ms`` entries of ``bupper`` / ``blower``).
    settings : dict
        DAQP settings by name (:class:`Settings` fields).
    sense : (m,) int array, optional
        Initial constraint flags (``EQUALITY`` for equality rows; zeros by default).

    The arrays must outlive the workspace and keep their addresses: DAQP reads them
    at every update. Rewrite them in place between QPs, or re-point the workspace at
    other matrices with :meth:`point_at`.
    """

    def __init__(self, H: np.ndarray, f: np.ndarray, A: np.ndarray, bupper: np.ndarray,
                 blower: np.ndarray, ms: int, settings: dict[str, Any],
                 sense: np.ndarray | None = None) -> None:
        check_version()
        for name, arr in (("H", H), ("f", f), ("A", A), ("bupper", bupper),
                          ("blower", blower)):
            if not (arr.dtype == np.float64 and arr.flags.c_contiguous):
                raise ValueError(f"{name} must be a C-contiguous float64 array")
        self._lib = _library()
        self.n, self.m, self.ms = H.shape[0], bupper.shape[0], ms
        self._arrays = (H, f, A, bupper, blower)  # keep alive: DAQP holds their addresses
        self._initial_sense = (np.zeros(self.m, dtype=np.intc) if sense is None
                               else np.asarray(sense, dtype=np.intc).copy())
        self.sense = self._initial_sense.copy()
        self.x = np.zeros(self.n)
        self.lam = np.zeros(self.m)
        self.problem = Problem(self.n, self.m, ms, H.ctypes.data, f.ctypes.data,
                               A.ctypes.data if A.size else None, bupper.ctypes.data,
                               blower.ctypes.data, self.sense.ctypes.data, None, 0, 0)
        self.result = Result(self.x.ctypes.data, self.lam.ctypes.data)
        self.settings = dict(settings)
        self._work: Workspace | None = None
        #: What :func:`update` and :func:`solve` work on (``DAQP_*`` slots), filled by
        #: :meth:`setup`.
        self.handle = np.zeros(DAQP_HANDLE_LEN, dtype=np.int64)

    def point_at(self, H: np.ndarray, f: np.ndarray, A: np.ndarray) -> None:
        """Read the next update's ``H``, ``f``, ``A`` from these arrays (same shapes,
        C-contiguous float64), e.g. those of another QP of the same structure."""
        H0, f0, A0, bu, bl = self._arrays
        if H is not H0:
            self.problem.H = H.ctypes.data
        if f is not f0:
            self.problem.f = f.ctypes.data
        if A is not A0 and A.size:
            self.problem.A = A.ctypes.data
        self._arrays = (H, f, A, bu, bl)

    def setup(self, primal: np.ndarray | None = None, dual: np.ndarray | None = None) -> int:
        """Set DAQP up for the data currently in the arrays; DAQP's exit flag (< 0: failed).

        ``primal`` (n) / ``dual`` (m, DAQP's stacked multipliers) warm-start the active
        set, as ``daqp.Model.setup(primal_start=, dual_start=)`` does.

        Raises
        ------
        LayoutError
            DAQP did not fill the workspace as the mirror expects.
        """
        self.free()
        work = Workspace()
        lib = self._lib
        lib.allocate_daqp_settings(ctypes.byref(work))
        if not work.settings:
            raise LayoutError("allocate_daqp_settings left the settings pointer empty")
        s = Settings.from_address(work.settings)
        if not (s.primal_tol == 1e-6 and s.iter_limit == 10000):  # DAQP's defaults
            raise LayoutError("DAQP's default settings do not read back through the mirror")
        fields = {name for name, _ in Settings._fields_}
        for key, value in self.settings.items():
            if key not in fields:
                raise ValueError(f"DAQP has no setting {key!r} (settings: "
                                 f"{', '.join(sorted(fields))})")
            setattr(s, key, value)
        self.sense[:] = self._initial_sense
        self.problem.sense = self.sense.ctypes.data
        if dual is not None:
            dual = np.ascontiguousarray(dual, dtype=np.float64)
            lib.daqp_dual_init_active(ctypes.byref(self.problem), dual.ctypes.data)
        elif primal is not None:
            primal = np.ascontiguousarray(primal, dtype=np.float64)
            lib.daqp_primal_init_active(ctypes.byref(self.problem), primal.ctypes.data)
        setup_time = _D()
        flag = lib.setup_daqp_main(ctypes.byref(self.problem), ctypes.byref(work),
                                   ctypes.byref(setup_time), 0)
        if flag < 0:
            return flag  # setup_daqp_main frees what it allocated
        if (work.qp != ctypes.addressof(self.problem) or (work.n, work.m, work.ms)
                != (self.n, self.m, self.ms) or not work.sense):
            lib.free_daqp_workspace(ctypes.byref(work))
            lib.free_daqp_ldp(ctypes.byref(work))
            raise LayoutError("the workspace DAQP filled in does not read back through the "
                              "mirror")
        self._work = work
        if primal is not None:
            lib.daqp_set_primal_start(ctypes.byref(work), primal.ctypes.data)
        # Every later update keeps the constraint states of the previous solve.
        self.problem.sense = work.sense
        h = self.handle
        h[:] = [address(lib.daqp_update_ldp), address(lib.daqp_solve), ctypes.addressof(work),
                ctypes.addressof(self.problem), ctypes.addressof(self.result),
                ctypes.addressof(self.result) + Result.exitflag.offset,
                ctypes.addressof(self.result) + Result.iter.offset, self.x.ctypes.data,
                self.lam.ctypes.data, self.n, self.m, self.ms,
                primal is not None or dual is not None, 1]
        return flag

    @property
    def ready(self) -> bool:
        """Whether :meth:`setup` succeeded (and :meth:`free` was not called since)."""
        return self._work is not None

    def update_and_solve(self) -> int:
        """One :func:`update` and :func:`solve` (into this workspace's own arrays);
        DAQP's exit flag."""
        flag = update(self.handle)
        if flag < 0:
            return flag
        return solve(self.handle, self.x, self.lam, self.x, self.x[:0], self.lam[self.ms:],
                     self.lam[:self.ms])[0]

    def free(self) -> None:
        """Release DAQP's memory (idempotent)."""
        if self._work is not None:
            self._lib.free_daqp_workspace(ctypes.byref(self._work))
            self._lib.free_daqp_ldp(ctypes.byref(self._work))
            self._work = None
            self.handle[:] = 0

    def __del__(self) -> None:
        try:
            self.free()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


# ---------------------------------------------------------------- shared per-QP calls
@njit(cache=True, nogil=True)
def stack_bounds(bupper, blower, lb, ub, h, b):  # pragma: no cover - compiled
    """DAQP's constraint bounds ``[bounds; G rows; A rows]`` from qpsolvers' blocks.

    ``lb`` / ``ub`` are full length (``+-inf`` where absent) or empty when the QP has no
    bounds; ``blower`` of the ``G`` rows stays ``-inf`` (set once, when allocated).
    """
    ms, mi, me = ub.shape[0], h.shape[0], b.shape[0]
    for i in range(ms):  # loops: cheaper than compiled slices on a few entries
        bupper[i] = ub[i]
        blower[i] = lb[i]
    for i in range(mi):
        bupper[ms + i] = h[i]
    for i in range(me):
        bupper[ms + mi + i] = blower[ms + mi + i] = b[i]


@njit(cache=True, nogil=True)
def update(handle):  # pragma: no cover - compiled
    """Refactor the workspace for the data its problem points at (``daqp_update_ldp``);
    DAQP's flag, < 0 on failure (DAQP keeps the failed parts pending: the next update
    redoes them). The active set of the last solve is kept: the warm start."""
    flag = call_int_ptr_ptr(handle[DAQP_UPDATE], UPDATE_ALL, handle[DAQP_WORK],
                            handle[DAQP_PROBLEM])
    if flag < 0:
        handle[DAQP_FRESH] = 0
    return flag


@njit(cache=True, nogil=True)
def solve(handle, x_work, lam_work, x, y, z, z_box):  # pragma: no cover - compiled
    """Solve (``daqp_solve``) and copy the answer out in qpsolvers' blocks.

    ``x_work`` / ``lam_work`` are the workspace's result arrays (:attr:`DAQPWorkspace.x`,
    ``.lam``); ``lam = [bounds; G rows; A rows]`` with qpsolvers' signs goes to
    ``z_box``, ``z``, ``y`` (each as long as its block, empty when absent). Returns
    ``(exitflag, iterations, warm_started)``: the first solve after a setup is warm if
    the setup was, every later one keeps the previous active set.
    """
    call_void_ptr_ptr(handle[DAQP_SOLVE], handle[DAQP_RESULT], handle[DAQP_WORK])
    warm = handle[DAQP_SETUP_WARM] if handle[DAQP_FRESH] else 1
    handle[DAQP_FRESH] = 0
    exitflag = load_int32(handle[DAQP_EXITFLAG])
    if exitflag > 0:
        ms, mi, me = z_box.shape[0], z.shape[0], y.shape[0]
        for i in range(x.shape[0]):
            x[i] = x_work[i]
        for i in range(ms):
            z_box[i] = lam_work[i]
        for i in range(mi):
            z[i] = lam_work[ms + i]
        for i in range(me):
            y[i] = lam_work[ms + mi + i]
    return exitflag, load_int32(handle[DAQP_ITER]), warm != 0


# The kernels compile the intrinsics of _native into their code.
refresh_stale_caches(globals(), [__file__, _native.__file__], "daqp_capi")
