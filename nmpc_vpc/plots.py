"""Matplotlib figures reproducing the paper's (Figs. 4-19), from SimResults.

Figures are built with the object-oriented API (``matplotlib.figure.Figure``), so this
module never selects a backend: saving works headless, and notebooks display the
returned figures. Each figure is titled with the paper figure it corresponds to (the
paper's own images are not available, only its text).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from matplotlib.figure import Figure


class SimResult(Protocol):
    """What the figures read of a closed-loop run: the arrays and metadata of
    :class:`nmpc_vpc.SimResult` (which the simulator returns)."""

    time: np.ndarray
    state: np.ndarray
    input: np.ndarray
    reference: np.ndarray
    reference_input: np.ndarray
    error: np.ndarray
    meta: dict[str, Any]

DPI = 100
SIZE = (6.0, 4.0)
_PAPER_TITLES = {
    "path": "Tracking result of {shape} trajectory",
    "heading": "Tracking result of orientation angle",
    "v": "Linear velocity of mobile robot",
    "omega": "Angular velocity of mobile robot",
    "position_error": "Tracking error in Cartesian space",
    "heading_error": "Tracking error of orientation angle",
}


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
               ) -> tuple[NotebookFigure, object]:
    """A figure with one grid axes (and a title): the house style of every plot here."""
    fig = NotebookFigure(figsize=size, dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    if title is not None:
        ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    return fig, ax


def _figure(title: str) -> tuple[Figure, object]:
    return new_figure(title)


def _title(result: SimResult, key: str) -> str:
    num = result.meta.get("figures", {}).get(key)
    shape = {"circle": "circle-shape", "figure8": "'8'-shape"}.get(
        result.meta.get("reference", ""), result.meta.get("reference", "reference"))
    base = _PAPER_TITLES.get(key, key).format(shape=shape)
    return f"Fig. {num} (paper): {base}" if num else base


def path_figure(results: Sequence[SimResult], title: str) -> Figure:
    """Planar path of each result against the (first result's) reference."""
    fig, ax = _figure(title)
    ref = results[0].reference
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference")
    for r in results:
        ax.plot(r.state[:, 0], r.state[:, 1], lw=1.2, label=_label(r, len(results)))
    ax.plot(results[0].state[0, 0], results[0].state[0, 1], "o", ms=4, color="C3",
            label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    return fig


def _label(r: SimResult, count: int) -> str:
    return f"{r.meta.get('solver')} ({r.meta.get('formulation')})" if count > 1 else "robot"


def _series(results: Sequence[SimResult], title: str, ylabel: str, values, ref=None,
            ref_label: str = "reference", steps: bool = False) -> Figure:
    fig, ax = _figure(title)
    if ref is not None:
        t0, y0 = ref
        ax.plot(t0, y0, "k--", lw=1.2, label=ref_label)
    for r in results:
        t, y = values(r)
        if steps:
            ax.step(t, y, where="post", lw=1.2, label=_label(r, len(results)))
        else:
            ax.plot(t, y, lw=1.2, label=_label(r, len(results)))
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    return fig


def paper_figures(result: SimResult, out_dir: str | Path | None = None,
                  prefix: str | None = None) -> dict[str, Figure | Path]:
    """The six figures of one run, as the paper shows them for its scenarios.

    Path vs reference, heading vs reference, ``v`` and ``omega`` vs their references,
    position errors ``x_e, y_e`` and heading error ``theta_e`` over time (Figs. 4-9 for
    the circle, 10-15 for the figure 8).

    Parameters
    ----------
    result : SimResult
    out_dir : path, optional
        Write PNG files there and return their paths instead of the figures.
    prefix : str, optional
        File-name prefix (default: scenario, formulation and solver).
    """
    r = result
    t, tu = r.time, r.time[:-1]
    figs: dict[str, Figure] = {
        "path": path_figure([r], _title(r, "path")),
        "heading": _series([r], _title(r, "heading"), "theta [rad]",
                           lambda x: (x.time, np.unwrap(x.state[:, 2])),
                           ref=(t, np.unwrap(r.reference[:, 2]))),
        "v": _series([r], _title(r, "v"), _input_label(r, 0), lambda x: (tu, x.input[:, 0]),
                     ref=(t, r.reference_input[:, 0]), steps=True),
        "omega": _series([r], _title(r, "omega"), _input_label(r, 1),
                         lambda x: (tu, x.input[:, 1]), ref=(t, r.reference_input[:, 1]),
                         steps=True),
        "position_error": _errors([r], _title(r, "position_error")),
        "heading_error": _series([r], _title(r, "heading_error"), "theta_e [rad]",
                                 lambda x: (x.time, x.error[:, 2])),
    }
    return _save(figs, out_dir, prefix or _prefix(r))


def _input_label(r: SimResult, i: int) -> str:
    names = r.meta.get("input_names") or ["v", "omega"]
    units = r.meta.get("input_units") or ["m/s", "rad/s"]
    return f"{names[i]} [{units[i]}]"


def _errors(results: Sequence[SimResult], title: str) -> Figure:
    fig, ax = _figure(title)
    for i, r in enumerate(results):
        tag = f" {_label(r, len(results))}" if len(results) > 1 else ""
        ax.plot(r.time, r.error[:, 0], lw=1.2, color=f"C{2 * i}", label=f"x_e{tag}")
        ax.plot(r.time, r.error[:, 1], lw=1.2, color=f"C{2 * i + 1}", ls="-" if i == 0
                else "--", label=f"y_e{tag}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("error [m]")
    ax.legend(fontsize=8)
    return fig


def comparison_figures(results: Sequence[SimResult], out_dir: str | Path | None = None,
                       prefix: str = "comparison", numbers: Sequence[int] = (16, 17, 18)
                       ) -> dict[str, Figure | Path]:
    """Runs of one scenario with different solvers overlaid, as the paper's Figs. 16-18
    compare VPCDNN with the gradient network on the figure 8 (path, x_e and y_e, theta_e).
    """
    n16, n17, n18 = numbers
    figs = {
        "path": path_figure(results, f"Fig. {n16} (paper): Comparison results of '8'-shape"),
        "position_error": _errors(results, f"Fig. {n17} (paper): Comparison of X_e, Y_e "
                                  "errors"),
        "heading_error": _series(results, f"Fig. {n18} (paper): Comparison of theta_e "
                                 "error", "theta_e [rad]", lambda x: (x.time, x.error[:, 2])),
    }
    return _save(figs, out_dir, prefix)


def timing_figure(samples: Mapping[str, np.ndarray], title: str = "Per-step time") -> Figure:
    """Box plots of per-step times (seconds) per label, in microseconds on a log scale
    (box: quartiles, whiskers: 5th to 95th percentile)."""
    fig, ax = new_figure(title, (max(6.0, 0.6 * len(samples) + 2), 4.2))
    labels = list(samples)
    ax.boxplot([np.asarray(samples[k]) * 1e6 for k in labels], whis=(5, 95),
               showfliers=False)
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=35, ha="right", fontsize=7)
    ax.set_ylabel("time per control step [us] (box: quartiles, whiskers: p5-p95)", fontsize=8)
    ax.set_yscale("log")
    return fig


def _prefix(r: SimResult) -> str:
    m = r.meta
    return f"{m.get('scenario')}_{m.get('formulation')}_{m.get('solver')}".replace(":", "-")


def _save(figs: dict[str, Figure], out_dir: str | Path | None, prefix: str
          ) -> dict[str, Figure | Path]:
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
