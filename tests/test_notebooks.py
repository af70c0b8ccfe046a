"""Every notebook runs top to bottom in a fresh kernel, on quick settings.

The notebooks assert their own key numbers (for example that the corrected VPCDNN
solved every QP of the run), so a failing assertion fails this test.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
#: How many figures each notebook shows (at least).
FIGURES = {"01_reproducing_the_paper": 8, "02_swapping_solvers": 1,
           "03_inside_the_networks": 3, "04_your_own_model": 1, "05_general_problems": 7}


def test_there_are_five_notebooks():
    assert len(NOTEBOOKS) == 5


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, monkeypatch, tmp_path):
    monkeypatch.setenv("NMPC_VPC_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), \
        "notebooks are committed without outputs"
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "error"]
    assert not errors
    # A cell that shows a figure must show a picture, not "<Figure size 600x400 ...>".
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        texts = [o.get("data", {}).get("text/plain", "") for o in cell.outputs]
        assert not any(str(t).startswith("<Figure size") for t in texts), cell.source
    pictures = sum("image/png" in o.get("data", {}) for c in nb.cells
                   if c.cell_type == "code" for o in c.outputs)
    assert pictures >= FIGURES[path.stem], (path.stem, pictures)
