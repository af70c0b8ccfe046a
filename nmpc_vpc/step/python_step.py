"""The control step in Python: the readable reference of what a step does (docs/formulation.md §5).

One function of :mod:`.core` at a time, the QP built by the build function and solved by
the configured :class:`~nmpc_vpc.Solver` (any registered back-end), the answer checked by
our residuals. The compiled step (:mod:`.compiled`) runs the same functions in one call.
"""

from __future__ import annotations

from time import perf_counter

import numpy as np

from ..condensing import Condensed
from ..formulations.base import Formulation
from ..solvers import QPResult, Solver, WarmStart
from .core import commit, formulation_input, linearization_plan, predict, shifted_warm_start
from .info import StepInfo
from .memory import StepMemory
from .policy import FallbackPolicy


class PythonStep:
    """The Python step of one controller.

    Parameters
    ----------
    problem : Formulation
        The controller's transcribed problem.
    condensed : Condensed
        Its build function and buffers.
    memory : StepMemory
        Its memory.
    policy : FallbackPolicy
        Its failure policy.
    sqp_iters : int
        QPs per step.

    Attributes
    ----------
    solver : Solver
        The QP solver (the controller swaps it).
    warm_start : bool
        Start each solve from the shifted last solution and its multipliers.
    reuse_workspace : bool
        Keep the solver's workspace between steps (False: set it up at every step).
    """

    def __init__(self, problem: Formulation, condensed: Condensed, memory: StepMemory,
                 policy: FallbackPolicy, sqp_iters: int, solver: Solver, warm_start: bool,
                 reuse_workspace: bool) -> None:
        self.problem, self.condensed, self.memory, self.policy = (problem, condensed, memory,
                                                                  policy)
        self.sqp_iters = sqp_iters
        self.solver, self.warm_start, self.reuse_workspace = solver, warm_start, reuse_workspace
        N, nx, nu, nd, m = problem.N, problem.model.nx, condensed.nu, condensed.n_dec, \
            condensed.n_rows
        self._heading = problem.heading
        self._linearizes = problem.linearizes
        out = condensed.output  # views of the build's buffers: fixed for its life
        self._z_free, self._u_free = out.z_free.reshape(-1), out.u_free.reshape(-1)
        # Preallocated per-step arrays: the linearization plan, the warm start.
        self._plan_x, self._plan_u = np.zeros((N + 1) * nx), np.zeros(N * nu)
        self._warm = WarmStart(np.zeros(nd))
        self._warm_z, self._warm_zb = np.zeros(m), np.zeros(nd)
        self._no_rows = np.zeros(0)

    def _warm_start(self) -> WarmStart | None:
        """The shifted last solution and its multipliers (§5.2), or None without one.
        One WarmStart and its arrays serve every step (no allocation)."""
        mem, ws = self.memory, self._warm
        if not (self.warm_start and mem.has_warm):
            return None
        c = self.condensed
        duals = shifted_warm_start(mem.array, mem.bounds, self.problem.Nu, c.nu,
                                   c.input_decision, ws.x, self._warm_z, self._warm_zb)
        ws.z = self._warm_z if duals and self._warm_z.size else None
        ws.z_box = self._warm_zb if duals else None
        return ws

    def __call__(self, x: np.ndarray, t: float, t0: float) -> tuple[np.ndarray, StepInfo]:
        """One step at the state ``x`` and time ``t`` (``t0``: its start on
        ``perf_counter``), the stage parameters written in the build's input."""
        N, nu, mem, c = self.problem.N, self.condensed.nu, self.memory, self.condensed
        plan_x = plan_u = None
        if self._linearizes:  # §11.4: linearize along the shifted plan
            plan_x, plan_u = self._plan_x, self._plan_u
            linearization_plan(mem.array, mem.bounds, N, plan_x, plan_u)
        warm = self._warm_start()
        build_time = solve_time = 0.0
        qp_iters = it = 0
        result: QPResult | None = None
        out = c.output
        for it in range(self.sqp_iters):
            tb = perf_counter()
            out = c.evaluate(x, mem.w_prev, t, None, plan_x, plan_u)
            ts = perf_counter()
            if not self.reuse_workspace:
                self.solver.reset()
            result = self.solver.solve(out.qp, warm)
            te = perf_counter()
            build_time += ts - tb
            solve_time += te - ts
            qp_iters += max(result.iterations, 0)
            if not result.success:
                break
            if it + 1 < self.sqp_iters:  # full-step SQP: relinearize along the iterate
                predict(self._z_free, out.z_jac, result.x, plan_x)
                predict(self._u_free, out.u_jac, result.x, plan_u)
        assert result is not None
        params0 = out.params[0]
        fallback = None
        if result.success:
            z_plan, u_plan = np.empty(self._z_free.size), np.empty(self._u_free.size)
            predict(self._z_free, out.z_jac, result.x, z_plan)
            predict(self._u_free, out.u_jac, result.x, u_plan)
            u = u_plan[:nu].copy()
            duals = result.z_box is not None and (result.z is not None or not mem.last_z.size)
            commit(mem.array, mem.bounds, z_plan, u_plan, result.x,
                   result.z if result.z is not None else self._no_rows,
                   result.z_box if duals else self._warm_zb, duals,
                   formulation_input(u, x, params0, self._heading))
        else:
            z_plan, u_plan = self._z_free.copy(), self._u_free.copy()
            u, fallback = self.policy.apply(mem, x, params0)
        total = perf_counter() - t0
        return u, StepInfo(t, u, result, fallback, build_time, solve_time,
                           total - build_time - solve_time, total, qp_iters, it + 1,
                           z_plan.reshape(N + 1, -1), u_plan.reshape(N, nu), out.report.copy())
