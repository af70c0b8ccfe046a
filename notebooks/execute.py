"""Run the notebooks top to bottom and write the executed copies (with outputs).

The committed notebooks carry no outputs; this regenerates them in one command:

    python notebooks/execute.py                   # full settings, into results/notebooks
    python notebooks/execute.py --quick           # the test suite's short runs

Needs the dev extra (nbclient, ipykernel).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import nbformat
from nbclient import NotebookClient


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/notebooks", help="output folder")
    ap.add_argument("--quick", action="store_true", help="short runs (NMPC_VPC_QUICK=1)")
    args = ap.parse_args()
    if args.quick:
        os.environ["NMPC_VPC_QUICK"] = "1"
    here = Path(__file__).parent
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for path in sorted(here.glob("*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        NotebookClient(nb, timeout=1800, kernel_name="python3",
                       resources={"metadata": {"path": str(out)}}).execute()
        nbformat.write(nb, out / path.name)
        print(f"executed {path.name} -> {out / path.name}")


if __name__ == "__main__":
    main()
