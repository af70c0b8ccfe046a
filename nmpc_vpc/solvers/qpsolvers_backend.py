"""``qpsolvers:<name>``: any solver qpsolvers can reach, cold solves only.

qpsolvers converts the problem on every call (300-800 us for OSQP and Clarabel on
the paper's QP), so the native back-ends are preferred where they exist. ``tol`` is
mapped onto each solver's own settings with qpbenchmark's table (``set_eps_abs``,
relative tolerances 0); for solvers outside that table it cannot be mapped, which
``QPResult.info["tol_mapped"]`` records. Other options pass through to qpsolvers
unchecked: naming the solver is naming its options. qpsolvers reports only whether a
solution was found, so a solve that found none (infeasible, unbounded or failed) has the
status ``numerical_error`` here; ``SolverInfo.detects_infeasibility`` is False.
"""

from __future__ import annotations

import functools
import warnings
from contextlib import nullcontext
from typing import Any

import numpy as np

from ..qp import QP
from ._convert import silenced_stdout
from .base import Backend, RawSolution, SolverInfo, native_settings
from .result import Status, WarmStart

# qpbenchmark's set_eps_abs / set_eps_rel, restated.
_TOL_SETTINGS: dict[str, dict[str, float | None]] = {
    "clarabel": {"tol_feas": None, "tol_gap_abs": None, "tol_gap_rel": 0.0},
    "cvxopt": {"feastol": None},
    "daqp": {"dual_tol": None, "primal_tol": None},
    "ecos": {"feastol": None},
    "highs": {"dual_feasibility_tolerance": None, "primal_feasibility_tolerance": None},
    "hpipm": {"tol_dual_gap": None, "tol_eq": None, "tol_ineq": None, "tol_stat": None},
    "osqp": {"eps_abs": None, "eps_rel": 0.0, "polishing": True},
    "piqp": {"eps_abs": None, "eps_duality_gap_abs": None, "eps_rel": 0.0,
             "eps_duality_gap_rel": 0.0},
    "proxqp": {"eps_abs": None, "eps_duality_gap_abs": None, "eps_rel": 0.0,
               "eps_duality_gap_rel": 0.0, "check_duality_gap": True},
    "qpalm": {"eps_abs": None, "eps_rel": 0.0},
    "scs": {"eps_abs": None, "eps_rel": 0.0},
    "sip": {"eps_abs": None, "eps_rel": 0.0},
}
_MAX_ITER = {"osqp": "max_iter", "clarabel": "max_iter", "proxqp": "max_iter",
             "daqp": "iter_limit", "piqp": "max_iter", "scs": "max_iters", "qpalm": "max_iter",
             "ecos": "max_iters", "cvxopt": "maxiters"}
_TIME_LIMIT = {"osqp": "time_limit", "highs": "time_limit", "qpalm": "time_limit",
               "qpoases": "time_limit", "scs": "time_limit_secs", "sip": "time_limit",
               "clarabel": "time_limit"}


def _common_table(name: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The :func:`native_settings` table of solver ``name`` and the settings fixed for it
    (from the three tables above)."""
    tol = _TOL_SETTINGS.get(name, {})
    table: dict[str, Any] = {"tol": tuple(k for k, v in tol.items() if v is None)}
    if name in _MAX_ITER:
        table["max_iter"] = _MAX_ITER[name]
    if name in _TIME_LIMIT:
        table["time_limit"] = _TIME_LIMIT[name]
    return table, {k: v for k, v in tol.items() if v is not None}


# qpsolvers name -> PyPI distribution, where they differ (for versions in reports).
_DISTRIBUTIONS = {"proxqp": "proxsuite", "highs": "highspy", "hpipm": "hpipm_python",
                  "qpoases": "qpoases", "qpswift": "qpSWIFT", "sip": "sip_python"}
# Solvers whose qpsolvers wrapper uses ``initvals``; the others ignore it.
_USES_INITVALS = {"osqp", "proxqp", "qpalm", "scs", "cvxopt", "piqp"}


@functools.cache
def qpsolvers_entry(name: str) -> tuple[SolverInfo, type[Backend]]:
    """Registry entry (capabilities and back-end class) for ``qpsolvers:<name>``."""
    import qpsolvers

    info = SolverInfo(
        f"qpsolvers:{name}", "via qpsolvers", _DISTRIBUTIONS.get(name, name), None,
        warm_start=name in _USES_INITVALS, duals=True,
        detects_infeasibility=False, stateful_update=False,
        sparse=name in qpsolvers.sparse_solvers, dense=name in qpsolvers.dense_solvers,
        time_limit=name in _TIME_LIMIT, description=f"{name} through qpsolvers.solve_problem",
    )

    class QpsolversBackend(Backend):
        """One qpsolvers solver, called through ``qpsolvers.solve_problem``."""

        COMMON, FIXED = _common_table(name)  # verbose is an argument of solve_problem

        @classmethod
        def native_options(cls) -> None:  # type: ignore[override]
            return None  # passed through to qpsolvers

        def setup(self, qp: QP) -> None:
            self._qp = qp

        def solve(self, warm: WarmStart | None) -> RawSolution:
            o = self.options
            kwargs = native_settings(o, self.COMMON, self.FIXED)
            quiet = nullcontext() if o.verbose else silenced_stdout()
            with warnings.catch_warnings(), quiet:
                warnings.simplefilter("ignore")  # qpsolvers warns on every non-solved exit
                sol = qpsolvers.solve_problem(
                    self._qp.to_qpsolvers(), solver=name,
                    initvals=None if warm is None else warm.x, verbose=bool(o.verbose), **kwargs)
            x = sol.x if sol.x is not None and np.all(np.isfinite(sol.x)) else None
            claim = Status.SOLVED if sol.found else Status.NUMERICAL_ERROR
            return RawSolution(
                x, _nonempty(sol.y), _nonempty(sol.z), _nonempty(sol.z_box), claim,
                "found" if sol.found else "not found",
                warm_started=warm is not None and name in _USES_INITVALS,
                info={"tol_mapped": name in _TOL_SETTINGS},
            )

    QpsolversBackend.info = info
    QpsolversBackend.__name__ = f"Qpsolvers_{name}"
    return info, QpsolversBackend


def _nonempty(v: Any) -> np.ndarray | None:
    if v is None:
        return None
    v = np.asarray(v, dtype=float)
    return v if v.size else None
