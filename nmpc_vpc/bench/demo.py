"""``nmpc-vpc demo``: the paper reproduced on its scenarios, with the claims checked.

Runs both presets with the paper's formulation (eqs. 18-26, as printed) under every
solver (VPCDNN as printed and corrected, the gradient networks, the classical
back-ends), the corrected formulations and our tuning, and the kinematic bicycle in
place of CarSim. Writes the paper's figures (4-19) as PNG files, a results table
(JSON, CSV) and ``report.md`` with the paper-claims table: what the paper says, what we
measure, the corrected alternative.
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
from ..plots import comparison_figures, paper_figures, path_figure
from ..scenarios import paper_circle, paper_figure8, sinusoid_bicycle
from ..simulate import SimResult, simulate
from ..solvers import available_solvers, solver_info
from .machine import machine_info, machine_markdown
from .report import markdown_table, num, us, write_csv, write_json

#: The solvers of the paper's comparison, then the classical back-ends, in table order.
DEMO_SOLVERS = ("vpcdnn", "vpcdnn-paper", "grnn", "grnn-paper", "daqp", "osqp", "clarabel",
                "proxsuite")
ROW_KEYS = ("scenario", "formulation", "solver", "tuning", "solve_success_rate", "fallbacks",
            "rmse_position", "rmse_position_after", "time_to_tube", "time_in_tube",
            "max_violation", "qp_iterations_median", "solve_time_median", "step_time_median",
            "step_time_p95")


def _steps_figure(results: list[SimResult], path: Path) -> Path:
    """Network steps per QP along the closed loop (the quantity behind Figs. 16-18)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 4.0), dpi=100, layout="constrained")
    ax = fig.add_subplot()
    for r in results:
        ax.plot(r.time[:-1], np.maximum(r.qp_iterations, 1), lw=1.0,
                label=f"{r.meta['solver']} ({r.metrics.solve_success_rate:.0%} of QPs solved)")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("network steps per QP")
    ax.set_title("Figs. 16-18 (paper), behind the curves: network steps per QP, figure 8",
                 fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path)
    return path


def _row(res: SimResult, tuning: str) -> dict[str, Any]:
    m = res.metrics
    row = {"scenario": res.meta["scenario"], "formulation": res.meta["formulation"],
           "solver": res.meta["solver"], "tuning": tuning}
    row.update({k: getattr(m, k) for k in ROW_KEYS[4:]})
    return row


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
        echo(f"  {sc.name:22s} {formulation:6s} {solver:13s} {tuning:8s} success "
             f"{m.solve_success_rate:6.1%}  RMSE {m.rmse_position:.4f} m  "
             f"({perf_counter() - t0:.1f} s)")
        return res

    echo("Paper formulation (eqs. 18-26 as printed), every solver (through the same Python "
         "step, so that the solvers are compared alone):")
    for sc in (circle, fig8):
        for s in solvers:
            run(sc, s, "paper", compiled_step=False)
    echo("The compiled step (one kernel call per control step):")
    for s in ("daqp", neural):
        run(fig8, s, "paper", "compiled")
    echo("Corrected formulations (exact condensing) and terminal ingredients:")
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
    for sc, base in ((circle, "circle"), (fig8, "figure8")):
        r = runs[sc.name, "paper", neural, "paper"]
        written += list(paper_figures(r, figs, prefix=f"{base}_paper_{neural}").values())
    nets = [runs[fig8.name, "paper", s, "paper"] for s in
            ("vpcdnn", "grnn", "vpcdnn-paper", "grnn-paper")
            if (fig8.name, "paper", s, "paper") in runs]
    if len(nets) >= 2:
        written += list(comparison_figures(nets, figs, prefix="figure8_networks").values())
        written.append(_steps_figure(nets, figs / "figure8_networks_steps.png"))
    fig = path_figure([bike], "Fig. 19 (paper, CarSim there): kinematic bicycle on a sinusoid")
    fig.savefig(figs / "fig19_bicycle_sinusoid.png")
    written.append(figs / "fig19_bicycle_sinusoid.png")
    fig = path_figure([runs[tuned.name, "ltv", neural, "tuned"]],
                      "Figure 8 with our tuning (ltv, Riccati terminal, N = 3)")
    fig.savefig(figs / "figure8_tuned_path.png")
    written.append(figs / "figure8_tuned_path.png")
    echo(f"  {len(written)} PNG files in {figs}")

    rows = [_row(r, key[3]) for key, r in runs.items()]
    claims = _claims(runs, circle.name, fig8.name, tuned.name, neural)
    machine = machine_info()
    write_json({"machine": machine, "command": command, "quick": quick, "rows": rows,
                "claims": claims}, out / "results.json")
    write_csv(rows, ROW_KEYS, out / "results.csv")
    report = _report(rows, claims, written, out, machine, command, quick,
                     perf_counter() - t_start)
    (out / "report.md").write_text(report)
    echo("")
    echo(markdown_table([[c["claim"], c["measured"], c["alternative"]] for c in claims],
                        ["paper claim", "measured here", "corrected alternative"]))
    echo(f"\nwrote {out / 'report.md'}, results.json, results.csv ({perf_counter() - t_start:.0f}"
         " s)")
    return {"rows": rows, "claims": claims, "figures": written}


def _claims(runs, circle: str, fig8: str, tuned: str, neural: str) -> list[dict[str, str]]:
    def m(sc, form, solver, tuning="paper"):
        r = runs.get((sc, form, solver, tuning))
        return r.metrics if r is not None else None

    def sec(v: float) -> str:
        return "never" if v is None or not math.isfinite(v) else f"{v:.1f} s"

    claims = []
    c, f = m(circle, "paper", neural), m(fig8, "paper", neural)
    fl, ft = m(fig8, "ltv", neural), m(tuned, "ltv", neural, "tuned")
    fr = m(fig8, "ltv", neural, "riccati")
    claims.append({
        "claim": "Circle: tracking errors converge quickly to zero (Figs. 8-9)",
        "measured": f"1 cm reached at {sec(c.time_to_tube)}, held from {sec(c.time_in_tube)}; "
                    f"RMSE after 5 s {num(c.rmse_position_after)} m" if c else "-",
        "alternative": "holds as claimed (the robot starts 0.2 m ahead, §9.2)"})
    claims.append({
        "claim": "Figure 8: tracking errors converge quickly to zero (Figs. 14-15)",
        "measured": (f"with the paper's QP and weights at N = 3 the position error stays at "
                     f"RMSE {num(f.rmse_position_after, '.3f')} m after 20 s (ltv: "
                     f"{num(fl.rmse_position_after, '.3f')} m); 1 cm: {sec(f.time_in_tube)}")
        if f and fl else "-",
        "alternative": (f"Riccati terminal cost: 1 cm from {sec(fr.time_in_tube)}; with our "
                        f"tuning (Q = diag(10, 100, 1), terminal x3): {sec(ft.time_in_tube)}")
        if fr and ft else "-"})
    rank, size = w_rank()
    vp = m(fig8, "paper", "vpcdnn-paper")
    claims.append({
        "claim": "W of eq. (32) is square and invertible; the network (35) solves the QP",
        "measured": f"W has rank {rank} of {size}; eq. (35) as printed solved "
                    f"{vp.solve_success_rate:.0%} of the figure-8 QPs" if vp else
                    f"W has rank {rank} of {size}",
        "alternative": "corrected VPCDNN (smoothed Fischer-Burmeister KKT map, §7): "
                       f"{m(fig8, 'paper', 'vpcdnn').solve_success_rate:.0%} solved"
        if m(fig8, "paper", "vpcdnn") else "-"})
    v, g = m(fig8, "paper", "vpcdnn"), m(fig8, "paper", "grnn")
    if v and g:
        claims.append({
            "claim": "VPCDNN converges faster than the gradient RNN (Figs. 16-18)",
            "measured": f"median network steps per QP {v.qp_iterations_median:.0f} vs "
                        f"{g.qp_iterations_median:.0f}; {us(v.solve_time_median)} vs "
                        f"{us(g.solve_time_median)} us per solve; same tracking (RMSE "
                        f"{num(v.rmse_position, '.4f')} vs {num(g.rmse_position, '.4f')} m)",
            "alternative": "holds for the corrected networks; both paper variants fail"})
    exact = {s: m(fig8, "paper", s) for s in ("daqp", "osqp", "clarabel", "proxsuite")}
    if v and all(exact.values()):
        times = ", ".join(f"{s} {us(e.solve_time_median)}" for s, e in exact.items())
        cv, cd = m(fig8, "paper", neural, "compiled"), m(fig8, "paper", "daqp", "compiled")
        steps = (f"; whole control step in the compiled step: {neural} "
                 f"{us(cv.step_time_median)} us, daqp {us(cd.step_time_median)} us"
                 if cv and cd else "")
        claims.append({
            "claim": "VPCDNN is more efficient than traditional numerical methods",
            "measured": f"median solve through the same Python step (incl. our KKT check): "
                        f"vpcdnn {us(v.solve_time_median)} us; {times} us{steps}",
            "alternative": "see benchmarks/README.md for the side-by-side timing runs"})
    return claims


def _report(rows, claims, figures, out: Path, machine, command, quick, seconds) -> str:
    header = ["scenario", "formulation", "solver", "tuning", "success", "fallbacks",
              "RMSE [m]", "RMSE after [m]", "1 cm reached [s]", "1 cm held from [s]",
              "max viol.", "iters", "solve [us]", "step [us]"]
    table = [[r["scenario"], r["formulation"], r["solver"], r["tuning"],
              f"{r['solve_success_rate']:.1%}", r["fallbacks"], num(r["rmse_position"]),
              num(r["rmse_position_after"]), num(r["time_to_tube"], ".1f"),
              num(r["time_in_tube"], ".1f"), num(r["max_violation"], ".1e"),
              num(r["qp_iterations_median"], ".0f"), us(r["solve_time_median"]),
              us(r["step_time_median"])] for r in rows]
    parts = [
        "# nmpc-vpc: the paper reproduced", "",
        f"Command: `{command}`{' (quick settings)' if quick else ''}; ran in {seconds:.0f} s.",
        "", "Hu et al., *Nonlinear Model Predictive Control for Mobile Robot Using "
        "Varying-Parameter Convergent Differential Neural Network*, Robotics 2019. What "
        "differs from the paper and why: docs/paper-corrections.md.", "",
        "## Paper claims", "",
        markdown_table([[c["claim"], c["measured"], c["alternative"]] for c in claims],
                       ["paper claim", "measured here", "corrected alternative"]), "",
        "## Runs", "",
        "Fallbacks: steps where a QP was not solved by our residual check and the "
        "controller applied its shifted plan or the reference input instead.", "",
        markdown_table(table, header), "", "## Figures", ""]
    parts += [f"![{p.stem}]({p.relative_to(out)})" for p in figures]
    parts += ["", "## Machine", "", machine_markdown(machine), ""]
    return "\n".join(parts)
