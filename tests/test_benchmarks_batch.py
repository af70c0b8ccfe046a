"""benchmarks/batch_throughput.py at a tiny size: every path runs, and the batched
inputs equal the one-at-a-time ones."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "batch_throughput.py"


@pytest.fixture(scope="module")
def bt():
    spec = importlib.util.spec_from_file_location("batch_throughput", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_tiny_run_writes_what_it_measured(bt, tmp_path):
    assert bt.main(["--size", "3", "--steps", "3", "--rounds", "1", "--horizons", "3",
                    "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "batch_throughput.json").read_text())
    rows = data["results"][0]["rows"]
    assert [r["path"] for r in rows] == [p[0] for p in bt.PATHS]
    for r in rows:
        assert r["B"] == 3 and r["throughput"] > 0 and r["solved"] == 1.0
        assert r["max_input_difference_to_sequential"] == 0.0
    assert next(r for r in rows if r["path"] == bt.REFERENCE)["ratio_to_reference"] == 1.0
    assert data["machine"]["cpu"] and "batch_throughput.py" in data["command"]
    assert "| N | path |" in (tmp_path / "batch_throughput.md").read_text()


def test_update_marked_section(tmp_path):
    from nmpc_vpc.bench.report import update_marked_section

    f = tmp_path / "README.md"
    f.write_text("# Title\n")
    update_marked_section(f, "x", "first", heading="Section")
    assert f.read_text() == "# Title\n\n## Section\n\n<!-- x:begin -->\nfirst\n<!-- x:end -->\n"
    update_marked_section(f, "x", "second")
    assert "second" in f.read_text() and "first" not in f.read_text()
    assert f.read_text().count("## Section") == 1


def test_update_marked_section_refuses_damaged_markers(tmp_path):
    from nmpc_vpc.bench.report import update_marked_section

    f = tmp_path / "README.md"
    for text in ("<!-- x:begin -->\nold\n## Other\nkeep\n",
                 "<!-- x:end -->\n<!-- x:begin -->\n"):
        f.write_text(text)
        with pytest.raises(ValueError, match="must appear once each"):
            update_marked_section(f, "x", "new")
        assert f.read_text() == text  # untouched
