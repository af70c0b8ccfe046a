"""Baseline NMPC controllers for the step-time comparison (``pip install nmpc-vpc[compare]``).

Each baseline solves the problem nmpc-vpc's ``"rti"`` formulation solves, on the same
model, reference, horizons, weights and limits:

- states ``X_0..X_N`` (multiple shooting, RK4 with the controller's ``dt``), inputs
  ``U_0..U_{Nu-1}`` held after ``Nu``;
- cost ``sum_{k=1..N} e_k' Q e_k + sum_k Du_k' R Du_k`` with ``e_k`` the pose error in
  the reference frame (heading wrapped), ``Du_0 = U_0 - u_prev``;
- input limits, increment limits; the reference computed inside the problem from the
  same CasADi curve.

``CasadiIpopt``: ``nlpsol("ipopt")``, the full NMPC, warm-started from the shifted
previous solution (primal and multipliers). ``CasadiRTI``: ``nlpsol("sqpmethod")`` with
one SQP iteration (``qrqp``) per step from the shifted previous solution, evaluated
through ``Function.buffer()``: the strongest CasADi baseline. ``DoMPC``: do-mpc's MPC on a
discrete-time model (the same RK4 step), the previous input carried as a state so that
increments can be limited; do-mpc has no control horizon, so it optimizes all ``N``
inputs.
"""

from __future__ import annotations

import math
import warnings
from time import perf_counter
from typing import Any

import casadi as ca
import numpy as np

from ..controller import NMPC
from ..models.base import integrate, wrap_angle
from ..models.error import rotation


class _Problem:
    """The shared problem data, read off a configured :class:`nmpc_vpc.NMPC`."""

    def __init__(self, ctrl: NMPC) -> None:
        s = ctrl.settings
        if ctrl.formulation != "rti" or s.terminal is not None or s.Ru is not None:
            raise ValueError("baselines reproduce the 'rti' problem without terminal cost or "
                             "Ru; configure the reference controller that way.")
        fn = getattr(ctrl.reference, "function", None)
        if fn is None:
            raise ValueError("baselines need a CasADi curve reference.")
        self.model, self.ref_fn = ctrl.model, fn
        self.N, self.Nu, self.dt = ctrl.N, ctrl.Nu, ctrl.dt
        self.Q, self.R = s.Q, s.R
        self.u_lb, self.u_ub = s.input_lb, s.input_ub
        self.du_lb, self.du_ub = s.du_lb, s.du_ub

    def pose_error(self, X: Any, ref: Any) -> Any:
        ix, iy, ith = self.model.pose
        d = ca.vertcat(X[ix] - ref[0], X[iy] - ref[1], wrap_angle(X[ith] - ref[2]))
        return rotation(ref[2]) @ d

    def stage_cost(self, X: Any, ref: Any) -> Any:
        e = self.pose_error(X, ref)
        return ca.bilin(ca.DM(self.Q), e, e)


class CasadiNLP:
    """Multiple-shooting NMPC as a CasADi NLP; base of the IPOPT and RTI baselines."""

    name = "casadi-nlp"

    def __init__(self, ctrl: NMPC, solver: str, options: dict[str, Any]) -> None:
        p = self.problem = _Problem(ctrl)
        m = p.model
        nx, nu, N, Nu = m.nx, m.nu, p.N, p.Nu
        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", nu, Nu)
        x0, u_prev, t0 = ca.SX.sym("x0", nx), ca.SX.sym("u_prev", nu), ca.SX.sym("t0")
        f = m.f
        J, g = 0, [X[:, 0] - x0]
        for k in range(N):
            uk = U[:, min(k, Nu - 1)]
            g.append(X[:, k + 1] - integrate(f, X[:, k], uk, p.dt, "rk4", 1))
            J += p.stage_cost(X[:, k + 1], p.ref_fn(t0 + (k + 1) * p.dt))
        du = [U[:, 0] - u_prev] + [U[:, k] - U[:, k - 1] for k in range(1, Nu)]
        for d in du:
            J += ca.bilin(ca.DM(p.R), d, d)
        g += du
        self._nx, self._nu = nx, nu
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        nlp = {"x": w, "p": ca.vertcat(x0, u_prev, t0), "f": J, "g": ca.vertcat(*g)}
        self.solver = ca.nlpsol(self.name.replace("-", "_"), solver, nlp, options)
        n_dyn = nx * (N + 1)
        self._lbx = np.concatenate([np.full(nx * (N + 1), -np.inf), np.tile(p.u_lb, Nu)])
        self._ubx = np.concatenate([np.full(nx * (N + 1), np.inf), np.tile(p.u_ub, Nu)])
        self._lbg = np.concatenate([np.zeros(n_dyn), np.tile(p.du_lb, Nu)])
        self._ubg = np.concatenate([np.zeros(n_dyn), np.tile(p.du_ub, Nu)])
        self._w = self._lam_x = self._lam_g = None
        self._u_prev = np.zeros(nu)
        self.N, self.Nu = N, Nu

    def reset(self) -> None:
        """Forget the previous solution and input."""
        self._w = self._lam_x = self._lam_g = None
        self._u_prev = np.zeros(self._nu)

    def _guess(self, x: np.ndarray, t: float) -> np.ndarray:
        nx, nu, N, Nu = self._nx, self._nu, self.N, self.Nu
        if self._w is None:  # first step: the reference trajectory, inputs at zero
            times = (t + self.problem.dt * np.arange(N + 1)).reshape(1, -1)
            ref = self.problem.ref_fn.map(N + 1)(times).full().T
            Xg = np.zeros((N + 1, nx))
            Xg[:, list(self.problem.model.pose)] = ref[:, :3]
            Xg[0] = x
            return np.concatenate([Xg.ravel(), np.zeros(nu * Nu)])
        X = self._w[:nx * (N + 1)].reshape(N + 1, nx)
        U = self._w[nx * (N + 1):].reshape(Nu, nu)
        X = np.vstack([X[1:], X[-1:]])  # shift by one step
        U = np.vstack([U[1:], U[-1:]])
        return np.concatenate([X.ravel(), U.ravel()])

    def _extract(self, w: np.ndarray) -> np.ndarray:
        nx, nu, N = self._nx, self._nu, self.N
        return w[nx * (N + 1): nx * (N + 1) + nu].copy()


class CasadiIpopt(CasadiNLP):
    """The full NMPC solved by IPOPT each step, warm-started."""

    name = "casadi-ipopt"

    def __init__(self, ctrl: NMPC) -> None:
        super().__init__(ctrl, "ipopt", {
            "print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
            "ipopt.warm_start_init_point": "yes", "ipopt.tol": 1e-8,
            "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
            "ipopt.mu_init": 1e-4})

    def step(self, x: np.ndarray, t: float) -> tuple[np.ndarray, dict[str, Any]]:
        """One control step: ``(u, info)``."""
        t0 = perf_counter()
        w0 = self._guess(x, t)
        args = {"x0": w0, "p": np.concatenate([x, self._u_prev, [t]]), "lbx": self._lbx,
                "ubx": self._ubx, "lbg": self._lbg, "ubg": self._ubg}
        if self._lam_x is not None:
            args["lam_x0"], args["lam_g0"] = self._lam_x, self._lam_g
        sol = self.solver(**args)
        w = sol["x"].full().ravel()
        ok = self.solver.stats()["success"]
        self._w, self._lam_x, self._lam_g = w, sol["lam_x"].full().ravel(), \
            sol["lam_g"].full().ravel()
        u = self._extract(w)
        self._u_prev = u
        return u, {"success": bool(ok), "time": perf_counter() - t0}


class CasadiRTI(CasadiNLP):
    """One SQP iteration (qrqp) per step from the shifted previous solution, through
    ``Function.buffer()``."""

    name = "casadi-rti"

    def __init__(self, ctrl: NMPC) -> None:
        super().__init__(ctrl, "sqpmethod", {
            "qpsol": "qrqp", "max_iter": 1, "print_time": False, "print_header": False,
            "print_iteration": False, "print_status": False, "error_on_fail": False,
            "qpsol_options": {"print_iter": False, "print_header": False,
                              "error_on_fail": False}})
        f = self.solver
        self._in = {name: np.zeros(f.nnz_in(name)) for name in f.name_in()}
        self._out = {name: np.zeros(f.nnz_out(name)) for name in f.name_out()}
        self._buf, self._trigger = f.buffer()
        for i, name in enumerate(f.name_in()):
            self._buf.set_arg(i, memoryview(self._in[name]))
        for i, name in enumerate(f.name_out()):
            self._buf.set_res(i, memoryview(self._out[name]))
        for key, val in (("lbx", self._lbx), ("ubx", self._ubx), ("lbg", self._lbg),
                         ("ubg", self._ubg)):
            self._in[key][:] = val

    def step(self, x: np.ndarray, t: float) -> tuple[np.ndarray, dict[str, Any]]:
        """One control step: ``(u, info)``."""
        t0 = perf_counter()
        a = self._in
        a["x0"][:] = self._guess(x, t)
        p = a["p"]
        p[:self._nx], p[self._nx:self._nx + self._nu], p[-1] = x, self._u_prev, t
        if self._lam_x is not None:
            a["lam_x0"][:], a["lam_g0"][:] = self._lam_x, self._lam_g
        self._trigger()
        o = self._out
        w = o["x"].copy()
        self._w, self._lam_x, self._lam_g = w, o["lam_x"].copy(), o["lam_g"].copy()
        u = self._extract(w)
        ok = bool(np.isfinite(u).all())
        if not ok:  # never garbage to the plant: hold the previous input
            u = self._u_prev.copy()
            self.reset()
        self._u_prev = u
        return u, {"success": ok, "time": perf_counter() - t0}


class DoMPC:
    """do-mpc's MPC on the same discrete-time model (IPOPT inside)."""

    name = "do-mpc"

    def __init__(self, ctrl: NMPC) -> None:
        with warnings.catch_warnings():
            # do-mpc warns about its optional extras at import, and calls numpy on casadi
            # values during setup (casadi#2959); neither concerns this use.
            warnings.simplefilter("ignore", UserWarning)
            warnings.simplefilter("ignore", FutureWarning)
            self._setup(ctrl)

    def _setup(self, ctrl: NMPC) -> None:
        import do_mpc

        p = self.problem = _Problem(ctrl)
        m = p.model
        model = do_mpc.model.Model("discrete")
        X = model.set_variable("_x", "X", shape=(m.nx, 1))
        u_last = model.set_variable("_x", "u_last", shape=(m.nu, 1))
        U = model.set_variable("_u", "U", shape=(m.nu, 1))
        ref = model.set_variable("_tvp", "ref", shape=(5, 1))
        model.set_rhs("X", integrate(m.f, X, U, p.dt, "rk4", 1))
        model.set_rhs("u_last", U)
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.set_param(n_horizon=p.N, t_step=p.dt, store_full_solution=False,
                      nlpsol_opts={"ipopt.print_level": 0, "ipopt.sb": "yes",
                                   "print_time": 0})
        mpc.settings.supress_ipopt_output()
        # do-mpc's lterm acts on the stage's state before the step: the error of x_k
        # against the reference of stage k, k = 0..N-1, and mterm on x_N.
        e = p.stage_cost(X, ref)
        mpc.set_objective(lterm=e, mterm=e)
        du = U - u_last
        mpc.set_nl_cons("du_up", du - ca.DM(p.du_ub), ub=0)
        mpc.set_nl_cons("du_low", ca.DM(p.du_lb) - du, ub=0)
        mpc.set_rterm(U=np.diag(p.R))
        mpc.bounds["lower", "_u", "U"] = p.u_lb
        mpc.bounds["upper", "_u", "U"] = p.u_ub
        tvp = mpc.get_tvp_template()
        ref_map = p.ref_fn

        def tvp_fun(t_now: float):
            for k in range(p.N + 1):
                tvp["_tvp", k, "ref"] = ref_map(t_now + k * p.dt).full().ravel()
            return tvp

        mpc.set_tvp_fun(tvp_fun)
        mpc.setup()
        self.mpc, self._nx, self._nu = mpc, m.nx, m.nu
        self._started = False
        self._u_prev = np.zeros(m.nu)

    def reset(self) -> None:
        """Forget the previous solution."""
        self._started = False

    def step(self, x: np.ndarray, t: float) -> tuple[np.ndarray, dict[str, Any]]:
        """One control step: ``(u, info)``."""
        t0 = perf_counter()
        mpc = self.mpc
        state = np.concatenate([x, self._u_prev if self._started else np.zeros(self._nu)])
        if not self._started:
            mpc.x0 = state
            mpc.set_initial_guess()
            self._started = True
        mpc.t0 = t
        u = np.asarray(mpc.make_step(state.reshape(-1, 1))).ravel()
        ok = bool(mpc.solver_stats["success"]) and np.isfinite(u).all()
        if not np.isfinite(u).all():
            u = self._u_prev.copy()
        self._u_prev = u
        return u, {"success": ok, "time": perf_counter() - t0}


BASELINES = {"do-mpc": DoMPC, "casadi-ipopt": CasadiIpopt, "casadi-rti": CasadiRTI}


def run_closed_loop(controller: Any, scenario, steps: int) -> dict[str, Any]:
    """Closed loop of a baseline (or an NMPC) on the scenario's plant: times and errors."""
    from ..models.error import tracking_error
    from ..simulate import plant_stepper

    model = scenario.model
    plant = plant_stepper(model, scenario.dt, "auto")
    x = scenario.x0.astype(float).copy()
    times, ok = np.zeros(steps), np.zeros(steps, bool)
    states = np.zeros((steps + 1, model.nx))
    states[0] = x
    inputs = np.zeros((steps, model.nu))
    for k in range(steps):
        t = k * scenario.dt
        t0 = perf_counter()
        u, info = controller.step(x, t)
        times[k] = perf_counter() - t0
        ok[k] = info["success"] if isinstance(info, dict) else info.result.success
        inputs[k] = u
        x = plant(x, u)
        states[k + 1] = x
    ref = scenario.reference.sample(scenario.dt * np.arange(steps + 1))
    err = tracking_error(states[:, list(model.pose)], ref[:, :3])
    pos = np.hypot(err[:, 0], err[:, 1])
    return {"step_time": times, "success": ok, "state": states, "input": inputs,
            "rmse_position": float(np.sqrt(np.mean(pos**2))),
            "final_position_error": float(pos[-1]),
            "max_position_error": float(pos.max()),
            "success_rate": float(ok.mean()) if steps else math.nan}
