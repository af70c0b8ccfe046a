"""Neural-dynamic QP solvers against the classical back-ends, side by side in one run.

Measures, round-robin over the solvers so that machine noise hits all alike (as
``benchmarks/solver_micro.py`` does):

- the paper QP (4 variables, 26 rows, 8 bounds) along ``paper_qp_sequence`` (the
  slowly drifting QPs of a closed loop), both *stateful* (``make_solver`` once, each QP
  warm-started from the previous result, workspace updated in place: the MPC loop) and
  *cold* (``nv.solve(qp, name)``, a fresh workspace per call);
- a set of random strictly convex QPs (``nmpc_vpc.testing.random_qp``), cold.

Reported per solver and mode: median network steps (back-end iterations for the
classical solvers), median microseconds of our measured ``solve_time`` and of the whole
call (workspace setup or update, our residual check and the result included), and how
many results were not ``solved``. Every solver runs with its defaults (tol 1e-6, its
own ``max_iter``). Then the same stateful loop one solver at a time (warm caches) for
vpcdnn and DAQP; the ratio of vpcdnn's median solve time to DAQP's in each setting; and
the JIT start-up time of the numba kernels, measured separately in fresh processes: once
with an empty numba cache (compilation) and once with the cache filled (what every later
process pays). Run:

    python benchmarks/neural_bench.py [--repeat 10] [--random 30] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

import nmpc_vpc as nv
from nmpc_vpc.bench.machine import machine_info
from nmpc_vpc.testing import paper_qp_sequence, random_qp

NEURAL = ["vpcdnn", "vpcdnn-paper", "grnn", "grnn-paper"]
CLASSICAL = ["daqp", "osqp", "clarabel", "proxsuite"]

_STARTUP = """
import json, time
t0 = time.perf_counter()
from nmpc_vpc.solvers import _neural_kernels as K
t1 = time.perf_counter()
seconds = dict(K.compile_kernels())
print(json.dumps({"import": t1 - t0, "kernels": seconds}))
"""


def jit_startup() -> dict[str, dict]:
    """Kernel compile time (empty cache) and cache-load time, each in a fresh process."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        for label in ("compile (empty cache)", "load (filled cache)"):
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            res = subprocess.run([sys.executable, "-c", _STARTUP], env=env, check=True,
                                 capture_output=True, text=True)
            out[label] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


def _row(name: str, mode: str, steps: list, inner: list, wall: list, fails: int) -> dict:
    return {"solver": name, "mode": mode, "solves": len(inner),
            "steps_median": float(np.median(steps)),
            "solve_median_us": float(np.median(inner) * 1e6),
            "call_median_us": float(np.median(wall) * 1e6), "not_solved": fails}


def bench_paper(names: list[str], rounds: int, count: int) -> list[dict]:
    """Stateful (warm-started) and cold solves along the paper QP sequence."""
    qps = paper_qp_sequence(count, seed=0)
    stateful = {n: nv.make_solver(n) for n in names}
    prev: dict[str, nv.QPResult | None] = dict.fromkeys(names)
    modes = ("stateful", "cold")
    rec = {(n, m): ([], [], [], 0) for n in names for m in modes}
    for n in names:  # warm-up: imports, JIT, first-call costs
        nv.solve(qps[0], n)
        stateful[n].solve(qps[0])
    pc = time.perf_counter
    rng = np.random.default_rng(0)
    cells = [(n, m) for n in names for m in modes]
    for _ in range(rounds):
        for qp in qps:
            # A shuffled order per QP, so that no cell always runs after the same one
            # (caches and branch predictors are shared: the previous call matters).
            for i in rng.permutation(len(cells)):
                n, m = cells[i]
                t = pc()
                r = stateful[n].solve(qp, warm_start=prev[n]) if m == "stateful" \
                    else nv.solve(qp, n)
                wall = pc() - t
                if m == "stateful":
                    prev[n] = r
                steps, inner, walls, fails = rec[n, m]
                steps.append(r.iterations)
                inner.append(r.solve_time)
                walls.append(wall)
                rec[n, m] = (steps, inner, walls, fails + (not r.success))
    return [_row(n, m, *rec[n, m]) for n in names for m in modes]


def bench_sequential(names: list[str], rounds: int, count: int) -> dict[str, float]:
    """Median stateful solve time with one solver at a time (no round-robin): each
    solver then runs with its own code and data hot in the caches. Reported next to the
    round-robin figures because the ratio of a small C library to a larger compiled
    kernel depends on it."""
    qps = paper_qp_sequence(count, seed=0)
    out = {}
    for n in names:
        s, prev, times = nv.make_solver(n), None, []
        for qp in qps:  # warm-up pass
            prev = s.solve(qp, warm_start=prev)
        for _ in range(rounds):
            for qp in qps:
                prev = s.solve(qp, warm_start=prev)
                times.append(prev.solve_time)
        out[n] = float(np.median(times) * 1e6)
    return out


def random_set(count: int, n: int, m: int, m_eq: int, cond: float) -> list[nv.QP]:
    """Random strictly convex QPs with some constraints active, seeded."""
    return [random_qp(seed, n, m, m_eq, cond=cond, bounds=True) for seed in range(count)]


def bench_random(names: list[str], qps: list[nv.QP], rounds: int) -> list[dict]:
    """Cold solves of each random QP, round-robin over the solvers."""
    rec = {n: ([], [], [], 0) for n in names}
    for n in names:
        nv.solve(qps[0], n)
    pc = time.perf_counter
    rng = np.random.default_rng(1)
    for _ in range(rounds):
        for qp in qps:
            for i in rng.permutation(len(names)):
                n = names[i]
                t = pc()
                r = nv.solve(qp, n)
                wall = pc() - t
                steps, inner, walls, fails = rec[n]
                steps.append(r.iterations)
                inner.append(r.solve_time)
                walls.append(wall)
                rec[n] = (steps, inner, walls, fails + (not r.success))
    return [_row(n, "cold", *rec[n]) for n in names]


def _print(title: str, rows: list[dict]) -> None:
    print(title)
    print(f"{'solver':14s} {'mode':9s} {'steps':>8s} {'solve med':>11s} {'call med':>10s} "
          f"{'not solved':>11s}")
    for r in rows:
        print(f"{r['solver']:14s} {r['mode']:9s} {r['steps_median']:8.0f} "
              f"{r['solve_median_us']:9.1f}us {r['call_median_us']:8.1f}us "
              f"{r['not_solved']:5d}/{r['solves']}")
    print()


def _ratio(rows: list[dict], mode: str) -> float | None:
    med = {r["solver"]: r["solve_median_us"] for r in rows if r["mode"] == mode}
    if "vpcdnn" in med and "daqp" in med:
        return med["vpcdnn"] / med["daqp"]
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10,
                    help="rounds over the 200 paper QPs (default 10: 2000 solves per cell)")
    ap.add_argument("--random", type=int, default=30, help="random QPs (default 30)")
    ap.add_argument("--random-repeat", type=int, default=3, help="rounds over the random set")
    ap.add_argument("--random-shape", default="10,15,2,10",
                    help="n,m_ineq,m_eq,cond of the random QPs (default 10,15,2,10)")
    ap.add_argument("--solvers", default=None,
                    help="comma-separated (default: the four networks and daqp, osqp, "
                         "clarabel, proxsuite)")
    ap.add_argument("--no-startup", action="store_true", help="skip the JIT start-up runs")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()
    have = nv.available_solvers()
    names = args.solvers.split(",") if args.solvers else [s for s in NEURAL + CLASSICAL
                                                          if s in have]
    startup = None if args.no_startup else jit_startup()
    paper = bench_paper(names, args.repeat, 200)
    n, m, m_eq, cond = (float(v) for v in args.random_shape.split(","))
    qps = random_set(args.random, int(n), int(m), int(m_eq), cond)
    rand = bench_random(names, qps, args.random_repeat)
    seq = bench_sequential([n for n in ("vpcdnn", "daqp") if n in names], args.repeat, 200)

    _print(f"paper QP (n=4, 26 rows, 8 bounds), paper_qp_sequence(200) x {args.repeat}", paper)
    _print(f"random QPs (n={int(n)}, m_ineq={int(m)}, m_eq={int(m_eq)}, cond={cond:g}, "
           f"bounds), {args.random} QPs x {args.random_repeat}", rand)
    ratios = {"paper_stateful": _ratio(paper, "stateful"), "paper_cold": _ratio(paper, "cold"),
              "random_cold": _ratio(rand, "cold")}
    for key, val in ratios.items():
        if val is not None:
            print(f"vpcdnn / daqp median solve time, {key.replace('_', ' ')}: {val:.2f}x "
                  "(target: within 2x)")
    if len(seq) == 2:
        ratios["paper_stateful_sequential"] = seq["vpcdnn"] / seq["daqp"]
        print(f"one solver at a time (warm caches), paper QP stateful: vpcdnn "
              f"{seq['vpcdnn']:.1f}us, daqp {seq['daqp']:.1f}us: "
              f"{ratios['paper_stateful_sequential']:.2f}x")
    if startup is not None:
        print("\nJIT start-up of the neural kernels (fresh processes, not in any figure above):")
        for label, rec in startup.items():
            total = sum(rec["kernels"].values())
            parts = ", ".join(f"{k} {v:.2f}s" for k, v in rec["kernels"].items())
            print(f"  {label}: {total:.2f}s ({parts}); import {rec['import']:.2f}s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"command": " ".join(sys.argv), "machine": machine_info(),
                       "jit_startup": startup, "paper": paper, "random": rand,
                       "sequential_us": seq, "ratios": ratios}, fh, indent=2)


if __name__ == "__main__":
    main()
