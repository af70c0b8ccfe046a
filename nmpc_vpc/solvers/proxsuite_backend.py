"""ProxSuite ProxQP (proximal augmented Lagrangian), dense backend.

ProxQP solves ``A x = b, l <= C x <= u``; we pass ``C = [G; I]`` with
``l = [-inf; lb]``, ``u = [h; ub]``, so its ``z`` is qpsolvers' ``(z, z_box)``. ProxQP's
own box-constraint mode is not used: warm-started with multipliers it fails to
converge (200 of 200 iterations on the paper QP where rows take 0), because its
warm start takes no bound multipliers.

Tolerances: ``eps_abs = tol``, ``eps_rel = 0`` and, unlike ProxQP's default, the
duality gap is checked too (``check_duality_gap = True``, ``eps_duality_gap_abs = tol``):
without it ProxQP reports success with gaps of ~1e-4 at ``eps_abs = 1e-9``. ProxQP has
no time limit; ours is checked after the solve.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import proxsuite

from ..qp import QP
from ._convert import dense, stack_multipliers
from .base import Backend, RawSolution, SolverInfo, native_settings
from .registry import solver_info
from .result import Status, WarmStart

_px = proxsuite.proxqp
_STATUS = {
    _px.QPSolverOutput.PROXQP_SOLVED: Status.SOLVED,
    _px.QPSolverOutput.PROXQP_MAX_ITER_REACHED: Status.MAX_ITER,
    _px.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: Status.PRIMAL_INFEASIBLE,
    _px.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: Status.PRIMAL_INFEASIBLE,
    _px.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: Status.DUAL_INFEASIBLE,
}


def _setting_names() -> list[str]:
    qp = _px.dense.QP(1, 0, 0)
    return [k for k in dir(qp.settings) if not k.startswith("_")]


class ProxSuiteBackend(Backend):
    """ProxSuite dense back-end (see the module docstring)."""

    info: SolverInfo = solver_info("proxsuite")
    # Its names for the common options (native_settings; it has no time limit), and the
    # settings we fix.
    COMMON: ClassVar[dict[str, Any]] = {"tol": ("eps_abs", "eps_duality_gap_abs"),
                                        "verbose": "verbose", "max_iter": "max_iter"}
    FIXED: ClassVar[dict[str, Any]] = {"eps_rel": 0.0, "check_duality_gap": True,
                                       "eps_duality_gap_rel": 0.0}

    @classmethod
    def native_options(cls) -> dict[str, str]:
        common = {"verbose", "max_iter"}
        return {k: "ProxQP setting" for k in _setting_names() if k not in common}

    def _configure(self, settings: Any) -> None:
        for k, v in native_settings(self.options, self.COMMON, self.FIXED).items():
            setattr(settings, k, v)

    def _arrays(self, qp: QP) -> dict[str, Any]:
        n = qp.n
        rows, lower, upper = [], [], []
        if qp.G is not None:
            rows.append(dense(qp.G))
            lower.append(np.full(qp.m_ineq, -np.inf))
            upper.append(qp.h)
        if self._box:
            rows.append(np.eye(n))
            lower.append(qp.lower_bounds())
            upper.append(qp.upper_bounds())
        return {"H": dense(qp.P), "g": qp.q,
                "A": dense(qp.A) if qp.A is not None else np.zeros((0, n)),
                "b": qp.b if qp.b is not None else np.zeros(0),
                "C": np.vstack(rows) if rows else np.zeros((0, n)),
                "l": np.concatenate(lower) if lower else np.zeros(0),
                "u": np.concatenate(upper) if upper else np.zeros(0)}

    def setup(self, qp: QP) -> None:
        self._box = qp.lb is not None or qp.ub is not None
        self._sizes = (qp.n, qp.m_eq, qp.m_ineq)
        n_rows = qp.m_ineq + (qp.n if self._box else 0)
        self._qp = _px.dense.QP(qp.n, qp.m_eq, n_rows)
        self._configure(self._qp.settings)
        self._qp.init(**self._arrays(qp))
        self._fresh = True

    def update(self, qp: QP) -> bool:
        self._qp.update(**self._arrays(qp))
        self._fresh = False
        return True

    def solve(self, warm: WarmStart | None) -> RawSolution:
        st = self._qp.settings
        n, _me, mi = self._sizes
        if warm is not None:
            st.initial_guess = _px.InitialGuess.WARM_START
            z = stack_multipliers([(warm.z, mi), (warm.z_box, n if self._box else 0)])
            if z is None:
                z = np.zeros(mi + (n if self._box else 0))
            y = warm.y if warm.y is not None else np.zeros(self._sizes[1])
            self._qp.solve(warm.x, y, z)
        else:
            st.initial_guess = (_px.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
                                if self._fresh
                                else _px.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT)
            self._qp.solve()
        r = self._qp.results
        claim = _STATUS.get(r.info.status, Status.NUMERICAL_ERROR)
        x = np.array(r.x)
        found = claim in (Status.SOLVED, Status.MAX_ITER) and np.isfinite(x).all()
        if not found:
            return RawSolution(None, None, None, None, claim, str(r.info.status),
                               int(r.info.iter))
        zz = np.array(r.z)
        return RawSolution(
            x, np.array(r.y) if self._sizes[1] else None, zz[:mi] if mi else None,
            zz[mi:] if self._box else None, claim, str(r.info.status), int(r.info.iter),
            warm_started=warm is not None or not self._fresh,
        )
