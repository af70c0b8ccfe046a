"""The stage-structured QP (docs/formulation.md §12): the same step as the condensed QP."""

from __future__ import annotations

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc import problems
from nmpc_vpc.errors import ModelError
from nmpc_vpc.formulations.ocp import OcpTranscription
from nmpc_vpc.ocp_qp import OcpQP
from nmpc_vpc.tracking import tracking_problem


def figure8_problem(N: int = 8) -> nv.Problem:
    sc = nv.scenarios.paper_figure8()
    s = nv.ControllerOptions.from_keywords(**{**sc.controller, "horizon": N,
                                              "control_horizon": N}).resolve(sc.model,
                                                                             sc.reference)
    return tracking_problem(s, sc.reference)  # bounded, weighted increments: augmented


CASES = {
    "cartpole": (lambda: problems.cartpole_swingup(horizon=8), [0.0, np.pi, 0.0, 0.0]),
    "obstacles": (lambda: problems.robot_among_obstacles(horizon=8), [0.3, 0.0, 0.7]),
    "figure8 with increments": (figure8_problem, [0.3, 0.0, 0.7]),
    "quadrotor with state bounds": (lambda: problems.quadrotor_circle(4, 0.1), [0.0] * 12),
}


@pytest.mark.parametrize("name", list(CASES))
def test_the_structured_qp_has_the_condensed_solution(name):
    """Same plan, same problem: the multiple-shooting QP's solution is the condensed
    QP's (where no soft constraint is active, where their slacks differ, §12.1)."""
    make, x0 = CASES[name]
    pb, x0 = make(), np.asarray(x0, dtype=float)
    ctrl = nv.NMPC(pb, compiled_step=False, solver="clarabel",
                   solver_options={"tol": 1e-10})
    u_cond, info = ctrl.step(x0, 0.0)
    o = OcpTranscription(pb)
    t = 0.0
    params = ctrl.parameters.at(t)
    plan_x, plan_u = o.rti.initial_plan(x0, params, np.zeros(pb.model.nu))
    qp = o.build(x0, np.zeros(pb.model.nu), t, params, plan_x, plan_u)
    qp.validate()
    res = nv.solve(qp.to_qp(), "clarabel", tol=1e-10)
    assert res.success
    dx, du = qp.solution_from(res.x)
    X, U = o.plan_from(qp, dx, du, plan_x, plan_u)
    np.testing.assert_allclose(U[0], u_cond, atol=1e-7)
    np.testing.assert_allclose(X, info.predicted_states, atol=1e-6)


def test_the_structured_qp_needs_the_full_control_horizon():
    with pytest.raises(ModelError, match="needs the full control horizon"):
        OcpTranscription(problems.cartpole_swingup(horizon=8).__class__(
            nv.models.cartpole(), 8, dt=0.05, control_horizon=4,
            increment_weights=1.0))


def test_an_ocp_qp_checks_its_arrays():
    qp = OcpQP.zeros(3, 2, 1, 1)
    qp.validate()
    qp.lbu[1, 0], qp.ubu[1, 0] = 1.0, 0.0
    with pytest.raises(ValueError, match=r"OcpQP.lbu\[1, 0\] exceeds ubu"):
        qp.validate()
    qp = OcpQP.zeros(3, 2, 1, 1)
    qp.A[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match=r"OcpQP.A\[2, 1, 0\] is not finite"):
        qp.validate()


def random_ocp_qp(rng, N, nx, nu, ng) -> OcpQP:
    """A convex OcpQP with some infinite bounds and soft rows."""
    o = OcpQP.zeros(N, nx, nu, ng)
    o.A[:], o.B[:], o.b[:] = (rng.normal(size=a.shape) for a in (o.A, o.B, o.b))
    for k in range(N + 1):
        M = rng.normal(size=(nx + nu, nx + nu))
        H = M @ M.T
        o.Q[k], o.q[k] = H[:nx, :nx], rng.normal(size=nx)
        if k < N:
            o.R[k], o.S[k], o.r[k] = H[nx:, nx:], H[nx:, :nx], rng.normal(size=nu)
    o.lbx[:] = np.where(rng.random(o.lbx.shape) < 0.5, -1.0, -np.inf)
    o.ubx[:] = np.where(rng.random(o.ubx.shape) < 0.5, 1.0, np.inf)
    o.lbx[0] = o.ubx[0] = rng.normal(size=nx)
    o.lbu[:], o.ubu[:] = -2.0, np.where(rng.random(o.ubu.shape) < 0.5, 2.0, np.inf)
    o.C[:], o.D[:] = rng.normal(size=o.C.shape), rng.normal(size=o.D.shape)
    o.lg[:] = np.where(rng.random(o.lg.shape) < 0.6, -1.0, -np.inf)
    o.ug[:] = np.where(rng.random(o.ug.shape) < 0.6, 1.0, np.inf)
    o.soft[:] = rng.random(o.soft.shape) < 0.4
    o.Zs[:], o.zs[:] = 3.0, 2.0
    return o


@pytest.mark.parametrize("seed", range(12))
def test_the_stagewise_kkt_check_is_the_dense_one(seed):
    """§12.3: ocp_kkt on the stages = dense_kkt on to_qp(), residuals and scales."""
    from nmpc_vpc.kkt import dense_kkt
    from nmpc_vpc.ocp_kkt import ocp_kkt

    rng = np.random.default_rng(seed)
    N, nx, nu, ng = (int(v) for v in (rng.integers(1, 5), rng.integers(1, 4),
                                      rng.integers(1, 3), rng.integers(0, 3)))
    o = random_ocp_qp(rng, N, nx, nu, ng)
    qp, lay = o.to_qp(), o.layout()
    v, y = rng.normal(size=qp.n), rng.normal(size=qp.m_eq)
    z, zb = np.abs(rng.normal(size=qp.m_ineq)), rng.normal(size=qp.n)
    if seed == 0:
        zb[0] = np.nan  # a NaN multiplier certifies nothing
    zu, zl, row = np.zeros((N + 1, ng)), np.zeros((N + 1, ng)), 0
    for k in range(N + 1):
        for i in range(ng):
            for side, bound in ((zu, o.ug[k, i]), (zl, o.lg[k, i])):
                if np.isfinite(bound):
                    side[k, i], row = z[row], row + 1

    def slack(vec, key):
        return np.where(lay[key] >= 0, vec[np.maximum(lay[key], 0)], 0.0)

    got = ocp_kkt(o.A, o.B, o.b, o.Q, o.S, o.R, o.q, o.r, o.lbx, o.ubx, o.lbu, o.ubu, o.C,
                  o.D, o.lg, o.ug, o.soft, o.Zs, o.zs, v[lay["x"]], v[lay["u"]],
                  slack(v, "sl"), slack(v, "su"), y.reshape(N, nx), zu, zl, zb[lay["x"]],
                  zb[lay["u"]], slack(zb, "sl"), slack(zb, "su"))
    d = qp.dense()
    want = dense_kkt(d.P, d.q, d.G if d.G is not None else np.zeros((0, qp.n)),
                     d.h if d.h is not None else np.zeros(0), d.A, d.b, d.lb, d.ub, v, y,
                     z, zb)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    if seed == 0:
        assert got[1] == np.inf and got[3] == np.inf


@pytest.mark.parametrize(("name", "duration"), [("cartpole", 1.5), ("obstacles", 13.0)])
def test_the_structured_step_runs_the_condensed_closed_loop(name, duration):
    """§12.4: the same closed loop through the other QP (any solver gets it sparse);
    the obstacles run includes passing the first obstacle."""
    sc = nv.scenarios.get_scenario(name)
    a = nv.simulate(sc, solver="daqp", duration=duration)
    b = nv.simulate(sc, solver="clarabel", qp_form="structured", duration=duration,
                    solver_options={"tol": 1e-9})
    assert b.metrics.solve_success_rate == 1.0 and not b.meta["compiled_step"]
    np.testing.assert_allclose(b.state, a.state, atol=1e-5)
    assert b.margins is not None and b.output is not None  # parameters and outputs recorded


def test_qp_form_is_checked():
    sc = nv.scenarios.paper_circle()
    with pytest.raises(ModelError, match="the structured QP is the real-time iteration's"):
        nv.NMPC(sc.model, sc.reference, formulation="ltv", qp_form="structured")
    with pytest.raises(ModelError, match="qp_form = 'sparse': use one of condensed, "
                                         "structured"):
        nv.NMPC(problems.cartpole_swingup(), qp_form="sparse")
    ctrl = nv.NMPC(problems.cartpole_swingup(), qp_form="structured", solver="osqp")
    _, info = ctrl.step(np.array([0.0, np.pi, 0.0, 0.0]), 0.0)
    assert info.result.success and ctrl.last_qp.is_sparse
    assert ctrl.last_parameters.shape == (21, 0 + ctrl.parameters.values.shape[1])


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("codegen", ["buffer", "jit"])
def test_the_compiled_build_is_the_reference_build(name, codegen):
    """§12.4: OcpBuild (the mapped stage function, the numba fill) writes what
    OcpTranscription.build writes, at random plans, inputs and times."""
    from nmpc_vpc.codegen import compiler
    from nmpc_vpc.ocp_build import OcpBuild

    if codegen == "jit" and compiler() is None:
        pytest.skip("no C compiler")
    pb = CASES[name][0]()
    o = OcpTranscription(pb)
    N, nx, nu = o.N, o.model.nx, o.model.nu
    plan_x, plan_u = np.zeros((N + 1) * nx), np.zeros(N * nu)
    given = np.zeros((N + 1) * o.n_params)
    fast = OcpBuild(o, plan_x, plan_u, given, codegen)
    rng = np.random.default_rng(3)
    for _ in range(2):
        plan_x[:], plan_u[:] = rng.normal(size=plan_x.size), 0.3 * rng.normal(size=plan_u.size)
        x, u_prev, t = rng.normal(size=nx), 0.2 * rng.normal(size=nu), rng.uniform(0, 30)
        want = o.build(x, u_prev, t, given.reshape(N + 1, -1), plan_x.reshape(N + 1, nx),
                       plan_u.reshape(N, nu))
        got = fast.build(x, u_prev, t, OcpQP.zeros(N, o.nx, nu, o.ng))
        for key in ("A", "B", "b", "Q", "S", "R", "q", "r", "lbx", "ubx", "lbu", "ubu", "C",
                    "D", "lg", "ug", "soft", "Zs", "zs"):
            np.testing.assert_allclose(getattr(got, key), getattr(want, key), atol=1e-12,
                                       err_msg=key)


@pytest.mark.parametrize("solver", ["clarabel", "osqp", "daqp"])
def test_any_solver_takes_an_ocp_qp_assembled_sparse(solver):
    """The registry handles the structured QP without densifying it; our verdict on it
    is computed stage by stage and equals the check of the assembled QP."""
    rng = np.random.default_rng(7)
    o = random_ocp_qp(rng, 5, 3, 2, 1)
    o.lg[:], o.ug[:] = -5.0, 5.0  # comfortably feasible
    o.lbx[1:], o.ubx[1:] = -10.0, 10.0
    res = nv.solve(o, solver, tol=1e-8)
    assert res.success, res.status
    qp = o.to_qp()
    want, _ = qp.check(res.x, res.y, res.z, res.z_box)
    got, _ = o.check(res.x, res.y, res.z, res.z_box)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-12)
    assert o.check(np.full(qp.n, np.nan))[0].primal == np.inf
