"""The paper's efficiency claim, measured three ways, each with a verdict.

The paper ends on "VPCDNN is more efficient than traditional numerical methods". What
that can mean, and how each is measured here (the corrected network ``vpcdnn`` against
DAQP, the fastest classical back-end we have):

- **per step** (:func:`efficiency_claim`): :data:`EFFICIENCY`, on the same closed loop;
- **cold** (:func:`cold_claim`): one ``nv.solve`` per QP with no warm start and a fresh
  workspace, the median whole call, on QPs of the paper's shape the loop never saw
  (:func:`nmpc_vpc.testing.paper_qp_sequence`);
- **batched** (:func:`batched_claim`): control steps per second of ``B`` controllers,
  ``vpcdnn`` against DAQP, both stepped together by :class:`~nmpc_vpc.ControllerBatch`
  (and DAQP one controller at a time, for context).

Each returns a row of the demo's claims table (``claim``, ``measured``, ``verdict``,
``ratio``, ``definition``, ``alternative``); a ratio within :data:`TIE` of 1 is a tie.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from time import perf_counter
from typing import Any

import numpy as np

from ..sim_result import SimResult
from .closed_loop import batch_states
from .report import us

#: Ratios within this of 1 do not tell two solvers apart (one run, one machine).
TIE = 0.1
#: The claim, as the paper states it.
CLAIM = "VPCDNN is more efficient than traditional numerical methods"
#: What the per-step claim is measured as (one definition, for the demo and notebook 1).
EFFICIENCY = ("the median time of a whole control step after the first (QP build, solve, "
              "our KKT check, plan), the corrected VPCDNN against DAQP on the same closed "
              "loop, both through the same step")
COLD = ("the median time of a whole cold nv.solve (workspace set-up, solve, our KKT check), "
        "no warm start, on QPs of the paper's shape not seen by the loop")
BATCHED = ("control steps per second of B controllers of the figure 8 (the paper's QP), "
           "vpcdnn against "
           "DAQP, each batched (nv.ControllerBatch: one thread per 64 controllers, at most "
           "the cores; the compiled step); DAQP stepped one controller at a time from Python "
           "for context")


def verdict(ratio: float, neural: str, exact: str) -> str:
    """The verdict on ``ratio = neural's time / exact's time`` (below 1: the network is
    faster)."""
    if not math.isfinite(ratio):
        return "not measured"
    if ratio < 1 - TIE:
        return f"holds: {neural} takes {ratio:.2f} of {exact}'s time ({1 / ratio:.1f}x faster)"
    if ratio > 1 + TIE:
        return f"does not hold: {exact} is {ratio:.1f}x faster"
    return f"undecided: within {TIE:.0%} of each other"


def _step_kind(res: SimResult) -> str:
    return "compiled" if res.meta.get("compiled_step") else "Python"


def efficiency_claim(neural: SimResult, exact: SimResult) -> dict[str, Any]:
    """Per step: :data:`EFFICIENCY`, the ratio ``neural / exact`` of the median step
    times of two runs of the same loop."""
    a, b = neural.metrics.step_time_median, exact.metrics.step_time_median
    ratio = a / b if b > 0 else math.nan
    keys = ("scenario", "formulation", "horizon", "compiled_step")
    differ = [k for k in keys if neural.meta.get(k) != exact.meta.get(k)]
    ns, es = neural.meta["solver"], exact.meta["solver"]
    m = neural.meta
    measured = (f"median control step {us(a)} us ({ns}) vs {us(b)} us ({es}): ratio "
                f"{ratio:.2f} ({_step_kind(neural)} step, {m.get('scenario')}, "
                f"{m.get('formulation')} QP, N = {m.get('horizon')})")
    text = (f"not measured: the runs differ in {', '.join(differ)}" if differ
            else verdict(ratio, ns, es))
    return {"claim": f"{CLAIM}: per control step", "measured": measured, "verdict": text,
            "ratio": ratio, "definition": EFFICIENCY,
            "alternative": "benchmarks/README.md: every solver, both steps, N = 3 and 20"}


def cold_claim(count: int = 60, repeat: int = 3, seed: int = 11, neural: str = "vpcdnn",
               exact: tuple[str, ...] = ("daqp", "qpsolvers:daqp")) -> dict[str, Any]:
    """Cold: :data:`COLD`, ``count`` QPs of ``paper_qp_sequence(seed=seed)``, each solver
    ``repeat`` times, round-robin; the ratio of ``neural``'s median to the fastest of
    ``exact`` (DAQP through our back-end and through qpsolvers, where installed), the
    back-ends' own solve times (where the network loses), and the QPs each solved."""
    import nmpc_vpc as nv
    from nmpc_vpc.testing import paper_qp_sequence

    have = set(nv.available_solvers(include_qpsolvers=True))
    names = [neural, *(e for e in exact if e in have)]
    if len(names) < 2 or neural not in have:
        raise ValueError(f"cold_claim needs {neural} and one of {', '.join(exact)}; "
                         f"installed: {', '.join(sorted(have))}")
    qps = paper_qp_sequence(count, seed=seed)
    calls: dict[str, list[float]] = {name: [] for name in names}
    solves: dict[str, list[float]] = {name: [] for name in names}
    solved: dict[str, list[bool]] = {name: [] for name in names}
    steps: dict[str, list[int]] = {name: [] for name in names}
    for name in names:  # warm-up: kernels loaded, libraries opened
        nv.solve(qps[0], name)
    for _ in range(repeat):
        for qp in qps:
            for name in names:
                t0 = perf_counter()
                r = nv.solve(qp, name)
                calls[name].append(perf_counter() - t0)
                solves[name].append(r.solve_time)
                solved[name].append(r.success)
                steps[name].append(r.iterations)
    med = {name: float(np.median(v)) for name, v in calls.items()}
    best = min(names[1:], key=med.__getitem__)
    ratio = med[neural] / med[best]
    def steps_of(name: str) -> str:
        k = float(np.median(steps[name]))
        return f"{k:.0f} steps" if k >= 0 else "steps not reported"

    parts = [f"{name} {us(med[name])} us (its own solve {us(float(np.median(solves[name])))} "
             f"us, {steps_of(name)}, {np.mean(solved[name]):.0%} solved)" for name in names]
    measured = (f"median cold nv.solve on {count} QPs x {repeat}: " + "; ".join(parts)
                + f": ratio {ratio:.2f} to {best}")
    return {"claim": f"{CLAIM}: cold solves", "measured": measured,
            "verdict": verdict(ratio, neural, best), "ratio": ratio, "definition": COLD,
            "alternative": "benchmarks/neural_bench.py: random QPs too, every solver"}


#: A step of many controllers: ``step(X, t) -> (U, reports)``, ``(B, nx)`` states in;
#: the reports (a BatchStepInfo, or one StepInfo per controller) are read after the clock.
ManySteps = Callable[[np.ndarray, float], tuple[np.ndarray, Any]]


#: The spread of a batch's planar initial states: 5 cm, 5 cm, 0.1 rad.
PLANAR_SPREAD = (0.05, 0.05, 0.1)


def stepped_together(batch: Any) -> ManySteps:
    """Every controller of ``batch`` (a :class:`~nmpc_vpc.ControllerBatch`) by one call."""
    return batch.step


def stepped_one_at_a_time(controllers: Any) -> ManySteps:
    """Each controller by its own ``step`` call, in a Python loop."""
    ctrls = list(controllers)

    def step(X: np.ndarray, t: float) -> tuple[np.ndarray, list[Any]]:
        U = np.empty((len(ctrls), ctrls[0].model.nu))
        infos = []
        for b, c in enumerate(ctrls):
            U[b], info = c.step(X[b], t)
            infos.append(info)
        return U, infos

    return step


def timed_loops(step: ManySteps, X0: np.ndarray, steps: int, scenario: Any
                ) -> dict[str, np.ndarray]:
    """``steps`` closed-loop steps of every controller from ``X0`` (the exact planar
    plant, not timed): the wall time of each step of all, the inputs and the QPs solved
    (read from the reports after the clock stopped: a StepInfo assembles its result
    when first asked, which a one-at-a-time loop would otherwise be charged for)."""
    X = X0.copy()
    walls, inputs, solved = [], [], []
    for k in range(steps):
        t0 = perf_counter()
        U, reports = step(X, k * scenario.dt)
        walls.append(perf_counter() - t0)
        inputs.append(U)
        solved.append(reports.success if hasattr(reports, "success") else np.array(
            [i.result is not None and i.result.success for i in reports]))
        X = np.array([scenario.model.exact_step(x, u, scenario.dt)
                      for x, u in zip(X, U, strict=True)])
    return {"walls": np.array(walls), "inputs": np.array(inputs), "solved": np.array(solved)}


def batched_claim(size: int = 128, steps: int = 20, horizon: int = 3, seed: int = 0,
                  neural: str = "vpcdnn", exact: str = "daqp") -> dict[str, Any]:
    """Batched: :data:`BATCHED`, ``size`` controllers of the figure 8 (the paper's
    formulation and weights, ``horizon``) for ``steps`` steps from seeded initial states;
    the ratio of the batched times per control step (the first step, which sets the
    controllers up, left out), and whether the batch gave every controller its own
    step's input."""
    import nmpc_vpc as nv
    from nmpc_vpc.scenarios import paper_figure8

    if steps < 2:
        raise ValueError(f"steps = {steps}: batched_claim times the steps after the first "
                         "(which sets the controllers up); give at least 2.")
    sc = paper_figure8()
    options = {**sc.controller, "formulation": "paper", "horizon": horizon}
    X0 = batch_states(sc, size, seed, PLANAR_SPREAD, first_as_given=False)
    together = nv.ControllerBatch.replicate(size, sc.model, sc.reference, **options,
                                            solver=neural)
    twins = nv.ControllerBatch.replicate(size, sc.model, sc.reference, **options,
                                         solver=neural)
    alone = nv.ControllerBatch.replicate(size, sc.model, sc.reference, **options,
                                         solver=exact)
    compiled = all(c.compiled_step for c in [*together, *alone])

    def loop(step: ManySteps) -> tuple[float, np.ndarray]:
        run = timed_loops(step, X0, steps, sc)
        return float(np.median(run["walls"][1:])), run["inputs"]

    t_batch, u_batch = loop(stepped_together(together))
    t_alone, _ = loop(stepped_one_at_a_time(alone))
    alone.reset()
    t_exact_batch, _ = loop(stepped_together(alone))
    _, u_twins = loop(stepped_one_at_a_time(twins))
    same = bool(np.array_equal(u_batch, u_twins))
    ratio = t_batch / t_exact_batch  # both batched: what batching gives goes to neither
    measured = (f"B = {size}, {together.threads} thread(s): {size / t_batch:,.0f} control "
                f"steps/s ({neural} batched) vs {size / t_exact_batch:,.0f} ({exact} "
                f"batched); {exact} one controller at a time: {size / t_alone:,.0f} "
                f"({neural} batched: {t_alone / t_batch:.1f}x that); inputs equal to each "
                f"controller alone: {'yes' if same else 'NO'}"
                + ("" if compiled else " (not all compiled steps: a C compiler is missing)"))
    return {"claim": f"{CLAIM}: many controllers (batched)", "measured": measured,
            "verdict": verdict(ratio, neural, exact), "ratio": ratio, "definition": BATCHED,
            "alternative": "benchmarks/batch_throughput.py: B = 1024, DAQP batched too"}


__all__ = [
    "BATCHED",
    "CLAIM",
    "COLD",
    "EFFICIENCY",
    "PLANAR_SPREAD",
    "TIE",
    "ManySteps",
    "batched_claim",
    "cold_claim",
    "efficiency_claim",
    "stepped_one_at_a_time",
    "stepped_together",
    "timed_loops",
    "verdict",
]
