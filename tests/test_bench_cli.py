"""The benchmark CLI: every command runs and writes what it documents; mistakes exit 2."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import qpsolvers

from nmpc_vpc.bench.closed_loop import COLUMNS, TIMING_COLUMNS, RunConfig
from nmpc_vpc.bench.qpset import COLUMNS as QP_COLUMNS
from nmpc_vpc.bench.qpset import aggregate, performance_profiles, shifted_geometric_mean
from nmpc_vpc.bench.sweep import run_configs
from nmpc_vpc.cli import main

QUICK = ["--duration", "2", "--horizons", "3", "--scenarios", "paper-circle"]


def read_csv(path):
    with open(path) as fh:
        reader = csv.DictReader(fh)
        return reader.fieldnames, list(reader)


def non_timing(row):
    return {k: v for k, v in row.items() if k not in TIMING_COLUMNS and k != "traceback"}


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("run", "demo", "bench", "export-qps", "solvers"):
        assert cmd in out


@pytest.mark.parametrize("cmd", ["run", "demo", "bench", "export-qps", "solvers"])
def test_every_command_has_help_with_examples(cmd, capsys):
    with pytest.raises(SystemExit):
        main([cmd, "--help"])
    assert "examples:" in capsys.readouterr().out


def test_run_writes_result_figures_and_report(tmp_path, capsys):
    assert main(["run", "paper-circle", "--duration", "3", "--formulation", "ltv",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "rmse_position" in out and "time_to_tube" in out
    assert (tmp_path / "result.npz").exists() and (tmp_path / "report.md").exists()
    assert len(list((tmp_path / "figures").glob("*.png"))) == 6


def test_bench_closed_loop_outputs_parse(tmp_path, capsys):
    assert main(["bench", "--solvers", "daqp,osqp", *QUICK, "--out", str(tmp_path)]) == 0
    header, rows = read_csv(tmp_path / "results.csv")
    assert tuple(header) == COLUMNS and len(rows) == 2
    assert {r["solver"] for r in rows} == {"daqp", "osqp"}
    assert all(float(r["solve_success_rate"]) == 1.0 for r in rows)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["machine"]["cpu"] and data["machine"]["packages"]["numpy"]
    assert "nmpc-vpc bench" in data["command"]
    report = (tmp_path / "report.md").read_text()
    assert "| scenario |" in report and "## Machine" in report
    assert list(tmp_path.glob("step_times_*.png")) and list(tmp_path.glob("tracking_*.png"))
    assert "daqp" in capsys.readouterr().out


def test_bench_profile_prints_the_split(tmp_path, capsys):
    assert main(["bench", "--solvers", "daqp", *QUICK, "--profile", "--out",
                 str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "Where the time goes" in out and "build" in out and "glue" in out
    assert "check [us]" in out and "solver [us]" in out


@pytest.mark.skipif(__import__("nmpc_vpc.codegen").codegen.compiler() is None,
                    reason="the compiled step needs a C compiler")
def test_bench_reports_compiled_or_python_step(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("NMPC_VPC_CODEGEN", "auto")
    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path / "cache"))
    for flag, expected in (([], "True"), (["--python-step"], "False")):
        out = tmp_path / ("py" if flag else "compiled")
        assert main(["bench", "--solvers", "daqp", *QUICK, *flag, "--profile", "--out",
                     str(out)]) == 0
        _, rows = read_csv(out / "results.csv")
        assert rows[0]["compiled_step"] == expected
        assert float(rows[0]["check_time_median"]) > 0
        text = capsys.readouterr().out
        assert ("compiled" if expected == "True" else "Python") in text


def test_bench_horizon_sweep_plots_growth(tmp_path):
    assert main(["bench", "--solvers", "daqp", "--horizons", "3,6", "--duration", "1",
                 "--scenarios", "paper-figure8", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "horizon_paper-figure8_ltv.png").exists()


def test_bench_is_deterministic_except_timings(tmp_path):
    for k in (1, 2):
        assert main(["bench", "--solvers", "daqp,vpcdnn", *QUICK, "--out",
                     str(tmp_path / str(k))]) == 0
    a = read_csv(tmp_path / "1" / "results.csv")[1]
    b = read_csv(tmp_path / "2" / "results.csv")[1]
    assert [non_timing(r) for r in a] == [non_timing(r) for r in b]


def test_bench_batch_reports_throughput_and_the_same_run(tmp_path, capsys):
    """--batch B: controller 0 of a batch runs the unbatched row's loop (every
    deterministic column equal), and the row reports the batch's throughput."""
    assert main(["bench", "--solvers", "daqp,vpcdnn", *QUICK, "--out",
                 str(tmp_path / "one")]) == 0
    assert main(["bench", "--solvers", "daqp,vpcdnn", *QUICK, "--batch", "3", "--out",
                 str(tmp_path / "three")]) == 0
    one = read_csv(tmp_path / "one" / "results.csv")[1]
    three = read_csv(tmp_path / "three" / "results.csv")[1]
    for a, b in zip(one, three, strict=True):
        assert a["batch"] == "1" and b["batch"] == "3" and b["run_id"].endswith("/B3")
        assert float(a["throughput"]) > 0 and float(b["throughput"]) > 0
        same = {k for k in non_timing(a) if k not in ("batch", "run_id")}
        assert {k: a[k] for k in same} == {k: b[k] for k in same}
    out = capsys.readouterr().out
    assert "(B = 3)" in out and "steps/s" in out
    # The suite runs without C code generation: no compiled step, so nothing is "batched"
    # in the kernel sense, and the label says so.
    assert ", batched" not in out


def test_bench_batch_with_a_qp_set_is_refused(tmp_path, capsys):
    assert main(["bench", "--qp-set", str(tmp_path), "--batch", "4"]) == 2
    assert "does not apply to --qp-set" in capsys.readouterr().err


def test_export_qps_then_qp_set_mode(tmp_path):
    qps = tmp_path / "qps"
    assert main(["export-qps", "paper-figure8", "--out", str(qps), "--duration", "3",
                 "--every", "3", "--formulation", "paper"]) == 0
    files = sorted(qps.glob("*.npz"))
    assert len(files) == 10
    index = json.loads((qps / "index.json").read_text())
    assert [q["step"] for q in index["qps"]] == list(range(0, 30, 3))
    theirs = qpsolvers.Problem.load(str(files[0]))  # qpbenchmark's reader
    assert theirs.P.shape == (4, 4) and theirs.G.shape == (26, 4)
    out = tmp_path / "bench"
    assert main(["bench", "--qp-set", str(qps), "--solvers", "daqp,clarabel,vpcdnn",
                 "--out", str(out)]) == 0
    header, rows = read_csv(out / "qpset_results.csv")
    assert tuple(header) == QP_COLUMNS and len(rows) == 30
    stats = json.loads((out / "qpset_results.json").read_text())["stats"]
    by = {s["solver"]: s for s in stats}
    assert by["daqp"]["success_rate"] == 1.0
    assert min(s["runtime_shgeom_normalized"] for s in stats) == pytest.approx(1.0)
    assert (out / "performance_profiles.png").exists() and (out / "qpset_report.md").exists()


def test_bench_with_a_suite_file(tmp_path):
    suite = tmp_path / "s.toml"
    suite.write_text('[bench]\nscenarios = ["paper-circle"]\nformulations = ["rti"]\n'
                     'horizons = [3]\nsolvers = ["daqp"]\nduration = 1.0\n')
    assert main(["bench", "--suite", str(suite), "--out", str(tmp_path / "o")]) == 0
    rows = read_csv(tmp_path / "o" / "results.csv")[1]
    assert [(r["formulation"], r["solver"]) for r in rows] == [("rti", "daqp")]


def test_demo_quick(tmp_path, capsys):
    assert main(["demo", "--quick", "--out", str(tmp_path)]) == 0
    report = (tmp_path / "report.md").read_text()
    assert "## Paper claims" in report and "rank 8 of 30" in report
    figs = {p.name for p in (tmp_path / "figures").glob("*.png")}
    assert len(figs) >= 14  # Figs. 4-15, 16-18 and 19
    import re
    from pathlib import Path

    readme = (Path(__file__).parent.parent / "README.md").read_text()
    assert set(re.findall(r"\(docs/figures/([^)]+\.png)\)", readme)) <= figs
    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    paper = {r["solver"]: r for r in rows if r["formulation"] == "paper"
             and r["scenario"] == "paper-figure8"}
    assert paper["vpcdnn"]["solve_success_rate"] == 1.0
    assert paper["vpcdnn-paper"]["solve_success_rate"] == 0.0  # eq. (35) as printed
    # The console: a header row above the runs; the claims with a verdict each.
    out = capsys.readouterr().out.splitlines()
    first_run = next(i for i, line in enumerate(out) if line.strip().startswith("paper-"))
    assert out[first_run - 1].split()[:3] == ["scenario", "formulation", "solver"]
    assert "| paper claim | measured here | verdict | corrected alternative |" in out
    # The efficiency claim three ways (per step, cold, batched): one definition and one
    # number each, with a verdict.
    claims = json.loads((tmp_path / "results.json").read_text())["claims"]
    eff = [c for c in claims if "more efficient" in c["claim"]]
    assert [c["claim"].split(": ")[-1] for c in eff] == [
        "per control step", "cold solves", "many controllers (batched)"]
    for c in eff:
        assert c["verdict"].startswith(("holds", "does not hold", "undecided",
                                        "not measured"))
        assert math.isfinite(c["ratio"]) and c["definition"] in report
    assert report.count("more efficient") == 3
    assert "inputs equal to each controller alone: yes" in eff[2]["measured"]
    # "never", not nan or "-", for a tube never reached; units in the headers.
    assert "| never |" in report and "| nan |" not in report
    assert "settles in 1 cm at [s]" in report and "setup [ms]" in report


@pytest.mark.parametrize(("argv", "fragment"), [
    (["bench", "--solvers", "gurobix"], "unknown solver 'gurobix'; legal: daqp"),
    (["bench", "--scenarios", "moon"], "unknown scenario 'moon'; legal: paper-circle"),
    (["bench", "--formulations", "nlp"], "unknown formulation 'nlp'; legal: paper, ltv, rti"),
    (["bench", "--horizons", "0"], "bad horizon list"),
    (["bench", "--horizons", "3", "--control-horizon", "5"], "bad control horizon 5"),
    (["run", "paper-circle", "--horizon", "2", "--control-horizon", "3"], "control horizon"),
    (["run", "paper-circle", "--horizon", "-1"],
     "argument --horizon: must be a positive integer, got '-1'"),
    (["run", "paper-circle", "--solver", "x"], "unknown solver 'x'"),
    (["bench", "--qp-set", "/nonexistent/folder"], "no .npz QP files"),
    (["bench", "--suite", "/nonexistent.toml"], "does not exist"),
])
def test_bad_arguments_exit_2_with_one_line(argv, fragment, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert fragment in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_console_script_exit_status_and_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "nmpc_vpc.cli", "run", "nowhere"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "legal: paper-circle" in proc.stderr


def test_shifted_geometric_mean_and_profiles():
    assert shifted_geometric_mean([1.0, 1.0], 10.0) == pytest.approx(1.0)
    assert shifted_geometric_mean([0.0, 0.0], 1e-5) == pytest.approx(0.0, abs=1e-18)
    rows = [{"problem": p, "solver": s, "runtime": t, "success": ok, "primal": 0.0,
             "dual": 0.0, "gap": 0.0}
            for p, s, t, ok in [("a", "x", 1.0, True), ("a", "y", 2.0, True),
                                ("b", "x", 3.0, True), ("b", "y", 1.0, False)]]
    _, prof = performance_profiles(rows, np.array([1.0, 2.0, 4.0]))
    np.testing.assert_allclose(prof["x"], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(prof["y"], [0.0, 0.5, 0.5])
    stats = {s["solver"]: s for s in aggregate(rows, 1e-6)}
    assert stats["x"]["success_rate"] == 1.0 and stats["y"]["success_rate"] == 0.5
    assert stats["x"]["runtime_shgeom_normalized"] == 1.0


def test_local_processes_and_dask_agree_with_inline():
    distributed = pytest.importorskip("distributed")
    cfgs = [RunConfig("paper-circle", s, "ltv", 3, 2, duration=1.5) for s in
            ("daqp", "osqp", "vpcdnn")]
    inline = run_configs(cfgs)
    local = run_configs(cfgs, jobs=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        dask = run_configs(cfgs, scheduler=cluster.scheduler_address)
    for (a, _), (b, _), (c, _) in zip(inline, local, dask, strict=True):
        assert _same(non_timing(a), non_timing(b)) and _same(non_timing(a), non_timing(c))
    workers = {d[0]["worker"] for d in dask}
    assert len(workers) == 2 and all(w.startswith("tcp://127.0.0.1:") for w in workers)


def _same(a, b):
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def _save_qps(folder, named):
    folder.mkdir()
    for name, qp in named:
        qp.save(folder / name)
    return folder


def test_a_qp_set_of_different_sizes_runs_cold_by_default(tmp_path, capsys):
    """Unrelated QPs of different shapes: no warm start carried from one to the next."""
    from nmpc_vpc import QP
    from nmpc_vpc.testing import paper_qp

    big = QP(np.eye(100), np.ones(100), lb=-np.ones(100), ub=np.ones(100))
    folder = _save_qps(tmp_path / "mixed", [("a", big), ("b", paper_qp()), ("c", big)])
    out = tmp_path / "o"
    assert main(["bench", "--qp-set", str(folder), "--solvers", "daqp,osqp",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "cold: the files are not a sequence" in text
    _, rows = read_csv(out / "qpset_results.csv")
    assert len(rows) == 6 and {r["warm"] for r in rows} == {"False"}
    assert all(r["success"] == "True" for r in rows)
    assert "Mode: cold" in (out / "qpset_report.md").read_text()


def test_qp_set_warm_starts_only_between_qps_of_one_shape(tmp_path, capsys):
    from nmpc_vpc import QP
    from nmpc_vpc.testing import paper_qp_sequence

    seq = paper_qp_sequence(3)
    other = QP(np.eye(3), np.ones(3))
    folder = _save_qps(tmp_path / "qps", [("s_1", seq[0]), ("s_2", seq[1]), ("s_3", other),
                                          ("s_4", seq[2])])
    out = tmp_path / "o"
    assert main(["bench", "--qp-set", str(folder), "--solvers", "daqp", "--warm",
                 "--out", str(out)]) == 0
    assert "warm (--warm); warm starts only between consecutive QPs of the same shape" in \
        capsys.readouterr().out
    _, rows = read_csv(out / "qpset_results.csv")
    assert [r["warm"] for r in rows] == ["False", "True", "False", "False"]
    assert all(r["success"] == "True" for r in rows)


def test_an_exported_sequence_runs_warm_by_default(tmp_path, capsys):
    from nmpc_vpc.bench.qpset import load_qp_set, sequence_reason
    from nmpc_vpc.testing import paper_qp_sequence

    folder = _save_qps(tmp_path / "qps", [(f"fig8_paper_{k:05d}", qp) for k, qp in
                                          enumerate(paper_qp_sequence(4))])
    assert sequence_reason(load_qp_set(folder)) is None
    out = tmp_path / "o"
    assert main(["bench", "--qp-set", str(folder), "--solvers", "daqp", "--out", str(out)]) == 0
    assert "warm: the files form a sequence" in capsys.readouterr().out
    _, rows = read_csv(out / "qpset_results.csv")
    assert [r["warm"] for r in rows] == ["False", "True", "True", "True"]
    assert main(["bench", "--qp-set", str(folder), "--solvers", "daqp", "--cold",
                 "--out", str(out)]) == 0
    assert "cold (--cold)" in capsys.readouterr().out
