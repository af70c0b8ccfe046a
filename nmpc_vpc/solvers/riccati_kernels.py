"""The compiled kernels of the ``"riccati"`` solver (docs/formulation.md §12.2).

Two methods on a stage-structured QP (:class:`~nmpc_vpc.ocp_qp.OcpQP`) whose Newton
systems are all solved by a backward Riccati recursion over the stages, each costing
``O(N (nx + nu)^3)``, never the ``O((N (nx + nu))^3)`` of a factorization of the whole
KKT matrix: :func:`solve_alm`, semismooth Newton on the augmented Lagrangian, and
:func:`solve_ipm`, Mehrotra's primal-dual interior-point method; :func:`solve` runs the
first and, if it does not converge, the second.

Every one-sided finite bound is an inequality ``a'v <= b`` (a "slot": two, lower and
upper, per state entry, input entry, general row and soft slack; :func:`slot_offsets`).
A method gives each slot a weight and a right-hand side term of the Newton LQ; the soft
rows' slack variables are eliminated stage by stage before the recursion, so that it
only sees states and inputs.

This file is a template: the sizes ``NX, NU, NG`` are filled in by
:mod:`.riccati_codegen`, which compiles a copy per size. Everything is allocated once, in
:func:`workspace`; a solve allocates nothing (but :func:`solve`'s output vectors, given).
"""

from __future__ import annotations

import math

from ..jit import njit
from ..kkt import certifies
from ..ocp_kkt import ocp_kkt_flat
from .riccati_workspace import Workspace, slot_offsets, workspace

__all__ = ["Workspace", "certified", "checked_point", "flat_solution", "qp_solve",
           "slot_offsets", "solve", "solve_alm", "solve_ipm", "workspace"]

#: Return codes of the solvers.
SOLVED, MAX_ITER, NOT_CONVEX, NOT_FINITE, WRONG_SIZES, STALLED, REFUTED, HANDED_OVER = range(8)
#: The ALM's code for a solve that did not run it (:func:`solve`'s back-off).
SKIPPED = 8

#: The sizes this copy of the kernels is compiled for: constants, so that every loop over
#: a state, input or row has a bound known to the compiler (which unrolls and pipelines
#: it). :func:`nmpc_vpc.solvers.riccati_codegen.kernels_for` writes the copy for given
#: sizes; this template itself is never run (its drivers answer WRONG_SIZES).
NX, NU, NG = -1, -1, -1  # @sizes

#: Whether :func:`qp_solve` takes the stage-structured network's workspace (the compiled
#: structured step's solver callback makes one only for a solver that does).
TAKES_NETWORK = False
#: Fraction of the step to the boundary taken (keeps the iterates interior).
STEP_FRACTION = 0.995
#: The ALM's penalty starts at least this many times the largest weight ``Zs`` of a soft
#: row: a soft row's multiplier converges like ``Zs / (Zs + rho)`` per update (§12.2);
#: no higher than RHO_MAX, where it also stops growing (stiffer, the Newton LQ loses its
#: pivots: from about 1e16 a convex QP looked not strictly convex to it).
RHO_OVER_SOFT = 1e4
RHO_MAX = 1e10
#: The IPM first runs our residual check on a feasible iterate whose complementarity sum
#: is below this many times ``tol`` (and stops if it certifies; a failed check sets the
#: next try lower, :func:`solve_ipm`); the absolute test is 0.1.
NEAR_GAP = 1e3
#: The most solves in a row :func:`solve` gives to the IPM alone after the ALM handed
#: its QPs over (its back-off doubles from 1 up to this; §12.2).
ALM_BACKOFF_MAX = 8


@njit(cache=True, nogil=True)
def cholesky(M, L, n):  # pragma: no cover - compiled
    """Lower Cholesky factor of ``M[:n, :n]`` into ``L``; False if not positive
    definite (or not finite)."""
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 1e-300:
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            v = M[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(cache=True, nogil=True)
def _lower_solve(L, v, n):  # pragma: no cover - compiled
    """``v <- L^-1 v`` in place."""
    for i in range(n):
        s = v[i]
        for k in range(i):
            s -= L[i, k] * v[k]
        v[i] = s / L[i, i]


@njit(cache=True, nogil=True)
def _upper_solve(L, v, n):  # pragma: no cover - compiled
    """``v <- L^-T v`` in place."""
    for i in range(n - 1, -1, -1):
        s = v[i]
        for k in range(i + 1, n):
            s -= L[k, i] * v[k]
        v[i] = s / L[i, i]


@njit(cache=True, nogil=True)
def _init_slots(lbx, ubx, lbu, ubu, lg, ug, soft, act, bnd, N):  # pragma: no cover - compiled
    """Which slots exist (finite bounds; not x0's when it is fixed), in ``a'v <= b`` form.
    Returns whether x0 is fixed (its bounds equal)."""
    # (fix0 is found here, not passed: a flag set in the caller reaches a callee first as a
    # literal, and numba would compile this function once more for it)
    fix0 = True
    for i in range(NX):
        if not lbx[0, i] == ubx[0, i]:
            fix0 = False
    ox, ou, og, os_, M = slot_offsets(N, NX, NU, NG)
    for j in range(M):
        act[j] = 0.0
        bnd[j] = 0.0
    for k in range(N + 1):
        for i in range(NX):
            if k == 0 and fix0:
                continue
            j = ox + (k * NX + i) * 2
            if math.isfinite(lbx[k, i]):
                act[j], bnd[j] = 1.0, -lbx[k, i]
            if math.isfinite(ubx[k, i]):
                act[j + 1], bnd[j + 1] = 1.0, ubx[k, i]
        for i in range(NG):
            j = og + (k * NG + i) * 2
            if math.isfinite(lg[k, i]):
                act[j], bnd[j] = 1.0, -lg[k, i]
                if soft[k, i]:
                    act[os_ + (k * NG + i) * 2] = 1.0
            if math.isfinite(ug[k, i]):
                act[j + 1], bnd[j + 1] = 1.0, ug[k, i]
                if soft[k, i]:
                    act[os_ + (k * NG + i) * 2 + 1] = 1.0
    for k in range(N):
        for i in range(NU):
            j = ou + (k * NU + i) * 2
            if math.isfinite(lbu[k, i]):
                act[j], bnd[j] = 1.0, -lbu[k, i]
            if math.isfinite(ubu[k, i]):
                act[j + 1], bnd[j + 1] = 1.0, ubu[k, i]
    return fix0


@njit(cache=True, nogil=True)
def slot_residuals(A, B, b, Q, S, R, q, r, C, D, Zs, zs, x, u, y, sv, t, lam, act, bnd,
                   rp, e, fx, fu, gv, z0, fix0, N):  # pragma: no cover - compiled
    """Slot residuals ``r_p = a'v + t - b``, dynamics defects ``e = A x + B u + b -
    x+``, f's gradient; returns ``(max |r_p|, max |e|, max stationarity, mu, slots, the
    stationarity's scale, its sum of squares)``."""
    ox, ou, og, os_, _ = slot_offsets(N, NX, NU, NG)
    rp_max = e_max = rd_max = rd_sq = 0.0
    comp = 0.0
    dscale = 1.0  # the largest gradient entry or multiplier (the dual residual's scale)
    m = 0
    for k in range(N + 1):
        # f's gradient
        for i in range(NX):
            s = q[k, i]
            for j in range(NX):
                s += Q[k, i, j] * x[k, j]
            if k < N:
                for j in range(NU):
                    s += S[k, j, i] * u[k, j]
            fx[k, i] = s
            dscale = max(dscale, abs(s))
        if k < N:
            for i in range(NU):
                s = r[k, i]
                for j in range(NU):
                    s += R[k, i, j] * u[k, j]
                for j in range(NX):
                    s += S[k, i, j] * x[k, j]
                fu[k, i] = s
                dscale = max(dscale, abs(s))
            for i in range(NX):
                s = b[k, i]
                for j in range(NX):
                    s += A[k, i, j] * x[k, j]
                for j in range(NU):
                    s += B[k, i, j] * u[k, j]
                e[k, i] = s - x[k + 1, i]
                e_max = max(e_max, abs(e[k, i]))
        # general rows
        for i in range(NG):
            s = 0.0
            for j in range(NX):
                s += C[k, i, j] * x[k, j]
            if k < N:
                for j in range(NU):
                    s += D[k, i, j] * u[k, j]
            gv[k, i] = s
        # slots and stationarity of this stage's states
        for i in range(NX):
            rd = fx[k, i]
            if k < N:
                for j in range(NX):
                    rd += A[k, j, i] * y[k, j]
            if k > 0:
                rd -= y[k - 1, i]
            for j in range(NG):
                gi = og + (k * NG + j) * 2
                rd += C[k, j, i] * (lam[gi + 1] - lam[gi])
            if k == 0 and fix0:
                z0[i] = -rd  # the multiplier of x0's bound
                continue
            for side in range(2):
                jj = ox + (k * NX + i) * 2 + side
                if act[jj] > 0.0:
                    sg = 2.0 * side - 1.0
                    rp[jj] = sg * x[k, i] + t[jj] - bnd[jj]
                    rp_max = max(rp_max, abs(rp[jj]))
                    rd += sg * lam[jj]
                    comp += lam[jj] * t[jj]
                    m += 1
            rd_max = max(rd_max, abs(rd))
            rd_sq += rd * rd
        if k < N:
            for i in range(NU):
                rd = fu[k, i]
                for j in range(NX):
                    rd += B[k, j, i] * y[k, j]
                for j in range(NG):
                    gi = og + (k * NG + j) * 2
                    rd += D[k, j, i] * (lam[gi + 1] - lam[gi])
                for side in range(2):
                    jj = ou + (k * NU + i) * 2 + side
                    if act[jj] > 0.0:
                        sg = 2.0 * side - 1.0
                        rp[jj] = sg * u[k, i] + t[jj] - bnd[jj]
                        rp_max = max(rp_max, abs(rp[jj]))
                        rd += sg * lam[jj]
                        comp += lam[jj] * t[jj]
                        m += 1
                rd_max = max(rd_max, abs(rd))
                rd_sq += rd * rd
        for i in range(NG):
            for side in range(2):
                jj = og + (k * NG + i) * 2 + side
                if act[jj] == 0.0:
                    continue
                sg = 2.0 * side - 1.0
                js = os_ + (k * NG + i) * 2 + side
                s_var = sv[k, i, side] if act[js] > 0.0 else 0.0
                rp[jj] = sg * gv[k, i] - s_var + t[jj] - bnd[jj]
                rp_max = max(rp_max, abs(rp[jj]))
                comp += lam[jj] * t[jj]
                m += 1
                if act[js] > 0.0:
                    rp[js] = -s_var + t[js]
                    rp_max = max(rp_max, abs(rp[js]))
                    comp += lam[js] * t[js]
                    m += 1
                    rd = Zs[k, i] * s_var + zs[k, i] - lam[jj] - lam[js]
                    rd_max = max(rd_max, abs(rd))
                    rd_sq += rd * rd
                    dscale = max(dscale, abs(zs[k, i]), lam[js])
                dscale = max(dscale, lam[jj])
    mu = comp / m if m > 0 else 0.0
    return rp_max, e_max, rd_max, mu, m, dscale, rd_sq


@njit(cache=True, nogil=True)
def _stationarity(A, B, C, D, Zs, zs, sv, fx, fu, y, lam, act, z0, fix0, N
                  ):  # pragma: no cover - compiled
    """:func:`slot_residuals`' stationarity (and x0's bound multiplier ``z0``) at the point it
    last saw, with new multipliers: ``f``'s gradient ``fx``, ``fu`` is still that point's,
    so only the multiplier terms are summed again, in the same order (the same numbers:
    a change to one of the two sums is a change to both). Returns ``(max stationarity,
    its scale)``."""
    ox, ou, og, os_, _ = slot_offsets(N, NX, NU, NG)
    rd_max = 0.0
    dscale = 1.0
    for k in range(N + 1):
        for i in range(NX):
            dscale = max(dscale, abs(fx[k, i]))
            rd = fx[k, i]
            if k < N:
                for j in range(NX):
                    rd += A[k, j, i] * y[k, j]
            if k > 0:
                rd -= y[k - 1, i]
            for j in range(NG):
                gi = og + (k * NG + j) * 2
                rd += C[k, j, i] * (lam[gi + 1] - lam[gi])
            if k == 0 and fix0:
                z0[i] = -rd
                continue
            for side in range(2):
                jj = ox + (k * NX + i) * 2 + side
                if act[jj] > 0.0:
                    rd += (2.0 * side - 1.0) * lam[jj]
            rd_max = max(rd_max, abs(rd))
        if k < N:
            for i in range(NU):
                dscale = max(dscale, abs(fu[k, i]))
                rd = fu[k, i]
                for j in range(NX):
                    rd += B[k, j, i] * y[k, j]
                for j in range(NG):
                    gi = og + (k * NG + j) * 2
                    rd += D[k, j, i] * (lam[gi + 1] - lam[gi])
                for side in range(2):
                    jj = ou + (k * NU + i) * 2 + side
                    if act[jj] > 0.0:
                        rd += (2.0 * side - 1.0) * lam[jj]
                rd_max = max(rd_max, abs(rd))
        for i in range(NG):
            for side in range(2):
                jj = og + (k * NG + i) * 2 + side
                if act[jj] == 0.0:
                    continue
                js = os_ + (k * NG + i) * 2 + side
                if act[js] > 0.0:
                    rd = Zs[k, i] * sv[k, i, side] + zs[k, i] - lam[jj] - lam[js]
                    rd_max = max(rd_max, abs(rd))
                    dscale = max(dscale, abs(zs[k, i]), lam[js])
                dscale = max(dscale, lam[jj])
    return rd_max, dscale


@njit(cache=True, nogil=True)
def _newton_matrices(Q, S, R, C, D, Zs, act, sig, Qt, Rt, St, hs, N):  # pragma: no cover - compiled
    """The Newton LQ's Hessian blocks: f's plus ``sig_j a_j a_j'`` of every slot, the soft
    slacks eliminated (``hs``: each slack's own Hessian, kept for the right-hand side)."""
    ox, ou, og, os_, _ = slot_offsets(N, NX, NU, NG)
    for k in range(N + 1):
        for i in range(NX):
            for j in range(NX):
                Qt[k, i, j] = Q[k, i, j]
            jj = ox + (k * NX + i) * 2
            Qt[k, i, i] += act[jj] * sig[jj] + act[jj + 1] * sig[jj + 1]
        if k < N:
            for i in range(NU):
                for j in range(NU):
                    Rt[k, i, j] = R[k, i, j]
                for j in range(NX):
                    St[k, i, j] = S[k, i, j]
                jj = ou + (k * NU + i) * 2
                Rt[k, i, i] += act[jj] * sig[jj] + act[jj + 1] * sig[jj + 1]
        for i in range(NG):
            sg_eff = 0.0
            for side in range(2):
                jj = og + (k * NG + i) * 2 + side
                if act[jj] == 0.0:
                    continue
                js = os_ + (k * NG + i) * 2 + side
                if act[js] > 0.0:  # eliminate the slack: sigma (1 - sigma / h)
                    hh = Zs[k, i] + sig[jj] + sig[js]
                    hs[k, i, side] = hh
                    sg_eff += sig[jj] * (1.0 - sig[jj] / hh) if hh > 0.0 else 0.0
                else:
                    sg_eff += sig[jj]
            if sg_eff == 0.0:
                continue
            for a in range(NX):
                ca_ = sg_eff * C[k, i, a]
                for c in range(NX):
                    Qt[k, a, c] += ca_ * C[k, i, c]
            if k < N:
                for a in range(NU):
                    da = sg_eff * D[k, i, a]
                    for c in range(NU):
                        Rt[k, a, c] += da * D[k, i, c]
                    for c in range(NX):
                        St[k, a, c] += da * C[k, i, c]


@njit(cache=True, nogil=True)
def _newton_rhs(C, D, Zs, zs, act, sig, w, sv, fx, fu, hs, gs, gx, gu, N
                ):  # pragma: no cover - compiled
    """The Newton LQ's gradients: f's plus ``w_j a_j`` of every slot, the soft slacks
    eliminated (``gs``: each slack's own gradient, kept for its recovery)."""
    ox, ou, og, os_, _ = slot_offsets(N, NX, NU, NG)
    for k in range(N + 1):
        for i in range(NX):
            jj = ox + (k * NX + i) * 2
            gx[k, i] = fx[k, i] + act[jj + 1] * w[jj + 1] - act[jj] * w[jj]
        if k < N:
            for i in range(NU):
                jj = ou + (k * NU + i) * 2
                gu[k, i] = fu[k, i] + act[jj + 1] * w[jj + 1] - act[jj] * w[jj]
        for i in range(NG):
            gam = 0.0
            for side in range(2):
                jj = og + (k * NG + i) * 2 + side
                if act[jj] == 0.0:
                    continue
                wr = w[jj]
                js = os_ + (k * NG + i) * 2 + side
                if act[js] > 0.0:
                    # the slack's gradient: f's plus its row's and its bound's terms
                    g_s = Zs[k, i] * sv[k, i, side] + zs[k, i] - wr - w[js]
                    gs[k, i, side] = g_s
                    if hs[k, i, side] > 0.0:
                        wr += sig[jj] * g_s / hs[k, i, side]
                gam += (2.0 * side - 1.0) * wr
            if gam == 0.0:
                continue
            for a in range(NX):
                gx[k, a] += C[k, i, a] * gam
            if k < N:
                for a in range(NU):
                    gu[k, a] += D[k, i, a] * gam


# @unrolled: from here to "@end-unrolled", riccati_unrolled writes these two functions
# as straight-line code for small sizes (§12.9); the loops below are the reference, and
# give the same bits.
@njit(cache=True, nogil=True)
def _factor(A, B, Qt, Rt, St, P, L, Ls, PA, PB, Rk, N):  # pragma: no cover - compiled
    """The backward Riccati recursion's matrices: ``P_k``, ``chol(R_k)``, ``L^-1 S_k``
    (§12.2). False if some ``R_k`` is not positive definite. (Every entry is a sum in a
    scalar, stored once: a store into an array may alias any other array to the
    compiler, which would then load again what it had; ``P_k`` is computed on its lower
    triangle and mirrored, exactly symmetric.)"""
    for i in range(NX):
        for j in range(NX):
            P[N, i, j] = Qt[N, i, j]
    for k in range(N - 1, -1, -1):
        Pk1, Ak, Bk = P[k + 1], A[k], B[k]
        for i in range(NX):
            for j in range(NX):
                s = 0.0
                for m in range(NX):
                    s += Pk1[i, m] * Ak[m, j]
                PA[i, j] = s
            for j in range(NU):
                s = 0.0
                for m in range(NX):
                    s += Pk1[i, m] * Bk[m, j]
                PB[i, j] = s
        Lsk, Pk, Lk = Ls[k], P[k], L[k]
        for i in range(NU):
            for j in range(NU):
                s = Rt[k, i, j]
                for m in range(NX):
                    s += Bk[m, i] * PB[m, j]
                Rk[i, j] = s
            for j in range(NX):
                s = St[k, i, j]  # S_k for now
                for m in range(NX):
                    s += Bk[m, i] * PA[m, j]
                Lsk[i, j] = s
        if not cholesky(Rk, Lk, NU):
            return False
        for i in range(NU):  # Ls <- L^-1 S_k, row by row
            d = 1.0 / Lk[i, i]
            for j in range(NX):
                s = Lsk[i, j]
                for m in range(i):
                    s -= Lk[i, m] * Lsk[m, j]
                Lsk[i, j] = s * d
        for i in range(NX):
            for j in range(i + 1):
                s = Qt[k, i, j]
                for m in range(NX):
                    s += Ak[m, i] * PA[m, j]
                for m in range(NU):
                    s -= Lsk[m, i] * Lsk[m, j]
                Pk[i, j] = s
        for i in range(NX):
            for j in range(i + 1, NX):
                Pk[i, j] = Pk[j, i]
    return True


@njit(cache=True, nogil=True)
def _solve(A, B, P, p, L, Ls, ls, gx, gu, e, dx, du, ynew, L0, h, v, fix0, N
           ):  # pragma: no cover - compiled
    """The Riccati recursion's vectors and the forward pass: the Newton step ``(dx, du)``
    and the new dynamics multipliers. False if a free ``x0``'s ``P_0`` is singular."""
    for i in range(NX):
        p[N, i] = gx[N, i]
    for k in range(N - 1, -1, -1):
        for i in range(NX):
            s = p[k + 1, i]
            for j in range(NX):
                s += P[k + 1, i, j] * e[k, j]
            h[i] = s
        for i in range(NU):
            s = gu[k, i]
            for m in range(NX):
                s += B[k, m, i] * h[m]
            ls[k, i] = s
        _lower_solve(L[k], ls[k], NU)
        for i in range(NX):
            s = gx[k, i]
            for m in range(NX):
                s += A[k, m, i] * h[m]
            for m in range(NU):
                s -= Ls[k, m, i] * ls[k, m]
            p[k, i] = s
    if fix0:
        for i in range(NX):
            dx[0, i] = 0.0
    else:  # x0 free: P_0 dx_0 = -p_0
        if not cholesky(P[0], L0, NX):
            return False
        for i in range(NX):
            dx[0, i] = -p[0, i]
        _lower_solve(L0, dx[0], NX)
        _upper_solve(L0, dx[0], NX)
    for k in range(N):
        for i in range(NU):
            s = ls[k, i]
            for j in range(NX):
                s += Ls[k, i, j] * dx[k, j]
            v[i] = s
        _upper_solve(L[k], v, NU)
        for i in range(NU):
            du[k, i] = -v[i]
        for i in range(NX):
            s = e[k, i]
            for j in range(NX):
                s += A[k, i, j] * dx[k, j]
            for j in range(NU):
                s += B[k, i, j] * du[k, j]
            dx[k + 1, i] = s
        for i in range(NX):
            s = p[k + 1, i]
            for j in range(NX):
                s += P[k + 1, i, j] * dx[k + 1, j]
            ynew[k, i] = s
    return True


# @end-unrolled


@njit(cache=True, nogil=True)
def _directions(C, D, act, sig, dx, du, dsv, gs, hs, gv_step, d, N):  # pragma: no cover - compiled
    """From the Riccati step ``(dx, du)``: the soft slacks' steps ``dsv`` and every slot's
    ``d_j = a_j' dv``."""
    ox, ou, og, os_, _ = slot_offsets(N, NX, NU, NG)
    for k in range(N + 1):
        for i in range(NX):
            jj = ox + (k * NX + i) * 2
            d[jj], d[jj + 1] = -dx[k, i], dx[k, i]
        if k < N:
            for i in range(NU):
                jj = ou + (k * NU + i) * 2
                d[jj], d[jj + 1] = -du[k, i], du[k, i]
        for i in range(NG):
            s = 0.0
            for j in range(NX):
                s += C[k, i, j] * dx[k, j]
            if k < N:
                for j in range(NU):
                    s += D[k, i, j] * du[k, j]
            gv_step[k, i] = s
            for side in range(2):
                jj = og + (k * NG + i) * 2 + side
                js = os_ + (k * NG + i) * 2 + side
                sg = 2.0 * side - 1.0
                ds = 0.0
                if act[jj] > 0.0 and act[js] > 0.0 and hs[k, i, side] > 0.0:
                    ds = (-gs[k, i, side] + sg * sig[jj] * s) / hs[k, i, side]
                dsv[k, i, side] = ds
                d[js] = -ds
                d[jj] = sg * s - ds


@njit(cache=True, nogil=True)
def _ipm_steps(slots, t, lam, rp, ec, d, dt, dl):  # pragma: no cover - compiled
    """The slots' ``dt`` and ``dlam`` of an interior-point step; returns the largest step
    lengths in ``(0, 1]`` that keep every ``t`` (the primal step's) and every ``lam`` (the
    dual step's) nonnegative: the two take their own lengths (§12.2)."""
    a_p = a_d = 1.0
    for jj in range(1, slots[0] + 1):
        j = slots[jj]
        dt[j] = -rp[j] - d[j]
        dl[j] = -lam[j] - (ec[j] + lam[j] * dt[j]) / t[j]
        if dt[j] < 0.0:
            a_p = min(a_p, -t[j] / dt[j])
        if dl[j] < 0.0:
            a_d = min(a_d, -lam[j] / dl[j])
    return a_p, a_d


@njit(cache=True, nogil=True, inline="always")
def start_point(lbx, ubx, lbu, ubu, lg, ug, soft, ws, N):  # pragma: no cover - compiled
    """The slots of this QP (``ws.act``, and listed in ``ws.slots``: their count, then
    their indices), and the origin as the primal start (x0 at its value; for an RTI step
    the origin is the shifted plan). Returns whether x0 is fixed."""
    fix0 = _init_slots(lbx, ubx, lbu, ubu, lg, ug, soft, ws.act, ws.bnd, N)
    na = 0
    for j in range(ws.act.shape[0]):  # the slots that exist, listed
        if ws.act[j] > 0.0:
            na += 1
            ws.slots[na] = j
    ws.slots[0] = na
    ws.x[:, :] = 0.0
    ws.u[:, :] = 0.0
    ws.y[:, :] = 0.0
    ws.sv[:, :, :] = 0.0
    if fix0:
        for i in range(NX):
            ws.x[0, i] = lbx[0, i]
    return fix0


@njit(cache=True, nogil=True, inline="always")
def newton_factor(A, B, Q, S, R, C, D, Zs, ws, N):  # pragma: no cover - compiled
    """The Newton LQ's matrices for the weights ``ws.sig``, factored by the Riccati
    recursion. False if a pivot is not positive."""
    _newton_matrices(Q, S, R, C, D, Zs, ws.act, ws.sig, ws.Qt, ws.Rt, ws.St, ws.hs, N)
    return _factor(A, B, ws.Qt, ws.Rt, ws.St, ws.P, ws.L, ws.Ls, ws.PA, ws.PB, ws.Rk, N)


@njit(cache=True, nogil=True)
def newton_solve(A, B, C, D, Zs, zs, ws, fix0, N):  # pragma: no cover - compiled
    """The Newton LQ with the right-hand side ``ws.w`` solved on the last factorization
    (:func:`newton_factor`): ``ws.dx, du, dsv, ynew, d``. False if a pivot is not
    positive."""
    _newton_rhs(C, D, Zs, zs, ws.act, ws.sig, ws.w, ws.sv, ws.fx, ws.fu, ws.hs, ws.gs, ws.gx,
                ws.gu, N)
    if not _solve(A, B, ws.P, ws.p, ws.L, ws.Ls, ws.ls, ws.gx, ws.gu, ws.e, ws.dx, ws.du,
                  ws.ynew, ws.L0, ws.h, ws.v, fix0, N):
        return False
    _directions(C, D, ws.act, ws.sig, ws.dx, ws.du, ws.dsv, ws.gs, ws.hs, ws.gv_step, ws.d, N)
    return True


@njit(cache=True, nogil=True)
def newton_lq_step(A, B, Q, S, R, C, D, Zs, zs, ws, fix0, N):  # pragma: no cover - compiled
    """One Newton LQ (weights ``ws.sig``, right-hand side ``ws.w``), factored and solved
    by the Riccati recursion: ``ws.dx, du, dsv, ynew, d``. False if a pivot is not
    positive. (Factor and solve are separate functions, not one with a flag: a flag
    passed as a constant is a literal to numba, which compiles a copy per value.)"""
    return newton_factor(A, B, Q, S, R, C, D, Zs, ws, N) and newton_solve(
        A, B, C, D, Zs, zs, ws, fix0, N)


@njit(cache=True, nogil=True, inline="always")
def _move(ws, alpha, alpha_y, N):  # pragma: no cover - compiled
    """``v += alpha dv`` and ``y += alpha_y (y_new - y)``."""
    for k in range(N + 1):
        for i in range(NX):
            ws.x[k, i] += alpha * ws.dx[k, i]
        for i in range(NG):
            for side in range(2):
                ws.sv[k, i, side] += alpha * ws.dsv[k, i, side]
    for k in range(N):
        for i in range(NU):
            ws.u[k, i] += alpha * ws.du[k, i]
        for i in range(NX):
            ws.y[k, i] += alpha_y * (ws.ynew[k, i] - ws.y[k, i])


@njit(cache=True, nogil=True)
def solve_ipm(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs,
              ws, tol, max_iter, xi, ui, sli, sui, v, y, z, zb, kkt
              ):  # pragma: no cover - compiled
    """Mehrotra's predictor-corrector interior-point method (§12.2) on the OcpQP given by
    its arrays, in the workspace ``ws`` (:func:`workspace`).

    Returns ``(code, iterations, mu)``: :data:`SOLVED` when every residual (stationarity,
    dynamics, the slots' ``r_p``, the sum of the complementarity products) is below
    ``tol``, or, once the iterate is near that, as soon as our residual check certifies
    it (and when it certifies the last iterate); :data:`MAX_ITER`, :data:`STALLED`,
    :data:`NOT_CONVEX` (a Riccati pivot was not positive) or :data:`NOT_FINITE`
    otherwise. The point (of the first three) is left in
    ``ws``, written into ``v, y, z, zb`` with our check of it in ``kkt``
    (:func:`checked_point`).
    """
    N = A.shape[0]
    if A.shape[1] != NX or B.shape[2] != NU or C.shape[1] != NG:
        return WRONG_SIZES, 0, 0.0
    t, lam, rp, ec, act, slots = ws.t, ws.lam, ws.rp, ws.ec, ws.act, ws.slots
    M = t.shape[0]
    fix0 = start_point(lbx, ubx, lbu, ubu, lg, ug, soft, ws, N)
    na = slots[0]  # the passes over slots below take the slots that exist only
    # the slots' slacks at their distance to the bound, at least 1; unit multipliers
    slot_residuals(A, B, b, Q, S, R, q, r, C, D, Zs, zs, ws.x, ws.u, ws.y, ws.sv, ws.zero, lam,
               act, ws.bnd, rp, ws.e, ws.fx, ws.fu, ws.gv, ws.z0, fix0, N)
    for j in range(M):  # (the others: zero weights and terms in every Newton LQ)
        t[j] = max(-rp[j], 1.0) if act[j] > 0.0 else 1.0
        lam[j] = act[j]
        ws.sig[j] = ws.w[j] = ec[j] = 0.0
    mu = 0.0
    it = 0
    code = MAX_ITER
    near = NEAR_GAP * tol  # the complementarity sum below which our check is worth a try
    for it in range(max_iter + 1):
        rp_max, e_max, rd_max, mu, m, dscale, _ = slot_residuals(
            A, B, b, Q, S, R, q, r, C, D, Zs, zs, ws.x, ws.u, ws.y, ws.sv, t, lam, act, ws.bnd,
            rp, ws.e, ws.fx, ws.fu, ws.gv, ws.z0, fix0, N)
        if not (math.isfinite(rp_max) and math.isfinite(e_max) and math.isfinite(rd_max)
                and math.isfinite(mu)):
            return NOT_FINITE, it, mu
        # stationarity relative to its scale, as our check (§4.4); the sum of lam t, a
        # part of the duality gap our check measures (§4.3), with a margin
        feasible = rp_max <= tol and e_max <= tol and rd_max <= tol * dscale
        if feasible and mu * m <= 0.1 * tol:
            code = SOLVED
            break
        if feasible and mu * m <= near:
            # Feasible, the gap small but above the absolute test: our check, which
            # judges the answer, measures the gap relative to its scale (§4.4) and often
            # passes it here, two iterations before the test above on long horizons. (A
            # QP that stands for another, partially condensed, is judged on that other and
            # solved again if that fails: §12.8.2.)
            res = checked_point(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug,
                                soft, Zs, zs, ws, xi, ui, sli, sui, v, y, z, zb)
            if certified(res, tol):
                for i in range(9):
                    kkt[i] = res[i]
                return SOLVED, it, mu
            # The gap of a feasible iterate is mostly the complementarity sum: the check is
            # tried again once that sum has fallen by the factor the gap missed by. (A
            # check costs a third of an iteration, and ran at every one until it passed;
            # should the gap fall faster, the last iterate is checked below all the same.)
            want = tol * res[7]
            if res[2] > want:  # (NaN: no; an infinite gap: not before the end)
                near = mu * m * (want / res[2])
        if it == max_iter:
            break
        for jj in range(1, na + 1):  # predictor (affine scaling)
            j = slots[jj]
            ec[j] = 0.0
            ws.sig[j] = lam[j] / t[j]
            ws.w[j] = lam[j] * rp[j] / t[j]
        if not newton_lq_step(A, B, Q, S, R, C, D, Zs, zs, ws, fix0, N):
            # far into the iteration the barrier's weights can outgrow the arithmetic:
            # the last iterate is returned, for our check to judge
            if it == 0:
                return NOT_CONVEX, it, mu
            code = STALLED
            break
        a_p, a_d = _ipm_steps(slots, t, lam, rp, ec, ws.d, ws.dt, ws.dl)
        if m > 0:
            mu_aff = 0.0
            for jj in range(1, na + 1):
                j = slots[jj]
                mu_aff += (lam[j] + a_d * ws.dl[j]) * (t[j] + a_p * ws.dt[j])
            mu_aff /= m
            sigma = min((mu_aff / mu) ** 3, 1.0) if mu > 0.0 else 0.0
            # corrector: Mehrotra's second-order term and the centring target
            for jj in range(1, na + 1):
                j = slots[jj]
                ec[j] = ws.dl[j] * ws.dt[j] - sigma * mu
                ws.w[j] = (lam[j] * rp[j] - ec[j]) / t[j]
            newton_solve(A, B, C, D, Zs, zs, ws, fix0, N)
            a_p, a_d = _ipm_steps(slots, t, lam, rp, ec, ws.d, ws.dt, ws.dl)
            a_p, a_d = min(1.0, STEP_FRACTION * a_p), min(1.0, STEP_FRACTION * a_d)
        _move(ws, a_p, a_d, N)
        for jj in range(1, na + 1):
            j = slots[jj]
            t[j] += a_p * ws.dt[j]
            lam[j] += a_d * ws.dl[j]
    res = checked_point(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs,
                        ws, xi, ui, sli, sui, v, y, z, zb)
    for i in range(9):
        kkt[i] = res[i]
    if code != SOLVED and certified(res, tol):  # our check passes the last iterate
        code = SOLVED
    return code, it, mu


@njit(cache=True, nogil=True)
def shift_multipliers(lam, N):  # pragma: no cover - compiled
    """Move every slot's multiplier one stage earlier (the last stage keeps its own): the
    receding-horizon start of the next step's multipliers."""
    ox, ou, og, os_, _ = slot_offsets(N, NX, NU, NG)
    for k in range(N):
        for j in range(2 * NX):
            lam[ox + k * 2 * NX + j] = lam[ox + (k + 1) * 2 * NX + j]
        for j in range(2 * NG):
            lam[og + k * 2 * NG + j] = lam[og + (k + 1) * 2 * NG + j]
            lam[os_ + k * 2 * NG + j] = lam[os_ + (k + 1) * 2 * NG + j]
    for k in range(N - 1):
        for j in range(2 * NU):
            lam[ou + k * 2 * NU + j] = lam[ou + (k + 1) * 2 * NU + j]


@njit(cache=True, nogil=True, inline="always")
def _active_set_held(ws, shift, compare, N):  # pragma: no cover - compiled
    """Whether the IPM's answer in ``ws`` has the active slots (``lam > t``) of the last
    IPM answer (shifted one stage if ``shift``; only if ``compare``); records them. Only
    this QP's slots are compared (a fixed x0's bounds are none, yet the shift moves stage
    1's into their place)."""
    pat = ws.alm[4:]
    if shift:
        shift_multipliers(pat, N)
    held = compare
    for j in range(pat.shape[0]):
        on = 1.0 if ws.act[j] > 0.0 and ws.lam[j] > ws.t[j] else 0.0
        if ws.act[j] > 0.0 and on != pat[j]:
            held = False
        pat[j] = on
    return held


@njit(cache=True, nogil=True)
def _slope(fx, fu, Zs, zs, sv, dx, du, dsv, Q, S, R, soft, N):  # pragma: no cover - compiled
    """``(dv' grad f(v), dv' H dv)`` of the step: the smooth part of the line search."""
    c1 = c2 = 0.0
    for k in range(N + 1):
        for i in range(NX):
            c1 += fx[k, i] * dx[k, i]
            s = 0.0
            for j in range(NX):
                s += Q[k, i, j] * dx[k, j]
            if k < N:
                for j in range(NU):
                    s += 2.0 * S[k, j, i] * du[k, j]
            c2 += s * dx[k, i]
        if k < N:
            for i in range(NU):
                c1 += fu[k, i] * du[k, i]
                s = 0.0
                for j in range(NU):
                    s += R[k, i, j] * du[k, j]
                c2 += s * du[k, i]
        for i in range(NG):
            if soft[k, i]:
                for side in range(2):
                    ds = dsv[k, i, side]
                    c1 += (Zs[k, i] * sv[k, i, side] + zs[k, i]) * ds
                    c2 += Zs[k, i] * ds * ds
    return c1, c2


@njit(cache=True, nogil=True)
def _penalty_slope(alpha, slots, rp, lam, d, rho):  # pragma: no cover - compiled
    """The penalty's part of the line search's derivative at ``alpha``, and its slope."""
    g = h = 0.0
    for jj in range(1, slots[0] + 1):
        j = slots[jj]
        z = rp[j] + alpha * d[j] + lam[j] / rho
        if z > 0.0:
            g += rho * d[j] * z
            h += rho * d[j] * d[j]
    return g, h


@njit(cache=True, nogil=True)
def _line_search(c1, c2, slots, rp, lam, d, rho):  # pragma: no cover - compiled
    """The exact minimizer in ``[0, 1]`` of the augmented Lagrangian along the step: the
    root of its piecewise-linear increasing derivative, by safeguarded Newton steps."""
    g, h = _penalty_slope(1.0, slots, rp, lam, d, rho)
    if c1 + c2 + g <= 0.0:
        return 1.0
    lo, hi, alpha = 0.0, 1.0, 1.0
    for _ in range(60):
        g, h = _penalty_slope(alpha, slots, rp, lam, d, rho)
        der = c1 + alpha * c2 + g
        if der > 0.0:
            hi = alpha
        else:
            lo = alpha
        slope = c2 + h
        nxt = alpha - der / slope if slope > 0.0 else 0.5 * (lo + hi)
        if not lo < nxt < hi:
            nxt = 0.5 * (lo + hi)
        if abs(nxt - alpha) <= 1e-14 * max(1.0, alpha) or hi - lo <= 1e-14:
            return nxt
        alpha = nxt
    return lo


@njit(cache=True, nogil=True, inline="always")
def _step_size(ws, N):  # pragma: no cover - compiled
    """The largest entry of the last Newton step (states, inputs, slacks)."""
    m = 0.0
    for k in range(N + 1):
        for i in range(NX):
            m = max(m, abs(ws.dx[k, i]))
        for i in range(NG):
            m = max(m, abs(ws.dsv[k, i, 0]), abs(ws.dsv[k, i, 1]))
        if k < N:
            for i in range(NU):
                m = max(m, abs(ws.du[k, i]))
    return m


@njit(cache=True, nogil=True, inline="always")
def _size(ws, N):  # pragma: no cover - compiled
    """The largest entry of the point (states, inputs)."""
    m = 0.0
    for k in range(N + 1):
        for i in range(NX):
            m = max(m, abs(ws.x[k, i]))
        if k < N:
            for i in range(NU):
                m = max(m, abs(ws.u[k, i]))
    return m


@njit(cache=True, nogil=True)
def solve_alm(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs,
              ws, tol, max_iter, rho, warm):  # pragma: no cover - compiled
    """Semismooth Newton on the augmented Lagrangian (§12.2) of the OcpQP given by its
    arrays, in ``ws``; the multipliers start from ``ws.lam`` if ``warm``, else zero.

    The dynamics are kept exactly (each Newton step is a Riccati-solved LQ); every slot
    ``a'v <= b`` enters through ``rho/2 max(0, a'v - b + lam/rho)^2``. The inner
    minimization is exact (a piecewise quadratic: it ends when a full step keeps the set
    of active slots), the multipliers are then updated ``lam <- max(0, lam + rho (a'v -
    b))``, and ``rho`` grows tenfold when the violation does not fall by four. A step
    of the first inner problem that the line search cuts ends it: :data:`HANDED_OVER`.

    Returns ``(code, Newton steps, rho)``, as :func:`solve_ipm`.
    """
    N = A.shape[0]
    if A.shape[1] != NX or B.shape[2] != NU or C.shape[1] != NG:
        return WRONG_SIZES, 0, 0.0
    lam, rp, act, sig, w, slots = ws.lam, ws.rp, ws.act, ws.sig, ws.w, ws.slots
    M = lam.shape[0]
    fix0 = start_point(lbx, ubx, lbu, ubu, lg, ug, soft, ws, N)
    na = slots[0]  # the passes over slots below take the slots that exist only
    for j in range(M):
        lam[j] = max(lam[j], 0.0) * act[j] if warm else 0.0
        sig[j] = -act[j]  # no pattern yet (the others: zero weights and terms)
        w[j] = 0.0
    for k in range(N + 1):
        for i in range(NG):
            if soft[k, i]:
                rho = max(rho, min(RHO_OVER_SOFT * Zs[k, i], RHO_MAX))
    newton = 0
    last_full = False
    refactor = True
    viol_prev = math.inf
    updates = 0  # multiplier updates
    while newton <= max_iter:
        rp_max, e_max, _, _, _, _, _ = slot_residuals(
            A, B, b, Q, S, R, q, r, C, D, Zs, zs, ws.x, ws.u, ws.y, ws.sv, ws.zero, lam, act,
            ws.bnd, rp, ws.e, ws.fx, ws.fu, ws.gv, ws.z0, fix0, N)
        if not (math.isfinite(rp_max) and math.isfinite(e_max)):
            return NOT_FINITE, newton, rho
        changed = False
        for jj in range(1, na + 1):
            j = slots[jj]
            on = 0.0
            if rp[j] + lam[j] / rho > 0.0:
                on = rho
            if on != sig[j]:
                changed = True
            sig[j] = on
            w[j] = (rho * rp[j] + lam[j]) if on > 0.0 else 0.0
        if last_full and not changed:
            # The inner minimizer (ws.y holds its dynamics multipliers): update the
            # multipliers and stop when the violation and complementarity are small.
            viol = comp = 0.0
            for jj in range(1, na + 1):
                j = slots[jj]
                viol = max(viol, rp[j])
                comp += w[j] * abs(rp[j])  # (our duality gap counts lam x violation)
                lam[j] = w[j]
            updates += 1
            if viol <= tol and comp <= 0.1 * tol:
                # (comp absolute: our check's gap scale sums inner products, which cancel,
                # so it is often its floor 1, whatever the multipliers' size)
                # stationarity with the new lam (and x0's bound multiplier): exact up to
                # the linear algebra, which a stiff rho can spoil; else refine (one more
                # Newton step on the same active set, not refactored)
                rd_max, dscale = _stationarity(A, B, C, D, Zs, zs, ws.sv, ws.fx, ws.fu,
                                               ws.y, lam, act, ws.z0, fix0, N)
                if rd_max > tol * dscale:
                    last_full = False
                    continue
                return SOLVED, newton, rho
            if viol > 0.25 * viol_prev and rho < RHO_MAX:
                rho *= 10.0
            viol_prev = viol
            last_full = False  # a new inner problem (refactored only if the pattern moves)
            continue
        if newton == max_iter:
            break
        if changed:
            refactor = True
        if refactor and not newton_factor(A, B, Q, S, R, C, D, Zs, ws, N):
            return NOT_CONVEX, newton, rho
        if not newton_solve(A, B, C, D, Zs, zs, ws, fix0, N):
            return NOT_CONVEX, newton, rho
        refactor = False
        newton += 1
        alpha = 1.0
        if e_max <= 1e-3 * tol:  # on the dynamics already: the line search is valid
            c1, c2 = _slope(ws.fx, ws.fu, Zs, zs, ws.sv, ws.dx, ws.du, ws.dsv, Q, S, R, soft, N)
            alpha = _line_search(c1, c2, slots, rp, lam, ws.d, rho)
        _move(ws, alpha, alpha, N)
        # A full step (up to rounding), or one too small to move the point: the active set
        # it was computed for is the inner minimizer's (else the line search would crawl
        # at rounding level without ever updating the multipliers).
        last_full = alpha >= 1.0 - 1e-9 or _step_size(ws, N) <= 1e-14 * (1.0 + _size(ws, N))
        if not last_full and updates == 0:
            # The line search cut a step before the first multiplier update: the warm
            # start's active set is not the solution's, and finding it one cut step (one
            # kink of the inner problem) at a time costs more than the IPM (§12.2).
            return HANDED_OVER, newton, rho
    return MAX_ITER, newton, rho


@njit(cache=True, nogil=True, inline="always")
def flat_solution(ws, lbx, ubx, lg, ug, soft, Zs, zs, xi, ui, sli, sui, v, y, z, zb, N
                  ):  # pragma: no cover - compiled
    """The point in ``ws`` as :meth:`OcpQP.to_qp`'s vectors ``v, y, z, zb`` (its layout
    ``xi, ui, sli, sui``; qpsolvers' signs: ``zb`` negative at a lower bound)."""
    ox, ou, og, os_, _ = slot_offsets(N, NX, NU, NG)
    lam, act = ws.lam, ws.act
    fix0 = True
    for i in range(NX):
        if not lbx[0, i] == ubx[0, i]:
            fix0 = False
    for k in range(N + 1):
        for i in range(NX):
            j = ox + (k * NX + i) * 2
            v[xi[k, i]] = ws.x[k, i]
            zb[xi[k, i]] = ws.z0[i] if k == 0 and fix0 else lam[j + 1] - lam[j]
            if k < N:
                y[k * NX + i] = ws.y[k, i]
        if k < N:
            for i in range(NU):
                j = ou + (k * NU + i) * 2
                v[ui[k, i]] = ws.u[k, i]
                zb[ui[k, i]] = lam[j + 1] - lam[j]
    r = 0
    for k in range(N + 1):
        for i in range(NG):
            j = og + (k * NG + i) * 2
            if math.isfinite(ug[k, i]):
                z[r] = lam[j + 1]
                r += 1
            if math.isfinite(lg[k, i]):
                z[r] = lam[j]
                r += 1
            if not soft[k, i]:
                continue
            for side in range(2):
                idx = sli[k, i] if side == 0 else sui[k, i]
                js = os_ + (k * NG + i) * 2 + side
                if act[js] > 0.0:
                    v[idx], zb[idx] = ws.sv[k, i, side], -lam[js]
                else:  # its side is unbounded, so it has no row: its own minimizer
                    s = max(-zs[k, i] / Zs[k, i], 0.0) if Zs[k, i] > 0.0 else 0.0
                    v[idx], zb[idx] = s, -(Zs[k, i] * s + zs[k, i])


@njit(cache=True, nogil=True)
def checked_point(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs, ws,
                  xi, ui, sli, sui, v, y, z, zb):  # pragma: no cover - compiled
    """The point in ``ws`` written as :func:`flat_solution` writes it, and our residual
    check of it (:func:`~nmpc_vpc.ocp_kkt.ocp_kkt_flat`'s nine numbers)."""
    flat_solution(ws, lbx, ubx, lg, ug, soft, Zs, zs, xi, ui, sli, sui, v, y, z, zb,
                  A.shape[0])
    return ocp_kkt_flat(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs,
                        v, y, z, zb, xi, ui, sli, sui)


@njit(cache=True, nogil=True)
def certified(res, tol):  # pragma: no cover - compiled
    """Whether :func:`checked_point`'s residuals certify the point at ``tol`` (§4.4)."""
    return certifies(res[0], res[1], res[2], res[3], res[5], res[6], res[7], res[8], tol)


@njit(cache=True, nogil=True)
def solve(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs, ws, tol,
          max_iter, alm_steps, rho, shift, warm, xi, ui, sli, sui, v, y, z, zb, kkt
          ):  # pragma: no cover - compiled
    """The solver in one call: the ALM (``alm_steps > 0``; its multipliers shifted one
    stage first if ``shift``, used if ``warm``), then, if it did not converge, the IPM;
    the point written as :meth:`OcpQP.to_qp`'s vectors (:func:`flat_solution`), and our
    residual check of it (:func:`~nmpc_vpc.ocp_kkt.ocp_kkt_flat`, the nine numbers of
    :meth:`OcpQP.check <nmpc_vpc.ocp_qp.OcpQP.check>`) into ``kkt`` (infinite residuals
    when no point was found).

    The ALM backs off (§12.2): from the second solve in a row it handed over, it gives
    the next ``1, 2, 4, ...`` solves (at most :data:`ALM_BACKOFF_MAX`) to the IPM alone;
    a solve it ends itself starts the count again (running out of steps or a refuted
    answer leave it as it is). An IPM answer to a skipped solve with the last IPM
    answer's active slots (shifted if ``shift``, compared if ``warm``) ends the skipping,
    unless the last time it did the ALM failed all the same (then not until the ALM
    succeeds again). The state is ``ws.alm``: the solves left to skip, the hand-overs in
    a row, whether the active-set test is distrusted, whether the coming ALM run is its
    call, and the last IPM answer's active slots; zeros start afresh.

    Returns ``(code, ALM code, Newton steps, IPM iterations, rho, mu)`` (an ALM code of
    -1: not asked for, :data:`SKIPPED`: backed off; an IPM count of -1: not needed).
    """
    N = A.shape[0]
    code, alm_code, newton, ipm_iters, mu = MAX_ITER, -1, 0, -1, 0.0
    for i in range(9):
        kkt[i] = math.inf if i < 4 else (math.nan if i == 4 else 1.0)
    if alm_steps > 0 and ws.alm[0] > 0.0:
        ws.alm[0] -= 1.0
        alm_code = SKIPPED
    elif alm_steps > 0:
        if shift:
            shift_multipliers(ws.lam, N)
        alm_code, newton, rho = solve_alm(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D,
                                          lg, ug, soft, Zs, zs, ws, tol, alm_steps, rho,
                                          warm)
        code = alm_code
    if code == SOLVED:
        # its own test is absolute; the verdict is ours (scale-aware, §4.4): an answer that
        # would not pass it goes to the IPM instead
        res = checked_point(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs,
                            zs, ws, xi, ui, sli, sui, v, y, z, zb)
        if certified(res, tol):
            for i in range(9):
                kkt[i] = res[i]
        else:
            code = alm_code = REFUTED
    back = ws.alm  # [to skip, hand-overs in a row, distrusted, called, slots...]
    if alm_code == SOLVED:
        back[1] = back[2] = back[3] = 0.0
    elif alm_code == HANDED_OVER:
        back[1] += 1.0  # hand-overs in a row
        back[0] = 0.0 if back[1] < 2.0 else min(2.0 ** (back[1] - 2.0), ALM_BACKOFF_MAX)
        if back[3] > 0.0:  # the active-set test called it, and it failed all the same
            back[2], back[3] = 1.0, 0.0
    if code != SOLVED:
        code, ipm_iters, mu = solve_ipm(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg,
                                        ug, soft, Zs, zs, ws, tol, max_iter, xi, ui, sli, sui,
                                        v, y, z, zb, kkt)
        # (recorded after every IPM answer the ALM may follow; a test only where the ALM
        # was skipped: after its own failure the active set holding says nothing of its
        # next start)
        if alm_steps > 0 and _active_set_held(
                ws, shift, warm and code == SOLVED and alm_code == SKIPPED, N) \
                and back[0] > 0.0 and back[2] == 0.0:
            back[0], back[3] = 0.0, 1.0  # its warm start would have held: the next QP's
    return code, alm_code, newton, ipm_iters, rho, mu


@njit(cache=True, nogil=True, inline="always")
def qp_solve(qp, ws, nw, npar, tol, max_iter, alm_steps, rho, shift, warm, xi, ui, sli, sui,
             v, y, z, zb, kkt):  # pragma: no cover - compiled
    """:func:`solve` called as the compiled structured step calls a QP solver: the same
    arguments for every solver of the step (``qp``: the OcpQP's arrays in
    :data:`~nmpc_vpc.step.structured_compiled.QP_FIELDS`' order; ``nw`` and ``npar``, the
    stage-structured network's workspace and parameters, are unused here;
    :func:`nmpc_vpc.solvers.riccati_network.qp_solve` is the network's). Inlined into
    the step's solver callback (:func:`nmpc_vpc.step.structured_solve.solve_entry`; a
    call of at most 30 arguments, which numba can inline), so that its compilation does
    not link the solver's code once more through this wrapper."""
    A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs = qp
    return solve(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs, ws,
                 tol, max_iter, alm_steps, rho, shift, warm, xi, ui, sli, sui, v, y, z, zb, kkt)
