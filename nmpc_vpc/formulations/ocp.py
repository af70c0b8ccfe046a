"""Real-time iteration on a general Problem as a stage-structured QP (docs/formulation.md §12).

The condensed transcription (:mod:`.rti`) writes the whole horizon as one symbolic
expression: its build function, and the time to compile it, grow like ``N^2`` or worse,
and its dense QP costs ``O((N nu)^3)`` to factor. This one keeps the stages apart. One
CasADi function of one stage, compiled once whatever ``N`` is, gives the linearization
of the dynamics, the Gauss-Newton blocks of the cost and the linearized constraints at
that stage's plan point; evaluated ``N`` times per step, it fills an
:class:`~nmpc_vpc.ocp_qp.OcpQP` in the deviations ``dx_k = x_k - xbar_k``,
``du_k = u_k - ubar_k`` from the plan (§12.1), for a solver that uses the structure (the
Riccati interior-point method) or, assembled sparse, any other.

Input increments (their weights or bounds) couple neighbouring stages; they are kept
stage-wise by augmenting the state with the previous input, ``(x_k, v_k)`` with
``v_{k+1} = u_k`` and ``v_0 = u_prev`` (§12.1). The control horizon is the full horizon.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import ModelError
from ..models.base import wrap_angle
from ..ocp_qp import OcpQP
from ..problem import Problem
from .rti import RTIFormulation


def _wrapped(v: ca.SX, indices: tuple[int, ...]) -> ca.SX:
    if not indices:
        return v
    return ca.vertcat(*[wrap_angle(v[i]) if i in indices else v[i]
                        for i in range(v.shape[0])])


def _weight(W: ca.SX | ca.DM, p: ca.SX, p_k: ca.SX) -> ca.SX | ca.DM:
    if isinstance(W, ca.DM) or not ca.depends_on(W, p):
        return W
    return ca.substitute(W, p, p_k)


class OcpTranscription:
    """A Problem's real-time iteration as stage-structured QPs (see the module docstring).

    Attributes
    ----------
    problem : Problem
    rti : RTIFormulation
        The condensed transcription of the same problem: its stage-parameter blocks, its
        initial plan and reference input are this one's too.
    nx, nu, ng : int
        The QP's stage sizes (``nx`` includes the previous input when increments are
        weighted or bounded).
    augmented : bool
        Whether the state carries the previous input.
    stage, terminal : casadi.Function
        The stage functions (see :meth:`stage_function`).
    """

    name = "rti"

    def __init__(self, problem: Problem) -> None:
        self.problem = pb = problem
        r, m = pb.resolved, pb.model
        if r.Nu != r.N:
            raise ModelError(f"the structured QP needs the full control horizon (Nu = N = "
                             f"{r.N}; the problem has Nu = {r.Nu}): give "
                             "Problem.control_horizon = None, or use the condensed QP "
                             "(qp_form='condensed', without condensed_horizon).")
        self.rti = f = RTIFormulation(pb)
        self.N, self.dt = r.N, r.dt
        self.blocks, self.n_params = f.blocks, f.n_params
        self.model = m
        self.increment = bool(np.any(r.R)) or bool(
            np.isfinite(r.du_lb).any() or np.isfinite(r.du_ub).any())
        self.augmented = self.increment
        self.nx = m.nx + (m.nu if self.augmented else 0)
        self.nu = m.nu
        self.path, self.term = [], []  # (constraint, its rows) at stages < N and at N
        for c in r.constraints:
            if c.stages in ("path", "all"):
                self.path.append(c)
            if c.stages in ("terminal", "all"):
                self.term.append(c)
        self.n_path = sum(int(c.expr.numel()) for c in self.path)
        self.n_term = sum(int(c.expr.numel()) for c in self.term)
        self.soft_states = r.state_lb is not None and pb.soft_state_bounds
        self.n_inc = m.nu if np.isfinite(r.du_lb).any() or np.isfinite(r.du_ub).any() else 0
        n_sx = m.nx if self.soft_states else 0
        # General rows per stage: the path constraints, the soft state bounds, the
        # increment bounds (terminal rows share the path rows' slots).
        self.ng = max(self.n_path, self.n_term) + n_sx + self.n_inc
        self.stage, self.terminal = self.stage_function(), self.terminal_function()

    # ------------------------------------------------------------------ symbolic
    def stage_function(self) -> ca.Function:
        """``(xbar, ubar, xbar_next, t, given) -> (A, B, b, Q, S, R, q, r, h, Hx, Hu)``:
        one stage ``k < N`` at its plan point (model state and input), the parameters
        from the stage's time and its slice of the given ones (the compiled-in blocks
        computed inside, as in the condensed build); the cost blocks are Gauss-Newton:
        ``Q = 2 C'WC``, ``S = 2 D'WC``, ``R = 2 D'WD``, ``q = 2 C'W res``,
        ``r = 2 D'W res`` of the output residual ``res = wrap(y - y_ref)`` with ``C``,
        ``D`` its Jacobians; ``h``, ``Hx``, ``Hu`` the path constraints' values and
        Jacobians (model coordinates; the augmentation is numeric)."""
        pb, r, m, f = self.problem, self.problem.resolved, self.model, self.rti
        xb, ub, xn = ca.SX.sym("xbar", m.nx), ca.SX.sym("ubar", m.nu), ca.SX.sym("xnext", m.nx)
        t, given = ca.SX.sym("t"), ca.SX.sym("given", self.n_params)
        pv = f.stage_vector(t, given)
        n_p, ny = int(r.p.numel()), int(r.y.numel())
        p, yref = pv[:n_p], pv[n_p:n_p + ny]
        F = ca.substitute(m.step_function(r.dt, pb.discretization)(m.x, m.u, m.p),
                          ca.vertcat(m.x, m.u, r.p), ca.vertcat(xb, ub, p))
        A, B = ca.jacobian(F, xb), ca.jacobian(F, ub)
        y = ca.substitute(r.y, ca.vertcat(m.x, m.u, r.p), ca.vertcat(xb, ub, p))
        res = _wrapped(y - yref, r.angles)
        C, D = ca.jacobian(y, xb), ca.jacobian(y, ub)
        W = _weight(r.W, r.p, p)
        WC, WD = ca.mtimes(W, C), ca.mtimes(W, D)
        h = ca.vertcat(*[c.expr for c in self.path]) if self.path else ca.SX(0, 1)
        h = ca.substitute(h, ca.vertcat(m.x, m.u, r.p), ca.vertcat(xb, ub, p))
        outs = [A, B, F - xn, 2 * C.T @ WC, 2 * D.T @ WC, 2 * D.T @ WD, 2 * WC.T @ res,
                2 * WD.T @ res, h, ca.jacobian(h, xb), ca.jacobian(h, ub)]
        names = ["A", "B", "b", "Q", "S", "R", "q", "r", "h", "Hx", "Hu"]
        return ca.Function("ocp_stage", [xb, ub, xn, t, given], [ca.densify(o) for o in outs],
                           ["xbar", "ubar", "xbar_next", "t", "given"], names, {"cse": True})

    def terminal_function(self) -> ca.Function:
        """``(xbar, t, given) -> (Q, q, h, Hx)`` at stage ``N``: the terminal cost's
        Gauss-Newton blocks and the terminal constraints (model coordinates)."""
        r, m, f = self.problem.resolved, self.model, self.rti
        xb = ca.SX.sym("xbar", m.nx)
        t, given = ca.SX.sym("t"), ca.SX.sym("given", self.n_params)
        pv = f.stage_vector(t, given)
        n_p, ny = int(r.p.numel()), int(r.y.numel())
        p, yrefN = pv[:n_p], pv[n_p + ny:]
        if r.y_N is not None:
            yN = ca.substitute(r.y_N, ca.vertcat(m.x, r.p), ca.vertcat(xb, p))
            res = _wrapped(yN - yrefN, r.terminal_angles)
            C = ca.jacobian(yN, xb)
            WC = ca.mtimes(_weight(r.W_N, r.p, p), C)
            Q, q = 2 * C.T @ WC, 2 * WC.T @ res
        else:
            Q, q = ca.DM.zeros(m.nx, m.nx), ca.DM.zeros(m.nx)
        h = ca.vertcat(*[c.expr for c in self.term]) if self.term else ca.SX(0, 1)
        h = ca.substitute(h, ca.vertcat(m.x, m.u, r.p), ca.vertcat(xb, ca.DM.zeros(m.nu), p))
        outs = [Q, q, h, ca.jacobian(h, xb)]
        return ca.Function("ocp_terminal", [xb, t, given], [ca.densify(o) for o in outs],
                           ["xbar", "t", "given"], ["Q", "q", "h", "Hx"], {"cse": True})

    # ------------------------------------------------------------------ numeric
    def build(self, x: np.ndarray, u_prev: np.ndarray, t: float, params: np.ndarray,
              plan_x: np.ndarray, plan_u: np.ndarray, out: OcpQP | None = None) -> OcpQP:
        """The OcpQP of one step (in Python; the compiled step does the same): at the
        measured state ``x`` with the previous input ``u_prev``, time ``t``, stage
        parameters ``params`` ``(N + 1, n_params)`` and plan ``(N + 1, nx)``,
        ``(N, nu)`` (model coordinates)."""
        pb, r, m = self.problem, self.problem.resolved, self.model
        N, nxm, nu = self.N, m.nx, m.nu
        qp = out if out is not None else OcpQP.zeros(N, self.nx, nu, self.ng)
        times = t + self.dt * np.arange(N + 1)
        st = self.stage.map(N)(plan_x[:N].T, plan_u.T, plan_x[1:].T, times[:N].reshape(1, -1),
                               params[:N].T)
        A, B, b, Q, S, R, q, rr, h, Hx, Hu = (np.asarray(a) for a in st)
        for k in range(N):  # (a mapped function returns its stages side by side)
            qp.A[k, :nxm, :nxm] = A[:, k * nxm:(k + 1) * nxm]
            qp.B[k, :nxm] = B[:, k * nu:(k + 1) * nu]
            qp.b[k, :nxm] = b[:, k]
            qp.Q[k, :nxm, :nxm] = Q[:, k * nxm:(k + 1) * nxm]
            qp.S[k, :, :nxm] = S[:, k * nxm:(k + 1) * nxm]
            qp.R[k] = R[:, k * nu:(k + 1) * nu]
            qp.q[k, :nxm], qp.r[k] = q[:, k], rr[:, k]
        QN, qN, hN, HxN = (np.asarray(a) for a in self.terminal(plan_x[N], times[N], params[N]))
        qp.Q[N, :nxm, :nxm], qp.q[N, :nxm] = QN, qN.ravel()
        # Initial state: fixed (angles taken nearest the plan, §1.6).
        dx0 = np.asarray(x, dtype=float) - plan_x[0]
        angles = list(m.angle_states)
        dx0[angles] = wrap_angle(dx0[angles])
        qp.lbx[:] = -np.inf
        qp.ubx[:] = np.inf
        qp.lbx[0, :nxm] = qp.ubx[0, :nxm] = dx0
        # Input bounds around the plan.
        qp.lbu[:] = r.input_lb - plan_u
        qp.ubu[:] = r.input_ub - plan_u
        # State bounds: hard as boxes on x_1..x_N, soft as general rows.
        g = 0
        qp.C[:] = 0.0
        qp.D[:] = 0.0
        qp.lg[:] = -np.inf
        qp.ug[:] = np.inf
        qp.soft[:] = False
        if r.state_lb is not None:
            lo, hi = r.state_lb - plan_x[1:], r.state_ub - plan_x[1:]
            if not self.soft_states:
                qp.lbx[1:, :nxm], qp.ubx[1:, :nxm] = lo, hi
        # Path constraints (a state-only row does not apply at stage 0: measured state).
        n_path = self.n_path
        if n_path:
            uses_u = np.concatenate([np.full(int(c.expr.numel()), bool(ca.depends_on(
                c.expr, m.u))) for c in self.path])
            lo_c = np.concatenate([c.lower for c in self.path])
            hi_c = np.concatenate([c.upper for c in self.path])
            soft_c = np.concatenate([np.full(int(c.expr.numel()), c.soft) for c in self.path])
            pen = np.concatenate([np.tile(c.penalty, (int(c.expr.numel()), 1))
                                  for c in self.path])
            for k in range(N):
                qp.C[k, :n_path, :nxm] = Hx[:, k * nxm:(k + 1) * nxm]
                qp.D[k, :n_path] = Hu[:, k * nu:(k + 1) * nu]
                rows = np.ones(n_path, bool) if k else uses_u
                qp.lg[k, :n_path] = np.where(rows, lo_c - h[:, k], -np.inf)
                qp.ug[k, :n_path] = np.where(rows, hi_c - h[:, k], np.inf)
                qp.soft[k, :n_path] = soft_c & rows
                qp.Zs[k, :n_path], qp.zs[k, :n_path] = 2 * pen[:, 0], pen[:, 1]
        if self.n_term:
            nt = self.n_term
            lo_t = np.concatenate([c.lower for c in self.term])
            hi_t = np.concatenate([c.upper for c in self.term])
            qp.C[N, :nt, :nxm] = HxN
            qp.lg[N, :nt], qp.ug[N, :nt] = lo_t - hN.ravel(), hi_t - hN.ravel()
            qp.soft[N, :nt] = np.concatenate([np.full(int(c.expr.numel()), c.soft)
                                              for c in self.term])
            pen = np.concatenate([np.tile(c.penalty, (int(c.expr.numel()), 1))
                                  for c in self.term])
            qp.Zs[N, :nt], qp.zs[N, :nt] = 2 * pen[:, 0], pen[:, 1]
        g = max(self.n_path, self.n_term)
        if self.soft_states:
            for k in range(1, N + 1):
                qp.C[k, g:g + nxm, :nxm] = np.eye(nxm)
                qp.lg[k, g:g + nxm], qp.ug[k, g:g + nxm] = lo[k - 1], hi[k - 1]
                qp.soft[k, g:g + nxm] = np.isfinite(lo[k - 1]) | np.isfinite(hi[k - 1])
                qp.Zs[k, g:g + nxm] = 2 * pb.soft_penalty[0]
                qp.zs[k, g:g + nxm] = pb.soft_penalty[1]
            g += nxm
        if self.augmented:  # the previous input v_k as states nxm..nxm+nu
            v = np.vstack([u_prev, plan_u[:-1]])  # its plan: v_0 = u_prev, v_{k+1} = ubar_k
            gap = plan_u - v  # ubar_k - vbar_k
            Rd = np.asarray(r.R)
            iv = slice(nxm, nxm + nu)
            for k in range(N):
                qp.B[k, iv] = np.eye(nu)  # v_{k+1} = u_k (deviation: dv = du)
                qp.Q[k, iv, iv] = 2 * Rd  # (the v blocks are this loop's alone)
                qp.S[k, :, iv] = -2 * Rd
                qp.q[k, iv] = -2 * Rd @ gap[k]
                qp.R[k] += 2 * Rd  # (on the stage function's, written above)
                qp.r[k] += 2 * Rd @ gap[k]
            qp.lbx[0, iv] = qp.ubx[0, iv] = 0.0  # v_0 = u_prev exactly
            if self.n_inc:
                for k in range(N):
                    qp.D[k, g:g + nu] = np.eye(nu)
                    qp.C[k, g:g + nu, iv] = -np.eye(nu)
                    qp.lg[k, g:g + nu] = r.du_lb - gap[k]
                    qp.ug[k, g:g + nu] = r.du_ub - gap[k]
        return qp

    def plan_from(self, qp: OcpQP, dx: np.ndarray, du: np.ndarray, plan_x: np.ndarray,
                  plan_u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The new plan (model coordinates) from the QP's solution in deviations."""
        nxm = self.model.nx
        return plan_x + dx[:, :nxm], plan_u + du
