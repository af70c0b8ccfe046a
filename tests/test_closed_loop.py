"""Closed loop: the paper's scenarios with every solver and formulation, and failures."""

from __future__ import annotations

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc.solvers import RawSolution
from nmpc_vpc.testing import registered_solver

EXACT = ["daqp", "osqp", "clarabel", "proxsuite"]
CIRCLE_SOLVERS = EXACT + [s for s in ("vpcdnn",) if s in nv.available_solvers()]


@pytest.fixture(scope="module")
def circle_runs():
    sc = nv.scenarios.paper_circle()
    return {s: nv.simulate(sc, solver=s, formulation="ltv", solver_options={"tol": 1e-9}
                           if s in EXACT else None) for s in CIRCLE_SOLVERS}


def test_quick_start_as_written():
    sc = nv.scenarios.paper_circle()     # also paper_figure8(), sinusoid_bicycle()
    res = nv.simulate(sc, solver="daqp", formulation="ltv")   # any registered solver / formulation
    m = res.metrics
    for key in ("rmse_position", "rmse_heading", "time_to_tube", "settling_time",
                "max_violation", "solve_success_rate", "fallbacks", "step_time_median",
                "step_time_p95"):
        assert np.isfinite(getattr(m, key))
    assert isinstance(res.time, np.ndarray) and res.state.shape == (res.time.size, 3)
    assert res.input.shape == (res.time.size - 1, 2) and res.reference.shape[0] == res.time.size


@pytest.mark.parametrize("solver", CIRCLE_SOLVERS)
def test_circle_reaches_the_1cm_tube(circle_runs, solver):
    m = circle_runs[solver].metrics
    assert m.solve_success_rate == 1.0 and m.fallbacks == 0
    assert m.time_to_tube < 2.5  # §9.2: exact solvers reach 1 cm at about 1.8 s
    assert np.isfinite(m.settling_time)
    assert m.max_violation <= 1e-6


def test_trajectories_agree_across_exact_solvers(circle_runs):
    ref = circle_runs["daqp"]
    for s in EXACT[1:]:
        np.testing.assert_allclose(circle_runs[s].state, ref.state, atol=1e-5)
        np.testing.assert_allclose(circle_runs[s].input, ref.input, atol=1e-5)


@pytest.mark.parametrize("scenario", ["paper-circle", "paper-figure8"])
@pytest.mark.parametrize("formulation", ["paper", "ltv", "rti"])
def test_every_formulation_runs_on_both_presets(scenario, formulation):
    res = nv.simulate(scenario, solver="daqp", formulation=formulation)
    m = res.metrics
    assert m.solve_success_rate == 1.0 and m.fallbacks == 0
    assert m.max_violation <= 1e-6
    assert np.isfinite(res.state).all()
    if scenario == "paper-circle":
        assert m.time_to_tube < 2.5
    else:
        # The paper's weights leave the lateral offset of §9.3 (0.16-0.2 m) at N = 3.
        assert 0.15 < m.rmse_position_after < 0.22


@pytest.mark.parametrize("formulation", ["paper", "ltv", "rti"])
def test_tuned_figure8_reaches_the_tube_within_10s(formulation):
    m = nv.simulate(nv.scenarios.paper_figure8(tuning="tuned"), solver="daqp",
                    formulation=formulation).metrics
    assert m.settling_time < 10.0 and m.max_violation <= 1e-6


def test_riccati_terminal_cost_closes_the_figure8_gap():
    sc = nv.scenarios.paper_figure8()
    m = nv.simulate(sc, solver="daqp", formulation="ltv", terminal_cost="riccati").metrics
    assert m.settling_time < 40.0  # never without it (previous test)


def test_circle_started_behind_ends_a_few_cm_off():
    m = nv.simulate("paper-circle-behind", solver="daqp", formulation="ltv").metrics
    assert 0.02 < m.final_position_error < 0.04  # §9.2: about 2.8 cm after 31 s


def test_bicycle_tracks_a_sinusoid():
    res = nv.simulate(nv.scenarios.sinusoid_bicycle(), solver="daqp")
    m = res.metrics
    assert m.solve_success_rate == 1.0 and m.time_to_tube < 5.0
    assert m.max_position_error_after < 0.02 and m.max_violation <= 1e-6
    assert res.input[:, 1].max() <= 0.5 + 1e-9  # steering limit


def test_sqp_iterations_converge_towards_the_nmpc_solution():
    sc = nv.scenarios.paper_figure8(tuning="tuned")
    one = nv.simulate(sc, solver="daqp", formulation="rti", duration=5.0)
    three = nv.simulate(sc, solver="daqp", formulation="rti", sqp_iters=3, duration=5.0)
    assert (three.sqp_iterations == 3).all()
    assert three.metrics.solve_success_rate == 1.0
    # RTI is already close to converged NMPC on this smooth problem.
    assert np.abs(three.state - one.state).max() < 5e-3


class _Flaky(nv.Backend):
    """Fails every third solve with NaNs and crashes every seventh."""

    info = nv.SolverInfo("flaky", "test double", None, None, warm_start=False, duals=True,
                         detects_infeasibility=False, stateful_update=False, sparse=False,
                         dense=True)
    calls = 0

    def setup(self, qp):
        self.qp = qp

    def solve(self, warm):
        type(self).calls += 1
        if type(self).calls % 7 == 0:
            raise RuntimeError("boom")
        if type(self).calls % 3 == 0:
            n = self.qp.n
            return RawSolution(np.full(n, np.nan), None, None, None, nv.Status.SOLVED, "lie")
        r = nv.solve(self.qp, "daqp")
        return RawSolution(r.x, r.y, r.z, r.z_box, nv.Status.SOLVED, "ok", r.iterations)


@pytest.mark.filterwarnings("ignore::nmpc_vpc.LowSuccessWarning")  # failing on purpose
@pytest.mark.parametrize("formulation", ["ltv", "rti", "paper"])
def test_failing_solver_triggers_the_fallback_and_no_nan_reaches_the_plant(formulation):
    with registered_solver(_Flaky, replace=True):
        res = nv.simulate(nv.scenarios.paper_circle(), solver="flaky", formulation=formulation,
                          duration=10.0)
    m = res.metrics
    assert m.fallbacks > 0 and m.solve_success_rate < 1.0
    assert set(res.fallback) <= {"", "shifted_plan", "reference_input"}
    assert "shifted_plan" in set(res.fallback)
    assert np.isfinite(res.input).all() and np.isfinite(res.state).all()
    assert np.all(np.abs(res.input) <= nv.models.differential_drive().input_ub + 1e-12)
    assert m.rmse_position_after < 0.05  # 40% of the QPs fail, yet it keeps tracking


class _Never(nv.Backend):
    """Never returns an answer."""

    info = nv.SolverInfo("never", "test double", None, None, False, True, False, False,
                         False, True)

    def setup(self, qp):
        pass

    def solve(self, warm):
        return RawSolution(None, None, None, None, nv.Status.NUMERICAL_ERROR, "nope")


@pytest.mark.filterwarnings("ignore::nmpc_vpc.LowSuccessWarning")  # failing on purpose
def test_reference_input_fallback_when_no_plan():
    with registered_solver(_Never, replace=True):
        res = nv.simulate(nv.scenarios.paper_circle(), solver="never", formulation="ltv",
                          duration=2.0)
    assert set(res.fallback) == {"reference_input"}
    # Saturated: the robot starts at rest and may change v by 0.05 per step only.
    steps = np.abs(np.diff(np.vstack([[0, 0], res.input]), axis=0))
    assert np.all(steps <= np.array([0.05, 0.2]) + 1e-12)
    np.testing.assert_allclose(res.input[-1], [0.2, 0.2])  # reached u_r = (v_r, omega_r)


def test_swapping_the_solver_is_one_call():
    sc = nv.scenarios.paper_circle()
    ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", solver="daqp", **sc.controller)
    u1, _ = ctrl.step(sc.x0, 0.0)
    ctrl.reset()
    ctrl.set_solver("clarabel", tol=1e-9)
    u2, i2 = ctrl.step(sc.x0, 0.0)
    assert i2.result.solver == "clarabel"
    np.testing.assert_allclose(u1, u2, atol=1e-6)
    res = nv.simulate(sc, controller=ctrl, duration=1.0)
    assert res.meta["solver"] == "clarabel"


def test_step_info_and_export(tmp_path):
    sc = nv.scenarios.paper_figure8()
    ctrl = nv.NMPC(sc.model, sc.reference, formulation="rti", **sc.controller)
    u, info = ctrl.step(sc.x0, 0.0)
    assert info.predicted_states.shape == (4, 3) and info.predicted_inputs.shape == (3, 2)
    assert min(info.build_time, info.solve_time, info.glue_time) >= 0
    assert info.total_time >= info.build_time + info.solve_time
    np.testing.assert_allclose(info.predicted_inputs[0], u)
    np.testing.assert_allclose(info.predicted_states[0], sc.x0)
    qp = ctrl.last_qp
    assert qp is not ctrl.last_qp  # a copy, safe to keep
    path = qp.save(tmp_path / "last")
    again = nv.QP.load(path)
    assert nv.solve(again, "daqp").success


def test_simresult_save_load_and_plots(tmp_path):
    res = nv.simulate(nv.scenarios.paper_circle(), solver="daqp", formulation="ltv",
                      duration=5.0, record_qps=True)
    path = res.save(tmp_path / "run")
    back = nv.SimResult.load(path)
    np.testing.assert_array_equal(back.state, res.state)
    assert back.meta["solver"] == "daqp" and back.metrics == res.metrics
    assert len(res.qps) == res.input.shape[0]
    files = res.plot(tmp_path / "figs")
    assert len(files) == 6 and all(p.stat().st_size > 5000 for p in files.values())


def test_noise_and_disturbance_are_seeded():
    sc = nv.scenarios.paper_circle()
    a = nv.simulate(sc, formulation="ltv", duration=3.0, input_noise=0.01, disturbance=1e-3,
                    seed=4)
    b = nv.simulate(sc, formulation="ltv", duration=3.0, input_noise=0.01, disturbance=1e-3,
                    seed=4)
    c = nv.simulate(sc, formulation="ltv", duration=3.0)
    np.testing.assert_array_equal(a.state, b.state)
    assert np.abs(a.state - c.state).max() > 1e-4


@pytest.mark.parametrize(("kwargs", "fragment"), [
    ({"formulation": "mpc"}, "formulation"), ({"horizon": 0}, "horizon"),
    ({"horizon": 3, "control_horizon": 4}, "control_horizon"), ({"R": 0.0}, "R must be"),
    ({"increment_bounds": -1.0}, "magnitude"), ({"terminal_cost": "lqr"}, "terminal_cost"),
    ({"sqp_iters": 2, "formulation": "ltv"}, "sqp_iters"),
])
def test_bad_controller_settings(kwargs, fragment):
    sc = nv.scenarios.paper_circle()
    with pytest.raises(nv.ModelError, match=fragment):
        nv.NMPC(sc.model, sc.reference, **kwargs)


def test_paper_formulation_is_the_robots_only():
    sc = nv.scenarios.sinusoid_bicycle()
    with pytest.raises(nv.ModelError, match="paper"):
        nv.NMPC(sc.model, sc.reference, formulation="paper")


def test_wheel_speed_limits_hold():
    sc = nv.scenarios.paper_circle()
    model = nv.models.differential_drive(track=0.3, wheel_speed_max=0.2)
    res = nv.simulate(sc.replace(model=model), formulation="rti", duration=10.0)
    C, d = model.input_rows
    assert np.max(res.input @ C.T - d) <= 1e-6
    assert res.metrics.max_violation <= 1e-6


@pytest.mark.filterwarnings("ignore::nmpc_vpc.LowSuccessWarning")  # failing on purpose
def test_paper_fallbacks_respect_the_error_input_limits():
    with registered_solver(_Never, replace=True):
        res = nv.simulate(nv.scenarios.paper_figure8(), solver="never", formulation="paper",
                          duration=5.0)
    assert res.metrics.fallbacks == res.input.shape[0]
    assert res.metrics.max_violation <= 1e-12  # u_e and Du_e bounds of §3.2 hold
