"""Condensed MPC problems, derived symbolically by CasADi (docs/formulation.md §3).

Each formulation writes the predicted trajectory, the cost and the constraints as CasADi
expressions of the decision vector ``dec = (d, s)``: ``d`` stacks the input increments
``Du_0, ..., Du_{Nu-1}`` (inputs are held after ``Nu``), ``s`` the slacks of soft state
bounds. Everything is affine in ``dec`` (the dynamics are linear or linearized), so
CasADi's derivatives give the QP exactly::

    P = d2J/ddec2,  q = dJ/ddec (dec = 0),  G = dg/ddec,  h = -g(dec = 0)

That happens once, at construction, into one ``casadi.Function``
``(x, w_prev, ref, plan_x, plan_u) -> (P, q, G, h, lb, ub, predictions)``, evaluated each
control step through a ``casadi.FunctionBuffer`` (no per-call Python overhead, where an
ordinary call with ``.full()`` costs ~60 us), compiled to machine code by default
(``codegen="auto"``, see :mod:`nmpc_vpc.codegen`).

Formulations
------------
``"paper"``
    Eqs. (18)-(26) as printed: Euler error model, decision = increments of the error
    input ``u_e`` (eq. 5), prediction ``Xbar = H d + nu1hat + nu2hat`` with ``psi2`` in
    every block of ``H`` (so the lateral error is not steerable inside the horizon),
    hard rows ``E d <= r`` on ``u_e`` and ``X_e``. For reproduction only.
``"ltv"``
    The error model linearized along the reference (eq. 7, derived by CasADi for any
    planar model), discretized per stage, driven by ``u - u_r`` of the physical input,
    with the exact condensed prediction.
``"rti"``
    Real-time iteration NMPC: the nonlinear model in the world frame, discretized
    (RK4 / Euler) and linearized with CasADi Jacobians along the previous plan shifted
    by one step; ``sqp_iters > 1`` iterates to the full NMPC solution.
"""

from __future__ import annotations

import copy
import hashlib
import os
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .codegen import cache_dir, compile_library, compiler, remove_entry
from .errors import ModelError
from .models import Model
from .models.base import wrap_angle
from .models.error import (
    discretize_linear,
    pose_error_linearization,
    rotation,
    tracking_error,
)
from .notices import compiling
from .qp import QP

FORMULATIONS = ("paper", "ltv", "rti")
REF_COLUMNS = 5  # x_r, y_r, theta_r, v_r, omega_r (see nmpc_vpc.references)
SDA_ITERATIONS = 12

#: The build function's inputs, in order (``IN_REF`` is the time ``t`` when the
#: reference is embedded), and its outputs (``OUT_REF``: the reference window, only
#: when embedded). Matrices are transposed: CasADi's column-major buffer is then
#: numpy's C order.
BUILD_INPUTS = ("x", "w_prev", "ref", "plan_x", "plan_u")
IN_X, IN_W_PREV, IN_REF, IN_PLAN_X, IN_PLAN_U = range(5)
BUILD_OUTPUTS = ("P", "q", "Gt", "h", "z_free", "z_jac_t", "u_free", "u_jac_t", "error", "ref")
(OUT_P, OUT_Q, OUT_G, OUT_H, OUT_Z_FREE, OUT_Z_JAC, OUT_U_FREE, OUT_U_JAC, OUT_ERROR,
 OUT_REF) = range(10)


@dataclass(frozen=True, eq=False)
class MPCSettings:
    """Everything that defines a condensed MPC problem (validated by the controller).

    Bounds are in the formulation's own input: the physical input for ``"ltv"`` and
    ``"rti"``, the error input ``u_e`` of eq. (5) for ``"paper"``. State bounds act on
    the formulation's state: the tracking error for ``"paper"`` / ``"ltv"``, the world
    state for ``"rti"``.
    """

    model: Model
    formulation: str
    N: int
    Nu: int
    dt: float
    Q: np.ndarray
    R: np.ndarray
    Ru: np.ndarray | None = None
    terminal: str | np.ndarray | None = None
    terminal_scale: float = 1.0
    input_lb: np.ndarray = field(default_factory=lambda: np.zeros(0))
    input_ub: np.ndarray = field(default_factory=lambda: np.zeros(0))
    du_lb: np.ndarray = field(default_factory=lambda: np.zeros(0))
    du_ub: np.ndarray = field(default_factory=lambda: np.zeros(0))
    input_rows: tuple[np.ndarray, np.ndarray] | None = None
    state_lb: np.ndarray | None = None
    state_ub: np.ndarray | None = None
    soft_states: bool = True
    soft_penalty: tuple[float, float] = (1e3, 1e2)
    discretization: str = "rk4"

    @property
    def nz(self) -> int:
        """Size of the formulation's state (3 for the error formulations)."""
        return self.model.nx if self.formulation == "rti" else 3

    def key(self) -> str:
        """Hash identifying the problem (for caches of built functions)."""
        h = hashlib.sha256()
        v, w = ca.SX.sym("v"), ca.SX.sym("w")
        flat = str(self.model.reference_input(v, w)) if self.model.flat_input else ""
        h.update(repr((self.model.name, str(self.model.ode), flat, self.formulation, self.N,
                       self.Nu, self.dt, self.terminal_scale, self.soft_states,
                       self.soft_penalty, self.discretization,
                       None if self.terminal is None or isinstance(self.terminal, str)
                       else "matrix", self.terminal if isinstance(self.terminal, str)
                       else None)).encode())
        for arr in (self.Q, self.R, self.Ru, None if isinstance(self.terminal, str)
                    else self.terminal, self.input_lb, self.input_ub, self.du_lb, self.du_ub,
                    self.state_lb, self.state_ub,
                    *(self.input_rows or ())):
            h.update(b"|" if arr is None else np.ascontiguousarray(arr, dtype=float).tobytes())
        return h.hexdigest()[:16]


def sda_riccati(A: Any, B: Any, Q: Any, R: Any, iterations: int = SDA_ITERATIONS) -> Any:
    """Stabilizing solution of the discrete algebraic Riccati equation, symbolically.

    The structured doubling algorithm (Chu, Fan & Lin, 2005) converges quadratically,
    so a fixed, small number of iterations runs inside the compiled build function::

        A+ = A W^-1 A,  G+ = G + A W^-1 G A',  H+ = H + A' H W^-1 A,  W = I + G H

    from ``G = B R^-1 B'``, ``H = Q``; ``H`` tends to ``P`` with
    ``P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q``.
    """
    n = A.shape[0]
    G = B @ ca.solve(R, B.T) if isinstance(R, ca.SX) else B @ ca.DM(np.linalg.inv(R)) @ B.T
    H = ca.SX(Q)
    Ak = A
    eye = ca.SX.eye(n)
    for _ in range(iterations):
        Winv = ca.inv(eye + G @ H)
        Ak, G, H = Ak @ Winv @ Ak, G + Ak @ Winv @ G @ Ak.T, H + Ak.T @ H @ Winv @ Ak
        H = 0.5 * (H + H.T)
    return H


@dataclass
class BuildOutput:
    """Result of one evaluation of a :class:`Condensed` build function (buffer views)."""

    qp: QP
    z_free: np.ndarray  # (N+1, nz) predicted formulation states at dec = 0
    z_jac: np.ndarray  # ((N+1) nz, ndec) their sensitivity to dec
    u_free: np.ndarray  # (N, nu) planned physical inputs at dec = 0
    u_jac: np.ndarray  # (N nu, ndec)
    error: np.ndarray  # (3,) current tracking error X_e (eq. 3)
    ref: np.ndarray | None = None  # (N+1, 5) reference window, when embedded


class Condensed:
    """A formulation compiled into one CasADi build function (see the module docstring).

    Parameters
    ----------
    settings : MPCSettings
        The problem.
    codegen : {"auto", "jit", "buffer"}
        ``"jit"``: generate C, compile it with the system compiler (cached on disk, see
        :mod:`nmpc_vpc.codegen`) and evaluate the machine code; ``"buffer"``: evaluate
        the SX function in CasADi's virtual machine; ``"auto"``: jit when a compiler
        is available. Both run through a ``FunctionBuffer``.
    reference : casadi.Function, optional
        ``t -> (x_r, y_r, theta_r, v_r, omega_r)`` (a :class:`CurveReference`'s
        ``function``). When given, the reference window is computed inside the build
        function, which then takes the time ``t`` instead of the window: one evaluation
        per control step instead of two.

    Attributes
    ----------
    n_dec, n_slack, n_rows : int
        Decision size (increments + slacks), number of slacks, number of rows of ``G``.
    row_names : list of str
        What each row of ``G`` constrains.
    lb, ub : ndarray
        Bounds of the decision (the same for every step).
    function : casadi.Function
        The build function.
    inputs, outputs : list of ndarray
        The buffers bound to its inputs and outputs (``BUILD_INPUTS``, ``BUILD_OUTPUTS``),
        for a caller that evaluates the function itself (the compiled step).
    output : BuildOutput
        The views of the outputs that :meth:`evaluate` returns.
    """

    def __init__(self, settings: MPCSettings, codegen: str = "buffer",
                 reference: ca.Function | None = None) -> None:
        self.settings = s = settings
        model = s.model
        N, Nu, nu, nz = s.N, s.Nu, model.nu, s.nz
        self.nu, self.nz = nu, nz
        x = ca.SX.sym("x", model.nx)
        w_prev = ca.SX.sym("w_prev", nu)
        ref = ca.SX.sym("ref", REF_COLUMNS * (N + 1))
        plan_x = ca.SX.sym("plan_x", model.nx * (N + 1))
        plan_u = ca.SX.sym("plan_u", nu * N)
        d = ca.SX.sym("d", nu * Nu)
        refm = ca.reshape(ref, REF_COLUMNS, N + 1)  # column k: stage k
        D = [d[nu * i: nu * (i + 1)] for i in range(Nu)]
        # Formulation input trajectory w_k = w_prev + sum_{i <= min(k, Nu-1)} Du_i (hold).
        W, acc = [], w_prev
        for k in range(N):
            if k < Nu:
                acc = acc + D[k]
            W.append(acc)
        pose = model.pose
        if pose is None:
            raise ModelError(f"model {model.name!r} has no pose (x, y, heading) indices: "
                             "trajectory tracking needs them.")
        ref_pose = [refm[0:3, k] for k in range(N + 1)]
        v_r = [refm[3, k] for k in range(N + 1)]
        w_r = [refm[4, k] for k in range(N + 1)]
        state_pose = ca.vertcat(*[x[i] for i in pose])
        error0 = tracking_error(state_pose, ref_pose[0])

        build = {"paper": self._paper, "ltv": self._ltv, "rti": self._rti}[s.formulation]
        Z, U, stage_cost, Zbound = build(x, w_prev, W, error0, ref_pose, v_r, w_r,
                                         plan_x, plan_u)
        # ---- cost
        J = stage_cost
        for i in range(Nu):
            J = J + ca.bilin(ca.DM(s.R), D[i], D[i])
        # ---- rows: input bounds and input rows on w_k, k < Nu (held afterwards)
        rows, names = [], []
        lb_w, ub_w = s.input_lb, s.input_ub
        for k in range(Nu):
            for i in range(nu):
                if np.isfinite(ub_w[i]):
                    rows.append(W[k][i] - ub_w[i])
                    names.append(f"w[{k}][{i}] <= {ub_w[i]:g}")
                if np.isfinite(lb_w[i]):
                    rows.append(lb_w[i] - W[k][i])
                    names.append(f"w[{k}][{i}] >= {lb_w[i]:g}")
            if s.input_rows is not None:
                C, dd = s.input_rows
                for r in range(C.shape[0]):
                    rows.append(ca.mtimes(ca.DM(C[r:r + 1]), U[k]) - dd[r])
                    names.append(f"input row {r} at stage {k}")
        # ---- state bounds, soft (one slack per bounded component) or hard
        slack_of: dict[int, int] = {}
        ns = 0
        if s.state_lb is not None or s.state_ub is not None:
            lo = s.state_lb if s.state_lb is not None else np.full(nz, -np.inf)
            hi = s.state_ub if s.state_ub is not None else np.full(nz, np.inf)
            bounded = [i for i in range(nz) if np.isfinite(lo[i]) or np.isfinite(hi[i])]
            if s.soft_states:
                slack_of = {i: j for j, i in enumerate(bounded)}
                ns = len(bounded)
        else:
            lo = hi = None
            bounded = []
        sl = ca.SX.sym("s", ns)
        if bounded:
            for k in range(1, N + 1):
                zk = Zbound[k]
                for i in bounded:
                    slack = sl[slack_of[i]] if i in slack_of else 0
                    if np.isfinite(hi[i]):
                        rows.append(zk[i] - slack - hi[i])
                        names.append(f"z[{k}][{i}] <= {hi[i]:g}")
                    if np.isfinite(lo[i]):
                        rows.append(lo[i] - zk[i] - slack)
                        names.append(f"z[{k}][{i}] >= {lo[i]:g}")
            rho2, rho1 = s.soft_penalty
            J = J + rho2 * ca.sumsqr(sl) + rho1 * ca.sum1(sl) if ns else J
        dec = ca.vertcat(d, sl)
        zero = ca.DM.zeros(dec.shape[0])
        g = ca.vertcat(*rows) if rows else ca.SX.zeros(0, 1)
        P = ca.substitute(ca.hessian(J, dec)[0], dec, zero)
        q = ca.substitute(ca.gradient(J, dec), dec, zero)
        G = ca.jacobian(g, dec)
        h = -ca.substitute(g, dec, zero)
        Zv, Uv = ca.vertcat(*Z), ca.vertcat(*U)
        lb = np.concatenate([np.tile(s.du_lb, Nu), np.zeros(ns)])
        ub = np.concatenate([np.tile(s.du_ub, Nu), np.full(ns, np.inf)])
        self.n_dec, self.n_slack, self.n_rows = int(dec.shape[0]), ns, int(g.shape[0])
        self.row_names = names
        self.lb, self.ub = lb, ub
        # Transposed matrix outputs: CasADi's column-major buffer is then numpy's C order.
        outputs = [P, q, G.T, h, ca.substitute(Zv, dec, zero), ca.jacobian(Zv, dec).T,
                   ca.substitute(Uv, dec, zero), ca.jacobian(Uv, dec).T, error0]
        for i, o in enumerate(outputs):  # affine in dec, so nothing may remain of it
            if ca.depends_on(o, dec):  # pragma: no cover - a formulation bug
                raise AssertionError(f"build output {i} is not affine in the decision")
        names_out = list(BUILD_OUTPUTS[:OUT_REF])
        if reference is None:
            self.function = ca.Function(
                f"build_{s.formulation}", [x, w_prev, ref, plan_x, plan_u],
                [ca.densify(o) for o in outputs], list(BUILD_INPUTS), names_out, {"cse": True})
        else:
            t = ca.SX.sym("t")
            window = ca.vertcat(*[reference(t + k * s.dt) for k in range(N + 1)])
            outputs = [ca.substitute(o, ref, window) for o in outputs] + [window]
            self.function = ca.Function(
                f"build_{s.formulation}_t", [x, w_prev, t, plan_x, plan_u],
                [ca.densify(o) for o in outputs], ["x", "w_prev", "t", "plan_x", "plan_u"],
                list(BUILD_OUTPUTS), {"cse": True})
        self.has_reference = reference is not None
        if codegen == "auto":
            codegen = "jit" if compiler() is not None else "buffer"
        self.library: Path | None = None  # the compiled shared library ("jit")
        if codegen == "jit":
            self.function = self._load_library(self.function)
        elif codegen != "buffer":
            raise ModelError(f"codegen {codegen!r} is unknown; use 'auto', 'jit' or 'buffer'.")
        self.codegen = codegen
        self._setup_buffer()

    def _load_library(self, fn: ca.Function) -> ca.Function:
        """``fn`` as machine code from the cache (compiled on a miss); a library that
        verifies but does not load is rebuilt once (see :func:`compile_library`)."""
        for attempt in (1, 2):
            self.library = compile_library(fn)
            try:
                return ca.external(fn.name(), str(self.library))
            except RuntimeError as exc:
                if attempt == 2:
                    raise ModelError(f"the compiled build function {self.library} does not "
                                     f"load: {str(exc).splitlines()[0]}") from exc
                warnings.warn(f"nmpc-vpc: the cached build function {self.library} does "
                              "not load; rebuilding it.", RuntimeWarning, stacklevel=3)
                remove_entry(self.library)
        raise AssertionError  # pragma: no cover

    # ------------------------------------------------------------------ formulations
    def _terminal(self, Qe: Any, ref_pose: Any, v_r: Any, w_r: Any) -> Any:
        """Terminal weight on the tracking error at stage N (3x3), or None."""
        s = self.settings
        if s.terminal is None:
            return None
        if isinstance(s.terminal, str):  # "riccati": §3.6
            lin = pose_error_linearization(s.model)
            Ac, Bc = lin(ref_pose, v_r, w_r)
            Ad, Bd = discretize_linear(Ac, Bc, s.dt, s.discretization)
            P = sda_riccati(Ad, Bd, ca.DM(Qe), s.R)
            # No stabilizing solution when the reference stops: fall back to Q (§3.6).
            P = ca.if_else(ca.fabs(v_r) > 1e-3, P, ca.DM(Qe))
            return s.terminal_scale * P
        return s.terminal_scale * ca.DM(s.terminal)

    def _paper(self, x, w_prev, W, error0, ref_pose, v_r, w_r, plan_x, plan_u):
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
        Pn = self._terminal(s.Q, ref_pose[N], v_r[N], w_r[N])
        if Pn is not None:
            J = J + ca.bilin(Pn, Z[N], Z[N])
        # Physical inputs from u_e = (v_r cos(theta_e) - v, omega_r - omega), eq. (5).
        U = [ca.vertcat(v_r[k] * ca.cos(Xhat[k][2]) - W[k][0], w_r[k] - W[k][1])
             for k in range(N)]
        return Z, U, J, Z

    def _ltv(self, x, w_prev, W, error0, ref_pose, v_r, w_r, plan_x, plan_u):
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
        Pn = self._terminal(s.Q, ref_pose[s.N], v_r[s.N], w_r[s.N])
        if Pn is not None:
            J = J + ca.bilin(Pn, Z[s.N], Z[s.N])
        return Z, U, J, Z

    def _rti(self, x, w_prev, W, error0, ref_pose, v_r, w_r, plan_x, plan_u):
        """Nonlinear model linearized along the shifted previous plan (§3.3)."""
        s = self.settings
        model = s.model
        nx, N = model.nx, s.N
        F = model.discretize(s.dt, s.discretization)
        xs, us = ca.SX.sym("xs", nx), ca.SX.sym("us", model.nu)
        Fx = ca.Function("F_lin", [xs, us], [F(xs, us), ca.jacobian(F(xs, us), xs),
                                              ca.jacobian(F(xs, us), us)])
        xbar = [plan_x[nx * k: nx * (k + 1)] for k in range(N + 1)]
        ubar = [plan_u[model.nu * k: model.nu * (k + 1)] for k in range(N)]
        angles = list(model.angle_states)

        def wrapped(v):  # wrap the angle components of a state difference
            comps = [wrap_angle(v[i]) if i in angles else v[i] for i in range(nx)]
            return ca.vertcat(*comps)

        ix, iy, ith = model.pose
        xref = []
        for k in range(N + 1):
            r = ca.SX.zeros(nx)
            r[ix], r[iy], r[ith] = ref_pose[k][0], ref_pose[k][1], ref_pose[k][2]
            xref.append(r)
        pose_idx = list(model.pose)

        def path_frame(diff, k):
            # Pose components in the reference frame (x_e along, y_e across the path,
            # to first order), so that Q weighs the tracking error as in "ltv"/"paper".
            e = rotation(ref_pose[k][2]) @ ca.vertcat(*[diff[i] for i in pose_idx])
            out = [diff[i] for i in range(nx)]
            for j, i in enumerate(pose_idx):
                out[i] = e[j]
            return ca.vertcat(*out)

        dx = wrapped(x - xbar[0])
        Z = [xbar[0] + dx]
        diffs = []
        J = 0
        for k in range(N):
            Fk, Ak, Bk = Fx(xbar[k], ubar[k])
            dx = Ak @ dx + Bk @ (W[k] - ubar[k]) + (Fk - xbar[k + 1])
            Z.append(xbar[k + 1] + dx)
            diff = path_frame(wrapped(xbar[k + 1] - xref[k + 1]) + dx, k + 1)
            diffs.append(diff)
            J = J + ca.bilin(ca.DM(s.Q), diff, diff)
            if s.Ru is not None:
                u_ref = model.reference_input(v_r[k], w_r[k])
                J = J + ca.bilin(ca.DM(s.Ru), W[k] - u_ref, W[k] - u_ref)
        if s.terminal is not None:
            Qe = np.asarray(s.Q)[np.ix_(pose_idx, pose_idx)]
            Pn = self._terminal(Qe, ref_pose[N], v_r[N], w_r[N])
            if isinstance(s.terminal, str):  # P acts on the pose error, already in frame
                pose_diff = ca.vertcat(*[diffs[-1][i] for i in pose_idx])
                J = J + ca.bilin(Pn, pose_diff, pose_diff)
            else:
                J = J + ca.bilin(Pn, diffs[-1], diffs[-1])
        return Z, list(W), J, Z

    # ------------------------------------------------------------------ evaluation
    def _setup_buffer(self) -> None:
        """Bind numpy arrays to the function's inputs and outputs once.

        The QP and the predictions returned by :meth:`evaluate` are views of these
        output buffers: nothing is allocated or copied per step.
        """
        s, f = self.settings, self.function
        nd, m, N, nu, nz = self.n_dec, self.n_rows, s.N, self.nu, self.nz
        self.inputs = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.outputs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self._buffer, self._trigger = f.buffer()
        for i, a in enumerate(self.inputs):
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self._buffer.set_res(i, memoryview(a))
        o = self.outputs
        qp = QP(o[OUT_P].reshape(nd, nd), o[OUT_Q], o[OUT_G].reshape(m, nd) if m else None,
                o[OUT_H] if m else None, None, None, self.lb, self.ub, validate=False)
        self.output = BuildOutput(
            qp, o[OUT_Z_FREE].reshape(N + 1, nz), o[OUT_Z_JAC].reshape((N + 1) * nz, nd),
            o[OUT_U_FREE].reshape(N, nu), o[OUT_U_JAC].reshape(N * nu, nd), o[OUT_ERROR],
            o[OUT_REF].reshape(N + 1, REF_COLUMNS) if self.has_reference else None)

    def clone(self) -> Condensed:
        """The same compiled function with buffers of its own (bounds included)."""
        other = copy.copy(self)
        other.lb, other.ub = self.lb.copy(), self.ub.copy()
        other._setup_buffer()
        return other

    def set_reference(self, ref: np.ndarray) -> None:
        """Write the reference window (``(N + 1, 5)``) into the build function's input,
        for a caller that evaluates the function itself (the compiled step)."""
        self.inputs[IN_REF][:] = np.ravel(ref)

    def evaluate(self, x: np.ndarray, w_prev: np.ndarray, ref: Any,
                 plan_x: np.ndarray | None = None, plan_u: np.ndarray | None = None
                 ) -> BuildOutput:
        """Build the QP for one control step.

        The returned object (its QP included) is a view of this builder's buffers: it
        is refreshed in place by the next call. Copy what must outlive the step
        (:meth:`nmpc_vpc.QP.copy`).

        Parameters
        ----------
        x : (nx,) array
            Measured state.
        w_prev : (nu,) array
            Previous formulation input (physical input; ``u_e`` for ``"paper"``).
        ref : (N + 1, 5) array, or float
            Reference window (see :meth:`nmpc_vpc.references.Reference.window`), or the
            time ``t`` when the reference is embedded (``has_reference``).
        plan_x, plan_u : arrays, optional
            Linearization plan ``(N + 1, nx)`` and ``(N, nu)`` (``"rti"`` only).
        """
        a = self.inputs
        a[IN_X][:] = x
        a[IN_W_PREV][:] = w_prev
        if self.has_reference:
            a[IN_REF][0] = ref
        else:
            a[IN_REF][:] = np.ravel(ref)
        if plan_x is not None:
            a[IN_PLAN_X][:] = plan_x.ravel()
            a[IN_PLAN_U][:] = plan_u.ravel()
        self._trigger()
        return self.output


class BuildCache:
    """The build functions made in this process, by problem: a bounded LRU.

    Deriving and compiling a build function is the expensive part of making a
    controller, so controllers of the same settings (and the same embedded reference)
    share one; each gets a :meth:`Condensed.clone` with buffers of its own, since
    evaluation results are buffer views. Each entry holds about 1 MB and a loaded
    library; at most ``maxsize`` are kept (``NMPC_VPC_BUILD_CACHE``, default 32), the
    least recently used dropped first (controllers made from it keep working: they
    hold their clone).
    """

    def __init__(self, maxsize: int | None = None) -> None:
        if maxsize is None:
            maxsize = int(os.environ.get("NMPC_VPC_BUILD_CACHE", "32"))
        self.maxsize = max(1, maxsize)
        self._entries: OrderedDict[tuple[str, str, str], Condensed] = OrderedDict()

    def get(self, settings: MPCSettings, codegen: str, reference: Any) -> Condensed:
        """A build function for ``settings`` (``reference``: a CasADi curve to embed,
        when it has a ``function``), with buffers of its own."""
        fn = getattr(reference, "function", None)
        ref_key = "" if fn is None else hashlib.sha256(fn.serialize().encode()).hexdigest()
        key = (settings.key(), codegen, ref_key)
        entry = self._entries.get(key)
        if entry is None:
            where = "memory (codegen='buffer')" if codegen == "buffer" else cache_dir()
            with compiling(where):  # one line if it takes more than a second (notices.py)
                entry = Condensed(settings, codegen, fn)
            self._entries[key] = entry
            while len(self._entries) > self.maxsize:
                self._entries.popitem(last=False)
        self._entries.move_to_end(key)
        return entry.clone()

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        """Forget every build function (the next controllers build, or load, anew)."""
        self._entries.clear()


#: The process's build functions (see :class:`BuildCache`).
BUILD_CACHE = BuildCache()
