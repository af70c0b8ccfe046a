"""CasADi's real-time iteration on a general :class:`~nmpc_vpc.Problem`: the baseline of
the general-problem benchmark (``benchmarks/general_step.py``).

:class:`CasadiProblemRTI` states the problem nmpc-vpc's RTI solves as a
multiple-shooting NLP, with the same model discretization, outputs, weights, references,
stage parameters (the compiled-in ones computed inside the NLP from the time, as in
nmpc-vpc's build), bounds, constraints and slacks (one per soft entry, shared by the
stages, the same penalties); ``nlpsol("sqpmethod")`` does one full Gauss-Newton SQP
step per step (no line search, zero multipliers at its start) from the previous solution
shifted by one stage, evaluated through ``Function.buffer()`` (no per-call Python
overhead). The first step starts from the problem's initial plan, as nmpc-vpc does. Its
QP solver is CasADi's DAQP plugin by default: with it (and with qpOASES) the closed
loops equal nmpc-vpc's to 1e-8 on the cart-pole and the obstacles, which checks both
transcriptions; CasADi's own ``qrqp`` returned inputs outside their bounds (by up to
3 N on the cart-pole) on some steps, and OSQP's default accuracy moved the loop.
"""

from __future__ import annotations

from time import perf_counter
from typing import Any

import casadi as ca
import numpy as np

from ..formulations.rti import RTIFormulation
from ..models.base import wrap_angle
from ..problem import Problem

#: Quiet options of the QP solvers sqpmethod may call.
QPSOL_OPTIONS: dict[str, dict[str, Any]] = {
    "qrqp": {"print_iter": False, "print_header": False},
    "qpoases": {"printLevel": "none"},
    "osqp": {"osqp": {"verbose": False}},
    "hpipm": {},
    "daqp": {},
}


def _wrapped(v: Any, indices: tuple[int, ...]) -> Any:
    if not indices:
        return v
    return ca.vertcat(*[wrap_angle(v[i]) if i in indices else v[i]
                        for i in range(v.shape[0])])


def _weight(W: Any, p: ca.SX, p_k: Any) -> Any:
    return W if isinstance(W, ca.DM) or not ca.depends_on(W, p) else ca.substitute(W, p, p_k)


class CasadiProblemRTI:
    """One SQP iteration per step on a Problem (see the module docstring)."""

    name = "casadi-rti"

    def __init__(self, problem: Problem, qpsol: str = "daqp",
                 qpsol_options: dict[str, Any] | None = None) -> None:
        pb, r, m = problem, problem.resolved, problem.model
        self.problem = pb
        self.formulation = f = RTIFormulation(pb)
        N, Nu, nx, nu, P = r.N, r.Nu, m.nx, m.nu, f.n_params
        n_p, ny = int(r.p.numel()), int(r.y.numel())
        self.N, self.Nu, self.nx, self.nu, self.P = N, Nu, nx, nu, P
        X, U = ca.SX.sym("X", nx, N + 1), ca.SX.sym("U", nu, Nu)
        x0, u_prev, t = ca.SX.sym("x0", nx), ca.SX.sym("u_prev", nu), ca.SX.sym("t")
        given = ca.SX.sym("params", P * (N + 1))
        stage = [f.stage_vector(t + k * r.dt, given[P * k:P * (k + 1)]) for k in range(N + 1)]
        p_of = [s[:n_p] for s in stage]
        F = m.step_function(r.dt, pb.discretization)(m.x, m.u, m.p)
        Fk = ca.Function("F", [m.x, m.u, r.p], [F])
        Y = ca.Function("y", [m.x, m.u, r.p], [r.y])
        Uk = [U[:, min(k, Nu - 1)] for k in range(N)]
        J, g, lbg, ubg = 0, [X[:, 0] - x0], [np.zeros(nx)], [np.zeros(nx)]
        for k in range(N):
            res = _wrapped(Y(X[:, k], Uk[k], p_of[k]) - stage[k][n_p:n_p + ny], r.angles)
            J += ca.bilin(_weight(r.W, r.p, p_of[k]), res, res)
            g.append(X[:, k + 1] - Fk(X[:, k], Uk[k], p_of[k]))
            lbg.append(np.zeros(nx))
            ubg.append(np.zeros(nx))
        if r.y_N is not None:
            YN = ca.Function("yN", [m.x, r.p], [r.y_N])
            res = _wrapped(YN(X[:, N], p_of[N]) - stage[N][n_p + ny:], r.terminal_angles)
            J += ca.bilin(_weight(r.W_N, r.p, p_of[N]), res, res)
        du = [U[:, 0] - u_prev] + [U[:, k] - U[:, k - 1] for k in range(1, Nu)]
        R = ca.DM(r.R)
        for d in du:
            J += ca.bilin(R, d, d)
        if np.isfinite(r.du_lb).any() or np.isfinite(r.du_ub).any():
            for d in du:
                g.append(d)
                lbg.append(r.du_lb)
                ubg.append(r.du_ub)
        slacks: list[ca.SX] = []
        lbx_X = np.full((N + 1, nx), -np.inf)
        ubx_X = np.full((N + 1, nx), np.inf)

        def rows(exprs: list[Any], lo: np.ndarray, hi: np.ndarray, soft: bool,
                 penalty: tuple[float, float], name: str) -> Any:
            """``lo <= expr <= hi`` per expression, with one slack per bounded entry."""
            nonlocal J
            bounded = [i for i in range(lo.shape[0]) if np.isfinite(lo[i]) or np.isfinite(hi[i])]
            s = ca.SX.sym("s", len(bounded)) if soft and bounded else None
            if s is not None:
                slacks.append(s)
                J += penalty[0] * ca.sumsqr(s) + penalty[1] * ca.sum1(s)
            for e in exprs:
                for j, i in enumerate(bounded):
                    sl = s[j] if s is not None else 0
                    if np.isfinite(hi[i]):
                        g.append(e[i] - sl)
                        lbg.append([-np.inf])
                        ubg.append([hi[i]])
                    if np.isfinite(lo[i]):
                        g.append(e[i] + sl)
                        lbg.append([lo[i]])
                        ubg.append([np.inf])

        if r.state_lb is not None:
            if pb.soft_state_bounds:
                rows([X[:, k] for k in range(1, N + 1)], r.state_lb, r.state_ub, True,
                     tuple(pb.soft_penalty), "x")
            else:
                lbx_X[1:], ubx_X[1:] = r.state_lb, r.state_ub
        for c in r.constraints:
            H = ca.Function("h", [m.x, m.u, r.p], [c.expr])
            exprs = []
            if c.stages in ("path", "all"):
                first = 0 if ca.depends_on(c.expr, m.u) else 1
                exprs += [H(X[:, k], Uk[k], p_of[k]) for k in range(first, N)]
            if c.stages in ("terminal", "all"):
                exprs.append(H(X[:, N], ca.DM.zeros(nu), p_of[N]))
            rows(exprs, c.lower, c.upper, c.soft, c.penalty, c.name)
        S = ca.vertcat(*slacks) if slacks else ca.SX(0, 1)
        self.ns = int(S.shape[0])
        w = ca.vertcat(ca.vec(X), ca.vec(U), S)
        self.nlp = nlp = {"x": w, "p": ca.vertcat(x0, u_prev, t, given), "f": J,
                          "g": ca.vertcat(*g)}
        # One full step (no line search) of Gauss-Newton SQP: the multipliers are zero
        # at the start of each step, so the Lagrangian's Hessian is the cost's, which is
        # the Gauss-Newton one for outputs affine in (x, u) (as in both problems here).
        solver = ca.nlpsol("casadi_rti", "sqpmethod", nlp, {
            "qpsol": qpsol, "max_iter": 1, "max_iter_ls": 0,
            "print_time": False, "print_header": False,
            "print_iteration": False, "print_status": False, "error_on_fail": False,
            "qpsol_options": {"error_on_fail": False, **QPSOL_OPTIONS.get(qpsol, {}),
                              **(qpsol_options or {})}})
        self.solver = solver
        self._in = {n: np.zeros(solver.nnz_in(n)) for n in solver.name_in()}
        self._out = {n: np.zeros(solver.nnz_out(n)) for n in solver.name_out()}
        self._buf, self._trigger = solver.buffer()
        for i, n in enumerate(solver.name_in()):
            self._buf.set_arg(i, memoryview(self._in[n]))
        for i, n in enumerate(solver.name_out()):
            self._buf.set_res(i, memoryview(self._out[n]))
        lbu, ubu = np.tile(r.input_lb, Nu), np.tile(r.input_ub, Nu)
        # w = (X stage by stage, U stage by stage, slacks)
        self._in["lbx"][:] = np.concatenate([lbx_X.ravel(), lbu, np.zeros(self.ns)])
        self._in["ubx"][:] = np.concatenate([ubx_X.ravel(), ubu, np.full(self.ns, np.inf)])
        self._in["lbg"][:] = np.concatenate([np.ravel(a) for a in lbg])
        self._in["ubg"][:] = np.concatenate([np.ravel(a) for a in ubg])
        self.reset()

    def reset(self) -> None:
        """Forget the previous solution and input."""
        self._started = False
        self._u_prev = np.zeros(self.nu)

    def _complete(self, params: np.ndarray, t: float) -> np.ndarray:
        """``params`` with the compiled-in blocks evaluated at the stage times (what the
        NLP computes inside), for the first step's plan."""
        out, o = np.array(params, dtype=float).reshape(self.N + 1, self.P), 0
        times = (t + self.problem.sampling_period * np.arange(self.N + 1)).reshape(1, -1)
        for blk in self.formulation.blocks:
            if blk.function is not None:
                out[:, o:o + blk.size] = np.asarray(blk.function.map(self.N + 1)(times)).T
            o += blk.size
        return out

    def step(self, x: np.ndarray, t: float, params: np.ndarray
             ) -> tuple[np.ndarray, dict[str, Any]]:
        """One control step at ``x``, ``t`` with the stage parameters ``params``
        (``(N + 1, n_params)``; the compiled-in blocks are ignored): ``(u, info)``."""
        t0 = perf_counter()
        a, N, Nu, nx, nu = self._in, self.N, self.Nu, self.nx, self.nu
        nX = nx * (N + 1)
        if not self._started:
            plan_x, plan_u = self.formulation.initial_plan(x, self._complete(params, t),
                                                           self._u_prev)
            a["x0"][:nX] = plan_x.ravel()
            a["x0"][nX:nX + nu * Nu] = plan_u[:Nu].ravel()
            a["x0"][nX + nu * Nu:] = 0.0
            a["lam_x0"][:] = 0.0
            a["lam_g0"][:] = 0.0
            self._started = True
        else:  # the previous solution shifted by one stage, its multipliers kept
            w = self._out["x"]
            X, U = w[:nX].reshape(N + 1, nx), w[nX:nX + nu * Nu].reshape(Nu, nu)
            a["x0"][:nX] = np.vstack([X[1:], X[-1:]]).ravel()
            a["x0"][nX:nX + nu * Nu] = np.vstack([U[1:], U[-1:]]).ravel()
            a["x0"][nX + nu * Nu:] = w[nX + nu * Nu:]
        p = a["p"]
        p[:nx], p[nx:nx + nu], p[nx + nu] = x, self._u_prev, t
        p[nx + nu + 1:] = np.ravel(params)
        self._trigger()
        u = self._out["x"][nX:nX + nu].copy()
        ok = bool(np.isfinite(u).all())
        if not ok:  # never garbage to the plant: hold the previous input, start over
            u = self._u_prev.copy()
            self._started = False
        self._u_prev = u
        return u, {"success": ok, "time": perf_counter() - t0}
