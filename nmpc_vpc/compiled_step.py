"""The compiled control step: build, solve, check and plan in one kernel call.

On the paper's problem a control step is a few microseconds of arithmetic: the
CasADi-generated build (~2 us), a DAQP update and solve (~1-2 us), our KKT check
(~0.3 us). Run from Python as a sequence of calls, each converting its arguments and
allocating its results, the same step costs ten times that. :class:`CompiledStep`
runs it as one numba kernel that calls the build function's machine code, DAQP's C
API (or the ``vpcdnn`` network's kernel), our residual check, the plan update and the
next formulation input, and writes what the step reports into one fresh record array.
The controller wraps that record in a :class:`~nmpc_vpc.controller.StepInfo` whose
arrays and :class:`~nmpc_vpc.QPResult` are made from it when first read.

:class:`~nmpc_vpc.NMPC` uses it whenever it can (``compiled_step=None``, the default);
it computes what the Python path computes (same data, same solver code, same check;
the tests compare them step by step). It needs:

- the build function compiled to C (``codegen="auto"`` with a C compiler, or
  ``"jit"``) and numba (not disabled by ``NMPC_VPC_NO_JIT``);
- solver ``"daqp"`` (through its C API, :mod:`nmpc_vpc.solvers.daqp_capi`) or
  ``"vpcdnn"`` (its compiled network, without ``record``, ``time_limit`` or ``verbose``);
- the workspace kept between steps (``reuse_workspace=True``).

:func:`unsupported_reason` says why a controller runs the Python path instead.

Layout. The controller's state between steps is one array, :class:`StepMemory`, read
and written in place by both paths (previous inputs, the last successful plan and its
multipliers, flags). The kernel finds everything else through ``ctx``, an int64 array of
addresses, sizes and offsets (the ``X_*``, ``M_*`` and ``R_*`` slots), built once; the
arrays it points at are owned by the :class:`CompiledStep` and the controller's build
function and never move. A step's results go to ``rec`` (scalars ``S_*`` after
``R_SC``), allocated per step so that what a caller keeps of a step is never
overwritten by the next.
"""

from __future__ import annotations

import ctypes
import math
from typing import TYPE_CHECKING

import numpy as np

from . import _kernels, _native
from ._kernels import (
    HAVE_NUMBA,
    all_finite,
    dense_kkt,
    first_impossible,
    njit,
    refresh_stale_caches,
)
from .qp import Residuals
from .solvers import QPResult, Status, WarmStart, daqp_capi
from .solvers.daqp_backend import DAQPBackend, daqp_settings, exitflag_claim
from .solvers.result import classify

if TYPE_CHECKING:  # pragma: no cover
    from .condensing import Condensed
    from .controller import NMPC
    from .solvers import Solver

if HAVE_NUMBA:
    from numba import carray

    from ._native import (
        call_casadi,
        call_int_int_ptr,
        call_int_ptr_ptr,
        call_void_ptr_ptr,
        f64_pointer,
        i64_pointer,
        load_int32,
    )
    from .solvers import _neural_kernels as NK

# ---------------------------------------------------------------- ctx slots
(
    # C functions: build function, its pointer arrays and work vectors; the clock
    X_FN, X_ARGP, X_RESP, X_IW, X_W, X_CLOCK, X_TIMESPEC, X_PARAMS,
    # build inputs: x, w_prev, t (or the reference window), plan_x, plan_u
    X_IN_X, X_IN_W, X_IN_T, X_IN_PX, X_IN_PU,
    # build outputs: P, q, G, h, z_free, z_jac, u_free, u_jac, error, reference row 0;
    # the decision's bounds
    X_P, X_Q, X_G, X_H, X_ZFREE, X_ZJAC, X_UFREE, X_UJAC, X_ERR, X_REF0, X_LB, X_UB,
    # sizes and flags; the memory and its length
    X_NX, X_NU, X_NZ, X_N, X_NUC, X_ND, X_M, X_EMBEDDED, X_PAPER, X_THETA, X_SQP, X_RTI,
    X_WARM, X_MEM, X_MEM_LEN,
    # offsets in the memory
    M_W, M_U, M_PX, M_PU, M_D, M_Z, M_ZB, M_FLAGS,
    # offsets in the record
    R_U, R_ZPLAN, R_UPLAN, R_X, R_Z, R_ZB, R_ERR, R_SC,
    # DAQP: functions, structures and fields, arrays (bupper, x, lam), simple bounds;
    # whether the setup was warm-started, whether no solve followed it yet
    X_DAQP_UPDATE, X_DAQP_SOLVE, X_DAQP_WORK, X_DAQP_PROBLEM, X_DAQP_RESULT,
    X_DAQP_EXITFLAG, X_DAQP_ITER, X_DAQP_BU, X_DAQP_X, X_DAQP_LAM, X_DAQP_MS,
    X_DAQP_SETUP_WARM, X_DAQP_FRESH,
    # vpcdnn: packed data, index and state buffers (lengths), warm-start buffer, max_iter
    X_NN_DATA, X_NN_DATA_LEN, X_NN_INTS, X_NN_INTS_LEN, X_NN_BUF, X_NN_BUF_LEN,
    X_NN_WBUF, X_NN_MAXITER,
) = range(77)
N_SLOTS = X_NN_MAXITER + 1

# Flags of the memory, after M_FLAGS. PLAN: 0 none, 1 the last successful plan (shifted
# by one stage to linearize the next step), 2 a plan to use as it is (the reference's,
# written by the controller before a first step).
F_PLAN, F_AGE, F_WARM, F_DUALS = range(4)
N_FLAGS = 4
PLAN_NONE, PLAN_SHIFT, PLAN_AS_IS = 0, 1, 2
# Scalars of the record, after R_SC.
(S_T_BUILD, S_T_SOLVE, S_ITER, S_SQP, S_RAW, S_QP_ITER, S_FOUND, S_PRI, S_DUAL, S_GAP,
 S_SIGN, S_OBJ, S_T_SETUP, S_T_QP, S_T_CHECK, S_WARM, S_UPDATE_FAILED) = range(17)
N_SCALARS = 17
# Parameters (float64, at ctx[X_PARAMS]).
PAR_TOL = 0

# Kernel return codes.
SOLVED, NOT_SOLVED, IMPOSSIBLE, RESTRUCTURED, BAD_STATE = 0, 1, 2, 3, 4


# ---------------------------------------------------------------- kernels
@njit(cache=True, nogil=True)
def _f64(ctx, slot, n):  # pragma: no cover - compiled
    return carray(f64_pointer(ctx[slot]), (n,))


@njit(cache=True, nogil=True)
def _now(ctx):  # pragma: no cover - compiled
    """Nanoseconds of the monotonic clock (``time.perf_counter``'s)."""
    call_int_int_ptr(ctx[X_CLOCK], _native.CLOCK_MONOTONIC, ctx[X_TIMESPEC])
    ts = carray(i64_pointer(ctx[X_TIMESPEC]), (2,))
    return ts[0] * 1_000_000_000 + ts[1]


@njit(cache=True, nogil=True)
def _copy(dst, src):  # pragma: no cover - compiled
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(cache=True, nogil=True)
def _affine(ctx, slot_free, slot_jac, rows, d, out):  # pragma: no cover - compiled
    """``out = free + jac @ d``: a predicted trajectory from the decision ``d``."""
    nd = d.shape[0]
    free = _f64(ctx, slot_free, rows)
    jac = _f64(ctx, slot_jac, rows * nd)
    for i in range(rows):
        s = free[i]
        for j in range(nd):
            s += jac[i * nd + j] * d[j]
        out[i] = s


@njit(cache=True, nogil=True)
def _linearization_plan(ctx, mem):  # pragma: no cover - compiled
    """RTI: the memory's plan into the build inputs, shifted by one stage (the last
    stage repeated) if it is the last successful plan."""
    nx, nu, N = ctx[X_NX], ctx[X_NU], ctx[X_N]
    px, pu = _f64(ctx, X_IN_PX, (N + 1) * nx), _f64(ctx, X_IN_PU, N * nu)
    s = 1 if mem[ctx[M_FLAGS] + F_PLAN] == PLAN_SHIFT else 0
    ox, ou = ctx[M_PX], ctx[M_PU]
    for k in range(N + 1):
        src = min(k + s, N)
        for i in range(nx):
            px[k * nx + i] = mem[ox + src * nx + i]
    for k in range(N):
        src = min(k + s, N - 1)
        for i in range(nu):
            pu[k * nu + i] = mem[ou + src * nu + i]


@njit(cache=True, nogil=True)
def _build(ctx, x, mem, t):  # pragma: no cover - compiled
    """Write the step's inputs and evaluate the CasADi build function (its status is 0:
    generated SX code has no failing operation)."""
    _copy(_f64(ctx, X_IN_X, ctx[X_NX]), x)
    _copy(_f64(ctx, X_IN_W, ctx[X_NU]), mem[ctx[M_W]:ctx[M_W] + ctx[X_NU]])
    if ctx[X_EMBEDDED]:
        _f64(ctx, X_IN_T, 1)[0] = t
    return call_casadi(ctx[X_FN], ctx[X_ARGP], ctx[X_RESP], ctx[X_IW], ctx[X_W])


@njit(cache=True, nogil=True)
def _check(ctx, rec, found):  # pragma: no cover - compiled
    """Our KKT residuals (SPEC 4) of the decision in ``rec``; True if they meet tol."""
    nd, m, sc = ctx[X_ND], ctx[X_M], ctx[R_SC]
    if not found:
        rec[sc + S_PRI] = rec[sc + S_DUAL] = rec[sc + S_GAP] = rec[sc + S_SIGN] = math.inf
        rec[sc + S_OBJ] = math.nan
        return False
    empty = np.zeros(0)
    pri, du, gap, sg, obj = dense_kkt(
        _f64(ctx, X_P, nd * nd).reshape((nd, nd)), _f64(ctx, X_Q, nd),
        _f64(ctx, X_G, m * nd).reshape((m, nd)), _f64(ctx, X_H, m), np.zeros((0, nd)), empty,
        _f64(ctx, X_LB, nd), _f64(ctx, X_UB, nd), rec[ctx[R_X]:ctx[R_X] + nd], empty,
        rec[ctx[R_Z]:ctx[R_Z] + m], rec[ctx[R_ZB]:ctx[R_ZB] + nd])
    if not (du < math.inf and gap < math.inf):  # as QP.check: NaN certifies nothing
        du = gap = sg = math.inf
    rec[sc + S_PRI], rec[sc + S_DUAL], rec[sc + S_GAP], rec[sc + S_SIGN] = pri, du, gap, sg
    rec[sc + S_OBJ] = obj
    return max(pri, du, gap, sg) <= _f64(ctx, X_PARAMS, 1)[PAR_TOL]


@njit(cache=True, nogil=True)
def _daqp(ctx, rec):  # pragma: no cover - compiled
    """Update DAQP's workspace with the built QP and solve; solution into ``rec``.

    Returns ``(exitflag, iterations, found, update_ns)``.
    """
    nd, m, ms = ctx[X_ND], ctx[X_M], ctx[X_DAQP_MS]
    h = _f64(ctx, X_H, m)
    bu = _f64(ctx, X_DAQP_BU, ms + m)
    for i in range(m):  # the rows' upper bounds; the simple bounds never change
        bu[ms + i] = h[i]
    t0 = _now(ctx)
    flag = call_int_ptr_ptr(ctx[X_DAQP_UPDATE], daqp_capi.UPDATE_ALL, ctx[X_DAQP_WORK],
                            ctx[X_DAQP_PROBLEM])
    t1 = _now(ctx)
    if flag < 0:  # DAQP keeps the failed parts pending: the next update redoes them
        ctx[X_DAQP_FRESH] = 0
        rec[ctx[R_SC] + S_UPDATE_FAILED] = 1
        return flag, -1, False, t1 - t0
    call_void_ptr_ptr(ctx[X_DAQP_SOLVE], ctx[X_DAQP_RESULT], ctx[X_DAQP_WORK])
    # The workspace keeps its active set from solve to solve (the setup's warm start
    # before the first).
    rec[ctx[R_SC] + S_WARM] = ctx[X_DAQP_SETUP_WARM] if ctx[X_DAQP_FRESH] else 1
    ctx[X_DAQP_FRESH] = 0
    exitflag = load_int32(ctx[X_DAQP_EXITFLAG])
    found = exitflag > 0
    if found:  # lam = [bounds; rows], qpsolvers' signs
        lam = _f64(ctx, X_DAQP_LAM, ms + m)
        _copy(rec[ctx[R_X]:ctx[R_X] + nd], _f64(ctx, X_DAQP_X, nd))
        _copy(rec[ctx[R_ZB]:ctx[R_ZB] + ms], lam[:ms])
        _copy(rec[ctx[R_Z]:ctx[R_Z] + m], lam[ms:])
    return exitflag, load_int32(ctx[X_DAQP_ITER]), found, t1 - t0


@njit(cache=True, nogil=True)
def _vpcdnn(ctx, rec, mem):  # pragma: no cover - compiled
    """Refill vpcdnn's packed QP from the build and run the network; its point into
    ``rec``. Returns ``(code, steps, restructured, refill_ns)``: ``restructured`` when
    a row bound is no longer finite (the network's rows would change: the controller
    then lets the Python path re-pack the QP)."""
    t0 = _now(ctx)
    nd, m = ctx[X_ND], ctx[X_M]
    data = _f64(ctx, X_NN_DATA, ctx[X_NN_DATA_LEN])
    _, P, q, G, h, _, _, _, _, GT, hk, _ = NK._views(data, nd, m, 0, m)
    h_new = _f64(ctx, X_H, m)
    for i in range(m):
        if not math.isfinite(h_new[i]):
            return 0, 0, True, _now(ctx) - t0
    P_new, G_new = _f64(ctx, X_P, nd * nd), _f64(ctx, X_G, m * nd)
    _copy(q, _f64(ctx, X_Q, nd))
    for i in range(nd):
        for j in range(nd):
            P[i, j] = P_new[i * nd + j]
    for r in range(m):
        h[r] = hk[r] = h_new[r]
        for j in range(nd):
            G[r, j] = GT[j, r] = G_new[r * nd + j]
    # Warm start (as NMPC._warm): the last decision with the increments moved up one
    # stage (the last one zero, slacks kept) and its multipliers, in buf's layout.
    fl = ctx[M_FLAGS]
    if ctx[X_WARM] and mem[fl + F_WARM] != 0.0:
        warm = _f64(ctx, X_NN_WBUF, 2 * nd + m)
        k, nu, od = ctx[X_NU] * ctx[X_NUC], ctx[X_NU], ctx[M_D]
        for i in range(nd):
            warm[i] = mem[od + i + nu] if i < k - nu else (0.0 if i < k else mem[od + i])
        duals = mem[fl + F_DUALS] != 0.0  # else zero multipliers, as the Python path
        for i in range(m):
            warm[nd + i] = mem[ctx[M_Z] + i] if duals else 0.0
        for i in range(nd):
            warm[nd + m + i] = mem[ctx[M_ZB] + i] if duals else 0.0
        rec[ctx[R_SC] + S_WARM] = 1
    else:
        warm = np.zeros(0)
    t1 = _now(ctx)
    ctl = np.zeros(3, dtype=np.int64)
    ctl[1], ctl[2] = ctx[X_NN_MAXITER], 1
    buf = _f64(ctx, X_NN_BUF, ctx[X_NN_BUF_LEN])
    ints = carray(i64_pointer(ctx[X_NN_INTS]), (ctx[X_NN_INTS_LEN],))
    steps, code = NK.vpcdnn_run(data, ints, buf, warm, np.zeros((0, 1)), ctl)
    _copy(rec[ctx[R_X]:ctx[R_X] + nd], buf[:nd])  # buf = [x | z | z_box | state]
    _copy(rec[ctx[R_Z]:ctx[R_Z] + m], buf[nd:nd + m])
    _copy(rec[ctx[R_ZB]:ctx[R_ZB] + nd], buf[nd + m:2 * nd + m])
    return code, steps, False, t1 - t0


@njit(cache=True, nogil=True)
def _finish(ctx, rec, mem, x, solved):  # pragma: no cover - compiled
    """The predictions into ``rec``; if ``solved``, also the plan, the input to apply
    and the next formulation input into ``rec`` and the memory."""
    nu, nz, N, nd, m = ctx[X_NU], ctx[X_NZ], ctx[X_N], ctx[X_ND], ctx[X_M]
    nzp, nup = (N + 1) * nz, N * nu
    zp, up = rec[ctx[R_ZPLAN]:ctx[R_ZPLAN] + nzp], rec[ctx[R_UPLAN]:ctx[R_UPLAN] + nup]
    if not solved:  # the predictions at a zero decision, as the Python path reports
        _copy(zp, _f64(ctx, X_ZFREE, nzp))
        _copy(up, _f64(ctx, X_UFREE, nup))
        return
    d = rec[ctx[R_X]:ctx[R_X] + nd]
    _affine(ctx, X_ZFREE, X_ZJAC, nzp, d, zp)
    _affine(ctx, X_UFREE, X_UJAC, nup, d, up)
    _copy(rec[ctx[R_U]:ctx[R_U] + nu], up[:nu])
    _copy(mem[ctx[M_PX]:ctx[M_PX] + nzp], zp)
    _copy(mem[ctx[M_PU]:ctx[M_PU] + nup], up)
    _copy(mem[ctx[M_D]:ctx[M_D] + nd], d)
    _copy(mem[ctx[M_Z]:ctx[M_Z] + m], rec[ctx[R_Z]:ctx[R_Z] + m])
    _copy(mem[ctx[M_ZB]:ctx[M_ZB] + nd], rec[ctx[R_ZB]:ctx[R_ZB] + nd])
    _copy(mem[ctx[M_U]:ctx[M_U] + nu], up[:nu])
    mw = ctx[M_W]
    _copy(mem[mw:mw + nu], up[:nu])
    if ctx[X_PAPER]:  # w = u_e of eq. (5) at the applied input
        ref0 = _f64(ctx, X_REF0, 5)
        diff = ref0[2] - x[ctx[X_THETA]]
        theta_e = math.atan2(math.sin(diff), math.cos(diff))  # eq. (3), wrapped
        mem[mw] = ref0[3] * math.cos(theta_e) - up[0]
        mem[mw + 1] = ref0[4] - up[1]
    fl = ctx[M_FLAGS]
    mem[fl + F_PLAN], mem[fl + F_AGE], mem[fl + F_WARM], mem[fl + F_DUALS] = PLAN_SHIFT, 0, 1, 1


@njit(cache=True, nogil=True)
def _prepare(ctx, x, t, rec, mem, it):  # pragma: no cover - compiled
    """Build SQP iteration ``it``'s QP (RTI: linearize along the memory's plan, then
    along the previous iterate); returns the clock after the build."""
    ta = _now(ctx)
    if ctx[X_RTI]:
        nd, nz, N, nu = ctx[X_ND], ctx[X_NZ], ctx[X_N], ctx[X_NU]
        if it == 0:
            _linearization_plan(ctx, mem)
        else:  # full-step SQP: relinearize along the new iterate
            d = rec[ctx[R_X]:ctx[R_X] + nd]
            _affine(ctx, X_ZFREE, X_ZJAC, (N + 1) * nz, d, _f64(ctx, X_IN_PX, (N + 1) * nz))
            _affine(ctx, X_UFREE, X_UJAC, N * nu, d, _f64(ctx, X_IN_PU, N * nu))
    _build(ctx, x, mem, t)
    tb = _now(ctx)
    rec[ctx[R_SC] + S_T_BUILD] += (tb - ta) * 1e-9
    return tb


@njit(cache=True, nogil=True)
def _impossible_qp(ctx, rec, tb):  # pragma: no cover - compiled
    """Whether a row or bound of the built QP admits no decision (``h = -inf``, ...);
    then the solve is skipped."""
    nd = ctx[X_ND]
    field, _ = first_impossible(_f64(ctx, X_H, ctx[X_M]), _f64(ctx, X_LB, nd),
                                _f64(ctx, X_UB, nd))
    if field < 0:
        return False
    rec[ctx[R_SC] + S_T_SOLVE] += (_now(ctx) - tb) * 1e-9
    return True


@njit(cache=True, nogil=True)
def _conclude(ctx, rec, raw, iters, found, setup_ns, tb):  # pragma: no cover - compiled
    """Our check of the solver's answer, and its scalars; SOLVED or NOT_SOLVED."""
    sc = ctx[R_SC]
    tc = _now(ctx)
    ok = _check(ctx, rec, found)
    td = _now(ctx)
    rec[sc + S_T_SOLVE] += (td - tb) * 1e-9
    rec[sc + S_RAW] = raw
    rec[sc + S_ITER] += max(iters, 0)  # summed over SQP iterations
    rec[sc + S_QP_ITER] = iters  # this QP's
    rec[sc + S_FOUND] = found
    rec[sc + S_T_SETUP] = setup_ns * 1e-9
    rec[sc + S_T_QP] = (tc - tb - setup_ns) * 1e-9
    rec[sc + S_T_CHECK] = (td - tc) * 1e-9
    return SOLVED if ok else NOT_SOLVED


@njit(cache=True, nogil=True)
def _end(ctx, rec, mem, x, code, it):  # pragma: no cover - compiled
    _finish(ctx, rec, mem, x, code == SOLVED)
    _copy(rec[ctx[R_ERR]:ctx[R_ERR] + 3], _f64(ctx, X_ERR, 3))
    rec[ctx[R_SC] + S_SQP] = it + 1
    return code


# The step kernels, one per solver (so that a controller compiles, or loads, only its
# own solver's code). Their loops are spelled out twice on purpose: numba does not cache
# a shared loop that takes the solver stage as a function argument (measured: 12 s of
# compilation in every process), and kernels made by one factory function would share
# one cache index (same qualified name and line). Contract: ``rec`` is zeros on entry;
# nothing is written to the memory unless the QP is solved (the controller's fallback
# updates it otherwise); a non-finite ``x`` returns BAD_STATE before anything is written.
@njit(cache=True, nogil=True)
def step_daqp(ctx, x, t, rec):  # pragma: no cover - compiled
    """One control step with DAQP; returns a kernel code."""
    if not all_finite(x):
        return BAD_STATE
    mem = _f64(ctx, X_MEM, ctx[X_MEM_LEN])
    code, it = NOT_SOLVED, 0
    for it in range(ctx[X_SQP]):
        tb = _prepare(ctx, x, t, rec, mem, it)
        if _impossible_qp(ctx, rec, tb):
            code = IMPOSSIBLE
            break
        raw, iters, found, setup_ns = _daqp(ctx, rec)
        code = _conclude(ctx, rec, raw, iters, found, setup_ns, tb)
        if code != SOLVED:
            break
    return _end(ctx, rec, mem, x, code, it)


@njit(cache=True, nogil=True)
def step_vpcdnn(ctx, x, t, rec):  # pragma: no cover - compiled
    """One control step with vpcdnn; returns a kernel code."""
    if not all_finite(x):
        return BAD_STATE
    mem = _f64(ctx, X_MEM, ctx[X_MEM_LEN])
    code, it = NOT_SOLVED, 0
    for it in range(ctx[X_SQP]):
        tb = _prepare(ctx, x, t, rec, mem, it)
        if _impossible_qp(ctx, rec, tb):
            code = IMPOSSIBLE
            break
        raw, iters, restructured, setup_ns = _vpcdnn(ctx, rec, mem)
        if restructured:
            return RESTRUCTURED
        code = _conclude(ctx, rec, raw, iters, True, setup_ns, tb)
        if code != SOLVED:
            break
    return _end(ctx, rec, mem, x, code, it)


#: The step kernels by solver, and their signature.
STEP_KERNELS = {"daqp": step_daqp, "vpcdnn": step_vpcdnn}
STEP_SIGNATURE = "int64(int64[::1], float64[::1], float64, float64[::1])"

if HAVE_NUMBA:  # these kernels compile code and constants of these files into theirs
    refresh_stale_caches(globals(), [__file__, _kernels.__file__, _native.__file__,
                                     NK.__file__, daqp_capi.__file__], "compiled_step")


# ---------------------------------------------------------------- Python side
def _layout(sizes: dict[str, int]) -> tuple[dict[str, int], int]:
    """Consecutive blocks of one flat array: ``(offset of each block, total length)``."""
    offsets, o = {}, 0
    for key, size in sizes.items():
        offsets[key] = o
        o += size
    return offsets, o


class StepMemory:
    """The controller's state between steps, in one array shared by both step paths.

    Attributes (views of :attr:`array`)
    -----------------------------------
    w_prev, u_prev : (nu,)
        Last formulation input and last applied input.
    plan_x, plan_u : (N + 1, nz), (N, nu)
        The last successful plan (or, before a first step, the reference's).
    last_d, last_z, last_zb : (nd,), (m,), (nd,)
        Decision and multipliers of the last successful QP (the warm start).
    """

    def __init__(self, nu: int, nz: int, N: int, nd: int, m: int) -> None:
        sizes = {"w": nu, "u": nu, "px": (N + 1) * nz, "pu": N * nu, "d": nd, "z": m,
                 "zb": nd, "flags": N_FLAGS}
        self.offsets, length = _layout(sizes)
        self.array = a = np.zeros(length)
        v = {k: a[self.offsets[k]:self.offsets[k] + s] for k, s in sizes.items()}
        self.w_prev, self.u_prev, self.last_d, self.last_z, self.last_zb = (
            v["w"], v["u"], v["d"], v["z"], v["zb"])
        self.plan_x, self.plan_u = v["px"].reshape(N + 1, nz), v["pu"].reshape(N, nu)
        self._flags = v["flags"]

    def clear(self, u0: np.ndarray) -> None:
        """Forget everything; ``u0`` is the input applied before the first step."""
        self.array[:] = 0.0
        self.u_prev[:] = u0

    def _flag(i: int, doc: str) -> property:
        def get(self: StepMemory) -> int:
            return int(self._flags[i])

        def put(self: StepMemory, value: int) -> None:
            self._flags[i] = value

        return property(get, put, doc=doc)

    plan_state = _flag(F_PLAN, "PLAN_NONE, PLAN_SHIFT (the last successful plan) or "
                               "PLAN_AS_IS (a reference plan for a first step).")
    plan_age = _flag(F_AGE, "Steps since the last successful plan.")
    has_warm = _flag(F_WARM, "Whether last_d holds the last step's solution.")
    has_duals = _flag(F_DUALS, "Whether last_z / last_zb hold its multipliers.")
    del _flag


def unsupported_reason(condensed: Condensed, solver: Solver, reuse_workspace: bool
                       ) -> str | None:
    """Why a controller with this build function and solver cannot run the compiled step
    (None: it can)."""
    if not HAVE_NUMBA:
        return "numba is unavailable (not installed, or NMPC_VPC_NO_JIT is set)"
    if _native.CLOCK_MONOTONIC == 0 or not _native.clock_gettime_address():
        return "this platform has no clock_gettime(CLOCK_MONOTONIC)"
    if condensed.library is None:
        return (f"the build function is not compiled to C (codegen="
                f"{condensed.codegen!r}; 'auto' compiles it when a C compiler exists)")
    if not reuse_workspace:
        return "reuse_workspace=False sets the solver up at every step"
    name, options = solver.name, solver.options
    if name == "daqp":
        try:
            daqp_capi.check_version()
        except daqp_capi.LayoutError as exc:
            return str(exc)
        return None
    if name == "vpcdnn":
        native = options.native
        if native.get("record") or native.get("jit") is False or options.time_limit is not None:
            return "vpcdnn with record=True, jit=False or a time_limit runs in Python chunks"
        if options.verbose:
            return "verbose=True prints from Python"
        return None
    return f"solver {name!r} has no compiled step (those with one: daqp, vpcdnn)"


def warm_up(solver: str):
    """The step kernel of ``solver``, compiled (or loaded from numba's disk cache) now,
    so that no step pays for it. About 5-10 s on the first use on a machine, 0.2-0.5 s
    from the cache."""
    kernel = STEP_KERNELS[solver]
    if not kernel.signatures:
        kernel.compile(STEP_SIGNATURE)
        # Any other argument types are a bug of the caller: fail, never recompile inside
        # a control loop (the controller passes exactly these types).
        kernel.disable_compile()
    return kernel


class SetupFailed(RuntimeError):
    """The solver could not be set up on this step's QP (the Python path solves it)."""


def _addr(a: np.ndarray) -> int:
    return a.ctypes.data


class CompiledStep:
    """The compiled control step of one controller (see the module docstring).

    Parameters
    ----------
    ctrl : NMPC
        The controller (:func:`unsupported_reason` must be None). The current contents
        of its build inputs and memory set the solver up: the first QP is built from
        them here, and a warm start in the memory initializes DAQP's active set.

    Raises
    ------
    SetupFailed
        The solver could not be set up on that QP.
    nmpc_vpc.solvers.daqp_capi.LayoutError
        DAQP's structures do not read back as expected.
    """

    def __init__(self, ctrl: NMPC, x: np.ndarray, t: float) -> None:
        c = ctrl.condensed
        s = ctrl.settings
        nd, m, N, nu, nz, nx = c.n_dec, c.n_rows, s.N, c.nu, c.nz, ctrl.model.nx
        self.solver_name = ctrl.solver.name
        self.solver_code = 0 if self.solver_name == "daqp" else 1
        self.kernel = warm_up(self.solver_name)
        self.tol = ctrl.solver.options.tol
        self._condensed = c  # its buffers are what ctx points at
        lib = ctypes.CDLL(str(c.library))
        name = c.function.name()
        sizes = [ctypes.c_longlong() for _ in range(4)]
        getattr(lib, f"{name}_work")(*[ctypes.byref(v) for v in sizes])
        n_arg, n_res, n_iw, n_w = (v.value for v in sizes)
        self._lib = lib
        self._argp = np.zeros(max(n_arg, 1), dtype=np.intp)
        self._resp = np.zeros(max(n_res, 1), dtype=np.intp)
        self._argp[:len(c._in)] = [_addr(a) for a in c._in]
        self._resp[:len(c._out)] = [_addr(a) for a in c._out]
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w, 1))
        self._timespec = np.zeros(2, dtype=np.int64)
        self._params = np.array([self.tol])
        # Record: u, z_plan, u_plan, decision, z, z_box, error, scalars.
        offsets, self.rec_len = _layout({"u": nu, "z_plan": (N + 1) * nz, "u_plan": N * nu,
                                         "x": nd, "z": m, "z_box": nd, "error": 3,
                                         "scalars": N_SCALARS})
        self.offsets = offsets
        self.scalars = offsets["scalars"]
        assert offsets["u"] == 0  # the controller returns rec[:nu]
        self.sizes = (nu, nz, N, nd, m)
        mo = ctrl.memory.offsets
        ctx = np.zeros(N_SLOTS, dtype=np.int64)
        ins, outs = c._in, c._out
        embedded = c.has_reference
        ctx[[X_FN, X_ARGP, X_RESP, X_IW, X_W, X_CLOCK, X_TIMESPEC, X_PARAMS]] = [
            _native.address(getattr(lib, name)), _addr(self._argp), _addr(self._resp),
            _addr(self._iw), _addr(self._w), _native.clock_gettime_address(),
            _addr(self._timespec), _addr(self._params)]
        ctx[[X_IN_X, X_IN_W, X_IN_T, X_IN_PX, X_IN_PU]] = [_addr(a) for a in ins[:5]]
        ctx[[X_P, X_Q, X_G, X_H, X_ZFREE, X_ZJAC, X_UFREE, X_UJAC, X_ERR]] = [
            _addr(a) for a in outs[:9]]
        ctx[X_REF0] = _addr(outs[9] if embedded else ins[2])
        ctx[X_LB], ctx[X_UB] = _addr(c._lb), _addr(c._ub)
        mem = ctrl.memory
        ctx[[X_NX, X_NU, X_NZ, X_N, X_NUC, X_ND, X_M, X_EMBEDDED, X_PAPER, X_THETA, X_SQP,
             X_RTI, X_WARM, X_MEM, X_MEM_LEN]] = [
            nx, nu, nz, N, s.Nu, nd, m, embedded, ctrl.formulation == "paper",
            ctrl.model.pose[2], ctrl.sqp_iters, ctrl.formulation == "rti", ctrl.warm_start,
            _addr(mem.array), mem.array.size]
        ctx[[M_W, M_U, M_PX, M_PU, M_D, M_Z, M_ZB, M_FLAGS]] = [
            mo[k] for k in ("w", "u", "px", "pu", "d", "z", "zb", "flags")]
        ctx[[R_U, R_ZPLAN, R_UPLAN, R_X, R_Z, R_ZB, R_ERR, R_SC]] = [
            offsets[k] for k in ("u", "z_plan", "u_plan", "x", "z", "z_box", "error",
                                 "scalars")]
        self.ctx = ctx
        self._memory = mem  # ctx points at its array
        # The first QP (the solver is set up on it): the kernel's inputs, from Python.
        plan = ctrl._linearization_plan()
        c.evaluate(x, mem.w_prev, t if embedded else ins[2].copy(), *plan)
        warm = ctrl._warm() if ctrl.warm_start else None
        if self.solver_code == 0:
            self._setup_daqp(ctrl, warm)
        else:
            self._setup_vpcdnn(ctrl)

    # ------------------------------------------------------------------ solvers
    def _setup_daqp(self, ctrl: NMPC, warm: WarmStart | None) -> None:
        ctx, qp = self.ctx, self._condensed._output.qp
        stack = DAQPBackend(ctrl.solver.options)  # DAQP's layout of the built QP
        stack.setup(qp)
        H, f, A, bu, bl, _, ms = stack.stacked()
        if not (H is qp.P and f is qp.q and (A is qp.G or not A.size)):
            raise SetupFailed("DAQP would read copies of the built QP")  # pragma: no cover
        self._stack = stack  # keeps bu, bl alive: the kernel refreshes bu's rows
        self.daqp = daqp_capi.DAQPWorkspace(H, f, A, bu, bl, ms,
                                            daqp_settings(ctrl.solver.options))
        primal = None if warm is None else warm.x
        dual = None if warm is None else stack.dual_start(warm)
        flag = self.daqp.setup(primal, dual)
        if flag < 0:
            raise SetupFailed(f"DAQP setup failed on the first QP (exit flag {flag})")
        a = self.daqp.addresses()
        res = daqp_capi.Result
        ctx[[X_DAQP_UPDATE, X_DAQP_SOLVE, X_DAQP_WORK, X_DAQP_PROBLEM, X_DAQP_RESULT,
             X_DAQP_EXITFLAG, X_DAQP_ITER, X_DAQP_BU, X_DAQP_X, X_DAQP_LAM, X_DAQP_MS]] = [
            a["update"], a["solve"], a["work"], a["problem"], a["result"],
            a["result"] + res.exitflag.offset, a["result"] + res.iter.offset,
            _addr(bu), _addr(self.daqp.x), _addr(self.daqp.lam), ms]
        ctx[X_DAQP_SETUP_WARM], ctx[X_DAQP_FRESH] = primal is not None, 1

    def _setup_vpcdnn(self, ctrl: NMPC) -> None:
        solver = ctrl.solver
        backend = solver._backend_cls(solver.options)
        backend.setup(self._condensed._output.qp)
        pk = backend.packed
        if not pk.all_rows or pk.pe or not pk.has_bounds:
            raise SetupFailed("vpcdnn's compiled step needs every row bound finite")
        self.backend = backend
        self._nn_buf = np.empty(backend.buf_size)
        self._nn_wbuf = np.zeros(2 * pk.n + pk.m)
        self.ctx[[X_NN_DATA, X_NN_DATA_LEN, X_NN_INTS, X_NN_INTS_LEN, X_NN_BUF, X_NN_BUF_LEN,
                  X_NN_WBUF, X_NN_MAXITER]] = [
            _addr(backend._data), backend._data.size, _addr(pk.ints), pk.ints.size,
            _addr(self._nn_buf), self._nn_buf.size, _addr(self._nn_wbuf), backend.max_iter]

    def set_warm_start(self, on: bool) -> None:
        """Whether vpcdnn starts from the memory's shifted solution (DAQP's workspace
        keeps its active set either way, as in the Python step)."""
        self.ctx[X_WARM] = on

    # ------------------------------------------------------------------ records
    def predictions(self, rec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(predicted_states, predicted_inputs)`` of a record (views)."""
        nu, nz, N, _, _ = self.sizes
        o = self.offsets
        return (rec[o["z_plan"]:o["u_plan"]].reshape(N + 1, nz),
                rec[o["u_plan"]:o["x"]].reshape(N, nu))

    def error(self, rec: np.ndarray) -> np.ndarray:
        """The tracking error of a record (a view)."""
        return rec[self.offsets["error"]:self.offsets["error"] + 3]

    def scalar(self, rec: np.ndarray, index: int) -> float:
        """The record's scalar ``index`` (``S_*``)."""
        return float(rec[self.scalars + index])

    def result(self, rec: np.ndarray) -> QPResult:
        """The :class:`~nmpc_vpc.QPResult` of a record (its arrays are views)."""
        o, sc = self.offsets, self.offsets["scalars"]
        _, _, _, nd, m = self.sizes
        s = rec[sc:].tolist()
        raw, iterations = int(s[S_RAW]), int(s[S_QP_ITER])
        residuals = Residuals(s[S_PRI], s[S_DUAL], s[S_GAP], s[S_SIGN])
        if self.solver_code == 0:
            claim, text = exitflag_claim(raw)
            if s[S_UPDATE_FAILED]:
                text = f"update {text}"
        else:
            claim, text = self.backend.claim(raw, iterations, False)
        found = s[S_FOUND] != 0.0
        return QPResult(
            rec[o["x"]:o["x"] + nd] if found else None, None,
            rec[o["z"]:o["z"] + m] if found and m else None,
            rec[o["z_box"]:o["z_box"] + nd] if found else None,
            classify(claim, residuals, self.tol), text, self.solver_name, self.tol,
            iterations, s[S_T_SETUP], s[S_T_QP], s[S_T_CHECK], s[S_OBJ], residuals,
            s[S_WARM] != 0.0, None, {"workspace": "compiled step"})

    def infeasible_result(self, reason: str) -> QPResult:
        """The result of a QP with a row no decision satisfies (never solved)."""
        return QPResult(None, None, None, None, Status.PRIMAL_INFEASIBLE,
                        f"trivially infeasible: {reason}", self.solver_name, self.tol)
