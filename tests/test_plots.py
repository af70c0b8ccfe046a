"""Figures say what was run and show every series: titles, file names, styles, legends,
scales and tick labels."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc.bench.report import horizon_figure
from nmpc_vpc.plots import comparison_figures, timing_figure, twins


def titles(figs) -> dict[str, str]:
    return {k: f.get_suptitle() for k, f in figs.items()}


def tick_texts(fig) -> list[str]:
    fig.draw_without_rendering()
    return [t.get_text() for ax in fig.axes for axis in (ax.xaxis, ax.yaxis)
            for t in axis.get_ticklabels(minor=False) + axis.get_ticklabels(minor=True)]


@pytest.fixture(scope="module")
def circle():
    sc = nv.scenarios.paper_circle(duration=2.0)
    return {s: nv.simulate(sc, solver=s, formulation="paper") for s in ("daqp", "vpcdnn")}


def test_the_paper_figure_number_only_for_the_paper_setup(circle):
    paper = titles(circle["daqp"].plot())
    assert "(paper Fig. 4)" in paper["path"] and "(paper Fig. 8)" in paper["position_error"]
    tuned = nv.simulate(nv.scenarios.paper_figure8(duration=2.0, tuning="tuned"),
                        formulation="ltv")
    other = nv.simulate(nv.scenarios.paper_circle(duration=2.0), formulation="paper",
                        horizon=5)
    for res in (tuned, other):
        assert not any("Fig." in t for t in titles(res.plot()).values())
    text = titles(tuned.plot())["path"]
    assert "ltv" in text and "daqp" in text and "tuned weights" in text
    assert "riccati terminal cost" in text and "differential drive on figure8" in text


def test_titles_and_names_follow_the_model(tmp_path):
    bike = nv.simulate(nv.scenarios.sinusoid_bicycle(duration=2.0))
    figs = titles(bike.plot())
    assert set(figs) == {"path", "heading", "v", "delta", "position_error", "heading_error"}
    assert figs["delta"].startswith("Input delta") and "Angular velocity" not in figs["delta"]
    assert "robot frame" in figs["position_error"] and "Cartesian" not in figs["position_error"]
    assert "(in place of paper Fig. 19, CarSim)" in figs["path"]
    sc = nv.scenarios.sinusoid_bicycle(duration=1.0)
    ctrl = nv.NMPC(sc.model, sc.reference, **sc.controller)
    custom = nv.simulate(controller=ctrl, x0=sc.x0, duration=1.0)
    names = {p.name for p in custom.plot(tmp_path).values()}
    assert "kinematic_bicycle-sinusoid_rti_daqp_path.png" in names
    assert not any(n.startswith("custom") for n in names)


def test_overlapping_runs_get_distinct_styles_and_a_note(circle):
    runs = [circle["daqp"], circle["vpcdnn"]]
    assert twins(runs) == {1: 0}
    figs = comparison_figures(runs)
    ax = figs["path"].axes[0]
    lines = [ln for ln in ax.get_lines() if ln.get_label() in ("daqp", "vpcdnn (identical "
                                                                "to daqp)")]
    assert len(lines) == 2
    assert lines[0].get_linestyle() != lines[1].get_linestyle()
    assert lines[0].get_linewidth() != lines[1].get_linewidth()


def test_legends_are_outside_the_axes(circle):
    figs = {**circle["daqp"].plot(), **comparison_figures(list(circle.values()))}
    for key, fig in figs.items():
        fig.draw_without_rendering()
        assert all(ax.get_legend() is None for ax in fig.axes), key
        assert len(fig.legends) == 1, key
        box = fig.legends[0].get_window_extent()
        assert box.width <= fig.bbox.width + 1, key  # not cut off
        for ax in fig.axes:
            assert not box.overlaps(ax.get_window_extent()), key


def test_an_elongated_path_is_not_drawn_to_scale():
    bike = nv.simulate(nv.scenarios.sinusoid_bicycle())  # 80 m long, +-2 m wide
    ax = bike.plot()["path"].axes[0]
    lo, hi = ax.get_ylim()
    assert -4 < lo and hi < 4 and "not to scale" in ax.get_ylabel()
    circle = nv.simulate(nv.scenarios.paper_circle(duration=5.0))
    assert circle.plot()["path"].axes[0].get_aspect() == 1.0  # to scale


def test_a_long_error_plot_has_a_panel_on_its_first_seconds():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = nv.simulate(nv.scenarios.paper_figure8(duration=40.0), formulation="paper")
    fig = res.plot()["position_error"]
    assert len(fig.axes) == 2
    assert fig.axes[0].get_xlim() == (0.0, 10.0) and fig.axes[1].get_xlim()[1] >= 40.0
    short = nv.simulate(nv.scenarios.paper_figure8(duration=5.0), formulation="paper")
    assert len(short.plot()["position_error"].axes) == 1


def test_log_axes_read_as_plain_numbers():
    rows = [{"solver": "daqp", "horizon": n, "step_time_median": t, "compiled_step": True}
            for n, t in ((3, 4e-6), (20, 7e-6))]
    texts = tick_texts(horizon_figure(rows, "horizon"))
    assert "3" in texts and "20" in texts
    assert not any("times" in t or "^" in t for t in texts), texts
    texts = tick_texts(timing_figure({"a": np.array([3e-6, 5e-6]), "b": np.array([8e-6])}))
    assert not any("times" in t or "^" in t for t in texts), texts


def test_bench_step_time_labels_name_the_step(tmp_path, monkeypatch):
    from nmpc_vpc import plots
    from nmpc_vpc.cli import main

    seen = []
    real = plots.timing_figure
    monkeypatch.setattr(plots, "timing_figure",
                        lambda samples, title: seen.append((list(samples), title))
                        or real(samples, title))
    assert main(["bench", "--solvers", "daqp,osqp", "--duration", "1", "--horizons", "3",
                 "--scenarios", "paper-circle", "--out", str(tmp_path)]) == 0
    (labels, title), = seen
    assert all(label.endswith(("(compiled step)", "(Python step)")) for label in labels)
    assert "compiled" in title and "Python" in title
