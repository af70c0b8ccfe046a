"""The control step on the stage-structured QP (docs/formulation.md §12.4).

What it does is the step of §5 with the QP of §12.1 in place of the condensed one:
shift the plan (:func:`.core.linearization_plan`), fill the :class:`~nmpc_vpc.ocp_qp.
OcpQP` at it (:meth:`~nmpc_vpc.formulations.ocp.OcpTranscription.build`), solve it, check
the answer with our residuals, and commit the new plan ``plan + (dx, du)``, or hand the
step to the failure policy. The solver is any registered back-end: one that solves the
structure itself (``"riccati"``) gets the OcpQP; any other gets it assembled sparse
(:meth:`~nmpc_vpc.ocp_qp.OcpQP.to_qp`), and its verdict is the Solver's own check of
that QP (the same residuals, §12.3). With ``"riccati"`` and the horizon function
compiled to C the whole step is one kernel call instead
(:class:`~.structured_compiled.CompiledStructuredStep`, §12.5), with the same results.
With a ``condensed_horizon`` the solver gets the QP partially condensed instead
(:class:`~nmpc_vpc.partial_condensing.PartialCondensing`, §12.8), and its solution is
expanded back to every stage.
"""

from __future__ import annotations

import dataclasses
import math
from time import perf_counter

import casadi as ca
import numpy as np

from ..errors import ModelError
from ..formulations.ocp import OcpTranscription
from ..models.base import wrap_angle
from ..ocp_build import OcpBuild
from ..ocp_qp import OcpQP
from ..partial_condensing import PartialCondensing, hidden_by_condensing
from ..solvers import QPResult, Solver, backend_class
from ..solvers.result import Status, classify, infeasible_result, not_finite_result
from .core import commit, linearization_plan
from .info import StepInfo
from .memory import StepMemory
from .parameters import StageParameters
from .policy import FallbackPolicy
from .structured_compiled import CompiledStructuredStep, unsupported_reason

#: A condensed QP solved again (:meth:`StructuredStep.refined`) gets ``tol`` times this
#: fraction of the smallest ratio of the original's scales to its own (the margin covers
#: the expansion's rounding), and never less than ``tol`` times REFINE_FLOOR.
REFINE_MARGIN = 0.5
REFINE_FLOOR = 1e-6


class StructuredStep:
    """The structured step of one controller.

    Parameters
    ----------
    ocp : OcpTranscription
        The problem's stage functions.
    memory : StepMemory
        The controller's memory (its plan in model coordinates; no warm start).
    policy : FallbackPolicy
        Its failure policy.
    parameters : StageParameters
        Its stage parameters (the values given; compiled-in blocks are computed inside
        the stage functions).
    solver : Solver
        The QP solver.
    sqp_iters : int
        QPs per step.
    codegen : {"auto", "jit", "buffer"}
        How the stage functions are evaluated (:class:`~nmpc_vpc.ocp_build.OcpBuild`).
    condensed_horizon : int, optional
        Solve the QP partially condensed into this many stages (§12.8); None: as it is.

    Attributes
    ----------
    qp : OcpQP
        The last step's QP (refilled in place every step).
    condensing : PartialCondensing or None
        The partial condensing, whose ``qp`` is then what the solver got.
    compiled : CompiledStructuredStep or None
        The compiled step, when :meth:`use_compiled` turned it on.
    """

    def __init__(self, ocp: OcpTranscription, memory: StepMemory, policy: FallbackPolicy,
                 parameters: StageParameters, solver: Solver, sqp_iters: int,
                 codegen: str = "auto", condensed_horizon: int | None = None) -> None:
        self.ocp, self.memory, self.policy, self.parameters = ocp, memory, policy, parameters
        self.solver, self.sqp_iters = solver, sqp_iters
        # The condensed step's switches, for the controller: no warm start here (the
        # interior-point solver does not take one), the workspace is the solver's.
        self.warm_start, self.reuse_workspace = False, True
        m = ocp.model
        N, nx, nu = ocp.N, m.nx, m.nu
        self.qp = OcpQP.zeros(N, ocp.nx, nu, ocp.ng)
        self.condensing: PartialCondensing | None = None
        self._refusal: QPResult | None = None
        if condensed_horizon is not None:
            try:
                self.condensing = PartialCondensing(N, ocp.nx, nu, ocp.ng, condensed_horizon)
            except ValueError as exc:
                raise ModelError(str(exc)) from None
        self._plan_x, self._plan_u = np.zeros((N + 1) * nx), np.zeros(N * nu)
        # The compiled build, bound to the plan and the given parameters (no copies).
        self.build = OcpBuild(ocp, self._plan_x, self._plan_u,
                              parameters.values.reshape(-1), codegen)
        self._report_fn = report_function(ocp)
        self._report = _buffered(self._report_fn, ocp)
        self._empty = np.zeros(0)
        self.compiled: CompiledStructuredStep | None = None

    def compiled_reason(self, solver: Solver) -> str | None:
        """Why steps with ``solver`` would not run compiled (None: they would)."""
        if self.condensing is not None:
            return "partial condensing (condensed_horizon) runs in the Python step"
        return unsupported_reason(self.build, solver)

    def use_compiled(self, on: bool) -> None:
        """Run the steps compiled (set up now, for the current solver), or in Python."""
        self.compiled = None
        if on:
            self.compiled = CompiledStructuredStep(
                self.build, self._report_fn, self.qp, self.memory, self.policy,
                self.parameters, self.solver, self.sqp_iters)

    def reset(self) -> None:
        """Forget the solver's state (the compiled step's too)."""
        self.solver.reset()
        if self.compiled is not None:
            self.compiled.reset()

    def condensed(self) -> OcpQP:
        """The QP the solver gets: :attr:`qp`, or with :attr:`condensing` its condensed
        QP (filled now), unless :attr:`qp` is refused first (a bound no point satisfies,
        bounds or data not finite: :meth:`solve` then answers as the Solver would; a
        nonconvex stage raises as the Solver's assembly does), which condensing would
        hide."""
        self._refusal = None
        if self.condensing is None:
            return self.qp
        qp = self.qp
        hidden = hidden_by_condensing(qp)
        if hidden is not None:
            answer = infeasible_result if hidden[0] == "infeasible" else not_finite_result
            self._refusal = answer(hidden[1], self.solver.name, self.solver.options.tol)
            return qp
        qp.check_convexity()
        return self.condensing.fill(qp)

    def solve(self, qp: OcpQP, same_horizon: bool = False
              ) -> tuple[QPResult, np.ndarray | None, np.ndarray | None]:
        """Solve ``qp`` (:meth:`condensed`; ``same_horizon``: a later QP of the step, see
        :meth:`Solver.solve <nmpc_vpc.solvers.Solver.solve>`): the result and, if it found
        a point, ``(dx, du)`` at every stage."""
        if self._refusal is not None:
            return self._refusal, None, None
        result = self.solver.solve(qp, same_horizon=same_horizon)
        if result.x is not None and self.condensing is not None:
            condensed = result
            result = self.original_result(condensed)
            if condensed.status == Status.SOLVED and result.status != Status.SOLVED:
                result = self.refined(qp, condensed, result)
        if result.x is None:
            return result, None, None
        dx, du = self.qp.solution_from(result.x)
        return result, dx, du

    def refined(self, qp: OcpQP, condensed: QPResult, original: QPResult) -> QPResult:
        """Solve the condensed QP ``qp`` again, at the tolerance the original's scales
        ask for, when its answer ``condensed`` passed its own check and not the
        original's (``original``, §12.8.2): a long block of unstable dynamics makes the
        condensed QP's scales larger than the original's, so that its check is the
        looser. The new answer is kept if the original's check certifies it."""
        tol = self.solver.options.tol
        c, o = condensed.residuals, original.residuals
        ratio = min(mine / theirs if theirs > 0.0 else math.inf for mine, theirs in (
            (o.primal_scale, c.primal_scale), (o.dual_scale, c.dual_scale),
            (o.gap_scale, c.gap_scale), (o.sign_scale, c.sign_scale)))
        tighter = tol * max(REFINE_FLOOR, min(1.0, REFINE_MARGIN * ratio))
        if tighter >= tol:  # the original's scales are the larger: no tighter answer
            return original
        solver = Solver(self.solver.name, backend_class(self.solver.name),
                        dataclasses.replace(self.solver.options, tol=tighter))
        again = solver.solve(qp)
        better = self.original_result(again, tol) if again.x is not None else again
        if better.status != Status.SOLVED:
            note = (f"solved again at tol = {tighter:.1e}: {again.status.value}, not "
                    "certified by the original's check either; the first answer kept")
            return dataclasses.replace(original, info={**original.info, "refined": note})
        info = {**better.info, "refined": f"solved again at tol = {tighter:.1e}: the "
                "condensed QP's first answer did not pass the original's check"}
        iterations = max(original.iterations, 0) + max(better.iterations, 0)
        return dataclasses.replace(better, tol=tol, iterations=iterations,
                                   solve_time=original.solve_time + better.solve_time,
                                   info=info)

    def original_result(self, result: QPResult, tol: float | None = None) -> QPResult:
        """The condensed QP's ``result`` as an answer of :attr:`qp` (§12.8.2): its point
        and multipliers expanded to every stage, judged by our check of :attr:`qp` at its
        own scales (a long block of unstable dynamics can make the condensed QP's scales
        so large that a point far from the minimizer passes its check); the condensed
        QP's residuals are kept in ``info["condensed_residuals"]``."""
        t0 = perf_counter()  # (the expansion is part of our check)
        full = self.condensing.expand_solution(self.qp, result.x, result.y, result.z,
                                               result.z_box)
        residuals, objective = self.qp.check(*full)
        # Re-judged only where the solver claimed a solution: a time limit the Solver
        # checked after the fact stays, and an unfinished solve (max_iter) is not promoted
        # on the original's check alone, whose scales can be loose (OSQP's max_iter point
        # on the fully condensed cart-pole passed it 1.9 away from the minimizer).
        status = classify(result.status, residuals, result.tol if tol is None else tol) \
            if result.status in (Status.SOLVED, Status.SOLVED_INACCURATE) else result.status
        info = {**result.info, "condensed_residuals": result.residuals,
                "condensed_horizon": self.condensing.horizon}
        return dataclasses.replace(result, x=full[0], y=full[1], z=full[2], z_box=full[3],
                                   status=status, residuals=residuals, objective=objective,
                                   check_time=result.check_time + perf_counter() - t0,
                                   info=info)

    def __call__(self, x: np.ndarray, t: float, t0: float) -> tuple[np.ndarray, StepInfo]:
        """One step at ``x``, ``t`` (``t0``: its start on ``perf_counter``)."""
        if self.compiled is not None:
            done = self.compiled(x, t, t0)
            if done is not None:
                return done  # (None: the rows still differ once made again; never seen)
        ocp, mem = self.ocp, self.memory
        N, nx, nu = ocp.N, ocp.model.nx, ocp.model.nu
        linearization_plan(mem.array, mem.bounds, N, self._plan_x, self._plan_u)
        plan_x = self._plan_x.reshape(N + 1, nx)
        plan_u = self._plan_u.reshape(N, nu)
        given = self.parameters.values
        error = self._report(x, mem.u_prev, t, given[0])  # with the input before the step
        build_time = solve_time = 0.0
        qp_iters = it = 0
        result: QPResult | None = None
        dx = du = None
        for it in range(self.sqp_iters):
            tb = perf_counter()
            self.build.build(x, mem.u_prev, t, self.qp)
            qp = self.condensed()
            ts = perf_counter()
            result, dx, du = self.solve(qp, same_horizon=it > 0)
            te = perf_counter()
            build_time += ts - tb
            solve_time += te - ts
            qp_iters += max(result.iterations, 0)
            if not result.success:
                break
            if it + 1 < self.sqp_iters:  # full-step SQP: relinearize along the iterate
                plan_x += dx[:, :nx]
                plan_u += du
        assert result is not None
        fallback = None
        if result.success:
            z_plan, u_plan = plan_x + dx[:, :nx], plan_u + du
            u = u_plan[0].copy()
            commit(mem.array, mem.bounds, z_plan.ravel(), u_plan.ravel(), self._empty,
                   self._empty, self._empty, False, u)
        else:
            z_plan, u_plan = plan_x.copy(), plan_u.copy()
            u, fallback = self.policy.apply(mem, x, self.parameters.at(t)[0])
        total = perf_counter() - t0
        return u, StepInfo(t, u, result, fallback, build_time, solve_time,
                           total - build_time - solve_time, total, qp_iters, it + 1,
                           z_plan, u_plan, error)


def report_function(ocp: OcpTranscription) -> ca.Function:
    """``(x, u_prev, t, given) -> report`` of the problem (what StepInfo.error shows)."""
    r, m, f = ocp.problem.resolved, ocp.model, ocp.rti
    x, u = ca.SX.sym("x", m.nx), ca.SX.sym("u", m.nu)
    t, given = ca.SX.sym("t"), ca.SX.sym("given", ocp.n_params)
    pv = f.stage_vector(t, given)
    n_p, ny = int(r.p.numel()), int(r.y.numel())
    p = pv[:n_p]
    if r.report.numel():
        rep = ca.substitute(r.report, ca.vertcat(m.x, r.p), ca.vertcat(x, p))
    else:
        y = ca.substitute(r.y, ca.vertcat(m.x, m.u, r.p), ca.vertcat(x, u, p))
        diff = y - pv[n_p:n_p + ny]
        rep = ca.vertcat(*[wrap_angle(diff[i]) if i in r.angles else diff[i]
                           for i in range(ny)]) if ny else ca.SX(0, 1)
    return ca.Function("report", [x, u, t, given], [ca.densify(rep)])  # one value each


def _buffered(fn: ca.Function, ocp: OcpTranscription):
    """:func:`report_function` as a Python callable, evaluated through
    ``Function.buffer()``: arrays bound once, no conversions per call."""
    m = ocp.model
    rep = fn.sparsity_out(0)
    args = [np.zeros(m.nx), np.zeros(m.nu), np.zeros(1), np.zeros(ocp.n_params)]
    out = np.zeros(int(rep.numel()))
    buf, trigger = fn.buffer()
    for i, a in enumerate(args):
        buf.set_arg(i, memoryview(a))
    buf.set_res(0, memoryview(out))

    def report(xv: np.ndarray, uv: np.ndarray, tv: float, gv: np.ndarray,
               _keep: object = buf) -> np.ndarray:  # (the buffer must outlive trigger)
        args[0][:], args[1][:], args[2][0], args[3][:] = xv, uv, tv, gv
        trigger()
        return out.copy()

    return report
