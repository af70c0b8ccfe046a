"""Closed-loop metrics: tracking accuracy, constraint satisfaction, solver health, timing.

All lengths in metres, angles in radians, times in seconds.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

#: Radius of the "tube" around the reference (1 cm, docs/formulation.md §9.5).
TUBE = 0.01


@dataclass(frozen=True)
class Metrics:
    """Summary of a closed-loop run.

    Attributes
    ----------
    rmse_position, rmse_heading : float
        Root-mean-square position error ``sqrt(x_e^2 + y_e^2)`` and heading error over
        the whole run.
    rmse_position_after, rmse_heading_after : float
        The same after ``transient`` seconds.
    transient : float
        Seconds excluded from the ``*_after`` figures.
    time_to_tube : float
        First time the position error is within 1 cm (NaN if never).
    time_in_tube : float
        Time from which it stays within 1 cm to the end (NaN if it ends outside).
    max_position_error, max_heading_error, max_position_error_after : float
        Largest errors (whole run; position also after the transient).
    final_position_error : float
        Position error at the end.
    max_violation : float
        Largest violation of the controller's hard limits along the loop (inputs,
        increments, input rows, hard state bounds); 0 when all hold.
    solve_success_rate : float
        Fraction of QPs our residual check accepted.
    fallbacks : int
        Steps where the failure policy replaced the QP's answer.
    step_time_median, step_time_p95, step_time_max : float
        Per control step, seconds.
    solve_time_median, build_time_median, glue_time_median : float
        The split of the median step.
    qp_iterations_median : float
        Median back-end iterations per step.
    """

    rmse_position: float
    rmse_heading: float
    rmse_position_after: float
    rmse_heading_after: float
    transient: float
    time_to_tube: float
    time_in_tube: float
    max_position_error: float
    max_heading_error: float
    max_position_error_after: float
    final_position_error: float
    max_violation: float
    solve_success_rate: float
    fallbacks: int
    step_time_median: float
    step_time_p95: float
    step_time_max: float
    solve_time_median: float
    build_time_median: float
    glue_time_median: float
    qp_iterations_median: float

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-ready)."""
        return asdict(self)

    def __str__(self) -> str:
        d = self.as_dict()
        width = max(map(len, d))
        lines = []
        for k, v in d.items():
            if k.startswith(("step_time", "solve_time", "build_time", "glue_time")):
                text = f"{v * 1e6:.1f} us"
            elif isinstance(v, float):
                text = f"{v:.4g}"
            else:
                text = str(v)
            lines.append(f"{k.ljust(width)}  {text}")
        return "\n".join(lines)


def tube_times(time: np.ndarray, distance: np.ndarray, radius: float = TUBE
               ) -> tuple[float, float]:
    """(first time within ``radius``, time from which it stays within ``radius``)."""
    inside = distance <= radius
    first = float(time[np.argmax(inside)]) if inside.any() else math.nan
    if not inside[-1]:
        return first, math.nan
    outside = np.flatnonzero(~inside)
    stay = float(time[outside[-1] + 1]) if outside.size else float(time[0])
    return first, stay


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2))) if a.size else math.nan


def input_violation(w: np.ndarray, w_prev: np.ndarray, u: np.ndarray, limits: dict[str, Any]
                    ) -> float:
    """Largest violation of the input, increment and input-row limits along a run."""
    worst = 0.0
    dw = w - w_prev
    for arr, lo, hi in ((w, limits["w_lb"], limits["w_ub"]), (dw, limits["dw_lb"],
                                                                   limits["dw_ub"])):
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        with np.errstate(invalid="ignore"):
            worst = max(worst, float(np.max(np.maximum(arr - hi, lo - arr), initial=0.0)))
    rows = limits.get("rows")
    if rows is not None:
        C, d = rows
        worst = max(worst, float(np.max(u @ np.asarray(C).T - d, initial=0.0)))
    return worst


def compute_metrics(time: np.ndarray, error: np.ndarray, success: np.ndarray,
                    fallbacks: int, step_time: np.ndarray, solve_time: np.ndarray,
                    build_time: np.ndarray, glue_time: np.ndarray, qp_iterations: np.ndarray,
                    max_violation: float, transient: float) -> Metrics:
    """Metrics from the arrays of a run (see :class:`Metrics`)."""
    pos = np.hypot(error[:, 0], error[:, 1])
    head = np.abs(error[:, 2])
    after = time >= transient
    first, stay = tube_times(time, pos)
    return Metrics(
        rmse_position=_rms(pos), rmse_heading=_rms(head),
        rmse_position_after=_rms(pos[after]), rmse_heading_after=_rms(head[after]),
        transient=float(transient), time_to_tube=first, time_in_tube=stay,
        max_position_error=float(pos.max()), max_heading_error=float(head.max()),
        max_position_error_after=float(pos[after].max()) if after.any() else math.nan,
        final_position_error=float(pos[-1]), max_violation=float(max_violation),
        solve_success_rate=float(np.mean(success)) if success.size else math.nan,
        fallbacks=int(fallbacks),
        step_time_median=float(np.median(step_time)),
        step_time_p95=float(np.percentile(step_time, 95)),
        step_time_max=float(np.max(step_time)),
        solve_time_median=float(np.median(solve_time)),
        build_time_median=float(np.median(build_time)),
        glue_time_median=float(np.median(glue_time)),
        qp_iterations_median=float(np.median(qp_iterations)),
    )
