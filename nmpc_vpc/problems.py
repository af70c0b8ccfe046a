"""Problems stated with :class:`~nmpc_vpc.Problem`: the built-in benchmark problems.

Each function returns a problem; :mod:`nmpc_vpc.scenarios` puts them in closed-loop
experiments. They are also examples of the problem statement (docs/formulation.md §11):

- :func:`cartpole_swingup`: acados' getting-started swing-up, an unstable nonlinear
  system driven to a setpoint;
- :func:`robot_among_obstacles`: the paper's robot tracking the figure 8 around circular
  obstacles, their centres stage parameters (one of them moving), the distance
  constraints soft (§11.6);
- :func:`quadrotor_circle`: a 12-state quadrotor flying a circle given as a CasADi
  expression of time (compiled into the controller), with state bounds on its attitude.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import ModelError
from .limits import Bounds
from .models import Model, cartpole, differential_drive, quadrotor
from .problem import Constraint, Parameters, Problem
from .references import Reference, figure8
from .settings import ControllerOptions
from .tracking import tracking_problem


def cartpole_swingup(horizon: int = 20, dt: float = 0.05, model: Model | None = None
                     ) -> Problem:
    """Swing a hanging pole up and hold it, the cart back at the origin.

    acados' getting-started problem: outputs ``y = (x, F)``, ``Q = 2 diag(1e3, 1e3,
    1e-2, 1e-2)``, ``R = 2 diag(1e-2)``, the stage weights times ``dt`` (acados scales
    its stage costs by the step), terminal weight ``Q`` on the state, ``|F| <= 80 N``,
    setpoint 0 (the pole upright). The pole angle is an angle output (wrapped).
    """
    m = cartpole() if model is None else model
    Q = 2.0 * np.diag([1e3, 1e3, 1e-2, 1e-2])
    R = 2.0 * np.diag([1e-2])
    W = dt * np.block([[Q, np.zeros((4, 1))], [np.zeros((1, 4)), R]])
    return Problem(m, horizon, dt=dt, outputs=ca.vertcat(m.x, m.u), weights=W,
                   terminal_outputs=m.x, terminal_weights=Q, angle_outputs=(1,),
                   terminal_angle_outputs=(1,), output_names=(*m.state_names, *m.input_names),
                   name="cartpole-swingup")


@dataclass(frozen=True)
class Obstacle:
    """A disc the robot must keep out of.

    Attributes
    ----------
    centre : (float, float)
        Its centre in metres (where it is at ``t = 0`` when it moves).
    radius : float
        Its radius plus the robot's, metres: the least distance of the robot's centre.
    velocity : (float, float)
        Amplitude of a back-and-forth motion, metres: the centre moves as
        ``centre + velocity sin(frequency (t - phase))`` (zero: it stands still).
    frequency, phase : float
        Of that motion (rad/s, s).
    """

    centre: tuple[float, float]
    radius: float = 0.25
    velocity: tuple[float, float] = (0.0, 0.0)
    frequency: float = 0.0
    phase: float = 0.0

    def position(self, t: ca.SX) -> ca.SX:
        """The centre at time ``t`` (a CasADi expression)."""
        swing = ca.sin(self.frequency * (t - self.phase))
        return ca.vertcat(self.centre[0] + self.velocity[0] * swing,
                          self.centre[1] + self.velocity[1] * swing)

    def at(self, t: np.ndarray) -> np.ndarray:
        """The centre at the times ``t`` (numpy), ``(len(t), 2)``."""
        swing = np.sin(self.frequency * (np.asarray(t, dtype=float) - self.phase))
        return np.column_stack([self.centre[0] + self.velocity[0] * swing,
                                self.centre[1] + self.velocity[1] * swing])


def figure8_obstacles(reference: Reference | None = None) -> tuple[Obstacle, ...]:
    """Two obstacles on the paper's figure 8: one standing on the path where the
    reference is at ``t = 12 s``, one swinging across it (+-0.4 m, period 42 s) where
    the reference is at ``t = 35 s``."""
    ref = figure8() if reference is None else reference
    a, b = (tuple(ref.sample(np.array([t]))[0, :2].tolist()) for t in (12.0, 35.0))
    return (Obstacle(a), Obstacle(b, velocity=(0.0, 0.4), frequency=0.15, phase=35.0))


#: The tracking weights of the obstacle problem: our tuning of the paper presets
#: (:data:`nmpc_vpc.scenarios.TUNED`), without the increment limits (docs §11.6).
OBSTACLE_TRACKING = {"Q": [10.0, 100.0, 1.0], "R": 1.0, "terminal_cost": "riccati",
                     "terminal_scale": 3.0, "dt": 0.1}
#: The distance constraints' slack penalty (quadratic, linear), on squared metres.
OBSTACLE_PENALTY = (1e5, 1e4)


def robot_among_obstacles(horizon: int = 20, obstacles: Sequence[Obstacle] | None = None,
                          reference: Reference | None = None, model: Model | None = None,
                          penalty: tuple[float, float] = OBSTACLE_PENALTY,
                          compiled: bool = True) -> Problem:
    """The paper's robot tracking a reference around circular obstacles (§11.6).

    The tracking problem of the ``"rti"`` formulation (:func:`nmpc_vpc.tracking.
    tracking_problem`: the path-frame error, the Riccati terminal cost) with
    ``N = Nu = horizon``, plus, per obstacle, the soft constraint
    ``|p - c|^2 >= radius^2`` on the robot's position ``p``, a path constraint (stages
    ``1..N-1``; the state at stage 0 is measured). The centres ``c`` are the
    stage-parameter group ``"obstacles"``: with ``compiled``, each obstacle's
    :meth:`Obstacle.position` as a function of time compiled into the controller;
    otherwise values (the centres at ``t = 0``) that ``NMPC.set_parameters(centres,
    name="obstacles")`` changes before any step (``(2 n,)`` or one row per stage).
    """
    m = differential_drive() if model is None else model
    ref = figure8() if reference is None else reference
    obs = figure8_obstacles(ref) if obstacles is None else tuple(obstacles)
    if not obs:
        raise ModelError("robot_among_obstacles needs at least one Obstacle.")
    if m.pose is None:
        raise ModelError(f"model {m.name!r} has no pose: the obstacles constrain its "
                         "position.")
    options = ControllerOptions(formulation="rti", horizon=horizon, control_horizon=horizon,
                                **OBSTACLE_TRACKING)
    settings = options.resolve(m, ref)
    t = ca.SX.sym("t")
    centres = ca.SX.sym("c", 2 * len(obs))
    if compiled:
        group = Parameters(centres, function=ca.Function(
            "obstacles_of_t", [t], [ca.vertcat(*[o.position(t) for o in obs])]),
            name="obstacles")
    else:
        group = Parameters(centres, values=np.concatenate([o.at([0.0])[0] for o in obs]),
                           name="obstacles")
    px, py = m.x[m.pose[0]], m.x[m.pose[1]]
    constraints = [
        Constraint((px - centres[2 * i]) ** 2 + (py - centres[2 * i + 1]) ** 2,
                   lower=o.radius ** 2, soft=True, penalty=penalty, name=f"obstacle{i}")
        for i, o in enumerate(obs)]
    return tracking_problem(settings, ref, [group], constraints, name="robot-among-obstacles")


def circle_in_air(radius: float = 1.0, height: float = 1.0, omega: float = 0.5):
    """The quadrotor's reference: a horizontal circle at ``height``, its position and
    velocity as CasADi expressions of a time symbol; returns ``(t, position,
    velocity)``."""
    t = ca.SX.sym("t")
    pos = ca.vertcat(radius * ca.cos(omega * t), radius * ca.sin(omega * t), height)
    vel = ca.vertcat(-radius * omega * ca.sin(omega * t), radius * omega * ca.cos(omega * t),
                     0)
    return t, pos, vel


def quadrotor_circle(horizon: int = 20, dt: float = 0.05, tilt_max: float = 0.35,
                     model: Model | None = None) -> Problem:
    """A quadrotor flying a circle of 1 m radius at 1 m height (0.5 m/s).

    Outputs: position, attitude, velocity, body rates and the thrusts' deviation from
    hover; the reference is the circle's position and velocity (zero attitude, rates
    and deviation), a CasADi expression of time compiled into the controller. Hard state
    bounds keep roll and pitch within ``tilt_max`` (and the vehicle above the ground);
    thrusts within ``[0, thrust_max]``.
    """
    m = quadrotor() if model is None else model
    hover = m.params.get("hover_thrust", 0.0)
    t, pos, vel = circle_in_air()
    y = ca.vertcat(m.x[0:3], m.x[3:6], m.x[6:9], m.x[9:12], m.u - hover)
    y_ref = ca.vertcat(pos, ca.DM.zeros(3), vel, ca.DM.zeros(3), ca.DM.zeros(4))
    w = np.concatenate([[20.0] * 3, [1.0, 1.0, 2.0], [1.0] * 3, [0.1] * 3, [0.05] * 4])
    lo = np.full(12, -np.inf)
    hi = np.full(12, np.inf)
    lo[2] = 0.0
    lo[3:5], hi[3:5] = -tilt_max, tilt_max
    return Problem(m, horizon, dt=dt, outputs=y, weights=dt * w, reference=y_ref, time=t,
                   terminal_outputs=m.x, terminal_weights=w[:12],
                   terminal_reference=ca.vertcat(pos, ca.DM.zeros(3), vel, ca.DM.zeros(3)),
                   angle_outputs=(5,), terminal_angle_outputs=(5,),
                   state_bounds=Bounds(lo, hi), input_reference=ca.DM([hover] * 4),
                   output_names=(*m.state_names, *(f"{n} - hover" for n in m.input_names)),
                   name="quadrotor-circle")
