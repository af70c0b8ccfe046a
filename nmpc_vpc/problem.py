"""The general NMPC problem, declared once and made consistent (docs/formulation.md §11).

A :class:`Problem` states an optimal control problem over a horizon of ``N`` stages::

    minimize   sum_k ||y(x_k, u_k, p_k) - y_ref,k||^2_W  +  ||y_N(x_N, p_N) - y_ref,N||^2_W_N
                 + sum_i ||Du_i||^2_R  + soft-constraint penalties
    subject to x_{k+1} = F(x_k, u_k, p_k),  x_0 = the measured state,
               input bounds, increment bounds (hard), state bounds,
               lh <= h(x_k, u_k, p_k) <= uh on the path, h_N(x_N, p_N) at the end,
               inputs held after the control horizon Nu,

for any :class:`~nmpc_vpc.models.Model` (continuous, discretized by RK4 or Euler, or a
discrete map). It is only a statement: :class:`nmpc_vpc.NMPC` solves it by real-time
iterations (docs §11.4), any registered QP solver behind. Everything is checked when the
problem is made: symbols, shapes, which symbols each expression may use, and that the
cost is strictly convex in the inputs (so that every QP has one solution).

Time-varying data are *stage parameters*: the problem's parameters ``p`` (the model's
and any others its cost or constraints use) and the references ``y_ref`` and
``y_ref,N``. Each has a source: default values (settable before any step,
:meth:`nmpc_vpc.NMPC.set_parameters`, :meth:`~nmpc_vpc.NMPC.set_reference`), a Python
callable of time (evaluated at ``t + k dt`` before each step), or a CasADi expression
or function of time, which is compiled into the controller (free per step).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .checks import is_integer
from .errors import ModelError
from .formulations.base import StageParameterBlock
from .limits import Bounds, bounds_pair, weight_matrix
from .models import DISCRETIZATIONS, Model

#: Where a constraint applies: the path (stages 0..N-1 with the input, 1..N-1 without:
#: the state at stage 0 is measured, not decided), the terminal stage N, or both.
STAGES = ("path", "terminal", "all")


@dataclass(frozen=True, eq=False)
class Constraint:
    """``lower <= expr <= upper`` on the stages (docs/formulation.md §11.3).

    Parameters
    ----------
    expr : casadi.SX
        A column expression of the model's state and input and the problem's
        parameters (at the terminal stage, of the state and parameters only).
    lower, upper : float or array_like
        Bounds per entry (``-inf`` / ``inf``: none).
    soft : bool
        Allow violations at a price: one slack per entry, shared by the stages, with
        the penalty ``quadratic s^2 + linear s`` (an exact penalty: with ``linear``
        larger than the constraint's multiplier the soft solution is the hard one).
    penalty : (quadratic, linear)
        The slack's penalty weights.
    stages : {"path", "terminal", "all"}
        Where it applies (:data:`STAGES`).
    name : str
        For reports (constraint margins).
    """

    expr: Any
    lower: Any = -np.inf
    upper: Any = np.inf
    soft: bool = False
    penalty: tuple[float, float] = (1e3, 1e2)
    stages: str = "path"
    name: str = "h"


@dataclass(frozen=True, eq=False)
class Parameters:
    """A named group of stage parameters and where its values come from (§11.2).

    Parameters
    ----------
    symbols : casadi.SX
        A column of pure symbols.
    values : array_like, optional
        Defaults, ``(n,)`` or ``(N + 1, n)`` (default: the model's ``p_default`` for the
        model's parameters, zeros for the others), settable before any step
        (:meth:`nmpc_vpc.NMPC.set_parameters` with ``name``).
    function : casadi.Function, casadi.SX or callable, optional
        ``t -> values`` at each stage's time instead: a CasADi function or expression of
        :attr:`Problem.time` is compiled into the controller (free per step), a Python
        callable is evaluated before each step.
    name : str
        The group's name (not ``"y_ref"`` or ``"y_ref_N"``).
    vectorized : bool
        A Python ``function`` takes the array of the ``N + 1`` stage times and returns
        one row per stage (one call per step instead of ``N + 1``).
    """

    symbols: Any
    values: Any = None
    function: Any = None
    name: str = "p"
    vectorized: bool = False


@dataclass(frozen=True, eq=False)
class Problem:
    """A general NMPC problem (see the module docstring).

    Parameters
    ----------
    model : Model
        The dynamics (its parameters ``model.p`` are problem parameters).
    horizon : int
        ``N``, stages of prediction.
    dt : float, optional
        Sampling period (a discrete model's own; required for a continuous one).
    control_horizon : int, optional
        ``Nu <= N``: inputs move during the first ``Nu`` stages and are held after
        (default ``N``).
    outputs : casadi.SX, optional
        The stage outputs ``y(x, u, p)`` of the least-squares cost (default ``[x; u]``).
    weights : scalar, diagonal, matrix or casadi.SX
        ``W`` (``ny x ny``; an expression of the parameters is allowed). Default I.
    reference : optional
        ``y_ref``: a constant ``(ny,)`` setpoint (default 0), an ``(N + 1, ny)`` array
        (one row per stage), a callable ``t -> (ny,)``, or a CasADi expression of
        :attr:`time`.
    terminal_outputs, terminal_weights, terminal_reference : optional
        The terminal cost on ``y_N(x, p)`` likewise (none by default).
    increment_weights : optional
        ``R`` on the input increments ``Du`` (``nu x nu``, default 0).
    angle_outputs, terminal_angle_outputs : sequence of int
        Entries of ``y`` (``y_N``) that are angles: their residual is wrapped.
    output_names : sequence of str, optional
        Names of the entries of ``y``, for reports and plots (default: the model's state
        and input names for the default outputs, ``y0, y1, ...`` otherwise).
    input_bounds, increment_bounds, state_bounds : magnitude or Bounds, optional
        Hard limits on ``u`` (default: the model's), on ``Du`` per step (default none)
        and on ``x`` (default none; soft with ``soft_state_bounds``).
    soft_state_bounds : bool
        State bounds as soft constraints (penalty ``soft_penalty``).
    constraints : sequence of Constraint
        General nonlinear constraints.
    parameters : casadi.SX, Parameters or sequence of Parameters, optional
        Every parameter symbol the dynamics, cost and constraints use (default: the
        model's; the model's must be among them): one group ``"p"`` (a column of
        symbols, with ``parameter_values`` / ``parameter_function``), or named groups,
        each with its own source (:class:`Parameters`).
    parameter_values : array_like, optional
        Defaults of the group ``"p"``, ``(np,)`` or ``(N + 1, np)`` (default: the
        model's ``p_default``, zeros for the others).
    parameter_function : casadi.Function, casadi.SX or callable, optional
        ``t -> p``: the group ``"p"`` at each stage's time (compiled in when CasADi).
    time : casadi.SX, optional
        The time symbol of reference expressions.
    input_reference : casadi.SX, optional
        ``u_ref(p)``: the input the failure policy falls back on when the plan is used
        up (default: the last applied input, held).
    discretization : {"rk4", "euler"}
        For a continuous model.
    name : str
        For reports and file names.
    initial_guess : callable, optional
        ``(x, params, u_prev) -> (plan_x, plan_u)``: the plan the first step (and a step
        after a failure with no plan left) linearizes along, from the measured state, the
        stage parameters ``(N + 1, n_params)`` and the last input. Default: the model
        rolled out from ``x`` with the reference input (or the last input) held.
    vectorized : bool
        The Python callables (``parameter_function``, ``reference``) take the array of
        the ``N + 1`` stage times and return one row per stage (one call per step).
    """

    model: Model
    horizon: int
    dt: float | None = None
    control_horizon: int | None = None
    outputs: Any = None
    weights: Any = None
    reference: Any = None
    terminal_outputs: Any = None
    terminal_weights: Any = None
    terminal_reference: Any = None
    increment_weights: Any = None
    angle_outputs: Sequence[int] = ()
    terminal_angle_outputs: Sequence[int] = ()
    output_names: Sequence[str] | None = None
    input_bounds: Any = None
    increment_bounds: Any = None
    state_bounds: Any = None
    soft_state_bounds: bool = False
    soft_penalty: tuple[float, float] = (1e3, 1e2)
    constraints: Sequence[Constraint] = ()
    parameters: Any = None
    parameter_values: Any = None
    parameter_function: Any = None
    time: Any = None
    input_reference: Any = None
    discretization: str = "rk4"
    name: str = "problem"
    initial_guess: Callable | None = None
    vectorized: bool = False
    #: What StepInfo.error shows (an expression of x and p; default the stage-0 output
    #: residual y(x, u_prev, p) - y_ref with the input applied before the step). For
    #: problems built by nmpc-vpc (the planar tracking problem).
    report: Any = None
    #: Resolved when the problem is made (see :meth:`_resolve`).
    resolved: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "resolved", _resolve(self))

    # ------------------------------------------------------------------ shortcuts
    @property
    def N(self) -> int:
        """The horizon."""
        return self.resolved.N

    @property
    def Nu(self) -> int:
        """The control horizon."""
        return self.resolved.Nu

    @property
    def sampling_period(self) -> float:
        """``dt``, resolved (a discrete model's own)."""
        return self.resolved.dt

    def key(self) -> str:
        """A hash identifying the problem, for caches of build functions."""
        return self.resolved.key

    def output_function(self) -> ca.Function:
        """``y(x, u, p)``: the stage outputs as a CasADi function (``p``: every
        parameter, the groups in order)."""
        m, r = self.model, self.resolved
        return ca.Function("y", [m.x, m.u, r.p], [r.y], ["x", "u", "p"], ["y"])

    def constraint_function(self, index: int) -> ca.Function:
        """``h(x, u, p)`` of constraint ``index`` as a CasADi function."""
        m, r = self.model, self.resolved
        c = r.constraints[index]
        return ca.Function(f"h{index}", [m.x, m.u, r.p], [c.expr], ["x", "u", "p"], ["h"])


# ---------------------------------------------------------------------------- resolving
@dataclass(frozen=True, eq=False)
class Resolved:
    """A problem made consistent: every default filled in, every shape checked."""

    N: int
    Nu: int
    dt: float
    p: ca.SX
    y: ca.SX
    W: Any  # DM or SX of p
    y_N: ca.SX | None
    W_N: Any
    R: np.ndarray
    angles: tuple[int, ...]
    terminal_angles: tuple[int, ...]
    output_names: tuple[str, ...]
    input_lb: np.ndarray
    input_ub: np.ndarray
    du_lb: np.ndarray
    du_ub: np.ndarray
    state_lb: np.ndarray | None
    state_ub: np.ndarray | None
    constraints: tuple[Constraint, ...]
    sources: dict[str, StageParameterBlock]  # the parameter groups, "y_ref", "y_ref_N"
    input_reference: ca.SX | None
    report: ca.SX
    key: str


def _column(value: Any, what: str) -> ca.SX:
    try:
        expr = ca.SX(value)
    except Exception as exc:
        raise ModelError(f"{what} must be a CasADi expression (casadi.SX); got "
                         f"{type(value).__name__}.") from exc
    if expr.numel() and not expr.is_column():
        raise ModelError(f"{what} has shape {expr.shape}; give a column (casadi.vertcat).")
    return expr


def _uses_only(expr: ca.SX, allowed: ca.SX, what: str, hint: str) -> None:
    """A ModelError unless every symbol of ``expr`` is one of ``allowed``'s (the same
    symbol, not one of the same name)."""
    known = ca.symvar(allowed)
    names = [str(s) for s in ca.symvar(expr) if not any(ca.is_equal(s, k) for k in known)]
    if names:
        raise ModelError(f"{what} depends on {sorted(set(names))}, which it may not: {hint}.")


def _weight(value: Any, size: int, what: str, p: ca.SX, default: float) -> Any:
    """A weight: scalar, diagonal, matrix, or a square CasADi expression of ``p``."""
    if isinstance(value, (ca.SX, ca.MX)):
        W = ca.SX(value)
        if W.shape != (size, size):
            raise ModelError(f"{what} has shape {W.shape}; it must be ({size}, {size}).")
        _uses_only(W, p, what, "a weight may depend on the parameters only")
        return W
    return ca.DM(weight_matrix(value, size, what, default))


def _indices(values: Sequence[int], size: int, what: str) -> tuple[int, ...]:
    out = tuple(int(i) for i in values)
    if any(not 0 <= i < size for i in out):
        raise ModelError(f"{what} {out} must be indices in [0, {size}).")
    return out


def _source(spec: Any, name: str, size: int, N: int, time: ca.SX | None, what: str,
            default: np.ndarray, vectorized: bool) -> StageParameterBlock:
    """A block of stage parameters, and its source, from what the user gave."""
    base = np.tile(default, (N + 1, 1))
    if spec is None:
        return StageParameterBlock(name, size, base)
    if isinstance(spec, ca.Function):
        if spec.n_in() != 1 or spec.numel_in(0) != 1 or spec.numel_out(0) != size:
            raise ModelError(f"{what}: a CasADi function of time must map t (1) to {size} "
                             "values.")
        return StageParameterBlock(name, size, base, function=spec)
    if isinstance(spec, (ca.SX, ca.MX)):
        expr = ca.SX(spec)
        if expr.numel() != size:
            raise ModelError(f"{what} has {expr.numel()} entries; it needs {size}.")
        if time is None:
            raise ModelError(f"{what} is a CasADi expression: give Problem.time, the symbol "
                             "of time it uses.")
        _uses_only(expr, time, what, "an expression for a reference may use the time only")
        fn = ca.Function(f"{name}_of_t", [time], [ca.vec(expr)])
        return StageParameterBlock(name, size, base, function=fn)
    if callable(spec):
        return StageParameterBlock(name, size, base, callable=spec, vectorized=vectorized)
    try:
        arr = np.asarray(spec, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{what} = {spec!r}: give numbers, an array per stage, a callable "
                         "of time or a CasADi expression of time.") from exc
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape == (size,):
        arr = np.tile(arr, (N + 1, 1))
    if arr.shape != (N + 1, size) or not np.isfinite(arr).all():
        raise ModelError(f"{what} has shape {arr.shape}; give ({size},) or ({N + 1}, {size}) "
                         "finite values (one row per stage 0..N).")
    return StageParameterBlock(name, size, arr)


def _parameter_groups(pb: Problem) -> list[Parameters]:
    """The problem's parameter groups, checked (see :class:`Parameters`)."""
    given = pb.parameters
    if given is None or isinstance(given, (ca.SX, ca.MX)):
        if pb.parameter_function is not None and pb.parameter_values is not None:
            raise ModelError("give Problem.parameter_values or Problem.parameter_function, "
                             "not both.")
        symbols = pb.model.p if given is None else given
        if not int(ca.SX(symbols).numel()):
            if pb.parameter_function is not None or pb.parameter_values is not None:
                raise ModelError("Problem.parameter_values / parameter_function given, but "
                                 "the problem has no parameters: declare them as "
                                 "Problem.parameters (or Model.p).")
            return []
        groups = [Parameters(symbols, pb.parameter_values, pb.parameter_function, "p",
                             bool(pb.vectorized))]
    else:
        groups = [given] if isinstance(given, Parameters) else list(given)
        if pb.parameter_values is not None or pb.parameter_function is not None:
            raise ModelError("Problem.parameters are groups (Parameters): give each group's "
                             "values or function in it, not Problem.parameter_values / "
                             "parameter_function.")
    out, names = [], set()
    for i, g in enumerate(groups):
        if not isinstance(g, Parameters):
            raise ModelError(f"Problem.parameters[{i}] must be a nmpc_vpc.Parameters (or "
                             "give one casadi.SX column).")
        what = f"Problem.parameters[{i}] ({g.name!r})"
        if g.name in ("y_ref", "y_ref_N") or g.name in names or not g.name:
            raise ModelError(f"{what}: the name must be unique and not 'y_ref' or "
                             "'y_ref_N' (those are the references).")
        if g.values is not None and g.function is not None:
            raise ModelError(f"{what}: give values or a function, not both.")
        sym = _column(g.symbols, f"{what}.symbols")
        if not sym.is_valid_input():
            raise ModelError(f"{what}.symbols must be pure symbols (casadi.SX.sym).")
        names.add(g.name)
        out.append(Parameters(sym, g.values, g.function, g.name, bool(g.vectorized)))
    return out


def _resolve(pb: Problem) -> Resolved:
    m = pb.model
    if not isinstance(m, Model):
        raise ModelError("Problem.model must be a nmpc_vpc.models.Model.")
    N = pb.horizon
    if not (is_integer(N) and N >= 1):
        raise ModelError(f"Problem.horizon = {N!r}: it must be an integer >= 1.")
    N = int(N)
    Nu = N if pb.control_horizon is None else pb.control_horizon
    if not (is_integer(Nu) and 1 <= Nu <= N):
        raise ModelError(f"Problem.control_horizon = {pb.control_horizon!r}: it must be an "
                         f"integer in [1, horizon = {N}].")
    dt = m.dt if m.discrete else pb.dt
    if m.discrete and pb.dt is not None and abs(pb.dt - m.dt) > 1e-12:
        raise ModelError(f"Problem.dt = {pb.dt} differs from the discrete model's dt = {m.dt}.")
    if dt is None or not (float(dt) > 0 and np.isfinite(dt)):
        raise ModelError(f"Problem.dt = {dt!r}: a continuous model needs the sampling period "
                         "(seconds, > 0).")
    if pb.discretization not in DISCRETIZATIONS:
        raise ModelError(f"Problem.discretization = {pb.discretization!r}: use one of "
                         f"{', '.join(DISCRETIZATIONS)}.")
    # Parameters: the model's, and any the cost and constraints use besides, by group.
    groups = _parameter_groups(pb)
    p = ca.vertcat(*[g.symbols for g in groups]) if groups else ca.SX(0, 1)
    npar = int(p.numel())
    if len(ca.symvar(p)) != npar:
        raise ModelError("Problem.parameters: a symbol appears twice (in one group or in "
                         "two); each parameter is one symbol of one group.")
    default_p = np.zeros(npar)
    for j in range(m.npar):  # the model's parameters must be among the problem's
        found = [i for i in range(npar) if ca.is_equal(p[i], m.p[j])]
        if not found:
            raise ModelError(f"Problem.parameters lacks the model's parameter {m.p[j]}: "
                             "include the model's p (casadi.vertcat(model.p, ...)).")
        default_p[found[0]] = m.p_default[j]
    time = None if pb.time is None else _column(pb.time, "Problem.time")
    xu = ca.vertcat(m.x, m.u, p)
    # Stage cost.
    y = ca.vertcat(m.x, m.u) if pb.outputs is None else _column(pb.outputs, "Problem.outputs")
    _uses_only(y, xu, "Problem.outputs", "outputs are functions of x, u and p")
    ny = int(y.numel())
    W = _weight(pb.weights, ny, "Problem.weights", p, 1.0)
    y_N = W_N = None
    nyN = 0
    if pb.terminal_outputs is not None:
        y_N = _column(pb.terminal_outputs, "Problem.terminal_outputs")
        _uses_only(y_N, ca.vertcat(m.x, p), "Problem.terminal_outputs",
                   "terminal outputs are functions of x and p")
        nyN = int(y_N.numel())
        W_N = _weight(pb.terminal_weights, nyN, "Problem.terminal_weights", p, 1.0)
    elif pb.terminal_weights is not None or pb.terminal_reference is not None:
        raise ModelError("Problem.terminal_weights / terminal_reference need "
                         "Problem.terminal_outputs.")
    R = weight_matrix(0.0 if pb.increment_weights is None else pb.increment_weights, m.nu,
                      "Problem.increment_weights", 0.0)
    if np.linalg.eigvalsh(R).min() < 0:
        raise ModelError("Problem.increment_weights must be positive semidefinite.")
    if pb.output_names is not None:
        names = tuple(str(n) for n in pb.output_names)
        if len(names) != ny:
            raise ModelError(f"Problem.output_names has {len(names)} names; the outputs have "
                             f"{ny} entries.")
    elif pb.outputs is None:
        names = (*m.state_names, *m.input_names)
    else:
        names = tuple(f"y{i}" for i in range(ny))
    angles = _indices(pb.angle_outputs, ny, "Problem.angle_outputs")
    terminal_angles = _indices(pb.terminal_angle_outputs, nyN, "Problem.terminal_angle_outputs")
    # Strictly convex in the inputs: R > 0, or the outputs weigh every input.
    Cu = ca.Function("Cu", [m.x, m.u, p], [ca.jacobian(y, m.u)])(
        np.zeros(m.nx), np.zeros(m.nu), default_p)
    Wd = np.asarray(ca.Function("W", [p], [W])(default_p)) if isinstance(W, ca.SX) \
        else np.asarray(W)
    H = np.asarray(Cu).T @ Wd @ np.asarray(Cu) + R
    if np.linalg.eigvalsh(0.5 * (H + H.T)).min() <= 1e-12 * max(1.0, np.abs(H).max()):
        raise ModelError("the cost is not strictly convex in the inputs (at the default "
                         "point): give Problem.increment_weights > 0, or outputs that "
                         "weigh every input (the default outputs [x; u] with weights > 0).")
    # Bounds.
    lo_u, hi_u = bounds_pair(pb.input_bounds, m.nu, "Problem.input_bounds",
                             Bounds(m.input_lb, m.input_ub))
    lo_du, hi_du = bounds_pair(pb.increment_bounds, m.nu, "Problem.increment_bounds", np.inf)
    lo_x = hi_x = None
    if pb.state_bounds is not None:
        lo_x, hi_x = bounds_pair(pb.state_bounds, m.nx, "Problem.state_bounds", None)
    # Constraints.
    cons = []
    for i, c in enumerate(pb.constraints):
        if not isinstance(c, Constraint):
            raise ModelError(f"Problem.constraints[{i}] must be a nmpc_vpc.Constraint.")
        what = f"Problem.constraints[{i}] ({c.name})"
        expr = _column(c.expr, what)
        if c.stages not in STAGES:
            raise ModelError(f"{what}: stages = {c.stages!r}; use one of {', '.join(STAGES)}.")
        allowed = ca.vertcat(m.x, p) if c.stages == "terminal" else xu
        _uses_only(expr, allowed, what, "a constraint is a function of x, u and p (of x "
                   "and p at the terminal stage)")
        if c.stages == "all" and ca.depends_on(expr, m.u):
            raise ModelError(f"{what} depends on u: it cannot apply at the terminal stage; "
                             "use stages='path'.")
        n = int(expr.numel())
        lo, hi = bounds_pair(Bounds(c.lower, c.upper), n, what, None)
        pen = np.asarray(c.penalty, dtype=float)
        if pen.shape != (2,) or not (np.isfinite(pen).all() and (pen >= 0).all()):
            raise ModelError(f"{what}: penalty = {c.penalty!r}; give (quadratic, linear) >= 0.")
        cons.append(Constraint(expr, lo, hi, bool(c.soft), (float(pen[0]), float(pen[1])),
                               c.stages, c.name or f"h{i}"))
    # Stage-parameter sources: the groups in order (their symbols make p), the references.
    vec = bool(pb.vectorized)
    sources, o = {}, 0
    for g in groups:
        n = int(g.symbols.numel())
        spec, what = ((g.function, f"the function of parameters {g.name!r}")
                      if g.function is not None else
                      (g.values, f"the values of parameters {g.name!r}"))
        sources[g.name] = _source(spec, g.name, n, N, time, what, default_p[o:o + n],
                                  g.vectorized)
        o += n
    sources.update({
        "y_ref": _source(pb.reference, "y_ref", ny, N, time, "Problem.reference",
                         np.zeros(ny), vec),
        "y_ref_N": _source(pb.terminal_reference, "y_ref_N", nyN, N, time,
                           "Problem.terminal_reference", np.zeros(nyN), vec),
    })
    u_ref = None
    if pb.input_reference is not None:
        u_ref = _column(pb.input_reference, "Problem.input_reference")
        if u_ref.numel() != m.nu:
            raise ModelError(f"Problem.input_reference has {u_ref.numel()} entries; the "
                             f"model has {m.nu} inputs.")
        _uses_only(u_ref, p, "Problem.input_reference", "it may use the parameters only")
    report = None if pb.report is None else _column(pb.report, "Problem.report")
    key = _key(pb, N, Nu, dt, p, y, W, y_N, W_N, R, lo_u, hi_u, lo_du, hi_du, lo_x, hi_x,
               cons, sources, u_ref, report)
    return Resolved(N, int(Nu), float(dt), p, y, W, y_N, W_N, R, angles, terminal_angles, names,
                    lo_u, hi_u, lo_du, hi_du, lo_x, hi_x, tuple(cons), sources, u_ref,
                    report if report is not None else ca.SX(0, 1), key)


def _key(pb: Problem, *parts: Any) -> str:
    import hashlib

    h = hashlib.sha256()
    m = pb.model
    h.update(repr((m.name, str(m.ode), str(m.x), str(m.u), str(m.p), m.discrete,
                   pb.discretization,
                   pb.soft_state_bounds, tuple(pb.soft_penalty), tuple(pb.angle_outputs),
                   tuple(pb.terminal_angle_outputs), m.angle_states)).encode())
    for arr in m.input_rows or ():  # the rows on the input, C u <= d
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    for part in parts:
        if isinstance(part, dict):  # the sources: compiled-in functions, or not
            for name, src in part.items():
                h.update(name.encode())  # (values are the build's input, not its code)
                if src.function is not None:
                    h.update(src.function.serialize().encode())
                h.update(b"callable" if src.callable is not None else b"-")
        elif isinstance(part, (list, tuple)):
            for c in part:
                h.update(repr((str(c.expr), c.soft, c.penalty, c.stages)).encode())
                h.update(np.asarray(c.lower, dtype=float).tobytes())
                h.update(np.asarray(c.upper, dtype=float).tobytes())
        elif isinstance(part, np.ndarray):
            h.update(np.ascontiguousarray(part, dtype=float).tobytes())
        else:
            h.update(b"|" if part is None else str(part).encode())
    return h.hexdigest()[:16]
