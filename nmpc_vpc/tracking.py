"""Planar trajectory tracking: the problem nmpc-vpc started from (docs/formulation.md §2-§3).

A vehicle with a pose ``(x, y, heading)`` tracks a reference curve in time. The problem is
given by :class:`TrackingSettings` (what :class:`~nmpc_vpc.ControllerOptions` resolves to
for a model and a reference). The ``"rti"`` formulation solves it as an instance of the
general :class:`~nmpc_vpc.Problem`, which :func:`tracking_problem` states: the reference
samples are the stage parameters, the cost is least squares on the pose error in the
path frame and on ``u - u_r``, the Riccati terminal weight an expression of the terminal
reference. The error formulations ``"ltv"`` and ``"paper"``
(:mod:`nmpc_vpc.formulations.error`) transcribe the settings themselves.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .formulations.base import StageParameterBlock
from .models import Model
from .models.base import wrap_angle
from .models.error import (
    discretize_linear,
    pose_error_linearization,
    rotation,
    tracking_error,
)
from .problem import Constraint, Parameters, Problem
from .references import Reference

REF_COLUMNS = 5  # x_r, y_r, theta_r, v_r, omega_r (see nmpc_vpc.references)
SDA_ITERATIONS = 12


@dataclass(frozen=True, eq=False)
class TrackingSettings:
    """Everything that defines a planar tracking problem (validated by
    :class:`~nmpc_vpc.ControllerOptions`).

    Bounds are in the formulation's own input: the physical input for ``"ltv"`` and
    ``"rti"``, the error input ``u_e`` of eq. (5) for ``"paper"``. State bounds act on
    the formulation's state: the tracking error for ``"paper"`` / ``"ltv"``, the world
    state for ``"rti"``.
    """

    model: Model
    formulation: str
    N: int
    Nu: int
    dt: float
    Q: np.ndarray
    R: np.ndarray
    Ru: np.ndarray | None = None
    terminal: str | np.ndarray | None = None
    terminal_scale: float = 1.0
    input_lb: np.ndarray = field(default_factory=lambda: np.zeros(0))
    input_ub: np.ndarray = field(default_factory=lambda: np.zeros(0))
    du_lb: np.ndarray = field(default_factory=lambda: np.zeros(0))
    du_ub: np.ndarray = field(default_factory=lambda: np.zeros(0))
    input_rows: tuple[np.ndarray, np.ndarray] | None = None
    state_lb: np.ndarray | None = None
    state_ub: np.ndarray | None = None
    soft_states: bool = True
    soft_penalty: tuple[float, float] = (1e3, 1e2)
    discretization: str = "rk4"

    @property
    def nz(self) -> int:
        """Size of the formulation's state (3 for the error formulations)."""
        return self.model.nx if self.formulation == "rti" else 3

    def key(self) -> str:
        """Hash identifying the problem (for caches of built functions)."""
        h = hashlib.sha256()
        v, w = ca.SX.sym("v"), ca.SX.sym("w")
        flat = str(self.model.reference_input(v, w)) if self.model.flat_input else ""
        h.update(repr((self.model.name, str(self.model.ode), flat, self.formulation, self.N,
                       self.Nu, self.dt, self.terminal_scale, self.soft_states,
                       self.soft_penalty, self.discretization,
                       None if self.terminal is None or isinstance(self.terminal, str)
                       else "matrix", self.terminal if isinstance(self.terminal, str)
                       else None)).encode())
        for arr in (self.Q, self.R, self.Ru, None if isinstance(self.terminal, str)
                    else self.terminal, self.input_lb, self.input_ub, self.du_lb, self.du_ub,
                    self.state_lb, self.state_ub,
                    *(self.input_rows or ())):
            h.update(b"|" if arr is None else np.ascontiguousarray(arr, dtype=float).tobytes())
        return h.hexdigest()[:16]


def sda_riccati(A: Any, B: Any, Q: Any, R: Any, iterations: int = SDA_ITERATIONS) -> Any:
    """Stabilizing solution of the discrete algebraic Riccati equation, symbolically.

    The structured doubling algorithm (Chu, Fan & Lin, 2005) converges quadratically,
    so a fixed, small number of iterations runs inside the compiled build function::

        A+ = A W^-1 A,  G+ = G + A W^-1 G A',  H+ = H + A' H W^-1 A,  W = I + G H

    from ``G = B R^-1 B'``, ``H = Q``; ``H`` tends to ``P`` with
    ``P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q``.
    """
    n = A.shape[0]
    G = B @ ca.solve(R, B.T) if isinstance(R, ca.SX) else B @ ca.DM(np.linalg.inv(R)) @ B.T
    H = ca.SX(Q)
    Ak = A
    eye = ca.SX.eye(n)
    for _ in range(iterations):
        Winv = ca.inv(eye + G @ H)
        Ak, G, H = Ak @ Winv @ Ak, G + Ak @ Winv @ G @ Ak.T, H + Ak.T @ H @ Winv @ Ak
        H = 0.5 * (H + H.T)
    return H




def terminal_weight(settings: TrackingSettings, Qe: Any, ref_pose: Any, v_r: Any, w_r: Any
                    ) -> Any:
    """The terminal weight on the tracking error at stage N, or None (§3.6):
    ``"riccati"``, the DARE of the error model linearized at the terminal reference point
    (``Q`` when the reference stops), or a given matrix; times ``terminal_scale``."""
    s = settings
    if s.terminal is None:
        return None
    if isinstance(s.terminal, str):
        lin = pose_error_linearization(s.model)
        Ac, Bc = lin(ref_pose, v_r, w_r)
        Ad, Bd = discretize_linear(Ac, Bc, s.dt, s.discretization)
        P = sda_riccati(Ad, Bd, ca.DM(Qe), s.R)
        # No stabilizing solution when the reference stops: fall back to Q (§3.6).
        P = ca.if_else(ca.fabs(v_r) > 1e-3, P, ca.DM(Qe))
        return s.terminal_scale * P
    return s.terminal_scale * ca.DM(s.terminal)


def reference_block(reference: Reference, N: int, dt: float) -> StageParameterBlock:
    """The reference samples ``(x_r, y_r, theta_r, v_r, omega_r)`` as stage parameters:
    compiled in for a CasADi curve, sampled in Python for any other reference."""
    fn = getattr(reference, "function", None)
    if fn is not None:
        return StageParameterBlock("reference", REF_COLUMNS, np.zeros((N + 1, REF_COLUMNS)),
                                   function=fn)

    def window(times: np.ndarray) -> np.ndarray:
        return reference.sample(times)

    return StageParameterBlock("reference", REF_COLUMNS, np.zeros((N + 1, REF_COLUMNS)),
                               callable=window, vectorized=True)


def reference_plan(model: Model, window: np.ndarray, x: np.ndarray, reference_input: Any
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The linearization plan of a first step: the reference's poses (its heading
    unwrapped along the window, §1.6), the other states zero, the measured state first
    (each angle taken nearest the plan's start), and the reference's inputs."""
    plan = np.zeros((window.shape[0], model.nx))
    plan[:, list(model.pose)] = window[:, :3]
    plan[:, model.pose[2]] = np.unwrap(window[:, 2])
    angles = list(model.angle_states)
    start = np.array(x, dtype=float)
    start[angles] = plan[0, angles] + wrap_angle(start[angles] - plan[0, angles])
    plan[0] = start
    inputs = np.array([np.asarray(reference_input(r[3], r[4]), dtype=float).ravel()
                       for r in window[:-1]])
    return plan, inputs


def tracking_problem(settings: TrackingSettings, reference: Reference,
                     parameters: Sequence[Parameters] = (),
                     constraints: Sequence[Constraint] = (), name: str | None = None
                     ) -> Problem:
    """The planar tracking problem of ``settings`` as a general :class:`Problem`.

    Stage parameters: the group ``"reference"``, the reference sample
    ``(x_r, y_r, theta_r, v_r, omega_r)`` (compiled in for a CasADi curve), then any
    further ``parameters`` the ``constraints`` use (obstacles, say). Stage
    outputs: the state's difference to the reference state (its pose, the other states
    against zero), the pose rotated into the path frame of the reference, angles
    wrapped; and, with ``Ru``, ``u - u_r``. Weights ``Q`` (and ``Ru``); at the terminal
    stage ``Q`` plus the terminal weight on the pose (or the given matrix on the state).
    """
    s = settings
    m = s.model
    nx, nu = m.nx, m.nu
    pose = list(m.pose)
    p = ca.SX.sym("ref", REF_COLUMNS)
    xref = ca.SX.zeros(nx)
    for j, i in enumerate(pose):
        xref[i] = p[j]
    diff = m.x - xref
    e = rotation(p[2]) @ ca.vertcat(*[diff[i] for i in pose])
    state_out = [diff[i] for i in range(nx)]
    for j, i in enumerate(pose):
        state_out[i] = e[j]
    y_state = ca.vertcat(*state_out)
    u_ref = m.reference_input(p[3], p[4])
    names = list(m.state_names)  # the path-frame error in place of the pose
    for j, i in enumerate(pose):
        names[i] = ("x_e", "y_e", "theta_e")[j]
    if s.Ru is not None:
        names += [f"{n} - {n}_r" for n in m.input_names]
    if s.Ru is not None:
        y = ca.vertcat(y_state, m.u - u_ref)
        W = ca.DM(np.block([[s.Q, np.zeros((nx, nu))], [np.zeros((nu, nx)), s.Ru]]))
    else:
        y, W = y_state, ca.DM(s.Q)
    W_N = ca.SX(ca.DM(s.Q))
    if s.terminal is not None:
        Qe = np.asarray(s.Q)[np.ix_(pose, pose)]
        T = terminal_weight(s, Qe, p[0:3], p[3], p[4])
        if isinstance(s.terminal, str):  # on the pose, already in the path frame
            for a, i in enumerate(pose):
                for b, j in enumerate(pose):
                    W_N[i, j] = W_N[i, j] + T[a, b]
        else:
            W_N = W_N + T
    block = reference_block(reference, s.N, s.dt)
    flat = ca.Function("flat", [v := ca.SX.sym("v"), w := ca.SX.sym("w")],
                       [m.reference_input(v, w)])

    def initial_guess(x: np.ndarray, params: np.ndarray, u_prev: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        return reference_plan(m, params[:, :REF_COLUMNS], x,
                              lambda v_r, w_r: np.asarray(flat(v_r, w_r)).ravel())

    from .limits import Bounds

    state_bounds = None if s.state_lb is None and s.state_ub is None else Bounds(
        s.state_lb if s.state_lb is not None else -np.inf,
        s.state_ub if s.state_ub is not None else np.inf)
    return Problem(
        m, s.N, dt=s.dt, control_horizon=s.Nu, outputs=y, weights=W,
        terminal_outputs=y_state, terminal_weights=W_N, increment_weights=s.R,
        angle_outputs=m.angle_states, terminal_angle_outputs=m.angle_states,
        output_names=names, input_bounds=Bounds(s.input_lb, s.input_ub),
        increment_bounds=Bounds(s.du_lb, s.du_ub), state_bounds=state_bounds,
        soft_state_bounds=s.soft_states, soft_penalty=s.soft_penalty,
        parameters=[Parameters(p, function=block.function if block.function is not None
                               else block.callable, name="reference",
                               vectorized=block.vectorized), *parameters],
        constraints=tuple(constraints), input_reference=u_ref,
        discretization=s.discretization, name=name or f"{m.name}-tracking",
        report=tracking_error(ca.vertcat(*[m.x[i] for i in pose]), p[0:3]),
        initial_guess=initial_guess)
