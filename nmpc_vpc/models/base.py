"""A dynamic model as CasADi expressions, and its discretization.

A :class:`Model` is ``x' = f(x, u, p)`` (or a discrete map ``x+ = F(x, u, p)``) with
named states and inputs, parameters ``p`` with default values, default input limits,
and (for planar vehicles) the indices of the pose ``(x, y, heading)`` and a *flat input
map* ``(v_r, omega_r) -> u_r`` that turns a reference curve's speed and turn rate into
the model's reference input. The built-in robots are models like any other; a user's
own CasADi model plugs in the same way (see :func:`Model.__init__`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ..errors import ModelError

DISCRETIZATIONS = ("rk4", "euler")


def _names(names: Sequence[str] | None, size: int, prefix: str, what: str) -> tuple[str, ...]:
    if names is None:
        return tuple(f"{prefix}{i}" for i in range(size))
    names = tuple(names)
    if len(names) != size:
        raise ModelError(f"{what} has {len(names)} entries but the model has {size}: give one "
                         f"name per {prefix.rstrip('_') or 'entry'}.")
    return names


def _limits(value: Any, size: int, fill: float, what: str) -> np.ndarray:
    if value is None:
        return np.full(size, fill)
    arr = np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy() \
        if np.ndim(value) == 0 else np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ModelError(f"{what} has shape {arr.shape}; it must have {size} entries, one per "
                         "input.")
    if np.isnan(arr).any():
        raise ModelError(f"{what}[{int(np.flatnonzero(np.isnan(arr))[0])}] is NaN; use +-inf "
                         "for no limit.")
    return arr


@dataclass(frozen=True, eq=False)
class Model:
    """A dynamic model in CasADi: ``x' = f(x, u, p)``, or ``x+ = F(x, u, p)`` when
    ``discrete``.

    Parameters
    ----------
    name : str
        Short name (used in file names and reports).
    x, u : casadi.SX
        Column vectors of pure symbols: the state and the input.
    ode : casadi.SX
        ``f(x, u, p)`` (``F(x, u, p)`` when ``discrete``), same length as ``x``,
        depending on ``x``, ``u`` and ``p`` only.
    state_names, input_names : sequence of str, optional
        Names (default ``x0, x1, ...`` / ``u0, u1, ...``).
    state_units, input_units : sequence of str, optional
        Units, for plots and documentation.
    input_lb, input_ub : array_like, optional
        Default input limits (``-inf`` / ``+inf`` when absent).
    input_rows : (C, d), optional
        Extra linear input limits ``C u <= d`` (the wheel speeds of a differential drive).
    input_row_names : sequence of str, optional
        One name per row of ``C``.
    angle_states : sequence of int
        States that are angles: differences of them are wrapped to (-pi, pi].
    pose : (int, int, int) or None
        Indices of the position and heading for planar vehicles; enables tracking of
        curve references, the tracking error of eq. (3) (docs/formulation.md §2.1), and
        the ``"ltv"`` formulation and Riccati terminal cost.
    flat_input : callable, optional
        ``(v_r, omega_r) -> u_r`` as CasADi expressions: the input that makes the model
        follow a curve with speed ``v_r`` and turn rate ``omega_r``.
    exact_step : callable, optional
        ``(x, u, T) -> x_next`` in closed form (numpy), used by the simulator's exact plant.
    params : dict
        Physical parameters, for reports.
    p : casadi.SX, optional
        A column of pure symbols: parameters the dynamics depend on (a mass, a wind),
        settable per stage of the horizon (see :class:`nmpc_vpc.Problem`).
    p_default : array_like, optional
        Their default values (zeros when not given).
    discrete : bool
        ``ode`` is the one-step map ``x+ = F(x, u, p)`` over ``dt`` (not a derivative).
    dt : float, optional
        The sampling period of a discrete model (required then; unused otherwise).

    Raises
    ------
    ModelError
        Malformed symbols or dimensions, or an ODE with free symbols.
    """

    name: str
    x: ca.SX
    u: ca.SX
    ode: ca.SX
    state_names: Sequence[str] | None = None
    input_names: Sequence[str] | None = None
    state_units: Sequence[str] | None = None
    input_units: Sequence[str] | None = None
    input_lb: Any = None
    input_ub: Any = None
    input_rows: tuple[np.ndarray, np.ndarray] | None = None
    input_row_names: Sequence[str] | None = None
    angle_states: Sequence[int] = ()
    pose: tuple[int, int, int] | None = None
    flat_input: Callable[[Any, Any], Any] | None = None
    exact_step: Callable[[np.ndarray, np.ndarray, float], np.ndarray] | None = None
    params: dict[str, Any] = field(default_factory=dict)
    p: ca.SX | None = None
    p_default: Any = None
    discrete: bool = False
    dt: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        p = ca.SX.sym("p", 0) if self.p is None else self.p
        for sym, what in ((self.x, "x"), (self.u, "u"), (p, "p")):
            if not isinstance(sym, ca.SX) or not (sym.is_column() or sym.numel() == 0) \
                    or not sym.is_valid_input():
                raise ModelError(f"Model.{what} must be a column vector of CasADi SX symbols "
                                 f"(e.g. casadi.SX.sym('{what}', 3)).")
        set_(self, "p", p)
        ode = ca.SX(self.ode)
        what = ("the map x+ = F(x, u, p) needs one entry" if self.discrete
                else "the ODE needs one derivative")
        if ode.shape != self.x.shape:
            raise ModelError(f"Model.ode has shape {ode.shape} but x has {self.x.shape}: "
                             f"{what} per state.")
        free = set(map(str, ca.symvar(ode))) - set(map(str, ca.symvar(ca.vertcat(
            self.x, self.u, p))))
        if free:
            raise ModelError(f"Model.ode depends on symbols {sorted(free)} that are neither "
                             "states, inputs nor parameters: declare them as Model.p (with "
                             "p_default) or substitute their values.")
        set_(self, "ode", ode)
        npar = int(p.numel())
        default = np.zeros(npar) if self.p_default is None else np.asarray(
            self.p_default, dtype=float).ravel()
        if default.shape != (npar,) or not np.isfinite(default).all():
            raise ModelError(f"Model.p_default has shape {default.shape}; give {npar} finite "
                             "values, one per parameter.")
        set_(self, "p_default", default)
        if self.discrete:
            if self.dt is None or not float(self.dt) > 0:
                raise ModelError(f"Model.dt = {self.dt!r}: a discrete model needs its "
                                 "sampling period (seconds, > 0).")
            set_(self, "dt", float(self.dt))
        # Plain ints: CasADi's shape() costs ~1 us a call and these sit on the hot path.
        set_(self, "_nx", int(self.x.shape[0]))
        set_(self, "_nu", int(self.u.shape[0]))
        nx, nu = self.nx, self.nu
        set_(self, "state_names", _names(self.state_names, nx, "x", "state_names"))
        set_(self, "input_names", _names(self.input_names, nu, "u", "input_names"))
        set_(self, "state_units", _names(self.state_units, nx, "", "state_units")
             if self.state_units is not None else ("",) * nx)
        set_(self, "input_units", _names(self.input_units, nu, "", "input_units")
             if self.input_units is not None else ("",) * nu)
        lb = _limits(self.input_lb, nu, -np.inf, "input_lb")
        ub = _limits(self.input_ub, nu, np.inf, "input_ub")
        if (lb > ub).any():
            i = int(np.flatnonzero(lb > ub)[0])
            raise ModelError(f"input_lb[{i}] = {lb[i]} exceeds input_ub[{i}] = {ub[i]}.")
        set_(self, "input_lb", lb)
        set_(self, "input_ub", ub)
        if self.input_rows is not None:
            C, d = (np.atleast_2d(np.asarray(a, dtype=float)) for a in self.input_rows)
            d = d.ravel()
            if C.shape != (d.size, nu):
                raise ModelError(f"input_rows: C has shape {C.shape} and d {d.shape}; C must "
                                 f"be (m, {nu}) and d (m,).")
            set_(self, "input_rows", (C, d))
            set_(self, "input_row_names", _names(self.input_row_names, d.size, "row",
                                                 "input_row_names"))
        angles = tuple(int(i) for i in self.angle_states)
        if any(not 0 <= i < nx for i in angles):
            raise ModelError(f"angle_states {angles} must be state indices in [0, {nx}).")
        set_(self, "angle_states", angles)
        if self.pose is not None:
            pose = tuple(int(i) for i in self.pose)
            if len(pose) != 3 or any(not 0 <= i < nx for i in pose):
                raise ModelError(f"pose {self.pose} must be three state indices (x, y, "
                                 "heading).")
            set_(self, "pose", pose)

    # ------------------------------------------------------------------ properties
    @property
    def nx(self) -> int:
        """Number of states."""
        return self._nx  # type: ignore[attr-defined]

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return self._nu  # type: ignore[attr-defined]

    @property
    def npar(self) -> int:
        """Number of parameters."""
        return int(self.p.numel())

    @property
    def f(self) -> ca.Function:
        """``f(x, u)`` (``f(x, u, p)`` with parameters) as a CasADi Function: the ODE, or
        the one-step map of a discrete model."""
        if self.npar:
            return ca.Function(f"{self.name}_ode", [self.x, self.u, self.p], [self.ode],
                               ["x", "u", "p"], ["xdot"])
        return ca.Function(f"{self.name}_ode", [self.x, self.u], [self.ode], ["x", "u"],
                           ["xdot"])

    def step_function(self, dt: float, method: str = "rk4", steps: int = 1) -> ca.Function:
        """``x_next = F(x, u, p)`` over ``dt`` (``p`` may be empty): :meth:`discretize`
        with the parameters always an argument, for code that serves every model."""
        if self.discrete:
            self._check_dt(dt)
            return ca.Function(f"{self.name}_map", [self.x, self.u, self.p], [self.ode],
                               ["x", "u", "p"], ["x_next"])
        f = ca.Function(f"{self.name}_ode3", [self.x, self.u, self.p], [self.ode])
        xn = integrate(lambda x, u: f(x, u, self.p), self.x, self.u, dt, method, steps)
        return ca.Function(f"{self.name}_{method}", [self.x, self.u, self.p], [xn],
                           ["x", "u", "p"], ["x_next"])

    def _check_dt(self, dt: float) -> None:
        if abs(float(dt) - float(self.dt)) > 1e-12 * max(1.0, abs(float(self.dt))):
            raise ModelError(f"model {self.name!r} is discrete with dt = {self.dt}; a "
                             f"controller or simulation at dt = {dt} cannot use it.")

    def reference_input(self, v_r: Any, omega_r: Any) -> Any:
        """The flat input map ``u_r(v_r, omega_r)``; raises if the model has none."""
        if self.flat_input is None:
            raise ModelError(f"model {self.name!r} has no flat_input map (v_r, omega_r) -> u_r;"
                             " curve references need one.")
        out = self.flat_input(v_r, omega_r)
        return ca.vertcat(*out) if isinstance(out, (list, tuple)) else out

    def discretize(self, dt: float, method: str = "rk4", steps: int = 1) -> ca.Function:
        """One-step map ``x_next = F(x, u)`` over ``dt`` with ``u`` held constant
        (``F(x, u, p)`` for a model with parameters; the map itself, for a discrete one).

        Parameters
        ----------
        dt : float
            Step length in seconds.
        method : {"rk4", "euler"}
            Classical Runge-Kutta of order 4 (default) or explicit Euler.
        steps : int
            Sub-steps per interval.
        """
        if method not in DISCRETIZATIONS:
            raise ModelError(f"discretization {method!r} is unknown; use one of "
                             f"{', '.join(DISCRETIZATIONS)}.")
        if not (dt > 0 and steps >= 1):
            raise ModelError(f"dt = {dt} and steps = {steps}: dt must be > 0 and steps >= 1.")
        F = self.step_function(dt, method, steps)
        if self.npar:
            return F
        return ca.Function(F.name(), [self.x, self.u], [F(self.x, self.u, self.p)],
                           ["x", "u"], ["x_next"])


def integrate(f: ca.Function, x: Any, u: Any, dt: float, method: str = "rk4",
              steps: int = 1) -> Any:
    """Symbolic one-interval integration of ``x' = f(x, u)`` (RK4 or Euler)."""
    h = dt / steps
    for _ in range(steps):
        if method == "euler":
            x = x + h * f(x, u)
        else:
            k1 = f(x, u)
            k2 = f(x + h / 2 * k1, u)
            k3 = f(x + h / 2 * k2, u)
            k4 = f(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def wrap_angle(a: Any) -> Any:
    """Map angles to (-pi, pi] (numpy arrays or CasADi expressions), docs §1.6.

    One formula for both: ``r = a + 2 pi floor((pi - a) / (2 pi))``, less ``2 pi`` where
    the quotient's rounding left ``r`` above ``pi``. In a CasADi expression it is one
    ``floor`` where ``atan2(sin a, cos a)`` is three transcendental calls, and its
    derivative is exactly 1.
    """
    if isinstance(a, (ca.SX, ca.MX, ca.DM)):
        r = a + 2.0 * np.pi * ca.floor((np.pi - a) / (2.0 * np.pi))
        return r - 2.0 * np.pi * (r > np.pi)
    a = np.asarray(a, dtype=float)
    r = a + 2.0 * np.pi * np.floor((np.pi - a) / (2.0 * np.pi))
    return np.where(r > np.pi, r - 2.0 * np.pi, r)
