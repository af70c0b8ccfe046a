"""Benchmark suites: small TOML files naming the configurations to run.

A suite file holds one ``[bench]`` table with any of the ``nmpc-vpc bench`` options::

    [bench]
    scenarios = ["paper-circle", "paper-figure8"]
    formulations = ["ltv"]
    horizons = [3, 20]
    control_horizon = 2
    solvers = ["daqp", "osqp", "clarabel", "proxsuite", "vpcdnn", "grnn"]  # or "all"
    tol = 1e-6
    repeat = 1
    warm = true
    python_step = false  # true: every solver through the Python step (same glue)

Options given on the command line override the file.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from ..errors import UsageError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

KEYS = {"scenarios", "formulations", "horizons", "control_horizon", "solvers", "tol",
        "repeat", "seed", "duration", "warm", "python_step", "description"}
LISTS = ("scenarios", "formulations", "horizons", "solvers")


def load_suite(path: str | Path) -> dict[str, Any]:
    """Read a suite file into ``nmpc-vpc bench`` option values."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"suite file {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"suite file {path} is not valid TOML: {exc}") from None
    table = data.get("bench")
    if not isinstance(table, dict):
        raise UsageError(f"suite file {path} needs a [bench] table")
    unknown = sorted(set(table) - KEYS)
    if unknown:
        raise UsageError(f"suite file {path}: unknown keys {', '.join(unknown)}; legal: "
                         f"{', '.join(sorted(KEYS))}")
    out = dict(table)
    out.pop("description", None)
    for key in LISTS:
        if key in out:
            v = out[key]
            if key == "solvers" and v == "all":
                out.pop(key)
                continue
            out[key] = ",".join(map(str, v)) if isinstance(v, list) else str(v)
    return out
