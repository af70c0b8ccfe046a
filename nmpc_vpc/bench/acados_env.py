"""Finding the acados virtual environment that the benchmark scripts run acados in.

acados' wheel ships a CasADi of its own, so it lives in a venv apart from the project's
(``benchmarks/acados_baseline.py --setup`` creates it); the scripts that compare against
it ask that script for the venv's Python.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def acados_python(script: Path) -> str | None:
    """The acados venv's Python as ``script --python-path`` reports it (``script``:
    ``benchmarks/acados_baseline.py``), or None when the venv is not set up."""
    proc = subprocess.run([sys.executable, str(script), "--python-path"],
                          capture_output=True, text=True)
    path = proc.stdout.strip()
    return path if proc.returncode == 0 and path and Path(path).exists() else None
