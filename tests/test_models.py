"""Models, references and the condensed QPs: the math, checked independently."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import nmpc_vpc as nv
from nmpc_vpc.condensing import Condensed
from nmpc_vpc.formulations.error import ErrorFormulation
from nmpc_vpc.models import (
    Model,
    differential_drive,
    discretize_linear,
    kinematic_bicycle,
    pose_error_linearization,
    tracking_error,
    unicycle_error_dynamics,
    unicycle_error_linearization,
    wrap_angle,
)
from nmpc_vpc.references import circle, curve, figure8, sinusoid, waypoints
from nmpc_vpc.testing import paper_qp
from nmpc_vpc.tracking import TrackingSettings, sda_riccati


# --------------------------------------------------------------------------- models
@pytest.mark.parametrize("theta_r", [0.0, 0.8, -2.5])
def test_casadi_linearization_is_eq7(theta_r):
    lin = pose_error_linearization(differential_drive())
    A, B = (np.array(M) for M in lin([0.3, -1.0, theta_r], 0.25, -0.4))
    A7, B7 = unicycle_error_linearization(0.25, -0.4)
    np.testing.assert_allclose(A, np.array(ca.DM(A7)), atol=1e-14)
    np.testing.assert_allclose(B, -np.array(B7), atol=1e-14)  # physical input: u_e ~ -(u-u_r)


def test_error_dynamics_match_finite_differences_of_eq3():
    m = differential_drive()
    f = unicycle_error_dynamics()
    ref = circle()
    rng = np.random.default_rng(0)
    for _ in range(5):
        t = rng.uniform(0, 20)
        X = ref.pose(t) + rng.normal(0, 0.2, 3)
        u = rng.uniform(-0.4, 0.4, 2)
        r = ref.sample([t])[0]
        e = tracking_error(X, r[:3])
        ue = np.array([r[3] * np.cos(e[2]) - u[0], r[4] - u[1]])  # eq. (5)
        h = 1e-6
        e_next = tracking_error(m.exact_step(X, u, h), ref.pose(t + h))
        fd = (e_next - e) / h
        np.testing.assert_allclose(np.array(f(e, ue, r[3], r[4])).ravel(), fd, atol=1e-4)


def test_rk4_and_euler_orders():
    m = differential_drive()
    x, u = np.array([0.1, 0.2, 0.3]), np.array([0.4, 0.9])
    exact = m.exact_step(x, u, 0.1)
    rk4 = np.array(m.discretize(0.1, "rk4")(x, u)).ravel()
    euler = np.array(m.discretize(0.1, "euler")(x, u)).ravel()
    assert np.abs(rk4 - exact).max() < 1e-7 < np.abs(euler - exact).max() < 1e-2


def test_discretize_linear_matches_expm_to_fourth_order():
    A, B = unicycle_error_linearization(0.2, 0.5)
    A, B = np.array(ca.DM(A)), np.array(ca.DM(B))
    Ad, Bd = (np.array(ca.DM(M)) for M in discretize_linear(ca.DM(A), ca.DM(B), 0.1))
    big = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, 5))]]) * 0.1)
    np.testing.assert_allclose(Ad, big[:3, :3], atol=1e-7)
    np.testing.assert_allclose(Bd, big[:3, 3:], atol=1e-7)


def test_bicycle_flat_input_follows_the_curve():
    m = kinematic_bicycle(wheelbase=2.0)
    ref = circle(radius=10.0, speed=3.0, start=(0.0, 0.0))
    r = ref.sample([0.0])[0]
    u = np.array(ca.DM(m.reference_input(r[3], r[4]))).ravel()
    x = r[:3].copy()
    F = m.discretize(0.01, "rk4")
    for _ in range(100):
        x = np.array(F(x, u)).ravel()
    np.testing.assert_allclose(x[:2], ref.pose(1.0)[:2], atol=1e-6)


def test_user_model_validation():
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    p = ca.SX.sym("p")
    with pytest.raises(nv.ModelError, match="p"):
        Model("bad", x, u, ca.vertcat(u[0] * p, u[1], 0))
    with pytest.raises(nv.ModelError, match="one derivative per state"):
        Model("bad", x, u, ca.vertcat(u[0], u[1]))
    with pytest.raises(nv.ModelError, match="input_lb"):
        Model("bad", x, u, ca.vertcat(u[0], u[1], 0), input_lb=[0, 0, 0])
    with pytest.raises(nv.ModelError, match="column vector"):
        Model("bad", x * 2, u, ca.vertcat(u[0], u[1], 0))


def test_wrap_angle():
    odd = (2 * np.arange(-2000, 2001) + 1) * np.pi  # near the jumps: rounding decides
    a = np.concatenate([[0.0, np.pi, -np.pi, 3 * np.pi, 7.0, -7.0], np.nextafter(odd, 0.0),
                        np.nextafter(odd, np.inf), np.nextafter(odd, -np.inf)])
    w = wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-11)  # (|a| up to 4000 pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-11)
    # The CasADi expression: the same values, and derivative 1 away from the jumps
    s = ca.SX.sym("a")
    f = ca.Function("wrap", [s], [wrap_angle(s), ca.jacobian(wrap_angle(s), s)])
    for ai, wi in zip(a, w, strict=True):
        value, slope = (float(v) for v in f(ai))
        assert value == pytest.approx(wi, abs=1e-15)
        assert slope == 1.0


# --------------------------------------------------------------------------- references
def test_figure8_derivatives_match_the_paper_curve():
    ref = figure8()
    t = np.linspace(0, 40 * np.pi, 17)
    s = ref.sample(t)
    dx, dy = 0.1 * np.cos(0.1 * t), 0.1 * np.cos(0.05 * t)
    ddx, ddy = -0.01 * np.sin(0.1 * t), -0.005 * np.sin(0.05 * t)
    np.testing.assert_allclose(s[:, 0], np.sin(0.1 * t), atol=1e-12)
    np.testing.assert_allclose(s[:, 1], 2 * np.sin(0.05 * t), atol=1e-12)
    np.testing.assert_allclose(s[:, 2], np.arctan2(dy, dx), atol=1e-12)
    np.testing.assert_allclose(s[:, 3], np.hypot(dx, dy), atol=1e-12)
    np.testing.assert_allclose(s[:, 4], (dx * ddy - dy * ddx) / (dx**2 + dy**2), atol=1e-12)
    assert s[0, 2] == pytest.approx(0.7854, abs=1e-4)  # §9.3: X_r(0) = (0, 0, 0.7854)
    assert ref.period == pytest.approx(40 * np.pi)


def test_circle_matches_the_paper():
    s = circle().sample(np.linspace(0, 30, 7))
    np.testing.assert_allclose(s[:, 3], 0.2)
    np.testing.assert_allclose(s[:, 4], 0.2)
    np.testing.assert_allclose(s[0, :3], [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(np.hypot(s[:, 0] - 1.0, s[:, 1] - 1.0), 1.0)


def test_window_equals_sample():
    for ref in (circle(), figure8(), sinusoid()):
        np.testing.assert_allclose(ref.window(3.3, 0.1, 5), ref.sample(3.3 + 0.1 * np.arange(6)),
                                   atol=1e-13)


def test_curve_from_expression_and_errors():
    t = ca.SX.sym("t")
    ref = curve(t, 0.5 * t**2, t)
    s = ref.sample([1.0])[0]
    assert s[2] == pytest.approx(np.arctan2(1.0, 1.0))
    assert s[4] == pytest.approx(1.0 / 2.0)  # x'y'' - y'x'' = 1, speed^2 = 2
    k = ca.SX.sym("k")
    with pytest.raises(nv.ModelError, match="k"):
        curve(k * t, t, t)


def test_waypoints_interpolate_smoothly():
    pts = np.array([[0, 0], [1, 0.5], [2, 0], [3, -0.5], [4, 0]], dtype=float)
    ref = waypoints(pts, speed=0.5)
    times = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]) / 0.5
    np.testing.assert_allclose(ref.sample(times)[:, :2], pts, atol=1e-12)
    s = ref.sample(np.linspace(0, times[-1], 50))
    assert np.all(np.isfinite(s)) and np.all(s[:, 3] > 0)
    with pytest.raises(nv.ModelError, match="coincide"):
        waypoints([[0, 0], [0, 0], [1, 1]])


# --------------------------------------------------------------------------- condensing
def paper_settings(**kw):
    base = dict(input_lb=-np.array([0.3, 0.6]), input_ub=np.array([0.3, 0.6]),
                du_lb=-np.array([0.03, 0.06]), du_ub=np.array([0.03, 0.06]),
                state_lb=-np.ones(3), state_ub=np.ones(3), soft_states=False,
                discretization="euler")
    base.update(kw)
    return TrackingSettings(differential_drive(), "paper", 3, 2, 0.1, 3 * np.eye(3),
                            np.eye(2), **base)


def sorted_rows(G, h):
    M = np.hstack([G, h[:, None]])
    return M[np.lexsort(M.T[::-1])]


@pytest.mark.parametrize("seed", range(3))
def test_casadi_paper_formulation_equals_the_numpy_reconstruction(seed):
    rng = np.random.default_rng(seed)
    ref = circle()
    c = Condensed(ErrorFormulation(paper_settings(), ref))
    x = ref.pose(0.0) + rng.normal(0, 0.1, 3)
    w = rng.uniform(-0.05, 0.05, 2)
    out = c.evaluate(x, w, 0.0)  # the circle is compiled into the build
    np.testing.assert_allclose(out.params, ref.window(0.0, 0.1, 3), atol=1e-15)
    e = tracking_error(x, ref.pose(0.0))
    expect = paper_qp(e, w, v_r=0.2, omega_r=0.2)  # eqs. (18)-(26), numpy
    np.testing.assert_allclose(out.qp.P, expect.P, atol=1e-14)
    np.testing.assert_allclose(out.qp.q, expect.q, atol=1e-14)
    np.testing.assert_allclose(sorted_rows(out.qp.G, out.qp.h),
                               sorted_rows(expect.G, expect.h), atol=1e-14)
    np.testing.assert_allclose(out.qp.lb, expect.lb)
    # The lateral rows of H vanish (§3.2): y_e is not steerable inside the horizon.
    assert np.all(out.z_jac.reshape(4, 3, -1)[:, 1, :] == 0)


def test_ltv_prediction_is_the_linearized_model_propagated():
    m = differential_drive()
    s = TrackingSettings(m, "ltv", 5, 2, 0.1, 3 * np.eye(3), np.eye(2),
                         input_lb=m.input_lb, input_ub=m.input_ub,
                         du_lb=-np.full(2, np.inf), du_ub=np.full(2, np.inf))
    ref = figure8()
    win = ref.window(7.0, 0.1, 5)
    # Sampled in Python (not compiled in): the window is the build's parameter input.
    sampled = nv.references.waypoints(ref.sample(np.arange(0, 20, 0.1))[:, :2])
    c = Condensed(ErrorFormulation(s, sampled))
    x = win[0, :3] + np.array([0.05, -0.04, 0.1])
    w = np.array([0.1, 0.05])
    out = c.evaluate(x, w, 7.0, win)
    np.testing.assert_array_equal(out.params, win)
    d = np.array([0.01, -0.02, 0.03, 0.0])
    z = (out.z_free.ravel() + out.z_jac @ d).reshape(6, 3)
    lin = pose_error_linearization(m)
    e = tracking_error(x, win[0, :3])
    u = w.copy()
    for k in range(5):
        if k < 2:
            u = u + d[2 * k:2 * k + 2]
        A, B = lin(win[k, :3], win[k, 3], win[k, 4])
        Ad, Bd = (np.array(ca.DM(M)) for M in discretize_linear(A, B, 0.1))
        e = Ad @ e + Bd @ (u - win[k, 3:5])
        np.testing.assert_allclose(z[k + 1], e, atol=1e-12)
    # cost: sum_k e_k' Q e_k + sum Du' R Du, evaluated two ways
    J = 0.5 * d @ out.qp.P @ d + out.qp.q @ d
    J0 = 3 * np.sum(out.z_free[1:] ** 2)
    direct = 3 * np.sum(z[1:] ** 2) + np.sum(d**2)
    assert J + J0 == pytest.approx(direct, rel=1e-10)


@pytest.mark.parametrize(("v_r", "w_r"), [(0.2, 0.2), (0.14, 0.05), (1.0, -0.3)])
def test_symbolic_riccati_solves_the_dare(v_r, w_r):
    A, B = unicycle_error_linearization(v_r, w_r)
    Ad, Bd = (np.array(ca.DM(M)) for M in discretize_linear(ca.DM(A), -ca.DM(B), 0.1))
    Q, R = 3 * np.eye(3), np.eye(2)
    P = np.array(ca.DM(sda_riccati(ca.DM(Ad), ca.DM(Bd), ca.DM(Q), R)))
    np.testing.assert_allclose(P, scipy.linalg.solve_discrete_are(Ad, Bd, Q, R), rtol=1e-8)


def test_qp_is_convex_and_sized_per_formulation():
    sc = nv.scenarios.paper_circle()
    for form, n in (("paper", 4), ("ltv", 4), ("rti", 4)):
        ctrl = nv.NMPC(sc.model, sc.reference, formulation=form, **sc.controller)
        ctrl.step(sc.x0, 0.0)
        qp = ctrl.last_qp
        assert qp.n == n
        nv.QP(qp.P, qp.q, qp.G, qp.h, lb=qp.lb, ub=qp.ub)  # passes full validation
    ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", state_bounds=0.5, **sc.controller)
    ctrl.step(sc.x0, 0.0)
    qp = ctrl.last_qp
    assert qp.n == 4 + 3  # one slack per bounded error component
    assert np.all(qp.lb[4:] == 0) and np.all(np.isinf(qp.ub[4:]))
