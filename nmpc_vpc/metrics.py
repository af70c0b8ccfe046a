"""Closed-loop metrics: tracking accuracy, constraint satisfaction, solver health, timing.

All lengths in metres, angles in radians, times in seconds. The planar tracking metrics
(``rmse_position`` ...) exist for a run with a planar reference; the output metrics
(``output_rmse``, the band times) for a run of a :class:`~nmpc_vpc.Problem`; the
constraint metrics for every run (docs/formulation.md §11.5).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .margins import Margins

#: Radius of the "tube" around the reference (1 cm, docs/formulation.md §9.5).
TUBE = 0.01


#: Unit and one-line definition of every :class:`Metrics` field, in order.
METRIC_INFO: dict[str, tuple[str, str]] = {
    "rmse_position": ("m", "root-mean-square position error sqrt(x_e^2 + y_e^2), whole run"),
    "rmse_heading": ("rad", "root-mean-square heading error |theta_e|, whole run"),
    "rmse_position_after": ("m", "the same position RMSE after the transient (t >= "
                                 "transient)"),
    "rmse_heading_after": ("rad", "the same heading RMSE after the transient"),
    "transient": ("s", "the first seconds of the run, left out of the *_after metrics"),
    "time_to_tube": ("s", "first time the position error is within 1 cm (never: not once)"),
    "settling_time": ("s", "time from which the position error stays within 1 cm to the "
                           "end (never: it ends outside)"),
    "max_position_error": ("m", "largest position error, whole run"),
    "max_heading_error": ("rad", "largest heading error, whole run"),
    "max_position_error_after": ("m", "largest position error after the transient"),
    "final_position_error": ("m", "position error at the end of the run"),
    "max_violation": ("", "largest violation of a hard constraint (input bounds, increments, "
                          "input rows, hard state bounds and constraints); 0: all hold"),
    "solve_success_rate": ("", "fraction of the steps whose QP our residual check accepted"),
    "fallbacks": ("steps", "steps where the failure policy replaced the QP's answer"),
    "setup_time": ("s", "the first control step, one-time set-up included (workspaces, "
                        "first calls)"),
    "step_time_median": ("s", "median time of a control step, after the first"),
    "step_time_p95": ("s", "95th percentile of the step time, after the first"),
    "step_time_max": ("s", "longest control step, after the first"),
    "solve_time_median": ("s", "median time of the solver call with our KKT check"),
    "build_time_median": ("s", "median time of building the QP"),
    "glue_time_median": ("s", "median time of the rest of the step (shift, plan, policy)"),
    "qp_iterations_median": ("", "median back-end iterations per step"),
    "soft_overshoot": ("", "largest overshoot of a soft constraint (its slack used along "
                           "the loop); 0: none"),
    "time_to_band": ("s", "first time every output of the scenario's band is within its "
                          "tolerance (never: not once)"),
    "band_settling_time": ("s", "time from which they stay within it to the end (never: "
                                "the run ends outside)"),
}
#: Metrics given per name (per output, per constraint group), after the scalar ones.
PER_NAME = ("output_rmse", "min_margins")
#: Metrics that are times at which something happens: NaN there means "never".
EVENT_TIMES = ("time_to_tube", "settling_time", "time_to_band", "band_settling_time")


@dataclass(frozen=True)
class Metrics:
    """Summary of a closed-loop run (units and definitions: :data:`METRIC_INFO`).

    Attributes
    ----------
    rmse_position, rmse_heading : float
        Root-mean-square position error ``sqrt(x_e^2 + y_e^2)`` [m] and heading error
        [rad] over the whole run.
    rmse_position_after, rmse_heading_after : float
        The same after the transient: over the samples with ``t >= transient``.
    transient : float
        Seconds at the start excluded from the ``*_after`` figures.
    time_to_tube : float
        First time the position error is within 1 cm [s] (NaN: never).
    settling_time : float
        Time from which the position error stays within 1 cm to the end [s] (NaN: it
        ends outside). Called ``time_in_tube`` before; that name still reads it.
    max_position_error, max_heading_error, max_position_error_after : float
        Largest errors (whole run; position also after the transient).
    final_position_error : float
        Position error at the end.
    max_violation : float
        Largest violation of a hard constraint along the loop (input bounds, increments,
        input rows, hard state bounds and constraints); 0 when all hold.
    soft_overshoot : float
        Largest overshoot of a soft constraint (0: its slack was never used).
    time_to_band, band_settling_time : float
        For a problem with a band (outputs and tolerances, e.g. a pole within 0.1 rad of
        upright): the first time all are within it, and the time from which they stay
        (NaN: never).
    output_rmse : dict
        Root-mean-square of ``y - y_ref`` per output (a Problem's run).
    min_margins : dict
        The least margin of each constraint group over the run (negative: violated, or
        for a soft one overshot; see :class:`~nmpc_vpc.margins.Margins`).
    solve_success_rate : float
        Fraction of QPs our residual check accepted.
    fallbacks : int
        Steps where the failure policy replaced the QP's answer.
    setup_time : float
        The first control step [s], which includes the one-time set-up (solver
        workspaces, first calls of compiled code); the step statistics leave it out.
    step_time_median, step_time_p95, step_time_max : float
        Per control step after the first, seconds.
    solve_time_median, build_time_median, glue_time_median : float
        The split of the median step (after the first).
    qp_iterations_median : float
        Median back-end iterations per step.
    """

    rmse_position: float | None
    rmse_heading: float | None
    rmse_position_after: float | None
    rmse_heading_after: float | None
    transient: float
    time_to_tube: float | None
    settling_time: float | None
    max_position_error: float | None
    max_heading_error: float | None
    max_position_error_after: float | None
    final_position_error: float | None
    max_violation: float
    solve_success_rate: float
    fallbacks: int
    setup_time: float
    step_time_median: float
    step_time_p95: float
    step_time_max: float
    solve_time_median: float
    build_time_median: float
    glue_time_median: float
    qp_iterations_median: float
    soft_overshoot: float = 0.0
    time_to_band: float | None = None
    band_settling_time: float | None = None
    output_rmse: dict[str, float] = field(default_factory=dict)
    min_margins: dict[str, float] = field(default_factory=dict)

    @property
    def time_in_tube(self) -> float:
        """The former name of :attr:`settling_time`."""
        return self.settling_time

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-ready)."""
        return asdict(self)

    def format(self, name: str) -> str:
        """One metric as text with its unit: microseconds for times of a step, "never"
        for an event that did not happen, the transient named where it matters."""
        return format_metric(name, getattr(self, name), self.transient)

    def rows(self) -> list[list[str]]:
        """``[name, value with unit, definition]`` for every metric the run has (for
        tables): the scalar ones, then one per output and per constraint group."""
        out = [[k, self.format(k), METRIC_INFO[k][1]] for k in METRIC_INFO
               if getattr(self, k) is not None]
        out += [[f"rmse[{name}]", f"{v:.4g}", "root-mean-square of y - y_ref, whole run"]
                for name, v in self.output_rmse.items()]
        out += [[f"margin[{name}]", "never applied" if math.isnan(v) else f"{v:.4g}",
                 "least margin to its bounds (negative: violated, or overshot if soft)"]
                for name, v in self.min_margins.items()]
        return out

    def __str__(self) -> str:
        rows = self.rows()
        width = max(len(r[0]) for r in rows)
        vwidth = max(len(r[1]) for r in rows)
        return "\n".join(f"{k.ljust(width)}  {v.ljust(vwidth)}  {d}" for k, v, d in rows)


def duration_text(seconds: float) -> str:
    """A duration in us, ms or s, whichever reads best."""
    if seconds >= 1.0:
        return f"{seconds:.2f} s"
    return f"{seconds * 1e3:.1f} ms" if seconds >= 1e-3 else f"{seconds * 1e6:.1f} us"


def format_metric(name: str, value: Any, transient: float | None = None) -> str:
    """A metric's value as text with its unit (see :meth:`Metrics.format`)."""
    unit = METRIC_INFO.get(name, ("", ""))[0]
    if value is None or (isinstance(value, float) and math.isnan(value)):
        if name in EVENT_TIMES:
            return "never"
        if name.endswith("_after") and transient is not None:
            return f"n/a (no sample at t >= {transient:g} s)"
        return "-"
    if name == "setup_time" or name.startswith(("step_time", "solve_time", "build_time",
                                                "glue_time")):
        return duration_text(value)
    if name == "solve_success_rate":
        return f"{value:.1%}"
    if isinstance(value, float):
        text = f"{value:.4g}" + (f" {unit}" if unit else "")
        if name.endswith("_after") and transient is not None:
            text += f" (t >= {transient:g} s)"
        return text
    return f"{value} {unit}".strip() if unit and unit != "steps" else str(value)


def tube_times(time: np.ndarray, distance: np.ndarray, radius: float = TUBE
               ) -> tuple[float, float]:
    """(first time within ``radius``, time from which it stays within ``radius``)."""
    return event_times(time, distance <= radius)


def event_times(time: np.ndarray, inside: np.ndarray) -> tuple[float, float]:
    """(first time ``inside`` holds, time from which it holds to the end); NaN: never."""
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


def steady(per_step: np.ndarray) -> np.ndarray:
    """The steps after the first (the first includes the one-time set-up), or the only
    step of a one-step run: what the step statistics are taken over."""
    return per_step[1:] if per_step.shape[0] > 1 else per_step


def compute_metrics(time: np.ndarray, error: np.ndarray | None, success: np.ndarray,
                    fallbacks: int, step_time: np.ndarray, solve_time: np.ndarray,
                    build_time: np.ndarray, glue_time: np.ndarray, qp_iterations: np.ndarray,
                    max_violation: float, transient: float, *,
                    output_error: np.ndarray | None = None,
                    output_names: Sequence[str] = (), band: dict[int, float] | None = None,
                    margins: Margins | None = None) -> Metrics:
    """Metrics from the arrays of a run (see :class:`Metrics`): ``error`` the planar
    tracking error (None: no planar reference), ``output_error`` ``y - y_ref`` per step
    (a Problem's run), ``band`` output indices and their tolerances, ``margins`` the
    constraint margins."""
    steps = steady(step_time)
    tracking: dict[str, Any] = dict.fromkeys(
        ("rmse_position", "rmse_heading", "rmse_position_after", "rmse_heading_after",
         "time_to_tube", "settling_time", "max_position_error", "max_heading_error",
         "max_position_error_after", "final_position_error"))
    if error is not None:
        pos = np.hypot(error[:, 0], error[:, 1])
        head = np.abs(error[:, 2])
        after = time >= transient
        first, stay = tube_times(time, pos)
        tracking.update(
            rmse_position=_rms(pos), rmse_heading=_rms(head),
            rmse_position_after=_rms(pos[after]), rmse_heading_after=_rms(head[after]),
            time_to_tube=first, settling_time=stay,
            max_position_error=float(pos.max()), max_heading_error=float(head.max()),
            max_position_error_after=float(pos[after].max()) if after.any() else math.nan,
            final_position_error=float(pos[-1]))
    output_rmse: dict[str, float] = {}
    band_first = band_stay = None
    if output_error is not None:
        names = list(output_names) or [f"y{i}" for i in range(output_error.shape[1])]
        output_rmse = {n: _rms(output_error[:, i]) for i, n in enumerate(names)}
        if band:
            tol = np.array(list(band.values()))
            inside = (np.abs(output_error[:, list(band)]) <= tol).all(axis=1)
            band_first, band_stay = event_times(time[:inside.size], inside)
    return Metrics(
        **tracking, transient=float(transient), max_violation=float(max_violation),
        solve_success_rate=float(np.mean(success)) if success.size else math.nan,
        fallbacks=int(fallbacks),
        setup_time=float(step_time[0]) if step_time.size else math.nan,
        step_time_median=float(np.median(steps)),
        step_time_p95=float(np.percentile(steps, 95)),
        step_time_max=float(np.max(steps)),
        solve_time_median=float(np.median(steady(solve_time))),
        build_time_median=float(np.median(steady(build_time))),
        glue_time_median=float(np.median(steady(glue_time))),
        qp_iterations_median=float(np.median(qp_iterations)),
        soft_overshoot=margins.overshoot() if margins is not None else 0.0,
        time_to_band=band_first, band_settling_time=band_stay,
        output_rmse=output_rmse, min_margins=margins.least() if margins is not None else {},
    )
