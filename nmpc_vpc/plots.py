"""Matplotlib figures of closed-loop runs, in the layout of the paper's Figs. 4-19.

Figures are built with the object-oriented API (``matplotlib.figure.Figure``), so this
module never selects a backend: saving works headless, and notebooks display the
returned figures. Every title says what was run (model, reference, formulation, solver,
horizons, weights); the paper's figure number appears only for a run of the paper's
set-up (``meta["paper_setup"]``, see :meth:`nmpc_vpc.scenarios.Scenario.is_paper_setup`).
Series that coincide get distinct line styles and say so in the legend ("identical to
..."), legends sit outside the axes, a path much longer than wide is not drawn to scale
(and says so), and an error plot of a long run gets a second panel on its first seconds.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from matplotlib import ticker
from matplotlib.figure import Figure


class SimResult(Protocol):
    """What the figures read of a closed-loop run: the arrays and metadata of
    :class:`nmpc_vpc.SimResult` (which the simulator returns)."""

    time: np.ndarray
    state: np.ndarray
    input: np.ndarray
    reference: np.ndarray | None
    reference_input: np.ndarray | None
    error: np.ndarray | None
    success: np.ndarray
    qp_iterations: np.ndarray
    output: np.ndarray | None
    output_reference: np.ndarray | None
    limits: dict[str, Any]
    meta: dict[str, Any]

    @property
    def constraint_margins(self) -> Any: ...


DPI = 100
SIZE = (6.0, 4.0)
#: A run longer than this (seconds) gets a second panel on its first seconds.
ZOOM_LONGER_THAN = 30.0
#: A path whose extents differ by more than this factor is not drawn to scale.
ELONGATION_LIMIT = 4.0
#: Line styles of overlaid runs, in order: drawn first thick, then thinner and broken, so
#: that a series lying on another stays visible.
STYLES = ({"ls": "-", "lw": 2.6, "alpha": 0.55}, {"ls": "--", "lw": 1.6},
          {"ls": ":", "lw": 2.0}, {"ls": "-.", "lw": 1.1}, {"ls": (0, (1, 3)), "lw": 1.4},
          {"ls": (0, (5, 2, 1, 2)), "lw": 1.0})
_FORMULATIONS = {"paper": "paper QP (eqs. 18-26)", "ltv": "ltv (exact condensing)",
                 "rti": "rti (real-time iteration)"}


class NotebookFigure(Figure):
    """A matplotlib ``Figure`` that notebooks show as an image.

    The figures here are made without pyplot (no backend, so they save headless), and
    a bare ``Figure`` displays in Jupyter as the text ``<Figure size ...>``; this one
    renders itself as PNG (``_repr_png_``), so ``display(fig)`` or a cell ending in the
    figure shows the picture.
    """

    def _repr_png_(self) -> bytes:
        import io

        buf = io.BytesIO()
        self.savefig(buf, format="png")
        return buf.getvalue()


def new_figure(title: str | None = None, size: tuple[float, float] = SIZE
               ) -> tuple[NotebookFigure, Any]:
    """A figure with one grid axes (and a title): the house style of every plot here."""
    fig = NotebookFigure(figsize=size, dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    if title is not None:
        set_title(fig, title)
    ax.grid(True, alpha=0.3)
    return fig, ax


def plain_log_ticks(axis: Any) -> None:
    """Label a log axis with plain numbers ("3", "20", "0.5"), never "3x10^0"."""
    axis.set_major_formatter(ticker.FuncFormatter(_plain))
    axis.set_minor_formatter(ticker.FuncFormatter(
        lambda v, pos: _plain(v, pos) if _decades(axis) < 1.2 else ""))


def _plain(value: float, _pos: Any = None) -> str:
    return f"{value:g}" if 1e-3 <= abs(value) < 1e5 or value == 0 else f"{value:.0e}"


def _decades(axis: Any) -> float:
    lo, hi = sorted(axis.get_view_interval())
    return float(np.log10(hi / lo)) if lo > 0 and hi > 0 else np.inf


def _chars(fig: Figure) -> int:
    """About how many characters of 8-10 pt text fit across the figure."""
    return int(fig.get_figwidth() * 14)


def set_title(fig: Figure, title: str) -> None:
    """The figure's title, each line wrapped to the figure's width."""
    import textwrap

    lines = [w for line in title.splitlines()
             for w in textwrap.wrap(line, _chars(fig), break_on_hyphens=False) or [""]]
    fig.suptitle("\n".join(lines), fontsize=10)


def legend_outside(fig: Figure, axes: Any = None, ncols: int | None = None) -> None:
    """One legend for the figure, outside the axes (never over the data): below them, in
    as many columns (at most ``ncols``) as fit across the figure."""
    axes = fig.axes if axes is None else np.atleast_1d(axes)
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if not handles:
        return
    for n in sorted({ncols or min(len(labels), 3), 2, 1}, reverse=True):
        legend = fig.legend(handles, labels, loc="outside lower center", fontsize=8,
                            frameon=False, ncols=n)
        fig.draw_without_rendering()
        if legend.get_window_extent().width <= fig.bbox.width or n == 1:
            return
        legend.remove()


# ------------------------------------------------------------------------ titles, names
def describe(meta: Mapping[str, Any]) -> str:
    """What was run, in one line: model and reference, formulation, solver, horizons,
    weights and terminal cost."""
    what = (f"{str(meta.get('model', '?')).replace('_', ' ')} on {meta.get('reference')}"
            if meta.get("reference") else f"problem {meta.get('problem', '?')}")
    parts = [what,
             _FORMULATIONS.get(meta.get("formulation"), str(meta.get("formulation", "?"))),
             str(meta.get("solver", "?")),
             f"N = {meta.get('horizon', '?')}, Nu = {meta.get('control_horizon', '?')}"]
    if meta.get("tuning"):
        parts.append(f"{meta['tuning']} weights")
    if meta.get("terminal_cost"):
        parts.append(f"{meta['terminal_cost']} terminal cost")
    return " | ".join(parts)


def paper_figure(meta: Mapping[str, Any], key: str) -> str:
    """"paper Fig. N" (as the scenario cites it) for a run of the paper's set-up, or ""."""
    num = meta.get("figures", {}).get(key) if meta.get("paper_setup") else None
    return (meta.get("figure_note") or "paper Fig. {num}").format(num=num) if num else ""


def run_title(results: Sequence[SimResult], what: str, key: str) -> str:
    """``what`` (with the paper's figure, where the runs are its set-up) over what ran."""
    metas = [r.meta for r in results]
    cite = paper_figure(metas[0], key) if all(m.get("paper_setup") for m in metas) else ""
    if len(metas) == 1:
        desc = describe(metas[0])
    else:  # what the runs share; the legend names what differs
        shared = [p for p in describe(metas[0]).split(" | ")
                  if all(p in describe(m).split(" | ") for m in metas[1:])]
        desc = " | ".join(shared) + " | solvers: see the legend"
    return f"{what}{f' ({cite})' if cite else ''}\n{desc}"


def file_prefix(meta: Mapping[str, Any]) -> str:
    """``scenario_formulation_solver`` (a run without a scenario: ``model-reference``, or
    the problem's name)."""
    scenario = meta.get("scenario")
    if not scenario or scenario == "custom":
        scenario = (f"{meta.get('model', 'model')}-{meta.get('reference')}"
                    if meta.get("reference") else str(meta.get("problem") or "problem"))
    text = f"{scenario}_{meta.get('formulation')}_{meta.get('solver')}"
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in text)


# ------------------------------------------------------------------------ series
def _label(r: SimResult, count: int) -> str:
    return str(r.meta.get("solver")) if count > 1 else "robot"


def _overlaid(ax: Any, results: Sequence[SimResult], values: Callable, steps: bool = False
              ) -> None:
    """One line per run, each in its own style; a run that coincides with an earlier one
    (:func:`twins`) says so ("identical to ...") instead of hiding under it."""
    same = twins(results)
    for i, r in enumerate(results):
        t, y = values(r)
        label = _label(r, len(results))
        if i in same:
            label += f" (identical to {_label(results[same[i]], len(results))})"
        style = STYLES[i % len(STYLES)] if len(results) > 1 else {"ls": "-", "lw": 1.3}
        if steps:
            ax.step(t, y, where="post", color=f"C{i}", label=label, **style)
        else:
            ax.plot(t, y, color=f"C{i}", label=label, **style)


def twins(results: Sequence[SimResult], rel: float = 1e-3) -> dict[int, int]:
    """``{i: j}`` for each run ``i`` whose states coincide with an earlier run ``j``'s to
    within ``rel`` of the path's extent (indistinguishable in a figure)."""
    out: dict[int, int] = {}
    for i, r in enumerate(results):
        for j in range(i):
            a, b = np.asarray(r.state), np.asarray(results[j].state)
            if a.shape != b.shape or j in out:
                continue
            extent = max(float(np.max(np.ptp(b[:, :2], axis=0))), 1e-9)
            if float(np.max(np.abs(a - b), initial=0.0)) <= rel * extent:
                out[i] = j
                break
    return out


def _zoom(results: Sequence[SimResult]) -> float | None:
    """The first seconds to show in a second panel (None: the run is short enough)."""
    end = max(float(r.time[-1]) for r in results)
    if end <= ZOOM_LONGER_THAN:
        return None
    transient = float(results[0].meta.get("transient", 10.0))
    return min(max(5.0, transient / 2), end / 4)


def _time_panels(fig: Figure, results: Sequence[SimResult], rows: int = 1,
                 sharex: bool = True) -> np.ndarray:
    """Axes ``[row, column]``: one column, or two (the first seconds, then the whole run)
    for a long run."""
    zoom = _zoom(results)
    cols = 1 if zoom is None else 2
    axes = np.atleast_2d(fig.subplots(rows, cols, squeeze=False,
                                      width_ratios=None if cols == 1 else [1, 2]))
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    if zoom is not None:
        for ax in axes[:, 0]:
            ax.set_xlim(0.0, zoom)
        axes[0, 0].set_title(f"the first {zoom:g} s", fontsize=9)
        axes[0, 1].set_title("the whole run", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if sharex and rows > 1:
        for col in range(cols):
            for ax in axes[:-1, col]:
                ax.sharex(axes[-1, col])
                ax.tick_params(labelbottom=False)
    return axes


def _autoscale_to_view(ax: Any) -> None:
    """Fit the y-axis to the data inside the x-limits (a zoomed panel)."""
    lo, hi = ax.get_xlim()
    ys = []
    for line in ax.get_lines():
        x, y = (np.asarray(a, dtype=float) for a in line.get_data())
        inside = (x >= lo) & (x <= hi)
        ys.append(y[inside] if x.shape == y.shape else y)
    ys = [y for y in ys if y.size]
    if ys:
        y = np.concatenate(ys)
        y = y[np.isfinite(y)]
        if y.size:
            pad = 0.05 * (float(y.max() - y.min()) or 1.0)
            ax.set_ylim(float(y.min()) - pad, float(y.max()) + pad)


def series_figure(results: Sequence[SimResult], title: str, ylabel: str, values: Callable,
                  ref: tuple[np.ndarray, np.ndarray] | None = None,
                  ref_label: str = "reference", steps: bool = False) -> Figure:
    """A quantity over time for each run (and its reference), with a panel on the first
    seconds of a long run."""
    fig = NotebookFigure(figsize=(9.0, 4.0) if _zoom(results) else SIZE, dpi=DPI,
                         layout="constrained")
    set_title(fig, title)
    axes = _time_panels(fig, results)
    for ax in axes[0]:
        if ref is not None:
            ax.plot(*ref, "k--", lw=1.0, label=ref_label)
        _overlaid(ax, results, values, steps=steps)
        ax.set_ylabel(ylabel)
    if axes.shape[1] == 2:
        _autoscale_to_view(axes[0, 0])
    legend_outside(fig)
    return fig


def error_figure(results: Sequence[SimResult], title: str) -> Figure:
    """Position errors ``x_e``, ``y_e`` in the robot frame (eq. 3) over time: one panel
    for one run; a row per component for several; a first-seconds column when long."""
    long = _zoom(results) is not None
    rows = 1 if len(results) == 1 else 2
    fig = NotebookFigure(figsize=(9.0 if long else 6.0, 4.0 if rows == 1 else 6.0), dpi=DPI,
                         layout="constrained")
    set_title(fig, title)
    axes = _time_panels(fig, results, rows=rows)
    for col in range(axes.shape[1]):
        if rows == 1:
            ax, r = axes[0, col], results[0]
            for j, name in enumerate(("x_e (along the heading)", "y_e (across it)")):
                ax.plot(r.time, r.error[:, j], color=f"C{j}", lw=1.3, label=name)
            ax.set_ylabel("error [m]")
        else:
            for j, name in enumerate(("x_e [m] (along)", "y_e [m] (across)")):
                ax = axes[j, col]
                _overlaid(ax, results, lambda r, j=j: (r.time, r.error[:, j]))
                ax.set_ylabel(name)
        for ax in axes[:, col]:
            ax.axhline(0.0, color="k", lw=0.5)
    if long:
        for ax in axes[:, 0]:
            _autoscale_to_view(ax)
    legend_outside(fig, axes[:, -1], ncols=min(len(results), 4) if rows > 1 else 2)
    return fig


def path_figure(results: Sequence[SimResult], title: str) -> Figure:
    """Planar path of each result against the (first result's) reference; to scale
    unless the path is much longer than wide (then the y-axis says so)."""
    ref = results[0].reference
    xs = np.concatenate([ref[:, 0], *(r.state[:, 0] for r in results)])
    ys = np.concatenate([ref[:, 1], *(r.state[:, 1] for r in results)])
    wx, wy = float(np.ptp(xs)) or 1.0, float(np.ptp(ys)) or 1.0
    elongated = max(wx, wy) / min(wx, wy) > ELONGATION_LIMIT
    size = (9.0, 4.0) if elongated and wx > wy else SIZE
    fig, ax = new_figure(title, size)
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.0, label="reference")
    _overlaid(ax, results, lambda r: (r.state[:, 0], r.state[:, 1]))
    ax.plot(results[0].state[0, 0], results[0].state[0, 1], "o", ms=4, color="C3",
            label="start")
    _obstacles(ax, results[0])
    ax.set_xlabel("x [m]")
    if elongated:
        ax.set_ylabel(f"y [m] (not to scale: {wx / wy:.0f} x stretched)" if wx > wy
                      else "y [m]")
        if wy > wx:
            ax.set_xlabel(f"x [m] (not to scale: {wy / wx:.0f} x stretched)")
    else:
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
    legend_outside(fig, ncols=min(len(results) + 2, 4))
    return fig


def _obstacles(ax: Any, r: SimResult) -> None:
    """The run's obstacles (``meta["obstacles"]``): a disc of the least distance; a
    moving one at five times, each with the robot's position then, in the same shade."""
    from matplotlib.patches import Circle

    for i, o in enumerate(r.meta.get("obstacles") or []):
        moving = any(o.get("velocity", (0, 0))) and o.get("frequency", 0)
        times = np.linspace(r.time[0], r.time[-1], 5) if moving else [r.time[0]]
        for j, t in enumerate(times):
            swing = np.sin(o.get("frequency", 0.0) * (t - o.get("phase", 0.0)))
            c = np.asarray(o["centre"]) + np.asarray(o.get("velocity", (0, 0))) * swing
            shade = 0.15 + 0.6 * j / max(len(times) - 1, 1)
            label = (f"obstacle {i}" + (" (moving; robot at the same times)" if moving
                                         else "")) if j == 0 else None
            ax.add_patch(Circle(c, o["radius"], color="C3" if not moving else "C4",
                                alpha=shade if moving else 0.35, label=label, lw=0))
            if moving:
                k = int(np.argmin(np.abs(r.time - t)))
                ax.plot(r.state[k, 0], r.state[k, 1], "o", ms=3, color="C4", alpha=shade)


def steps_figure(results: Sequence[SimResult], title: str) -> Figure:
    """Solver iterations (network steps) per QP along each closed loop, log scale."""
    fig = NotebookFigure(figsize=(9.0, 4.0) if _zoom(results) else (7.0, 4.0), dpi=DPI,
                         layout="constrained")
    set_title(fig, title)
    axes = _time_panels(fig, results)
    for ax in axes[0]:
        for i, r in enumerate(results):
            rate = float(np.mean(r.success))
            ax.plot(r.time[:-1], np.maximum(r.qp_iterations, 1),
                    color=f"C{i}", label=f"{r.meta.get('solver')} ({rate:.0%} of QPs solved)",
                    **STYLES[i % len(STYLES)])
        ax.set_yscale("log")
        plain_log_ticks(ax.yaxis)
        ax.set_ylabel("iterations per QP")
    legend_outside(fig, ncols=2)
    return fig


# ------------------------------------------------------------------------ figure sets
def paper_figures(result: SimResult, out_dir: str | Path | None = None,
                  prefix: str | None = None) -> dict[str, Figure | Path]:
    """The six figures of one run, as the paper shows them for its scenarios.

    Path vs reference, heading vs reference, each input vs its reference (keys: the
    model's input names, ``"v"`` and ``"omega"`` for the paper's robot), position errors
    ``x_e, y_e`` and heading error ``theta_e`` over time (Figs. 4-9 for the circle,
    10-15 for the figure 8, where the run is the paper's set-up).

    Parameters
    ----------
    result : SimResult
    out_dir : path, optional
        Write PNG files there and return their paths instead of the figures.
    prefix : str, optional
        File-name prefix (default: :func:`file_prefix`, scenario, formulation and solver).
    """
    r = result
    t, tu = r.time, r.time[:-1]
    names = list(r.meta.get("input_names") or ["v", "omega"])
    figs: dict[str, Figure] = {
        "path": path_figure([r], run_title([r], "Path and reference", "path")),
        "heading": series_figure([r], run_title([r], "Heading and reference", "heading"),
                                 "theta [rad]", lambda x: (x.time, np.unwrap(x.state[:, 2])),
                                 ref=(t, np.unwrap(r.reference[:, 2]))),
    }
    for i, name in enumerate(names[:r.input.shape[1]]):
        key = "".join(c if c.isalnum() or c in "-_" else "-" for c in name)
        figs[key] = series_figure(
            [r], run_title([r], f"Input {name} and its reference input", key),
            _input_label(r, i), lambda x, i=i: (tu, x.input[:, i]),
            ref=(t, r.reference_input[:, i]), ref_label="reference input", steps=True)
    figs["position_error"] = error_figure(
        [r], run_title([r], "Position error in the robot frame (eq. 3)", "position_error"))
    figs["heading_error"] = series_figure(
        [r], run_title([r], "Heading error", "heading_error"), "theta_e [rad]",
        lambda x: (x.time, x.error[:, 2]))
    return save_figures(figs, out_dir, prefix or file_prefix(r.meta))


def _grid(fig: Figure, n: int, cols: int = 2) -> list[Any]:
    """``n`` axes in rows of ``cols``, sharing the time axis."""
    cols = max(1, min(cols, n))
    rows = -(-n // cols)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True).ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax in axes[:n]:
        ax.grid(True, alpha=0.3)
    for ax in axes[max(0, n - cols):n]:
        ax.set_xlabel("t [s]")
    return list(axes[:n])


def outputs_figure(r: SimResult, title: str) -> Figure:
    """Each output of a Problem's run against its reference, one panel per output."""
    names = list(r.meta.get("output_names") or [])
    ny = r.output.shape[1]
    names += [f"y{i}" for i in range(len(names), ny)]
    fig = NotebookFigure(figsize=(9.0, 1.6 + 1.5 * -(-ny // 3)), dpi=DPI, layout="constrained")
    set_title(fig, title)
    t = r.time[:-1]
    for i, ax in enumerate(_grid(fig, ny, 3)):
        ax.plot(t, r.output_reference[:, i], "k--", lw=1.0, label="reference" if i == 0
                else None)
        ax.plot(t, r.output[:, i], color="C0", lw=1.3, label="output" if i == 0 else None)
        ax.set_ylabel(names[i], fontsize=8)
    legend_outside(fig, ncols=2)
    return fig


def inputs_figure(r: SimResult, title: str) -> Figure:
    """Each input over time (held over the step) with its bounds."""
    nu = r.input.shape[1]
    fig = NotebookFigure(figsize=(9.0, 1.6 + 1.6 * -(-nu // 2)), dpi=DPI, layout="constrained")
    set_title(fig, title)
    lim = r.limits or {}
    for i, ax in enumerate(_grid(fig, nu, 2)):
        ax.step(r.time[:-1], r.input[:, i], where="post", color="C0", lw=1.3,
                label="input" if i == 0 else None)
        for key, style in (("w_lb", ":"), ("w_ub", ":")):
            b = lim.get(key)
            if b is not None and np.isfinite(b[i]) and r.meta.get("formulation") != "paper":
                ax.axhline(float(b[i]), color="C3", ls=style, lw=1.0,
                           label="bounds" if i == 0 and key == "w_lb" else None)
        ax.set_ylabel(_input_label(r, i), fontsize=8)
    legend_outside(fig, ncols=2)
    return fig


def margins_figure(r: SimResult, title: str) -> Figure | None:
    """The least margin of each constraint group to its bounds over the run, one panel
    each (below zero, shaded: violated, or a soft constraint's slack in use); None when
    the run recorded no margins."""
    m = r.constraint_margins
    if m is None:
        return None
    groups = [j for j in range(len(m.names)) if np.isfinite(m.values[:, j]).any()]
    if not groups:
        return None
    fig = NotebookFigure(figsize=(9.0, 1.6 + 1.5 * -(-len(groups) // 2)), dpi=DPI,
                         layout="constrained")
    set_title(fig, title)
    t = r.time[:-1]
    seen: set[str] = set()
    for ax, j in zip(_grid(fig, len(groups), 2), groups, strict=True):
        v = m.values[:, j]
        kind = "soft" if m.soft[j] else "hard"
        ax.plot(t, v, color="C1" if m.soft[j] else "C0", lw=1.2,
                label=None if kind in seen else f"least margin ({kind})")
        ax.axhline(0.0, color="k", lw=0.6, label=None if seen else "the bound")
        ax.fill_between(t, np.minimum(v, 0.0), 0.0, where=v < 0, color="C3", alpha=0.4,
                        label=None if "below" in seen else "beyond the bound")
        seen.update((kind, "below"))
        ax.set_ylabel("margin", fontsize=8)
        least = np.nanmin(v)
        ax.set_title(f"{m.names[j]} ({'soft' if m.soft[j] else 'hard'}; least {least:.3g})",
                     fontsize=8)
        if np.nanmax(v) > 0 and least >= 0:  # show the approach to the bound
            ax.set_yscale("symlog", linthresh=max(1e-6, 1e-3 * float(np.nanmax(v))))
    legend_outside(fig, ncols=4)
    return fig


def problem_figures(result: SimResult, out_dir: str | Path | None = None,
                    prefix: str | None = None) -> dict[str, Figure | Path]:
    """The figures of a Problem's run: outputs against their reference, inputs with
    their bounds, constraint margins; the path (obstacles drawn) when the problem tracks
    a planar reference (``result.reference``)."""
    r = result
    figs: dict[str, Figure] = {}
    if r.reference is not None:
        figs["path"] = path_figure([r], run_title([r], "Path and reference", "path"))
    figs["outputs"] = outputs_figure(r, run_title([r], "Outputs and their reference",
                                                  "outputs"))
    figs["inputs"] = inputs_figure(r, run_title([r], "Inputs and their bounds", "inputs"))
    margins = margins_figure(r, run_title([r], "Constraint margins (below 0: violated, "
                                               "or a soft constraint's slack in use)",
                                          "margins"))
    if margins is not None:
        figs["margins"] = margins
    return save_figures(figs, out_dir, prefix or file_prefix(r.meta))


def run_figures(result: SimResult, out_dir: str | Path | None = None,
                prefix: str | None = None) -> dict[str, Figure | Path]:
    """The figures of one run: the paper's for planar tracking (:func:`paper_figures`),
    with the constraint margins when the run had constraints beyond its input limits;
    :func:`problem_figures` for any other Problem."""
    r = result
    if r.error is None:
        return problem_figures(r, out_dir, prefix)
    figs = paper_figures(r, out_dir, prefix)
    m = r.constraint_margins
    if m is not None and any(n not in ("input bounds", "increment bounds", "input rows")
                             for n in m.names):
        margins = margins_figure(r, run_title([r], "Constraint margins (below 0: violated, "
                                                   "or a soft constraint's slack in use)",
                                              "margins"))
        if margins is not None:
            figs.update(save_figures({"margins": margins}, out_dir,
                                     prefix or file_prefix(r.meta)))
    return figs


def _input_label(r: SimResult, i: int) -> str:
    names = r.meta.get("input_names") or ["v", "omega"]
    units = r.meta.get("input_units") or ["m/s", "rad/s"]
    return f"{names[i]} [{units[i]}]"


def comparison_figures(results: Sequence[SimResult], out_dir: str | Path | None = None,
                       prefix: str = "comparison") -> dict[str, Figure | Path]:
    """Runs of one scenario with different solvers overlaid (path, ``x_e`` and ``y_e``,
    ``theta_e``), as the paper's Figs. 16-18 compare VPCDNN with the gradient network on
    the figure 8 (those numbers in the titles where the runs are the paper's set-up)."""
    figs = {
        "path": path_figure(results, run_title(results, "Paths", "comparison_path")),
        "position_error": error_figure(
            results, run_title(results, "Position errors in the robot frame",
                               "comparison_position_error")),
        "heading_error": series_figure(
            results, run_title(results, "Heading errors", "comparison_heading_error"),
            "theta_e [rad]", lambda x: (x.time, x.error[:, 2])),
    }
    return save_figures(figs, out_dir, prefix)


def timing_figure(samples: Mapping[str, np.ndarray], title: str = "Per-step time") -> Figure:
    """Box plots of per-step times (seconds) per label, in microseconds on a log scale
    (box: quartiles, whiskers: 5th to 95th percentile). Say in the labels which step each
    ran (compiled or Python): their times are not comparable as solver times."""
    fig, ax = new_figure(title, (max(6.0, 0.7 * len(samples) + 2), 4.4))
    labels = list(samples)
    ax.boxplot([np.asarray(samples[k]) * 1e6 for k in labels], whis=(5, 95),
               showfliers=False)
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=35, ha="right", fontsize=7)
    ax.set_ylabel("time per control step [us]\n(box: quartiles, whiskers: p5-p95)", fontsize=8)
    ax.set_yscale("log")
    plain_log_ticks(ax.yaxis)
    return fig


def save_figures(figs: dict[str, Figure], out_dir: str | Path | None, prefix: str
                 ) -> dict[str, Figure | Path]:
    """The figures (``out_dir`` None), or written there as ``{prefix}_{key}.png`` and
    their paths."""
    if out_dir is None:
        return dict(figs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Figure | Path] = {}
    for key, fig in figs.items():
        path = out / f"{prefix}_{key}.png"
        fig.savefig(path)
        paths[key] = path
    return paths
