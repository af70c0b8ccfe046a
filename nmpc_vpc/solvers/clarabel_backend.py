"""Clarabel (interior point) through its own ``clarabel.DefaultSolver``.

Clarabel solves ``C x + s = d, s in K``. We stack the equalities (zero cone) and then
the finite rows of ``G x <= h``, ``x <= ub`` and ``-x <= -lb`` (nonnegative cone).
Rows with an infinite right-hand side are dropped here rather than by Clarabel's
presolve, which is turned off because it forbids in-place data updates. A change in
which entries are infinite is a change of structure (fresh setup).
"""

from __future__ import annotations

from typing import Any, ClassVar

import clarabel
import numpy as np
import scipy.sparse as sp

from ..kkt import same_finite_pattern
from ..qp import QP
from ._convert import as_csc, same_pattern, upper_triangle_index
from .base import Backend, RawSolution, SolverInfo, native_settings
from .registry import solver_info
from .result import Status, WarmStart

_S = clarabel.SolverStatus
_STATUS = {
    str(_S.Solved): Status.SOLVED,
    str(_S.AlmostSolved): Status.SOLVED_INACCURATE,
    str(_S.PrimalInfeasible): Status.PRIMAL_INFEASIBLE,
    str(_S.AlmostPrimalInfeasible): Status.PRIMAL_INFEASIBLE,
    str(_S.DualInfeasible): Status.DUAL_INFEASIBLE,
    str(_S.AlmostDualInfeasible): Status.DUAL_INFEASIBLE,
    str(_S.MaxIterations): Status.MAX_ITER,
    str(_S.MaxTime): Status.TIME_LIMIT,
}


class ClarabelBackend(Backend):
    """Clarabel back-end (see the module docstring)."""

    info: SolverInfo = solver_info("clarabel")
    # Its names for the common options (native_settings), and the settings we fix.
    COMMON: ClassVar[dict[str, Any]] = {"tol": ("tol_feas", "tol_gap_abs"), "verbose": "verbose",
                                        "max_iter": "max_iter", "time_limit": "time_limit"}
    FIXED: ClassVar[dict[str, Any]] = {"tol_gap_rel": 0.0, "presolve_enable": False}

    @classmethod
    def native_options(cls) -> dict[str, str]:
        s = clarabel.DefaultSettings()
        common = {"verbose", "max_iter", "time_limit"}
        return {k: "Clarabel setting" for k in dir(s)
                if not k.startswith("_") and not callable(getattr(s, k)) and k not in common}

    def _settings(self) -> clarabel.DefaultSettings:
        s = clarabel.DefaultSettings()
        for k, v in native_settings(self.options, self.COMMON, self.FIXED).items():
            setattr(s, k, v)
        return s

    def _stack(self, qp: QP):
        n = qp.n
        lb, ub = qp.lower_bounds(), qp.upper_bounds()
        keep_g = np.isfinite(qp.h) if qp.G is not None else np.zeros(0, bool)
        keep_u = np.isfinite(ub) if qp.ub is not None else np.zeros(n, bool)
        keep_l = np.isfinite(lb) if qp.lb is not None else np.zeros(n, bool)
        # Dense QPs are stacked densely so the CSC pattern (zeros included) never changes.
        lib = sp if qp.is_sparse else np
        eye = sp.identity(n, format="csr") if qp.is_sparse else np.eye(n)
        blocks, rhs = [], []
        if qp.A is not None:
            blocks.append(sp.csr_matrix(qp.A) if qp.is_sparse else qp.A)
            rhs.append(qp.b)
        if keep_g.any():
            blocks.append((sp.csr_matrix(qp.G) if qp.is_sparse else qp.G)[keep_g])
            rhs.append(qp.h[keep_g])
        if keep_u.any():
            blocks.append(eye[keep_u])
            rhs.append(ub[keep_u])
        if keep_l.any():
            blocks.append(-eye[keep_l])
            rhs.append(-lb[keep_l])
        C = as_csc(lib.vstack(blocks)) if blocks else sp.csc_matrix((0, n))
        d = np.concatenate(rhs) if rhs else np.zeros(0)
        return as_csc(qp.P, upper=True), C, d, (keep_g, keep_u, keep_l)

    def setup(self, qp: QP) -> None:
        P, C, d, masks = self._stack(qp)
        self._P, self._C, self._masks = P, C, masks
        self._m_eq = qp.m_eq
        n_ineq = C.shape[0] - qp.m_eq
        cones = []
        if qp.m_eq:
            cones.append(clarabel.ZeroConeT(qp.m_eq))
        if n_ineq:
            cones.append(clarabel.NonnegativeConeT(n_ineq))
        self._solver = clarabel.DefaultSolver(P, qp.q, C, d, cones, self._settings())
        self._n = qp.n
        self._m_ineq = qp.m_ineq
        self._has_bounds = qp.lb is not None or qp.ub is not None
        self._dense = not qp.is_sparse
        if self._dense:  # what the fast in-place update refreshes (see update)
            self._P_index = upper_triangle_index(qp.n)
            self._C_dense, self._d = C.toarray(), d.copy()
            self._all_g = bool(masks[0].all())

    def update(self, qp: QP) -> bool:
        if self._dense:
            return self._refresh_dense(qp)
        P, C, d, masks = self._stack(qp)
        same_masks = all(np.array_equal(a, b) for a, b in zip(masks, self._masks, strict=True))
        if not (same_masks and same_pattern(P, self._P) and same_pattern(C, self._C)):
            return False
        if not self._solver.is_data_update_allowed():
            return False
        self._solver.update(P=P, q=qp.q, A=C, b=d)
        self._P, self._C = P, C
        return True

    def _refresh_dense(self, qp: QP) -> bool:
        """Refresh the nonzeros in place from the dense blocks (no sparse matrices)."""
        keep_g, keep_u, keep_l = self._masks
        for v, mask in ((qp.h, keep_g), (qp.ub, keep_u), (qp.lb, keep_l)):
            if v is None:
                if mask.any():
                    return False
            elif not same_finite_pattern(v, mask):
                return False  # rows appear or vanish: a new structure
        if not self._solver.is_data_update_allowed():
            return False
        C, d, me = self._C_dense, self._d, self._m_eq
        if me:
            C[:me] = qp.A
            d[:me] = qp.b
        k = me
        mg = int(keep_g.sum())
        if mg:
            C[k:k + mg] = qp.G if self._all_g else qp.G[keep_g]
            d[k:k + mg] = qp.h if self._all_g else qp.h[keep_g]
        k += mg
        nu_, nl_ = int(keep_u.sum()), int(keep_l.sum())
        if nu_:
            d[k:k + nu_] = qp.ub[keep_u]
        if nl_:
            d[k + nu_:k + nu_ + nl_] = -qp.lb[keep_l]
        rows, cols = self._P_index
        self._solver.update(P=qp.P[rows, cols], q=qp.q, A=C.ravel(order="F"), b=d)
        return True

    def solve(self, warm: WarmStart | None) -> RawSolution:
        # An interior-point method cannot use a warm start: it is ignored (see SolverInfo).
        r = self._solver.solve()
        raw = str(r.status)
        claim = _STATUS.get(raw, Status.NUMERICAL_ERROR)
        x = np.asarray(r.x, dtype=float)
        found = claim in (Status.SOLVED, Status.SOLVED_INACCURATE, Status.MAX_ITER,
                          Status.TIME_LIMIT) and np.isfinite(x).all()
        if not found:
            return RawSolution(None, None, None, None, claim, raw, int(r.iterations))
        zc = np.asarray(r.z, dtype=float)
        keep_g, keep_u, keep_l = self._masks
        k = self._m_eq
        y = zc[:k] if self._m_eq else None
        z = None
        if self._m_ineq:
            z = np.zeros(self._m_ineq)
            z[keep_g] = zc[k:k + keep_g.sum()]
        k += int(keep_g.sum())
        z_box = None
        if self._has_bounds:
            z_box = np.zeros(self._n)
            nu = int(keep_u.sum())
            z_box[keep_u] += zc[k:k + nu]
            z_box[keep_l] -= zc[k + nu:k + nu + int(keep_l.sum())]
        return RawSolution(x, y, z, z_box, claim, raw, int(r.iterations),
                           info={"clarabel_solve_time": r.solve_time})
