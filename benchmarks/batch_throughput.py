"""Throughput of many controllers: batched stepping against one controller at a time.

B independent controllers of the paper's figure 8 (``rti``, ``Nu = 2``, the paper
suite's settings; each from its own initial state, seeded) run closed loops of
``--steps`` steps. Measured per control step of all B (the plant excluded):

- ``sequential``: ``ctrl.step(x, t)`` for each controller in a Python loop, the
  compiled step (the issue's reference is DAQP this way);
- ``batched``: one :meth:`nmpc_vpc.ControllerBatch.step` call for all B, with every core
  and with one thread.

Reported per path and horizon: the median wall time of a step of all B, the throughput
(control steps per second, ``B / wall``), the ratio of the throughput to sequential
DAQP's (median over rounds of the per-round ratio; round-robin, so that the machine's
noise hits all alike), the QPs solved, and the largest difference between each batched
run's inputs and the same controllers stepped one at a time (the batch promises 0).

    python benchmarks/batch_throughput.py                    # B = 1024, N = 3 and 20
    python benchmarks/batch_throughput.py --update-readme    # and benchmarks/README.md
    python benchmarks/batch_throughput.py --size 64 --steps 10 --rounds 1   # quick look
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import nmpc_vpc as nv
from nmpc_vpc.bench.closed_loop import batch_states
from nmpc_vpc.bench.efficiency import (
    PLANAR_SPREAD,
    stepped_one_at_a_time,
    stepped_together,
    timed_loops,
)
from nmpc_vpc.bench.machine import machine_info, machine_markdown
from nmpc_vpc.bench.report import markdown_table, update_marked_section, write_json
from nmpc_vpc.step.batched import max_threads

HERE = Path(__file__).parent
SECTION = "batch-throughput"
#: (label, solver, how, threads): how is "sequential" or "batched"; threads None = all.
PATHS = [("daqp, sequential", "daqp", "sequential", None),
         ("vpcdnn, sequential", "vpcdnn", "sequential", None),
         ("daqp, batched", "daqp", "batched", None),
         ("vpcdnn, batched", "vpcdnn", "batched", None),
         ("vpcdnn, batched, 1 thread", "vpcdnn", "batched", 1)]
REFERENCE = "daqp, sequential"


def closed_loops(batch: nv.ControllerBatch, how: str, X0: np.ndarray, steps: int,
                 sc: nv.scenarios.Scenario) -> dict:
    """Run ``steps`` steps of every controller from ``X0``, batched or one at a time:
    per-step wall times, the inputs and the QPs solved."""
    batch.reset()
    step = stepped_together(batch) if how == "batched" else stepped_one_at_a_time(batch)
    return timed_loops(step, X0, steps, sc)


def measure(N: int, size: int, steps: int, rounds: int, seed: int) -> dict:
    """Every path at horizon ``N``, round-robin over ``rounds``."""
    sc = nv.scenarios.paper_figure8()
    options = {**sc.controller, "formulation": "rti", "horizon": N, "control_horizon": 2}
    t0 = time.perf_counter()
    batches = {solver: nv.ControllerBatch.replicate(size, sc.model, sc.reference, **options,
                                                    solver=solver)
               for solver in dict.fromkeys(p[1] for p in PATHS)}
    setup = time.perf_counter() - t0
    X0 = batch_states(sc, size, seed, PLANAR_SPREAD, first_as_given=False)
    runs: dict[str, list[dict]] = {label: [] for label, *_ in PATHS}
    used = {label: "-" if how == "sequential" else
            (max_threads() if threads is None else threads)
            for label, _, how, threads in PATHS}
    for r in range(rounds):
        for label, solver, how, _ in PATHS:
            batch = batches[solver]
            if how == "batched":
                batch.threads = used[label]
            runs[label].append(closed_loops(batch, how, X0, steps, sc))
        print(f"  N = {N}, round {r + 1}/{rounds} done", flush=True)
    warm = 1 if steps > 1 else 0  # the first step sets every controller up, in Python
    rows = []
    ref = [np.median(run["walls"][warm:]) for run in runs[REFERENCE]]
    for label, solver, how, _ in PATHS:
        medians = [np.median(run["walls"][warm:]) for run in runs[label]]
        seq = f"{solver}, sequential"
        diff = max(float(np.max(np.abs(run["inputs"] - other["inputs"])))
                   for run, other in zip(runs[label], runs[seq], strict=True))
        rows.append({
            "N": N, "path": label, "solver": solver, "how": how,
            "threads": used[label],
            "B": size, "wall_median_s": float(np.median(medians)),
            "throughput": float(size / np.median(medians)),
            "ratio_to_reference": float(np.median(np.array(ref) / np.array(medians))),
            "solved": float(np.mean([run["solved"].mean() for run in runs[label]])),
            "max_input_difference_to_sequential": diff})
    return {"N": N, "rows": rows, "setup_s": setup}


def table(results: Sequence[dict]) -> str:
    rows = [[r["N"], r["path"], r["threads"], f"{r['wall_median_s'] * 1e3:.2f}",
             f"{r['wall_median_s'] / r['B'] * 1e6:.2f}", f"{r['throughput']:,.0f}",
             f"{r['ratio_to_reference']:.2f}x", f"{r['solved']:.1%}",
             f"{r['max_input_difference_to_sequential']:.1e}"]
            for res in results for r in res["rows"]]
    return markdown_table(rows, ["N", "path", "threads", "step of all B [ms]",
                                 "per controller [us]", "steps / s", f"vs {REFERENCE}",
                                 "QPs solved", "max |u - u alone|"])


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1024, help="controllers B")
    ap.add_argument("--steps", type=int, default=40, help="closed-loop steps per round")
    ap.add_argument("--rounds", type=int, default=3, help="rounds (round-robin)")
    ap.add_argument("--horizons", default="3,20", help="horizons N (Nu = 2)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the initial states")
    ap.add_argument("--out", default="results/batch_throughput", help="output folder")
    ap.add_argument("--update-readme", action="store_true",
                    help="write the table into benchmarks/README.md")
    args = ap.parse_args(argv)
    command = " ".join(["python benchmarks/batch_throughput.py", *(argv or sys.argv[1:])])
    results = []
    for N in [int(n) for n in args.horizons.split(",")]:
        print(f"N = {N}: B = {args.size} controllers ...", flush=True)
        results.append(measure(N, args.size, args.steps, args.rounds, args.seed))
    md_table = table(results)
    print(md_table)
    machine = machine_info()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json({"machine": machine, "command": command, "results": results},
               out / "batch_throughput.json")
    md = "\n".join([
        f"Command: `{command}` ({machine['date']}, {machine['cpu']}, {machine['cores']} "
        f"cores; {args.rounds} rounds of {args.steps} steps, round-robin; the first step of "
        "each run, which sets the controllers up, is left out).", "", md_table, "",
        "Set-up of the B controllers (shared build function, compiled once): "
        + ", ".join(f"N = {res['N']}: {res['setup_s']:.1f} s" for res in results) + "."])
    (out / "batch_throughput.md").write_text(md + "\n\n## Machine\n\n"
                                             + machine_markdown(machine))
    if args.update_readme:
        update_marked_section(HERE / "README.md", SECTION, md, heading="Many controllers")
        print(f"updated {HERE / 'README.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
