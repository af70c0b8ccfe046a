"""The built-in vehicles: the paper's differential-drive robot and a kinematic bicycle.

States ``(x [m], y [m], theta [rad])`` for both; the heading is an angle state.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import ModelError
from .base import Model


def _unicycle_exact_step(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Closed-form solution of the unicycle over ``dt`` with constant ``(v, omega)``."""
    px, py, th = x
    v, om = u
    if abs(om) > 1e-9:
        th1 = th + om * dt
        return np.array([px + v / om * (np.sin(th1) - np.sin(th)),
                         py - v / om * (np.cos(th1) - np.cos(th)), th1])
    # Second-order expansion in omega, exact in the limit.
    c, s = np.cos(th + 0.5 * om * dt), np.sin(th + 0.5 * om * dt)
    return np.array([px + v * dt * c, py + v * dt * s, th + om * dt])


def differential_drive(
    track: float = 0.3,
    v_max: float = 0.5,
    omega_max: float = 1.0,
    wheel_speed_max: float | None = None,
) -> Model:
    """The paper's two-wheel differential-drive robot (§1.2).

    Inputs ``(v [m/s], omega [rad/s])`` with ``v = (v_R + v_L)/2`` and
    ``omega = (v_R - v_L)/l_f``, the standard right-hand convention (the paper prints
    ``v_L - v_R``). Wheel speeds ``v_R = v + omega l_f/2``, ``v_L = v - omega l_f/2`` are
    linear in the inputs, so their limits are the rows ``C u <= d`` of ``input_rows``.

    Parameters
    ----------
    track : float
        Wheel track ``l_f`` in metres (the paper gives none; 0.3 m is ours).
    v_max, omega_max : float
        Symmetric limits on ``|v|`` and ``|omega|`` (§9.1 preset values).
    wheel_speed_max : float, optional
        Limit on ``|v_L|`` and ``|v_R|`` in m/s (None: no wheel-speed rows).
    """
    if track <= 0:
        raise ModelError(f"track = {track}: the wheel track must be positive (metres).")
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    ode = ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1])
    rows = names = None
    if wheel_speed_max is not None:
        half = track / 2.0
        # +-v_R <= w and +-v_L <= w
        C = np.array([[1.0, half], [-1.0, -half], [1.0, -half], [-1.0, half]])
        rows = (C, np.full(4, float(wheel_speed_max)))
        names = ("v_R <= max", "-v_R <= max", "v_L <= max", "-v_L <= max")
    return Model(
        "differential_drive", x, u, ode,
        state_names=("x", "y", "theta"), input_names=("v", "omega"),
        state_units=("m", "m", "rad"), input_units=("m/s", "rad/s"),
        input_lb=[-v_max, -omega_max], input_ub=[v_max, omega_max],
        input_rows=rows, input_row_names=names, angle_states=(2,), pose=(0, 1, 2),
        flat_input=lambda v_r, omega_r: [v_r, omega_r],
        exact_step=_unicycle_exact_step,
        params={"track": track, "v_max": v_max, "omega_max": omega_max,
                "wheel_speed_max": wheel_speed_max},
    )


def kinematic_bicycle(
    wheelbase: float = 2.7,
    v_min: float = 0.0,
    v_max: float = 10.0,
    steer_max: float = 0.5,
) -> Model:
    """Kinematic bicycle, rear-axle reference: a car-like model (docs/formulation.md §1.3;
    it stands in for CarSim, §9.4).

    ``x' = v cos(theta)``, ``y' = v sin(theta)``, ``theta' = v tan(delta) / L``, inputs
    ``(v [m/s], delta [rad])``. The flat input of a curve with speed ``v_r`` and turn
    rate ``omega_r`` is ``(v_r, atan(L omega_r / v_r))``.

    Parameters
    ----------
    wheelbase : float
        ``L`` in metres.
    v_min, v_max : float
        Speed limits.
    steer_max : float
        Limit on ``|delta|`` in radians.
    """
    if wheelbase <= 0:
        raise ModelError(f"wheelbase = {wheelbase}: it must be positive (metres).")
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    ode = ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[0] * ca.tan(u[1]) / wheelbase)
    return Model(
        "kinematic_bicycle", x, u, ode,
        state_names=("x", "y", "theta"), input_names=("v", "delta"),
        state_units=("m", "m", "rad"), input_units=("m/s", "rad"),
        input_lb=[v_min, -steer_max], input_ub=[v_max, steer_max],
        angle_states=(2,), pose=(0, 1, 2),
        flat_input=lambda v_r, omega_r: [v_r, ca.atan2(wheelbase * omega_r, v_r)],
        params={"wheelbase": wheelbase, "v_min": v_min, "v_max": v_max,
                "steer_max": steer_max},
    )
