"""Real-time iteration on a general :class:`~nmpc_vpc.Problem` (docs/formulation.md §11.4).

The model is discretized (RK4 or Euler, or its own map) and linearized with CasADi
Jacobians along a plan ``(xbar, ubar)`` (the last successful plan shifted by one stage,
or the problem's initial guess); the prediction condenses the linearized dynamics,
carrying the plan's defects::

    dx_0 = wrap(x - xbar_0),  dx_{k+1} = A_k dx_k + B_k (w_k - ubar_k) + (F_k - xbar_{k+1})

The outputs and constraints are linearized along the plan too (Gauss-Newton: the cost
is the least-squares cost of the linearized outputs), so everything is affine in the
decision and the engine (:class:`nmpc_vpc.condensing.Condensed`) derives the QP.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import ModelError
from ..models.base import wrap_angle
from ..problem import Problem
from .base import Block, Formulation, Pieces


def _wrapped(v: ca.SX, indices: tuple[int, ...]) -> ca.SX:
    """``v`` with the entries ``indices`` wrapped to (-pi, pi]."""
    if not indices:
        return v
    return ca.vertcat(*[wrap_angle(v[i]) if i in indices else v[i]
                        for i in range(v.shape[0])])


class RTIFormulation(Formulation):
    """RTI transcription of a :class:`~nmpc_vpc.Problem` (see the module docstring)."""

    name = "rti"
    linearizes = True

    def __init__(self, problem: Problem) -> None:
        self.problem = pb = problem
        r = pb.resolved
        self.model = m = pb.model
        self.N, self.Nu, self.dt = r.N, r.Nu, r.dt
        self.nz = m.nx
        self.blocks = tuple(r.sources.values())  # the parameter groups, y_ref, y_ref_N
        self.input_lb, self.input_ub = r.input_lb, r.input_ub
        self.du_lb, self.du_ub = r.du_lb, r.du_ub
        self.input_rows = m.input_rows
        self.increment_weight = r.R
        # Simple bounds on what has them: the increments if they are bounded, else the
        # inputs (§3.1).
        bounded = np.isfinite(r.du_lb).any() or np.isfinite(r.du_ub).any()
        self.decision = "increments" if bounded else "inputs"
        self.heading = None
        self._np = int(r.p.numel())
        self._ny = int(r.y.numel())
        self.n_report = int(r.report.numel()) or self._ny
        # The model's parameters are among the problem's (checked by the Problem).
        F = m.step_function(r.dt, pb.discretization)(m.x, m.u, m.p)
        self._F = ca.Function("F", [m.x, m.u, r.p], [F])
        self._Fx = ca.Function("F_lin", [m.x, m.u, r.p],
                               [F, ca.jacobian(F, m.x), ca.jacobian(F, m.u)])
        self._Y = ca.Function("y_lin", [m.x, m.u, r.p],
                              [r.y, ca.jacobian(r.y, m.x), ca.jacobian(r.y, m.u)])
        self._u_ref = (None if r.input_reference is None
                       else ca.Function("u_ref", [r.p], [r.input_reference]))

    def key(self) -> str:
        return f"rti-{self.problem.key()}"

    def _split(self, pi: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        """``(p, y_ref, y_ref_N)`` of one stage's parameter vector."""
        n, ny = self._np, self._ny
        return pi[:n], pi[n:n + ny], pi[n + ny:]

    def pieces(self, x, w_prev, W, params, plan_x, plan_u) -> Pieces:
        pb, r, m = self.problem, self.problem.resolved, self.model
        N, nx, nu = self.N, m.nx, m.nu
        xbar = [plan_x[nx * k: nx * (k + 1)] for k in range(N + 1)]
        ubar = [plan_u[nu * k: nu * (k + 1)] for k in range(N)]
        angles = m.angle_states
        stage = [self._split(pi) for pi in params]
        dx = _wrapped(x - xbar[0], angles)
        DX = [dx]
        Z = [xbar[0] + dx]
        J = 0
        for k in range(N):
            p_k, yref_k, _ = stage[k]
            du = W[k] - ubar[k]
            yk, Cx, Cu = self._Y(xbar[k], ubar[k], p_k)
            res = _wrapped(yk - yref_k, r.angles) + Cx @ DX[k] + Cu @ du
            J = J + ca.bilin(_at(r.W, r.p, p_k), res, res)
            Fk, Ak, Bk = self._Fx(xbar[k], ubar[k], p_k)
            dx = Ak @ DX[k] + Bk @ du + (Fk - xbar[k + 1])
            DX.append(dx)
            Z.append(xbar[k + 1] + dx)
        p_N, _, yrefN = stage[N]
        if r.y_N is not None:
            YN = ca.Function("yN_lin", [m.x, r.p], [r.y_N, ca.jacobian(r.y_N, m.x)])
            yN, CN = YN(xbar[N], p_N)
            res = _wrapped(yN - yrefN, r.terminal_angles) + CN @ DX[N]
            J = J + ca.bilin(_at(r.W_N, r.p, p_N), res, res)
        blocks = []
        if r.state_lb is not None:
            blocks.append(Block(Z[1:], list(range(1, N + 1)), r.state_lb, r.state_ub,
                                pb.soft_state_bounds, tuple(pb.soft_penalty), "x"))
        for c in r.constraints:
            H = ca.Function("h", [m.x, m.u, r.p],
                            [c.expr, ca.jacobian(c.expr, m.x), ca.jacobian(c.expr, m.u)])
            exprs, stages = [], []
            if c.stages in ("path", "all"):
                uses_u = ca.depends_on(c.expr, m.u)
                for k in range(0 if uses_u else 1, N):  # x_0 is measured, not decided
                    hk, Hx, Hu = H(xbar[k], ubar[k], stage[k][0])
                    exprs.append(hk + Hx @ DX[k] + Hu @ (W[k] - ubar[k]))
                    stages.append(k)
            if c.stages in ("terminal", "all"):
                hN, Hx, _ = H(xbar[N], ca.DM.zeros(nu), p_N)
                exprs.append(hN + Hx @ DX[N])
                stages.append(N)
            if exprs:
                blocks.append(Block(exprs, stages, c.lower, c.upper, c.soft, c.penalty, c.name))
        if r.report.numel():
            report = ca.substitute(r.report, ca.vertcat(m.x, r.p), ca.vertcat(x, stage[0][0]))
        else:
            y0 = self._Y(x, w_prev, stage[0][0])[0]
            report = _wrapped(y0 - stage[0][1], r.angles)
        return Pieces(Z, list(W), J, blocks, report)

    # ------------------------------------------------------------------ Python side
    def initial_plan(self, x: np.ndarray, params: np.ndarray, u_prev: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        guess = self.problem.initial_guess
        N, nx, nu = self.N, self.model.nx, self.model.nu
        if guess is not None:
            plan_x, plan_u = (np.asarray(a, dtype=float) for a in guess(x, params, u_prev))
            if plan_x.shape != (N + 1, nx) or plan_u.shape != (N, nu) or not (
                    np.isfinite(plan_x).all() and np.isfinite(plan_u).all()):
                raise ModelError(f"Problem.initial_guess returned a plan of shapes "
                                 f"{plan_x.shape} and {plan_u.shape}; it must give finite "
                                 f"({N + 1}, {nx}) states and ({N}, {nu}) inputs.")
            return plan_x, plan_u
        plan_x, plan_u = np.zeros((N + 1, nx)), np.zeros((N, nu))
        plan_x[0] = x
        for k in range(N):
            p_k = params[k, :self._np]
            plan_u[k] = self.reference_input(params[k], u_prev)
            plan_x[k + 1] = np.asarray(self._F(plan_x[k], plan_u[k], p_k)).ravel()
        return plan_x, plan_u

    def reference_input(self, params0: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        if self._u_ref is None:
            return np.asarray(u_prev, dtype=float).copy()
        return np.asarray(self._u_ref(params0[:self._np])).ravel()


def _at(weight: ca.SX | ca.DM, p: ca.SX, p_k: ca.SX) -> ca.SX | ca.DM:
    """A weight at one stage's parameters (constant weights as they are)."""
    if isinstance(weight, ca.DM) or not ca.depends_on(weight, p):
        return weight
    return ca.substitute(weight, p, p_k)
