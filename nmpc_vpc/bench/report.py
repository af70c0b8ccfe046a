"""Benchmark outputs: terminal tables, CSV and JSON, Markdown reports, PNG plots."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import ticker
from matplotlib.figure import Figure

from .machine import machine_markdown


def text_table(rows: Sequence[Sequence[Any]], header: Sequence[str]) -> str:
    """A plain aligned table for the terminal."""
    cells = [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in [list(header), *cells]) for i in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*header), fmt.format(*("-" * w for w in widths)),
                      *(fmt.format(*r) for r in cells)])


def markdown_table(rows: Sequence[Sequence[Any]], header: Sequence[str]) -> str:
    """A GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def us(seconds: float) -> str:
    """Seconds as microseconds with one decimal ("-" for NaN)."""
    return "-" if seconds is None or not math.isfinite(seconds) else f"{seconds * 1e6:.1f}"


def num(value: float, fmt: str = ".4g") -> str:
    """A number, "-" for NaN / None."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, fmt)


def when(value: float | None, fmt: str = ".1f") -> str:
    """The time of an event (reaching the 1 cm tube, ...): "never" for NaN / None."""
    return "never" if value is None or not math.isfinite(value) else format(value, fmt)


def write_csv(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], path: Path) -> Path:
    """Rows as CSV with exactly ``columns``, in that order."""
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow(r)
    return path


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None  # JSON has no NaN / inf
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_json(obj: Any, path: Path) -> Path:
    """JSON with NaN and inf written as null."""
    with open(path, "w") as fh:
        json.dump(_jsonable(obj), fh, indent=2)
    return path


def _step_kind(r: Mapping[str, Any]) -> str:
    """How the controller ran its steps: one compiled kernel call (batched with others),
    or the Python path."""
    if r.get("compiled_step") is not True:
        return "Python"  # batched or not: one controller after another
    return "compiled" + (", batched" if int(r.get("batch") or 1) > 1 else "")


CLOSED_LOOP_HEADER = ["scenario", "formulation", "N", "solver", "mode", "step", "step med [us]",
                      "step p95 [us]", "steps/s", "build", "solve", "glue", "iters", "success",
                      "fallbacks", "RMSE pos [m]", "settles at [s]", "max viol.",
                      "soft overshoot"]


def closed_loop_table(rows: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    """Table rows for :data:`CLOSED_LOOP_HEADER`."""
    out = []
    for r in rows:
        if r.get("error"):
            out.append([r["scenario"], r["formulation"], r["horizon"], r["solver"],
                        "warm" if r["warm"] else "cold", "", "error: " + r["error"][:60]]
                       + [""] * (len(CLOSED_LOOP_HEADER) - 7))
            continue
        out.append([r["scenario"], r["formulation"], r["horizon"], r["solver"],
                    "warm" if r["warm"] else "cold", _step_kind(r), us(r["step_time_median"]),
                    us(r["step_time_p95"]), _throughput(r), us(r["build_time_median"]),
                    us(r["solve_time_median"]), us(r["glue_time_median"]),
                    num(r["qp_iterations_median"], ".0f"), f"{r['solve_success_rate']:.1%}",
                    r["fallbacks"], num(r["rmse_position"]), when(_settles(r)),
                    num(r["max_violation"], ".1e"), num(r.get("soft_overshoot"), ".1e")])
    return out


def _throughput(r: Mapping[str, Any]) -> str:
    """Control steps per second, and the batch size when the run was batched."""
    value = r.get("throughput")
    if value is None or _nan(value):
        return "-"
    batch = int(r.get("batch") or 1)
    return f"{value:,.0f}" + (f" (B = {batch})" if batch > 1 else "")


def _settles(r: Mapping[str, Any]) -> Any:
    """When a run settles: in the 1 cm tube for planar tracking, in its scenario's band
    for a problem without a planar reference."""
    planar = r.get("rmse_position") is not None and not _nan(r.get("rmse_position"))
    return r["settling_time"] if planar else r.get("band_settling_time")


def _nan(value: Any) -> bool:
    return isinstance(value, float) and math.isnan(value)


def closed_loop_markdown(rows: Sequence[Mapping[str, Any]], machine: Mapping[str, Any],
                         command: str, plots: Sequence[str] = ()) -> str:
    """The Markdown report of a closed-loop benchmark."""
    parts = ["# nmpc-vpc closed-loop benchmark", "", f"Command: `{command}`", "",
             "Per-step times are medians and 95th percentiles over the control steps of "
             "one run after the first (the first, with the one-time set-up, is the "
             "setup_time column of results.csv; build: QP construction; solve: the solver "
             "call with our residual check; glue: the rest). Step: one compiled kernel call "
             "per step (DAQP, vpcdnn) or the Python path (see docs/nmpc.md). Success: QPs "
             "our KKT check accepted at the tolerance. Settles at: the time from which the "
             "position error stays within 1 cm to the end, or for a problem without a "
             "planar reference its outputs within the scenario's band (never: it ends "
             "outside). Max viol.: the largest violation of a hard constraint; soft "
             "overshoot: of a soft one (docs/formulation.md §11.5). Steps/s: control steps "
             "per second, one per median step, or with --batch B (compiled, batched: B "
             "controllers stepped by one nv.ControllerBatch call) B per median batched "
             "call; a batched row's step times are controller 0's own kernel, on its "
             "thread.",
             "", markdown_table(closed_loop_table(rows), CLOSED_LOOP_HEADER), ""]
    parts += [f"![{p}]({p})" for p in plots]
    parts += ["", "## Machine", "", machine_markdown(machine), ""]
    return "\n".join(parts)


def head_to_head_markdown(rows: Sequence[Mapping[str, Any]], machine: Mapping[str, Any],
                          command: str) -> str:
    """The compact head-to-head table of the benchmark README."""
    table = [[r["scenario"], r["formulation"], r["horizon"], r["solver"], _step_kind(r),
              us(r["step_time_median"]), us(r["step_time_p95"]), _throughput(r),
              us(r["solve_time_median"]), f"{r['solve_success_rate']:.1%}", r["fallbacks"],
              num(r["rmse_position"]), when(_settles(r))] for r in rows if not r.get("error")]
    header = ["scenario", "formulation", "N", "solver", "step", "step median [us]",
              "step p95 [us]", "steps/s", "solve median [us]", "QPs solved", "fallbacks",
              "RMSE [m]", "settles at [s]"]
    return "\n".join([f"Command: `{command}` ({machine['date']}, {machine['cpu']}, "
                      f"{machine['cores']} cores).", "", markdown_table(table, header)])


QPSET_HEADER = ["solver", "problems", "success", "runtime shgeom (norm.)",
                "runtime median [us]", "primal shgeom", "dual shgeom", "gap shgeom"]


def qpset_table(stats: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    """Table rows for :data:`QPSET_HEADER`."""
    return [[s["solver"], s["problems"], f"{s['success_rate']:.1%}",
             num(s["runtime_shgeom_normalized"], ".2f"), us(s["runtime_median"]),
             num(s["primal_shgeom"], ".1e"), num(s["dual_shgeom"], ".1e"),
             num(s["gap_shgeom"], ".1e")] for s in stats]


def qpset_markdown(stats: Sequence[Mapping[str, Any]], machine: Mapping[str, Any],
                   command: str, tol: float, plots: Sequence[str] = (), mode: str = "") -> str:
    """The Markdown report of a QP-set benchmark (``mode``: warm or cold, and why)."""
    from .qpset import RUNTIME_SHIFT

    parts = ["# nmpc-vpc QP-set benchmark", "", f"Command: `{command}`", "",
             *([f"Mode: {mode}.", ""] if mode else []),
             f"Success: our residuals (primal, dual, gap, multiplier signs) within "
             f"tol = {tol:g}. Shifted geometric means: runtime normalized to the fastest "
             f"solver (1.00), shift {RUNTIME_SHIFT * 1e6:g} us, failures counted at 10x the "
             "slowest runtime on the problem; residuals absolute, shift 10 tol (0: below "
             "the shift's resolution).", "",
             markdown_table(qpset_table(stats), QPSET_HEADER), ""]
    parts += [f"![{p}]({p})" for p in plots]
    parts += ["", "## Machine", "", machine_markdown(machine), ""]
    return "\n".join(parts)


# ---------------------------------------------------------------------------- plots
def _fig(title: str, size: tuple[float, float] = (7.0, 4.2)):
    from ..plots import new_figure

    return new_figure(title, size)


def horizon_figure(rows: Sequence[Mapping[str, Any]], title: str) -> Figure:
    """Median step time against the horizon, one line per solver and step (log-log, ticks
    at the horizons run)."""
    from ..plots import STYLES, legend_outside, plain_log_ticks

    fig, ax = _fig(title)
    by_solver: dict[str, list[tuple[int, float]]] = {}
    for r in rows:
        if not r.get("error") and math.isfinite(r["step_time_median"]):
            label = f"{r['solver']} ({_step_kind(r)} step)"
            by_solver.setdefault(label, []).append((r["horizon"], r["step_time_median"]))
    for i, (s, pts) in enumerate(sorted(by_solver.items())):
        pts.sort()
        ax.plot([p[0] for p in pts], [p[1] * 1e6 for p in pts], marker="o", ms=3, label=s,
                color=f"C{i}", **STYLES[i % len(STYLES)])
    ax.set_xscale("log")
    ax.set_yscale("log")
    horizons = sorted({r["horizon"] for r in rows})
    ax.set_xticks(horizons, [str(h) for h in horizons])
    ax.xaxis.set_minor_formatter(ticker.NullFormatter())
    plain_log_ticks(ax.yaxis)
    ax.set_xlabel("prediction horizon N")
    ax.set_ylabel("median step time [us]")
    legend_outside(fig)
    return fig


def tracking_figure(series: Mapping[str, Mapping[str, np.ndarray]], title: str) -> Figure:
    """Position error over time, one line per run (distinct styles: runs that track alike
    lie on each other)."""
    from ..plots import STYLES, legend_outside

    fig, ax = _fig(title)
    for i, (label, s) in enumerate(series.items()):
        if "position_error" not in s:  # a run without a planar reference
            continue
        ax.semilogy(s["time"], np.maximum(s["position_error"], 1e-7), label=label,
                    color=f"C{i}", **STYLES[i % len(STYLES)])
    ax.axhline(0.01, color="k", ls=":", lw=0.8, label="1 cm")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error [m]")
    legend_outside(fig)
    return fig


def profile_figure(taus: np.ndarray, profiles: Mapping[str, np.ndarray], title: str) -> Figure:
    """Dolan-More performance profiles."""
    from ..plots import STYLES, legend_outside, plain_log_ticks

    fig, ax = _fig(title)
    for i, (s, rho) in enumerate(sorted(profiles.items())):
        ax.step(taus, rho, where="post", label=s, color=f"C{i}", **STYLES[i % len(STYLES)])
    ax.set_xscale("log")
    plain_log_ticks(ax.xaxis)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("tau: runtime / fastest runtime on the problem")
    ax.set_ylabel("fraction of problems solved within tau")
    legend_outside(fig)
    return fig


def save_figure(fig: Figure, path: Path) -> Path:
    """Write a PNG."""
    fig.savefig(path)
    return path


def marked_section(text: str, name: str, md: str, heading: str = "", intro: str = "",
                   where: str = "the text") -> str:
    """``text`` with ``md`` between ``<!-- name:begin -->`` and ``<!-- name:end -->``;
    without the markers, with them appended under ``## heading`` (and ``intro``).

    Raises
    ------
    ValueError
        The markers are damaged (not once each, in that order): rewriting could lose
        text; ``where`` names the file in the message.
    """
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    block = f"{begin}\n{md}\n{end}"
    counts = text.count(begin), text.count(end)
    if counts == (1, 1) and text.index(begin) < text.index(end):
        start, stop = text.index(begin), text.index(end) + len(end)
        return text[:start] + block + text[stop:]
    if counts != (0, 0):  # damaged markers: touching the file could lose text
        raise ValueError(f"{where}: the markers {begin} and {end} must appear once each, in "
                         f"that order (found {counts[0]} and {counts[1]}); fix them by hand.")
    lead = f"{intro}\n\n" if intro else ""
    return text.rstrip("\n") + f"\n\n## {heading or name}\n\n{lead}{block}\n"


def update_marked_section(path: Path, name: str, md: str, heading: str = "",
                          intro: str = "") -> None:
    """:func:`marked_section` on the file ``path``, rewritten in place."""
    text = path.read_text(encoding="utf-8")
    path.write_text(marked_section(text, name, md, heading, intro, where=str(path)),
                    encoding="utf-8")
