"""What a run reports: every metric with its unit and a one-line definition, "never" for
an event that did not happen, step statistics apart from the first (set-up) step."""

from __future__ import annotations

import math

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc.cli import main
from nmpc_vpc.metrics import METRIC_INFO, PER_NAME, Metrics, compute_metrics


def metrics(step_time, error=None, **kw) -> Metrics:
    K = len(step_time)
    time = 0.1 * np.arange(K + 1)
    error = np.full((K + 1, 3), 0.5) if error is None else error
    z = np.zeros(K)
    return compute_metrics(time, error, np.ones(K, bool), 0, np.asarray(step_time), z, z, z,
                           z, 0.0, 0.2, **kw)


def test_every_metric_has_a_unit_and_a_definition():
    fields = [f for f in Metrics.__dataclass_fields__ if f not in PER_NAME]
    assert list(METRIC_INFO) == fields
    K = 3  # a run with a planar reference and a Problem's outputs: every metric applies
    text = str(metrics([1e-5, 2e-5, 3e-5], output_error=np.full((K, 2), 0.01),
                       output_names=("a", "b"), band={0: 0.1}))
    for name in fields:
        line = next(line for line in text.splitlines() if line.split()[0] == name)
        assert METRIC_INFO[name][1] in line
    assert "rmse[a]" in text and "rmse[b]" in text


def test_a_run_without_a_planar_reference_lists_no_tracking_metrics():
    m = compute_metrics(
        0.1 * np.arange(3), None, np.ones(2, bool), 0, np.ones(2), *([np.zeros(2)] * 4),
        0.0, 0.2, output_error=np.array([[0.5], [0.05]]), output_names=["theta"],
        band={0: 0.1})
    assert m.rmse_position is None and "rmse_position" not in str(m)
    assert m.time_to_band == pytest.approx(0.1) and m.band_settling_time == pytest.approx(0.1)
    assert m.output_rmse["theta"] == pytest.approx(np.sqrt((0.25 + 0.0025) / 2))


def test_an_event_that_never_happens_reads_never():
    m = metrics([1e-5, 2e-5])  # 0.7 m off the whole time
    assert math.isnan(m.time_to_tube) and math.isnan(m.settling_time)
    assert m.format("time_to_tube") == "never" and m.format("settling_time") == "never"
    assert "nan" not in str(m)


def test_settling_time_is_the_old_time_in_tube():
    error = np.zeros((4, 3))
    error[0, 0] = 0.5
    m = metrics([1e-5] * 3, error)
    assert m.settling_time == m.time_in_tube == 0.1


def test_the_first_step_is_the_setup_not_the_maximum():
    m = metrics([0.0517, 4e-6, 9e-6, 5e-6])  # a one-time set-up of 51.7 ms, then us
    assert m.setup_time == 0.0517
    assert m.step_time_max == 9e-6 and m.step_time_median == 5e-6
    assert m.format("setup_time") == "51.7 ms" and m.format("step_time_max") == "9.0 us"


def test_after_names_the_transient():
    m = metrics([1e-5] * 5)
    assert m.format("rmse_position_after") == "0.7071 m (t >= 0.2 s)"


def test_the_run_report_defines_its_metrics(tmp_path, capsys):
    assert main(["run", "paper-figure8", "--duration", "0.5", "--no-plots",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "settling_time             never" in out and "time_in_tube" not in out
    report = (tmp_path / "report.md").read_text()
    assert "| metric | value | definition |" in report
    assert f"| settling_time | never | {METRIC_INFO['settling_time'][1]} |" in report
    assert "| setup_time |" in report
    assert "nan" not in report


def test_a_simresult_file_reports_the_same(tmp_path):
    res = nv.simulate(nv.scenarios.paper_circle(duration=0.5), solver="daqp")
    again = nv.SimResult.load(res.save(tmp_path / "r"))
    assert again.metrics.rows() == res.metrics.rows()
