"""The stage-structured QP of a step, filled in compiled code (docs/formulation.md §12.4).

:meth:`OcpTranscription.build <nmpc_vpc.formulations.ocp.OcpTranscription.build>` is the
readable reference, in numpy. This is the same, fast: the stage function mapped over the
horizon and the terminal function, in one CasADi function whose code does not grow with
``N`` (a loop over the stages, ``map(N, "serial")``), compiled to C once and evaluated
through a ``FunctionBuffer`` bound to the step's own arrays (the plan, the stage times,
the given stage parameters: nothing is copied in); then :func:`fill` writes the
:class:`~nmpc_vpc.ocp_qp.OcpQP` from its outputs in one numba call.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .codegen import compiler, load_function
from .errors import ModelError
from .formulations.ocp import OcpTranscription
from .jit import njit
from .ocp_qp import OcpQP

#: The outputs of the horizon function, in order: the stage function's mapped (each
#: ``rows x (cols N)``, stages side by side, column-major), then the terminal function's.
STAGE_OUTPUTS = ("A", "B", "b", "Q", "S", "R", "q", "r", "h", "Hx", "Hu")
TERMINAL_OUTPUTS = ("QN", "qN", "hN", "HxN")


class OcpBuild:
    """The compiled build of one controller's structured QP (see the module docstring).

    Parameters
    ----------
    ocp : OcpTranscription
    plan_x, plan_u : ndarray
        The step's linearization plan, flat ``(N + 1) nx`` and ``N nu`` (model
        coordinates): bound as the function's inputs.
    given : ndarray
        The given stage parameters, flat ``(N + 1) n_params`` (bound likewise).
    codegen : {"auto", "jit", "buffer"}
        As for the condensed build (:class:`nmpc_vpc.condensing.Condensed`).
    """

    def __init__(self, ocp: OcpTranscription, plan_x: np.ndarray, plan_u: np.ndarray,
                 given: np.ndarray, codegen: str = "auto") -> None:
        self.ocp = ocp
        m, N, P = ocp.model, ocp.N, ocp.n_params
        nx, nu = m.nx, m.nu
        # MX, so that the mapped stage function stays one call (SX would inline it N times)
        X, U = ca.MX.sym("X", nx, N + 1), ca.MX.sym("U", nu, N)
        T, G = ca.MX.sym("T", 1, N + 1), ca.MX.sym("G", P, N + 1)
        staged = ocp.stage.map(N, "serial")(X[:, :N], U, X[:, 1:], T[:, :N], G[:, :N])
        term = ocp.terminal(X[:, N], T[:, N], G[:, N])
        fn = ca.Function("ocp_horizon", [X, U, T, G], [*staged, *term],
                         ["X", "U", "T", "G"], [*STAGE_OUTPUTS, *TERMINAL_OUTPUTS])
        if codegen == "auto":
            codegen = "jit" if compiler() is not None else "buffer"
        self.library = None
        if codegen == "jit":
            fn, self.library = load_function(fn)
        elif codegen != "buffer":
            raise ModelError(f"codegen {codegen!r} is unknown; use 'auto', 'jit' or 'buffer'.")
        self.function, self.codegen = fn, codegen
        self.times = np.zeros(N + 1)
        self.inputs = [plan_x, plan_u, self.times, given]
        self.outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._buffer, self._trigger = fn.buffer()
        for i, a in enumerate(self.inputs):
            if a.size != fn.nnz_in(i) or not a.flags.c_contiguous:
                raise ValueError(f"input {i}: {a.size} contiguous values for "
                                 f"{fn.nnz_in(i)}")  # pragma: no cover - a caller's bug
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self._buffer.set_res(i, memoryview(a))
        self.constants = ocp_constants(ocp)

    def evaluate(self, t: float) -> None:
        """Evaluate the stage and terminal functions at the bound plan, for a step at
        time ``t``."""
        np.multiply(self.ocp.dt, np.arange(self.ocp.N + 1), out=self.times)
        self.times += t
        self._trigger()

    def build(self, x: np.ndarray, u_prev: np.ndarray, t: float, qp: OcpQP) -> OcpQP:
        """Fill ``qp`` for a step at ``x``, ``t`` (the plan and parameters bound)."""
        self.evaluate(t)
        o = self.outputs
        fill(*o, *self.constants, x, u_prev, self.inputs[0], self.inputs[1], qp.A, qp.B,
             qp.b, qp.Q, qp.S, qp.R, qp.q, qp.r, qp.lbx, qp.ubx, qp.lbu, qp.ubu, qp.C, qp.D,
             qp.lg, qp.ug, qp.soft, qp.Zs, qp.zs)
        return qp


def ocp_constants(ocp: OcpTranscription) -> tuple:
    """What :func:`fill` needs of the problem besides the evaluated functions, as arrays
    (the order of its arguments)."""
    pb, r, m = ocp.problem, ocp.problem.resolved, ocp.model
    nxm = m.nx

    def rows(cons):
        n = sum(int(c.expr.numel()) for c in cons)
        if not n:
            return (np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.bool_), np.zeros((0, 2)),
                    np.zeros(0, dtype=np.bool_))
        return (np.concatenate([c.lower for c in cons]), np.concatenate([c.upper for c in cons]),
                np.concatenate([np.full(int(c.expr.numel()), c.soft) for c in cons]),
                np.concatenate([np.tile(c.penalty, (int(c.expr.numel()), 1)) for c in cons]),
                np.concatenate([np.full(int(c.expr.numel()), bool(ca.depends_on(c.expr, m.u)))
                                for c in cons]))

    lo_c, hi_c, soft_c, pen_c, uses_u = rows(ocp.path)
    lo_t, hi_t, soft_t, pen_t, _ = rows(ocp.term)
    angles = np.zeros(nxm, dtype=np.bool_)
    angles[list(m.angle_states)] = True
    has_x = r.state_lb is not None
    x_lb = r.state_lb if has_x else np.zeros(nxm)
    x_ub = r.state_ub if has_x else np.zeros(nxm)
    flags = np.array([has_x, ocp.soft_states, ocp.augmented, ocp.n_inc > 0], dtype=np.int64)
    penalty = np.array(pb.soft_penalty, dtype=float)
    return (r.input_lb.copy(), r.input_ub.copy(), x_lb.copy(), x_ub.copy(), angles, flags,
            penalty, lo_c, hi_c, soft_c, pen_c, uses_u, lo_t, hi_t, soft_t, pen_t,
            np.asarray(r.R, dtype=float).copy(), r.du_lb.copy(), r.du_ub.copy())


@njit(cache=True, nogil=True)
def fill(oA, oB, ob, oQ, oS, oR, oq, orr, oh, oHx, oHu, oQN, oqN, ohN, oHxN,
         u_lb, u_ub, x_lb, x_ub, angles, flags, penalty, lo_c, hi_c, soft_c, pen_c, uses_u,
         lo_t, hi_t, soft_t, pen_t, Rd, du_lb, du_ub,
         x, u_prev, plan_x, plan_u,
         A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs
         ):  # pragma: no cover - compiled
    """The OcpQP of a step from the horizon function's outputs (column-major, stages side
    by side) and the problem's constants: what ``OcpTranscription.build`` does."""
    N, nu = A.shape[0], B.shape[2]
    nxm = x.shape[0]
    n_path, n_term = lo_c.shape[0], lo_t.shape[0]
    has_x, soft_x, augmented, inc = flags[0] != 0, flags[1] != 0, flags[2] != 0, flags[3] != 0
    # Everything that is not written below is zero or unbounded.
    A[:] = 0.0
    B[:] = 0.0
    Q[:] = 0.0
    S[:] = 0.0
    q[:] = 0.0
    C[:] = 0.0
    D[:] = 0.0
    lbx[:] = -math.inf
    ubx[:] = math.inf
    lg[:] = -math.inf
    ug[:] = math.inf
    soft[:] = False
    for k in range(N):
        ox = k * nxm
        ou = k * nu
        for j in range(nxm):
            for i in range(nxm):
                A[k, i, j] = oA[(ox + j) * nxm + i]
                Q[k, i, j] = oQ[(ox + j) * nxm + i]
            for i in range(nu):
                S[k, i, j] = oS[(ox + j) * nu + i]
            b[k, j] = ob[ox + j]
            q[k, j] = oq[ox + j]
        for j in range(nu):
            for i in range(nxm):
                B[k, i, j] = oB[(ou + j) * nxm + i]
            for i in range(nu):
                R[k, i, j] = oR[(ou + j) * nu + i]
            r[k, j] = orr[ou + j]
            lbu[k, j] = u_lb[j] - plan_u[ou + j]
            ubu[k, j] = u_ub[j] - plan_u[ou + j]
        for i in range(n_path):  # a state-only row does not apply at stage 0
            Zs[k, i] = 2.0 * pen_c[i, 0]
            zs[k, i] = pen_c[i, 1]
            for j in range(nxm):
                C[k, i, j] = oHx[(ox + j) * n_path + i]
            for j in range(nu):
                D[k, i, j] = oHu[(ou + j) * n_path + i]
            if k == 0 and not uses_u[i]:
                continue
            h = oh[k * n_path + i]
            lg[k, i] = lo_c[i] - h
            ug[k, i] = hi_c[i] - h
            soft[k, i] = soft_c[i]
    for j in range(nxm):
        for i in range(nxm):
            Q[N, i, j] = oQN[j * nxm + i]
        q[N, j] = oqN[j]
    for i in range(n_term):
        for j in range(nxm):
            C[N, i, j] = oHxN[j * n_term + i]
        lg[N, i] = lo_t[i] - ohN[i]
        ug[N, i] = hi_t[i] - ohN[i]
        soft[N, i] = soft_t[i]
        Zs[N, i] = 2.0 * pen_t[i, 0]
        zs[N, i] = pen_t[i, 1]
    for j in range(nxm):  # the initial state, fixed (angles nearest the plan, §1.6)
        d = x[j] - plan_x[j]
        if angles[j]:
            d += 2.0 * math.pi * np.floor((math.pi - d) / (2.0 * math.pi))  # as wrap_angle
            if d > math.pi:  # (the quotient rounded up)
                d -= 2.0 * math.pi
        lbx[0, j] = d
        ubx[0, j] = d
    g = max(n_path, n_term)
    if has_x:
        for k in range(1, N + 1):
            for j in range(nxm):
                lo, hi = x_lb[j] - plan_x[k * nxm + j], x_ub[j] - plan_x[k * nxm + j]
                if soft_x:
                    C[k, g + j, j] = 1.0
                    lg[k, g + j], ug[k, g + j] = lo, hi
                    soft[k, g + j] = math.isfinite(lo) or math.isfinite(hi)
                    Zs[k, g + j] = 2.0 * penalty[0]
                    zs[k, g + j] = penalty[1]
                else:
                    lbx[k, j], ubx[k, j] = lo, hi
        if soft_x:
            g += nxm
    if augmented:  # the previous input v_k: states nxm..nxm+nu, v_0 = u_prev
        for k in range(N):
            for i in range(nu):
                vbar = u_prev[i] if k == 0 else plan_u[(k - 1) * nu + i]
                gap = plan_u[k * nu + i] - vbar
                B[k, nxm + i, i] = 1.0
                for j in range(nu):
                    vbar_j = u_prev[j] if k == 0 else plan_u[(k - 1) * nu + j]
                    gap_j = plan_u[k * nu + j] - vbar_j
                    Q[k, nxm + i, nxm + j] = 2.0 * Rd[i, j]
                    S[k, i, nxm + j] = -2.0 * Rd[i, j]
                    R[k, i, j] += 2.0 * Rd[i, j]
                    r[k, i] += 2.0 * Rd[i, j] * gap_j
                    q[k, nxm + i] -= 2.0 * Rd[i, j] * gap_j
                if inc:
                    D[k, g + i, i] = 1.0
                    C[k, g + i, nxm + i] = -1.0
                    lg[k, g + i] = du_lb[i] - gap
                    ug[k, g + i] = du_ub[i] - gap
        for i in range(nu):
            lbx[0, nxm + i] = 0.0
            ubx[0, nxm + i] = 0.0
