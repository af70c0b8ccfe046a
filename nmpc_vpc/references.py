"""Reference trajectories ``t -> (x_r, y_r, theta_r, v_r, omega_r)``.

A reference is a planar curve in time. Heading, speed and turn rate follow from the
curve by differentiation (docs/formulation.md §1.7)::

    theta_r = atan2(y', x'),  v_r = sqrt(x'^2 + y'^2),
    omega_r = (x' y'' - y' x'') / (x'^2 + y'^2)

For curves given as CasADi expressions (:func:`curve`, :func:`circle`, :func:`figure8`,
:func:`sinusoid`) CasADi does the differentiation and the result is a compiled
function; :func:`waypoints` interpolates points with a cubic spline.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from .errors import ModelError

#: Columns of a reference sample.
COLUMNS = ("x", "y", "theta", "v", "omega")


class Reference(abc.ABC):
    """A reference trajectory; see the module docstring.

    Attributes
    ----------
    name : str
        Short name, for reports.
    period : float or None
        Period in seconds, if the curve is periodic.
    """

    name: str = "reference"
    period: float | None = None

    @abc.abstractmethod
    def sample(self, t: Any) -> np.ndarray:
        """Evaluate at times ``t``: an array of shape ``(len(t), 5)`` with columns
        ``x, y, theta, v, omega`` (theta in (-pi, pi], not unwrapped)."""

    def window(self, t0: float, dt: float, N: int) -> np.ndarray:
        """The ``N + 1`` samples at ``t0, t0 + dt, ..., t0 + N dt``, shape ``(N + 1, 5)``."""
        return self.sample(t0 + dt * np.arange(N + 1))

    def pose(self, t: float) -> np.ndarray:
        """``(x_r, y_r, theta_r)`` at time ``t``."""
        return self.sample(np.array([t]))[0, :3]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class CurveReference(Reference):
    """A curve ``t -> (x(t), y(t))`` given as CasADi expressions of a scalar symbol.

    Parameters
    ----------
    x, y : casadi.SX
        Expressions in ``t``.
    t : casadi.SX
        The time symbol.
    name : str
        Short name.
    period : float, optional
        Period in seconds, for plots of one lap.

    Examples
    --------
    >>> import casadi as ca
    >>> t = ca.SX.sym("t")
    >>> ref = CurveReference(ca.sin(0.1 * t), 2 * ca.sin(0.05 * t), t, name="figure8")
    >>> round(float(ref.sample([0.0])[0, 2]), 4)  # heading at t = 0: atan2(0.1, 0.1)
    0.7854
    """

    def __init__(self, x: Any, y: Any, t: Any, name: str = "curve",
                 period: float | None = None) -> None:
        if not (isinstance(t, ca.SX) and t.is_scalar() and t.is_valid_input()):
            raise ModelError("CurveReference: t must be a scalar CasADi SX symbol, e.g. "
                             "t = casadi.SX.sym('t').")
        x, y = ca.SX(x), ca.SX(y)
        if not (x.is_scalar() and y.is_scalar()):
            raise ModelError("CurveReference: x and y must be scalar expressions of t.")
        free = set(map(str, ca.symvar(ca.vertcat(x, y)))) - {t.name()}
        if free:
            raise ModelError(f"CurveReference: x and y depend on {sorted(free)} besides t; "
                             "substitute their values first.")
        dx, dy = ca.jacobian(x, t), ca.jacobian(y, t)
        ddx, ddy = ca.jacobian(dx, t), ca.jacobian(dy, t)
        speed2 = dx**2 + dy**2
        self._fn = ca.Function(f"ref_{name}", [t], [ca.vertcat(
            x, y, ca.atan2(dy, dx), ca.sqrt(speed2), (dx * ddy - dy * ddx) / speed2)])
        self.name = name
        self.period = period
        self._mapped: dict[int, ca.Function] = {}
        self._buffers: dict[int, tuple[Any, Any, np.ndarray, np.ndarray]] = {}

    @property
    def function(self) -> ca.Function:
        """The compiled map ``t -> (x, y, theta, v, omega)``."""
        return self._fn

    def sample(self, t: Any) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k = t.size
        fn = self._mapped.get(k)
        if fn is None:
            fn = self._mapped[k] = self._fn.map(k)
        return np.array(fn(t.reshape(1, -1))).T

    def window(self, t0: float, dt: float, N: int) -> np.ndarray:
        # Evaluated through a CasADi FunctionBuffer: no per-call Python overhead.
        buf = self._buffers.get(N)
        if buf is None:
            fn = self._fn.map(N + 1)
            times, out = np.empty(N + 1), np.empty(5 * (N + 1))
            b, trigger = fn.buffer()
            b.set_arg(0, memoryview(times))
            b.set_res(0, memoryview(out))
            buf = self._buffers[N] = (b, trigger, times, out)
        _, trigger, times, out = buf
        np.multiply(dt, np.arange(N + 1), out=times)
        times += t0
        trigger()
        return out.reshape(N + 1, 5).copy()


def curve(x: Any, y: Any, t: Any, name: str = "curve", period: float | None = None
          ) -> CurveReference:
    """A reference from CasADi expressions ``x(t), y(t)`` (see :class:`CurveReference`)."""
    return CurveReference(x, y, t, name=name, period=period)


def circle(radius: float = 1.0, speed: float = 0.2, start: Sequence[float] = (1.0, 0.0),
           heading: float = 0.0, clockwise: bool = False) -> CurveReference:
    """A circle traversed at constant speed, starting at ``start`` with ``heading``.

    The paper's circle (§9.2) is ``radius = 1``, ``speed = 0.2`` (so ``omega_r = 0.2``)
    from ``X_r(0) = (1, 0, 0)``.
    """
    if radius <= 0 or speed <= 0:
        raise ModelError(f"circle: radius = {radius} and speed = {speed} must be positive.")
    t = ca.SX.sym("t")
    side = -1.0 if clockwise else 1.0
    w = side * speed / radius
    cx = start[0] - side * radius * np.sin(heading)
    cy = start[1] + side * radius * np.cos(heading)
    x = cx + side * radius * ca.sin(heading + w * t)
    y = cy - side * radius * ca.cos(heading + w * t)
    return CurveReference(x, y, t, name="circle", period=2 * np.pi * radius / speed)


def figure8(ax: float = 1.0, ay: float = 2.0, wx: float = 0.1, wy: float = 0.05
            ) -> CurveReference:
    """The paper's figure 8: ``x = ax sin(wx t)``, ``y = ay sin(wy t)`` (period 40 pi s)."""
    t = ca.SX.sym("t")
    ratio = max(wx, wy) / min(wx, wy)
    period = 2 * np.pi / min(wx, wy) if abs(ratio - round(ratio)) < 1e-9 else None
    return CurveReference(ax * ca.sin(wx * t), ay * ca.sin(wy * t), t, name="figure8",
                          period=period)


def sinusoid(amplitude: float = 2.0, wavelength: float = 40.0, speed: float = 5.0
             ) -> CurveReference:
    """``x = speed t``, ``y = amplitude sin(2 pi x / wavelength)``: a lane-change-like curve."""
    t = ca.SX.sym("t")
    x = speed * t
    return CurveReference(x, amplitude * ca.sin(2 * np.pi * x / wavelength), t,
                          name="sinusoid", period=wavelength / speed)


class WaypointReference(Reference):
    """A smooth curve through waypoints: cubic splines in time at constant chord speed.

    Parameters
    ----------
    points : (K, 2) array_like
        Waypoints ``(x, y)``, at least 3, consecutive points distinct.
    speed : float
        Nominal speed: waypoint ``i`` is reached at ``chord length / speed``.
    closed : bool
        Close the loop (periodic spline through the first point again).
    """

    def __init__(self, points: Any, speed: float = 0.5, closed: bool = False,
                 name: str = "waypoints") -> None:
        from scipy.interpolate import CubicSpline

        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
            raise ModelError(f"waypoints: points has shape {pts.shape}; it must be (K, 2) with "
                             "K >= 3.")
        if closed and not np.allclose(pts[0], pts[-1]):
            pts = np.vstack([pts, pts[:1]])
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(seg <= 0):
            i = int(np.flatnonzero(seg <= 0)[0])
            raise ModelError(f"waypoints: points[{i}] and points[{i + 1}] coincide; remove one.")
        if speed <= 0:
            raise ModelError(f"waypoints: speed = {speed} must be positive.")
        times = np.concatenate([[0.0], np.cumsum(seg)]) / speed
        self._spline = CubicSpline(times, pts, bc_type="periodic" if closed else "natural")
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2)
        self.name = name
        self.period = float(times[-1]) if closed else None
        self.duration = float(times[-1])

    def sample(self, t: Any) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if self.period is None:
            t = np.clip(t, 0.0, self.duration)  # hold the ends
        p, d, dd = self._spline(t), self._d1(t), self._d2(t)
        speed2 = np.maximum(d[:, 0] ** 2 + d[:, 1] ** 2, 1e-12)
        return np.column_stack([p[:, 0], p[:, 1], np.arctan2(d[:, 1], d[:, 0]),
                                np.sqrt(speed2), (d[:, 0] * dd[:, 1] - d[:, 1] * dd[:, 0])
                                / speed2])


def waypoints(points: Any, speed: float = 0.5, closed: bool = False) -> WaypointReference:
    """A smooth reference through waypoints (see :class:`WaypointReference`)."""
    return WaypointReference(points, speed=speed, closed=closed)
