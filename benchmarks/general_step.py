"""Control-step time on the general problems: nmpc-vpc against CasADi's RTI and acados.

The scenarios are the cart-pole swing-up (N = 20, dt = 0.05 s) and the robot among
obstacles (N = Nu = 20, two soft distance constraints, one obstacle moving); see
nmpc_vpc/problems.py and docs/formulation.md §11.6. Controllers, each on the same problem:

- nmpc-vpc, compiled step, DAQP and vpcdnn (the default path);
- CasADi ``sqpmethod`` with one full Gauss-Newton step per control step from the shifted
  previous solution, DAQP as its QP solver, through ``Function.buffer()``
  (nmpc_vpc/bench/problem_baseline.py);
- acados SQP_RTI (partial condensing, HPIPM, SPEED_ABS) through its Cython interface,
  shifting its iterate each step, in a venv of its own (benchmarks/acados_baseline.py;
  ``--setup-acados`` creates it; without it acados is skipped).

Closed loops of every controller run in rounds, in turn (round-robin, acados as a
subprocess in the same rounds), so the machine's noise hits all alike. Reported per
controller: the median and p95 of the per-step time pooled over rounds, the median over
rounds of the ratio of its per-round median to nmpc-vpc + DAQP's, and the closed-loop
result (swing-up time; clearance of each obstacle, position RMSE; and the largest
difference of its states to nmpc-vpc + DAQP's).

    python benchmarks/general_step.py                  # writes results/general_step
    python benchmarks/general_step.py --update-readme  # and the table in benchmarks/README.md
    python benchmarks/general_step.py --rounds 1 --scenarios cartpole   # quick look
    python benchmarks/general_step.py --tight           # nmpc-vpc alone, a light plant
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

import nmpc_vpc as nv
from nmpc_vpc.bench.acados_env import acados_python
from nmpc_vpc.bench.machine import machine_info
from nmpc_vpc.bench.problem_baseline import CasadiProblemRTI
from nmpc_vpc.bench.report import markdown_table, update_marked_section, write_json
from nmpc_vpc.models import wrap_angle
from nmpc_vpc.simulate import plant_stepper

HERE = Path(__file__).resolve().parent
REFERENCE = "nmpc-vpc + daqp"
ACADOS_SCRIPT = HERE / "acados_baseline.py"


def closed_loop(step, sc, steps: int) -> dict[str, Any]:
    """``step(x, t) -> u`` in closed loop with the scenario's plant."""
    plant = plant_stepper(sc.model, sc.dt, "auto")
    x = sc.x0.astype(float).copy()
    states, inputs, times = [x], [], np.zeros(steps)
    for k in range(steps):
        t0 = time.perf_counter()
        u = step(x, k * sc.dt)
        times[k] = time.perf_counter() - t0
        inputs.append(np.array(u, dtype=float))
        x = plant(x, u)
        states.append(x)
    return {"step_time": times, "state": np.array(states), "input": np.array(inputs)}


def outcome(sc, state: np.ndarray, inputs: np.ndarray) -> dict[str, float]:
    """The closed-loop result that must match across controllers."""
    t = sc.dt * np.arange(state.shape[0])
    out: dict[str, float] = {}
    if sc.name == "cartpole":
        up = np.abs(wrap_angle(state[:, 1])) <= 0.1
        out["swing_up_s"] = float(t[np.flatnonzero(~up)[-1] + 1]) if up[-1] else float("nan")
        out["final_cart_m"] = float(abs(state[-1, 0]))
    if sc.obstacles:
        for i, o in enumerate(sc.obstacles):
            d = np.hypot(*(state[:, :2] - o.at(t)).T) - o.radius
            out[f"clearance{i}_m"] = float(d.min())
        ref = sc.reference.sample(t)
        pos = np.hypot(state[:, 0] - ref[:, 0], state[:, 1] - ref[:, 1])
        out["rmse_position_m"] = float(np.sqrt(np.mean(pos ** 2)))
        out["final_error_m"] = float(pos[-1])
        stopped = np.abs(inputs[:, 0]) < 0.01
        out["longest_stop_s"] = float(_longest_run(stopped) * sc.dt)
    return out


def _longest_run(flags: np.ndarray) -> int:
    best = run = 0
    for f in flags:
        run = run + 1 if f else 0
        best = max(best, run)
    return best


def run_acados(python: str, scenario: str, steps: int) -> dict[str, Any] | None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "acados.json"
        proc = subprocess.run([python, str(ACADOS_SCRIPT), "--problem", scenario, "--steps",
                               str(steps), "--out", str(out)], capture_output=True, text=True)
        if proc.returncode != 0 or not out.exists():
            print(f"  acados failed: {proc.stderr.strip().splitlines()[-1:]}")
            return None
        return json.loads(out.read_text())


def compare(name: str, rounds: int, acados: str | None) -> dict[str, Any]:
    sc = nv.scenarios.get_scenario(name)
    steps = sc.steps
    t0 = time.perf_counter()
    ours = {"nmpc-vpc + daqp": nv.NMPC(sc.problem, solver="daqp"),
            "nmpc-vpc + vpcdnn": nv.NMPC(sc.problem, solver="vpcdnn")}
    startup = {"nmpc-vpc": time.perf_counter() - t0}
    t0 = time.perf_counter()
    casadi = CasadiProblemRTI(sc.problem)
    startup["casadi-rti"] = time.perf_counter() - t0
    params = ours[REFERENCE].parameters  # the stage parameters the baseline is given

    def casadi_step(x, t):
        if params.dynamic:
            params.refresh(t)
        return casadi.step(x, t, params.values)[0]

    times: dict[str, list[np.ndarray]] = {}
    medians: dict[str, list[float]] = {}
    loops: dict[str, dict[str, Any]] = {}
    for _ in range(rounds):
        for label, ctrl in ours.items():
            ctrl.reset()
            loops[label] = closed_loop(lambda x, t, c=ctrl: c.step(x, t)[0], sc, steps)
        casadi.reset()
        loops["casadi-rti (daqp, buffer)"] = closed_loop(casadi_step, sc, steps)
        if acados is not None:
            res = run_acados(acados, name, steps)
            if res is not None:
                loops["acados SQP_RTI"] = {"step_time": np.asarray(res["step_time"]),
                                           "state": np.asarray(res["state"]),
                                           "input": np.asarray(res["input"]),
                                           "acados": res}
        for label, loop in loops.items():
            times.setdefault(label, []).append(loop["step_time"][1:])
            medians.setdefault(label, []).append(float(np.median(loop["step_time"][1:])))
    ref_states = loops[REFERENCE]["state"]
    rows = []
    for label, loop in loops.items():
        pooled = np.concatenate(times[label])
        n = min(len(medians[label]), len(medians[REFERENCE]))
        ratio = float(np.median(np.array(medians[label][:n]) / np.array(medians[REFERENCE][:n])))
        same = loop["state"].shape == ref_states.shape
        rows.append({"scenario": name, "controller": label,
                     "median_us": float(np.median(pooled)) * 1e6,
                     "p95_us": float(np.percentile(pooled, 95)) * 1e6,
                     "ratio_to_ours": ratio,
                     "max_state_difference": float(np.max(np.abs(
                         loop["state"] - ref_states))) if same else float("nan"),
                     **outcome(sc, loop["state"], loop["input"]),
                     "acados_time_tot_median_us": loop["acados"]["time_tot_median"] * 1e6
                     if "acados" in loop else None})
    return {"rows": rows, "startup_s": startup, "steps": steps,
            "acados_notes": loops.get("acados SQP_RTI", {}).get("acados", {}).get("notes")}


def tight(name: str, rounds: int) -> None:
    """nmpc-vpc + DAQP's step time with nothing else in the loop but an RK4 call."""
    sc = nv.scenarios.get_scenario(name)
    ctrl = nv.NMPC(sc.problem, solver="daqp")
    F = sc.model.discretize(sc.dt, "rk4", steps=10)
    split = []
    for _ in range(rounds):
        ctrl.reset()
        x = sc.x0.astype(float).copy()
        for k in range(sc.steps):
            t0 = time.perf_counter()
            u, info = ctrl.step(x, k * sc.dt)
            wall = time.perf_counter() - t0
            if k:
                split.append((wall, info.build_time, info.solve_time))
            x = np.asarray(F(x, u)).ravel()
    wall, build, solve = np.median(np.array(split), axis=0) * 1e6
    print(f"{name}: nmpc-vpc + daqp step median {wall:.1f} us (build {build:.1f}, solve "
          f"{solve:.1f}, the rest {wall - build - solve:.1f}); {rounds} x {sc.steps - 1} steps, "
          f"{time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}")


def table(results: list[dict[str, Any]]) -> str:
    rows = []
    for res in results:
        for r in res["rows"]:
            result = ", ".join(f"{k.replace('_', ' ')} {v:.3g}" for k, v in r.items()
                               if k.endswith(("_s", "_m")) and v is not None)
            rows.append([r["scenario"], r["controller"], f"{r['median_us']:.1f}",
                         f"{r['p95_us']:.1f}", f"{r['ratio_to_ours']:.2f}",
                         f"{r['max_state_difference']:.1e}", result])
    return markdown_table(rows, ["scenario", "controller", "step median [us]", "p95 [us]",
                                 f"x {REFERENCE}", "max |x - ours|", "closed loop"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="cartpole,obstacles")
    ap.add_argument("--rounds", type=int, default=3, help="rounds (round-robin)")
    ap.add_argument("--no-acados", action="store_true", help="skip acados")
    ap.add_argument("--setup-acados", action="store_true",
                    help="create acados' venv first (benchmarks/acados_baseline.py --setup)")
    ap.add_argument("--out", default="results/general_step", help="output folder")
    ap.add_argument("--update-readme", action="store_true",
                    help="write the table into benchmarks/README.md")
    ap.add_argument("--tight", action="store_true",
                    help="only nmpc-vpc + daqp, stepping alone (the plant a CasADi RK4 call)")
    args = ap.parse_args()
    if args.tight:
        for name in args.scenarios.split(","):
            tight(name, args.rounds)
        return
    warnings.simplefilter("ignore", UserWarning)
    if args.setup_acados:
        subprocess.run([sys.executable, str(ACADOS_SCRIPT), "--setup"], check=True)
    acados = None if args.no_acados else acados_python(ACADOS_SCRIPT)
    if acados is None and not args.no_acados:
        print("acados: no venv (run with --setup-acados to create it); skipped")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python benchmarks/general_step.py", *sys.argv[1:]])
    results = []
    for name in args.scenarios.split(","):
        print(f"{name}: {args.rounds} round(s) ...", flush=True)
        results.append(compare(name, args.rounds, acados))
    text = table(results)
    print(text)
    machine = machine_info()
    write_json({"machine": machine, "command": command, "results": results},
               out / "general_step.json")
    md = "\n".join([f"Command: `{command}` ({machine['date']}, {machine['cpu']}, "
                    f"{machine['cores']} cores).", "", text, "",
                    "Start-up (s): " + "; ".join(
                        f"{res['rows'][0]['scenario']}: " + ", ".join(
                            f"{k} {v:.2f}" for k, v in res["startup_s"].items())
                        for res in results)])
    (out / "general_step.md").write_text(md + "\n")
    if args.update_readme:
        update_marked_section(HERE / "README.md", "general-step", md,
                              heading="General problems: nmpc-vpc, CasADi RTI, acados")
    print(f"wrote {out / 'general_step.json'} and {out / 'general_step.md'}")


if __name__ == "__main__":
    main()
