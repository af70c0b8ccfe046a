"""Benchmark systems beyond vehicles: a cart-pole and a quadrotor.

Both are continuous ODEs, discretized by the controller; neither has a pose, so they
are controlled through a :class:`nmpc_vpc.Problem` (docs/formulation.md §11).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import ModelError
from .base import Model


def cartpole(cart_mass: float = 1.0, pole_mass: float = 0.1, length: float = 0.8,
             gravity: float = 9.81, force_max: float = 80.0) -> Model:
    """A pole on a cart, pushed by a horizontal force (acados' getting-started model).

    States ``(p [m], theta [rad], v [m/s], omega [rad/s])``: cart position, pole angle
    from upright (``theta = 0`` up, ``pi`` hanging), their rates. Input ``F [N]``,
    ``|F| <= force_max``. With ``M`` the cart's mass, ``m`` the pole's (a point mass at
    ``length``), ``D = M + m - m cos^2 theta``::

        v'     = (-m l sin(theta) omega^2 + m g cos(theta) sin(theta) + F) / D
        omega' = (-m l cos(theta) sin(theta) omega^2 + F cos(theta)
                  + (M + m) g sin(theta)) / (l D)

    Parameters
    ----------
    cart_mass, pole_mass : float
        ``M`` and ``m`` in kg.
    length : float
        ``l`` in metres.
    gravity : float
        ``g`` in m/s^2.
    force_max : float
        Limit on ``|F|`` in N.
    """
    for name, value in (("cart_mass", cart_mass), ("pole_mass", pole_mass),
                        ("length", length), ("force_max", force_max)):
        if not value > 0:
            raise ModelError(f"{name} = {value!r}: it must be positive.")
    M, m, L, g = cart_mass, pole_mass, length, gravity
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    theta, v, omega = x[1], x[2], x[3]
    c, s = ca.cos(theta), ca.sin(theta)
    D = M + m - m * c**2
    ode = ca.vertcat(v, omega, (-m * L * s * omega**2 + m * g * c * s + u[0]) / D,
                     (-m * L * c * s * omega**2 + u[0] * c + (M + m) * g * s) / (L * D))
    return Model(
        "cartpole", x, u, ode, state_names=("p", "theta", "v", "omega"),
        input_names=("F",), state_units=("m", "rad", "m/s", "rad/s"), input_units=("N",),
        input_lb=[-force_max], input_ub=[force_max], angle_states=(1,),
        params={"cart_mass": M, "pole_mass": m, "length": L, "gravity": g,
                "force_max": force_max},
    )


def quadrotor(mass: float = 1.0, arm: float = 0.25,
              inertia: tuple[float, float, float] = (0.0123, 0.0123, 0.0224),
              drag: float = 0.01, gravity: float = 9.81, thrust_max: float = 6.0) -> Model:
    """A quadrotor in "+" configuration, driven by its four rotor thrusts (12 states).

    States: position ``p = (x, y, z)`` [m], Euler angles ``(phi, theta, psi)`` [rad]
    (roll, pitch, yaw; ``R = Rz(psi) Ry(theta) Rx(phi)``), world velocity ``v`` [m/s],
    body rates ``w`` [rad/s]. Inputs: the thrusts ``f_1..f_4`` [N] of the rotors on the
    body's +x, +y, -x, -y arms, ``0 <= f_i <= thrust_max``; rotors 1 and 3 spin one way,
    2 and 4 the other (yaw torque ``drag (f1 - f2 + f3 - f4)``)::

        p' = v,  v' = R (0, 0, sum f) / mass - (0, 0, g),
        (phi, theta, psi)' = T(phi, theta) w,  J w' = tau - w x J w,
        tau = (arm (f2 - f4), arm (f3 - f1), drag (f1 - f2 + f3 - f4))

    Hover: every thrust ``mass g / 4``. The yaw is an angle state (wrapped); roll and
    pitch are not (keep them away from +-pi/2 with state bounds, where ``T`` is
    singular).
    """
    for name, value in (("mass", mass), ("arm", arm), ("thrust_max", thrust_max)):
        if not value > 0:
            raise ModelError(f"{name} = {value!r}: it must be positive.")
    J = np.asarray(inertia, dtype=float)
    if J.shape != (3,) or not (J > 0).all():
        raise ModelError(f"inertia = {inertia!r}: give three positive principal moments "
                         "(kg m^2).")
    if 4 * thrust_max <= mass * gravity:
        raise ModelError(f"thrust_max = {thrust_max} N cannot lift {mass} kg: four rotors "
                         f"give at most {4 * thrust_max} N < {mass * gravity:.3g} N.")
    x = ca.SX.sym("x", 12)
    u = ca.SX.sym("u", 4)
    phi, theta, psi = x[3], x[4], x[5]
    v, w = x[6:9], x[9:12]
    cf, sf, ct, st, cp, sp = (ca.cos(phi), ca.sin(phi), ca.cos(theta), ca.sin(theta),
                              ca.cos(psi), ca.sin(psi))
    R = ca.vertcat(ca.horzcat(cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
                   ca.horzcat(sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
                   ca.horzcat(-st, ct * sf, ct * cf))
    T = ca.vertcat(ca.horzcat(1, sf * st / ct, cf * st / ct),
                   ca.horzcat(0, cf, -sf),
                   ca.horzcat(0, sf / ct, cf / ct))
    thrust = ca.sum1(u)
    tau = ca.vertcat(arm * (u[1] - u[3]), arm * (u[2] - u[0]),
                     drag * (u[0] - u[1] + u[2] - u[3]))
    Jw = ca.DM(J) * w
    ode = ca.vertcat(v, T @ w, R @ ca.vertcat(0, 0, thrust) / mass - ca.vertcat(0, 0, gravity),
                     (tau - ca.cross(w, Jw)) / ca.DM(J))
    return Model(
        "quadrotor", x, u, ode,
        state_names=("x", "y", "z", "phi", "theta", "psi", "vx", "vy", "vz", "wx", "wy",
                     "wz"),
        input_names=("f1", "f2", "f3", "f4"),
        state_units=("m",) * 3 + ("rad",) * 3 + ("m/s",) * 3 + ("rad/s",) * 3,
        input_units=("N",) * 4, input_lb=[0.0] * 4, input_ub=[thrust_max] * 4,
        angle_states=(5,),
        params={"mass": mass, "arm": arm, "inertia": tuple(J.tolist()), "drag": drag,
                "gravity": gravity, "thrust_max": thrust_max,
                "hover_thrust": mass * gravity / 4},
    )
