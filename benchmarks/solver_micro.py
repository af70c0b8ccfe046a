"""Median solve time per back-end on the paper's QP (4 variables, 26 rows, 8 bounds).

Measures in blocks of ``--block`` consecutive solves per solver and mode, the blocks
rotating over the solvers (so that machine noise hits all alike, while each block runs
with the caches a loop would have):
- cold: ``nv.solve(qp, name)``, a fresh workspace per call;
- stateful: ``make_solver(name).solve(qp, warm_start=previous)`` along a sequence of
  related QPs, as in an MPC loop (workspace updated in place).
Reported: median and p95 of the whole call (our residual check and result included)
and of the back-end's solve alone. Run:

    python benchmarks/solver_micro.py [--repeat 2000] [--block 100] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

import nmpc_vpc as nv
from nmpc_vpc.bench.machine import machine_info
from nmpc_vpc.testing import paper_qp_sequence


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2000, help="solves per solver and mode")
    ap.add_argument("--block", type=int, default=100, help="consecutive solves per block")
    ap.add_argument("--solvers", default=None, help="comma-separated (default: all)")
    ap.add_argument("--qpsolvers", action="store_true", help="add qpsolvers:<name> routes")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()
    names = args.solvers.split(",") if args.solvers else nv.available_solvers()
    if args.qpsolvers:
        names += [f"qpsolvers:{n}" for n in ("daqp", "osqp", "clarabel", "proxqp")]
    qps = paper_qp_sequence(200, seed=0)
    stateful = {n: nv.make_solver(n) for n in names}
    prev: dict[str, nv.QPResult | None] = dict.fromkeys(names)
    wall = {(n, m): [] for n in names for m in ("cold", "stateful")}
    inner = {(n, m): [] for n in names for m in ("cold", "stateful")}
    fails = {(n, m): 0 for n in names for m in ("cold", "stateful")}
    for n in names:  # warm-up: imports, first-call costs
        nv.solve(qps[0], n)
        stateful[n].solve(qps[0])
    for start in range(0, args.repeat, args.block):
        for n in names:
            for mode in ("cold", "stateful"):
                for k in range(start, min(start + args.block, args.repeat)):
                    qp = qps[k % len(qps)]
                    t = time.perf_counter()
                    if mode == "cold":
                        r = nv.solve(qp, n)
                    else:
                        r = stateful[n].solve(qp, warm_start=prev[n])
                        prev[n] = r
                    wall[n, mode].append(time.perf_counter() - t)
                    inner[n, mode].append(r.solve_time)
                    fails[n, mode] += not r.success
    rows = []
    for n in names:
        for m in ("cold", "stateful"):
            w, s = np.array(wall[n, m]) * 1e6, np.array(inner[n, m]) * 1e6
            rows.append({"solver": n, "mode": m, "call_median_us": float(np.median(w)),
                         "call_p95_us": float(np.percentile(w, 95)),
                         "solve_median_us": float(np.median(s)), "failures": fails[n, m],
                         "solves": args.repeat})
    best = min(r["call_median_us"] for r in rows if r["mode"] == "stateful")
    print(f"paper QP (n=4, 26 rows, 8 bounds), {args.repeat} solves per cell in blocks of "
          f"{args.block}; call: the whole solve() (our check and result included), solve: "
          "the back-end's own call")
    print(f"{'solver':20s} {'mode':9s} {'call med':>9s} {'call p95':>9s} {'solve med':>10s}"
          f" {'x best':>7s} {'fails':>6s}")
    for r in rows:
        print(f"{r['solver']:20s} {r['mode']:9s} {r['call_median_us']:8.1f}u "
              f"{r['call_p95_us']:8.1f}u {r['solve_median_us']:9.1f}u "
              f"{r['call_median_us'] / best:7.2f} {r['failures']:6d}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"machine": machine_info(), "command": " ".join(sys.argv),
                       "results": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
