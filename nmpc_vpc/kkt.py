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


@njit(cache=True, nogil=True)
def dense_kkt(P, q, G, h, A, b, lb, ub, x, y, z, zb):  # pragma: no cover - compiled
    """Residuals and objective of a dense QP at ``(x, y, z, zb)``.

    ``G, h`` / ``A, b`` have zero rows when absent; ``lb, ub`` are full length with
    +-inf for absent bounds and ``zb`` is zeros when there are no bounds. Returns
    ``(primal, dual, gap, dual_sign, objective)`` with the definitions of
    :mod:`nmpc_vpc.qp`.

    A non-finite number anywhere in the point certifies nothing (§4.3): with ``x`` not
    finite all four residuals are infinite and the objective NaN; with a multiplier not
    finite, or a dual residual or gap that overflows, the dual-side three are infinite.
    (A NaN would otherwise pass every ``>`` comparison below as if it were zero.)
    """
    n = x.shape[0]
    if not all_finite(x):  # no point: nothing to certify
        return math.inf, math.inf, math.inf, math.inf, math.nan
    duals_finite = all_finite(y) and all_finite(z) and all_finite(zb)
    grad = np.empty(n)
    xPx = 0.0
    qx = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * x[j]
        xPx += x[i] * s
        qx += q[i] * x[i]
        grad[i] = s + q[i]
    primal = 0.0
    gap = xPx + qx
    sign = 0.0
    for k in range(G.shape[0]):
        s = 0.0
        for j in range(n):
            s += G[k, j] * x[j]
        viol = s - h[k]
        if viol > primal:
            primal = viol
        zk = z[k]
        for j in range(n):
            grad[j] += G[k, j] * zk
        if math.isfinite(h[k]):
            gap += h[k] * zk
            if -zk > sign:
                sign = -zk
        elif abs(zk) > sign:
            sign = abs(zk)
    for k in range(A.shape[0]):
        s = 0.0
        for j in range(n):
            s += A[k, j] * x[j]
        viol = abs(s - b[k])
        if viol > primal:
            primal = viol
        for j in range(n):
            grad[j] += A[k, j] * y[k]
        gap += b[k] * y[k]
    dual = 0.0
    for i in range(n):
        if lb[i] - x[i] > primal:
            primal = lb[i] - x[i]
        if x[i] - ub[i] > primal:
            primal = x[i] - ub[i]
        zi = zb[i]
        g = grad[i] + zi
        if abs(g) > dual:
            dual = abs(g)
        if zi < 0.0:
            if math.isfinite(lb[i]):
                gap += lb[i] * zi
            elif -zi > sign:
                sign = -zi
        elif zi > 0.0:
            if math.isfinite(ub[i]):
                gap += ub[i] * zi
            elif zi > sign:
                sign = zi
    objective = 0.5 * xPx + qx
    if not (duals_finite and dual < math.inf and abs(gap) < math.inf):
        return primal, math.inf, math.inf, math.inf, objective
    return primal, dual, abs(gap), sign, objective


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
