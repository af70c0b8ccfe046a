"""The structured control step in one kernel call (docs/formulation.md §12.5).

:func:`structured_step` is :class:`~nmpc_vpc.step.structured.StructuredStep`'s step,
compiled: it shifts the plan, evaluates the report and the horizon function (its
CasADi-generated C, through its address), fills the :class:`~nmpc_vpc.ocp_qp.OcpQP`
(:func:`~nmpc_vpc.ocp_build.fill`), solves it with the ``"riccati"`` kernels or the
stage-structured ``"vpcdnn"`` network (§12.7), whose last act is our residual check of
the answer (:func:`~nmpc_vpc.ocp_kkt.ocp_kkt_flat`), and
commits the plan, writing what the step reports into a record. Python is back only to
wrap the record (:mod:`.structured_compiled`), or to run the failure policy.

The solver is a C callback, found by its address in ``ctx``
(:func:`nmpc_vpc.step.structured_solve.solve_entry`, compiled for the QP's sizes and
solver), which reads the QP from ``ctx`` itself: so this kernel is one for every size and
solver, compiled once per machine (:func:`compile_kernel`), and never with the solver's
code. The step runs a copy of this module written under the cache directory
(:func:`nmpc_vpc.step.structured_compiled.step_kernel`, :mod:`nmpc_vpc.sized`: a copy is
named by the digest of its text and its imports', and stamped once compiled); the
package's module holds the constants, and the helpers the solvers' callbacks call.

Everything is found through ``ctx``, an int64 array: sizes and switches (the ``C_*``
slots), the memory's and the record's block offsets, then four numbers per array
(address and up to three dimensions) for each array of :data:`ARRAY_KINDS`, in that
order. The arrays are owned by the Python side and never move.
"""

from __future__ import annotations

import math

from nmpc_vpc._native import (
    b1_array,
    b1_array2,
    call_casadi,
    call_void_ptr_ptr,
    f64_array,
    f64_array2,
    f64_array3,
    i64_array,
    i64_array2,
    monotonic_ns,
)
from nmpc_vpc.jit import HAVE_NUMBA, guard_caches, njit, refresh_stale_caches
from nmpc_vpc.kkt import all_finite, certifies
from nmpc_vpc.ocp_build import fill
from nmpc_vpc.ocp_kkt import bound_facts
from nmpc_vpc.solvers.riccati_kernels import NOT_CONVEX, NOT_FINITE, SOLVED, WRONG_SIZES
from nmpc_vpc.solvers.riccati_workspace import NetworkWorkspace, Workspace
from nmpc_vpc.step.core import commit, copy_into, linearization_plan
from nmpc_vpc.step.layout import (
    MEM_U_PREV,
    MEMORY_BLOCKS,
    RS_DUAL,
    RS_FOUND,
    RS_GAP,
    RS_ITER,
    RS_OBJECTIVE,
    RS_PRIMAL,
    RS_QP_ITER,
    RS_RAW,
    RS_S_DUAL,
    RS_S_GAP,
    RS_S_PRIMAL,
    RS_S_SIGN,
    RS_SIGN,
    RS_SQP,
    RS_T_BUILD,
    RS_T_QP,
    RS_T_SOLVE,
    RS_WARM,
    block,
)

#: Whether this module is the copy the step runs (see the module docstring).
COPY = False  # @copy

# ---------------------------------------------------------------- ctx
(
    # sizes: horizon, model states, QP states (with the previous input), inputs, given
    # parameters per stage, the report's size, the inequality rows of to_qp
    C_N, C_NXM, C_NX, C_NU, C_NP, C_NREP, C_M,
    # QPs per step; the solver's iterations, ALM steps, shift / use its multipliers
    # after a solved QP (RiccatiSettings)
    C_SQP, C_MAX_ITER, C_ALM_STEPS, C_SHIFT, C_WARM,
    # float parameters (P_*), the clock and its timespec
    C_PARAMS, C_CLOCK, C_CLOCK_BUF,
    # the horizon function: address, argument and result pointer arrays, work vectors
    C_HORIZON, C_H_ARGS, C_H_RES, C_H_IW, C_H_W,
    # the report function, likewise
    C_REPORT, C_R_ARGS, C_R_RES, C_R_IW, C_R_W,
    # the memory and its length
    C_MEM, C_MEM_LEN,
    # the QP solver's callback (structured_solve.solve_entry, for the QP's sizes and
    # solver), and this context's own address, which the callback is given
    C_SOLVER, C_SELF,
) = range(29)
C_MEM_BOUNDS = 29
C_REC_BOUNDS = C_MEM_BOUNDS + len(MEMORY_BLOCKS) + 1
#: Float parameters: the solver's tolerance, its first ALM penalty, the sample time,
#: whether the last solve was solved (its multipliers start the next one).
P_TOL, P_RHO, P_DT, P_SOLVED = range(4)

#: Blocks of the record: the input, the predictions, the QP's answer in
#: :meth:`OcpQP.to_qp`'s layout (``x``, dynamics multipliers ``y``, ``z``, ``z_box``),
#: the report, scalars (:data:`nmpc_vpc.step.layout.RECORD_SCALARS`, then the riccati
#: kernels' own: :data:`SCALARS`).
RECORD_BLOCKS = ("u", "z_plan", "u_plan", "x", "y", "z", "z_box", "error", "scalars")
(R_U, R_Z_PLAN, R_U_PLAN, R_X, R_Y, R_Z, R_Z_BOX, R_ERROR, R_SCALARS) = range(9)
C_ARRAYS = C_REC_BOUNDS + len(RECORD_BLOCKS) + 1

#: The arrays, in ctx order, with their kinds (f: float64, b: bool, i: int64; then the
#: dimensions): the OcpQP's fields; fill's constants (ocp_build.ocp_constants); the
#: horizon function's outputs and inputs; the report function's inputs and output; the
#: layout; the answer's vectors and our residuals of it; the structure the layout was
#: made for (which sides of the rows are finite, which rows are soft); the riccati
#: workspace's fields; the network's workspace and parameters (unused by the riccati
#: kernels); the exchange vector of the step and its solver (IO_*).
ARRAY_KINDS = (
    "f3 f3 f2 f3 f3 f3 f2 f2 f2 f2 f2 f2 f3 f3 f2 f2 b2 f2 f2 "
    "f1 f1 f1 f1 b1 i1 f1 f1 f1 b1 f2 b1 f1 f1 b1 f2 f2 f1 f1 "
    + "f1 " * 15 + "f1 " * 4 + "f1 " * 5 + "i2 " * 4 + "f1 " * 5 + "b2 " * 3 +
    "f2 f2 f2 f3 f2 f2 f2 f3 " + "f1 " * 12 + "f3 f3 f3 f2 f2 f3 f2 f3 f3 f2 f2 f2 f2 f3 f3 "
    "f2 f2 f1 f2 f2 f2 f2 f1 f1 f1 i1 "
    "f2 f2 f3 f2 f1 f2 f1 f2 f2 f3 f2 f1 f1 f1 f1 f1 f2 f2 f1 f1").split()
A_QP, A_CONST, A_OUT, A_IN, A_REP, A_LAYOUT, A_SOL, A_ROWS, A_WS, A_NET, A_NPAR, A_IO = (
    0, 19, 38, 53, 57, 62, 66, 71, 74, 120, 138, 139)
CTX_LEN = C_ARRAYS + 4 * len(ARRAY_KINDS)

#: The exchange vector of the step and its solver callback: the settings it solves with,
#: then the six numbers the solver returns (IO_RET stays negative if it did not return).
(IO_TOL, IO_MAX_ITER, IO_ALM_STEPS, IO_RHO, IO_SHIFT, IO_WARM,
 IO_RET, IO_ALM_CODE, IO_NEWTON, IO_IPM, IO_RHO_OUT, IO_MU) = range(12)
IO_LEN = 12

#: Scalars after the common ones: the riccati kernels' return values.
SCALARS = ("alm_code", "newton_steps", "ipm_iterations", "rho", "mu")

#: Kernel return codes (those of the condensed step, :mod:`nmpc_vpc.step.compiled`).
STEP_SOLVED, STEP_NOT_SOLVED, STEP_IMPOSSIBLE, STEP_RESTRUCTURED, STEP_BAD_STATE = range(5)
#: Its argument types (compiled for exactly these).
SIGNATURE = "int64(int64[::1], float64[::1], float64, float64[::1])"


@njit(cache=True, nogil=True, inline="always")
def _f1(ctx, i):  # pragma: no cover - compiled
    o = C_ARRAYS + 4 * i
    return f64_array(ctx[o], ctx[o + 1])


@njit(cache=True, nogil=True, inline="always")
def _f2(ctx, i):  # pragma: no cover - compiled
    o = C_ARRAYS + 4 * i
    return f64_array2(ctx[o], ctx[o + 1], ctx[o + 2])


@njit(cache=True, nogil=True, inline="always")
def _f3(ctx, i):  # pragma: no cover - compiled
    o = C_ARRAYS + 4 * i
    return f64_array3(ctx[o], ctx[o + 1], ctx[o + 2], ctx[o + 3])


@njit(cache=True, nogil=True, inline="always")
def _b1(ctx, i):  # pragma: no cover - compiled
    o = C_ARRAYS + 4 * i
    return b1_array(ctx[o], ctx[o + 1])


@njit(cache=True, nogil=True, inline="always")
def _b2(ctx, i):  # pragma: no cover - compiled
    o = C_ARRAYS + 4 * i
    return b1_array2(ctx[o], ctx[o + 1], ctx[o + 2])


@njit(cache=True, nogil=True, inline="always")
def _i1(ctx, i):  # pragma: no cover - compiled
    o = C_ARRAYS + 4 * i
    return i64_array(ctx[o], ctx[o + 1])


@njit(cache=True, nogil=True, inline="always")
def _i2(ctx, i):  # pragma: no cover - compiled
    o = C_ARRAYS + 4 * i
    return i64_array2(ctx[o], ctx[o + 1], ctx[o + 2])


@njit(cache=True, nogil=True, inline="always")
def qp_of(ctx):  # pragma: no cover - compiled
    """The OcpQP's arrays, in :data:`~.structured_compiled.QP_FIELDS`' order."""
    q0 = A_QP
    return (_f3(ctx, q0), _f3(ctx, q0 + 1), _f2(ctx, q0 + 2), _f3(ctx, q0 + 3),
            _f3(ctx, q0 + 4), _f3(ctx, q0 + 5), _f2(ctx, q0 + 6), _f2(ctx, q0 + 7),
            _f2(ctx, q0 + 8), _f2(ctx, q0 + 9), _f2(ctx, q0 + 10), _f2(ctx, q0 + 11),
            _f3(ctx, q0 + 12), _f3(ctx, q0 + 13), _f2(ctx, q0 + 14), _f2(ctx, q0 + 15),
            _b2(ctx, q0 + 16), _f2(ctx, q0 + 17), _f2(ctx, q0 + 18))


@njit(cache=True, nogil=True, inline="always")
def layout_of(ctx):  # pragma: no cover - compiled
    """The answer's layout (:meth:`OcpQP.layout`'s ``x, u, sl, su``)."""
    return (_i2(ctx, A_LAYOUT), _i2(ctx, A_LAYOUT + 1), _i2(ctx, A_LAYOUT + 2),
            _i2(ctx, A_LAYOUT + 3))


@njit(cache=True, nogil=True, inline="always")
def solution_of(ctx):  # pragma: no cover - compiled
    """The answer's vectors ``v, y, z, z_box`` and our nine residuals of it."""
    return (_f1(ctx, A_SOL), _f1(ctx, A_SOL + 1), _f1(ctx, A_SOL + 2), _f1(ctx, A_SOL + 3),
            _f1(ctx, A_SOL + 4))


@njit(cache=True, nogil=True, inline="always")
def vector_of(ctx, i):  # pragma: no cover - compiled
    """The ``i``-th array of ctx, a vector (kind ``f1``)."""
    return _f1(ctx, i)


@njit(cache=True, nogil=True)
def workspace_of(ctx):  # pragma: no cover - compiled
    """The riccati workspace (its fields in Workspace's order, kinds as ARRAY_KINDS)."""
    w = A_WS
    return Workspace(
        _f2(ctx, w), _f2(ctx, w + 1), _f2(ctx, w + 2), _f3(ctx, w + 3), _f2(ctx, w + 4),
        _f2(ctx, w + 5), _f2(ctx, w + 6), _f3(ctx, w + 7), _f1(ctx, w + 8), _f1(ctx, w + 9),
        _f1(ctx, w + 10), _f1(ctx, w + 11), _f1(ctx, w + 12), _f1(ctx, w + 13),
        _f1(ctx, w + 14), _f1(ctx, w + 15), _f1(ctx, w + 16), _f1(ctx, w + 17),
        _f1(ctx, w + 18), _f1(ctx, w + 19), _f3(ctx, w + 20), _f3(ctx, w + 21),
        _f3(ctx, w + 22), _f2(ctx, w + 23), _f2(ctx, w + 24), _f3(ctx, w + 25),
        _f2(ctx, w + 26), _f3(ctx, w + 27), _f3(ctx, w + 28), _f2(ctx, w + 29),
        _f2(ctx, w + 30), _f2(ctx, w + 31), _f2(ctx, w + 32), _f3(ctx, w + 33),
        _f3(ctx, w + 34), _f2(ctx, w + 35), _f2(ctx, w + 36), _f1(ctx, w + 37),
        _f2(ctx, w + 38), _f2(ctx, w + 39), _f2(ctx, w + 40), _f2(ctx, w + 41),
        _f1(ctx, w + 42), _f1(ctx, w + 43), _f1(ctx, w + 44), _i1(ctx, w + 45))


@njit(cache=True, nogil=True)
def network_workspace_of(ctx):  # pragma: no cover - compiled
    """The network's workspace (its fields in NetworkWorkspace's order)."""
    w = A_NET
    return NetworkWorkspace(
        _f2(ctx, w), _f2(ctx, w + 1), _f3(ctx, w + 2), _f2(ctx, w + 3), _f1(ctx, w + 4),
        _f2(ctx, w + 5), _f1(ctx, w + 6), _f2(ctx, w + 7), _f2(ctx, w + 8), _f3(ctx, w + 9),
        _f2(ctx, w + 10), _f1(ctx, w + 11), _f1(ctx, w + 12), _f1(ctx, w + 13),
        _f1(ctx, w + 14), _f1(ctx, w + 15), _f2(ctx, w + 16), _f2(ctx, w + 17))


@njit(cache=True, nogil=True)
def _same_structure(lg, ug, soft, finite_lg, finite_ug, soft0):  # pragma: no cover
    """Whether the rows' finite sides and soft rows are those the layout was made for."""
    for k in range(lg.shape[0]):
        for i in range(lg.shape[1]):
            if (math.isfinite(lg[k, i]) != finite_lg[k, i]
                    or math.isfinite(ug[k, i]) != finite_ug[k, i] or soft[k, i] != soft0[k, i]):
                return False
    return True


@njit(cache=True, nogil=True)
def _now(ctx):  # pragma: no cover - compiled
    return monotonic_ns(ctx[C_CLOCK], ctx[C_CLOCK_BUF])


@njit(cache=True, nogil=True)
def structured_step(ctx, x, t, rec):  # pragma: no cover - compiled
    """One control step (§12.5); returns a ``STEP_*`` code.

    Contract, as the condensed kernel's: ``rec`` is zeros on entry; the memory is
    written only when the QP is solved (the failure policy, in Python, updates it
    otherwise); a non-finite ``x`` returns ``STEP_BAD_STATE`` before anything is written.
    """
    if not all_finite(x):
        return STEP_BAD_STATE
    N, nxm, nu, npar = ctx[C_N], ctx[C_NXM], ctx[C_NU], ctx[C_NP]
    par = f64_array(ctx[C_PARAMS], 4)
    tol, dt = par[P_TOL], par[P_DT]
    mem = f64_array(ctx[C_MEM], ctx[C_MEM_LEN])
    mb = ctx[C_MEM_BOUNDS:C_MEM_BOUNDS + len(MEMORY_BLOCKS) + 1]
    rb = ctx[C_REC_BOUNDS:C_REC_BOUNDS + len(RECORD_BLOCKS) + 1]
    sc = block(rec, rb, R_SCALARS)
    ns = sc.shape[0] - len(SCALARS)  # the riccati scalars follow the common ones
    A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs = qp_of(ctx)
    plan_x, plan_u, times, given = (_f1(ctx, A_IN), _f1(ctx, A_IN + 1), _f1(ctx, A_IN + 2),
                                    _f1(ctx, A_IN + 3))
    xi, ui = layout_of(ctx)[:2]
    v, y, z, zb, kkt = solution_of(ctx)
    io = _f1(ctx, A_IO)
    u_prev = block(mem, mb, MEM_U_PREV)
    linearization_plan(mem, mb, N, plan_x, plan_u)
    # The report, with the input before the step (as StructuredStep reports it).
    rx, ru, rt, rg = _f1(ctx, A_REP), _f1(ctx, A_REP + 1), _f1(ctx, A_REP + 2), _f1(ctx, A_REP + 3)
    copy_into(rx, 0, x)
    copy_into(ru, 0, u_prev)
    rt[0] = t
    for i in range(npar):
        rg[i] = given[i]
    call_casadi(ctx[C_REPORT], ctx[C_R_ARGS], ctx[C_R_RES], ctx[C_R_IW], ctx[C_R_W])
    copy_into(block(rec, rb, R_ERROR), 0, _f1(ctx, A_REP + 4))
    code, it, found = STEP_NOT_SOLVED, 0, False
    for it in range(ctx[C_SQP]):
        ta = _now(ctx)
        for k in range(N + 1):  # the stage times (OcpBuild.evaluate's arithmetic)
            times[k] = dt * k + t
        call_casadi(ctx[C_HORIZON], ctx[C_H_ARGS], ctx[C_H_RES], ctx[C_H_IW], ctx[C_H_W])
        o, c = A_OUT, A_CONST
        fill(_f1(ctx, o), _f1(ctx, o + 1), _f1(ctx, o + 2), _f1(ctx, o + 3), _f1(ctx, o + 4),
             _f1(ctx, o + 5), _f1(ctx, o + 6), _f1(ctx, o + 7), _f1(ctx, o + 8),
             _f1(ctx, o + 9), _f1(ctx, o + 10), _f1(ctx, o + 11), _f1(ctx, o + 12),
             _f1(ctx, o + 13), _f1(ctx, o + 14),
             _f1(ctx, c), _f1(ctx, c + 1), _f1(ctx, c + 2), _f1(ctx, c + 3), _b1(ctx, c + 4),
             _i1(ctx, c + 5), _f1(ctx, c + 6), _f1(ctx, c + 7), _f1(ctx, c + 8),
             _b1(ctx, c + 9), _f2(ctx, c + 10), _b1(ctx, c + 11), _f1(ctx, c + 12),
             _f1(ctx, c + 13), _b1(ctx, c + 14), _f2(ctx, c + 15), _f2(ctx, c + 16),
             _f1(ctx, c + 17), _f1(ctx, c + 18),
             x, u_prev, plan_x, plan_u,
             A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs)
        tb = _now(ctx)
        sc[RS_T_BUILD] += (tb - ta) * 1e-9
        if not _same_structure(lg, ug, soft, _b2(ctx, A_ROWS), _b2(ctx, A_ROWS + 1),
                               _b2(ctx, A_ROWS + 2)):
            return STEP_RESTRUCTURED  # (a row not finite at this plan, or at the last)
        if bound_facts(lbx, ubx, lbu, ubu, lg, ug)[0] != 0:  # no point satisfies a bound
            code = STEP_IMPOSSIBLE
            break
        before = par[P_SOLVED] != 0.0
        shift = before and ctx[C_SHIFT] != 0 and it == 0  # (later QPs: the same horizon)
        warm = before and ctx[C_WARM] != 0
        # the solver, through its callback (structured_solve.solve_entry): the settings
        # in, its six return values out
        io[IO_TOL], io[IO_MAX_ITER], io[IO_ALM_STEPS] = tol, ctx[C_MAX_ITER], ctx[C_ALM_STEPS]
        io[IO_RHO] = par[P_RHO]
        io[IO_SHIFT], io[IO_WARM] = 1.0 if shift else 0.0, 1.0 if warm else 0.0
        # (what a callback that raised leaves: no answer, no steps, the settings' rho)
        io[IO_RET], io[IO_ALM_CODE], io[IO_NEWTON], io[IO_IPM] = -1.0, -1.0, 0.0, -1.0
        io[IO_RHO_OUT], io[IO_MU] = par[P_RHO], math.nan
        call_void_ptr_ptr(ctx[C_SOLVER], ctx[C_SELF], ctx[C_ARRAYS + 4 * A_IO])
        if io[IO_RET] < 0.0:  # it raised (numba reports it on stderr): no answer
            ret = NOT_FINITE
        else:
            ret = int(io[IO_RET])
        alm_code, newton, ipm = int(io[IO_ALM_CODE]), int(io[IO_NEWTON]), int(io[IO_IPM])
        rho, mu = io[IO_RHO_OUT], io[IO_MU]
        par[P_SOLVED] = 1.0 if ret == SOLVED else 0.0
        tc = _now(ctx)
        found = not (ret == NOT_CONVEX or ret == NOT_FINITE or ret == WRONG_SIZES)
        iters = newton + max(ipm, 0)
        sc[RS_RAW], sc[RS_QP_ITER], sc[RS_FOUND] = ret, iters, 1.0 if found else 0.0
        sc[RS_WARM] = 1.0 if before else 0.0
        sc[ns], sc[ns + 1], sc[ns + 2], sc[ns + 3], sc[ns + 4] = alm_code, newton, ipm, rho, mu
        sc[RS_T_SOLVE] += (tc - tb) * 1e-9  # the check included: the kernels' last act
        sc[RS_T_QP] = (tc - tb) * 1e-9
        sc[RS_ITER] += iters
        if not found or not certifies(kkt[0], kkt[1], kkt[2], kkt[3], kkt[5], kkt[6],
                                      kkt[7], kkt[8], tol):
            code = STEP_NOT_SOLVED
            break
        code = STEP_SOLVED
        if it + 1 < ctx[C_SQP]:  # full-step SQP: relinearize along the iterate
            for k in range(N + 1):
                for i in range(nxm):
                    plan_x[k * nxm + i] += v[xi[k, i]]
            for k in range(N):
                for i in range(nu):
                    plan_u[k * nu + i] += v[ui[k, i]]
    if found:  # our residuals of the last QP's answer (OcpQP.check's order)
        sc[RS_PRIMAL], sc[RS_DUAL], sc[RS_GAP], sc[RS_SIGN] = kkt[0], kkt[1], kkt[2], kkt[3]
        sc[RS_OBJECTIVE] = kkt[4]
        sc[RS_S_PRIMAL], sc[RS_S_DUAL], sc[RS_S_GAP], sc[RS_S_SIGN] = (kkt[5], kkt[6],
                                                                      kkt[7], kkt[8])
    else:
        sc[RS_PRIMAL] = sc[RS_DUAL] = sc[RS_GAP] = sc[RS_SIGN] = math.inf
        sc[RS_S_PRIMAL] = sc[RS_S_DUAL] = sc[RS_S_GAP] = sc[RS_S_SIGN] = 1.0
        sc[RS_OBJECTIVE] = math.nan
    sc[RS_SQP] = it + 1
    z_plan, u_plan = block(rec, rb, R_Z_PLAN), block(rec, rb, R_U_PLAN)
    for k in range(N + 1):
        for i in range(nxm):
            z_plan[k * nxm + i] = plan_x[k * nxm + i] + (v[xi[k, i]] if code == STEP_SOLVED
                                                         else 0.0)
    for k in range(N):
        for i in range(nu):
            u_plan[k * nu + i] = plan_u[k * nu + i] + (v[ui[k, i]] if code == STEP_SOLVED
                                                       else 0.0)
    if found:  # the answer, for the record
        copy_into(block(rec, rb, R_X), 0, v)
        copy_into(block(rec, rb, R_Y), 0, y)
        copy_into(block(rec, rb, R_Z), 0, z)
        copy_into(block(rec, rb, R_Z_BOX), 0, zb)
    if code == STEP_SOLVED:
        u = block(rec, rb, R_U)
        copy_into(u, 0, u_plan[:nu])
        commit(mem, mb, z_plan, u_plan, v[:0], v[:0], v[:0], False, u)
    return code


def compile_kernel() -> None:
    """Compile :func:`structured_step` (or load it from numba's cache): what a helper
    process runs while its caller compiles a solver (§12.6)."""
    structured_step.compile(SIGNATURE)


if HAVE_NUMBA and COPY:  # named by its sources' digest: never stale, maybe damaged
    guard_caches(globals())
elif HAVE_NUMBA:  # the package's helpers, which compile their imports' code into theirs
    from nmpc_vpc import _native, kkt, ocp_build, ocp_kkt
    from nmpc_vpc.solvers import riccati_kernels, riccati_workspace
    from nmpc_vpc.step import core, layout

    refresh_stale_caches(globals(), [__file__, ocp_build.__file__, ocp_kkt.__file__,
                                     kkt.__file__, core.__file__, layout.__file__,
                                     _native.__file__, riccati_workspace.__file__,
                                     riccati_kernels.__file__], "structured_step")
