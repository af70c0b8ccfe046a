"""Partial condensing of a stage-structured QP (docs/formulation.md §12.8).

The :class:`~nmpc_vpc.ocp_qp.OcpQP` of ``N`` stages becomes an OcpQP of ``N_c = N / M``
stages, each one block of ``M`` consecutive stages: a block keeps its first state as its
state and stacks its ``M`` inputs into one input of ``M nu``; the states inside a block
are eliminated by the dynamics, numerically (§12.8.1), so the condensed QP is built in
``O(N nx (nx + M nu)^2)`` from the stage matrices alone (linear in N for blocks of a
fixed length, ``O(N^3)`` for one block), with no symbolic expression of the horizon.
``N_c = N`` is the QP itself; ``N_c = 1`` is the fully condensed QP (the inputs and the
two ends of the horizon), which any dense solver takes (DAQP, the dense neural networks);
a few blocks in between trade a shorter Riccati recursion for larger stages, which can
pay when ``nx`` is large against ``nu`` (acados' ``qp_solver_cond_N``). Over a long
block unstable dynamics make the condensed QP ill-conditioned (§12.8.3).

The condensed QP is an OcpQP like any other, solved as it is;
:meth:`PartialCondensing.expand_solution` maps its solution, multipliers included, back to
the original QP, whose own residuals (§12.3) then judge it (§12.8.2).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit
from .ocp_qp import OcpQP


def condensed_sizes(N: int, nx: int, nu: int, ng: int, horizon: int) -> tuple[int, int, int]:
    """``(M, nu_c, ng_c)`` of condensing ``N`` stages into ``horizon`` blocks: the stages
    per block, the block input's size ``M nu`` and its rows ``M ng + (M - 1) nx`` (each
    stage's general rows, and the state bounds of the states a block eliminates)."""
    M = N // horizon
    return M, M * nu, M * ng + (M - 1) * nx


def check_horizon(N: int, horizon: object) -> int:
    """``horizon`` as the stages of the condensed QP, or a ``ValueError`` naming the fix:
    a whole number from 1 to N that divides N."""
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)):
        raise ValueError(f"condensed_horizon={horizon!r}: use a whole number of stages "
                         f"that divides N = {N} (1 condenses fully).")
    h = int(horizon)
    if not 1 <= h <= N or N % h:
        divisors = [d for d in range(1, N + 1) if N % d == 0]
        raise ValueError(f"condensed_horizon={h}: the condensed QP's stages must divide the "
                         f"horizon N = {N} into equal blocks; use one of {divisors}.")
    return h


def hidden_by_condensing(qp: OcpQP) -> tuple[str, str] | None:
    """What condensing ``qp`` would hide (the rows of an eliminated state's bounds drop
    sides that are not finite): ``("infeasible", reason)`` for a bound no point satisfies
    (``lbx = +inf``, say), ``("not finite", "OcpQP.lbx[k, i]")`` for a NaN bound or data
    that is not finite; None if nothing."""
    reason = qp.trivially_infeasible()
    if reason is not None:
        return "infeasible", reason
    bad = qp.first_not_finite(bounds=True)
    if bad is not None:
        return "not finite", f"OcpQP.{bad[0]}{list(bad[1])}"
    return None


class PartialCondensing:
    """Condense OcpQPs of one size into ``horizon`` blocks (see the module docstring).

    Parameters
    ----------
    N, nx, nu, ng : int
        The sizes of the QPs to condense.
    horizon : int
        Stages of the condensed QP; it must divide ``N``.

    Attributes
    ----------
    qp : OcpQP
        The last condensed QP (refilled in place by :meth:`condense`).
    offset : float
        The constant its objective drops: the original objective at a point is the
        condensed one plus ``offset``.
    """

    def __init__(self, N: int, nx: int, nu: int, ng: int, horizon: int) -> None:
        self.horizon = check_horizon(N, horizon)
        self.N, self.nx, self.nu, self.ng = N, nx, nu, ng
        self.block, nu_c, ng_c = condensed_sizes(N, nx, nu, ng, self.horizon)
        self.qp = OcpQP.zeros(self.horizon, nx, nu_c, ng_c)
        # stage k's state in its block's variables: x_k = phi[k] xi + gamma[k] U + c[k]
        self.phi = np.zeros((N, nx, nx))
        self.gamma = np.zeros((N, nx, nu_c))
        self.c = np.zeros((N, nx))
        self.offset = 0.0

    def condense(self, qp: OcpQP) -> OcpQP:
        """Fill :attr:`qp` with the condensed ``qp`` (its sizes must be this object's).

        What the condensed QP would hide (:func:`hidden_by_condensing`: a bound no point
        satisfies, a NaN bound) is a ``ValueError`` naming it; a caller that answers such
        a QP itself asks first and calls :meth:`fill`, as the structured step does."""
        hidden = hidden_by_condensing(qp)
        if hidden is not None and hidden[0] == "infeasible":
            raise ValueError(f"{hidden[1]}: no point satisfies it, so the QP is infeasible as "
                             "it is; it is not condensed")
        if hidden is not None:
            raise ValueError(f"{hidden[1]} is not finite (NaN): it is not condensed")
        return self.fill(qp)

    def fill(self, qp: OcpQP) -> OcpQP:
        """:meth:`condense` for a ``qp`` whose :func:`hidden_by_condensing` is None (the
        caller asked it already)."""
        if (qp.N, qp.nx, qp.nu, qp.ng) != (self.N, self.nx, self.nu, self.ng):
            raise ValueError(f"an OcpQP of sizes (N, nx, nu, ng) = {(qp.N, qp.nx, qp.nu, qp.ng)}"
                             f" given to the condensing of {(self.N, self.nx, self.nu, self.ng)}")
        out = self.qp
        self.offset = condense_into(
            qp.A, qp.B, qp.b, qp.Q, qp.S, qp.R, qp.q, qp.r, qp.lbx, qp.ubx, qp.lbu, qp.ubu,
            qp.C, qp.D, qp.lg, qp.ug, qp.soft, qp.Zs, qp.zs, self.block,
            out.A, out.B, out.b, out.Q, out.S, out.R, out.q, out.r, out.lbx, out.ubx,
            out.lbu, out.ubu, out.C, out.D, out.lg, out.ug, out.soft, out.Zs, out.zs,
            self.phi, self.gamma, self.c)
        return out

    def expand_solution(self, qp: OcpQP, v: np.ndarray, y: np.ndarray | None,
                        z: np.ndarray | None, z_box: np.ndarray | None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """A solution ``(v, y, z, z_box)`` of ``self.qp.to_qp()`` as one of ``qp.to_qp()``,
        ``qp`` the QP last condensed (§12.8.2): the states by the block maps; the
        multipliers of the rows, bounds and slacks carried over; the eliminated states'
        bound multipliers from their rows; the dynamics multipliers inside a block by a
        backward recursion of the eliminated states' stationarity. Our check of the
        original QP then judges the answer at the original's scales."""
        cq, M = self.qp, self.block

        def vec(a: np.ndarray | None, size: int) -> np.ndarray:  # (no rows: None)
            return np.zeros(size) if a is None else np.asarray(a, dtype=np.float64)

        y, z = vec(y, cq.N * cq.nx), vec(z, cq.m_ineq)
        z_box = vec(z_box, cq.n)
        x, u = self.expand(v)
        lay, clay = qp.layout(), cq.layout()
        out_v, out_zb = np.zeros(int(lay["n"])), np.zeros(int(lay["n"]))
        out_y, out_z = np.zeros(qp.N * qp.nx), np.zeros(qp.m_ineq)
        expand_multipliers(qp.A, qp.Q, qp.S, qp.q, qp.C, qp.soft, M, x, u, v, y, z, z_box,
                           clay["x"], clay["u"], clay["sl"], clay["su"], side_positions(cq),
                           lay["x"], lay["u"], lay["sl"], lay["su"], side_positions(qp),
                           out_v, out_y, out_z, out_zb)
        return out_v, out_y, out_z, out_zb

    def expand(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x (N + 1, nx), u (N, nu))`` of every stage from a solution vector of
        ``self.qp.to_qp()`` (the last condensed QP's)."""
        xc, uc = self.qp.solution_from(v)
        x = np.empty((self.N + 1, self.nx))
        expand_states(self.phi, self.gamma, self.c, xc, uc, self.block, x)
        return x, uc.reshape(self.N, self.nu)


def side_positions(qp: OcpQP) -> np.ndarray:
    """``(N + 1, ng, 2)``: where each row's upper (0) and lower (1) side is in
    ``qp.to_qp()``'s inequality rows (-1: that side is infinite, no row)."""
    pos = np.full((qp.N + 1, qp.ng, 2), -1, dtype=np.int64)
    k, i, side = qp.row_sides()
    pos[k, i, (1 - side) // 2] = np.arange(k.size)
    return pos


@njit(cache=True, nogil=True)
def expand_multipliers(A, Q, S, q, C, soft, M, x, u, cv, cy, cz, czb, cxi, cui, csl, csu,
                       cpos, xi, ui, sli, sui, pos, v, y, z, zb):  # pragma: no cover
    """The solution of the condensed QP (``c*``, in its to_qp layout) as the original's
    (``v, y, z, zb`` in its layout ``xi, ui, sli, sui``, row sides ``pos``), §12.8.2."""
    N, nx, nu, ng = A.shape[0], A.shape[1], u.shape[1], C.shape[1]
    Nc = cui.shape[0]

    def row_of(s, i):  # (the condensed row of row i of the block's stage s)
        return (0 if s == 0 else ng + (s - 1) * (nx + ng) + nx) + i

    for k in range(N + 1):
        b, s = (k // M, k % M) if k < N else (Nc, 0)
        for i in range(nx):
            v[xi[k, i]] = x[k, i]
            if s == 0:  # a block's own state, or the terminal one: its bound multiplier
                zb[xi[k, i]] = czb[cxi[b, i]]
            else:  # eliminated: its bounds are rows of the block
                o = ng + (s - 1) * (nx + ng) + i
                up = cz[cpos[b, o, 0]] if cpos[b, o, 0] >= 0 else 0.0
                lo = cz[cpos[b, o, 1]] if cpos[b, o, 1] >= 0 else 0.0
                zb[xi[k, i]] = up - lo
        if k < N:
            for i in range(nu):
                v[ui[k, i]] = u[k, i]
                zb[ui[k, i]] = czb[cui[b, s * nu + i]]
        for i in range(ng):
            r = row_of(s, i) if k < N else i
            for side in range(2):
                if pos[k, i, side] >= 0:
                    z[pos[k, i, side]] = cz[cpos[b, r, side]] if cpos[b, r, side] >= 0 \
                        else 0.0
            if soft[k, i]:
                v[sli[k, i]], zb[sli[k, i]] = cv[csl[b, r]], czb[csl[b, r]]
                v[sui[k, i]], zb[sui[k, i]] = cv[csu[b, r]], czb[csu[b, r]]
    # the dynamics multipliers: a block's last is its own; inside, the stationarity of the
    # eliminated state x_k gives y_{k-1} = Q x + S'u + q + A'y_k + C'(z_up - z_lo) + zb
    for b in range(Nc):
        k0 = b * M
        for i in range(nx):
            y[(k0 + M - 1) * nx + i] = cy[b * nx + i]
        for s in range(M - 1, 0, -1):
            k = k0 + s
            for i in range(nx):
                g = q[k, i] + zb[xi[k, i]]
                for j in range(nx):
                    g += Q[k, i, j] * x[k, j] + A[k, j, i] * y[k * nx + j]
                for j in range(nu):
                    g += S[k, j, i] * u[k, j]
                for r in range(ng):
                    up = z[pos[k, r, 0]] if pos[k, r, 0] >= 0 else 0.0
                    lo = z[pos[k, r, 1]] if pos[k, r, 1] >= 0 else 0.0
                    g += C[k, r, i] * (up - lo)
                y[(k - 1) * nx + i] = g


@njit(cache=True, nogil=True)
def expand_states(phi, gamma, c, xc, uc, M, x):  # pragma: no cover - compiled
    """Every stage's state from the blocks' states ``xc`` and inputs ``uc`` (§12.8.1)."""
    N, nx = phi.shape[0], phi.shape[1]
    for k in range(N):
        b = k // M
        for i in range(nx):
            s = c[k, i]
            for j in range(nx):
                s += phi[k, i, j] * xc[b, j]
            for j in range(gamma.shape[2]):
                s += gamma[k, i, j] * uc[b, j]
            x[k, i] = s
    for i in range(nx):
        x[N, i] = xc[xc.shape[0] - 1, i]


@njit(cache=True, nogil=True)
def condense_into(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs, M,
                  cA, cB, cb, cQ, cS, cR, cq, cr, clbx, cubx, clbu, cubu, cC, cD, clg, cug,
                  csoft, cZs, czs, phi, gamma, c):  # pragma: no cover - compiled
    """The condensed OcpQP of blocks of ``M`` stages into the ``c*`` arrays, and each
    stage's state map ``x_k = phi_k xi + gamma_k U + c_k`` (§12.8.1); returns the
    objective's dropped constant."""
    N, nx, nu, ng = A.shape[0], A.shape[1], B.shape[2], C.shape[1]
    Nc, nuc = cA.shape[0], cB.shape[2]
    offset = 0.0
    # Every block's arrays are accumulated, so start from nothing: zero data, no bounds.
    cQ[:] = 0.0
    cS[:] = 0.0
    cR[:] = 0.0
    cq[:] = 0.0
    cr[:] = 0.0
    cC[:] = 0.0
    cD[:] = 0.0
    clg[:] = -math.inf
    cug[:] = math.inf
    csoft[:] = False
    cZs[:] = 0.0
    czs[:] = 0.0
    Ph = np.empty((nx, nx))  # the running maps of the block's current stage
    Gm = np.empty((nx, nuc))
    cv = np.empty(nx)
    cv_next = np.empty(nx)
    Ph_next = np.empty((nx, nx))
    Gm_next = np.empty((nx, nuc))
    Qc = np.empty(nx)  # Q_k c + q_k
    Sc = np.empty(nu)  # S_k c + r_k
    QP_ = np.empty((nx, nx))  # Q_k Phi
    QG = np.empty((nx, nuc))  # Q_k Gamma
    SP = np.empty((nu, nx))  # S_k Phi
    SG = np.empty((nu, nuc))  # S_k Gamma
    for blk in range(Nc):
        k0 = blk * M
        Ph[:] = 0.0
        for i in range(nx):
            Ph[i, i] = 1.0
        Gm[:] = 0.0
        cv[:] = 0.0
        for i in range(nx):
            clbx[blk, i], cubx[blk, i] = lbx[k0, i], ubx[k0, i]
        for s in range(M):
            k = k0 + s
            e = s * nu  # this stage's input in the block input: columns e .. e + nu
            phi[k] = Ph
            gamma[k] = Gm
            c[k] = cv
            for i in range(nu):
                clbu[blk, e + i], cubu[blk, e + i] = lbu[k, i], ubu[k, i]
            # the stage cost in (xi, U): x = Ph xi + Gm U + cv, u = U[e:e+nu]
            for i in range(nx):
                t = q[k, i]
                for j in range(nx):
                    t += Q[k, i, j] * cv[j]
                Qc[i] = t
            for i in range(nu):
                t = r[k, i]
                for j in range(nx):
                    t += S[k, i, j] * cv[j]
                Sc[i] = t
            for i in range(nx):
                offset += cv[i] * (0.5 * (Qc[i] - q[k, i]) + q[k, i])
            # Gm's columns from e on are zero (inputs not applied yet): only the first e
            # enter the products
            _product(Q[k], Ph, QP_, nx, nx)
            _product(Q[k], Gm, QG, nx, e)
            _product(S[k], Ph, SP, nu, nx)
            _product(S[k], Gm, SG, nu, e)
            _add_transposed_product(Ph, QP_, cQ[blk], nx, nx)
            _add_transposed_product(Gm, QP_, cS[blk], e, nx)
            for i in range(nx):
                t = 0.0
                for m in range(nx):
                    t += Ph[m, i] * Qc[m]
                cq[blk, i] += t
            for i in range(e):  # Gm' Q Gm, its lower half computed and mirrored
                for j in range(i + 1):
                    t = 0.0
                    for m in range(nx):
                        t += Gm[m, i] * QG[m, j]
                    cR[blk, i, j] += t
                    if j < i:
                        cR[blk, j, i] += t
                t = 0.0
                for m in range(nx):
                    t += Gm[m, i] * Qc[m]
                cr[blk, i] += t
            for i in range(nu):
                for j in range(nx):
                    cS[blk, e + i, j] += SP[i, j]
                for j in range(e):
                    cR[blk, e + i, j] += SG[i, j]
                    cR[blk, j, e + i] += SG[i, j]
                for j in range(nu):
                    cR[blk, e + i, e + j] += R[k, i, j]
                cr[blk, e + i] += Sc[i]
            # the stage's rows: its state bounds (inside the block), then its general rows
            o = 0 if s == 0 else ng + (s - 1) * (nx + ng)
            if s > 0:
                for i in range(nx):
                    for j in range(nx):
                        cC[blk, o + i, j] = Ph[i, j]
                    for j in range(nuc):
                        cD[blk, o + i, j] = Gm[i, j]
                    clg[blk, o + i] = lbx[k, i] - cv[i]
                    cug[blk, o + i] = ubx[k, i] - cv[i]
                o += nx
            for i in range(ng):
                row = o + i
                t = 0.0
                for j in range(nx):
                    t += C[k, i, j] * cv[j]
                    for m in range(nx):
                        cC[blk, row, m] += C[k, i, j] * Ph[j, m]
                    for m in range(e):
                        cD[blk, row, m] += C[k, i, j] * Gm[j, m]
                for j in range(nu):
                    cD[blk, row, e + j] += D[k, i, j]
                clg[blk, row] = lg[k, i] - t
                cug[blk, row] = ug[k, i] - t
                csoft[blk, row] = soft[k, i]
                cZs[blk, row] = Zs[k, i]
                czs[blk, row] = zs[k, i]
            # the next state: Ph <- A Ph, Gm <- A Gm + B E_s, cv <- A cv + b
            _product(A[k], Ph, Ph_next, nx, nx)
            Ph[:] = Ph_next
            _product(A[k], Gm, Gm_next, nx, e)
            Gm[:, :e] = Gm_next[:, :e]
            for i in range(nx):
                for j in range(nu):
                    Gm[i, e + j] = B[k, i, j]
                t = b[k, i]
                for m in range(nx):
                    t += A[k, i, m] * cv[m]
                cv_next[i] = t
            for i in range(nx):
                cv[i] = cv_next[i]
        cA[blk] = Ph
        cB[blk] = Gm
        cb[blk] = cv
    # the terminal stage as it is (its rows first, the others absent)
    cQ[Nc] = Q[N]
    cq[Nc] = q[N]
    for i in range(nx):
        clbx[Nc, i], cubx[Nc, i] = lbx[N, i], ubx[N, i]
    for i in range(ng):
        for j in range(nx):
            cC[Nc, i, j] = C[N, i, j]
        clg[Nc, i], cug[Nc, i] = lg[N, i], ug[N, i]
        csoft[Nc, i] = soft[N, i]
        cZs[Nc, i], czs[Nc, i] = Zs[N, i], zs[N, i]
    return offset


@njit(cache=True, nogil=True)
def _product(X, Y, out, rows, cols):  # pragma: no cover - compiled
    """``out[:rows, :cols] = X[:rows] @ Y[:, :cols]``."""
    for i in range(rows):
        for j in range(cols):
            t = 0.0
            for m in range(X.shape[1]):
                t += X[i, m] * Y[m, j]
            out[i, j] = t


@njit(cache=True, nogil=True)
def _add_transposed_product(X, Y, out, rows, cols):  # pragma: no cover - compiled
    """``out[:rows, :cols] += X[:, :rows]' @ Y[:, :cols]``."""
    for i in range(rows):
        for j in range(cols):
            t = 0.0
            for m in range(X.shape[0]):
                t += X[m, i] * Y[m, j]
            out[i, j] += t
