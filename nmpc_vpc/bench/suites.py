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
    batch = 1            # B > 1: B controllers per configuration, stepped together

Options given on the command line override the file. Every key is checked against its
type and range (:data:`SCHEMA`), names against the registries of scenarios, formulations
and solvers; a wrong key, type or value is a :class:`~nmpc_vpc.errors.UsageError` (one
line naming the file, the key and what is legal; exit status 2 from the CLI).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

from ..checks import is_integer
from ..errors import UsageError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: key -> what it must be: "scenario" / "formulation" / "solver" (a non-empty list of
#: registered names), "horizons" (a non-empty list of positive integers), "positive int",
#: "non-negative int", "positive number" (finite), "bool" or "text".
SCHEMA = {"scenarios": "scenario", "formulations": "formulation", "solvers": "solver",
          "horizons": "horizons", "control_horizon": "positive int", "repeat": "positive int",
          "seed": "non-negative int", "tol": "positive number", "duration": "positive number",
          "warm": "bool", "python_step": "bool", "batch": "positive int",
          "description": "text"}
KEYS = set(SCHEMA)
LISTS = ("scenarios", "formulations", "horizons", "solvers")
_EXAMPLES = {"scenarios": '["paper-circle"]', "formulations": '["ltv"]',
             "solvers": '["daqp", "osqp"]', "horizons": "[3, 20]", "control_horizon": "2",
             "repeat": "3", "seed": "0", "tol": "1e-6", "duration": "10.0", "warm": "true",
             "python_step": "false", "batch": "64", "description": '"what this suite measures"'}


def legal_names(kind: str) -> list[str]:
    """The registered names of a ``"scenario"``, ``"formulation"`` or ``"solver"``."""
    if kind == "scenario":
        from ..scenarios import available_scenarios

        return available_scenarios()
    if kind == "formulation":
        from ..formulations import FORMULATIONS

        return list(FORMULATIONS)
    from ..solvers import available_solvers, qpsolvers_solvers
    from ..solvers.registry import QPSOLVERS_PREFIX

    return available_solvers() + [QPSOLVERS_PREFIX + n for n in qpsolvers_solvers()]


def load_suite(path: str | Path) -> dict[str, Any]:
    """Read and check a suite file into ``nmpc-vpc bench`` option values.

    Lists come back as comma-separated text (as on the command line); ``solvers = "all"``
    comes back as no ``solvers`` key (all available solvers).
    """
    path = Path(path)
    where = f"suite file {path}"
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise UsageError(f"{where} does not exist") from None
    except IsADirectoryError:
        raise UsageError(f"{where} is a folder; give a .toml file") from None
    except OSError as exc:
        raise UsageError(f"{where} cannot be read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(f"{where} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                         f"{exc.start}); a suite file is TOML, saved as UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{where} is not valid TOML: {exc}") from None
    table = data.get("bench")
    if not isinstance(table, dict):
        raise UsageError(f"{where} needs a [bench] table")
    others = sorted(set(data) - {"bench"})
    if others:
        raise UsageError(f"{where}: unknown table or key {', '.join(others)} outside [bench]; "
                         "a suite file holds one [bench] table")
    unknown = sorted(set(table) - KEYS)
    if unknown:
        raise UsageError(f"{where}: unknown keys {', '.join(unknown)}; legal: "
                         f"{', '.join(sorted(KEYS))}")
    out = {}
    for key, value in table.items():
        check_value(where, key, value)
        if key == "description" or (key == "solvers" and value == "all"):
            continue
        out[key] = ",".join(map(str, value)) if key in LISTS else value
    return out


def check_value(where: str, key: str, value: Any) -> None:
    """Raise a one-line :class:`UsageError` unless ``value`` is legal for ``key``."""
    kind = SCHEMA[key]
    shown = f"{key} = {_toml(value)}"
    example = f"e.g. {key} = {_EXAMPLES[key]}"
    if kind in ("scenario", "formulation", "solver"):
        if kind == "solver" and value == "all":
            return
        also = ', or solvers = "all"' if kind == "solver" else ""
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise UsageError(f"{where}: {shown} is not a list of {kind} names; write "
                             f"{example}{also}")
        if not value:
            raise UsageError(f"{where}: {shown} is empty; list at least one {kind}, "
                             f"{example}{also}")
        legal = legal_names(kind)
        for name in value:
            if name not in legal:
                raise UsageError(f"{where}: {key}: unknown {kind} {name!r}; legal: "
                                 f"{', '.join(legal)}")
    elif kind == "horizons":
        if not isinstance(value, list) or not value or not all(
                is_integer(v) and v >= 1 for v in value):
            raise UsageError(f"{where}: {shown} is not a non-empty list of positive integers; "
                             f"write {example}")
    elif kind.endswith(" int"):
        low = 1 if kind == "positive int" else 0
        if not (is_integer(value) and value >= low):
            raise UsageError(f"{where}: {shown} is not a {kind.replace('int', 'integer')}; "
                             f"write {example}")
    elif kind == "positive number":
        if not (isinstance(value, (int, float)) and not isinstance(value, bool)
                and math.isfinite(value) and value > 0):
            raise UsageError(f"{where}: {shown} is not a positive finite number; write "
                             f"{example}")
    elif kind == "bool":
        if not isinstance(value, bool):
            raise UsageError(f"{where}: {shown} is not a boolean; write {key} = true or "
                             f"{key} = false")
    elif not isinstance(value, str):
        raise UsageError(f"{where}: {shown} is not text; write {example}")


def _toml(value: Any, width: int = 60) -> str:
    """A value as TOML spells it (shortened), for messages."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float) and not math.isfinite(value):
        text = "nan" if math.isnan(value) else "inf" if value > 0 else "-inf"
    elif isinstance(value, list):
        text = "[" + ", ".join(_toml(v, width) for v in value) + "]"
    elif isinstance(value, dict):
        text = "{" + ", ".join(f"{k} = {_toml(v, width)}" for k, v in value.items()) + "}"
    elif isinstance(value, str):
        text = json.dumps(value)
    else:
        text = str(value)
    return text if len(text) <= width else text[:width - 3] + "..."
