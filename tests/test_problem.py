"""The general problem (docs/formulation.md §11): statement, checks, solving, parameters."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc import problems
from nmpc_vpc.errors import ModelError
from nmpc_vpc.testing import hostile_backend, registered_solver


def double_integrator(discrete: bool = False) -> nv.Model:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    if discrete:  # the exact map over 0.1 s
        ode = ca.vertcat(x[0] + 0.1 * x[1] + 0.005 * u[0], x[1] + 0.1 * u[0])
        return nv.Model("dint_d", x, u, ode, input_lb=[-1], input_ub=[1], discrete=True,
                        dt=0.1, state_names=("p", "v"))
    return nv.Model("dint", x, u, ca.vertcat(x[1], u[0]), input_lb=[-1], input_ub=[1],
                    state_names=("p", "v"))


def setpoint_problem(model=None, horizon=10, **kw) -> nv.Problem:
    m = model or double_integrator()
    args = dict(dt=0.1, weights=[10.0, 1.0, 0.1], reference=[1.0, 0.0, 0.0],
                terminal_outputs=m.x, terminal_weights=[10.0, 1.0],
                terminal_reference=[1.0, 0.0])
    args.update(kw)
    return nv.Problem(m, horizon, **args)


def closed_loop(ctrl, x0, steps, dt=0.1, plant=None):
    F = plant or ctrl.model.discretize(dt, "rk4", steps=10)
    x, xs, us, infos = np.asarray(x0, float), [], [], []
    for k in range(steps):
        u, info = ctrl.step(x, k * dt)
        xs.append(x)
        us.append(u.copy())
        infos.append(info)
        x = np.asarray(F(x, u)).ravel()
    return np.array([*xs, x]), np.array(us), infos


# ------------------------------------------------------------------ the statement, checked
@pytest.mark.parametrize(("change", "fragment"), [
    ({"horizon": 0}, "Problem.horizon = 0"),
    ({"control_horizon": 11}, "control_horizon = 11"),
    ({"dt": None}, "needs the sampling period"),
    ({"outputs": ca.SX.sym("z")}, "Problem.outputs depends on ['z']"),
    ({"weights": np.eye(2)}, "Problem.weights has shape (2, 2)"),
    ({"reference": np.zeros((4, 3))}, "Problem.reference has shape (4, 3)"),
    ({"reference": ca.SX.sym("t") * ca.DM.ones(3)}, "give Problem.time"),
    ({"constraints": ["x <= 1"]}, "Problem.constraints[0] must be a nmpc_vpc.Constraint"),
    ({"terminal_weights": [1.0, 1.0], "terminal_outputs": None},
     "terminal_weights / terminal_reference need Problem.terminal_outputs"),
    ({"discretization": "midpoint"}, "use one of rk4, euler"),
    ({"weights": [1.0, 1.0, 0.0]}, "not strictly convex in the inputs"),
    ({"angle_outputs": (3,)}, "angle_outputs (3,) must be indices in [0, 3)"),
    ({"output_names": ("a",)}, "output_names has 1 names"),
    ({"parameter_values": [1.0]}, "the problem has no parameters"),
])
def test_a_bad_statement_is_a_clear_error(change, fragment):
    with pytest.raises(ModelError) as exc:
        setpoint_problem(**change)
    assert fragment in str(exc.value)


def test_constraint_checks_name_the_constraint():
    m = double_integrator()
    with pytest.raises(ModelError, match=r"constraints\[0\] \(speed\) depends on u"):
        setpoint_problem(m, constraints=[nv.Constraint(m.u, upper=1.0, stages="all",
                                                       name="speed")])
    with pytest.raises(ModelError, match=r"constraints\[0\] \(h\): penalty"):
        setpoint_problem(m, constraints=[nv.Constraint(m.x[0], upper=1.0, soft=True,
                                                       penalty=(-1.0, 0.0))])
    with pytest.raises(ModelError, match=r"constraints\[0\] \(h\): stages = 'first'"):
        setpoint_problem(m, constraints=[nv.Constraint(m.x[0], upper=1.0, stages="first")])
    other = double_integrator()  # a symbol of the same name is not the model's
    with pytest.raises(ModelError, match=r"depends on \['x_0'\], which it may not"):
        setpoint_problem(m, constraints=[nv.Constraint(other.x[0], upper=1.0)])


def test_parameter_groups_are_checked():
    m = double_integrator()
    a = ca.SX.sym("a")
    with pytest.raises(ModelError, match="a symbol appears twice"):
        setpoint_problem(parameters=[nv.Parameters(a, name="g1"), nv.Parameters(a, name="g2")])
    with pytest.raises(ModelError, match="not 'y_ref'"):
        setpoint_problem(parameters=[nv.Parameters(a, name="y_ref")])
    with pytest.raises(ModelError, match="values or a function, not both"):
        setpoint_problem(parameters=[nv.Parameters(a, values=[1.0], function=lambda t: 1.0)])
    with pytest.raises(ModelError, match=r"depends on \['a'\]"):  # undeclared parameter
        setpoint_problem(m, outputs=ca.vertcat(m.x - a, m.u))
    mp = nv.Model("dint_mass", m.x, m.u, ca.vertcat(m.x[1], m.u[0] / (mass := ca.SX.sym(
        "mass"))), p=mass, p_default=[2.0])
    with pytest.raises(ModelError, match="lacks the model's parameter mass"):
        setpoint_problem(mp, parameters=a)


def test_problem_options_are_refused_by_the_controller_with_the_field_to_set():
    pb = setpoint_problem()
    with pytest.raises(ModelError, match=r"'Q' is part of the problem; set Problem.weights"):
        nv.NMPC(pb, Q=3.0)
    with pytest.raises(ModelError, match="formulations are NMPC\\(model, reference"):
        nv.NMPC(pb, formulation="ltv")
    with pytest.raises(ModelError, match="states its own reference"):
        nv.NMPC(pb, nv.references.circle())


# ------------------------------------------------------------------ solving it
def test_a_double_integrator_reaches_its_setpoint_without_a_pose():
    """The issue's first complaint: a double integrator was refused (no pose)."""
    ctrl = nv.NMPC(setpoint_problem())
    xs, us, infos = closed_loop(ctrl, [0.0, 0.0], 60)
    assert all(i.result.success for i in infos)
    assert abs(xs[-1, 0] - 1.0) < 1e-3 and abs(xs[-1, 1]) < 1e-3
    assert np.all(np.abs(us) <= 1.0 + 1e-9)
    # The report: y - y_ref at stage 0, with the input applied before the step.
    np.testing.assert_allclose(infos[-1].error, [xs[-2, 0] - 1.0, xs[-2, 1], us[-2, 0]],
                               atol=1e-12)


def test_a_discrete_model_is_its_own_map():
    m = double_integrator(discrete=True)
    ctrl = nv.NMPC(setpoint_problem(m, dt=None))
    assert ctrl.dt == 0.1
    xs, _, _ = closed_loop(ctrl, [0.0, 0.0], 60, plant=m.f)
    assert abs(xs[-1, 0] - 1.0) < 1e-3
    with pytest.raises(ModelError, match="differs from the discrete model's dt"):
        setpoint_problem(m, dt=0.2)


def test_sqp_iterations_converge_to_the_nonlinear_solution():
    """§3.3 on a Problem: full Gauss-Newton steps; their fixed point has no defects
    (near upright; from far away full steps without globalization may cycle)."""
    pb = problems.cartpole_swingup(horizon=10)
    x = np.array([0.0, 0.3, 0.0, 0.0])
    one = nv.NMPC(pb, sqp_iters=1)
    many = nv.NMPC(pb, sqp_iters=15)
    _, i1 = one.step(x, 0.0)
    _, i15 = many.step(x, 0.0)
    assert i15.sqp_iterations == 15 and i15.result.success
    F = pb.model.discretize(0.05)

    def defect(info):
        X, U = info.predicted_states, info.predicted_inputs
        return max(np.abs(np.asarray(F(X[k], U[k])).ravel() - X[k + 1]).max()
                   for k in range(10))

    assert defect(i15) < 1e-6 < defect(i1)


def test_inputs_are_held_after_the_control_horizon():
    ctrl = nv.NMPC(setpoint_problem(control_horizon=3))
    _, info = ctrl.step(np.zeros(2), 0.0)
    plan = info.predicted_inputs
    np.testing.assert_allclose(plan[3:], np.repeat(plan[2:3], 7, axis=0), atol=1e-12)


@pytest.mark.parametrize("soft", [False, True])
def test_state_bounds_hold_in_the_closed_loop(soft):
    pb = setpoint_problem(state_bounds=nv.Bounds([-np.inf, -0.3], [0.6, 0.3]),
                          soft_state_bounds=soft, soft_penalty=(1e4, 1e3))
    ctrl = nv.NMPC(pb)
    xs, _, infos = closed_loop(ctrl, [0.0, 0.0], 60)
    assert all(i.result.success for i in infos)
    assert xs[:, 0].max() <= 0.6 + 2e-3 and np.abs(xs[:, 1]).max() <= 0.3 + 2e-3


def test_a_soft_constraint_with_an_exact_penalty_gives_the_hard_solution():
    """§11.3: where the hard problem is feasible and the linear weight exceeds the
    multiplier, the slack stays zero and the QP's answer is the hard one."""
    m = double_integrator()
    hard = nv.Constraint(m.x[1], upper=0.2, name="v")
    soft = nv.Constraint(m.x[1], upper=0.2, soft=True, penalty=(1.0, 1e3), name="v")
    x0 = np.array([0.0, 0.1])
    a = nv.NMPC(setpoint_problem(m, constraints=[hard]))
    b = nv.NMPC(setpoint_problem(m, constraints=[soft]))
    ua, ia = a.step(x0, 0.0)
    ub, ib = b.step(x0, 0.0)
    assert b.condensed.n_slack == 1 and abs(ib.result.x[-1]) < 1e-8
    np.testing.assert_allclose(ub, ua, atol=1e-7)
    np.testing.assert_allclose(ib.predicted_states, ia.predicted_states, atol=1e-7)
    # With a weak penalty the constraint gives way: the slack is used.
    weak = nv.NMPC(setpoint_problem(m, constraints=[nv.Constraint(
        m.x[1], upper=0.2, soft=True, penalty=(1e-3, 0.0))]))
    _, iw = weak.step(x0, 0.0)
    assert iw.result.x[-1] > 1e-3


def test_a_constraint_may_have_any_name():
    """Names are for reports; CasADi's function names are not made of them."""
    m = double_integrator()
    pb = setpoint_problem(m, constraints=[nv.Constraint(m.x[0], upper=0.8, soft=True,
                                                        name="p <= 0.8 (soft)")])
    res = nv.simulate(controller=nv.NMPC(pb), x0=[0.0, 0.0], duration=1.0)
    assert "p <= 0.8 (soft)" in res.metrics.min_margins


def test_terminal_constraints_act_on_the_last_stage_only():
    m = double_integrator()
    pb = setpoint_problem(m, constraints=[nv.Constraint(m.x[0], upper=0.5,
                                                        stages="terminal")])
    ctrl = nv.NMPC(pb)
    _, info = ctrl.step(np.zeros(2), 0.0)
    assert info.predicted_states[-1, 0] <= 0.5 + 1e-7
    assert ctrl.condensed.n_rows == 1


def test_the_compiled_step_and_the_python_step_agree_on_a_general_problem():
    pb = problems.cartpole_swingup(horizon=10)
    a = nv.NMPC(pb, codegen="jit")
    b = nv.NMPC(pb, codegen="jit", compiled_step=False)
    if not a.compiled_step:
        pytest.skip(a.compiled_step_reason)
    F = pb.model.discretize(0.05, "rk4", steps=5)
    x = np.array([0.0, np.pi, 0.0, 0.0])
    for k in range(25):
        ua, ia = a.step(x, 0.05 * k)
        ub, ib = b.step(x, 0.05 * k)
        np.testing.assert_allclose(ua, ub, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(ia.predicted_states, ib.predicted_states, atol=1e-8)
        assert ia.result.status == ib.result.status
        x = np.asarray(F(x, ua)).ravel()


# ------------------------------------------------------------------ parameters
def test_parameters_from_values_set_before_a_step():
    m = double_integrator()
    target = ca.SX.sym("target")
    pb = setpoint_problem(m, outputs=ca.vertcat(m.x[0] - target, m.x[1], m.u), reference=None,
                          terminal_outputs=ca.vertcat(m.x[0] - target, m.x[1]),
                          terminal_reference=None, parameters=target,
                          parameter_values=[0.5])
    ctrl = nv.NMPC(pb)
    xs, _, _ = closed_loop(ctrl, [0.0, 0.0], 50)
    assert abs(xs[-1, 0] - 0.5) < 1e-3
    ctrl.set_parameters([-0.5])
    np.testing.assert_array_equal(ctrl.parameters.values[:, 0], -0.5)
    x = xs[-1]
    for k in range(60):
        u, _ = ctrl.step(x, 5.0 + 0.1 * k)
        x = np.asarray(m.discretize(0.1)(x, u)).ravel()
    assert abs(x[0] + 0.5) < 1e-3
    per_stage = np.linspace(0, 1, 11)[:, None]
    ctrl.set_parameters(per_stage, name="p")
    ctrl.step(x, 11.0)
    np.testing.assert_allclose(ctrl.last_parameters[:, 0], per_stage[:, 0])


def test_set_reference_moves_a_setpoint():
    ctrl = nv.NMPC(setpoint_problem())
    ctrl.set_reference([0.3, 0.0, 0.0], terminal=[0.3, 0.0])
    xs, _, _ = closed_loop(ctrl, [0.0, 0.0], 60)
    assert abs(xs[-1, 0] - 0.3) < 1e-3


def test_bad_parameter_values_name_the_block_and_the_entry():
    ctrl = nv.NMPC(setpoint_problem())
    with pytest.raises(ModelError, match=r"y_ref has shape \(2,\); give \(3,\) or \(11, 3\)"):
        ctrl.set_reference([1.0, 0.0])
    bad = np.zeros((11, 3))
    bad[4, 1] = np.nan
    with pytest.raises(ModelError, match=r"y_ref\[4, 1\] is nan"):
        ctrl.set_reference(bad)
    with pytest.raises(ModelError, match="no stage parameters named 'q'"):
        ctrl.set_parameters([1.0], name="q")


def test_a_python_callable_is_evaluated_at_each_stage_time():
    calls = []

    def ref(t):
        calls.append(t)
        return [math.sin(t), 0.0, 0.0]

    ctrl = nv.NMPC(setpoint_problem(reference=ref))
    assert ctrl.parameters.dynamic and ctrl.parameters.source("y_ref") == "callable"
    ctrl.step(np.zeros(2), 0.7)
    used = ctrl.parameters.block(ctrl.last_parameters, "y_ref")
    np.testing.assert_allclose(used[:, 0], np.sin(0.7 + 0.1 * np.arange(11)), atol=1e-12)
    with pytest.raises(ModelError, match="given by a callable"):
        ctrl.set_reference([0.0, 0.0, 0.0])


def test_a_casadi_expression_of_time_is_compiled_in():
    t = ca.SX.sym("t")
    ctrl = nv.NMPC(setpoint_problem(reference=ca.vertcat(ca.cos(t), 0, 0), time=t))
    assert not ctrl.parameters.dynamic and ctrl.parameters.source("y_ref") == "compiled"
    ctrl.step(np.zeros(2), 1.3)
    used = ctrl.parameters.block(ctrl.last_parameters, "y_ref")
    np.testing.assert_allclose(used[:, 0], np.cos(1.3 + 0.1 * np.arange(11)), atol=1e-12)
    np.testing.assert_allclose(ctrl.parameters.at(1.3), ctrl.last_parameters, atol=1e-12)
    with pytest.raises(ModelError, match="given by a CasADi expression of time"):
        ctrl.set_reference([0.0, 0.0, 0.0])


def test_a_model_parameter_changes_the_prediction():
    m0 = double_integrator()
    mass = ca.SX.sym("mass")
    m = nv.Model("dint_mass", m0.x, m0.u, ca.vertcat(m0.x[1], m0.u[0] / mass), p=mass,
                 p_default=[1.0], input_lb=[-1], input_ub=[1])
    ctrl = nv.NMPC(setpoint_problem(m))
    _, light = ctrl.step(np.zeros(2), 0.0)
    ctrl.reset()
    ctrl.set_parameters([4.0])
    _, heavy = ctrl.step(np.zeros(2), 0.0)
    assert heavy.predicted_states[1, 1] == pytest.approx(light.predicted_states[1, 1] / 4,
                                                         rel=1e-9)


# ------------------------------------------------------------------ failures and guesses
def test_a_failing_solver_falls_back_within_every_bound_on_a_general_problem():
    pb = setpoint_problem(input_reference=ca.DM([0.25]), increment_bounds=0.3)
    with registered_solver(hostile_backend("wrong_x")) as info:
        ctrl = nv.NMPC(pb, solver=info.name)
        u_prev = np.zeros(1)
        for k in range(5):
            u, step = ctrl.step(np.zeros(2), 0.1 * k)
            assert step.fallback == "reference_input"
            assert -1.0 <= u[0] <= 1.0 and abs(u[0] - u_prev[0]) <= 0.3 + 1e-12
            u_prev = u.copy()
        assert u[0] == pytest.approx(0.25)  # the problem's reference input, reached


def test_a_bad_initial_guess_is_a_clear_error():
    pb = setpoint_problem(initial_guess=lambda x, p, u: (np.zeros((3, 2)), np.zeros((10, 1))))
    with pytest.raises(ModelError, match=r"initial_guess returned a plan of shapes"):
        nv.NMPC(pb).step(np.zeros(2), 0.0)


# ------------------------------------------------------------------ the built-in problems
def test_the_cartpole_swings_up_and_stays_up():
    res = nv.simulate("cartpole", solver="daqp")
    m = res.metrics
    assert m.solve_success_rate == 1.0 and m.max_violation < 1e-6
    assert m.time_to_band is not None and m.time_to_band < 2.0
    assert m.band_settling_time is not None and m.band_settling_time < 2.0
    assert set(m.output_rmse) == {"p", "theta", "v", "omega", "F"}


def test_the_robot_clears_both_obstacles_and_comes_back():
    """§11.6: it leaves the path at each obstacle, keeps its distance, returns."""
    res = nv.simulate("obstacles", solver="daqp")
    obstacles = nv.scenarios.get_scenario("obstacles").obstacles
    for o in obstacles:
        centre = o.at(res.time)
        clearance = np.hypot(*(res.state[:, :2] - centre).T) - o.radius
        assert clearance.min() > -0.005, o
    pos = np.hypot(res.error[:, 0], res.error[:, 1])
    assert pos.max() > 0.2  # it did leave the path
    assert pos[-1] < 0.01 and res.metrics.solve_success_rate == 1.0
    assert res.metrics.max_violation < 1e-6
    assert {"obstacle0", "obstacle1"} <= set(res.metrics.min_margins)


def test_obstacle_centres_as_values_set_between_steps():
    """The obstacles as a parameter group of values, moved by the loop."""
    obstacle = problems.Obstacle((0.8, 0.0))
    time = ca.SX.sym("t")
    ref = nv.references.curve(0.1 * time, 0 * time, time)  # along the x axis
    pb = problems.robot_among_obstacles(10, [obstacle], ref, compiled=False)
    ctrl = nv.NMPC(pb)
    assert ctrl.parameters.source("obstacles") == "values"
    ends = {}
    for centre in ((5.0, 5.0), (0.3, 0.0)):  # out of the way; on the path ahead
        ctrl.reset()
        ctrl.set_parameters(centre, name="obstacles")
        x = np.zeros(3)
        for k in range(15):
            u, _ = ctrl.step(x, 0.1 * k)
            x = pb.model.exact_step(x, u, 0.1)
        ends[centre] = x
    assert ends[(5.0, 5.0)][0] == pytest.approx(0.15, abs=1e-3)  # on the reference
    assert np.hypot(*(ends[(0.3, 0.0)][:2] - [0.3, 0.0])) >= 0.25 - 1e-6  # held off


def test_the_quadrotor_keeps_its_tilt_within_the_state_bounds():
    pb = problems.quadrotor_circle(horizon=4, dt=0.1)
    ctrl = nv.NMPC(pb, codegen="buffer")
    xs, us, infos = closed_loop(ctrl, np.zeros(12), 30)
    assert sum(i.result.success for i in infos) >= 28
    assert np.abs(xs[:, 3:5]).max() <= 0.35 + 0.02
    assert np.all(us >= -1e-9) and np.all(us <= 6.0 + 1e-9)


def test_a_soft_state_bound_overshoot_is_reported_apart_from_violations():
    """The issue: a soft state bound overshot by 3.7 cm reported max_violation 2.9e-14."""
    res = nv.simulate("paper-circle", formulation="ltv", duration=3.0,
                      state_bounds=0.05, soft_state_bounds=True)
    m = res.metrics
    assert m.soft_overshoot > 0.1  # starts 0.2 m off: the slack is used
    assert m.max_violation < 1e-6 and m.min_margins["state bounds"] < -0.1
