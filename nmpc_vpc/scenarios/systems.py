"""Scenarios of general problems: the cart-pole swing-up, the robot among obstacles, the
quadrotor circle (their problems: :mod:`nmpc_vpc.problems`, docs/formulation.md §11.6)."""

from __future__ import annotations

import numpy as np

from ..models import cartpole, differential_drive, quadrotor
from ..problems import (
    cartpole_swingup,
    figure8_obstacles,
    quadrotor_circle,
    robot_among_obstacles,
)
from ..references import figure8
from .base import Scenario


def cartpole_scenario(horizon: int = 20, duration: float = 4.0) -> Scenario:
    """acados' getting-started swing-up: the pole hanging at rest (``theta = pi``), the
    cart at 0; the pole is up when it stays within 0.1 rad of upright (the band)."""
    model = cartpole()
    return Scenario(
        "cartpole", model, None, np.array([0.0, np.pi, 0.0, 0.0]), duration, dt=0.05,
        transient=1.0, problem=cartpole_swingup(horizon, 0.05, model), band={1: 0.1},
        description="cart-pole swing-up (acados' getting-started problem), N = "
                    f"{horizon}, dt = 0.05 s, |F| <= 80 N")


def obstacles_scenario(horizon: int = 20, duration: float = 50.0) -> Scenario:
    """The paper's robot on the figure 8 past two obstacles, one of them moving (§11.6)."""
    model, ref = differential_drive(), figure8()
    obstacles = figure8_obstacles(ref)
    return Scenario(
        "obstacles", model, ref, np.array([0.3, 0.0, 0.7]), duration, dt=0.1,
        transient=10.0, tuning="tuned",
        problem=robot_among_obstacles(horizon, obstacles, ref, model),
        obstacles=obstacles,
        description="the paper's robot on the figure 8 around two obstacles (one moving), "
                    f"soft distance constraints, N = Nu = {horizon}")


def quadrotor_scenario(horizon: int = 10, duration: float = 15.0) -> Scenario:
    """A quadrotor taking off from the ground to fly a circle of 1 m at 1 m height,
    roll and pitch within 0.35 rad; the band: within 5 cm of the circle."""
    model = quadrotor()
    return Scenario(
        "quadrotor", model, None, np.zeros(12), duration, dt=0.1, transient=5.0,
        problem=quadrotor_circle(horizon, 0.1, model=model), band={0: 0.05, 1: 0.05, 2: 0.05},
        description=f"12-state quadrotor on a circle, tilt <= 0.35 rad, N = {horizon}")
