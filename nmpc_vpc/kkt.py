"""The KKT residuals of a dense QP, compiled (docs/formulation.md §4).

Small dense QPs are solved thousands of times per closed-loop run; at that size every
numpy call costs 1-4 us of Python overhead, so the KKT check written with numpy
(:meth:`nmpc_vpc.QP.residuals_reference`, the reference implementation) costs ~90 us,
ten times a DAQP solve. :func:`dense_kkt` does the same arithmetic in well under a
microsecond; it is the one check behind :meth:`nmpc_vpc.QP.check`, the neural networks'
stopping test and the compiled control step. Without numba these functions run as
plain Python (see :mod:`nmpc_vpc.jit`).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import guard_caches, njit


@njit(cache=True, nogil=True)
def all_finite(x):  # pragma: no cover - compiled
    """Whether every entry of a vector is finite (no NaN, no inf)."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


#: Data magnitudes below this make the residual floors shrink in proportion (§4.4):
#: a QP whose cost, rows or bounds are that small is measured relative to them.
SCALE_FLOOR = 1e-2


@njit(cache=True, nogil=True)
def _floor(magnitude):  # pragma: no cover - compiled
    """The floor of a residual's scale for data of this magnitude (§4.4)."""
    return min(1.0, magnitude / SCALE_FLOOR)


@njit(cache=True, nogil=True)
def dense_kkt(P, q, G, h, A, b, lb, ub, x, y, z, zb):  # pragma: no cover - compiled
    """Residuals, objective and the residuals' scales of a dense QP at ``(x, y, z, zb)``.

    ``G, h`` / ``A, b`` have zero rows when absent; ``lb, ub`` are full length with
    +-inf for absent bounds and ``zb`` is zeros when there are no bounds. Returns
    ``(primal, dual, gap, dual_sign, objective, primal_scale, dual_scale, gap_scale,
    sign_scale)``: the residuals of :mod:`nmpc_vpc.qp` (§4.3) and what each is measured
    against (§4.4, :func:`certifies`).

    A non-finite number anywhere in the point certifies nothing (§4.3): with ``x`` not
    finite all four residuals are infinite and the objective NaN; with a multiplier not
    finite, or a dual residual or gap that overflows, the dual-side three are infinite.
    (A NaN would otherwise pass every ``>`` comparison below as if it were zero.)
    """
    n = x.shape[0]
    if not all_finite(x):  # no point: nothing to certify
        return (math.inf, math.inf, math.inf, math.inf, math.nan, 1.0, 1.0, 1.0, 1.0)
    duals_finite = all_finite(y) and all_finite(z) and all_finite(zb)
    work = np.empty(2 * n)
    grad, pq = work[:n], work[n:]  # the Lagrangian's gradient; P x + q
    xPx = 0.0
    qx = 0.0
    s_px = s_q = s_x = s_z = cost = 0.0  # magnitudes for the scales (§4.4)
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * x[j]
            cost = max(cost, abs(P[i, j]))
        xPx += x[i] * s
        qx += q[i] * x[i]
        grad[i] = pq[i] = s + q[i]
        s_px = max(s_px, abs(s))
        s_q = max(s_q, abs(q[i]))
        s_x = max(s_x, abs(x[i]))
    cost = max(cost, s_q)
    primal = primal_n = 0.0  # the largest violation; the largest relative to its block
    gap = xPx + qx
    hz = 0.0
    sign = 0.0
    # Rows G x <= h.
    viol = s_gx = s_h = m_g = 0.0
    for k in range(G.shape[0]):
        s = 0.0
        for j in range(n):
            s += G[k, j] * x[j]
            m_g = max(m_g, abs(G[k, j]))
        viol = max(viol, s - h[k])
        s_gx = max(s_gx, abs(s))
        zk = z[k]
        s_z = max(s_z, abs(zk))
        for j in range(n):
            grad[j] += G[k, j] * zk
        if math.isfinite(h[k]):
            hz += h[k] * zk
            s_h = max(s_h, abs(h[k]))
            if -zk > sign:
                sign = -zk
        elif abs(zk) > sign:
            sign = abs(zk)
    if viol > 0.0:
        primal = viol
        primal_n = viol / max(s_gx, s_h, _floor(max(m_g, s_h)))
    s_gz = 0.0
    for i in range(n):  # |G'z|, then P x + q + G'z in pq
        s_gz = max(s_gz, abs(grad[i] - pq[i]))
        pq[i] = grad[i]
    # Rows A x = b.
    viol = s_ax = s_b = m_a = by = 0.0
    for k in range(A.shape[0]):
        s = 0.0
        for j in range(n):
            s += A[k, j] * x[j]
            m_a = max(m_a, abs(A[k, j]))
        viol = max(viol, abs(s - b[k]))
        s_ax = max(s_ax, abs(s))
        s_b = max(s_b, abs(b[k]))
        for j in range(n):
            grad[j] += A[k, j] * y[k]
        by += b[k] * y[k]
    if viol > 0.0:
        primal = max(primal, viol)
        primal_n = max(primal_n, viol / max(s_ax, s_b, _floor(max(m_a, s_b))))
    s_ay = 0.0
    for i in range(n):  # |A'y|
        s_ay = max(s_ay, abs(grad[i] - pq[i]))
    # Bounds lb <= x <= ub, and the dual residual.
    viol = s_bound = 0.0
    dual = s_zb = lbz = ubz = 0.0
    for i in range(n):
        viol = max(viol, lb[i] - x[i], x[i] - ub[i])
        if math.isfinite(lb[i]):
            s_bound = max(s_bound, abs(lb[i]))
        if math.isfinite(ub[i]):
            s_bound = max(s_bound, abs(ub[i]))
        zi = zb[i]
        s_zb = max(s_zb, abs(zi))
        g = grad[i] + zi
        if abs(g) > dual:
            dual = abs(g)
        if zi < 0.0:
            if math.isfinite(lb[i]):
                lbz += lb[i] * zi
            elif -zi > sign:
                sign = -zi
        elif zi > 0.0:
            if math.isfinite(ub[i]):
                ubz += ub[i] * zi
            elif zi > sign:
                sign = zi
    if viol > 0.0:
        primal = max(primal, viol)
        primal_n = max(primal_n, viol / max(s_x, s_bound, _floor(s_bound)))
    gap += hz + by + lbz + ubz
    objective = 0.5 * xPx + qx
    if not (duals_finite and dual < math.inf and abs(gap) < math.inf):
        return (primal, math.inf, math.inf, math.inf, objective,
                primal / primal_n if primal_n > 0.0 else 1.0, 1.0, 1.0, 1.0)
    floor = _floor(cost)
    s_dual = max(s_px, s_q, s_gz, s_ay, s_zb, floor)
    s_gap = max(abs(xPx), abs(qx), abs(hz), abs(by), abs(lbz), abs(ubz), floor)
    s_sign = max(s_z, s_zb, floor)
    return (primal, dual, abs(gap), sign, objective,
            primal / primal_n if primal_n > 0.0 else 1.0, s_dual, s_gap, s_sign)


# (inlined into the kernels that call it once per solve, vpcdnn's: a call and its generic
# loops cost more there than the early-returning scan itself)
@njit(cache=True, nogil=True, inline="always")
def _rows_floor(M, r):  # pragma: no cover - compiled
    """The floor of rows ``M x <= r`` or ``= r``: ``_floor(max(|M|, |finite r|))``, done
    at the first entry of ordinary magnitude (the floor is then 1)."""
    big = 0.0
    for k in range(M.shape[0]):
        if math.isfinite(r[k]):
            big = max(big, abs(r[k]))
        for j in range(M.shape[1]):
            big = max(big, abs(M[k, j]))
        if big >= SCALE_FLOOR:
            return 1.0
    return _floor(big)


@njit(cache=True, nogil=True, inline="always")
def smallest_scale(P, q, G, h, A, b, lb, ub):  # pragma: no cover - compiled
    """The smallest scale :func:`dense_kkt` can measure a residual of this QP against: the
    least of its floors (§4.4), whatever the point. Residuals each at most ``tol`` times
    this certify at ``tol``; 0 when a floor is 0 (a zero cost, say). Typically 1, found
    at the first entries of each block."""
    least = min(_rows_floor(P, q), 1.0)  # the cost: max(|P|, |q|)
    if G.shape[0] > 0:
        least = min(least, _rows_floor(G, h))
    if A.shape[0] > 0:
        least = min(least, _rows_floor(A, b))
    bounded, big = False, 0.0
    for i in range(lb.shape[0]):
        if math.isfinite(lb[i]):
            bounded, big = True, max(big, abs(lb[i]))
        if math.isfinite(ub[i]):
            bounded, big = True, max(big, abs(ub[i]))
        if big >= SCALE_FLOOR:
            return least
    return min(least, _floor(big)) if bounded else least


@njit(cache=True, nogil=True)
def certifies(primal, dual, gap, sign, s_primal, s_dual, s_gap, s_sign, tol):
    # pragma: no cover - compiled
    """Whether residuals certify a point at ``tol`` (§4.4): each at most ``tol`` times
    its scale. NaN never does."""
    return (primal <= tol * s_primal and dual <= tol * s_dual and gap <= tol * s_gap
            and sign <= tol * s_sign)


@njit(cache=True, nogil=True)
def first_impossible(h, lb, ub):  # pragma: no cover - compiled
    """Index code of the first row no x satisfies: ``(field, i)`` with field 0 for
    ``h = -inf``, 1 for ``lb = +inf``, 2 for ``ub = -inf``; ``(-1, -1)`` if none."""
    for i in range(h.shape[0]):
        if h[i] == -np.inf:
            return 0, i
    for i in range(lb.shape[0]):
        if lb[i] == np.inf:
            return 1, i
    for i in range(ub.shape[0]):
        if ub[i] == -np.inf:
            return 2, i
    return -1, -1


@njit(cache=True, nogil=True)
def same_finite_pattern(v, mask):  # pragma: no cover - compiled
    """Whether ``isfinite(v)`` equals the boolean ``mask`` entry by entry."""
    if v.shape[0] != mask.shape[0]:
        return False
    for i in range(v.shape[0]):
        if math.isfinite(v[i]) != mask[i]:
            return False
    return True


guard_caches(globals())
