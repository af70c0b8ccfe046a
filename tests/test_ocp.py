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
    qp.check()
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
    qp.check()
    qp.lbu[1, 0], qp.ubu[1, 0] = 1.0, 0.0
    with pytest.raises(ValueError, match=r"OcpQP.lbu\[1, 0\] exceeds ubu"):
        qp.check()
    qp = OcpQP.zeros(3, 2, 1, 1)
    qp.A[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match=r"OcpQP.A\[2, 1, 0\] is not finite"):
        qp.check()
