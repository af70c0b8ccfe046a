"""benchmarks/horizon_scaling.py: its core at a tiny size, and its growth-exponent fit."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "horizon_scaling.py"


@pytest.fixture(scope="module")
def hs():
    spec = importlib.util.spec_from_file_location("horizon_scaling", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["horizon_scaling"] = mod  # dataclasses look their module up there
    try:
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.modules.pop("horizon_scaling", None)


def test_growth_exponent_of_a_power_law(hs):
    N = np.array([3, 10, 20, 50, 100, 200])
    assert hs.growth_exponent(N, 2e-6 * N ** 1.5) == pytest.approx(1.5, abs=1e-9)
    # only 20 <= N <= 200 counts: a different law below 20 does not change it
    t = np.where(N < 20, 1.0, 3e-5 * N ** 0.8)
    assert hs.growth_exponent(N, t) == pytest.approx(0.8, abs=1e-9)
    assert math.isnan(hs.growth_exponent([3, 10], [1.0, 2.0]))  # no two points in range
    assert math.isnan(hs.growth_exponent([20, 50], [1.0, float("nan")]))


def test_measure_tiny(hs):
    res = hs.measure(problems=("figure8", "cartpole"), horizons=(3, 5),
                     solvers=("clarabel", "no-such-solver"), rounds=1, steps=5, warmup=1,
                     condensed_max_n=0, acados=None, fresh_cache=False,
                     log=lambda *a, **k: None)
    assert res["solvers_run"] == ["clarabel"]
    assert [s["path"] for s in res["skipped"]] == ["structured + no-such-solver"]
    rows = res["rows"]
    assert {(r["problem"], r["N"], r["path"]) for r in rows} == {
        (p, n, "structured + clarabel") for p in ("figure8", "cartpole") for n in (3, 5)}
    for r in rows:
        assert r["error"] is None and r["skipped"] is None
        assert 0 < r["median_us"] <= r["p95_us"]
        assert r["solve_median_us"] > 0 and r["build_median_us"] > 0
        assert r["solved_fraction"] == 1.0
        assert r["reference_path"] == "structured + clarabel"
        assert r["max_state_difference"] == 0.0 and r["ratio_to_reference"] == 1.0
        assert r["setup_s"] == pytest.approx(r["construct_s"] + r["first_step_s"])
        assert len(r["step_time_us"]) == 5 - 1
    assert set(res["exponents"]) == {"figure8", "cartpole"}
    assert math.isnan(res["exponents"]["figure8"]["structured + clarabel"])  # N < 20 only
    text = hs.tables(res)
    assert "**figure8: median step [us]**" in text and "structured + clarabel" in text


def test_the_python_step_path_is_riccatis_structured_step_without_the_kernel(hs):
    paths = hs.paths_for(["riccati", "clarabel"], False, False, python_step=True)
    assert [p.label for p in paths] == ["structured + riccati", "structured + clarabel",
                                        hs.PYTHON_RICCATI]
    assert paths[-1].compiled_step is False and paths[0].compiled_step is None
    assert hs.PYTHON_RICCATI not in [p.label for p in hs.paths_for(["clarabel"], False,
                                                                   False, True)]
    ctrl = hs.make_controller("cartpole", 5, paths[-1])
    assert ctrl.solver.name == "riccati" and not ctrl.compiled_step
    assert ctrl.compiled_step_reason == "compiled_step=False"


def test_condensed_paths_for_each_condensed_solver_with_daqp_the_reference(hs):
    paths = hs.paths_for(["vpcdnn"], True, False, condensed_solvers=["daqp", "vpcdnn"])
    assert [p.label for p in paths] == [hs.CONDENSED, "condensed + vpcdnn",
                                        "structured + vpcdnn"]
    assert [p.qp_form for p in paths] == ["condensed", "condensed", "structured"]
    ctrl = hs.make_controller("figure8", 5, paths[2])
    assert ctrl.qp_form == "structured" and ctrl.solver.name == "vpcdnn"


def test_partially_condensed_paths_run_where_their_blocks_divide_n(hs):
    paths = hs.partial_paths("daqp:full,daqp:5")
    assert [p.label for p in paths] == ["structured + daqp, condensed fully",
                                        "structured + daqp, blocks of 5"]
    full, five = paths
    assert [full.condensed_horizon(n) for n in (3, 10)] == [1, 1]
    assert [five.condensed_horizon(n) for n in (3, 10, 20)] == [None, 2, 4]
    assert not five.runs_at(3) and five.runs_at(10)
    with pytest.raises(SystemExit, match="solver:full or solver:M"):
        hs.partial_paths("daqp:0")
    res = hs.measure(problems=("cartpole",), horizons=(3, 10), solvers=("clarabel",),
                     rounds=1, steps=4, warmup=1, condensed_max_n=0, acados=None,
                     fresh_cache=False, log=lambda *a, **k: None, partial=paths)
    rows = {(r["N"], r["path"]): r for r in res["rows"]}
    assert rows[(3, five.label)]["skipped"] == "blocks of 5 do not divide N"
    for key in ((3, full.label), (10, full.label), (10, five.label)):
        assert rows[key]["error"] is None and rows[key]["solved_fraction"] == 1.0
        assert rows[key]["max_state_difference"] < 1e-6  # the same closed loop
    ctrl = hs.make_controller("cartpole", 10, five)
    assert ctrl.options.condensed_horizon == 2 and ctrl.solver.name == "daqp"
