"""User mistakes on the command line: one line naming the file / key / option, exit 2.

Every check runs before anything expensive: no simulation, no output folder.
"""

from __future__ import annotations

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
    (["--seed", "-1"], "--seed must be non-negative, got '-1'"),
    (["--seed", "x"], "--seed must be a non-negative integer, got 'x'"),
    (["--tol", "inf"], "--tol must be a finite number, got 'inf'"),
    (["--tol", "nan"], "--tol must be positive, got 'nan'"),
])
def test_bad_bench_options(tmp_path, capsys, argv, fragment):
    err = fails(["bench", *argv, "--out", tmp_path / "o"], capsys)
    assert fragment in err
    assert not (tmp_path / "o").exists()
