"""Our KKT residuals of a stage-structured QP, stage by stage (docs/formulation.md §12.3).

:func:`ocp_kkt` computes exactly what :func:`nmpc_vpc.kkt.dense_kkt` computes for
:meth:`OcpQP.to_qp() <nmpc_vpc.ocp_qp.OcpQP.to_qp>` (the same residuals, objective and
scales, §4.3-§4.4), without forming that QP: every product is taken stage by stage, in
``O(N (nx + nu)^2)``. The point is given per stage, in qpsolvers' conventions for
``to_qp``'s rows:

- ``x`` ``(N + 1, nx)``, ``u`` ``(N, nu)``, the slacks ``sl``, ``su`` ``(N + 1, ng)`` (zero
  on hard rows);
- ``y`` ``(N, nx)``: the multipliers of the dynamics rows ``A x_k + B u_k - x_{k+1} =
  -b_k``;
- ``zu``, ``zl`` ``(N + 1, ng)``: those of the general rows' upper side
  ``C x + D u - su <= ug`` and lower side ``-(C x + D u) - sl <= -lg`` (zero where the
  bound is infinite), ``>= 0``;
- ``zx``, ``zuu``, ``zsl``, ``zsu``: the bound multipliers of ``x``, ``u`` and the slacks
  (negative where a lower bound is active, positive where an upper bound is).

A non-finite number certifies nothing, as in the dense check.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit
from .kkt import SCALE_FLOOR, all_finite

#: The sizes a copy of this file is compiled for (-1 here: read from the arrays). The
#: ``"riccati"`` kernels check their answers with a copy whose sizes are constants
#: (:func:`nmpc_vpc.solvers.riccati_codegen.ocp_kkt_source`): the same operations in the
#: same order, so the same numbers, about twice as fast (its loops unrolled).
NX, NU, NG = -1, -1, -1  # @sizes


@njit(cache=True, nogil=True)
def _finite2(a):  # pragma: no cover - compiled
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not math.isfinite(a[i, j]):
                return False
    return True


@njit(cache=True, nogil=True)
def _bound_terms(v, lo, hi, zb):  # pragma: no cover - compiled
    """One variable's bound: returns ``(violation, |bound|, lb z contribution, ub z
    contribution, sign violation)``."""
    viol = max(lo - v, v - hi)
    s_bound = 0.0
    if math.isfinite(lo):
        s_bound = abs(lo)
    if math.isfinite(hi):
        s_bound = max(s_bound, abs(hi))
    lbz = ubz = sign = 0.0
    if zb < 0.0:
        if math.isfinite(lo):
            lbz = lo * zb
        else:
            sign = -zb
    elif zb > 0.0:
        if math.isfinite(hi):
            ubz = hi * zb
        else:
            sign = zb
    return viol, s_bound, lbz, ubz, sign


@njit(cache=True, nogil=True)
def ocp_kkt(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs,
            x, u, sl, su, y, zu, zl, zx, zuu, zsl, zsu):  # pragma: no cover - compiled
    """Residuals, objective and scales of an OcpQP at a point (see the module docstring):
    ``(primal, dual, gap, dual_sign, objective, primal_scale, dual_scale, gap_scale,
    sign_scale)``."""
    N = A.shape[0]
    nx, nu, ng = (A.shape[1], B.shape[2], C.shape[1]) if NX < 0 else (NX, NU, NG)
    if not (_finite2(x) and _finite2(u) and _finite2(sl) and _finite2(su)):
        return (math.inf, math.inf, math.inf, math.inf, math.nan, 1.0, 1.0, 1.0, 1.0)
    duals_finite = (_finite2(y) and _finite2(zu) and _finite2(zl) and _finite2(zx)
                    and _finite2(zuu) and _finite2(zsl) and _finite2(zsu))
    # Gradients of the Lagrangian per stage; P v + q apart (for the scales).
    gx = np.zeros((N + 1, nx))
    gu = np.zeros((max(N, 1), nu))
    gsl = np.zeros((N + 1, ng))
    gsu = np.zeros((N + 1, ng))
    xPx = qx = 0.0
    s_px = s_q = s_x = cost = 0.0
    for k in range(N + 1):
        for i in range(nx):
            s = 0.0
            for j in range(nx):
                s += Q[k, i, j] * x[k, j]
                cost = max(cost, abs(Q[k, i, j]))
            if k < N:
                for j in range(nu):
                    s += S[k, j, i] * u[k, j]
                    cost = max(cost, abs(S[k, j, i]))
            gx[k, i] = s + q[k, i]
            xPx += x[k, i] * s
            qx += q[k, i] * x[k, i]
            s_px = max(s_px, abs(s))
            s_q = max(s_q, abs(q[k, i]))
            s_x = max(s_x, abs(x[k, i]))
        if k < N:
            for i in range(nu):
                s = 0.0
                for j in range(nu):
                    s += R[k, i, j] * u[k, j]
                    cost = max(cost, abs(R[k, i, j]))
                for j in range(nx):
                    s += S[k, i, j] * x[k, j]
                gu[k, i] = s + r[k, i]
                xPx += u[k, i] * s
                qx += r[k, i] * u[k, i]
                s_px = max(s_px, abs(s))
                s_q = max(s_q, abs(r[k, i]))
                s_x = max(s_x, abs(u[k, i]))
        for i in range(ng):
            if soft[k, i]:
                for sv, g in ((sl[k, i], gsl), (su[k, i], gsu)):
                    s = Zs[k, i] * sv
                    cost = max(cost, abs(Zs[k, i]))
                    g[k, i] = s + zs[k, i]
                    xPx += sv * s
                    qx += zs[k, i] * sv
                    s_px = max(s_px, abs(s))
                    s_q = max(s_q, abs(zs[k, i]))
                    s_x = max(s_x, abs(sv))
    cost = max(cost, s_q)
    primal = primal_n = 0.0
    gap = xPx + qx
    sign = 0.0
    # General rows (both sides), their multipliers, G'z into the gradients.
    viol = s_gx = s_h = m_g = hz = s_z = 0.0
    s_gz_x = np.zeros((N + 1, nx))
    s_gz_u = np.zeros((max(N, 1), nu))
    for k in range(N + 1):
        for i in range(ng):
            s = 0.0
            for j in range(nx):
                s += C[k, i, j] * x[k, j]
                m_g = max(m_g, abs(C[k, i, j]))
            if k < N:
                for j in range(nu):
                    s += D[k, i, j] * u[k, j]
                    m_g = max(m_g, abs(D[k, i, j]))
            if math.isfinite(ug[k, i]):
                row = s - (su[k, i] if soft[k, i] else 0.0)
                viol = max(viol, row - ug[k, i])
                s_gx = max(s_gx, abs(row))
                s_h = max(s_h, abs(ug[k, i]))
                z = zu[k, i]
                s_z = max(s_z, abs(z))
                hz += ug[k, i] * z
                if -z > sign:
                    sign = -z
                for j in range(nx):
                    s_gz_x[k, j] += C[k, i, j] * z
                if k < N:
                    for j in range(nu):
                        s_gz_u[k, j] += D[k, i, j] * z
                if soft[k, i]:
                    gsu[k, i] -= z
            elif abs(zu[k, i]) > sign:
                sign = abs(zu[k, i])
            if math.isfinite(lg[k, i]):
                row = -s - (sl[k, i] if soft[k, i] else 0.0)
                viol = max(viol, row + lg[k, i])
                s_gx = max(s_gx, abs(row))
                s_h = max(s_h, abs(lg[k, i]))
                z = zl[k, i]
                s_z = max(s_z, abs(z))
                hz += -lg[k, i] * z
                if -z > sign:
                    sign = -z
                for j in range(nx):
                    s_gz_x[k, j] -= C[k, i, j] * z
                if k < N:
                    for j in range(nu):
                        s_gz_u[k, j] -= D[k, i, j] * z
                if soft[k, i]:
                    gsl[k, i] -= z
            elif abs(zl[k, i]) > sign:
                sign = abs(zl[k, i])
    if viol > 0.0:
        primal = viol
        primal_n = viol / max(s_gx, s_h, min(1.0, max(m_g, s_h) / SCALE_FLOOR))
    s_gz = 0.0
    for k in range(N + 1):
        for j in range(nx):
            gx[k, j] += s_gz_x[k, j]
            s_gz = max(s_gz, abs(s_gz_x[k, j]))
        if k < N:
            for j in range(nu):
                gu[k, j] += s_gz_u[k, j]
                s_gz = max(s_gz, abs(s_gz_u[k, j]))
        for i in range(ng):  # the slacks' -1 entries
            if soft[k, i]:
                s_gz = max(s_gz, abs(zu[k, i]), abs(zl[k, i]))
    # Dynamics rows A x_k + B u_k - x_{k+1} = -b_k, and A'y.
    viol = s_ax = s_b = m_a = by = 0.0
    s_ay_x = np.zeros((N + 1, nx))
    s_ay_u = np.zeros((max(N, 1), nu))
    for k in range(N):
        for i in range(nx):
            s = -x[k + 1, i]
            for j in range(nx):
                s += A[k, i, j] * x[k, j]
                m_a = max(m_a, abs(A[k, i, j]))
            for j in range(nu):
                s += B[k, i, j] * u[k, j]
                m_a = max(m_a, abs(B[k, i, j]))
            m_a = max(m_a, 1.0)
            viol = max(viol, abs(s + b[k, i]))
            s_ax = max(s_ax, abs(s))
            s_b = max(s_b, abs(b[k, i]))
            yk = y[k, i]
            by += -b[k, i] * yk
            for j in range(nx):
                s_ay_x[k, j] += A[k, i, j] * yk
            for j in range(nu):
                s_ay_u[k, j] += B[k, i, j] * yk
            s_ay_x[k + 1, i] -= yk
    if viol > 0.0:
        primal = max(primal, viol)
        primal_n = max(primal_n, viol / max(s_ax, s_b, min(1.0, max(m_a, s_b) / SCALE_FLOOR)))
    s_ay = 0.0
    for k in range(N + 1):
        for j in range(nx):
            gx[k, j] += s_ay_x[k, j]
            s_ay = max(s_ay, abs(s_ay_x[k, j]))
        if k < N:
            for j in range(nu):
                gu[k, j] += s_ay_u[k, j]
                s_ay = max(s_ay, abs(s_ay_u[k, j]))
    # Bounds and the dual residual.
    viol = s_bound = dual = s_zb = lbz = ubz = 0.0
    for k in range(N + 1):
        for i in range(nx):
            v, sb, lz, uz, sg = _bound_terms(x[k, i], lbx[k, i], ubx[k, i], zx[k, i])
            viol, s_bound, lbz, ubz = max(viol, v), max(s_bound, sb), lbz + lz, ubz + uz
            sign = max(sign, sg)
            s_zb = max(s_zb, abs(zx[k, i]))
            dual = max(dual, abs(gx[k, i] + zx[k, i]))
        if k < N:
            for i in range(nu):
                v, sb, lz, uz, sg = _bound_terms(u[k, i], lbu[k, i], ubu[k, i], zuu[k, i])
                viol, s_bound, lbz, ubz = max(viol, v), max(s_bound, sb), lbz + lz, ubz + uz
                sign = max(sign, sg)
                s_zb = max(s_zb, abs(zuu[k, i]))
                dual = max(dual, abs(gu[k, i] + zuu[k, i]))
        for i in range(ng):
            if soft[k, i]:
                for sv, g, zb in ((sl[k, i], gsl[k, i], zsl[k, i]),
                                  (su[k, i], gsu[k, i], zsu[k, i])):
                    v, sb, lz, uz, sg = _bound_terms(sv, 0.0, math.inf, zb)
                    viol, lbz, ubz = max(viol, v), lbz + lz, ubz + uz
                    sign = max(sign, sg)
                    s_zb = max(s_zb, abs(zb))
                    dual = max(dual, abs(g + zb))
    if viol > 0.0:
        primal = max(primal, viol)
        primal_n = max(primal_n, viol / max(s_x, s_bound, min(1.0, s_bound / SCALE_FLOOR)))
    gap += hz + by + lbz + ubz
    objective = 0.5 * xPx + qx
    if not (duals_finite and dual < math.inf and abs(gap) < math.inf):
        return (primal, math.inf, math.inf, math.inf, objective,
                primal / primal_n if primal_n > 0.0 else 1.0, 1.0, 1.0, 1.0)
    floor = min(1.0, cost / SCALE_FLOOR)
    s_dual = max(s_px, s_q, s_gz, s_ay, s_zb, floor)
    s_gap = max(abs(xPx), abs(qx), abs(hz), abs(by), abs(lbz), abs(ubz), floor)
    s_sign = max(s_z, s_zb, floor)
    return (primal, dual, abs(gap), sign, objective,
            primal / primal_n if primal_n > 0.0 else 1.0, s_dual, s_gap, s_sign)


__all__ = ["all_finite", "ocp_kkt"]


@njit(cache=True, nogil=True)
def ocp_kkt_flat(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs,
                 v, y, z, zb, xi, ui, sli, sui):  # pragma: no cover - compiled
    """:func:`ocp_kkt` of a point given as :meth:`OcpQP.to_qp`'s vectors (``v``, ``y``,
    ``z``, ``z_box``; ``xi``, ``ui``, ``sli``, ``sui``: :meth:`OcpQP.layout`), gathered
    into stages here: the rows of ``z`` are the finite sides of the general rows, stage
    by stage, the upper side first (to_qp's order)."""
    N = A.shape[0]
    nx, nu, ng = (A.shape[1], B.shape[2], C.shape[1]) if NX < 0 else (NX, NU, NG)
    x, zx = np.empty((N + 1, nx)), np.empty((N + 1, nx))
    u, zuu = np.empty((N, nu)), np.empty((N, nu))
    sl, su = np.zeros((N + 1, ng)), np.zeros((N + 1, ng))
    zsl, zsu = np.zeros((N + 1, ng)), np.zeros((N + 1, ng))
    zu, zl = np.zeros((N + 1, ng)), np.zeros((N + 1, ng))
    yy = np.empty((N, nx))
    for k in range(N + 1):
        for i in range(nx):
            x[k, i], zx[k, i] = v[xi[k, i]], zb[xi[k, i]]
            if k < N:
                yy[k, i] = y[k * nx + i]
        if k < N:
            for i in range(nu):
                u[k, i], zuu[k, i] = v[ui[k, i]], zb[ui[k, i]]
    j = 0
    for k in range(N + 1):
        for i in range(ng):
            if sli[k, i] >= 0:
                sl[k, i], zsl[k, i] = v[sli[k, i]], zb[sli[k, i]]
                su[k, i], zsu[k, i] = v[sui[k, i]], zb[sui[k, i]]
            if math.isfinite(ug[k, i]):
                zu[k, i] = z[j]
                j += 1
            if math.isfinite(lg[k, i]):
                zl[k, i] = z[j]
                j += 1
    return ocp_kkt(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs,
                   x, u, sl, su, yy, zu, zl, zx, zuu, zsl, zsu)


@njit(cache=True, nogil=True)
def bound_facts(lbx, ubx, lbu, ubu, lg, ug):  # pragma: no cover - compiled
    """``(bad, m_ineq)`` of an OcpQP's bounds in one pass: ``bad`` is 1-6 for the first of
    ``lbx, ubx, lbu, ubu, lg, ug`` with an entry no point satisfies (``+inf`` for a lower
    bound, ``-inf`` for an upper one), 0 if none; ``m_ineq`` counts the finite sides of the
    general rows (the inequality rows of ``to_qp``)."""
    arrays = (lbx, ubx, lbu, ubu, lg, ug)
    bad = 0
    for which in range(6):
        a = arrays[which]
        wrong = math.inf if which % 2 == 0 else -math.inf
        for v in a.flat:
            if v == wrong:
                bad = which + 1
                break
        if bad:
            break
    m = 0
    for v in lg.flat:
        m += math.isfinite(v)
    for v in ug.flat:
        m += math.isfinite(v)
    return bad, m
