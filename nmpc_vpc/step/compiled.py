"""The compiled control step: build, solve, check and plan in one kernel call.

What it computes is docs/formulation.md §5 (§5.5 for this path).

On the paper's problem a control step is a few microseconds of arithmetic: the
CasADi-generated build (~2 us), a DAQP update and solve (~1-2 us), our KKT check
(~0.3 us). Run from Python as a sequence of calls, each converting its arguments and
allocating its results, the same step costs ten times that. :func:`step_kernel` runs it
as one numba kernel: it calls the build function's machine code, the solver's stage
(:mod:`.stage`) through its C entry points, our residual check, and the functions of
:mod:`.core` that the Python step (:mod:`.python_step`) calls one by one, and writes what
the step reports into one fresh record array. :class:`CompiledStep` sets it up and wraps
each record in a :class:`~.info.RecordStepInfo` that reads it when first asked.

It needs (:func:`unsupported_reason` says which is missing):

- the build function compiled to C (``codegen="auto"`` with a C compiler, or
  ``"jit"``) and numba (not disabled by ``NMPC_VPC_NO_JIT``);
- a solver with a stage (:data:`.stages.STAGES`) whose options it supports;
- the workspace kept between steps (``reuse_workspace=True``).

Layout. The kernel finds everything through ``ctx``, an int64 array of addresses,
sizes, flags and the memory's and record's block offsets (the ``CTX_*`` slots), built
once; the arrays it points at are owned by the :class:`CompiledStep`, the build function
(:class:`~nmpc_vpc.condensing.Condensed`), the stage and the memory, and never move.
"""

from __future__ import annotations

import itertools
import math
from time import perf_counter

import numpy as np

from .. import _native, kkt
from ..codegen import CFunction
from ..condensing import (
    BUILD_INPUTS,
    BUILD_OUTPUTS,
    IN_PLAN_U,
    IN_PLAN_X,
    IN_T,
    IN_W_PREV,
    IN_X,
    OUT_G,
    OUT_H,
    OUT_P,
    OUT_PARAMS,
    OUT_Q,
    OUT_REPORT,
    OUT_U_FREE,
    OUT_U_JAC,
    OUT_Z_FREE,
    OUT_Z_JAC,
    Condensed,
)
from ..errors import ModelError
from ..formulations.base import Formulation
from ..jit import HAVE_NUMBA, njit, refresh_stale_caches
from ..kkt import all_finite, certifies, dense_kkt, first_impossible
from ..qp import Residuals
from ..solvers import QPResult, RawSolution, SolverOptions, WarmStart
from ..solvers.result import assemble_result, checked_claim, infeasible_result
from ..solvers.solver import INFEASIBLE
from . import core, layout
from .core import (
    commit,
    copy_into,
    error_input,
    linearization_plan,
    predict,
    shifted_warm_start,
)
from .info import RecordStepInfo, StepInfo
from .layout import (
    FLAG_KERNEL,
    FLAG_PLAN,
    FLAG_WARM,
    MEM_FLAGS,
    MEM_W_PREV,
    MEMORY_BLOCKS,
    PLAN_SHIFT,
    REC_ERROR,
    REC_SCALARS,
    REC_U,
    REC_U_PLAN,
    REC_W,
    REC_X,
    REC_Z,
    REC_Z_BOX,
    REC_Z_PLAN,
    RECORD_BLOCKS,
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
    RS_T_CHECK,
    RS_T_QP,
    RS_T_SETUP,
    RS_T_SOLVE,
    RS_UPDATE_FAILED,
    RS_WARM,
    block,
    record_layout,
)
from .memory import StepMemory
from .policy import FallbackPolicy
from .stage import STAGE_RESTRUCTURED, STAGE_UPDATED, SetupFailed, Stage
from .stages import stage_class

if HAVE_NUMBA:
    from .._native import (
        call_casadi,
        call_i64_ptr_ptr,
        call_i64_ptr_ptr_i64_ptr_ptr,
        f64_array,
        f64_array2,
        i64_array,
        monotonic_ns,
    )

# ---------------------------------------------------------------- ctx slots
(
    # the build function, its argument and result pointer arrays, its work vectors
    CTX_BUILD, CTX_BUILD_ARGS, CTX_BUILD_RESULTS, CTX_BUILD_IW, CTX_BUILD_W,
    # the clock and its timespec; float parameters (CTX_PARAMS: PAR_*)
    CTX_CLOCK, CTX_CLOCK_BUF, CTX_PARAMS,
    # the decision's bounds; the stage-0 parameters the build used (for "paper", the
    # reference's row 0: x_r, y_r, theta_r, v_r, omega_r)
    CTX_LB, CTX_UB, CTX_PARAMS0,
    # sizes: state, input, formulation state, horizon, held inputs (Nu), decision, rows
    CTX_NX, CTX_NU, CTX_NZ, CTX_N, CTX_N_HELD, CTX_ND, CTX_M,
    # the report's size; flags: the heading's index for the "paper" formulation's input
    # map (-1: none), QPs per step, linearize along the plan ("rti"), warm-start on,
    # the decision is the inputs (not their increments)
    CTX_N_REPORT, CTX_HEADING, CTX_SQP, CTX_LINEARIZE, CTX_WARM, CTX_INPUTS,
    # the memory and its length
    CTX_MEM, CTX_MEM_LEN,
    # the stage: its two entry points, its context, whether it reads the warm start,
    # the warm-start buffer (x | z | z_box)
    CTX_STAGE_UPDATE, CTX_STAGE_SOLVE, CTX_STAGE, CTX_STAGE_WARM, CTX_WARM_BUF,
    # the step's id (CompiledStep.id), its record's length
    CTX_ID, CTX_REC_LEN,
    # block offsets of the memory, then of the record (layout.Layout.bounds)
    CTX_MEM_BOUNDS,
) = range(34)
CTX_REC_BOUNDS = CTX_MEM_BOUNDS + len(MEMORY_BLOCKS) + 1
CTX_LEN = CTX_REC_BOUNDS + len(RECORD_BLOCKS) + 1
N_BUILD_IN, N_BUILD_OUT = len(BUILD_INPUTS), len(BUILD_OUTPUTS)
PAR_TOL = 0
#: Ids of compiled steps (:attr:`CompiledStep.id`), never reused in a process.
_IDS = itertools.count(1)

#: Kernel return codes.
STEP_SOLVED, STEP_NOT_SOLVED, STEP_IMPOSSIBLE, STEP_RESTRUCTURED, STEP_BAD_STATE = range(5)
#: The kernel's argument types: exactly these, never recompiled (see load_step_kernel).
STEP_SIGNATURE = "int64(int64[::1], float64[::1], float64, float64[::1])"


# ---------------------------------------------------------------- the kernel
@njit(cache=True, nogil=True)
def now(ctx):  # pragma: no cover - compiled
    """Nanoseconds of the monotonic clock (``time.perf_counter``'s)."""
    return monotonic_ns(ctx[CTX_CLOCK], ctx[CTX_CLOCK_BUF])


@njit(cache=True, nogil=True)
def ready(ctx):  # pragma: no cover - compiled
    """Whether the step of context ``ctx`` may run the controller's next step by itself:
    the memory says this step is the controller's current one (``kernel_ready`` holds
    its id: set when the controller set it up, cleared when it drops it or resets), and
    a linearizing formulation has a plan to shift (else the controller makes one first).
    """
    mem = f64_array(ctx[CTX_MEM], ctx[CTX_MEM_LEN])
    flags = ctx[CTX_MEM_BOUNDS + MEM_FLAGS]
    if mem[flags + FLAG_KERNEL] != ctx[CTX_ID]:
        return False
    return ctx[CTX_LINEARIZE] == 0 or mem[flags + FLAG_PLAN] == PLAN_SHIFT


@njit(cache=True, nogil=True)
def step_kernel(ctx, x, t, rec):  # pragma: no cover - compiled
    """One control step (§5); returns a ``STEP_*`` code.

    Contract: ``rec`` is zeros on entry; nothing is written to the memory unless the QP
    is solved (the failure policy, in Python, updates it otherwise); a non-finite ``x``
    returns ``STEP_BAD_STATE`` before anything is written.
    """
    if not all_finite(x):
        return STEP_BAD_STATE
    nx, nu, nz, N, nd, m = (ctx[CTX_NX], ctx[CTX_NU], ctx[CTX_NZ], ctx[CTX_N], ctx[CTX_ND],
                            ctx[CTX_M])
    mem = f64_array(ctx[CTX_MEM], ctx[CTX_MEM_LEN])
    mb = ctx[CTX_MEM_BOUNDS:CTX_MEM_BOUNDS + len(MEMORY_BLOCKS) + 1]
    rb = ctx[CTX_REC_BOUNDS:CTX_REC_BOUNDS + len(RECORD_BLOCKS) + 1]
    sc = block(rec, rb, REC_SCALARS)
    tol = f64_array(ctx[CTX_PARAMS], 1)[PAR_TOL]
    # The build function's buffers.
    args = i64_array(ctx[CTX_BUILD_ARGS], N_BUILD_IN)
    res = i64_array(ctx[CTX_BUILD_RESULTS], N_BUILD_OUT)
    in_x, in_w = f64_array(args[IN_X], nx), f64_array(args[IN_W_PREV], nu)
    plan_x, plan_u = f64_array(args[IN_PLAN_X], (N + 1) * nx), f64_array(args[IN_PLAN_U], N * nu)
    P = f64_array2(res[OUT_P], nd, nd)
    q, h = f64_array(res[OUT_Q], nd), f64_array(res[OUT_H], m)
    G = f64_array2(res[OUT_G], m, nd)
    z_free = f64_array(res[OUT_Z_FREE], (N + 1) * nz)
    z_jac = f64_array2(res[OUT_Z_JAC], (N + 1) * nz, nd)
    u_free = f64_array(res[OUT_U_FREE], N * nu)
    u_jac = f64_array2(res[OUT_U_JAC], N * nu, nd)
    lb, ub = f64_array(ctx[CTX_LB], nd), f64_array(ctx[CTX_UB], nd)
    d, z, z_box = block(rec, rb, REC_X), block(rec, rb, REC_Z), block(rec, rb, REC_Z_BOX)
    # The warm start (§5.2), once for every SQP iteration, if the stage reads it.
    warm = f64_array(ctx[CTX_WARM_BUF], 2 * nd + m)
    warm_given = 0
    if ctx[CTX_STAGE_WARM] and ctx[CTX_WARM] and block(mem, mb, MEM_FLAGS)[FLAG_WARM] != 0.0:
        shifted_warm_start(mem, mb, ctx[CTX_N_HELD], nu, ctx[CTX_INPUTS], warm[:nd],
                           warm[nd:nd + m], warm[nd + m:])
        warm_given = 1
    code, it = STEP_NOT_SOLVED, 0
    for it in range(ctx[CTX_SQP]):
        ta = now(ctx)
        if ctx[CTX_LINEARIZE]:  # along the shifted plan, then the last iterate
            if it == 0:
                linearization_plan(mem, mb, N, plan_x, plan_u)
            else:
                predict(z_free, z_jac, d, plan_x)
                predict(u_free, u_jac, d, plan_u)
        copy_into(in_x, 0, x)
        copy_into(in_w, 0, block(mem, mb, MEM_W_PREV))
        f64_array(args[IN_T], 1)[0] = t
        # The generated SX code has no failing operation: its status is always 0.
        call_casadi(ctx[CTX_BUILD], ctx[CTX_BUILD_ARGS], ctx[CTX_BUILD_RESULTS],
                    ctx[CTX_BUILD_IW], ctx[CTX_BUILD_W])
        tb = now(ctx)
        sc[RS_T_BUILD] += (tb - ta) * 1e-9
        if first_impossible(h, lb, ub)[0] >= 0:  # no decision satisfies a row: no solve
            sc[RS_T_SOLVE] += (now(ctx) - tb) * 1e-9
            code = STEP_IMPOSSIBLE
            break
        flag = call_i64_ptr_ptr(ctx[CTX_STAGE_UPDATE], ctx[CTX_STAGE], sc.ctypes.data)
        t1 = now(ctx)
        if flag == STAGE_RESTRUCTURED:
            return STEP_RESTRUCTURED
        if flag == STAGE_UPDATED:
            call_i64_ptr_ptr_i64_ptr_ptr(ctx[CTX_STAGE_SOLVE], ctx[CTX_STAGE],
                                         warm.ctypes.data, warm_given, d.ctypes.data,
                                         sc.ctypes.data)
        tc = now(ctx)
        if sc[RS_FOUND] != 0.0:  # our check (§4)
            pri, du, gap, sg, obj, s_pri, s_du, s_gap, s_sg = dense_kkt(
                P, q, G, h, G[:0], q[:0], lb, ub, d, q[:0], z, z_box)
        else:
            pri, du, gap, sg, obj = math.inf, math.inf, math.inf, math.inf, math.nan
            s_pri = s_du = s_gap = s_sg = 1.0
        td = now(ctx)
        sc[RS_PRIMAL], sc[RS_DUAL], sc[RS_GAP], sc[RS_SIGN], sc[RS_OBJECTIVE] = (
            pri, du, gap, sg, obj)
        sc[RS_S_PRIMAL], sc[RS_S_DUAL], sc[RS_S_GAP], sc[RS_S_SIGN] = s_pri, s_du, s_gap, s_sg
        sc[RS_T_SOLVE] += (td - tb) * 1e-9
        sc[RS_ITER] += max(sc[RS_QP_ITER], 0.0)  # summed over SQP iterations
        sc[RS_T_SETUP], sc[RS_T_QP], sc[RS_T_CHECK] = ((t1 - tb) * 1e-9, (tc - t1) * 1e-9,
                                                       (td - tc) * 1e-9)
        if not certifies(pri, du, gap, sg, s_pri, s_du, s_gap, s_sg, tol):  # as classify()
            code = STEP_NOT_SOLVED
            break
        code = STEP_SOLVED
    z_plan, u_plan = block(rec, rb, REC_Z_PLAN), block(rec, rb, REC_U_PLAN)
    if code == STEP_SOLVED:
        predict(z_free, z_jac, d, z_plan)
        predict(u_free, u_jac, d, u_plan)
        u, w = block(rec, rb, REC_U), block(rec, rb, REC_W)
        copy_into(u, 0, u_plan[:nu])
        if ctx[CTX_HEADING] >= 0:
            error_input(u, x[ctx[CTX_HEADING]], f64_array(ctx[CTX_PARAMS0], 5), w)
        else:
            copy_into(w, 0, u)
        commit(mem, mb, z_plan, u_plan, d, z, z_box, True, w)
    else:  # the predictions at a zero decision, as the Python step reports
        copy_into(z_plan, 0, z_free)
        copy_into(u_plan, 0, u_free)
    copy_into(block(rec, rb, REC_ERROR), 0, f64_array(res[OUT_REPORT], ctx[CTX_N_REPORT]))
    sc[RS_SQP] = it + 1
    return code


if HAVE_NUMBA:  # the kernel compiles the code of these files into its own
    refresh_stale_caches(globals(), [__file__, core.__file__, layout.__file__, kkt.__file__,
                                     _native.__file__], "compiled_step")


def load_step_kernel():
    """The step kernel, compiled (or loaded from numba's disk cache) now, so that no
    step pays for it: about 5-10 s on the first use on a machine, 0.2-0.5 s from the
    cache. Any argument types other than :data:`STEP_SIGNATURE`'s then fail instead of
    recompiling inside a control loop (the controller passes exactly those)."""
    if not step_kernel.signatures:
        step_kernel.compile(STEP_SIGNATURE)
        step_kernel.disable_compile()
    return step_kernel


# ---------------------------------------------------------------- Python side
def unsupported_reason(condensed: Condensed, solver: str, options: SolverOptions,
                       reuse_workspace: bool) -> str | None:
    """Why a controller with this build function and solver cannot run the compiled
    step (None: it can)."""
    reason = _native.kernels_unavailable()
    if reason is not None:
        return reason
    if condensed.library is None:
        return (f"the build function is not compiled to C (codegen="
                f"{condensed.codegen!r}; 'auto' compiles it when a C compiler exists)")
    if not reuse_workspace:
        return "reuse_workspace=False sets the solver up at every step"
    cls = stage_class(solver)
    if cls is None:
        from .stages import STAGES

        return (f"solver {solver!r} has no compiled step (those with one: "
                f"{', '.join(STAGES)})")
    return cls.unsupported_reason(options)


def _addr(a: np.ndarray) -> int:
    return a.ctypes.data


class CompiledStep:
    """The compiled control step of one controller (see the module docstring).

    Parameters
    ----------
    problem : Formulation
        The controller's transcribed problem.
    condensed : Condensed
        Its build function (compiled to C) and buffers.
    memory : StepMemory
        Its memory: the first QP is built from the memory's state, and a warm start in
        it initializes the solver.
    policy : FallbackPolicy
        Its failure policy.
    solver : str
        The solver (with a stage); ``options``: its options.
    sqp_iters : int
        QPs per step.
    warm_start : bool
        Whether the solver starts from the shifted last solution (:meth:`set_warm_start`).
    x, t
        The state and time of the first step (the solver is set up on its QP; the
        stage parameters are those in the build's input).

    Attributes
    ----------
    ctx : ndarray of int64
        The kernel's context (the ``CTX_*`` slots).
    id : int
        This step's number in the process; the memory's ``kernel_ready`` flag holds it
        while this step may run the controller's next step by itself (:func:`ready`).

    Raises
    ------
    SetupFailed
        The solver could not be set up on that QP.
    """

    def __init__(self, problem: Formulation, condensed: Condensed, memory: StepMemory,
                 policy: FallbackPolicy, solver: str, options: SolverOptions,
                 sqp_iters: int, warm_start: bool, x: np.ndarray, t: float) -> None:
        c = condensed
        nd, m, N, nu, nz, nx = c.n_dec, c.n_rows, problem.N, c.nu, c.nz, problem.model.nx
        self.kernel = load_step_kernel()
        self.solver, self.tol = solver, options.tol
        self.condensed, self.memory, self.policy = c, memory, policy
        self._nu = nu
        assert len(c.inputs) == N_BUILD_IN and len(c.outputs) == N_BUILD_OUT
        self._build = CFunction(c.library, c.function.name(), c.inputs, c.outputs)
        self._timespec = np.zeros(2, dtype=np.int64)
        self._params = np.array([self.tol])
        self._warm = np.zeros(2 * nd + m)
        self.layout = record_layout(nu, nz, N, nd, m, problem.n_report)
        self._scalars = int(self.layout.bounds[REC_SCALARS])
        self._rec_len = self.layout.length
        self._sizes = (nu, nz, N, nd, m)
        heading = -1 if problem.heading is None else problem.heading
        ctx = np.zeros(CTX_LEN, dtype=np.int64)
        ctx[CTX_BUILD:CTX_PARAMS + 1] = [
            *self._build.slots, _native.clock_gettime_address(), _addr(self._timespec),
            _addr(self._params)]
        ctx[CTX_LB], ctx[CTX_UB] = _addr(c.lb), _addr(c.ub)
        ctx[CTX_PARAMS0] = _addr(c.outputs[OUT_PARAMS])
        ctx[CTX_NX:CTX_INPUTS + 1] = [nx, nu, nz, N, problem.Nu, nd, m, problem.n_report,
                                      heading, sqp_iters, problem.linearizes, warm_start,
                                      c.input_decision]
        ctx[CTX_MEM], ctx[CTX_MEM_LEN] = _addr(memory.array), memory.array.size
        ctx[CTX_MEM_BOUNDS:CTX_REC_BOUNDS] = memory.bounds
        ctx[CTX_REC_BOUNDS:CTX_LEN] = self.layout.bounds
        # The first QP (the solver is set up on it), built from Python as the Python
        # step builds it.
        plan_x = plan_u = None
        if problem.linearizes:
            plan_x, plan_u = np.empty((N + 1) * nx), np.empty(N * nu)
            linearization_plan(memory.array, memory.bounds, N, plan_x, plan_u)
        c.evaluate(x, memory.w_prev, t, None, plan_x, plan_u)
        warm = self._first_warm_start(problem.Nu) if warm_start else None
        cls = stage_class(solver)
        assert cls is not None  # unsupported_reason said so
        self.stage: Stage = cls(options, c.output.qp, warm)
        ctx[CTX_STAGE_UPDATE:CTX_WARM_BUF + 1] = [
            self.stage.update_callback.address, self.stage.solve_callback.address,
            _addr(self.stage.context), cls.uses_warm_start, _addr(self._warm)]
        self.id = next(_IDS)
        ctx[CTX_ID], ctx[CTX_REC_LEN] = self.id, self._rec_len
        self.ctx = ctx
        b = self._build
        #: ``(address, bytes)`` of every array the kernel reads or writes at a step but
        #: the record (a batch prefetches the next controller's: :mod:`.batched`).
        self.regions = np.array(
            [(_addr(a), a.nbytes) for a in (
                ctx, b.args, b.results, b.iw, b.w, *c.inputs, *c.outputs, c.lb, c.ub,
                memory.array, self._warm, self._params, self._timespec,
                *self.stage.arrays()) if a.nbytes], dtype=np.int64)

    def _first_warm_start(self, n_held: int) -> WarmStart | None:
        mem = self.memory
        if not mem.has_warm:
            return None
        nu, _, _, nd, m = self._sizes
        x, z, z_box = self._warm[:nd], self._warm[nd:nd + m], self._warm[nd + m:]
        duals = shifted_warm_start(mem.array, mem.bounds, n_held, nu,
                                   self.condensed.input_decision, x, z, z_box)
        return WarmStart(x.copy(), None, z.copy() if duals and m else None,
                         z_box.copy() if duals else None)

    def set_warm_start(self, on: bool) -> None:
        """Whether a stage that reads warm starts starts from the memory's shifted
        solution (DAQP's workspace keeps its active set either way, as in the Python
        step)."""
        self.ctx[CTX_WARM] = on

    # ------------------------------------------------------------------ a step
    def __call__(self, x: np.ndarray, t: float, t0: float
                 ) -> tuple[np.ndarray, StepInfo] | None:
        """One step (``t0``: its start on ``perf_counter``; the stage parameters are
        those in the build's input). None: the QP no longer fits the stage (set the
        compiled step up again; let the Python step take this one)."""
        rec = np.zeros(self._rec_len)  # what a caller keeps is never overwritten
        return self.finish(self.kernel(self.ctx, x, t, rec), x, t, t0, rec)

    @property
    def record_length(self) -> int:
        """Length of a step's record (what the kernel's ``rec`` argument must have)."""
        return self._rec_len

    def finish(self, code: int, x: np.ndarray, t: float, t0: float, rec: np.ndarray
               ) -> tuple[np.ndarray, StepInfo] | None:
        """The rest of a step after the kernel ran (a batch of controllers,
        :mod:`nmpc_vpc.batch`, runs the kernels together and then this, per controller).

        Parameters
        ----------
        code : int
            The kernel's return code (``STEP_*``).
        x : ndarray
            The state the kernel stepped from.
        t, t0 : float
            The step's time, and its start on ``perf_counter``.
        rec : ndarray
            The record the kernel wrote (zeros before the call).

        Returns
        -------
        tuple of (ndarray, StepInfo) or None
            The input and report (the failure policy's input when the QP was not
            solved), or None when the QP no longer fits the stage (as :meth:`__call__`).
        """
        if code == STEP_SOLVED:
            u = rec[:self._nu]  # the record starts with u
            return u, RecordStepInfo(t, u, None, perf_counter() - t0, self, rec)
        if code == STEP_BAD_STATE:
            raise ModelError(f"state {x!r} must be finite.")
        if code == STEP_RESTRUCTURED:
            return None
        out = self.condensed.output
        result = None
        if code == STEP_IMPOSSIBLE:
            result = infeasible_result(out.qp.trivially_infeasible() or "", self.solver,
                                       self.tol)
        else:  # an infeasibility claim is checked now, while the QP is still in the buffers
            status = self.stage.claim(int(rec[self._scalars + RS_RAW]), 0, False)[0]
            if status in INFEASIBLE:
                result = checked_claim(out.qp, self.result(rec))
        u, fallback = self.policy.apply(self.memory, x, out.params[0])
        return u, RecordStepInfo(t, u, fallback, perf_counter() - t0, self, rec, result)

    # ------------------------------------------------------------------ records
    def predictions(self, rec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(predicted_states, predicted_inputs)`` of a record (views)."""
        nu, nz, N, _, _ = self._sizes
        return (self.layout.view(rec, "z_plan").reshape(N + 1, nz),
                self.layout.view(rec, "u_plan").reshape(N, nu))

    def error(self, rec: np.ndarray) -> np.ndarray:
        """The report of a record (a view): the tracking error, or the output residual."""
        return self.layout.view(rec, "error")

    def scalar(self, rec: np.ndarray, index: int) -> float:
        """The record's scalar ``index`` (``RS_*``)."""
        return float(rec[self._scalars + index])

    def result(self, rec: np.ndarray) -> QPResult:
        """The :class:`~nmpc_vpc.QPResult` of a record (its arrays are views)."""
        v = self.layout.views(rec)
        s = v["scalars"].tolist()
        raw, iterations = int(s[RS_RAW]), int(s[RS_QP_ITER])
        claim, text = self.stage.claim(raw, iterations, s[RS_UPDATE_FAILED] != 0.0)
        found = s[RS_FOUND] != 0.0
        m = self._sizes[4]
        answer = RawSolution(v["x"] if found else None, None,
                             v["z"] if found and m else None, v["z_box"] if found else None,
                             claim, text, iterations, s[RS_WARM] != 0.0,
                             info={"workspace": "compiled step"})
        residuals = Residuals(s[RS_PRIMAL], s[RS_DUAL], s[RS_GAP], s[RS_SIGN], s[RS_S_PRIMAL],
                              s[RS_S_DUAL], s[RS_S_GAP], s[RS_S_SIGN])
        return assemble_result(answer, self.solver, self.tol, residuals, s[RS_OBJECTIVE],
                               s[RS_T_SETUP], s[RS_T_QP], s[RS_T_CHECK])


__all__ = ["STEP_SIGNATURE", "CompiledStep", "SetupFailed", "load_step_kernel", "now",
           "ready", "step_kernel", "unsupported_reason"]
