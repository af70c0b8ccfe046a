"""The planar tracking error formulations ``"ltv"`` and ``"paper"`` (docs/formulation.md §3).

Their sections are §3.4 and §3.2.

Both predict the tracking error ``X_e`` of eq. (3) (three states, whatever the model's
state) and take the reference samples as their stage parameters:

- ``"ltv"``: the error model linearized along the reference (eq. 7, derived by CasADi for
  any planar model), discretized per stage, driven by ``u - u_r`` of the physical input,
  with the exact condensed prediction;
- ``"paper"``: eqs. (18)-(26) as printed: Euler error model, the error input ``u_e`` of
  eq. (5) as the formulation's input, the prediction ``Xbar = H d + nu1hat + nu2hat`` with
  ``psi2`` in every block of ``H`` (so the lateral error is not steerable inside the
  horizon), hard rows on ``u_e`` and ``X_e``. For reproduction only.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..models.error import discretize_linear, pose_error_linearization, tracking_error
from ..references import Reference
from ..tracking import REF_COLUMNS, TrackingSettings, reference_block, terminal_weight
from .base import Block, Formulation, Pieces


class ErrorFormulation(Formulation):
    """``"ltv"`` or ``"paper"`` for a planar model tracking ``reference``."""

    def __init__(self, settings: TrackingSettings, reference: Reference) -> None:
        self.settings = s = settings
        self.name = s.formulation
        self.model = m = s.model
        self.N, self.Nu, self.dt = s.N, s.Nu, s.dt
        self.nz = self.n_report = 3
        self.blocks = (reference_block(reference, s.N, s.dt),)
        self.input_lb, self.input_ub = s.input_lb, s.input_ub
        self.du_lb, self.du_ub = s.du_lb, s.du_ub
        self.input_rows = s.input_rows
        self.increment_weight = s.R
        self.heading = m.pose[2] if s.formulation == "paper" else None
        self._reference = reference
        self._flat = ca.Function("flat", [v := ca.SX.sym("v"), w := ca.SX.sym("w")],
                                 [m.reference_input(v, w)])

    def key(self) -> str:
        fn = self.blocks[0].function
        import hashlib

        ref = "" if fn is None else hashlib.sha256(fn.serialize().encode()).hexdigest()
        return f"{self.name}-{self.settings.key()}-{ref[:16]}"

    def pieces(self, x, w_prev, W, params, plan_x, plan_u) -> Pieces:
        s, m = self.settings, self.model
        ref_pose = [pi[0:3] for pi in params]
        v_r = [pi[3] for pi in params]
        w_r = [pi[4] for pi in params]
        error0 = tracking_error(ca.vertcat(*[x[i] for i in m.pose]), ref_pose[0])
        build = self._paper if s.formulation == "paper" else self._ltv
        Z, U, J = build(w_prev, W, error0, ref_pose, v_r, w_r)
        blocks = []
        if s.state_lb is not None or s.state_ub is not None:
            lo = s.state_lb if s.state_lb is not None else np.full(3, -np.inf)
            hi = s.state_ub if s.state_ub is not None else np.full(3, np.inf)
            blocks.append(Block(Z[1:], list(range(1, s.N + 1)), lo, hi, s.soft_states,
                                tuple(s.soft_penalty), "z"))
        return Pieces(Z, U, J, blocks, error0)

    def reference_input(self, params0: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        return np.asarray(self._flat(params0[3], params0[4])).ravel()

    def _paper(self, w_prev, W, error0, ref_pose, v_r, w_r):
        """Eqs. (13)-(26) as printed (§3.2)."""
        s = self.settings
        N, Nu, T = s.N, s.Nu, s.dt
        psi2 = T * ca.DM([[1, 0], [0, 0], [0, 1]])  # eq. (14)

        def psi1(X, k):  # eq. (13), with the reference velocities of stage k
            return X + T * ca.vertcat(w_r[k] * X[1], -w_r[k] * X[0] + v_r[k] * X[2], 0)

        Xhat = [error0]  # free response (nu1hat + nu2hat), input held at u_e(j-1)
        for i in range(N):
            Xhat.append(psi1(Xhat[i], i) + psi2 @ w_prev)
        Z = [error0]
        J = 0
        for i in range(1, N + 1):
            # Row block i of H holds psi2 in block columns 1..min(i, Nu): eq. (18).
            Xi = Xhat[i] + psi2 @ (W[min(i, Nu) - 1] - w_prev)
            Z.append(Xi)
            J = J + ca.bilin(ca.DM(s.Q), Xi, Xi)
        Pn = terminal_weight(s, s.Q, ref_pose[N], v_r[N], w_r[N])
        if Pn is not None:
            J = J + ca.bilin(Pn, Z[N], Z[N])
        # Physical inputs from u_e = (v_r cos(theta_e) - v, omega_r - omega), eq. (5).
        U = [ca.vertcat(v_r[k] * ca.cos(Xhat[k][2]) - W[k][0], w_r[k] - W[k][1])
             for k in range(N)]
        return Z, U, J

    def _ltv(self, w_prev, W, error0, ref_pose, v_r, w_r):
        """Error model linearized along the reference, exact condensing (§3.4)."""
        s = self.settings
        lin = pose_error_linearization(s.model)
        Z, J = [error0], 0
        U = list(W)
        for k in range(s.N):
            Ac, Bc = lin(ref_pose[k], v_r[k], w_r[k])
            Ad, Bd = discretize_linear(Ac, Bc, s.dt, s.discretization)
            u_ref = s.model.reference_input(v_r[k], w_r[k])
            Z.append(Ad @ Z[k] + Bd @ (W[k] - u_ref))
            J = J + ca.bilin(ca.DM(s.Q), Z[k + 1], Z[k + 1])
            if s.Ru is not None:
                J = J + ca.bilin(ca.DM(s.Ru), W[k] - u_ref, W[k] - u_ref)
        Pn = terminal_weight(s, s.Q, ref_pose[s.N], v_r[s.N], w_r[s.N])
        if Pn is not None:
            J = J + ca.bilin(Pn, Z[s.N], Z[s.N])
        return Z, U, J


__all__ = ["REF_COLUMNS", "ErrorFormulation"]
