"""User mistakes on the command line: one line naming the file / key / option, exit 2.

Every check runs before anything expensive: no simulation, no output folder.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from nmpc_vpc.bench.suites import load_suite
from nmpc_vpc.cli import main

SUITES = Path(__file__).resolve().parents[1] / "benchmarks" / "suites"


def fails(argv, capsys) -> str:
    """Run the CLI; assert exit status 2 and a one-line error; return that line."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()


# ------------------------------------------------------------------ suite files
@pytest.mark.parametrize(("line", "fragment"), [
    ('warm = "no"', 'warm = "no" is not a boolean; write warm = true or warm = false'),
    ('python_step = "false"', 'python_step = "false" is not a boolean'),
    ("control_horizon = 1.5", "control_horizon = 1.5 is not a positive integer; write e.g. "
     "control_horizon = 2"),
    ("control_horizon = 0", "control_horizon = 0 is not a positive integer"),
    ("control_horizon = true", "control_horizon = true is not a positive integer"),
    ("solvers = []", 'solvers = [] is empty; list at least one solver, e.g. solvers = '
     '["daqp", "osqp"], or solvers = "all"'),
    ('solvers = "daqp"', 'solvers = "daqp" is not a list of solver names'),
    ('solvers = ["gurobix"]', "solvers: unknown solver 'gurobix'; legal: daqp"),
    ('scenarios = ["moon"]', "scenarios: unknown scenario 'moon'; legal: paper-circle"),
    ("scenarios = [1]", "scenarios = [1] is not a list of scenario names"),
    ("scenarios = []", "scenarios = [] is empty; list at least one scenario"),
    ('formulations = ["nlp"]', "formulations: unknown formulation 'nlp'; legal: paper, ltv"),
    ("repeat = 0", "repeat = 0 is not a positive integer; write e.g. repeat = 3"),
    ('repeat = "2"', 'repeat = "2" is not a positive integer'),
    ('tol = "abc"', 'tol = "abc" is not a positive finite number; write e.g. tol = 1e-6'),
    ("tol = -1e-6", "tol = -1e-06 is not a positive finite number"),
    ("tol = inf", "tol = inf is not a positive finite number"),
    ("tol = nan", "tol = nan is not a positive finite number"),
    ("duration = -1.0", "duration = -1.0 is not a positive finite number"),
    ('duration = "long"', 'duration = "long" is not a positive finite number'),
    ("horizons = [3, 0]", "horizons = [3, 0] is not a non-empty list of positive integers"),
    ("horizons = [3.0]", "horizons = [3.0] is not a non-empty list of positive integers"),
    ("horizons = []", "horizons = [] is not a non-empty list"),
    ("horizons = 3", "horizons = 3 is not a non-empty list"),
    ("seed = -1", "seed = -1 is not a non-negative integer"),
    ("description = 3", "description = 3 is not text"),
    ("bogus = 1", "unknown keys bogus; legal:"),
])
def test_bad_suite_values(tmp_path, capsys, line, fragment):
    suite = tmp_path / "s.toml"
    base = "" if line.startswith("scenarios") else 'scenarios = ["paper-circle"]\n'
    suite.write_text(f"[bench]\n{base}{line}\n")
    err = fails(["bench", "--suite", suite, "--out", tmp_path / "o"], capsys)
    assert f"suite file {suite}: " in err and fragment in err
    assert not (tmp_path / "o").exists()  # nothing ran, nothing written


@pytest.mark.parametrize(("content", "fragment"), [
    (b"[bench]\nscenarios = [\"paper-\xe9circle\"]\n", "is not UTF-8 text (byte 0xe9 at offset "
     "28); a suite file is TOML, saved as UTF-8"),
    (bytes(range(256)), "is not UTF-8 text (byte 0x80"),
    (b"\x00\x01\x02", "is not valid TOML"),
    (b"tol = 1e-6\n", "needs a [bench] table"),
    (b"bench = 3\n", "needs a [bench] table"),
    (b"[bench]\n[benhc]\n", "unknown table or key benhc outside [bench]"),
    (b"[bench]\ntol = 1e-6 1e-7\n", "is not valid TOML"),
])
def test_bad_suite_files(tmp_path, capsys, content, fragment):
    suite = tmp_path / "s.toml"
    suite.write_bytes(content)
    err = fails(["bench", "--suite", suite, "--out", tmp_path / "o"], capsys)
    assert f"suite file {suite}" in err and fragment in err


def test_a_folder_as_suite_file(tmp_path, capsys):
    assert "is a folder; give a .toml file" in fails(["bench", "--suite", tmp_path], capsys)


def test_every_shipped_suite_passes_the_schema():
    files = sorted(SUITES.glob("*.toml"))
    assert files
    for f in files:
        assert load_suite(f)["scenarios"]


def test_a_valid_suite_reads_typed_values(tmp_path):
    suite = tmp_path / "s.toml"
    suite.write_text('[bench]\ndescription = "x"\nscenarios = ["paper-circle"]\n'
                     'formulations = ["rti", "ltv"]\nhorizons = [3, 5]\ncontrol_horizon = 2\n'
                     'solvers = "all"\ntol = 1\nrepeat = 2\nseed = 0\nduration = 2\n'
                     "warm = false\npython_step = true\n")
    assert load_suite(suite) == {
        "scenarios": "paper-circle", "formulations": "rti,ltv", "horizons": "3,5",
        "control_horizon": 2, "tol": 1, "repeat": 2, "seed": 0, "duration": 2,
        "warm": False, "python_step": True}


# ------------------------------------------------------------------ command-line values
@pytest.mark.parametrize(("argv", "fragment"), [
    (["--solvers", ""], "--solvers '' names no solver; give comma-separated names, e.g. "
     "--solvers daqp,osqp"),
    (["--scenarios", ","], "--scenarios ',' names no scenario"),
    (["--formulations", " "], "--formulations ' ' names no formulation"),
    (["--seed", "-1"], "argument --seed: must be a non-negative integer, got '-1'"),
    (["--seed", "x"], "argument --seed: must be a non-negative integer, got 'x'"),
    (["--tol", "inf"], "argument --tol: must be a finite positive number, got 'inf'"),
    (["--tol", "nan"], "argument --tol: must be a finite positive number, got 'nan'"),
])
def test_bad_bench_options(tmp_path, capsys, argv, fragment):
    err = fails(["bench", *argv, "--out", tmp_path / "o"], capsys)
    assert fragment in err
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ --qp-set files
def qp_folder(tmp_path) -> Path:
    import numpy as np

    import nmpc_vpc as nv

    folder = tmp_path / "qps"
    folder.mkdir()
    nv.QP(P=np.eye(2), q=[1.0, -1.0], lb=[-1, -1], ub=[1, 1]).save(folder / "a_00000")
    return folder


@pytest.mark.parametrize(("make", "fragment"), [
    (lambda f: (f / "b.npz").write_bytes(b""), "b.npz: the file is empty"),
    (lambda f: (f / "b.npz").write_text("not a QP\n"), "b.npz: not an .npz archive"),
    (lambda f: (f / "b.npz").write_bytes((f / "a_00000.npz").read_bytes()[:300]),
     "b.npz: truncated or corrupt"),
    (lambda f: (f / "b.npz").write_bytes(__import__("os").urandom(3000)), "b.npz: not an .npz"),
    (lambda f: (f / "b.npz").mkdir(), "b.npz is a folder"),
    (lambda f: __import__("numpy").savez(f / "b.npz", P=[[1.0]]), "b.npz: no array q"),
    (lambda f: __import__("numpy").savez(f / "b.npz", P=[[-1.0]], q=[0.0]),
     "b.npz: QP.P is not positive semidefinite"),
])
def test_garbage_in_a_qp_set(tmp_path, capsys, make, fragment):
    folder = qp_folder(tmp_path)
    make(folder)
    err = fails(["bench", "--qp-set", folder, "--solvers", "daqp", "--out", tmp_path / "o"],
                capsys)
    assert fragment in err and str(folder) in err
    assert not (tmp_path / "o").exists()


def test_a_crafted_header_in_a_qp_set(tmp_path, capsys):
    import io
    import zipfile

    import numpy as np

    folder = qp_folder(tmp_path)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False,
                                                  "shape": (10**10,)})
    with zipfile.ZipFile(folder / "b.npz", "w") as z:
        z.writestr("P.npy", header.getvalue() + b"\0" * 8)
        z.writestr("q.npy", header.getvalue() + b"\0" * 8)
    err = fails(["bench", "--qp-set", folder, "--solvers", "daqp"], capsys)
    assert "b.npz: array 'P' claims shape (10000000000,) of float64" in err


@pytest.mark.parametrize(("where", "fragment"), [
    ("missing", "missing does not exist: no .npz QP files there"),
    ("empty", "empty: no .npz QP files there"),
    ("file.txt", "file.txt: not an .npz archive"),
])
def test_a_qp_set_path_without_qps(tmp_path, capsys, where, fragment):
    (tmp_path / "empty").mkdir()
    (tmp_path / "file.txt").write_text("hello\n")
    err = fails(["bench", "--qp-set", tmp_path / where, "--solvers", "daqp"], capsys)
    assert fragment in err


# ------------------------------------------------------------------ --duration
@pytest.mark.parametrize(("argv", "fragment"), [
    (["run", "paper-circle", "--duration", "inf"],
     "argument --duration: must be a finite positive number, got 'inf'"),
    (["run", "paper-circle", "--duration", "nan"],
     "argument --duration: must be a finite positive"),
    (["run", "paper-circle", "--duration", "1e-9"], "--duration 1e-09 s is shorter than one "
     "control step of paper-circle (dt = 0.1 s); give at least 0.1"),
    (["run", "paper-circle", "--duration", "0.04"], "--duration 0.04 s is shorter than one"),
    (["run", "paper-circle", "--duration", "1e300"], "--duration 1e+300 s is 1e+301 control "
     "steps of paper-circle (dt = 0.1 s); at most 1e+07 steps"),
    (["export-qps", "paper-circle", "--duration", "1e-9"], "--duration 1e-09 s is shorter"),
    (["export-qps", "paper-circle", "--duration", "inf"], "must be a finite positive number"),
    (["bench", "--solvers", "daqp", "--duration", "1e-9"], "--duration 1e-09 s is shorter than "
     "one control step of paper-circle"),
    (["bench", "--solvers", "daqp", "--scenarios", "paper-figure8", "--duration", "inf"],
     "argument --duration: must be a finite positive number"),
])
def test_bad_durations(tmp_path, capsys, argv, fragment):
    err = fails([*argv, "--out", tmp_path / "o"], capsys)
    assert fragment in err
    assert not (tmp_path / "o").exists()


def test_a_suite_duration_shorter_than_a_step(tmp_path, capsys):
    suite = tmp_path / "s.toml"
    suite.write_text('[bench]\nscenarios = ["paper-figure8"]\nduration = 1e-9\n')
    err = fails(["bench", "--suite", suite, "--solvers", "daqp"], capsys)
    assert f"suite file {suite}: duration = 1e-09 s is shorter than one control step" in err


# ------------------------------------------------------------------ output paths
def out_cases(tmp_path) -> dict[str, tuple[Path, str]]:
    (tmp_path / "afile").write_text("x")
    return {"file": (tmp_path / "afile", "is an existing file, not a folder; give a folder"),
            "under_file": (tmp_path / "afile" / "sub", "cannot be written (Not a directory)"),
            "proc": (Path("/proc/forbidden"), "cannot be written (No such file or directory); "
                     "give a folder you can write to")}


@pytest.mark.parametrize("case", ["file", "under_file", "proc"])
@pytest.mark.parametrize("argv", [["run", "paper-circle"], ["export-qps", "paper-circle"],
                                  ["bench", "--solvers", "daqp"], ["demo", "--quick"]])
def test_out_that_cannot_be_a_folder(tmp_path, capsys, case, argv):
    if case == "proc" and not Path("/proc/self").exists():
        pytest.skip("needs Linux /proc")
    path, fragment = out_cases(tmp_path)[case]
    err = fails([*argv, "--out", path], capsys)
    assert f"--out {path} " in err and fragment in err


@pytest.mark.parametrize(("where", "fragment"), [
    ("nowhere/solvers.json", "solvers.json: the folder {tmp}/nowhere does not exist; create it"),
    (".", "is a folder; give a file name, e.g. {tmp}/solvers.json"),
    ("afile/solvers.json", "the folder {tmp}/afile does not exist"),
])
def test_json_path_that_cannot_be_written(tmp_path, capsys, where, fragment):
    (tmp_path / "afile").write_text("x")
    path = tmp_path / where if where != "." else tmp_path
    err = fails(["solvers", "--json", path], capsys)
    assert f"--json {path}" in err and fragment.format(tmp=tmp_path) in err


def test_json_path_refused_by_the_system(capsys):
    if not Path("/proc/self").exists():
        pytest.skip("needs Linux /proc")
    err = fails(["solvers", "--json", "/proc/solvers.json"], capsys)
    assert "--json /proc/solvers.json cannot be written (" in err


# ------------------------------------------------------------------ --scheduler
BENCH = ["bench", "--solvers", "daqp", "--scenarios", "paper-circle", "--horizons", "3",
         "--duration", "1"]


@pytest.mark.parametrize("address", ["garbage", "tcp://127.0.0.1", "tcp://:8786",
                                     "http://127.0.0.1:8786", "tcp://127.0.0.1:99999",
                                     "tcp://127.0.0.1:port", "tcp://127.0.0.1:0", ""])
def test_a_malformed_scheduler_address(tmp_path, capsys, address):
    start = time.perf_counter()
    err = fails([*BENCH, "--scheduler", address, "--out", tmp_path / "o"], capsys)
    assert time.perf_counter() - start < 5
    assert f"bad --scheduler address {address!r}; give tcp://HOST:PORT, e.g. " in err
    assert not (tmp_path / "o").exists()


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_scheduler_on_a_closed_port(tmp_path, capsys):
    pytest.importorskip("distributed")
    port = closed_port()
    start = time.perf_counter()
    err = fails([*BENCH, "--scheduler", f"tcp://127.0.0.1:{port}", "--out", tmp_path / "o"],
                capsys)
    assert time.perf_counter() - start < 10
    assert f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port} (" in err
    assert "start one with 'dask scheduler' or fix --scheduler" in err
    assert not (tmp_path / "o").exists()


def test_a_scheduler_that_is_not_dask(tmp_path, capsys, monkeypatch):
    """A port that accepts connections but never speaks Dask: a short timeout, one line."""
    pytest.importorskip("distributed")
    import nmpc_vpc.cli as cli

    monkeypatch.setattr(cli, "SCHEDULER_TIMEOUT", 1.0)
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(8)
        port = server.getsockname()[1]
        start = time.perf_counter()
        err = fails([*BENCH, "--scheduler", f"127.0.0.1:{port}", "--out", tmp_path / "o"],
                    capsys)
    assert time.perf_counter() - start < 5
    assert (f"tcp://127.0.0.1:{port} accepts connections but does not answer as a Dask "
            "scheduler (no handshake within 1 s); give the scheduler's port") in err


def test_a_scheduler_that_hangs_up(tmp_path, capsys):
    pytest.importorskip("distributed")
    import threading

    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(8)
        port = server.getsockname()[1]
        threading.Thread(target=lambda: server.accept()[0].close(), daemon=True).start()
        err = fails([*BENCH, "--scheduler", f"tcp://127.0.0.1:{port}"], capsys)
    assert "does not answer as a Dask scheduler (it hung up)" in err


def test_the_scheduler_check_passes_a_real_scheduler(tmp_path):
    distributed = pytest.importorskip("distributed")
    from nmpc_vpc.cli import check_scheduler

    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert check_scheduler(address) == address
        assert check_scheduler(address[len("tcp://"):]) == address


# ------------------------------------------------------------------ --update-readme
@pytest.mark.parametrize(("readme", "suite", "fragment"), [
    (None, False, "--update-readme needs --suite"),
    (None, True, "has no section <!-- s:begin --> ... <!-- s:end -->"),
    ("# Bench\n", True, "has no section <!-- s:begin -->"),
    ("<!-- s:end -->\n<!-- s:begin -->\n", True, "(once each, in that order)"),
    ("<!-- s:begin -->\n<!-- s:end -->\n<!-- s:begin -->\n", True, "(once each"),
])
def test_update_readme_is_checked_before_running(tmp_path, capsys, readme, suite, fragment):
    path = tmp_path / "README.md"
    if readme is not None:
        path.write_text(readme)
    argv = [*BENCH, "--update-readme", "--readme", path, "--out", tmp_path / "o"]
    if suite:
        (tmp_path / "s.toml").write_text("[bench]\n")
        argv += ["--suite", tmp_path / "s.toml"]
    assert fragment in fails(argv, capsys)
    assert not (tmp_path / "o").exists()  # nothing ran


def test_update_readme_rewrites_its_section(tmp_path, capsys):
    path = tmp_path / "README.md"
    path.write_text("# Bench\n<!-- s:begin -->\nold\n<!-- s:end -->\ntail\n")
    (tmp_path / "s.toml").write_text("[bench]\n")
    assert main([str(a) for a in [*BENCH, "--update-readme", "--readme", path, "--suite",
                                  tmp_path / "s.toml", "--out", tmp_path / "o"]]) == 0
    text = path.read_text()
    assert text.startswith("# Bench\n<!-- s:begin -->\n")
    assert text.endswith("<!-- s:end -->\ntail\n")
    assert "old" not in text and "daqp" in text


# ------------------------------------------------------------------ rough edges (issue 15: 7)
def test_a_misspelled_option_names_the_command_and_the_closest_option(capsys):
    err = fails(["run", "paper-circle", "--sovler", "daqp"], capsys)
    assert err.startswith("nmpc-vpc run: error: unrecognized option '--sovler' (did you mean "
                          "--solver?)")
    err = fails(["bench", "--horizns=3"], capsys)
    assert "nmpc-vpc bench: error: unrecognized option '--horizns=3' (did you mean " \
           "--horizons?)" in err
    with pytest.raises(SystemExit) as exc:
        main(["rn", "paper-circle"])
    assert exc.value.code == 2 and "(did you mean run?)" in capsys.readouterr().err


def test_names_are_case_insensitive_and_misspelled_ones_get_a_suggestion(tmp_path, capsys):
    import numpy as np

    assert main(["run", "Paper-Circle", "--solver", "DAQP", "--formulation", "LTV",
                 "--duration", "0.3", "--no-plots", "--out", str(tmp_path)]) == 0
    meta = np.load(tmp_path / "result.npz")["meta_json"]
    assert '"solver": "daqp"' in str(meta) and '"scenario": "paper-circle"' in str(meta)
    assert "unknown solver 'dapq' (did you mean daqp?); legal: daqp" in \
        fails(["run", "paper-circle", "--solver", "dapq"], capsys)
    assert "unknown scenario 'paper-circel' (did you mean paper-circle?)" in \
        fails(["bench", "--scenarios", "paper-circel"], capsys)


def test_a_bad_number_names_its_option_once(capsys):
    err = fails(["run", "paper-circle", "--horizon", "0"], capsys)
    assert err == "nmpc-vpc run: error: argument --horizon: must be a positive integer, got '0'"


@pytest.mark.parametrize("cmd", ["run", "export-qps"])
def test_help_lists_every_scenario(cmd, capsys):
    from nmpc_vpc.scenarios import available_scenarios

    with pytest.raises(SystemExit):
        main([cmd, "--help"])
    words = capsys.readouterr().out.replace(",", " ").split()
    assert all(name in words for name in available_scenarios())


def test_bench_help_lists_readme(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    assert "--readme FILE" in capsys.readouterr().out


def test_terminal_cost_none_overrides_the_scenario(tmp_path):
    import json

    import numpy as np

    for cost, expected in (([], "riccati"), (["--terminal-cost", "none"], None)):
        out = tmp_path / str(expected)
        assert main(["run", "paper-figure8-tuned", "--duration", "0.2", "--no-plots", *cost,
                     "--out", str(out)]) == 0
        meta = json.loads(str(np.load(out / "result.npz")["meta_json"]))["meta"]
        assert meta["terminal_cost"] == expected


def test_export_qps_has_a_default_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["export-qps", "paper-circle", "--duration", "0.3"]) == 0
    assert len(list((tmp_path / "results" / "qps-paper-circle").glob("*.npz"))) == 3


def test_update_readme_does_not_apply_to_a_qp_set(tmp_path, capsys):
    err = fails(["bench", "--qp-set", tmp_path, "--update-readme", "--suite", "x.toml"], capsys)
    assert "--update-readme writes the closed-loop head-to-head table; it does not apply to " \
           "--qp-set" in err


def test_a_run_replaces_the_files_of_the_previous_run_and_keeps_yours(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "paper-circle", "--duration", "0.3", "--solver", "osqp",
                 "--out", str(out)]) == 0
    first = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert first and all("osqp" in name for name in first)
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()
    assert main(["run", "paper-circle", "--duration", "0.3", "--solver", "daqp",
                 "--out", str(out)]) == 0
    assert "removed the 8 files of the previous run there" in capsys.readouterr().err
    second = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert len(second) == len(first) and not any("osqp" in name for name in second)
    assert (out / "notes.txt").read_text() == "mine"


def test_an_export_replaces_the_qps_of_the_previous_export(tmp_path):
    out = tmp_path / "qps"
    assert main(["export-qps", "paper-circle", "--duration", "0.5", "--out", str(out)]) == 0
    assert main(["export-qps", "paper-circle", "--duration", "0.2", "--out", str(out)]) == 0
    assert len(list(out.glob("*.npz"))) == 2  # not the 5 of the first export


def test_a_crafted_record_removes_nothing_outside_its_folder(tmp_path):
    import json

    from nmpc_vpc.outputs import MANIFEST, OutputFolder

    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / MANIFEST).write_text(json.dumps(
        {"files": ["../victim.txt", str(victim), "sub/../../victim.txt"]}))
    assert OutputFolder(folder).clear_previous() == []
    assert victim.read_text() == "keep"
