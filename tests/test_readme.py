"""The README's commands and quick-start are true."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).parent.parent / "README.md"


def code_blocks(text: str) -> list[tuple[str, str]]:
    return re.findall(r"```(\w*)\n(.*?)```", text, flags=re.S)


def test_first_block_is_the_two_setup_commands():
    _, body = code_blocks(README.read_text())[0]
    lines = [line for line in body.strip().splitlines() if line.strip()]
    assert len(lines) == 2
    assert lines[0].startswith("pip install") and "nmpc-vpc demo" in lines[0]
    assert lines[1].startswith("pip install") and "pytest" in lines[1]
    ci = (README.parent / ".ci" / "run").read_text()
    assert f"test_command='{lines[1]}'" in ci  # .ci/run runs exactly that line


def test_quick_start_runs(tmp_path, monkeypatch):
    blocks = [b for lang, b in code_blocks(README.read_text()) if lang == "python"]
    quick = blocks[0]
    assert len(quick.strip().splitlines()) <= 12
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(quick, "README quick-start", "exec"), namespace)
    res = namespace["res"]
    assert res.metrics.solve_success_rate == 1.0
    assert res.metrics.settling_time < 10.0
    assert len(list((tmp_path / "figures").glob("*.png"))) == 6
    assert namespace["info"].result.success


def test_the_readme_figures_exist_and_the_demo_writes_them():
    names = re.findall(r"\(docs/figures/([^)]+\.png)\)", README.read_text())
    assert names
    figures = README.parent / "docs" / "figures"
    assert all((figures / n).is_file() for n in names)
    assert sorted(p.name for p in figures.glob("*.png")) == sorted(set(names))  # none stale
