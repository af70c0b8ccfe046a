"""The compiled structured step (nmpc_vpc.step.structured_compiled, docs/formulation.md
§12.5): one kernel call that computes what the Python structured step computes, bit for
bit, through every path (solved, failed and handed to the failure policy, reset, solver
swaps), and says why when it does not run; with each solver that has one (``"riccati"``,
and ``"vpcdnn"``'s network on the stages, §12.7).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc import codegen, jit
from nmpc_vpc.errors import ModelError
from nmpc_vpc.step.structured_compiled import NICENESS

pytestmark = pytest.mark.skipif(codegen.compiler() is None or not jit.HAVE_NUMBA,
                                reason="needs a C compiler and numba (not disabled)")

SC = nv.scenarios.paper_figure8(tuning="tuned")
#: The compiled step needs the horizon function in C ("jit").
OPTIONS = {**SC.controller, "formulation": "rti", "horizon": 12, "control_horizon": 12,
           "solver": "riccati", "qp_form": "structured", "codegen": "jit"}
SAME = ("state", "input", "qp_iterations", "sqp_iterations", "residual", "success",
        "error", "fallback", "status")
#: The solvers with a compiled structured step.
SOLVERS = ("riccati", "vpcdnn")
#: Options with which each solves no QP of the loop: one IPM iteration; gains so small
#: (and no resume) that the network crawls.
UNSOLVING = {"riccati": {"max_iter": 1, "method": "ipm"},
             "vpcdnn": {"lambda0": 1e-3, "kappa": 0.0, "resume": False}}


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def _make(**options) -> nv.NMPC:
    return nv.NMPC(SC.model, SC.reference, **{**OPTIONS, **options})


def _same_runs(a: nv.SimResult, b: nv.SimResult) -> None:
    for name in SAME:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize("solver", SOLVERS)
def test_the_compiled_step_is_the_python_step_bit_for_bit(solver):
    compiled, python = _make(solver=solver), _make(solver=solver, compiled_step=False)
    assert compiled.compiled_step and compiled.compiled_step_reason is None
    assert not python.compiled_step
    a = nv.simulate(SC, controller=compiled, duration=8.0)
    b = nv.simulate(SC, controller=python, duration=8.0)
    _same_runs(a, b)
    assert a.metrics.solve_success_rate == 1.0
    assert np.median(a.qp_iterations) == 1  # one Newton LQ per step, as in the Python step
    np.testing.assert_array_equal(compiled.last_qp.P.toarray(), python.last_qp.P.toarray())


_FIRST_USE = """
import numpy as np, nmpc_vpc as nv
from nmpc_vpc import sized
from nmpc_vpc.step import structured_compiled as sc, structured_kernel as sk
helpers, priorities = [], []
def watched(*args, **options):  # the helpers started
    helper = sized.compile_aside(*args, **options)
    if helper is not None:
        priorities.append(options.get("niceness", 0))
        helpers.append(helper)
    return helper
sc.compile_aside = watched
SC = nv.scenarios.paper_figure8(tuning="tuned")
ctrl = nv.NMPC(SC.model, SC.reference, **{**SC.controller, "formulation": "rti",
               "horizon": 6, "control_horizon": 6, "solver": "riccati",
               "qp_form": "structured", "codegen": "jit"})
u, info = ctrl.step(np.asarray(SC.x0, float), 0.0)
assert ctrl.compiled_step and info.result.success
stats = sc.step_kernel().stats
print(len(helpers), [h is not None and h.returncode for h in helpers], priorities,
      sum(stats.cache_hits.values()), sum(stats.cache_misses.values()),
      sc.compile_step_aside() is None, len(sk.network_workspace_of.signatures))
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2 if hasattr(os, "sched_getaffinity")
                    else (os.cpu_count() or 1) < 2, reason="one core: no helper process")
def test_the_step_kernel_compiles_in_a_helper_while_the_solver_compiles(tmp_path):
    """The first time on a machine (empty caches, a fresh process), the step kernel is
    compiled by a helper process while this one compiles the solver, and loaded from
    numba's cache here; then no helper is started again, in this process or the next
    (docs/formulation.md §12.6)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
           "NMPC_VPC_CACHE": str(tmp_path / "nv")}
    runs = [subprocess.run([sys.executable, "-c", _FIRST_USE], env=env, capture_output=True,
                           text=True, timeout=600) for _ in range(2)]
    for run in runs:
        assert run.returncode == 0, run.stderr[-2000:]
    first, second = (run.stdout.split() for run in runs)
    # one helper, which succeeded, at a low priority (the solver's compilation comes
    # first); the kernel a cache hit here; no helper wanted after; and the riccati
    # callback made no network workspace (TAKES_NETWORK prunes it)
    assert first == ["1", "[0]", f"[{NICENESS}]", "1", "0", "True", "0"]
    assert second == ["0", "[]", "[]", "1", "0", "True", "0"]  # its copy's stamp: compiled


@pytest.mark.parametrize("solver", SOLVERS)
def test_soft_rows_and_sqp_iterations_on_a_general_problem(solver):
    """The obstacles problem (soft nonlinear rows, their slacks in the answer's layout),
    two QPs per step (the plan relinearized along the iterate inside the kernel)."""
    sc = nv.scenarios.obstacles_scenario(horizon=15, duration=6.0)
    runs = []
    for compiled_step in (None, False):
        ctrl = nv.NMPC(sc.problem, solver=solver, qp_form="structured", codegen="jit",
                       sqp_iters=2, compiled_step=compiled_step)
        assert ctrl.compiled_step == (compiled_step is None)
        runs.append(nv.simulate(sc, controller=ctrl))
        assert ctrl.last_qp is not None
    _same_runs(*runs)
    assert (runs[0].sqp_iterations == 2).mean() > 0.5
    assert runs[0].metrics.solve_success_rate == 1.0


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_qp_it_cannot_solve_goes_to_the_failure_policy_as_in_python(solver):
    """Options that solve nothing: every step is the policy's, within the bounds."""
    opts = {"solver": solver, "solver_options": UNSOLVING[solver]}
    compiled, python = _make(**opts), _make(**opts, compiled_step=False)
    assert compiled.compiled_step
    with pytest.warns(nv.LowSuccessWarning):  # failing on purpose
        a = nv.simulate(SC, controller=compiled, duration=3.0)
    with pytest.warns(nv.LowSuccessWarning):
        b = nv.simulate(SC, controller=python, duration=3.0)
    _same_runs(a, b)
    assert not a.success.any() and (a.fallback != "").all()
    lim = compiled.input_limits
    assert (a.input >= lim["w_lb"] - 1e-12).all() and (a.input <= lim["w_ub"] + 1e-12).all()
    u, info = compiled.step(np.asarray(SC.x0, float), 0.0)
    assert info.result.status is not nv.Status.SOLVED and info.fallback is not None
    assert ((u >= lim["w_lb"]) & (u <= lim["w_ub"])).all()
    assert info.result.iterations == (1 if solver == "riccati" else 50)


def test_it_says_why_it_does_not_run_and_refuses_a_request_it_cannot_meet():
    assert "no compiled structured step" in _make(solver="clarabel").compiled_step_reason
    traced = _make(solver="vpcdnn", solver_options={"record": True})
    assert "record = True" in traced.compiled_step_reason
    assert "not compiled to C" in _make(codegen="buffer").compiled_step_reason
    timed = _make(solver_options={"time_limit": 1.0})
    assert "time_limit" in timed.compiled_step_reason
    assert _make(compiled_step=False).compiled_step_reason == "compiled_step=False"
    with pytest.raises(ModelError, match="compiled_step=True, but solver 'clarabel'"):
        _make(solver="clarabel", compiled_step=True)


@pytest.mark.parametrize("solver", SOLVERS)
def test_swapping_solvers_and_resetting_give_a_fresh_controllers_steps(solver):
    x0 = np.asarray(SC.x0, float)
    ctrl = _make(solver=solver)
    for k in range(5):
        ctrl.step(x0, 0.1 * k)
    ctrl.set_solver("clarabel")
    assert not ctrl.compiled_step
    ctrl.step(x0, 0.5)
    ctrl.set_solver(solver)
    assert ctrl.compiled_step
    ctrl.reset()  # the multipliers of the last solve are forgotten too
    fresh = _make(solver=solver)
    for k in range(6):
        ua, ia = ctrl.step(x0 + 0.01 * k, 0.1 * k)
        ub, ib = fresh.step(x0 + 0.01 * k, 0.1 * k)
        np.testing.assert_array_equal(ua, ub)
        assert ia.qp_iterations == ib.qp_iterations
        np.testing.assert_array_equal(ia.result.x, ib.result.x)


def test_a_reset_forgets_the_alms_back_off():
    """The first steps from rest hand the ALM's QPs to the IPM, which then takes the
    next ones alone (§12.2); after a reset the steps are a fresh controller's."""
    x0 = np.asarray(SC.x0, float)
    ctrl = _make()
    infos = [ctrl.step(x0, 0.1 * k)[1] for k in range(3)]
    assert [i.result.info["method"] for i in infos] == ["alm+ipm", "alm+ipm", "ipm"]
    ctrl.reset()
    fresh = _make()
    for k in range(4):
        ua, ia = ctrl.step(x0 + 0.01 * k, 0.1 * k)
        ub, ib = fresh.step(x0 + 0.01 * k, 0.1 * k)
        np.testing.assert_array_equal(ua, ub)
        assert ia.result.info == ib.result.info


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_state_beyond_the_arithmetic_goes_to_the_policy_as_in_python(solver):
    """A finite state so large that the QP's data is not (1e155 squared): no answer from
    the solver, the failure policy's input, in both steps alike."""
    runs = []
    for compiled_step in (None, False):
        ctrl = _make(solver=solver, compiled_step=compiled_step)
        ctrl.step(np.asarray(SC.x0, float), 0.0)
        u, info = ctrl.step(np.full(3, 1e155), 0.1)
        assert info.result.x is None and not info.result.success
        assert info.fallback is not None and np.isfinite(u).all()
        runs.append(u)
    np.testing.assert_array_equal(*runs)


def test_a_bad_state_is_refused_before_anything_is_written():
    ctrl = _make()
    x0 = np.asarray(SC.x0, float)
    ctrl.step(x0, 0.0)
    before = ctrl.memory.array.copy()
    with pytest.raises(ModelError, match="finite"):
        ctrl.step(np.array([np.nan, 0.0, 0.0]), 0.1)
    np.testing.assert_array_equal(ctrl.memory.array, before)


@pytest.mark.parametrize("solver", SOLVERS)
def test_what_a_compiled_step_reports(solver):
    ctrl, python = _make(solver=solver), _make(solver=solver, compiled_step=False)
    x0 = np.asarray(SC.x0, float)
    for k in range(3):
        u, info = ctrl.step(x0, 0.1 * k)
        _, ref = python.step(x0, 0.1 * k)
    r, rr = info.result, ref.result
    assert r.success and r.info["workspace"] == "compiled step"
    assert {**r.info, "workspace": None} == {**rr.info, "workspace": None}  # method, steps
    assert r.warm_started == rr.warm_started
    assert r.iterations == rr.iterations == info.qp_iterations
    np.testing.assert_array_equal(r.residuals, rr.residuals)
    for name in ("x", "y", "z", "z_box"):
        np.testing.assert_array_equal(getattr(r, name), getattr(rr, name), err_msg=name)
    assert r.objective == rr.objective
    assert info.predicted_states.shape == (13, 3) and info.predicted_inputs.shape == (12, 2)
    np.testing.assert_array_equal(info.error, ref.error)
    assert 0.0 < info.build_time and 0.0 < info.solve_time < info.total_time
    copy = pickle.loads(pickle.dumps(info))  # a plain StepInfo, its arrays copied
    np.testing.assert_array_equal(copy.predicted_states, info.predicted_states)
    np.testing.assert_array_equal(copy.u, u)



def _with_row(expr_of) -> nv.Problem:
    """The figure 8 tracking problem with a hard row ``expr_of(px, py) >= -1`` (never
    active where it is finite) and ``px >= -100``, in place of the increment bounds (two
    rows, as the other tests' QPs: the same compiled kernels)."""
    import casadi as ca

    from nmpc_vpc.problem import Constraint
    from nmpc_vpc.settings import ControllerOptions
    from nmpc_vpc.tracking import tracking_problem

    names = set(ControllerOptions.__dataclass_fields__) - {"solver", "qp_form", "codegen"}
    kw = {k: v for k, v in OPTIONS.items() if k in names}
    settings = ControllerOptions(**{**kw, "increment_bounds": None}).resolve(SC.model,
                                                                              SC.reference)
    px, py = SC.model.x[0], SC.model.x[1]
    rows = [Constraint(expr_of(ca, px, py), lower=-1.0, name="row"),
            Constraint(px, lower=-100.0, name="far")]
    problem = tracking_problem(settings, SC.reference, [], rows, name="figure8-with-a-row")
    return problem


def _run(problem: nv.Problem, compiled_step, duration: float) -> nv.SimResult:
    ctrl = nv.NMPC(problem, solver="riccati", qp_form="structured", codegen="jit",
                   compiled_step=compiled_step)
    assert ctrl.compiled_step == (compiled_step is None)
    return nv.simulate(SC, controller=ctrl, duration=duration)


def test_a_step_made_for_other_rows_is_made_again():
    """Which sides of the rows are finite is the problem's, except where a row's value is
    not finite: here at the plan the step is first made at (the origin), so its first
    step meets other rows, and the step is made again for them."""
    problem = _with_row(lambda ca, px, py: ca.sqrt(px ** 2 + py ** 2 - 1e-12))
    a, b = _run(problem, None, 4.0), _run(problem, False, 4.0)
    _same_runs(a, b)
    assert a.metrics.solve_success_rate == 1.0


def test_rows_not_finite_at_some_plans_are_met_as_the_python_step_meets_them():
    """A row whose value is not finite at some plans (the square root of a negative
    number): the step is made again for each change of the rows, and it still equals the
    Python step, whose check fails on those QPs as well (their data is not finite) and
    hands them to the failure policy."""
    problem = _with_row(lambda ca, px, py: ca.sqrt(py - 0.3))
    ctrl = nv.NMPC(problem, solver="riccati", qp_form="structured", codegen="jit")
    with pytest.warns(nv.LowSuccessWarning):
        a = nv.simulate(SC, controller=ctrl, duration=6.0)
    with pytest.warns(nv.LowSuccessWarning):
        b = _run(problem, False, 6.0)
    _same_runs(a, b)
    assert ctrl.structured_step.compiled.rebinds >= 2
    assert np.isfinite(a.input).all() and a.metrics.max_violation <= 1e-6  # solved: tol
    lim, fell = ctrl.input_limits, a.fallback != ""
    assert fell.any()  # the policy's inputs: within the bounds exactly
    assert ((a.input[fell] >= lim["w_lb"]) & (a.input[fell] <= lim["w_ub"])).all()


def test_stage_parameters_set_between_steps_reach_the_kernel():
    """Given stage parameters (the obstacles' centres as values) are read by the kernel
    where the Python step reads them: set between steps, both steps see the same."""
    from nmpc_vpc.problems import robot_among_obstacles

    sc = nv.scenarios.obstacles_scenario(horizon=10)
    problem = robot_among_obstacles(10, compiled=False)
    pair = [nv.NMPC(problem, solver="riccati", qp_form="structured", codegen="jit",
                    compiled_step=c) for c in (None, False, None)]
    pair, unchanged = pair[:2], pair[2]  # (the third is never set: the QP must differ)
    assert pair[0].compiled_step and not pair[1].compiled_step
    params = pair[0].parameters
    centres = params.values[0, params.columns("obstacles")].copy()  # two: (x, y) each
    x = np.asarray(sc.x0, float)
    for k in range(12):
        if k == 6:
            for ctrl in pair:
                ctrl.set_parameters(centres + np.array([0.05, -0.05, 0.1, 0.0]),
                                    name="obstacles")
        (ua, ia), (ub, ib) = (ctrl.step(x, 0.1 * k) for ctrl in pair)
        unchanged.step(x, 0.1 * k)
        np.testing.assert_array_equal(ua, ub)
        np.testing.assert_array_equal(ia.predicted_states, ib.predicted_states)
        assert ia.result.info["workspace"] == "compiled step"
        moved = not np.array_equal(pair[0].last_qp.h, unchanged.last_qp.h)
        assert moved == (k >= 6)
        x = x + 0.1 * np.array([ua[0] * np.cos(x[2]), ua[0] * np.sin(x[2]), ua[1]])
