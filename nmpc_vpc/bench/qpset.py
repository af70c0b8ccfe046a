"""QP-set benchmark: solvers on saved QPs, scored as qpbenchmark scores them.

Success means *our* residuals meet the tolerance (qpbenchmark's definition, plus the
multiplier signs). Aggregates per solver:

- success rate at the tolerance;
- shifted geometric means (``shgeom(v) = exp(mean(log(v + sh))) - sh``) of the runtime,
  normalized so that the best solver scores 1, and of each residual, in absolute terms.
  qpbenchmark shifts runtimes by 10 (seconds): that would flatten the microsecond solves
  here, so the runtime shift is **10 us**; the residual shift is **10 tol**. Residual
  means far below their shift are rounding noise (exact solvers reach 1e-16) and are
  reported as 0: normalizing those by the best solver, as qpbenchmark does, would divide
  by noise. As in qpbenchmark, a failed solve counts with the time limit (here: 10 times
  the slowest runtime observed on that problem, at least 1 ms) and its residuals as they
  are, capped at 1;
- Dolan-More performance profiles: ``rho_s(tau)``, the fraction of problems solver
  ``s`` solves within ``tau`` times the fastest solver's runtime on that problem.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FileFormatError
from ..qp import QP

#: Columns of a QP-set results row (one row per problem, solver and repeat).
COLUMNS = ("problem", "solver", "repeat", "status", "success", "runtime", "setup_time",
           "solve_time", "iterations", "primal", "dual", "gap", "dual_sign", "objective",
           "warm", "worker")
RUNTIME_SHIFT = 1e-5  # seconds


def _natural_key(path: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def load_qp_set(path: str | Path) -> list[tuple[str, QP]]:
    """Every ``.npz`` QP in a folder (natural order), or a single file.

    Raises :class:`~nmpc_vpc.errors.FileFormatError` when there is no such folder or file,
    no ``.npz`` file in the folder, or a file that is not a QP (the message names it), and
    the ``QPValidationError`` of a QP whose data are invalid (likewise).
    """
    path = Path(path)
    files = [path] if path.is_file() else sorted(path.glob("*.npz"), key=_natural_key)
    if not files:
        where = " does not exist" if not path.exists() else ""
        raise FileFormatError(f"{path}{where}: no .npz QP files there (write some with "
                              "'nmpc-vpc export-qps SCENARIO --out DIR').", path)
    return [(f.stem, QP.load(f)) for f in files]


_NUMBERED = re.compile(r"^(.*?)(\d+)$")


def sequence_reason(problems: Sequence[tuple[str, QP]]) -> str | None:
    """Why the problems do not form a sequence (None: they do).

    A sequence is what ``nmpc-vpc export-qps`` writes of one closed loop: at least two
    files named one prefix and a step number (``paper-figure8_paper_00003``), in order,
    of QPs of one shape. Along such a set a warm start from the previous QP is what a
    controller gives its solver; between unrelated QPs it is not.
    """
    if len(problems) < 2:
        return "a single QP"
    matches = [_NUMBERED.match(name) for name, _ in problems]
    if not all(matches):
        name = next(n for (n, _), m in zip(problems, matches, strict=True) if m is None)
        return f"{name!r} does not end in a step number"
    if len({m.group(1) for m in matches}) > 1:
        return "the file names have different prefixes"
    shapes = {qp.structure() for _, qp in problems}
    if len(shapes) > 1:
        return f"the QPs have {len(shapes)} different shapes"
    return None


def run_qp_set(problems: Sequence[tuple[str, QP]], solvers: Iterable[str], tol: float = 1e-6,
               repeat: int = 1, warm: bool = False, worker: str = "",
               on_solve: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """Solve every problem with every solver ``repeat`` times; one row per solve.

    ``warm=True`` solves the set in order with one stateful solver per back-end
    (workspace reuse and warm starts from the previous problem, as along a closed loop),
    carried over only between consecutive QPs of the same shape: a QP of another shape
    gets a fresh solver and a cold start (its row says ``warm = False``). ``warm=False``
    solves each problem cold. :func:`sequence_reason` tells whether a set is a sequence,
    along which warm starts make sense.
    """
    from ..solvers import make_solver

    rows = []
    for name in solvers:
        for r in range(repeat):
            stateful, shape, prev = None, None, None
            for pname, qp in problems:
                warmed = False
                if warm:
                    if qp.structure() != shape:  # nothing carries over to another shape
                        stateful, shape, prev = make_solver(name, tol=tol), qp.structure(), None
                    warmed = prev is not None
                    res = stateful.solve(qp, warm_start=prev)
                    prev = res if res.x is not None else None
                else:
                    res = make_solver(name, tol=tol).solve(qp)
                rr = res.residuals
                rows.append({"problem": pname, "solver": name, "repeat": r,
                             "status": res.status.value, "success": res.success,
                             "runtime": res.setup_time + res.solve_time,
                             "setup_time": res.setup_time, "solve_time": res.solve_time,
                             "iterations": res.iterations, "primal": rr.primal,
                             "dual": rr.dual, "gap": rr.gap, "dual_sign": rr.dual_sign,
                             "objective": res.objective, "warm": warmed, "worker": worker})
                if on_solve is not None:
                    on_solve()
    return rows


def shifted_geometric_mean(values: Any, shift: float) -> float:
    """``exp(mean(log(v + shift))) - shift``."""
    v = np.asarray(values, dtype=float)
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def _median_rows(rows: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    """One entry per (solver, problem): the median runtime over repeats."""
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for row in rows:
        key = (row["solver"], row["problem"])
        out.setdefault(key, {**row, "runtimes": []})["runtimes"].append(row["runtime"])
    for entry in out.values():
        entry["runtime"] = float(np.median(entry["runtimes"]))
    return out


def aggregate(rows: list[dict[str, Any]], tol: float) -> list[dict[str, Any]]:
    """Per-solver qpbenchmark metrics (see the module docstring)."""
    med = _median_rows(rows)
    solvers = sorted({s for s, _ in med})
    problems = sorted({p for _, p in med})
    limit = {p: max(1e-3, 10 * max(med[s, p]["runtime"] for s in solvers if (s, p) in med))
             for p in problems}
    stats = []
    for s in solvers:
        entries = [med[s, p] for p in problems if (s, p) in med]
        ok = np.array([e["success"] for e in entries])
        rt = np.array([e["runtime"] if e["success"] else limit[e["problem"]] for e in entries])
        res = {k: np.minimum(np.array([e[k] for e in entries], float), 1.0)
               for k in ("primal", "dual", "gap")}
        stats.append({"solver": s, "problems": len(entries),
                      "success_rate": float(ok.mean()),
                      "runtime_shgeom": shifted_geometric_mean(rt, RUNTIME_SHIFT),
                      "runtime_median": float(np.median([e["runtime"] for e in entries])),
                      **{f"{k}_shgeom": _residual_mean(v, 10 * tol) for k, v in res.items()}})
    best = min((st["runtime_shgeom"] for st in stats), default=1.0)
    for st in stats:  # normalized: the fastest solver scores 1
        st["runtime_shgeom_normalized"] = st["runtime_shgeom"] / best if best > 0 else math.nan
    return stats


def _residual_mean(values: np.ndarray, shift: float) -> float:
    m = shifted_geometric_mean(values, shift)
    return 0.0 if m < 1e-6 * shift else m


def performance_profiles(rows: list[dict[str, Any]], taus: np.ndarray | None = None
                         ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Dolan-More profiles of runtime: ``(taus, {solver: rho(tau)})``."""
    med = _median_rows(rows)
    solvers = sorted({s for s, _ in med})
    problems = sorted({p for _, p in med})
    best = {}
    for p in problems:
        times = [med[s, p]["runtime"] for s in solvers if (s, p) in med and med[s, p]["success"]]
        best[p] = min(times) if times else math.nan
    taus = np.logspace(0, 3, 200) if taus is None else taus
    profiles = {}
    for s in solvers:
        ratios = np.array([med[s, p]["runtime"] / best[p] if (s, p) in med and med[s, p][
            "success"] and np.isfinite(best[p]) else math.inf for p in problems])
        profiles[s] = np.array([np.mean(ratios <= tau) for tau in taus])
    return taus, profiles
