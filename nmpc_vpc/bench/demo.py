"""``nmpc-vpc demo``: the paper reproduced on its scenarios, with the claims checked.

Runs both presets with the paper's formulation (eqs. 18-26, as printed) under every
solver (VPCDNN as printed and corrected, the gradient networks, the classical
back-ends), the corrected formulations and our tuning, and the kinematic bicycle in
place of CarSim. Writes the paper's figures (4-19) as PNG files, named and titled after
what ran (:func:`nmpc_vpc.plots.file_prefix`, :func:`nmpc_vpc.plots.run_title`), a results
table (JSON, CSV) and ``report.md`` with the paper-claims table: what the paper says, what
we measure, the verdict, the corrected alternative.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np

from ..errors import LowSuccessWarning
from ..metrics import METRIC_INFO
from ..plots import (
    comparison_figures,
    file_prefix,
    paper_figures,
    path_figure,
    run_title,
    steps_figure,
)
from ..scenarios import paper_circle, paper_figure8, sinusoid_bicycle
from ..sim_result import SimResult
from ..simulate import simulate
from ..solvers import available_solvers, solver_info
from .efficiency import TIE, batched_claim, cold_claim, efficiency_claim
from .machine import machine_info, machine_markdown
from .report import markdown_table, num, us, when, write_csv, write_json

#: The solvers of the paper's comparison, then the classical back-ends, in table order.
DEMO_SOLVERS = ("vpcdnn", "vpcdnn-paper", "grnn", "grnn-paper", "daqp", "osqp", "clarabel",
                "proxsuite")
ROW_KEYS = ("scenario", "formulation", "solver", "variant", "compiled_step",
            "solve_success_rate", "fallbacks", "rmse_position", "transient",
            "rmse_position_after", "time_to_tube", "settling_time", "max_violation",
            "qp_iterations_median", "solve_time_median", "step_time_median", "step_time_p95",
            "setup_time")
#: The console's line per run: its columns and their widths.
CONSOLE = (("scenario", 22), ("formulation", 11), ("solver", 13), ("variant", 8),
           ("QPs solved", 10), ("RMSE [m]", 8), ("wall [s]", 8))


def _save(fig, path: Path) -> Path:
    fig.savefig(path)
    return path


def _row(res: SimResult, variant: str) -> dict[str, Any]:
    m = res.metrics
    row = {"scenario": res.meta["scenario"], "formulation": res.meta["formulation"],
           "solver": res.meta["solver"], "variant": variant,
           "compiled_step": bool(res.meta.get("compiled_step"))}
    row.update({k: getattr(m, k) for k in ROW_KEYS[5:]})
    return row


def _console(*cells: Any) -> str:
    return "  " + " ".join(f"{c!s:{w}s}" for c, (_, w) in zip(cells, CONSOLE, strict=True))


def w_rank() -> tuple[int, int]:
    """Rank and size of eq. (35)'s W = [[M, E'], [E, 0]] on the paper QP
    (docs/formulation.md §6.2)."""
    from ..testing import paper_qp

    qp = paper_qp()
    m = qp.m_ineq
    W = np.block([[qp.P, qp.G.T], [qp.G, np.zeros((m, m))]])
    return int(np.linalg.matrix_rank(W)), W.shape[0]


def run_demo(out: Path, quick: bool = False, command: str = "nmpc-vpc demo",
             echo: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the reproduction and write its outputs in ``out`` (see the module docstring).

    ``quick=True`` shortens every run (for tests); the numbers then differ from the
    full reproduction's.
    """
    t_start = perf_counter()
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    have = set(available_solvers())
    solvers = [s for s in DEMO_SOLVERS if s in have]
    neural = "vpcdnn" if "vpcdnn" in have else "daqp"
    dur = {"circle": 6.0 if quick else 10 * np.pi, "figure8": 12.0 if quick else 40 * np.pi,
           "bicycle": 6.0 if quick else 16.0}
    circle, fig8 = paper_circle(duration=dur["circle"]), paper_figure8(duration=dur["figure8"])
    runs: dict[tuple[str, str, str, str], SimResult] = {}

    def run(sc, solver: str, formulation: str, tuning: str = "paper", **kw) -> SimResult:
        t0 = perf_counter()
        with warnings.catch_warnings():
            if not solver_info(solver).convergent:  # failing is what the demo shows of it
                warnings.simplefilter("ignore", LowSuccessWarning)
            res = simulate(sc, solver=solver, formulation=formulation, **kw)
        runs[sc.name, formulation, solver, tuning] = res
        m = res.metrics
        echo(_console(sc.name, formulation, solver, tuning, f"{m.solve_success_rate:.1%}",
                      f"{m.rmse_position:.4f}", f"{perf_counter() - t0:.1f}"))
        return res

    def group(title: str) -> None:
        echo(title)
        echo(_console(*(name for name, _ in CONSOLE)))

    group("Paper formulation (eqs. 18-26 as printed), every solver (through the same Python "
          "step, so that the solvers are compared alone):")
    for sc in (circle, fig8):
        for s in solvers:
            run(sc, s, "paper", compiled_step=False)
    group("The compiled step (one kernel call per control step):")
    for s in ("daqp", neural):
        run(fig8, s, "paper", "compiled")
    group("Corrected formulations (exact condensing) and terminal ingredients:")
    for sc in (circle, fig8):
        for form in ("ltv", "rti"):
            run(sc, neural, form)
    run(fig8, neural, "ltv", "riccati", terminal_cost="riccati")
    tuned = paper_figure8(duration=dur["figure8"], tuning="tuned")
    run(tuned, neural, "ltv", "tuned")
    run(tuned, neural, "rti", "tuned")
    bike = run(sinusoid_bicycle(duration=dur["bicycle"]), "daqp", "rti")

    echo("Figures:")
    written = []
    for sc in (circle, fig8):  # the paper's set-up: its Figs. 4-9 and 10-15
        written += list(paper_figures(runs[sc.name, "paper", neural, "paper"], figs).values())
    nets = [runs[fig8.name, "paper", s, "paper"] for s in
            ("vpcdnn", "grnn", "vpcdnn-paper", "grnn-paper")
            if (fig8.name, "paper", s, "paper") in runs]
    if len(nets) >= 2:
        prefix = f"{fig8.name}_paper_networks"
        written += list(comparison_figures(nets, figs, prefix=prefix).values())
        written.append(_save(steps_figure(nets, run_title(
            nets, "Network steps per QP along the loop (behind the paper's Figs. 16-18)",
            "")), figs / f"{prefix}_steps.png"))
    for r in (bike, runs[tuned.name, "ltv", neural, "tuned"]):
        written.append(_save(path_figure([r], run_title([r], "Path and reference", "path")),
                             figs / f"{file_prefix(r.meta)}_path.png"))
    echo(f"  {len(written)} PNG files in {figs}")

    rows = [_row(r, key[3]) for key, r in runs.items()]
    claims = _claims(runs, circle.name, fig8.name, tuned.name, neural)
    if neural != "daqp":  # the efficiency claim, cold and batched (bench/efficiency.py)
        echo("Efficiency, cold solves and many controllers:")
        claims.append(cold_claim(count=20 if quick else 60, repeat=1 if quick else 3))
        claims.append(batched_claim(size=16 if quick else 128, steps=5 if quick else 20))
        for c in claims[-2:]:
            echo(f"  {c['measured']}")
    machine = machine_info()
    write_json({"machine": machine, "command": command, "quick": quick, "rows": rows,
                "claims": claims}, out / "results.json")
    write_csv(rows, ROW_KEYS, out / "results.csv")
    report = _report(rows, claims, written, out, machine, command, quick,
                     perf_counter() - t_start)
    (out / "report.md").write_text(report)
    echo("")
    echo(markdown_table([[c["claim"], c["measured"], c["verdict"], c["alternative"]]
                         for c in claims], CLAIMS_HEADER))
    echo(f"\nwrote {out / 'report.md'}, results.json, results.csv ({perf_counter() - t_start:.0f}"
         " s)")
    return {"rows": rows, "claims": claims, "figures": written}


CLAIMS_HEADER = ["paper claim", "measured here", "verdict", "corrected alternative"]


def _claims(runs, circle: str, fig8: str, tuned: str, neural: str) -> list[dict[str, Any]]:
    def m(sc, form, solver, tuning="paper"):
        r = runs.get((sc, form, solver, tuning))
        return r.metrics if r is not None else None

    def sec(v: float) -> str:
        return "never" if v is None or not math.isfinite(v) else f"{v:.1f} s"

    def settles(x) -> bool:
        return x is not None and math.isfinite(x.settling_time)

    claims = []
    c, f = m(circle, "paper", neural), m(fig8, "paper", neural)
    fl, ft = m(fig8, "ltv", neural), m(tuned, "ltv", neural, "tuned")
    fr = m(fig8, "ltv", neural, "riccati")
    claims.append({
        "claim": "Circle: tracking errors converge quickly to zero (Figs. 8-9)",
        "measured": f"1 cm reached at {sec(c.time_to_tube)}, settled (stays within) from "
                    f"{sec(c.settling_time)}; RMSE {c.format('rmse_position_after')}"
        if c else "-",
        "verdict": "holds" if settles(c) else "does not hold",
        "alternative": "holds as claimed (the robot starts 0.2 m ahead, §9.2)"})
    claims.append({
        "claim": "Figure 8: tracking errors converge quickly to zero (Figs. 14-15)",
        "measured": (f"with the paper's QP and weights at N = 3 the position error has "
                     f"RMSE {f.format('rmse_position_after')} (ltv: "
                     f"{fl.format('rmse_position_after')}); settles in 1 cm: "
                     f"{sec(f.settling_time)}") if f and fl else "-",
        "verdict": "holds" if settles(f) else "does not hold",
        "alternative": (f"Riccati terminal cost: settles in 1 cm from {sec(fr.settling_time)}; "
                        f"with our tuning (Q = diag(10, 100, 1), terminal x3): "
                        f"{sec(ft.settling_time)}") if fr and ft else "-"})
    rank, size = w_rank()
    vp = m(fig8, "paper", "vpcdnn-paper")
    claims.append({
        "claim": "W of eq. (32) is square and invertible; the network (35) solves the QP",
        "measured": f"W has rank {rank} of {size}; eq. (35) as printed solved "
                    f"{vp.solve_success_rate:.0%} of the figure-8 QPs" if vp else
                    f"W has rank {rank} of {size}",
        "verdict": "holds" if rank == size and vp and vp.solve_success_rate == 1.0
        else "does not hold",
        "alternative": "corrected VPCDNN (smoothed Fischer-Burmeister KKT map, §7): "
                       f"{m(fig8, 'paper', 'vpcdnn').solve_success_rate:.0%} solved"
        if m(fig8, "paper", "vpcdnn") else "-"})
    v, g = m(fig8, "paper", "vpcdnn"), m(fig8, "paper", "grnn")
    if v and g:
        faster = v.qp_iterations_median < g.qp_iterations_median
        claims.append({
            "claim": "VPCDNN converges faster than the gradient RNN (Figs. 16-18)",
            "measured": f"median network steps per QP {v.qp_iterations_median:.0f} vs "
                        f"{g.qp_iterations_median:.0f}; {us(v.solve_time_median)} vs "
                        f"{us(g.solve_time_median)} us per solve; same tracking (RMSE "
                        f"{num(v.rmse_position, '.4f')} vs {num(g.rmse_position, '.4f')} m)",
            "verdict": "holds (the corrected networks)" if faster else "does not hold",
            "alternative": "both networks as printed fail (0 % solved)"})
    # One definition (efficiency.EFFICIENCY), one pair of runs: the compiled step where
    # both ran it.
    pair = [runs.get((fig8, "paper", s, "compiled")) for s in (neural, "daqp")]
    if None in pair:
        pair = [runs.get((fig8, "paper", s, "paper")) for s in (neural, "daqp")]
    if None not in pair and neural != "daqp":
        claims.append(efficiency_claim(*pair))
    return claims


def _after(value: float) -> str:
    return "n/a (shorter run)" if value is None or not math.isfinite(value) else num(value)


def _report(rows, claims, figures, out: Path, machine, command, quick, seconds) -> str:
    header = ["scenario", "formulation", "solver", "variant", "step", "QPs solved",
              "fallbacks", "RMSE [m]", "transient [s]", "RMSE after transient [m]",
              "1 cm reached at [s]", "settles in 1 cm at [s]", "max viol.", "iters",
              "solve [us]", "step [us]", "setup [ms]"]
    table = [[r["scenario"], r["formulation"], r["solver"], r["variant"],
              "compiled" if r["compiled_step"] else "Python",
              f"{r['solve_success_rate']:.1%}", r["fallbacks"], num(r["rmse_position"]),
              f"{r['transient']:g}", _after(r["rmse_position_after"]), when(r["time_to_tube"]),
              when(r["settling_time"]), num(r["max_violation"], ".1e"),
              num(r["qp_iterations_median"], ".0f"), us(r["solve_time_median"]),
              us(r["step_time_median"]), num(r["setup_time"] * 1e3, ".1f")] for r in rows]
    columns = {"step": "compiled: one kernel call per control step; Python: the Python step",
               "QPs solved": METRIC_INFO["solve_success_rate"][1],
               "fallbacks": METRIC_INFO["fallbacks"][1] + " (its shifted plan, then the "
                            "reference input)",
               "RMSE [m]": METRIC_INFO["rmse_position"][1],
               "transient [s]": METRIC_INFO["transient"][1],
               "RMSE after transient [m]": "the position RMSE over t >= transient",
               "1 cm reached at [s]": METRIC_INFO["time_to_tube"][1],
               "settles in 1 cm at [s]": METRIC_INFO["settling_time"][1],
               "max viol.": METRIC_INFO["max_violation"][1],
               "iters": METRIC_INFO["qp_iterations_median"][1],
               "solve [us]": METRIC_INFO["solve_time_median"][1],
               "step [us]": METRIC_INFO["step_time_median"][1],
               "setup [ms]": METRIC_INFO["setup_time"][1]}
    measured_as = [c for c in claims if "definition" in c]
    parts = [
        "# nmpc-vpc: the paper reproduced", "",
        f"Command: `{command}`{' (quick settings)' if quick else ''}; ran in {seconds:.0f} s.",
        "", "Hu et al., *Nonlinear Model Predictive Control for Mobile Robot Using "
        "Varying-Parameter Convergent Differential Neural Network*, Robotics 2019. What "
        "differs from the paper and why: docs/paper-corrections.md.", "",
        "## Paper claims", "",
        markdown_table([[c["claim"], c["measured"], c["verdict"], c["alternative"]]
                        for c in claims], CLAIMS_HEADER), ""]
    if measured_as:
        parts += ["Efficiency is measured as:", ""]
        parts += [f"- {c['claim'].split(': ')[-1]}: {c['definition']};" for c in measured_as]
        parts += ["", f"within {TIE:.0%} of each other the verdict is undecided (one run on "
                  "one machine).", ""]
    parts += ["## Runs", "", markdown_table(table, header), "", "Columns:", ""]
    parts += [f"- {k}: {v}" for k, v in columns.items()]
    parts += ["", "## Figures", ""]
    parts += [f"![{p.stem}]({p.relative_to(out)})" for p in figures]
    parts += ["", "## Machine", "", machine_markdown(machine), ""]
    return "\n".join(parts)
