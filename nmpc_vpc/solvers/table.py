"""The solver table: one source for ``nmpc-vpc solvers`` and the README's table.

Both are made here from the registry's :class:`SolverInfo` entries, with the same columns;
the command line adds the installed version. ``nmpc-vpc solvers --update-readme``
rewrites the README's block between ``<!-- solvers:begin -->`` and ``<!-- solvers:end -->``
(a test checks that it is current).
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

from .base import SolverInfo
from .registry import QPSOLVERS_PREFIX
from .solver import DEFAULT_SOLVER

#: The columns of the table (the command line appends "version"), and what they say.
COLUMNS = ("solver", "kind", "warm", "duals", "infeas.", "in-place", "matrices", "convergent")
LEGEND = ("warm: takes a warm start (primal: the primal point only); duals: returns "
          "multipliers; infeas.: detects infeasibility; in-place: updates its workspace for "
          "the next QP of the same structure (-: sets up anew at every solve); matrices: what it "
          "takes natively (stage-structured: the OcpQP of qp_form='structured', solved "
          "on its stages; the others get it assembled sparse); convergent: solves every "
          "convex QP (no: a method as published, which cannot).")


def _yes(flag: bool) -> str:
    return "yes" if flag else "-"


def _warm(info: SolverInfo) -> str:
    if not info.warm_start:
        return "-"
    # qpsolvers sets a solver up anew at every call and passes a primal start only
    # (``initvals``), to the solvers whose wrapper reads it.
    return "primal" if info.name.startswith(QPSOLVERS_PREFIX) else "yes"


def solver_rows(infos: Sequence[SolverInfo], markdown: bool = False,
                versions: bool = False) -> list[list[str]]:
    """One row per solver under :data:`COLUMNS` (plus the version with ``versions``)."""
    rows = []
    for i in infos:
        name = f"`{i.name}`" if markdown else i.name
        if i.name == DEFAULT_SOLVER:
            name += " (default)"
        matrices = ", ".join(k for k, on in (("dense", i.dense), ("sparse", i.sparse),
                                             ("stage-structured", i.structured)) if on)
        row = [name, i.kind, _warm(i), _yes(i.duals), _yes(i.detects_infeasibility),
               _yes(i.stateful_update), matrices or "-",
               "yes" if i.convergent else "no"]
        if versions:
            row.append(i.version or "?")
        rows.append(row)
    return rows


def readme_block(infos: Sequence[SolverInfo]) -> str:
    """The README's solver table (between its ``solvers`` markers)."""
    header = "| " + " | ".join(COLUMNS) + " |\n|" + "|".join("---" for _ in COLUMNS) + "|\n"
    body = "\n".join("| " + " | ".join(r) + " |" for r in solver_rows(infos, markdown=True))
    text = (f"{LEGEND} `nmpc-vpc solvers` prints this table with the installed versions "
            "(`--qpsolvers`: with the solvers reachable as `qpsolvers:<name>`).")
    return f"{header}{body}\n\n{textwrap.fill(text, 92)}"
