"""Control-step time: nmpc-vpc against do-mpc, CasADi IPOPT and CasADi RTI, in one run.

Every controller solves the same problem: the paper's figure 8 (differential drive, same
reference, limits |v| <= 0.5, |omega| <= 1, |Dv| <= 0.05, |Domega| <= 0.2 per step), the
nonlinear model (RK4), the paper's weights (Q = 3 I on the pose error in the reference
frame, R = I on the increments), N = 3 / Nu = 2 and N = 20 / Nu = 2 (do-mpc: Nu = N, it has
no control horizon). See nmpc_vpc/bench/baselines.py.

The controllers run closed loops of ``--steps`` steps in ``--rounds`` rounds, in turn
(round-robin), so that the machine's noise hits all alike. Reported per controller: the
median and p95 of the per-step time pooled over rounds, and the median over rounds of the
ratio of its per-round median to nmpc-vpc's (rti + DAQP). Then a sweep of the horizon for
the condensed formulation (ltv + DAQP, Nu = 2) with the fitted growth rate.

    python benchmarks/step_time.py                      # full run, writes results/step_time
    python benchmarks/step_time.py --update-readme      # and the table in benchmarks/README.md
    python benchmarks/step_time.py --steps 100 --rounds 1 --sweep 3,10   # quick look
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import nmpc_vpc as nv
from nmpc_vpc.bench.baselines import BASELINES, run_closed_loop
from nmpc_vpc.bench.machine import machine_info, machine_markdown
from nmpc_vpc.bench.report import markdown_table, update_marked_section, write_json

#: (label, formulation, solver, compiled step): the compiled step is the default; the
#: Python step (compiled_step=False) shows what it buys.
OURS = [("nmpc-vpc rti + daqp", "rti", "daqp", None), ("nmpc-vpc ltv + daqp", "ltv", "daqp", None),
        ("nmpc-vpc rti + vpcdnn", "rti", "vpcdnn", None),
        ("nmpc-vpc rti + daqp, Python step", "rti", "daqp", False)]
REFERENCE = "nmpc-vpc rti + daqp"


def _controllers(N: int, with_baselines: bool):
    sc = nv.scenarios.paper_figure8()
    opts = {**sc.controller, "horizon": N, "control_horizon": 2}
    made = {}
    t0 = time.perf_counter()
    for label, form, solver, compiled in OURS:
        if solver in nv.available_solvers():
            made[label] = nv.NMPC(sc.model, sc.reference, formulation=form, solver=solver,
                                  compiled_step=compiled, **opts)
            if compiled is None and not made[label].compiled_step:
                print(f"  {label}: Python step ({made[label].compiled_step_reason})")
    startup = {"nmpc-vpc (build, compile or load)": time.perf_counter() - t0}
    if with_baselines:
        ref_ctrl = made[REFERENCE]
        for name, cls in BASELINES.items():
            t0 = time.perf_counter()
            try:
                made[name] = cls(ref_ctrl)
            except ImportError as exc:
                print(f"  skipping {name}: {exc} (pip install 'nmpc-vpc[compare]')")
                continue
            startup[name] = time.perf_counter() - t0
    return sc, made, startup


def _split(ctrl, sc, steps):
    """Per-step build / solve / glue medians of an NMPC over a short closed loop."""
    res = nv.simulate(sc, controller=ctrl, duration=steps * sc.dt)
    return {k: float(np.median(getattr(res, f"{k}_time"))) for k in ("build", "solve", "glue")}


def compare(N: int, steps: int, rounds: int, with_baselines: bool) -> dict:
    sc, ctrls, startup = _controllers(N, with_baselines)
    times = {k: [] for k in ctrls}
    medians = {k: [] for k in ctrls}
    track = {}
    for _ in range(rounds):
        for name, c in ctrls.items():
            c.reset()
            r = run_closed_loop(c, sc, steps)
            times[name].append(r["step_time"])
            medians[name].append(float(np.median(r["step_time"])))
            track[name] = {k: r[k] for k in ("rmse_position", "success_rate",
                                             "final_position_error")}
    rows = []
    ref = np.array(medians[REFERENCE])
    for name in ctrls:
        pooled = np.concatenate(times[name])
        med = float(np.median(pooled))
        rows.append({"controller": name, "N": N, "median_us": med * 1e6,
                     "p95_us": float(np.percentile(pooled, 95)) * 1e6,
                     "p95_over_median": float(np.percentile(pooled, 95)) / med,
                     "ratio_to_ours": float(np.median(np.array(medians[name]) / ref)),
                     **track[name]})
    split = {name: _split(c, sc, min(steps, 300)) for name, c in ctrls.items()
             if isinstance(c, nv.NMPC)}
    return {"rows": rows, "startup_s": startup, "split": split}


def sweep(horizons: list[int], steps: int) -> list[dict]:
    sc = nv.scenarios.paper_figure8()
    out = []
    for N in horizons:
        ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", solver="daqp",
                       **{**sc.controller, "horizon": N, "control_horizon": 2})
        r = run_closed_loop(ctrl, sc, steps)
        split = _split(ctrl, sc, min(steps, 200))
        out.append({"N": N, "median_us": float(np.median(r["step_time"])) * 1e6,
                    "p95_us": float(np.percentile(r["step_time"], 95)) * 1e6,
                    **{f"{k}_us": v * 1e6 for k, v in split.items()}})
    return out


def growth_rate(points: list[dict], n_min: int = 10) -> float:
    """Least-squares slope of log(time) against log(N) for N >= n_min."""
    pts = [(p["N"], p["median_us"]) for p in points if p["N"] >= n_min]
    if len(pts) < 2:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def sweep_figure(points: list[dict], slope: float, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4), dpi=100, layout="constrained")
    ax = fig.add_subplot()
    Ns = [p["N"] for p in points]
    for key, label in (("median_us", "step (median)"), ("build_us", "build"),
                       ("solve_us", "solve + check"), ("glue_us", "glue")):
        ax.loglog(Ns, [p[key] for p in points], "o-", ms=3, lw=1.2, label=label)
    ax.set_xlabel("prediction horizon N (Nu = 2)")
    ax.set_ylabel("time per control step [us]")
    ax.set_title(f"Condensed ltv + DAQP, figure 8: step time ~ N^{slope:.2f} for N >= 10",
                 fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path)


def table(results: list[dict]) -> str:
    rows = []
    for res in results:
        for r in res["rows"]:
            rows.append([r["N"], r["controller"], f"{r['median_us']:.1f}", f"{r['p95_us']:.1f}",
                         f"{r['p95_over_median']:.2f}", f"{r['ratio_to_ours']:.2f}",
                         f"{r['success_rate']:.0%}", f"{r['rmse_position']:.4f}"])
    return markdown_table(rows, ["N", "controller", "median [us]", "p95 [us]", "p95 / median",
                                 "x nmpc-vpc rti+daqp", "solved", "RMSE [m]"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="closed-loop steps per round")
    ap.add_argument("--rounds", type=int, default=3, help="rounds (round-robin)")
    ap.add_argument("--horizons", default="3,20", help="horizons of the comparison")
    ap.add_argument("--sweep", default="3,5,10,20,30,50,70,100", help="horizons of the sweep")
    ap.add_argument("--no-baselines", action="store_true", help="nmpc-vpc only")
    ap.add_argument("--out", default="results/step_time", help="output folder")
    ap.add_argument("--update-readme", action="store_true",
                    help="write the tables into benchmarks/README.md")
    args = ap.parse_args()
    warnings.simplefilter("ignore", UserWarning)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python benchmarks/step_time.py", *sys.argv[1:]])
    results = []
    for N in [int(n) for n in args.horizons.split(",")]:
        print(f"N = {N}: comparing ...", flush=True)
        results.append(compare(N, args.steps, args.rounds, not args.no_baselines))
    print(table(results))
    for res in results:
        print("start-up (s):", {k: round(v, 2) for k, v in res["startup_s"].items()})
        for name, sp in res["split"].items():
            print(f"  {name}: build {sp['build'] * 1e6:.1f} us, solve+check "
                  f"{sp['solve'] * 1e6:.1f} us, glue {sp['glue'] * 1e6:.1f} us")
    pts = sweep([int(n) for n in args.sweep.split(",")], min(args.steps, 300))
    slope = growth_rate(pts)
    figure = out / "step_time_vs_horizon.png"
    sweep_figure(pts, slope, figure)
    print("sweep: " + ", ".join(f"N={p['N']}: {p['median_us']:.1f} us" for p in pts)
          + f"; growth ~ N^{slope:.2f} (N >= 10)")
    machine = machine_info()
    write_json({"machine": machine, "command": command, "comparison": results, "sweep": pts,
                "growth_exponent": slope}, out / "step_time.json")
    md = "\n".join([
        f"Command: `{command}` ({machine['date']}, {machine['cpu']}, {machine['cores']} cores).",
        "", table(results), "",
        "Split of the median nmpc-vpc step (build: QP construction; solve: solver call with "
        "our KKT check; glue: the rest):", "",
        markdown_table([[res["rows"][0]["N"], name, f"{sp['build'] * 1e6:.1f}",
                         f"{sp['solve'] * 1e6:.1f}", f"{sp['glue'] * 1e6:.1f}"]
                        for res in results for name, sp in res["split"].items()],
                       ["N", "controller", "build [us]", "solve [us]", "glue [us]"]), "",
        "Horizon sweep (ltv + DAQP, Nu = 2): "
        + ", ".join(f"N = {p['N']}: {p['median_us']:.0f} us" for p in pts)
        + f"; growth ~ N^{slope:.2f} for N >= 10.", "",
        "![step time vs N](figures/step_time_vs_horizon.png)",
    ])
    (out / "step_time.md").write_text(md + "\n\n## Machine\n\n" + machine_markdown(machine))
    if args.update_readme:
        here = Path(__file__).parent
        (here / "figures").mkdir(exist_ok=True)
        sweep_figure(pts, slope, here / "figures" / "step_time_vs_horizon.png")
        readme = here / "README.md"
        update_marked_section(readme, "step-time", md, heading="Control-step time")
        print(f"updated {readme}")


if __name__ == "__main__":
    main()
