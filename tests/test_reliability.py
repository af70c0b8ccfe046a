"""No "solved" without a real optimum, no bad input reaching the plant.

Fault injection (a family of hostile back-ends, :func:`nmpc_vpc.testing.hostile_backend`)
through ``solve``, ``NMPC.step`` and ``simulate``, and the regressions of the adversarial
review: shapes checked without validation, NaN and complex points certify nothing,
convexity checked at every size, times and inputs validated, the fallback within every
bound, angles wrapped in the first RTI linearization.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import nmpc_vpc as nv
from nmpc_vpc.testing import (
    HOSTILE_BEHAVIOURS,
    hostile_backend,
    paper_qp,
    random_qp,
    registered_solver,
)


# ---------------------------------------------------------------- solve
@pytest.mark.parametrize("behaviour", HOSTILE_BEHAVIOURS)
def test_a_hostile_back_end_is_never_solved(behaviour):
    qp = paper_qp()
    options = {"time_limit": 0.01} if behaviour == "slow" else {}
    with registered_solver(hostile_backend(behaviour)) as info:
        res = nv.solve(qp, info.name, **options)
    assert not res.success, res
    assert res.status is not nv.Status.SOLVED
    if behaviour in ("raises", "returns_none"):
        assert res.status is nv.Status.NUMERICAL_ERROR and res.x is None
    if behaviour == "slow":
        assert res.status is nv.Status.TIME_LIMIT


def test_nan_multipliers_certify_nothing():
    qp = nv.QP(np.eye(2), [1.0, -1.0], lb=[-2, -2], ub=[2, 2])
    r = qp.residuals([0, 0], z_box=[np.nan] * 2)
    assert np.isinf(r.dual) and np.isinf(r.gap) and not r.meets(1e-6)
    inactive = nv.QP(np.eye(2), [1.0, -1.0], G=[[1.0, 0.0]], h=[np.inf])
    r = inactive.residuals([-1.0, 1.0], z=[np.nan])  # z on a row with h = +inf
    assert not r.meets(1e-6)
    assert inactive.residuals([-1.0, 1.0], z=[0.0]).meets(1e-12)  # the true optimum
    sparse = nv.QP(sp.csc_matrix(np.eye(2)), [1.0, -1.0], lb=[-2, -2], ub=[2, 2])
    assert not sparse.residuals([0, 0], z_box=[np.nan] * 2).meets(1e-6)  # both paths


def test_complex_points_certify_nothing_and_complex_data_are_refused():
    qp = paper_qp()
    x = nv.solve(qp).x
    assert qp.residuals(x + 0j, z_box=np.zeros(4)) == nv.Residuals.unavailable()
    with pytest.raises(nv.QPValidationError, match=r"QP\.q holds complex") as err:
        nv.QP(np.eye(2), [1.0 + 1j, 0.0])
    assert err.value.field == "q"
    for field, value in (("P", np.eye(2) * (1 + 0j)), ("h", [1j]), ("lb", [0j, 0j])):
        kw = {"P": np.eye(2), "q": [1.0, 0.0], "G": [[1.0, 0.0]], "h": [1.0],
              "lb": [-1.0, -1.0]}
        kw[field] = value
        with pytest.raises(nv.QPValidationError, match=f"QP.{field} holds complex"):
            nv.QP(**kw)


@pytest.mark.parametrize("q", ["ab", {"a": 1}, sp.csc_matrix(np.ones((2, 1))), [None, 1]])
def test_a_q_that_is_not_numbers_is_a_shape_error(q):
    with pytest.raises(nv.ShapeError) as err:
        nv.QP(np.eye(2), q)
    assert err.value.field == "q" and "QP.q" in str(err.value)


def test_an_empty_qp_is_an_error():
    with pytest.raises(nv.ShapeError, match="at least one variable"):
        nv.QP(np.zeros((0, 0)), [])


@pytest.mark.parametrize("solver", [s for s in nv.available_solvers()
                                    if not nv.solver_info(s).structured_only])
def test_shapes_are_checked_without_validation(solver):
    """validate=False skips the values, never the shapes: no kernel reads past h."""
    qp = nv.QP(np.eye(3), np.ones(3), np.ones((4, 3)), np.ones(2), validate=False)
    with pytest.raises(nv.ShapeError, match=r"QP\.h must be a float64 vector of length 4"):
        nv.solve(qp, solver)
    qp = nv.QP(np.eye(3), np.ones(3), lb=np.zeros(2), validate=False)
    with pytest.raises(nv.ShapeError, match=r"QP\.lb"):
        qp.residuals(np.zeros(3))


def test_sparse_convexity_is_checked_at_every_size():
    n = nv.qp.DENSE_CONVEXITY_LIMIT + 500
    indefinite = sp.diags(np.r_[np.ones(n - 1), -1e-3]).tocsc()
    with pytest.raises(nv.NotConvexError):
        nv.QP(indefinite, np.ones(n))
    laplacian = sp.diags([np.full(n - 1, -1.0), np.r_[1.0, np.full(n - 2, 2.0), 1.0],
                          np.full(n - 1, -1.0)], [-1, 0, 1]).tocsc()  # PSD, singular
    assert nv.QP(laplacian, np.zeros(n)).n == n


def test_daqp_takes_read_only_and_broadcast_arrays():
    qp = random_qp(4, n=5, m_ineq=6)
    ref = nv.solve(qp, "daqp")
    arrays = {f: getattr(qp, f) for f in ("P", "q", "G", "h", "lb", "ub")}
    for a in arrays.values():
        a.setflags(write=False)
    res = nv.solve(nv.QP(**arrays), "daqp")
    assert res.success and np.allclose(res.x, ref.x, atol=1e-9)
    lb = np.broadcast_to(-10.0, (5,))  # a stride-0 view
    res = nv.solve(nv.QP(qp.P, qp.q, qp.G, qp.h, lb=lb, ub=qp.ub), "daqp")
    assert res.success


# ---------------------------------------------------------------- the closed loop
def _bounded_robot():
    """A differential drive that must keep moving forward: 0.1 <= v <= 0.5; with
    wheel-speed rows, so that every QP has rows (and row multipliers to corrupt)."""
    m = nv.models.differential_drive(wheel_speed_max=0.6)
    return nv.models.Model(m.name, m.x, m.u, m.ode, input_lb=[0.1, -1.0],
                           input_ub=[0.5, 1.0], input_rows=m.input_rows,
                           angle_states=m.angle_states, pose=m.pose,
                           flat_input=m.flat_input, exact_step=m.exact_step,
                           params=m.params)


@pytest.mark.filterwarnings("ignore::nmpc_vpc.LowSuccessWarning")  # failing on purpose
@pytest.mark.parametrize("behaviour", HOSTILE_BEHAVIOURS)
@pytest.mark.parametrize("formulation", ["rti", "ltv"])
def test_no_bad_input_reaches_the_plant(behaviour, formulation):
    sc = nv.scenarios.paper_figure8()
    model = _bounded_robot()
    sc = sc.replace(model=model)
    options = {"time_limit": 0.001} if behaviour == "slow" else {}
    with registered_solver(hostile_backend(behaviour, delay=0.003)) as info:
        # No increment limits: from rest, v >= 0.1 cannot be met within |Dv| <= 0.05.
        res = nv.simulate(sc, solver=info.name, formulation=formulation, duration=2.0,
                          solver_options=options, increment_bounds=np.inf)
    u = res.input
    assert np.isrealobj(u) and np.isfinite(u).all()
    assert (u >= model.input_lb - 1e-12).all() and (u <= model.input_ub + 1e-12).all()
    assert not res.success.any()
    assert res.metrics.fallbacks == len(u) and res.metrics.solve_success_rate == 0.0
    assert res.metrics.max_violation <= 1e-12


def test_the_time_of_a_step_is_validated():
    sc = nv.scenarios.paper_circle()
    for compiled in (None, False):
        ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", compiled_step=compiled)
        for t in (np.nan, np.inf, -np.inf, None, "0", 1j, True):
            with pytest.raises(nv.ModelError, match="time of a step"):
                ctrl.step(sc.x0, t)
        with pytest.raises(nv.ModelError, match="complex"):
            ctrl.step(sc.x0 + 1j, 0.0)
        assert ctrl.step(sc.x0, np.float32(0.0))[1].result.success  # still usable


def test_reset_validates_the_previous_input():
    sc = nv.scenarios.paper_circle()
    ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv")
    for u0 in ([np.nan, 0.0], [0.0], [1j, 0.0], "ab", [[0.0, 0.0]]):
        with pytest.raises(nv.ModelError, match="u0"):
            ctrl.reset(u0)
    ctrl.reset([0.1, 0.0])
    np.testing.assert_array_equal(ctrl.memory.u_prev, [0.1, 0.0])


def test_fallbacks_respect_a_positive_lower_bound():
    """A fallback from a step with a broken reference still gives v >= 0.1."""
    sc = nv.scenarios.paper_figure8()
    model = _bounded_robot()
    ctrl = nv.NMPC(model, sc.reference, formulation="ltv", **sc.controller)
    ref0 = np.array([0.0, 0.0, 0.0, np.nan, np.nan])  # a reference input that is no number
    u, policy = ctrl.policy.apply(ctrl.memory, sc.x0, ref0)
    assert policy == "reference_input" and np.isfinite(u).all()
    assert (u >= model.input_lb).all() and (u <= model.input_ub).all()
    np.testing.assert_array_equal(ctrl.policy.safe_input, [0.1, 0.0])


def test_fallbacks_move_towards_the_safe_input_to_meet_the_rows():
    m = nv.models.differential_drive(wheel_speed_max=0.3)
    model = nv.models.Model(m.name, m.x, m.u, m.ode, input_lb=[0.1, -1.0],
                            input_ub=[0.5, 1.0], input_rows=m.input_rows,
                            angle_states=m.angle_states, pose=m.pose,
                            flat_input=m.flat_input, exact_step=m.exact_step, params=m.params)
    sc = nv.scenarios.paper_figure8()
    ctrl = nv.NMPC(model, sc.reference, formulation="ltv", **sc.controller)
    C, d = model.input_rows
    u = ctrl.policy.saturate(np.array([0.5, 1.0]), sc.x0, sc.reference.window(0, 0.1, 0)[0],
                             ctrl.memory)
    assert (C @ u <= d + 1e-12).all() and u[0] >= 0.1 - 1e-12


@pytest.mark.parametrize("k", [1, -1, 3])
def test_rti_wraps_the_heading_of_a_first_step(k):
    """A measured heading off by 2 pi k gives the same first input (it once reversed)."""
    sc = nv.scenarios.paper_figure8()
    first = []
    for offset in (0.0, 2 * np.pi * k):
        ctrl = nv.NMPC(sc.model, sc.reference, formulation="rti", **sc.controller)
        x = sc.x0.copy()
        x[2] += offset
        first.append(ctrl.step(x, 0.0)[0])
        ctrl.reset()
        first.append(ctrl.step(x, 0.0)[0])  # a reset controller alike
    for u in first[1:]:
        np.testing.assert_allclose(u, first[0], atol=1e-9)


def test_rti_first_step_near_the_branch_cut():
    """A reference whose heading crosses +-pi inside the first window."""
    t = np.linspace(0.0, 3.0, 31)
    pts = np.c_[-t, 0.01 * np.sin(3 * t)]  # heading about pi, wrapping to -pi and back
    ref = nv.references.waypoints(pts, speed=0.2)
    sc = nv.scenarios.paper_circle()
    ctrl = nv.NMPC(sc.model, ref, formulation="rti", horizon=5, control_horizon=2)
    x0 = np.r_[ref.window(0.0, 0.1, 0)[0, :3]]
    u, info = ctrl.step(x0, 0.0)
    assert info.result.success and abs(u[1]) < 0.5  # no spurious full turn


def test_osqp_stays_quiet_and_leaves_stdout_as_it_was(capsys):
    """Two threads of OSQP controllers once left sys.stdout on the discard sink."""
    import sys
    import threading

    before = sys.stdout
    sc = nv.scenarios.paper_figure8()

    def loop():
        nv.simulate(sc, solver="osqp", formulation="ltv", duration=1.0)

    threads = [threading.Thread(target=loop) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sys.stdout is before
    nonconvex = nv.QP(np.diag([1.0, -1.0]), [1.0, 1.0], lb=[-1, -1], ub=[1, 1],
                      check_convexity=False)
    assert not nv.solve(nonconvex, "osqp").success
    print("still printing")
    out = capsys.readouterr().out
    assert "ERROR" not in out and "Polishing" not in out and "still printing" in out


# ---------------------------------------------------------------- scale-aware verdict
def _scaled(qp, variables=1.0, cost=1.0):
    """``qp`` with ``x = variables * x_new`` and the cost times ``cost``."""
    d = variables
    return nv.QP(qp.P * d * d * cost, qp.q * d * cost, qp.G * d, qp.h,
                 lb=qp.lb / d, ub=qp.ub / d)


SCALINGS = [{"variables": 1e6}, {"variables": 1e-6}, {"cost": 1e-12}, {"cost": 1e6}]


@pytest.mark.parametrize("scaling", SCALINGS, ids=lambda s: "-".join(f"{k}{v:g}"
                                                                     for k, v in s.items()))
def test_a_rescaled_problem_gets_the_verdict_of_the_original(scaling):
    """The optimum stays certified, a point 1 % off stays rejected, whatever the scale
    (absolute tolerances once certified garbage on badly scaled problems)."""
    d, c = scaling.get("variables", 1.0), scaling.get("cost", 1.0)
    for seed in range(8):
        qp = random_qp(seed, n=6, m_ineq=8)
        ref = nv.solve(qp, "daqp", tol=1e-10)
        big = _scaled(qp, **scaling)
        for x, z, zb in ((ref.x, ref.z, ref.z_box), (ref.x * 1.01, ref.z, ref.z_box)):
            original = qp.residuals(x, z=z, z_box=zb).meets(1e-6)
            rescaled = big.residuals(x / d, z=z * c, z_box=zb * d * c).meets(1e-6)
            assert original == rescaled, (seed, original)
        assert qp.residuals(ref.x, z=ref.z, z_box=ref.z_box).meets(1e-6)


@pytest.mark.parametrize("magnitude", [1e-12, 1e-5, 1e-3, 1.0, 1e6])
def test_the_smallest_scale_is_below_every_scale_of_the_check(magnitude):
    """``kkt.smallest_scale`` is at most each scale the check measures a residual against,
    at any point: residuals below ``tol`` times it certify, which is what lets the
    networks' screen stop without the check (docs §7.8)."""
    from nmpc_vpc.kkt import dense_kkt, smallest_scale

    rng = np.random.default_rng(5)
    for seed in range(6):
        qp = random_qp(seed, n=6, m_ineq=8, m_eq=2, infinite_fraction=0.2)
        # Each block its own magnitude, so that each floor in turn is the least.
        f = magnitude ** rng.uniform(0.0, 1.0, 4)
        P, q, G, h = qp.P * f[0], qp.q * f[0], qp.G * f[1], qp.h * f[1]
        A, b, lb, ub = qp.A * f[2], qp.b * f[2], qp.lb * f[3], qp.ub * f[3]
        least = smallest_scale(P, q, G, h, A, b, lb, ub)
        assert 0.0 < least <= 1.0
        for _ in range(20):
            size = 10.0 ** rng.uniform(-9, 3)
            x, y, z, zb = (size * rng.standard_normal(k) for k in (6, 2, 8, 6))
            scales = dense_kkt(P, q, G, h, A, b, lb, ub, x, y, z, zb)[5:]
            assert min(scales) >= least * (1 - 1e-12), (seed, magnitude, scales, least)
    qp = random_qp(0, n=4, m_ineq=3)  # a zero cost: no scale to rest on
    assert smallest_scale(0 * qp.P, 0 * qp.q, qp.G, qp.h, np.zeros((0, 4)), np.zeros(0),
                          qp.lb, qp.ub) == 0.0


@pytest.mark.parametrize("scaling", SCALINGS[:3], ids=["variables1e6", "variables1e-6",
                                                       "cost1e-12"])
@pytest.mark.parametrize("solver", ["daqp", "osqp", "clarabel", "proxsuite", "vpcdnn"])
def test_no_solver_is_certified_wrong_on_a_badly_scaled_problem(scaling, solver):
    d = scaling.get("variables", 1.0)
    for seed in range(6):
        qp = random_qp(seed, n=6, m_ineq=8)
        ref = nv.solve(qp, "daqp", tol=1e-10)
        res = nv.solve(_scaled(qp, **scaling), solver)
        if res.success:
            np.testing.assert_allclose(res.x * d, ref.x, atol=1e-3 * max(1, abs(ref.x).max()))


# ---------------------------------------------------------------- infeasibility claims
def test_certificates_of_infeasibility():
    from nmpc_vpc import certificates
    from nmpc_vpc.testing import infeasible_qp, unbounded_qp

    assert certificates.primal_infeasible(infeasible_qp())
    assert not certificates.primal_infeasible(random_qp(1, n=5, m_ineq=7, m_eq=1))
    assert certificates.dual_infeasible(unbounded_qp())
    assert not certificates.dual_infeasible(random_qp(1, n=5, m_ineq=7))
    bounded = nv.QP(np.diag([0.0, 1.0]), [-1.0, 0.0], lb=[-1.0, -1.0], ub=[1.0, np.inf])
    assert not certificates.dual_infeasible(bounded)  # the bound stops the descent


def test_a_wrong_infeasibility_claim_is_refuted():
    with registered_solver(hostile_backend("claims_infeasible")) as info:
        res = nv.solve(paper_qp(), info.name)
    assert res.status is nv.Status.NUMERICAL_ERROR and "refuted" in res.raw_status
    assert res.info["certificate"] == "refuted"
    from nmpc_vpc.testing import infeasible_qp

    res = nv.solve(infeasible_qp(), "osqp")
    assert res.status is nv.Status.PRIMAL_INFEASIBLE and res.info["certificate"] == "verified"
