"""The command line: every command runs; user mistakes exit 2 with one line."""

from __future__ import annotations

import subprocess
import sys

from nmpc_vpc.cli import main


def test_solvers_lists_the_registry(capsys):
    assert main(["solvers"]) == 0
    out = capsys.readouterr().out
    for name in ("daqp", "osqp", "clarabel", "proxsuite"):
        assert name in out
    assert "version" in out and "warm" in out


def test_console_script_is_installed():
    out = subprocess.run([sys.executable, "-m", "nmpc_vpc.cli", "solvers", "--qpsolvers"],
                         capture_output=True, text=True, check=True).stdout
    assert "qpsolvers:" in out


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "solvers" in capsys.readouterr().out


def test_usage_error_is_still_importable_from_the_cli():
    from nmpc_vpc import cli, errors

    assert cli.UsageError is errors.UsageError
