"""Closed-loop benchmark: one configuration, one run, one row.

A :class:`RunConfig` names everything that defines a run (scenario, solver,
formulation, horizons, tolerance, warm or cold, seed, repeat index). :func:`run_config`
runs it and returns a flat row of metrics plus the per-step time arrays. Rows are
deterministic in every column but the timings (and the worker that ran them).
"""

from __future__ import annotations

import math
import platform
import traceback
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

#: Columns of a closed-loop results row, in order (documented in benchmarks/README.md).
COLUMNS = (
    "run_id", "scenario", "solver", "formulation", "horizon", "control_horizon", "tol",
    "warm", "repeat", "seed", "duration", "steps", "error",
    "setup_time", "step_time_median", "step_time_p95", "step_time_max",
    "build_time_median", "build_time_p95", "solve_time_median", "solve_time_p95",
    "glue_time_median", "glue_time_p95", "check_time_median", "compiled_step",
    "qp_iterations_median", "qp_iterations_max",
    "residual_median", "residual_max", "solve_success_rate", "fallbacks",
    "rmse_position", "rmse_heading", "rmse_position_after", "time_to_tube", "settling_time",
    "max_position_error_after", "max_violation", "soft_overshoot", "time_to_band",
    "band_settling_time", "batch", "throughput", "worker",
)
#: Columns that depend on the machine and its load (everything else is deterministic).
TIMING_COLUMNS = (*(c for c in COLUMNS if c.endswith(("time_median", "time_p95", "time_max"))),
                  "setup_time", "throughput", "worker")


@dataclass(frozen=True)
class RunConfig:
    """One closed-loop run of a benchmark."""

    scenario: str
    solver: str
    formulation: str
    horizon: int
    control_horizon: int
    tol: float = 1e-6
    warm: bool = True
    repeat: int = 0
    seed: int = 0
    duration: float | None = None
    options: dict[str, Any] = field(default_factory=dict)
    batch: int = 1

    @property
    def run_id(self) -> str:
        """A readable unique id."""
        return (f"{self.scenario}/{self.formulation}/{self.solver}/N{self.horizon}"
                f"-Nu{self.control_horizon}/{'warm' if self.warm else 'cold'}/r{self.repeat}"
                + (f"/B{self.batch}" if self.batch > 1 else ""))

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-ready)."""
        return asdict(self)


def batch_states(scenario: Any, size: int, seed: int, spread: Any = 0.05,
                 first_as_given: bool = True) -> np.ndarray:
    """``size`` initial states, seeded, Gaussian around the scenario's with standard
    deviation ``spread`` (one for all states, or one per state); with
    ``first_as_given``, controller 0 starts from the scenario's own (a batched run's row
    is then the unbatched run)."""
    x0 = np.asarray(scenario.x0, dtype=float)
    rng = np.random.default_rng(seed)
    X = x0 + rng.standard_normal((size, x0.size)) * np.asarray(spread, dtype=float)
    if first_as_given:
        X[0] = x0
    return X


def _stats(a: np.ndarray) -> tuple[float, float]:
    return float(np.median(a)), float(np.percentile(a, 95))


def run_config(config: RunConfig, worker: str | None = None) -> tuple[dict[str, Any],
                                                                        dict[str, np.ndarray]]:
    """Run one configuration; never raises for a failing run (the row says why).

    Returns
    -------
    row : dict
        Values for :data:`COLUMNS`.
    series : dict
        Per-step arrays (``step_time``, ``solve_time``, ``position_error``, ``time``).
    """
    from ..metrics import steady
    from ..scenarios import get_scenario
    from ..simulate import simulate
    from ..simulate_batch import simulate_batch

    row: dict[str, Any] = dict.fromkeys(COLUMNS, math.nan)
    row.update(run_id=config.run_id, scenario=config.scenario, solver=config.solver,
               formulation=config.formulation, horizon=config.horizon,
               control_horizon=config.control_horizon, tol=config.tol, warm=config.warm,
               repeat=config.repeat, seed=config.seed, error="", batch=config.batch,
               worker=worker or platform.node())
    try:
        sc = get_scenario(config.scenario)
        kw = dict(solver=config.solver, formulation=config.formulation,
                  horizon=config.horizon, control_horizon=config.control_horizon,
                  solver_options={"tol": config.tol}, duration=config.duration,
                  warm_start=config.warm, reuse_workspace=config.warm, **config.options)
        if config.batch > 1:  # controller 0 runs the row's loop; the rest, seeded around it
            res = simulate_batch(sc, x0=batch_states(sc, config.batch, config.seed),
                                 seeds=[config.seed + b for b in range(config.batch)],
                                 **kw)[0]
            throughput = res.meta["batch"]["throughput"]
        else:
            res = simulate(sc, seed=config.seed, **kw)
            throughput = math.nan
    except Exception as exc:  # a broken configuration is a row, not a crashed benchmark
        row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
        row["traceback"] = traceback.format_exc(limit=3)
        return row, {}
    m = res.metrics
    row["duration"], row["steps"] = float(res.time[-1]), int(res.input.shape[0])
    # Step statistics after the first step; the first, with the one-time set-up, apart.
    row["setup_time"] = float(res.step_time[0])
    row["step_time_median"], row["step_time_p95"] = _stats(steady(res.step_time))
    row["step_time_max"] = float(steady(res.step_time).max())
    row["batch"] = config.batch
    row["throughput"] = (throughput if config.batch > 1
                         else 1.0 / row["step_time_median"] if row["step_time_median"] > 0
                         else math.nan)
    row["build_time_median"], row["build_time_p95"] = _stats(steady(res.build_time))
    row["solve_time_median"], row["solve_time_p95"] = _stats(steady(res.solve_time))
    row["glue_time_median"], row["glue_time_p95"] = _stats(steady(res.glue_time))
    row["check_time_median"] = float(np.median(steady(res.check_time)))
    row["compiled_step"] = bool(res.meta["compiled_step"])
    row["qp_iterations_median"] = float(np.median(res.qp_iterations))
    row["qp_iterations_max"] = int(res.qp_iterations.max())
    finite = res.residual[np.isfinite(res.residual)]
    row["residual_median"] = float(np.median(finite)) if finite.size else math.inf
    row["residual_max"] = float(np.max(res.residual)) if res.residual.size else math.nan
    for key in ("solve_success_rate", "fallbacks", "rmse_position", "rmse_heading",
                "rmse_position_after", "time_to_tube", "settling_time",
                "max_position_error_after", "max_violation", "soft_overshoot", "time_to_band",
                "band_settling_time"):
        value = getattr(m, key)
        row[key] = math.nan if value is None else value  # None: not this kind of run
    series = {"time": res.time, "step_time": res.step_time, "solve_time": res.solve_time,
              "build_time": res.build_time, "glue_time": res.glue_time}
    if res.error is not None:
        series["position_error"] = np.hypot(res.error[:, 0], res.error[:, 1])
    return row, series
