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


def test_the_readme_and_the_cli_show_one_solver_table(capsys):
    """One source: the README's block is what `solvers --update-readme` writes, and the
    command prints the same rows (plus the installed version)."""
    import re
    from pathlib import Path

    import nmpc_vpc as nv
    from nmpc_vpc.solvers.registry import builtin_solvers
    from nmpc_vpc.solvers.table import COLUMNS, readme_block

    readme = (Path(__file__).parent.parent / "README.md").read_text()
    block = re.search(r"<!-- solvers:begin -->\n(.*)\n<!-- solvers:end -->", readme, re.S)
    assert block is not None
    assert block.group(1) == readme_block([nv.solver_info(n) for n in builtin_solvers()]), \
        "the README's solver table is stale: run nmpc-vpc solvers --update-readme"
    md_rows = {cells[0].strip("` ").removesuffix("` (default)"): cells
               for line in block.group(1).splitlines() if line.startswith("| `")
               for cells in [[c.strip() for c in line.strip("|").split("|")]]}
    assert main(["solvers"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == " ".join([*COLUMNS, "version"]).split()
    for name in nv.available_solvers():
        row = next(line for line in lines if line.split()[0] == name)
        cli = re.split(r"\s{2,}", row.strip())
        assert [c.replace("`", "") for c in md_rows[name]][1:] == cli[1:-1], name


def test_qpsolvers_warm_starts_are_described_as_they_are(capsys):
    from pathlib import Path

    assert main(["solvers", "--qpsolvers"]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines()
               if line.startswith("qpsolvers:osqp")).split()
    assert row[row.index("qpsolvers") + 1] == "primal"  # a primal start, nothing else
    assert row[row.index("qpsolvers") + 4] == "-"  # set up anew at every call
    readme = (Path(__file__).parent.parent / "README.md").read_text()
    assert "cold solves only" not in readme and "`initvals`, the primal point only" in readme


def test_solvers_update_readme_rewrites_the_block(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n<!-- solvers:begin -->\nold\n<!-- solvers:end -->\ntail\n")
    assert main(["solvers", "--update-readme", "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert "old" not in text and "| `daqp` (default) |" in text and text.endswith("tail\n")
    readme.write_text("no markers\n")
    assert main(["solvers", "--update-readme", "--readme", str(readme)]) == 2
    assert "no section <!-- solvers:begin -->" in capsys.readouterr().err
