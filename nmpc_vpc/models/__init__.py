"""Dynamic models in CasADi: the paper's robot, a kinematic bicycle, a cart-pole, a
quadrotor, your own."""

from .base import DISCRETIZATIONS, Model, integrate, wrap_angle
from .error import (
    discretize_linear,
    pose_error_linearization,
    rotation,
    tracking_error,
    unicycle_error_dynamics,
    unicycle_error_linearization,
)
from .robots import differential_drive, kinematic_bicycle
from .systems import cartpole, quadrotor

__all__ = [
    "DISCRETIZATIONS",
    "Model",
    "cartpole",
    "differential_drive",
    "discretize_linear",
    "integrate",
    "kinematic_bicycle",
    "pose_error_linearization",
    "quadrotor",
    "rotation",
    "tracking_error",
    "unicycle_error_dynamics",
    "unicycle_error_linearization",
    "wrap_angle",
]
