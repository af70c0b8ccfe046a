"""Control-step time against the horizon N: condensed and structured QPs, acados (issue 13).

Closed loops with the full control horizon (Nu = N) for N in {3, 10, 20, 50, 100, 200}:

- ``figure8``: the paper's figure 8 with our tuning,
  ``NMPC(model, reference, **{**paper_figure8(tuning="tuned").controller,
  "formulation": "rti", "horizon": N, "control_horizon": N})`` (dt = 0.1 s, hard
  increment bounds);
- ``cartpole``: the cart-pole swing-up, ``cartpole_scenario(horizon=N)`` (dt = 0.05 s: a
  longer horizon is a longer preview).

Paths (each a controller configuration):

- ``condensed + daqp``: the condensed QP, compiled step (``codegen="auto"``), only for
  N <= ``--condensed-max-n`` (default 20): its symbolic build grows like N^2 (N = 50 takes
  minutes to compile); ``condensed + <solver>`` likewise for each other of
  ``--condensed-solvers`` (``vpcdnn``, say: the dense network beside the one on stages);
- ``structured + <solver>``: ``qp_form="structured"`` with each of ``--solvers`` that is
  registered (default riccati, vpcdnn, clarabel, osqp, qpsolvers:piqp, proxsuite; a
  solver not registered is skipped with a message; those without the stage structure get
  the QP assembled sparse by the solver registry); ``structured + riccati`` and
  ``structured + vpcdnn`` (the neural network, its steps Riccati recursions, §12.7) run
  the compiled structured step (one kernel call per step, docs/formulation.md §12.5);
- ``structured + <solver>, condensed fully`` / ``, blocks of M`` (each of ``--partial``,
  default ``daqp:full``): the structured QP partially condensed (``condensed_horizon``,
  docs/formulation.md §12.8) into one block or blocks of M stages (skipped where M does
  not divide N), so that a dense solver runs at every N with a build linear in N;
- ``structured + riccati, Python step`` (with ``--python-step``): the same with
  ``compiled_step=False``, what the compiled step saves;
- ``acados SQP_RTI``: partial condensing HPIPM, SPEED_ABS, through its Cython interface in
  a venv of its own (``benchmarks/acados_baseline.py --problem ... --horizon N``; its
  JSON's notes state every difference to nmpc-vpc's problem); skipped with a message when
  the venv is missing (``python benchmarks/acados_baseline.py --setup`` creates it).

Set-up per configuration: constructing the controller and its first step (where the
compiled code is built), each with an empty code cache of its own (``NMPC_VPC_CACHE``,
and the process's build cache cleared, unless ``--keep-cache``), after a warm-up that
loads what a process loads once (numba kernels); for acados, code generation,
compilation and loading. Then ``--rounds`` rounds, round-robin over the paths at each N
(acados as a subprocess in the same rounds, its build reused after the first), of
``--steps`` closed-loop steps each, the first ``--warmup`` steps excluded. Reported per
configuration: median and p95 of the per-step wall time pooled over the rounds, the
build and solve medians of ``StepInfo`` (acados: its solve call and ``time_tot``), the
fraction of QPs solved, the median over rounds of the ratio of its per-round median to
the reference path's, and the largest state difference of its closed loop to the
reference path's (``condensed + daqp`` where it runs, else ``structured + clarabel``).
The growth exponent of each path is the least squares slope of log t on log N over 20 <=
N <= 200. A path whose round took longer than ``--budget`` seconds is not run at larger
N (reported as skipped).

    python benchmarks/horizon_scaling.py                    # writes results/horizon_scaling
    python benchmarks/horizon_scaling.py --update-readme    # and the table in the README
    python benchmarks/horizon_scaling.py --quick            # smoke run (N = 3, 10; no acados)
    python benchmarks/horizon_scaling.py --problems cartpole --horizons 20,50 --solvers osqp
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import nmpc_vpc as nv
from nmpc_vpc.bench.acados_env import acados_python
from nmpc_vpc.bench.machine import machine_info, package_versions
from nmpc_vpc.bench.report import markdown_table, update_marked_section, write_json
from nmpc_vpc.condensing import BUILD_CACHE
from nmpc_vpc.simulate import plant_stepper

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
ACADOS_SCRIPT = HERE / "acados_baseline.py"
PROBLEMS = ("figure8", "cartpole")
HORIZONS = (3, 10, 20, 50, 100, 200)
SOLVERS = ("riccati", "vpcdnn", "clarabel", "osqp", "qpsolvers:piqp", "proxsuite")
DEFAULT_STEPS = {"figure8": 100, "cartpole": 80}
CONDENSED = "condensed + daqp"
STRUCTURED_REFERENCE = "structured + clarabel"
ACADOS = "acados SQP_RTI"
PYTHON_RICCATI = "structured + riccati, Python step"
FIT_RANGE = (20, 200)
SETUP_LIMIT_S = 30.0  # issue 13: set-up plus compilation within 30 s for any N <= 200


@dataclass(frozen=True)
class Path_:
    """One controller configuration (a column of the table)."""

    label: str
    qp_form: str | None = None  # None: acados
    solver: str | None = None
    compiled_step: bool | None = None  # False: the Python step (NMPC's option)
    block: int | None = None  # partial condensing into blocks of this many stages (0: one)

    def condensed_horizon(self, N: int) -> int | None:
        """NMPC's ``condensed_horizon`` at N (None: none, or M does not divide N)."""
        if self.block is None:
            return None
        if self.block == 0:
            return 1
        return N // self.block if N % self.block == 0 and self.block <= N else None

    def runs_at(self, N: int) -> bool:
        return self.block is None or self.condensed_horizon(N) is not None

    @property
    def acados(self) -> bool:
        return self.qp_form is None


# ------------------------------------------------------------------------ analysis
def growth_exponent(horizons: Sequence[float], times: Sequence[float],
                    lo: float = FIT_RANGE[0], hi: float = FIT_RANGE[1]) -> float:
    """The least-squares slope of log t on log N over ``lo <= N <= hi`` (NaN with fewer
    than two finite points): t ~ c N^slope."""
    n = np.asarray(horizons, float)
    t = np.asarray(times, float)
    keep = (n >= lo) & (n <= hi) & np.isfinite(t) & (t > 0)
    if np.count_nonzero(keep) < 2 or np.unique(n[keep]).size < 2:
        return math.nan
    slope, _ = np.polyfit(np.log(n[keep]), np.log(t[keep]), 1)
    return float(slope)


def _stats(a: np.ndarray) -> tuple[float, float]:
    if a.size == 0:
        return math.nan, math.nan
    return float(np.median(a)), float(np.percentile(a, 95))


# ------------------------------------------------------------------ nmpc-vpc runs
def scenario(problem: str, N: int):
    """The scenario of ``problem`` (its x0, dt, model, reference) at horizon N."""
    if problem == "figure8":
        return nv.scenarios.paper_figure8(tuning="tuned")
    if problem == "cartpole":
        return nv.scenarios.cartpole_scenario(horizon=N)
    raise SystemExit(f"unknown problem {problem!r}; use {', '.join(PROBLEMS)}")


def make_controller(problem: str, N: int, path: Path_) -> nv.NMPC:
    """The controller of ``path`` on ``problem`` at N = Nu."""
    sc = scenario(problem, N)
    cond = path.condensed_horizon(N)
    if problem == "figure8":
        return nv.NMPC(sc.model, sc.reference, **{
            **sc.controller, "formulation": "rti", "horizon": N, "control_horizon": N,
            "solver": path.solver, "qp_form": path.qp_form,
            "compiled_step": path.compiled_step, "condensed_horizon": cond})
    return nv.NMPC(sc.problem, solver=path.solver, qp_form=path.qp_form,
                   compiled_step=path.compiled_step, condensed_horizon=cond)


def solver_registered(name: str) -> bool:
    """Whether nmpc-vpc can make solver ``name`` here (registered and installed)."""
    if name in nv.available_solvers(include_qpsolvers=True):
        return True
    try:
        nv.make_solver(name)
    except Exception:
        return False
    return True


def closed_loop(ctrl: nv.NMPC, sc, steps: int) -> dict[str, np.ndarray]:
    """``steps`` control steps against the scenario's plant, from its x0 after a reset;
    the wall time of each ``ctrl.step`` and what its StepInfo says."""
    plant = plant_stepper(sc.model, sc.dt, "auto")
    ctrl.reset()
    x = np.array(sc.x0, dtype=float)
    states, inputs = [x], []
    wall, build, solve = (np.zeros(steps) for _ in range(3))
    solved = np.zeros(steps, bool)
    fallback = np.zeros(steps, bool)
    iters = np.zeros(steps)
    perf = time.perf_counter
    for k in range(steps):
        t0 = perf()
        u, info = ctrl.step(x, k * sc.dt)
        wall[k] = perf() - t0
        r = info.result
        build[k], solve[k] = info.build_time, info.solve_time
        solved[k] = r is not None and r.success
        fallback[k] = info.fallback is not None
        iters[k] = info.qp_iterations
        inputs.append(np.array(u, dtype=float))
        x = plant(x, u)
        states.append(x)
    return {"step_time": wall, "build_time": build, "solve_time": solve, "solved": solved,
            "fallback": fallback, "qp_iterations": iters, "state": np.array(states),
            "input": np.array(inputs)}


def set_up(problem: str, N: int, path: Path_, cache: Path | None) -> dict[str, Any]:
    """Construct the controller and run its first step, timed (``cache``: an empty code
    cache of its own; None: the default cache)."""
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        os.environ["NMPC_VPC_CACHE"] = str(cache)
        BUILD_CACHE.clear()  # the build functions this process made: none to share
    sc = scenario(problem, N)
    out: dict[str, Any] = {"error": None}
    try:
        t0 = time.perf_counter()
        ctrl = make_controller(problem, N, path)
        t1 = time.perf_counter()
        ctrl.step(np.array(sc.x0, dtype=float), 0.0)
        t2 = time.perf_counter()
    except Exception as exc:  # a broken configuration is a row, not a crashed benchmark
        out["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
        return out
    out.update(ctrl=ctrl, sc=sc, construct_s=t1 - t0, first_step_s=t2 - t1,
               setup_s=t2 - t0, compiled_step=bool(ctrl.compiled_step))
    return out


# ---------------------------------------------------------------------- acados runs
def run_acados(python: str, problem: str, N: int, steps: int, build_root: Path,
               reuse: bool) -> dict[str, Any]:
    """One acados closed loop (a subprocess); ``{"error": ...}`` when it fails."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "acados.json"
        cmd = [python, str(ACADOS_SCRIPT), "--problem", problem, "--horizon", str(N),
               "--steps", str(steps), "--out", str(out), "--quiet",
               "--build-dir", str(build_root / f"{problem}_N{N}")]
        if reuse:
            cmd.append("--reuse-build")
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0 or not out.exists():
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            return {"error": f"acados failed (exit {proc.returncode}): {tail[:300]}"}
        res = json.loads(out.read_text())
        res["process_s"] = wall
        return res


# ----------------------------------------------------------------------- the sweep
def partial_paths(spec: str) -> list[Path_]:
    """The paths of ``--partial``: ``solver:full`` or ``solver:M``, comma-separated."""
    out = []
    for item in (i for i in spec.split(",") if i):
        solver, _, block = item.partition(":")
        if block == "full":
            out.append(Path_(f"structured + {solver}, condensed fully", "structured", solver,
                             block=0))
        elif block.isdigit() and int(block) >= 1:
            out.append(Path_(f"structured + {solver}, blocks of {block}", "structured",
                             solver, block=int(block)))
        else:
            raise SystemExit(f"--partial {item!r}: give solver:full or solver:M (M >= 1 "
                             "stages per block)")
    return out


def paths_for(solvers: Sequence[str], condensed: bool, acados: bool,
              python_step: bool = False, condensed_solvers: Sequence[str] = ("daqp",),
              partial: Sequence[Path_] = ()) -> list[Path_]:
    out = [Path_(f"condensed + {s}", "condensed", s) for s in condensed_solvers] \
        if condensed else []
    out += [Path_(f"structured + {s}", "structured", s) for s in solvers]
    out += list(partial)
    if python_step and "riccati" in solvers:  # what the compiled structured step saves
        out.append(Path_(PYTHON_RICCATI, "structured", "riccati", compiled_step=False))
    if acados:
        out.append(Path_(ACADOS))
    return out


def measure(problems: Sequence[str] = PROBLEMS, horizons: Sequence[int] = HORIZONS,
            solvers: Sequence[str] = SOLVERS, rounds: int = 3,
            steps: int | dict[str, int] | None = None, warmup: int = 2,
            condensed_max_n: int = 20, acados: str | None = None,
            budget: float = 240.0, fresh_cache: bool = True,
            log: Any = print, checkpoint: Any = None,
            python_step: bool = False, condensed_solvers: Sequence[str] = ("daqp",),
            partial: Sequence[Path_] = ()) -> dict[str, Any]:
    """Run the sweep; returns ``{"rows": [...], "exponents": {...}, "skipped": [...]}``.

    ``steps``: closed-loop steps per round (one number, or per problem; None: the
    defaults). ``acados``: the acados venv's python (None: no acados). ``checkpoint``:
    called with the rows so far after each (problem, N)."""
    solvers = list(solvers)
    skipped = []
    usable = []
    for s in solvers:
        if solver_registered(s):
            usable.append(s)
        else:
            skipped.append({"path": f"structured + {s}", "why": "solver not registered"})
            log(f"structured + {s}: solver not registered here; skipped")
    work = Path(tempfile.mkdtemp(prefix="horizon_scaling_"))
    rows: list[dict[str, Any]] = []
    for problem in problems:
        n_steps = steps.get(problem, DEFAULT_STEPS[problem]) if isinstance(steps, dict) \
            else steps or DEFAULT_STEPS[problem]
        if n_steps <= warmup:
            raise SystemExit(f"--steps {n_steps} must exceed --warmup {warmup}")
        paths = paths_for(usable, condensed_max_n >= min(horizons), acados is not None,
                          python_step, condensed_solvers,
                          [p for p in partial if solver_registered(p.solver)])
        # warm-up: what one process loads once (numba kernels, back-end imports)
        for path in paths:
            if not path.acados and path.runs_at(3) and (path.qp_form == "structured" or
                                                        min(horizons) <= condensed_max_n):
                set_up(problem, 3, path, work / "warmup" if fresh_cache else None)
        too_slow: dict[str, str] = {}
        for N in horizons:
            live: dict[str, dict[str, Any]] = {}
            for path in paths:
                row = {"problem": problem, "N": N, "path": path.label, "steps": n_steps,
                       "warmup": warmup, "rounds": rounds, "error": None, "skipped": None}
                rows.append(row)
                if path.qp_form == "condensed" and N > condensed_max_n:
                    row["skipped"] = f"N > --condensed-max-n {condensed_max_n}"
                    continue
                if path.label in too_slow:
                    row["skipped"] = too_slow[path.label]
                    continue
                if not path.runs_at(N):
                    row["skipped"] = f"blocks of {path.block} do not divide N"
                    continue
                if path.acados:
                    live[path.label] = {"row": row, "path": path, "runs": []}
                    continue
                cache = work / f"{problem}-{path.solver}-{path.qp_form}-" \
                    f"{path.compiled_step}-{path.block}-N{N}" \
                    if fresh_cache else None
                s = set_up(problem, N, path, cache)
                if s["error"]:
                    row["error"] = s["error"]
                    log(f"{problem} N={N} {path.label}: {s['error']}")
                    continue
                row.update(construct_s=s["construct_s"], first_step_s=s["first_step_s"],
                           setup_s=s["setup_s"], compiled_step=s["compiled_step"])
                log(f"{problem} N={N} {path.label}: set-up {s['setup_s']:.2f} s "
                    f"(construct {s['construct_s']:.2f}, first step {s['first_step_s']:.2f})",
                    flush=True)
                live[path.label] = {"row": row, "path": path, "runs": [], **s}
            for rnd in range(rounds):
                for label, c in live.items():
                    if c["row"]["error"]:
                        continue
                    t0 = time.perf_counter()
                    if c["path"].acados:
                        res = run_acados(acados, problem, N, n_steps, work / "acados",
                                         reuse=rnd > 0)
                        if res.get("error"):
                            c["row"]["error"] = res["error"]
                            log(f"{problem} N={N} {label}: {res['error']}")
                            continue
                        if rnd == 0:
                            c["acados_first"] = res
                        run = {"step_time": np.asarray(res["step_time"]),
                               "time_tot": np.asarray(res["time_tot"]),
                               "solve_call_median": res["solve_call_median"],
                               "status_counts": res["status_counts"],
                               "state": np.asarray(res["state"]),
                               "input": np.asarray(res["input"])}
                        if "qp_iter" in res:  # (older baselines did not record it)
                            run["qp_iter"] = np.asarray(res["qp_iter"])
                        c["runs"].append(run)
                    else:
                        try:
                            c["runs"].append(closed_loop(c["ctrl"], c["sc"], n_steps))
                        except Exception as exc:
                            c["row"]["error"] = f"{type(exc).__name__}: {exc}".splitlines(
                                )[0][:300]
                            log(f"{problem} N={N} {label}: {c['row']['error']}")
                            continue
                    took = time.perf_counter() - t0
                    if took > budget and label not in too_slow:
                        too_slow[label] = (f"a round at N = {N} took {took:.0f} s > --budget "
                                           f"{budget:g} s")
                log(f"{problem} N={N} round {rnd + 1}/{rounds} done", flush=True)
            summarize(live, warmup, log)
            for c in live.values():  # free the controllers of this N
                c.pop("ctrl", None)
            if checkpoint is not None:
                checkpoint(rows)
    exponents = fit_exponents(rows)
    return {"rows": rows, "exponents": exponents, "skipped": skipped,
            "solvers_requested": solvers, "solvers_run": usable}


def summarize(live: dict[str, dict[str, Any]], warmup: int, log: Any) -> None:
    """Fill each row of one (problem, N) from its rounds."""
    def ok(c):
        return not c["row"]["error"] and c["runs"]

    ref_label = CONDENSED if CONDENSED in live and ok(live[CONDENSED]) else \
        STRUCTURED_REFERENCE if STRUCTURED_REFERENCE in live and ok(
            live[STRUCTURED_REFERENCE]) else None
    ref = live[ref_label] if ref_label else None
    ref_medians = [float(np.median(r["step_time"][warmup:])) for r in ref["runs"]] \
        if ref else []
    for label, c in live.items():
        row = c["row"]
        if not ok(c):
            continue
        runs = c["runs"]
        pooled = np.concatenate([r["step_time"][warmup:] for r in runs])
        medians = [float(np.median(r["step_time"][warmup:])) for r in runs]
        row["median_us"], row["p95_us"] = (v * 1e6 for v in _stats(pooled))
        row["round_medians_us"] = [m * 1e6 for m in medians]
        row["step_time_us"] = [round(v * 1e6, 3) for v in pooled]
        if c["path"].acados:
            first = c["acados_first"]
            tot = np.concatenate([r["time_tot"][warmup:] for r in runs])
            row["acados_time_tot_median_us"] = float(np.median(tot)) * 1e6
            row["solve_median_us"] = float(np.median(  # the median of per-run medians
                [r["solve_call_median"] for r in runs])) * 1e6
            row["build_median_us"] = None
            counts: dict[str, int] = {}
            for r in runs:
                for k, v in r["status_counts"].items():
                    counts[k] = counts.get(k, 0) + v
            row["acados_status_counts"] = counts
            if all("qp_iter" in r for r in runs):  # HPIPM's iterations per QP
                row["qp_iterations_median"] = float(np.median(np.concatenate(
                    [r["qp_iter"][warmup:] for r in runs])))
            row["solved_fraction"] = counts.get("0", 0) / max(1, sum(counts.values()))
            row["setup_s"] = first["build_time"] + first["first_step_time"]
            row["construct_s"] = first["build_time"]
            row["first_step_s"] = first["first_step_time"]
            row["acados_process_s"] = first.get("process_s")
            row["acados_notes"] = first["notes"]
            row["acados_version"] = first.get("acados_version")
        else:
            build = np.concatenate([r["build_time"][warmup:] for r in runs])
            solve = np.concatenate([r["solve_time"][warmup:] for r in runs])
            row["build_median_us"] = float(np.median(build)) * 1e6
            row["solve_median_us"] = float(np.median(solve)) * 1e6
            solved = np.concatenate([r["solved"] for r in runs])
            row["solved_fraction"] = float(solved.mean())
            row["fallbacks"] = int(sum(int(r["fallback"].sum()) for r in runs))
            row["qp_iterations_median"] = float(np.median(np.concatenate(
                [r["qp_iterations"][warmup:] for r in runs])))
        row["reference_path"] = ref_label
        if ref is not None:
            n = min(len(medians), len(ref_medians))
            row["ratio_to_reference"] = float(np.median(
                np.array(medians[:n]) / np.array(ref_medians[:n])))
            a, b = runs[-1]["state"], ref["runs"][-1]["state"]
            row["max_state_difference"] = float(np.max(np.abs(a - b))) \
                if a.shape == b.shape else math.nan
        log(f"  {row['problem']} N={row['N']} {label}: median {row['median_us']:.1f} us, "
            f"p95 {row['p95_us']:.1f}, solved {row['solved_fraction']:.0%}, "
            f"max |x - ref| {row.get('max_state_difference', math.nan):.1e}", flush=True)


def fit_exponents(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per problem and path: the growth exponent of the median step time, N in
    :data:`FIT_RANGE`."""
    out: dict[str, dict[str, float]] = {}
    for problem in dict.fromkeys(r["problem"] for r in rows):
        for label in dict.fromkeys(r["path"] for r in rows if r["problem"] == problem):
            pts = [(r["N"], r["median_us"]) for r in rows if r["problem"] == problem
                   and r["path"] == label and r.get("median_us") is not None]
            out.setdefault(problem, {})[label] = growth_exponent(
                [p[0] for p in pts], [p[1] for p in pts]) if pts else math.nan
    return out


# ------------------------------------------------------------------------- outputs
def _labels(rows, problem):
    return list(dict.fromkeys(r["path"] for r in rows if r["problem"] == problem))


def _cell(r: dict[str, Any] | None, key: str, fmt: str) -> str:
    if r is None:
        return "-"
    if r.get("skipped"):
        return "skip"
    if r.get("error"):
        return "error"
    v = r.get(key)
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
        else format(v, fmt)


def _grid(rows: Sequence[dict[str, Any]], problem: str, key: str, fmt: str, title: str,
          extra: list[str] | None = None) -> list[str]:
    """One table: a row per N, a column per path, ``key`` of each configuration."""
    labels = _labels(rows, problem)
    horizons = sorted({r["N"] for r in rows if r["problem"] == problem})
    get = {(r["N"], r["path"]): r for r in rows if r["problem"] == problem}
    body = [[str(N), *(_cell(get.get((N, lab)), key, fmt) for lab in labels)]
            for N in horizons]
    if extra:
        body.append(extra)
    return [f"**{problem}: {title}**", "", markdown_table(body, ["N", *labels]), ""]


def tables(res: dict[str, Any]) -> str:
    """The Markdown tables: medians per N and path with the growth exponents, p95,
    solve time, fraction solved, agreement, and set-up time."""
    rows, parts = res["rows"], []
    for problem in dict.fromkeys(r["problem"] for r in rows):
        exp = res["exponents"].get(problem, {})
        exps = [f"exponent (N {FIT_RANGE[0]}-{FIT_RANGE[1]})",
                *(_fmt_exp(exp.get(lab)) for lab in _labels(rows, problem))]
        parts += _grid(rows, problem, "median_us", ".1f", "median step [us]", exps)
        parts += _grid(rows, problem, "p95_us", ".1f", "p95 step [us]")
        parts += _grid(rows, problem, "solve_median_us", ".1f", "solve median [us] "
                       "(StepInfo.solve_time; acados: its solve call)")
        parts += _grid(rows, problem, "qp_iterations_median", ".0f", "QP iterations per "
                       "step, median (riccati: ALM Newton steps + IPM iterations; vpcdnn: "
                       "network steps; acados: HPIPM's)")
        parts += _grid(rows, problem, "solved_fraction", ".0%", "QPs solved")
        parts += _grid(rows, problem, "max_state_difference", ".1e", "max |x - x_ref| over "
                       "the closed loop (ref: condensed + daqp where it runs, else "
                       "structured + clarabel)")
        parts += _grid(rows, problem, "setup_s", ".2f", "set-up [s] (construction + first "
                       "step with its compilation; issue 13: <= "
                       f"{SETUP_LIMIT_S:g} s)")
    return "\n".join(parts)


def _fmt_exp(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.2f}"


def figure(res: dict[str, Any], path: Path) -> Path:
    """Median step time against N, log-log, one panel per problem, the growth exponent
    in the legend."""
    from matplotlib import ticker
    from matplotlib.figure import Figure

    from nmpc_vpc.plots import STYLES, plain_log_ticks

    rows = res["rows"]
    problems = list(dict.fromkeys(r["problem"] for r in rows))
    fig = Figure(figsize=(6.0 * len(problems), 4.6), dpi=110, layout="constrained")
    axes = fig.subplots(1, len(problems), squeeze=False)[0]
    labels = list(dict.fromkeys(r["path"] for r in rows))
    for ax, problem in zip(axes, problems, strict=True):
        for i, lab in enumerate(labels):
            pts = sorted((r["N"], r["median_us"]) for r in rows if r["problem"] == problem
                         and r["path"] == lab and r.get("median_us") is not None)
            if not pts:
                continue
            e = res["exponents"].get(problem, {}).get(lab)
            tag = f"{lab} (N^{e:.2f})" if e is not None and math.isfinite(e) else lab
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", ms=3.5,
                    color=f"C{i}", label=tag, **STYLES[i % len(STYLES)])
        horizons = sorted({r["N"] for r in rows if r["problem"] == problem})
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(horizons, [str(h) for h in horizons])
        ax.xaxis.set_minor_formatter(ticker.NullFormatter())
        plain_log_ticks(ax.yaxis)
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlabel("horizon N (= Nu)")
        ax.set_ylabel("median control-step time [us]")
        ax.set_title(problem)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"Control-step time vs horizon (exponent: least squares of log t on log N, "
                 f"N {FIT_RANGE[0]}-{FIT_RANGE[1]})", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def _git(*args: str) -> str | None:
    pkg = Path(nv.__file__).resolve().parent
    proc = subprocess.run(["git", "-C", str(pkg), *args], capture_output=True, text=True)
    return proc.stdout.strip() if proc.returncode == 0 else None


def provenance() -> dict[str, Any]:
    """Which nmpc-vpc ran (its folder and commit) and the threading environment."""
    dirty = _git("status", "--porcelain", "--", ".")
    return {"nmpc_vpc_path": str(Path(nv.__file__).resolve().parent),
            "nmpc_vpc_commit": _git("rev-parse", "HEAD"),
            "nmpc_vpc_uncommitted_changes": bool(dirty) if dirty is not None else None,
            "available_solvers": nv.available_solvers(include_qpsolvers=True),
            "extra_packages": package_versions(("piqp",)),
            "env": {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                   "MKL_NUM_THREADS", "NMPC_VPC_CODEGEN",
                                                   "PYTHONPATH")}}


def update_readme(md: str) -> None:
    update_marked_section(
        HERE / "README.md", "horizon-scaling", md, heading="Long horizons",
        intro="Control-step time against the horizon N with the full control horizon, on "
              "the figure 8 (tuned, `rti`) and the cart-pole swing-up: the condensed QP "
              "(DAQP, compiled step) where its build is affordable, the stage-structured QP "
              "with each solver, and acados (`python benchmarks/horizon_scaling.py "
              "--update-readme`; the script's docstring says what is measured).")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", default=",".join(PROBLEMS))
    ap.add_argument("--horizons", default=",".join(map(str, HORIZONS)))
    ap.add_argument("--solvers", default=",".join(SOLVERS),
                    help="structured-QP solvers (unregistered ones are skipped)")
    ap.add_argument("--condensed-max-n", type=int, default=20,
                    help="largest N of the condensed paths (N = 50 compiles for minutes)")
    ap.add_argument("--condensed-solvers", default="daqp",
                    help="solvers of the condensed QP (daqp first: the reference path)")
    ap.add_argument("--partial", default="daqp:full",
                    help="partially condensed paths, solver:full or solver:M (blocks of M "
                         "stages), comma-separated; '' for none")
    ap.add_argument("--rounds", type=int, default=3, help="rounds (round-robin)")
    ap.add_argument("--steps", type=int, help="closed-loop steps per round (default: "
                    "figure8 100, cartpole 80)")
    ap.add_argument("--warmup", type=int, default=2, help="first steps excluded")
    ap.add_argument("--budget", type=float, default=240.0,
                    help="seconds: a path whose round takes longer is not run at larger N")
    ap.add_argument("--no-acados", action="store_true", help="skip acados")
    ap.add_argument("--python-step", action="store_true",
                    help="also run riccati's structured step in Python (compiled_step=False)")
    ap.add_argument("--keep-cache", action="store_true",
                    help="use the default code cache (set-up times then may be cache hits)")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: N = 3, 10, 15 steps, 1 round, no acados")
    ap.add_argument("--out", default="results/horizon_scaling", help="output folder")
    ap.add_argument("--figure", default=str(HERE / "figures" / "horizon_scaling.png"))
    ap.add_argument("--update-readme", action="store_true",
                    help="write the tables into benchmarks/README.md")
    args = ap.parse_args(argv)
    if args.quick:
        args.horizons, args.steps, args.rounds, args.no_acados = "3,10", 15, 1, True
    warnings.simplefilter("ignore", UserWarning)
    problems = [p for p in args.problems.split(",") if p]
    for p in problems:
        if p not in PROBLEMS:
            ap.error(f"--problems: {p!r} is not one of {', '.join(PROBLEMS)}")
    try:
        horizons = sorted({int(h) for h in args.horizons.split(",") if h})
    except ValueError:
        ap.error("--horizons: comma-separated positive integers")
    if not horizons or horizons[0] < 1:
        ap.error("--horizons: comma-separated positive integers")
    solvers = [s for s in args.solvers.split(",") if s]
    acados = None
    if not args.no_acados:
        acados = acados_python(ACADOS_SCRIPT)
        if acados is None:
            print("acados: no venv (python benchmarks/acados_baseline.py --setup creates it); "
                  "skipped")
    command = " ".join(["python benchmarks/horizon_scaling.py", *sys.argv[1:]]) \
        if argv is None else " ".join(["horizon_scaling.main", *argv])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def checkpoint(rows):  # what has been measured so far, in case the run is stopped
        write_json({"command": command, "partial": True, "rows": rows},
                   out / "horizon_scaling.partial.json")

    t0 = time.perf_counter()
    res = measure(problems, horizons, solvers, args.rounds, args.steps, args.warmup,
                  args.condensed_max_n, acados, args.budget, not args.keep_cache,
                  checkpoint=checkpoint, python_step=args.python_step,
                  condensed_solvers=[s for s in args.condensed_solvers.split(",") if s],
                  partial=partial_paths(args.partial))
    res["wall_s"] = time.perf_counter() - t0
    if acados is None:
        res["acados_status"] = "skipped: " + ("--no-acados" if args.no_acados
                                              else "no acados venv")
    else:
        res["acados_status"] = f"run with {acados}"
    text = tables(res)
    print(text)
    machine = machine_info()
    (out / "horizon_scaling.partial.json").unlink(missing_ok=True)
    write_json({"machine": machine, "command": command, "utc": machine["date"],
                "seeds": {"note": "no randomness: no noise, no disturbance; the closed "
                          "loops are deterministic up to floating point"},
                "provenance": provenance(),
                "options": {"problems": problems, "horizons": horizons, "solvers": solvers,
                            "condensed_solvers": args.condensed_solvers,
                            "partial": args.partial,
                            "condensed_max_n": args.condensed_max_n, "rounds": args.rounds,
                            "steps": args.steps or DEFAULT_STEPS, "warmup": args.warmup,
                            "budget_s": args.budget, "fresh_cache": not args.keep_cache,
                            "fit_range": FIT_RANGE},
                **res}, out / "horizon_scaling.json")
    fig_path = figure(res, Path(args.figure))
    notes = []
    for s in res["skipped"]:
        notes.append(f"{s['path']}: {s['why']}.")
    for r in res["rows"]:
        if r.get("error"):
            notes.append(f"{r['problem']} N = {r['N']} {r['path']}: {r['error']}.")
        elif r.get("skipped") and not r["path"].startswith("condensed + "):
            notes.append(f"{r['problem']} N = {r['N']} {r['path']}: skipped, {r['skipped']}.")
    steps_note = args.steps or ", ".join(f"{k} {v}" for k, v in DEFAULT_STEPS.items()
                                         if k in problems)
    md = "\n".join([
        f"Command: `{command}` ({machine['date']}, {machine['cpu']}, {machine['cores']} "
        f"cores; nmpc-vpc {provenance()['nmpc_vpc_commit'] or '?'}; acados "
        f"{res['acados_status']}).", "",
        f"{args.rounds} round(s) round-robin over the paths at each N, {steps_note} steps "
        f"per closed loop, the first {args.warmup} excluded; medians and p95 pooled over "
        f"the rounds. skip: not run (condensed paths above N = {args.condensed_max_n}, "
        "or a path over the time budget). Exponent: least squares of log t on log N over "
        f"N = {FIT_RANGE[0]}..{FIT_RANGE[1]}.", "",
        f"![step time vs N]({os.path.relpath(fig_path, HERE)})", "", text,
        *(["Notes:", "", *(f"- {n}" for n in notes), ""] if notes else [])])
    (out / "horizon_scaling.md").write_text(md + "\n")
    if args.update_readme:
        update_readme(md)
    print(f"wrote {out / 'horizon_scaling.json'}, {out / 'horizon_scaling.md'}, {fig_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
