"""Infeasibility claims checked before they are passed on (docs/formulation.md §4.6).

A back-end that says "primal infeasible" or "dual infeasible" makes a claim about the
problem, not about a point, and our residuals cannot check it. On badly scaled but
feasible problems back-ends do make such claims wrongly, so before one is passed on we
look for its certificate ourselves, with a linear program (HiGHS, through SciPy):

- **primal infeasible**: a Farkas vector, multipliers ``u >= 0`` of ``G x <= h``, ``w``
  of ``A x = b`` and ``v+, v- >= 0`` of the finite bounds with
  ``G'u + A'w + v+ - v- = 0`` and ``h'u + b'w + ub'v+ - lb'v- < 0``: no ``x`` can then
  satisfy the constraints (adding them with these weights gives ``0 < 0``);
- **dual infeasible** (unbounded): a direction ``d`` with ``P d = 0``, ``q'd < 0``,
  ``G d <= 0`` on the rows with finite ``h``, ``A d = 0``, ``d_j <= 0`` where ``ub_j`` is
  finite and ``d_j >= 0`` where ``lb_j`` is: the cost then decreases without end along it
  from any feasible point.

Both systems are homogeneous, so the strict inequality is normalized to ``<= -1``. A
claim with a certificate is passed on; one without is refuted (the status becomes
``numerical_error``, and the raw status says so).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from .qp import QP


def _linprog(c: np.ndarray, **kw: Any) -> bool:
    """Whether the LP's constraints are feasible (its objective does not matter)."""
    from scipy.optimize import linprog

    res = linprog(c, method="highs", **kw)
    return res.status == 0


def _matrix(M: Any, n: int) -> sp.csr_matrix:
    return sp.csr_matrix((0, n)) if M is None else sp.csr_matrix(M)


def primal_infeasible(qp: QP) -> bool:
    """Whether a Farkas vector proves that no point satisfies ``qp``'s constraints."""
    n = qp.n
    h = np.zeros(0) if qp.h is None else qp.h
    rows = np.isfinite(h)  # a row with h = +inf constrains nothing
    G = _matrix(qp.G, n)[rows]
    A = _matrix(qp.A, n)
    b = np.zeros(0) if qp.b is None else qp.b
    lb, ub = qp.lower_bounds(), qp.upper_bounds()
    up, lo = np.flatnonzero(np.isfinite(ub)), np.flatnonzero(np.isfinite(lb))
    eye = sp.identity(n, format="csr")
    # Unknowns [u (rows), w (eq), v+ (finite ub), v- (finite lb)].
    stationarity = sp.hstack([G.T, A.T, eye[:, up], -eye[:, lo]], format="csr")
    value = np.concatenate([h[rows], b, ub[up], -lb[lo]])
    k = value.size
    if k == 0:
        return False
    bounds = [(0, None)] * int(rows.sum()) + [(None, None)] * b.size + \
        [(0, None)] * (up.size + lo.size)
    return _linprog(np.zeros(k), A_eq=stationarity, b_eq=np.zeros(n),
                    A_ub=value.reshape(1, -1), b_ub=[-1.0], bounds=bounds)


def dual_infeasible(qp: QP) -> bool:
    """Whether a direction proves that ``qp``'s cost is unbounded below on its set."""
    n = qp.n
    P = sp.csr_matrix(qp.P)
    h = np.zeros(0) if qp.h is None else qp.h
    G = _matrix(qp.G, n)[np.isfinite(h)]
    A = _matrix(qp.A, n)
    lb, ub = qp.lower_bounds(), qp.upper_bounds()
    bounds = [(0 if np.isfinite(lb[j]) else None, 0 if np.isfinite(ub[j]) else None)
              for j in range(n)]
    A_eq = sp.vstack([P, A], format="csr")
    A_ub = sp.vstack([G, sp.csr_matrix(qp.q.reshape(1, -1))], format="csr")
    b_ub = np.concatenate([np.zeros(G.shape[0]), [-1.0]])
    return _linprog(np.zeros(n), A_eq=A_eq, b_eq=np.zeros(A_eq.shape[0]), A_ub=A_ub,
                    b_ub=b_ub, bounds=bounds)
