"""What a solve returns: :class:`Status`, :class:`RawSolution`, :class:`QPResult`, warm starts.

Every result, whichever path solved it (:class:`~nmpc_vpc.solvers.Solver` or the
compiled control step), is assembled by :func:`assemble_result` from a back-end's
:class:`RawSolution` and our residuals, and its status decided by :func:`classify`
(docs/formulation.md §4.4).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..kkt import all_finite
from ..qp import Residuals


class Status(str, enum.Enum):
    """Outcome of a solve, decided by nmpc-vpc from its own residuals.

    ``SOLVED`` means our KKT residuals meet ``tol``, whatever the back-end claimed.
    A back-end that claims success with larger residuals gets ``SOLVED_INACCURATE``.
    The other values pass on what the back-end reported when it did not return a
    point that meets ``tol``.
    """

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    NUMERICAL_ERROR = "numerical_error"

    def __str__(self) -> str:
        return self.value


def classify(claim: Status, residuals: Residuals, tol: float) -> Status:
    """Final status from the back-end's claim and our residuals (docs/formulation.md §4.4)."""
    if residuals.meets(tol):
        return Status.SOLVED
    if claim in (Status.SOLVED, Status.SOLVED_INACCURATE):
        return Status.SOLVED_INACCURATE
    return claim


@dataclass(slots=True)
class RawSolution:
    """What a back-end hands back, before our residual check.

    Multipliers follow qpsolvers' convention: ``z >= 0`` for ``G x <= h``; ``z_box``
    negative where a lower bound is active, positive where an upper one is.
    """

    x: np.ndarray | None
    y: np.ndarray | None
    z: np.ndarray | None
    z_box: np.ndarray | None
    claim: Status
    raw_status: str
    iterations: int = -1
    warm_started: bool = False
    trace: Any = None
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(slots=True)
class WarmStart:
    """A primal (and optionally dual) starting point.

    ``solve(..., warm_start=...)`` also accepts a bare primal array or a previous
    :class:`QPResult`. Back-ends read it during the solve and keep no reference, so a
    caller may reuse one instance (and its arrays) from solve to solve.
    """

    x: np.ndarray
    y: np.ndarray | None = None
    z: np.ndarray | None = None
    z_box: np.ndarray | None = None

    @classmethod
    def coerce(cls, value: Any, n: int) -> WarmStart | None:
        """Turn what a user passed as ``warm_start`` into a :class:`WarmStart`.

        Returns None when there is nothing usable (None, or a result without x).
        """
        if value is None:
            return None
        if isinstance(value, WarmStart):
            ws = value
        elif isinstance(value, QPResult):
            if value.x is None:
                return None
            ws = cls(value.x, value.y, value.z, value.z_box)
        else:
            ws = cls(np.asarray(value, dtype=np.float64))
        x = np.asarray(ws.x, dtype=np.float64)
        if x.shape != (n,):
            from ..errors import SolverOptionError

            raise SolverOptionError(f"warm_start.x has shape {x.shape}; it must have shape "
                                    f"({n},), one entry per decision variable.")
        if not all_finite(x):
            return None  # a broken previous answer is no start at all
        return ws


@dataclass(slots=True)
class QPResult:
    """The answer of one solve, with residuals computed by nmpc-vpc.

    Attributes
    ----------
    x : ndarray or None
        Primal solution (None if the back-end returned no point).
    y, z, z_box : ndarray or None
        Multipliers of ``A x = b``, ``G x <= h`` and the bounds (qpsolvers' signs).
    status : Status
        Our verdict (see :class:`Status`).
    raw_status : str
        What the back-end said, verbatim.
    solver : str
        Registry name of the back-end.
    tol : float
        Tolerance the residuals were checked against.
    iterations : int
        Back-end iterations (network steps for the neural solvers), -1 if unknown.
    setup_time, solve_time, check_time : float
        Seconds spent building or updating the back-end's workspace, in its solve
        call, and in our residual check; measured by us with ``time.perf_counter``.
    objective : float
        ``1/2 x'Px + q'x`` at ``x`` (NaN without ``x``).
    residuals : Residuals
        Our KKT residuals.
    warm_started : bool
        Whether a warm start reached the back-end.
    trace : object or None
        Per-iteration record, for solvers that keep one (``record=True``).
    info : dict
        Back-end specific extras (its own timings, reported residuals, ...).
    """

    x: np.ndarray | None
    y: np.ndarray | None
    z: np.ndarray | None
    z_box: np.ndarray | None
    status: Status
    raw_status: str
    solver: str
    tol: float
    iterations: int = -1
    setup_time: float = 0.0
    solve_time: float = 0.0
    check_time: float = 0.0
    objective: float = math.nan
    residuals: Residuals = field(default_factory=Residuals.unavailable)
    warm_started: bool = False
    trace: Any = None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """True when ``status`` is ``SOLVED``."""
        return self.status is Status.SOLVED

    @property
    def primal_residual(self) -> float:
        """Our primal residual."""
        return self.residuals.primal

    @property
    def dual_residual(self) -> float:
        """Our dual residual."""
        return self.residuals.dual

    @property
    def duality_gap(self) -> float:
        """Our duality gap."""
        return self.residuals.gap

    @property
    def run_time(self) -> float:
        """``setup_time + solve_time``: the back-end's share of a solve."""
        return self.setup_time + self.solve_time

    def __repr__(self) -> str:
        r = self.residuals
        return (f"QPResult(solver={self.solver!r}, status={self.status.value}, "
                f"raw_status={self.raw_status!r}, iterations={self.iterations}, "
                f"objective={self.objective:.6g}, primal={r.primal:.1e}, dual={r.dual:.1e}, "
                f"gap={r.gap:.1e}, solve_time={self.solve_time * 1e6:.1f}us)")


def assemble_result(raw: RawSolution, solver: str, tol: float, residuals: Residuals,
                    objective: float, setup_time: float, solve_time: float,
                    check_time: float, status: Status | None = None) -> QPResult:
    """The :class:`QPResult` of a back-end's answer and our residuals of it.

    ``status`` (default: :func:`classify` of the claim and the residuals) lets a caller
    overrule the verdict with what it measured itself (a time limit checked after the
    fact).
    """
    return QPResult(raw.x, raw.y, raw.z, raw.z_box,
                    classify(raw.claim, residuals, tol) if status is None else status,
                    raw.raw_status, solver, tol, raw.iterations, setup_time, solve_time,
                    check_time, objective, residuals, raw.warm_started, raw.trace, raw.info)


def infeasible_result(reason: str, solver: str, tol: float) -> QPResult:
    """The result of a QP with a row that no point satisfies (``h[i] = -inf`` and the
    like, §4.5): primal infeasible, and no back-end was asked."""
    return QPResult(None, None, None, None, Status.PRIMAL_INFEASIBLE,
                    f"trivially infeasible: {reason}", solver, tol)


def not_finite_result(reason: str, solver: str, tol: float) -> QPResult:
    """The result of a stage-structured QP whose data are not finite (a linearization
    that overflowed, say): a numerical error, no point, and no back-end was asked (as
    ``"riccati"`` answers such data)."""
    return QPResult(None, None, None, None, Status.NUMERICAL_ERROR,
                    f"data not finite: {reason}", solver, tol)


def checked_claim(qp: Any, result: QPResult) -> QPResult:
    """``result``, with an infeasibility claim the problem does not bear out refuted
    (docs/formulation.md §4.6): a primal or dual infeasible status stays only with its
    certificate (:mod:`nmpc_vpc.certificates`), else it becomes ``numerical_error``."""
    from .. import certificates

    if hasattr(qp, "to_qp"):  # a stage-structured QP: the certificate is general
        qp = qp.to_qp()
    if result.status is Status.PRIMAL_INFEASIBLE:
        holds = certificates.primal_infeasible(qp)
        refuted = "no Farkas vector exists: the constraints are feasible"
    elif result.status is Status.DUAL_INFEASIBLE:
        holds = certificates.dual_infeasible(qp)
        refuted = "no direction of unbounded descent exists"
    else:
        return result
    result.info["certificate"] = "verified" if holds else "refuted"
    if holds:
        return result
    result.status = Status.NUMERICAL_ERROR
    result.raw_status = f"{result.raw_status} (claim refuted: {refuted})"
    return result
