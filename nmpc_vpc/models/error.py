"""Tracking error of a planar vehicle and its dynamics (docs/formulation.md §2).

The error of a pose ``X = (x, y, theta)`` against a reference pose ``X_r`` is expressed
in the robot frame, eq. (3)::

    X_e = R(theta) (X_r - X),   R = [[cos, sin, 0], [-sin, cos, 0], [0, 0, 1]]

with the heading error wrapped to (-pi, pi]. For the unicycle its exact dynamics are
eq. (4) / the affine form (6), and their linearization about ``X_e = 0, u_e = 0`` is
eq. (7). :func:`pose_error_linearization` derives the same linearization with CasADi
for any planar model (the bicycle, a user's vehicle), in terms of the deviation
``u - u_r`` of the physical input.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..errors import ModelError
from .base import Model, wrap_angle


def rotation(theta: Any) -> Any:
    """``R(theta)`` of eq. (3) (CasADi)."""
    c, s = ca.cos(theta), ca.sin(theta)
    return ca.vertcat(ca.horzcat(c, s, 0), ca.horzcat(-s, c, 0), ca.horzcat(0, 0, 1))


def tracking_error(pose: Any, ref_pose: Any) -> Any:
    """Eq. (3): the error ``X_e`` of ``pose`` against ``ref_pose``, heading wrapped.

    Works on CasADi expressions and on numpy arrays of shape (3,) or (K, 3).
    """
    if isinstance(pose, (ca.SX, ca.MX, ca.DM)) or isinstance(ref_pose, (ca.SX, ca.MX, ca.DM)):
        d = ref_pose - pose
        e = rotation(pose[2]) @ d
        return ca.vertcat(e[0], e[1], wrap_angle(d[2]))
    pose, ref_pose = np.asarray(pose, dtype=float), np.asarray(ref_pose, dtype=float)
    d = ref_pose - pose
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1],
                     wrap_angle(d[..., 2])], axis=-1)


def unicycle_error_dynamics() -> ca.Function:
    """Eq. (6), exact: ``X_e' = f(X_e) + g(X_e) u_e`` with parameters ``v_r, omega_r``.

    ``u_e = (v_r cos(theta_e) - v, omega_r - omega)`` (eq. 5).
    """
    e = ca.SX.sym("X_e", 3)
    ue = ca.SX.sym("u_e", 2)
    v_r, w_r = ca.SX.sym("v_r"), ca.SX.sym("omega_r")
    f = ca.vertcat(w_r * e[1], -w_r * e[0] + v_r * ca.sin(e[2]), 0)
    g = ca.vertcat(ca.horzcat(1, -e[1]), ca.horzcat(0, e[0]), ca.horzcat(0, 1))
    return ca.Function("error_dynamics", [e, ue, v_r, w_r], [f + g @ ue],
                       ["X_e", "u_e", "v_r", "omega_r"], ["X_e_dot"])


def unicycle_error_linearization(v_r: Any, omega_r: Any) -> tuple[Any, Any]:
    """Eq. (7): ``A = [[0, w_r, 0], [-w_r, 0, v_r], [0, 0, 0]]``, ``B = [[1, 0], [0, 0], [0, 1]]``.

    ``B`` acts on ``u_e``; on the physical deviation ``u - u_r`` it is ``-B``.
    """
    A = ca.vertcat(ca.horzcat(0, omega_r, 0), ca.horzcat(-omega_r, 0, v_r), ca.horzcat(0, 0, 0))
    B = ca.DM([[1, 0], [0, 0], [0, 1]])
    return A, B


def pose_error_linearization(model: Model) -> ca.Function:
    """CasADi-derived linearization of the tracking error dynamics of ``model``.

    Returns a Function ``(ref_pose, v_r, omega_r) -> (A, B)``: the continuous-time
    Jacobians of ``X_e'`` with respect to ``X_e`` and to ``u - u_r`` at ``X_e = 0``,
    ``u = u_r(v_r, omega_r)``. The reference moves as a unicycle along its curve
    (``X_r' = (v_r cos theta_r, v_r sin theta_r, omega_r)``). For the differential drive
    this is eq. (7) with ``B -> -B`` (tested).
    """
    if model.pose is None or model.nx != 3:
        raise ModelError(f"model {model.name!r} is not a planar pose model with state "
                         "(x, y, theta): the tracking-error linearization needs pose=(0, 1, 2) "
                         "and three states.")
    ix, iy, ith = model.pose
    e = ca.SX.sym("X_e", 3)
    du = ca.SX.sym("du", model.nu)
    ref = ca.SX.sym("ref_pose", 3)
    v_r, w_r = ca.SX.sym("v_r"), ca.SX.sym("omega_r")
    # Invert eq. (3): theta = theta_r - theta_e, (x, y) = (x_r, y_r) - R(theta)' e_xy.
    theta = ref[2] - e[2]
    Rt = rotation(theta).T
    pos = ref[:2] - (Rt @ ca.vertcat(e[0], e[1], 0))[:2]
    state = ca.SX.zeros(3)
    state[ix], state[iy], state[ith] = pos[0], pos[1], theta
    u = model.reference_input(v_r, w_r) + du
    xdot = model.f(state, u)
    ref_dot = ca.vertcat(v_r * ca.cos(ref[2]), v_r * ca.sin(ref[2]), w_r)
    # d/dt X_e(X, X_r) = dX_e/dX X' + dX_e/dX_r X_r'
    X, Xr = ca.SX.sym("X", 3), ca.SX.sym("Xr", 3)
    err = tracking_error(X, Xr)
    jacobians = ca.Function("error_jacobians", [X, Xr],
                            [ca.jacobian(err, X), ca.jacobian(err, Xr)])
    jX, jXr = jacobians(state, ref)
    edot = jX @ xdot + jXr @ ref_dot
    at, zero = ca.vertcat(e, du), ca.DM.zeros(3 + model.nu)
    A = ca.substitute(ca.jacobian(edot, e), at, zero)
    B = ca.substitute(ca.jacobian(edot, du), at, zero)
    return ca.Function(f"{model.name}_error_linearization", [ref, v_r, w_r],
                       [ca.densify(ca.simplify(A)), ca.densify(ca.simplify(B))],
                       ["ref_pose", "v_r", "omega_r"], ["A", "B"])


def discretize_linear(A: Any, B: Any, dt: float, method: str = "rk4") -> tuple[Any, Any]:
    """Discretize ``e' = A e + B w`` (``w`` held over ``dt``) as RK4 or Euler does.

    RK4 on a linear system gives the fourth-order Taylor series of the matrix
    exponential: ``A_d = sum_{k<=4} (dt A)^k / k!``, ``B_d = dt sum_{k<=3} (dt A)^k /
    (k+1)! B``; Euler gives ``I + dt A`` and ``dt B``.
    """
    n = A.shape[0]
    eye = ca.DM.eye(n)
    if method == "euler":
        return eye + dt * A, dt * B
    if method != "rk4":
        raise ModelError(f"discretization {method!r} is unknown; use 'rk4' or 'euler'.")
    M = dt * A
    Ad, term, Bsum = eye, eye, eye
    for k in range(1, 5):
        term = term @ M / k
        Ad = Ad + term
        if k <= 3:
            Bsum = Bsum + term / (k + 1)
    return Ad, dt * Bsum @ B
