"""Partial condensing of the stage-structured QP (docs/formulation.md §12.8)."""

from __future__ import annotations

import numpy as np
import pytest
from test_ocp import random_ocp_qp

import nmpc_vpc as nv
from nmpc_vpc import problems
from nmpc_vpc.errors import ModelError
from nmpc_vpc.ocp_qp import OcpQP
from nmpc_vpc.partial_condensing import PartialCondensing, check_horizon
from nmpc_vpc.simulate import plant_stepper

NX, NU, NG = 3, 2, 2


def divisors(N: int) -> list[int]:
    return [d for d in range(1, N + 1) if N % d == 0]


@pytest.mark.parametrize("seed", range(8))
def test_the_condensed_qp_has_the_solution_of_the_qp(seed):
    """Every block size: the same minimizer at every stage and the same objective (up to
    the dropped constant), with soft rows, one-sided bounds and inner state bounds."""
    rng = np.random.default_rng(seed)
    N = int(rng.choice([2, 4, 6, 8]))
    o = random_ocp_qp(rng, N, NX, NU, NG)
    if seed % 2:  # a free (bounded) initial state: it is the first block's state
        o.lbx[0], o.ubx[0] = -3.0, 3.0
    ref = nv.solve(o, "clarabel", tol=1e-10)
    xr, ur = o.solution_from(ref.x) if ref.success else (None, None)
    for h in divisors(N):
        pc = PartialCondensing(N, NX, NU, NG, h)
        cq = pc.condense(o)
        cq.validate()
        M = N // h
        assert (cq.N, cq.nx, cq.nu, cq.ng) == (h, NX, M * NU, M * NG + (M - 1) * NX)
        res = nv.solve(cq, "clarabel", tol=1e-10)
        assert res.success == ref.success, (h, res.status, ref.status)
        if not ref.success:
            continue
        x, u = pc.expand(res.x)
        np.testing.assert_allclose(x, xr, atol=1e-6)
        np.testing.assert_allclose(u, ur, atol=1e-6)
        assert res.objective + pc.offset == pytest.approx(ref.objective, rel=1e-7, abs=1e-8)


def test_the_state_maps_are_the_dynamics():
    """expand() of any block point is the simulation of the dynamics from the block's
    first state with its inputs; horizon N is the QP itself."""
    rng = np.random.default_rng(5)
    N = 6
    o = random_ocp_qp(rng, N, NX, NU, NG)
    for h in (1, 2, 3):
        pc = PartialCondensing(N, NX, NU, NG, h)
        cq = pc.condense(o)
        v = rng.normal(size=cq.n)
        x, u = pc.expand(v)
        xc, _ = cq.solution_from(v)
        M = N // h
        for k in range(N):
            want = xc[k // M] if k % M == 0 else o.A[k - 1] @ x[k - 1] + o.B[k - 1] @ u[k - 1] \
                + o.b[k - 1]
            np.testing.assert_allclose(x[k], want, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(x[N], xc[h])
    same = PartialCondensing(N, NX, NU, NG, N).condense(o)
    for name in ("A", "B", "b", "Q", "S", "R", "q", "r", "lbx", "ubx", "lbu", "ubu", "C",
                 "D", "lg", "ug", "soft", "Zs", "zs"):
        np.testing.assert_array_equal(getattr(same, name), getattr(o, name), err_msg=name)


def test_a_dense_solver_takes_the_fully_condensed_qp():
    rng = np.random.default_rng(2)
    o = random_ocp_qp(rng, 8, NX, NU, NG)
    o.soft[:] = False  # DAQP: hard rows, a feasible draw
    o.lg[:], o.ug[:] = -10.0, 10.0
    ref = nv.solve(o, "clarabel", tol=1e-10)
    pc = PartialCondensing(8, NX, NU, NG, 1)
    res = nv.solve(pc.condense(o), "daqp")
    assert ref.success and res.success
    x, u = pc.expand(res.x)
    xr, ur = o.solution_from(ref.x)
    np.testing.assert_allclose(u, ur, atol=1e-6)
    np.testing.assert_allclose(x, xr, atol=1e-6)


def test_bad_horizons_and_sizes_are_named():
    for bad in (0, 5, 7, True, 2.0, "2"):
        with pytest.raises(ValueError, match="condensed_horizon"):
            check_horizon(6, bad)
    with pytest.raises(ValueError, match=r"use one of \[1, 2, 3, 6\]"):
        check_horizon(6, 4)
    pc = PartialCondensing(4, NX, NU, NG, 2)
    with pytest.raises(ValueError, match=r"sizes \(N, nx, nu, ng\) = \(3, 3, 2, 2\)"):
        pc.condense(OcpQP.zeros(3, NX, NU, NG))


def test_a_condensed_controller_runs_the_structured_closed_loop():
    """§12.8 in the step: DAQP on the fully and partly condensed QP gives the closed loop
    of the QP solved as it is; the answer is the original QP's, judged by our check of it
    (the condensed QP's residuals kept beside)."""
    sc = nv.scenarios.paper_figure8(tuning="tuned")
    kw = dict(formulation="rti", horizon=12, control_horizon=12, duration=4.0)
    a = nv.simulate(sc, solver="clarabel", qp_form="structured",
                    solver_options={"tol": 1e-10}, **kw)
    for h in (1, 3):
        b = nv.simulate(sc, solver="daqp", condensed_horizon=h, **kw)
        assert b.metrics.solve_success_rate == 1.0 and not b.meta["compiled_step"]
        np.testing.assert_allclose(b.state, a.state, atol=1e-6)
    ctrl = nv.NMPC(problems.cartpole_swingup(), solver="daqp", condensed_horizon=4)
    assert ctrl.qp_form == "structured"  # implied
    u, info = ctrl.step(np.array([0.0, np.pi, 0.0, 0.0]), 0.0)
    assert info.result.success and np.isfinite(u).all()
    qp = ctrl.last_qp  # the original, which the answer's vectors are of
    assert qp.n == (ctrl.N + 1) * 4 + ctrl.N * 1 == info.result.x.size
    assert info.result.info["condensed_horizon"] == 4
    assert info.result.info["condensed_residuals"].meets(info.result.tol)
    got, _ = qp.check(info.result.x, info.result.y, info.result.z, info.result.z_box)
    assert got.meets(info.result.tol)
    assert info.predicted_states.shape == (ctrl.N + 1, 4)
    assert info.predicted_inputs.shape == (ctrl.N, 1)


def test_condensed_horizon_is_checked():
    cartpole = problems.cartpole_swingup()  # N = 20
    with pytest.raises(ModelError, match=r"use one of \[1, 2, 4, 5, 10, 20\]"):
        nv.NMPC(cartpole, solver="daqp", condensed_horizon=3)
    with pytest.raises(ModelError, match="condensed_horizon = 0: give the condensed QP's"):
        nv.NMPC(cartpole, condensed_horizon=0)
    with pytest.raises(ModelError, match="use qp_form='structured'"):
        nv.NMPC(cartpole, qp_form="condensed", condensed_horizon=2)
    sc = nv.scenarios.paper_circle()
    with pytest.raises(ModelError, match="formulation='rti'"):
        nv.NMPC(sc.model, sc.reference, formulation="ltv", condensed_horizon=1)
    with pytest.raises(ModelError, match=r"partial condensing .* runs in the Python step"):
        nv.NMPC(cartpole, solver="riccati", condensed_horizon=2, compiled_step=True)
    ctrl = nv.NMPC(cartpole, solver="riccati", condensed_horizon=2)
    assert not ctrl.compiled_step and "partial condensing" in ctrl.compiled_step_reason


def test_a_positive_semidefinite_stage_is_convex():
    """The stage check's Cholesky shortcut keeps the eigenvalue test's verdicts: a
    singular PSD Hessian passes, an indefinite one does not."""
    o = OcpQP.zeros(2, 2, 1)
    o.Q[:] = np.diag([1.0, 0.0])  # R = 0, S = 0: singular, PSD
    o.check_convexity()
    o.Q[1] = np.diag([1.0, -1e-6])
    with pytest.raises(nv.errors.NotConvexError, match="stage 1"):
        o.check_convexity()


@pytest.mark.parametrize("seed", range(4))
def test_an_ocp_qp_assembles_dense_for_a_dense_solver(seed):
    """to_qp(dense=True) is to_qp() densified, matrix by matrix; a dense solver (DAQP)
    given the OcpQP again updates its workspace in place."""
    rng = np.random.default_rng(seed)
    o = random_ocp_qp(rng, 4, NX, NU, NG)
    sparse, dense = o.to_qp(), o.to_qp(dense=True)
    assert sparse.is_sparse and not dense.is_sparse
    want = sparse.dense()
    for name in ("P", "q", "G", "h", "A", "b", "lb", "ub"):
        np.testing.assert_array_equal(getattr(dense, name), getattr(want, name), err_msg=name)
    o.soft[:], o.lg[:], o.ug[:] = False, -10.0, 10.0  # hard rows: a feasible draw
    solver = nv.make_solver("daqp")
    first, again = solver.solve(o), solver.solve(o)
    assert first.success and first.info["workspace"] == "setup"
    assert again.info["workspace"] == "updated"
    np.testing.assert_allclose(again.x, first.x, atol=1e-12)


def test_data_that_is_not_finite_is_a_status_for_every_solver_of_general_qps():
    """An OcpQP whose data overflowed (a long condensed block of unstable dynamics, or a
    linearization far out) is numerical_error with no point, as "riccati" answers it,
    not an exception inside the closed loop; to_qp names the entry."""
    rng = np.random.default_rng(1)
    o = random_ocp_qp(rng, 4, NX, NU, NG)
    o.R[2, 1, 1] = np.inf
    with pytest.raises(nv.errors.NonFiniteError, match=r"OcpQP.R\[2, 1, 1\] is not finite"):
        o.to_qp()
    for solver in ("daqp", "clarabel"):
        res = nv.solve(o, solver)
        assert res.status == "numerical_error" and res.x is None
        assert "OcpQP.R[2, 1, 1]" in res.raw_status


def test_a_condensed_controller_hands_an_overflow_to_the_failure_policy():
    """The cart-pole (unstable) fully condensed at N = 60: its blocks overflow within a
    few seconds of the swing-up; every step returns, within the input bounds."""
    sc = nv.scenarios.cartpole_scenario(horizon=60)
    ctrl = nv.NMPC(sc.problem, solver="daqp", condensed_horizon=1)
    x = np.array(sc.x0, float)
    lo, hi = ctrl.problem.resolved.input_lb, ctrl.problem.resolved.input_ub
    plant = plant_stepper(sc.model, sc.dt, "auto")
    overflowed = False
    for k in range(40):
        u, info = ctrl.step(x, k * sc.dt)
        assert np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9)
        if "not finite" in (info.result.raw_status or ""):
            overflowed = True
            assert info.fallback is not None and not info.result.success
            # the condensed block overflowed, not the QP: it is exported (record_qps)
            assert ctrl.last_qp is not None and ctrl.structured_step.qp.first_not_finite() \
                is None
        x = plant(x, u)
    assert overflowed  # the case this test is for happened
    with pytest.warns(Warning, match="ran on the fallback"):  # (it says so)
        run = nv.simulate(sc, solver="daqp", condensed_horizon=1, duration=0.5,
                          record_qps=True)
    assert run.meta["qp_form"] == "structured" and run.meta["condensed_horizon"] == 1


def test_an_answer_is_judged_on_the_original_qp_not_the_condensed_one():
    """The cart-pole fully condensed at N = 40: the condensed QP's scales grow like the
    unstable mode's 40th power, so its own check passed points far from the minimizer
    (8 of 11 steps "solved" 1e-3 to 17 away from it, found by review). Judged on the
    original QP, every step called solved has the original QP's minimizer."""
    sc = nv.scenarios.cartpole_scenario(horizon=40)
    ctrl = nv.NMPC(sc.problem, solver="daqp", condensed_horizon=1)
    plant = plant_stepper(sc.model, sc.dt, "auto")
    x, refused, solved = np.array(sc.x0, float), 0, 0
    for k in range(20):
        u, info = ctrl.step(x, k * sc.dt)
        r, qp = info.result, ctrl.structured_step.qp
        if r.success:
            solved += 1
            ref = nv.solve(qp, "clarabel", tol=1e-10)
            assert ref.success
            np.testing.assert_allclose(qp.solution_from(r.x)[1], qp.solution_from(ref.x)[1],
                                       atol=1e-5)
        elif r.info.get("condensed_residuals") is not None and \
                r.info["condensed_residuals"].meets(r.tol):
            refused += 1  # the condensed check passed it; ours of the original did not
            assert "not certified by the original's check either" in r.info["refined"]
        x = plant(x, u)
    assert solved and refused, (solved, refused)


def test_what_condensing_would_hide_is_refused_first():
    """An eliminated state's bound that no point satisfies, or a NaN bound, would vanish
    from the condensed rows: condense() refuses it, and the structured step answers as the
    Solver would (infeasible, not finite); a nonconvex stage raises as the uncondensed
    assembly does, even where the condensed QP would be convex."""
    pc = PartialCondensing(4, NX, NU, NG, 1)
    for value, what in ((np.inf, "no point satisfies it"), (np.nan, r"lbx\[2, 1\] is not")):
        bad = random_ocp_qp(np.random.default_rng(0), 4, NX, NU, NG)
        bad.lbx[2, 1] = value
        with pytest.raises(ValueError, match=what):
            pc.condense(bad)
    ctrl = nv.NMPC(problems.cartpole_swingup(), solver="daqp", condensed_horizon=4)
    ctrl.step(np.array([0.0, np.pi, 0.0, 0.0]), 0.0)
    st = ctrl.structured_step
    for value, status in ((np.inf, "primal_infeasible"), (np.nan, "numerical_error")):
        keep = st.qp.lbx[3, 0]
        st.qp.lbx[3, 0] = value
        res, dx, _ = st.solve(st.condensed())
        assert res.status == status and dx is None
        st.qp.lbx[3, 0] = keep
    st.qp.Q[2] = -np.eye(4)
    with pytest.raises(nv.errors.NotConvexError, match="stage 2"):
        st.condensed()


def test_a_condensed_answer_keeps_the_solvers_time_limit_and_unfinished_claims():
    """Only a claimed solution is re-judged on the original QP: riccati's time limit,
    checked after the fact by the Solver, stays a time limit (it was 'solved' once the
    original's residuals passed, found by review), as without condensing."""
    cartpole = problems.cartpole_swingup()
    x0 = np.array([0.0, np.pi, 0.0, 0.0])
    for h in (None, cartpole.horizon):
        ctrl = nv.NMPC(cartpole, solver="riccati", qp_form="structured", compiled_step=False,
                       condensed_horizon=h, solver_options={"time_limit": 1e-9})
        _, info = ctrl.step(x0, 0.0)
        assert info.result.status == "time_limit" and info.fallback is not None, h


def test_an_answer_the_original_rejects_is_solved_again_at_its_scales():
    """A condensed QP's answer that passed its own check and not the original's is solved
    again at the tolerance the original's scales ask for (docs §12.8.2), and kept only if
    the original's check then certifies it."""
    import dataclasses

    sc = nv.scenarios.cartpole_scenario(horizon=20)
    ctrl = nv.NMPC(sc.problem, solver="daqp", condensed_horizon=2)
    ctrl.step(np.array(sc.x0, float), 0.0)
    step = ctrl.structured_step
    qp = step.condensed()
    condensed = step.solver.solve(qp)
    original = step.original_result(condensed)
    assert condensed.success and original.success
    # As if the original's scales were a thousand times smaller: its check rejects.
    small = original.residuals._replace(dual_scale=original.residuals.dual_scale * 1e-3)
    rejected = dataclasses.replace(original, residuals=small,
                                   status=nv.Status.SOLVED_INACCURATE)
    again = step.refined(qp, condensed, rejected)
    assert again.success and "solved again at tol" in again.info["refined"]
    assert again.tol == ctrl.solver.options.tol  # judged at the controller's tol
    assert again.iterations >= rejected.iterations and again.solve_time > rejected.solve_time
    # Nothing to gain where the original's scales are all the larger: kept as it was.
    r = original.residuals
    larger = dataclasses.replace(rejected, residuals=r._replace(
        primal_scale=r.primal_scale * 1e3, dual_scale=r.dual_scale * 1e3,
        gap_scale=r.gap_scale * 1e3, sign_scale=r.sign_scale * 1e3))
    assert step.refined(qp, condensed, larger) is larger
