"""OSQP (ADMM) through its own ``osqp.OSQP`` workspace.

OSQP solves ``l <= C x <= u``; we stack ``C = [G; A; I]`` with
``l = [-inf; b; lb]`` and ``u = [h; b; ub]``. Its multipliers ``y`` of the stacked rows
are qpsolvers' ``(z, y, z_box)`` directly.

Defaults differ from OSQP's on purpose: ``eps_abs = tol``, ``eps_rel = 0`` (qpbenchmark's
mapping) and ``polishing = True``. At its own defaults OSQP leaves constraint
violations of ~5e-4 on the MPC QPs; polishing recovers the active set and an exact
solution for a negligible cost at these sizes. Override with ``polishing=False``.

OSQP 1.x prints "Polishing not needed - no active set detected" and its setup errors
("ERROR in LDL_factor") from C whatever ``verbose`` says (osqp/osqp#785), through
Python's ``sys.stdout``; while it is not verbose, the setup and (with polishing) the
solve drop what they print (``_convert.silenced_stdout``, per thread).
"""

from __future__ import annotations

from contextlib import nullcontext
from typing import Any, ClassVar

import numpy as np
import osqp
import scipy.sparse as sp

from ..qp import QP
from ._convert import (
    as_csc,
    same_pattern,
    silenced_stdout,
    stack_multipliers,
    upper_triangle_index,
)
from .base import Backend, RawSolution, SolverInfo, native_settings
from .registry import solver_info
from .result import Status, WarmStart

_S = osqp.SolverStatus
_STATUS = {
    _S.OSQP_SOLVED: Status.SOLVED,
    _S.OSQP_SOLVED_INACCURATE: Status.SOLVED_INACCURATE,
    _S.OSQP_PRIMAL_INFEASIBLE: Status.PRIMAL_INFEASIBLE,
    _S.OSQP_PRIMAL_INFEASIBLE_INACCURATE: Status.PRIMAL_INFEASIBLE,
    _S.OSQP_DUAL_INFEASIBLE: Status.DUAL_INFEASIBLE,
    _S.OSQP_DUAL_INFEASIBLE_INACCURATE: Status.DUAL_INFEASIBLE,
    _S.OSQP_MAX_ITER_REACHED: Status.MAX_ITER,
    _S.OSQP_TIME_LIMIT_REACHED: Status.TIME_LIMIT,
}


def _osqp_setting_names() -> list[str]:
    settings_type = osqp.ext_builtin.OSQPSettings
    names = [k for k in settings_type.__dict__ if not k.startswith("_")]
    return [*names, "solver_type", "cg_preconditioner"]


class OSQPBackend(Backend):
    """OSQP back-end (see the module docstring)."""

    info: SolverInfo = solver_info("osqp")
    # Its names for the common options (native_settings), and the settings we fix.
    COMMON: ClassVar[dict[str, Any]] = {"tol": ("eps_abs",), "verbose": "verbose",
                                        "max_iter": "max_iter", "time_limit": "time_limit"}
    FIXED: ClassVar[dict[str, Any]] = {"eps_rel": 0.0, "polishing": True}

    @classmethod
    def native_options(cls) -> dict[str, str]:
        common = {"verbose", "max_iter", "time_limit"}
        return {k: "OSQP setting" for k in _osqp_setting_names() if k not in common}

    def _settings(self) -> dict[str, Any]:
        return native_settings(self.options, self.COMMON, self.FIXED)

    def _stack(self, qp: QP) -> tuple[sp.csc_matrix, sp.csc_matrix, np.ndarray, np.ndarray]:
        blocks, lower, upper = [], [], []
        if qp.G is not None:
            blocks.append(qp.G)
            lower.append(np.full(qp.m_ineq, -np.inf))
            upper.append(qp.h)
        if qp.A is not None:
            blocks.append(qp.A)
            lower.append(qp.b)
            upper.append(qp.b)
        if qp.lb is not None or qp.ub is not None:
            blocks.append(sp.identity(qp.n, format="csc") if qp.is_sparse else np.eye(qp.n))
            lower.append(qp.lower_bounds())
            upper.append(qp.upper_bounds())
        if not blocks:
            C = sp.csc_matrix((0, qp.n))
        elif qp.is_sparse:
            C = sp.vstack([sp.csc_matrix(b) for b in blocks], format="csc")
            C.sort_indices()
        else:
            C = as_csc(np.vstack(blocks))
        low = np.concatenate(lower) if lower else np.zeros(0)
        up = np.concatenate(upper) if upper else np.zeros(0)
        return as_csc(qp.P, upper=True), C, low, up

    def setup(self, qp: QP) -> None:
        self._sizes = (qp.m_ineq, qp.m_eq, qp.n if (qp.lb is not None or qp.ub is not None)
                       else 0)
        P, C, low, up = self._stack(qp)
        self._P, self._C = P, C
        self._dense = not qp.is_sparse
        if self._dense:  # what the fast in-place update refreshes (see update)
            self._P_index = upper_triangle_index(qp.n)
            self._C_dense = C.toarray()
            self._low, self._up = low.copy(), up.copy()
        settings = self._settings()
        quiet = silenced_stdout if not settings["verbose"] else nullcontext
        # Setup prints its errors; a solve prints only about polishing (and the
        # silencing costs a microsecond a solve: only where it is needed).
        self._quiet_solve = quiet if settings["polishing"] else nullcontext
        self._solver = osqp.OSQP()
        with quiet():
            self._solver.setup(P, qp.q, C, low, up, **settings)
        self._fresh = True

    def update(self, qp: QP) -> bool:
        if self._dense:
            # Dense QPs keep the full CSC pattern: refresh the nonzeros from the dense
            # blocks in place, without building sparse matrices (~10x cheaper per step).
            self._refresh_dense(qp)
            self._fresh = False
            return True
        P, C, low, up = self._stack(qp)
        if not (same_pattern(P, self._P) and same_pattern(C, self._C)):
            return False
        self._solver.update(q=qp.q, l=low, u=up, Px=P.data, Ax=C.data)
        self._P, self._C = P, C
        self._fresh = False
        return True

    def _refresh_dense(self, qp: QP) -> None:
        mi, me, mb = self._sizes
        C, low, up = self._C_dense, self._low, self._up
        if mi:
            C[:mi] = qp.G
            up[:mi] = qp.h
        if me:
            C[mi:mi + me] = qp.A
            low[mi:mi + me] = qp.b
            up[mi:mi + me] = qp.b
        if mb:
            low[mi + me:] = -np.inf if qp.lb is None else qp.lb
            up[mi + me:] = np.inf if qp.ub is None else qp.ub
        rows, cols = self._P_index
        self._solver.update(q=qp.q, l=low, u=up, Px=qp.P[rows, cols], Ax=C.ravel(order="F"))

    def solve(self, warm: WarmStart | None) -> RawSolution:
        if warm is not None:
            mi, me, mb = self._sizes
            y = stack_multipliers([(warm.z, mi), (warm.y, me), (warm.z_box, mb)])
            self._solver.warm_start(x=warm.x, y=y)
        with self._quiet_solve():
            res = self._solver.solve(raise_error=False)
        info = res.info
        claim = _STATUS.get(info.status_val, Status.NUMERICAL_ERROR)
        x = np.array(res.x) if res.x is not None else None
        y = np.array(res.y) if res.y is not None else None
        found = x is not None and np.isfinite(x).all() and claim in (
            Status.SOLVED, Status.SOLVED_INACCURATE, Status.MAX_ITER, Status.TIME_LIMIT)
        mi, me, mb = self._sizes
        z = y[:mi] if found and mi else None
        yy = y[mi:mi + me] if found and me else None
        z_box = y[mi + me:] if found and mb else None
        return RawSolution(
            x if found else None, yy, z, z_box, claim, str(info.status), int(info.iter),
            warm_started=warm is not None or not self._fresh,
            info={"osqp_run_time": info.run_time, "osqp_polish": int(info.status_polish)},
        )
