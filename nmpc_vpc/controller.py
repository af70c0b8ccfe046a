"""The NMPC controller: a condensed formulation, a swappable QP solver, a failure policy.

>>> import nmpc_vpc as nv
>>> sc = nv.scenarios.paper_circle()
>>> ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", solver="daqp")
>>> u, info = ctrl.step(sc.x0, 0.0)
>>> info.result.status.value, u.shape
('solved', (2,))

Each :meth:`NMPC.step` builds the QP (one evaluation of the compiled CasADi build
function), solves it with the configured back-end (workspace kept between steps, warm
start from the shifted previous plan), and returns the first input of the plan.

Failure policy (never garbage to the plant): when the QP is not ``solved`` by our
residual check, the controller applies, in order of preference,

1. ``"shifted_plan"``: the input the last successful plan scheduled for this step;
2. ``"reference_input"``: the reference's own input ``u_r(t)`` (when the plan is used
   up or there is none),

each saturated to the input limits, the increment limits relative to the last applied
input, and the input rows (scaled towards zero until they hold). Every fallback is
counted and reported in :class:`StepInfo`.
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from time import perf_counter
from typing import Any

import casadi as ca
import numpy as np

from .compiled_step import (
    BAD_STATE,
    IMPOSSIBLE,
    PLAN_AS_IS,
    PLAN_SHIFT,
    RESTRUCTURED,
    S_ITER,
    S_SQP,
    S_T_BUILD,
    S_T_SOLVE,
    SOLVED,
    CompiledStep,
    SetupFailed,
    StepMemory,
    unsupported_reason,
    warm_up,
)
from .condensing import FORMULATIONS, Condensed, MPCSettings
from .errors import ModelError
from .models import Model
from .qp import QP
from .references import Reference
from .solvers import QPResult, WarmStart, make_solver
from .solvers.daqp_capi import LayoutError

#: The paper's error-input limits for the "paper" formulation (SPEC 2, ours).
PAPER_INPUT_BOUND = np.array([0.3, 0.6])
PAPER_INCREMENT_BOUND = np.array([0.03, 0.06])
PAPER_STATE_BOUND = np.ones(3)


class StepInfo:
    """What one control step did.

    Attributes
    ----------
    t : float
        Time of the step.
    u : ndarray
        Input sent to the plant.
    result : QPResult or None
        The (last) QP result.
    fallback : str or None
        None, ``"shifted_plan"`` or ``"reference_input"``.
    build_time, solve_time, glue_time, total_time : float
        Seconds: QP construction (CasADi evaluation), the solver call (its residual
        check included), everything else, and the whole step.
    qp_iterations : int
        Iterations of the back-end, summed over SQP iterations.
    sqp_iterations : int
        QPs solved this step.
    predicted_states : ndarray
        ``(N + 1, nz)``: the formulation's state along the plan (tracking error for
        ``"paper"`` / ``"ltv"``, world state for ``"rti"``).
    predicted_inputs : ndarray
        ``(N, nu)`` planned physical inputs.
    error : ndarray
        Tracking error ``X_e`` (eq. 3) at the step.

    After a compiled step, all but ``t``, ``u``, ``fallback`` and ``total_time`` are
    read from the step's record when first accessed (arrays are views of it), which
    keeps that work out of the step's time. The step's QP is :attr:`NMPC.last_qp`
    (a copy).
    """

    __slots__ = (
        "build_time",
        "error",
        "fallback",
        "glue_time",
        "predicted_inputs",
        "predicted_states",
        "qp_iterations",
        "result",
        "solve_time",
        "sqp_iterations",
        "t",
        "total_time",
        "u",
    )

    def __init__(self, t: float, u: np.ndarray, result: QPResult | None, fallback: str | None,
                 build_time: float, solve_time: float, glue_time: float, total_time: float,
                 qp_iterations: int, sqp_iterations: int, predicted_states: np.ndarray,
                 predicted_inputs: np.ndarray, error: np.ndarray) -> None:
        self.t, self.u, self.result, self.fallback = t, u, result, fallback
        self.build_time, self.solve_time = build_time, solve_time
        self.glue_time, self.total_time = glue_time, total_time
        self.qp_iterations, self.sqp_iterations = qp_iterations, sqp_iterations
        self.predicted_states, self.predicted_inputs = predicted_states, predicted_inputs
        self.error = error

    def __repr__(self) -> str:
        r = self.result
        return (f"{type(self).__name__}(t={self.t:g}, u={np.array2string(self.u, precision=4)}, "
                f"status={'none' if r is None else r.status.value}, "
                f"fallback={self.fallback}, total_time={self.total_time * 1e6:.1f}us)")


def _from_record(name: str, index: int | None = None, cast: type = float) -> property:
    """A StepInfo attribute read from a compiled step's record on first access."""
    def get(self: _RecordStepInfo) -> Any:
        cache = self._cache
        if name not in cache:
            if index is not None:
                cache[name] = cast(self._step.scalar(self._rec, index))
            elif name == "result":
                cache[name] = self._step.result(self._rec)
            elif name == "error":
                cache[name] = self._step.error(self._rec)
            else:
                cache["predicted_states"], cache["predicted_inputs"] = \
                    self._step.predictions(self._rec)
        return cache[name]

    return property(get, doc=f"See :class:`StepInfo` ({name}).")


class _RecordStepInfo(StepInfo):
    """The StepInfo of a compiled step: what it reports is read from the step's record
    when first accessed (views of it), which keeps that work out of the step's time."""

    __slots__ = ("_cache", "_rec", "_step")

    def __init__(self, t: float, u: np.ndarray, fallback: str | None, total_time: float,
                 step: CompiledStep, rec: np.ndarray, result: QPResult | None) -> None:
        self.t, self.u, self.fallback, self.total_time = t, u, fallback, total_time
        self._step, self._rec = step, rec
        self._cache: dict[str, Any] = {} if result is None else {"result": result}

    result = _from_record("result")
    build_time = _from_record("build_time", S_T_BUILD)
    solve_time = _from_record("solve_time", S_T_SOLVE)
    qp_iterations = _from_record("qp_iterations", S_ITER, int)
    sqp_iterations = _from_record("sqp_iterations", S_SQP, int)
    predicted_states = _from_record("predicted_states")
    predicted_inputs = _from_record("predicted_inputs")
    error = _from_record("error")

    @property
    def glue_time(self) -> float:
        """See :class:`StepInfo`."""
        return self.total_time - self.build_time - self.solve_time

    def __reduce__(self) -> tuple:
        """Pickled as the plain :class:`StepInfo` it describes (the record's arrays are
        copied, the compiled step is not kept)."""
        return (StepInfo, (self.t, self.u.copy(), self.result, self.fallback, self.build_time,
                           self.solve_time, self.glue_time, self.total_time,
                           self.qp_iterations, self.sqp_iterations,
                           self.predicted_states.copy(), self.predicted_inputs.copy(),
                           self.error.copy()))


def _matrix(value: Any, size: int, what: str, default: Any) -> np.ndarray:
    if value is None:
        value = default
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = arr * np.eye(size)
    elif arr.ndim == 1:
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise ModelError(f"{what} has shape {arr.shape}; give a scalar, {size} diagonal "
                         f"entries or a ({size}, {size}) matrix.")
    if not np.isfinite(arr).all() or not np.allclose(arr, arr.T):
        raise ModelError(f"{what} must be finite and symmetric.")
    return arr


@dataclass(frozen=True)
class Bounds:
    """Asymmetric limits ``lower <= value <= upper`` (scalars broadcast per entry).

    Wherever nmpc-vpc takes limits, a plain number or sequence means the symmetric
    ``|value| <= magnitude``; ``Bounds(lower, upper)`` says otherwise.
    """

    lower: Any
    upper: Any


def _bounds(value: Any, size: int, what: str, default: Any) -> tuple[np.ndarray, np.ndarray]:
    """``value``: None (default), a symmetric magnitude, or :class:`Bounds`."""
    if value is None:
        value = default
    try:
        if isinstance(value, Bounds):
            lo, hi = (np.broadcast_to(np.asarray(v, dtype=float), (size,)).copy()
                      for v in (value.lower, value.upper))
        else:
            hi = np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
            if (hi < 0).any():
                raise ModelError(f"{what} = {value!r}: a magnitude must be >= 0; use "
                                 "Bounds(lower, upper) for asymmetric limits.")
            lo = -hi
    except ValueError as exc:
        if isinstance(exc, ModelError):
            raise
        raise ModelError(f"{what} = {value!r}: give a magnitude per entry ({size} entries) "
                         "or Bounds(lower, upper).") from exc
    if np.isnan(lo).any() or np.isnan(hi).any() or (lo > hi).any():
        raise ModelError(f"{what}: lower bounds {lo} must not exceed upper bounds {hi} "
                         "(NaN is not a bound; use inf).")
    return lo, hi


class NMPC:
    """Nonlinear MPC for trajectory tracking with any registered QP solver.

    Parameters
    ----------
    model : Model
        The plant model (a planar pose model: see :class:`nmpc_vpc.models.Model`).
    reference : Reference
        The trajectory to track.
    formulation : {"rti", "ltv", "paper"}, default "rti"
        See :mod:`nmpc_vpc.condensing`.
    horizon, control_horizon : int
        ``N`` and ``Nu <= N`` (inputs held after ``Nu``); defaults 3 and 2 (the paper).
    dt : float
        Sampling period in seconds (0.1, the paper's).
    Q, R : scalar, diagonal or matrix
        Stage weights on the tracking error (or world state for ``"rti"``) and on the
        input increments; defaults ``3 I`` and ``I`` (the paper's eta1, eta2).
    Ru : optional
        Weight on ``u - u_r`` (``"ltv"``, ``"rti"``).
    terminal_cost : None, "riccati" or matrix
        ``"riccati"``: ``e_N' P e_N`` with ``P`` from the DARE of the error model
        linearized at the current terminal reference point (SPEC 3).
    terminal_scale : float
        Multiplies the terminal weight.
    input_bounds, increment_bounds : magnitude or Bounds, optional
        Limits on the formulation's input and its per-step increments. Defaults: the
        model's input limits and no increment limits; for ``"paper"``, SPEC 2's
        ``|u_e| <= (0.3, 0.6)`` and ``|Du_e| <= (0.03, 0.06)``.
    state_bounds : magnitude or Bounds, optional
        Limits on the formulation's state (default: none; ``|X_e| <= 1`` for ``"paper"``).
    soft_state_bounds : bool, default True
        Penalized slacks instead of hard rows (always hard for ``"paper"``, as printed),
        so that a robot starting far off never meets an infeasible QP.
    soft_penalty : (quadratic, linear)
        Slack penalty weights.
    discretization : {"rk4", "euler"}
        For ``"ltv"`` / ``"rti"`` (``"paper"`` is Euler, as printed).
    sqp_iters : int, default 1
        QPs per step for ``"rti"`` (more iterate towards the full NMPC solution).
    solver : str, default "daqp"
        Any registered solver; swap later with :meth:`set_solver`.
    solver_options : dict, optional
        Options for :func:`nmpc_vpc.make_solver` (``tol``, ``max_iter``, back-end ones).
    warm_start : bool, default True
        Start each solve from the shifted previous plan and multipliers.
    reuse_workspace : bool, default True
        Keep the solver's workspace between steps (in-place updates); False sets it up
        from scratch every step (a "cold" solver, for benchmarks).
    codegen : {"auto", "jit", "buffer"}, optional
        How the build function is evaluated (see :class:`nmpc_vpc.condensing.Condensed`).
        Default: the ``NMPC_VPC_CODEGEN`` environment variable, else ``"auto"``
        (compiled machine code when a C compiler is available).
    compiled_step : bool, optional
        Run each step as one compiled kernel call (:mod:`nmpc_vpc.compiled_step`: build,
        solve, check and plan without Python in between; same results). None (default):
        whenever the configuration allows it (a compiled build function, solver
        ``"daqp"`` or ``"vpcdnn"``, a kept workspace); True: require it (ModelError
        with the reason otherwise); False: always the Python path.
        :attr:`compiled_step_reason` says why a controller does not use it.

    Attributes
    ----------
    solver : Solver
        The configured back-end (:meth:`set_solver` swaps it).
    condensed : Condensed
        The compiled build function and its buffers.
    memory : StepMemory
        The state carried from step to step (previous inputs, the last successful plan
        and its multipliers), read and written by both step paths.
    compiled_step : bool
        Whether steps run as one compiled kernel call; ``compiled_step_reason`` says why
        not.
    fallbacks : dict
        Fallbacks taken since the last :meth:`reset`, by policy.
    """

    def __init__(
        self,
        model: Model,
        reference: Reference,
        *,
        formulation: str = "rti",
        horizon: int = 3,
        control_horizon: int | None = 2,
        dt: float = 0.1,
        Q: Any = None,
        R: Any = None,
        Ru: Any = None,
        terminal_cost: str | np.ndarray | None = None,
        terminal_scale: float = 1.0,
        input_bounds: Any = None,
        increment_bounds: Any = None,
        state_bounds: Any = None,
        soft_state_bounds: bool = True,
        soft_penalty: tuple[float, float] = (1e3, 1e2),
        discretization: str = "rk4",
        sqp_iters: int = 1,
        solver: str = "daqp",
        solver_options: dict[str, Any] | None = None,
        warm_start: bool = True,
        reuse_workspace: bool = True,
        codegen: str | None = None,
        compiled_step: bool | None = None,
    ) -> None:
        if formulation not in FORMULATIONS:
            raise ModelError(f"formulation {formulation!r} is unknown; use one of "
                             f"{', '.join(FORMULATIONS)}.")
        if not isinstance(reference, Reference):
            raise ModelError("reference must be a nmpc_vpc.references.Reference (circle(), "
                             "figure8(), curve(...), waypoints(...)).")
        N = horizon
        Nu = N if control_horizon is None else control_horizon
        if not (isinstance(N, (int, np.integer)) and N >= 1):
            raise ModelError(f"horizon = {horizon!r}: it must be an integer >= 1.")
        if not (isinstance(Nu, (int, np.integer)) and 1 <= Nu <= N):
            raise ModelError(f"control_horizon = {control_horizon!r}: it must be an integer "
                             f"in [1, horizon = {N}].")
        if not dt > 0:
            raise ModelError(f"dt = {dt}: the sampling period must be positive.")
        if not (isinstance(sqp_iters, int) and sqp_iters >= 1):
            raise ModelError(f"sqp_iters = {sqp_iters!r}: it must be an integer >= 1.")
        if sqp_iters > 1 and formulation != "rti":
            raise ModelError("sqp_iters > 1 needs formulation='rti' (the others are linear).")
        if formulation == "paper" and model.params.get("track") is None:
            raise ModelError("the 'paper' formulation is the differential-drive robot's "
                             "(eqs. 11-26); use 'ltv' or 'rti' for other models.")
        if model.pose is None:
            raise ModelError(f"model {model.name!r} has no pose indices: NMPC tracks planar "
                             "references and needs pose=(ix, iy, itheta).")
        if formulation != "rti" and model.nx != 3:
            raise ModelError(f"formulation {formulation!r} works on the 3-state tracking "
                             f"error; model {model.name!r} has {model.nx} states: use 'rti'.")
        nu = model.nu
        nz = model.nx if formulation == "rti" else 3
        paper = formulation == "paper"
        Qm = _matrix(Q, nz, "Q", 3.0)
        Rm = _matrix(R, nu, "R", 1.0)
        if np.linalg.eigvalsh(Rm).min() <= 0:
            raise ModelError("R must be positive definite: the QP needs a strictly convex "
                             "cost in the increments.")
        if np.linalg.eigvalsh(Qm).min() < 0:
            raise ModelError("Q must be positive semidefinite.")
        Rum = None if Ru is None else _matrix(Ru, nu, "Ru", None)
        if isinstance(terminal_cost, str) and terminal_cost != "riccati":
            raise ModelError(f"terminal_cost {terminal_cost!r} is unknown; use None, "
                             "'riccati' or a weight matrix.")
        term = terminal_cost if terminal_cost is None or isinstance(terminal_cost, str) \
            else _matrix(terminal_cost, nz if formulation == "rti" else 3, "terminal_cost",
                         None)
        lo_u, hi_u = _bounds(input_bounds, nu, "input_bounds",
                             PAPER_INPUT_BOUND if paper
                             else Bounds(model.input_lb, model.input_ub))
        lo_du, hi_du = _bounds(increment_bounds, nu, "increment_bounds",
                               PAPER_INCREMENT_BOUND if paper else np.inf)
        if state_bounds is None and paper:
            state_bounds = PAPER_STATE_BOUND
        lo_x = hi_x = None
        if state_bounds is not None:
            lo_x, hi_x = _bounds(state_bounds, nz, "state_bounds", None)
        self.settings = MPCSettings(
            model, formulation, int(N), int(Nu), float(dt), Qm, Rm, Rum, term,
            float(terminal_scale), lo_u, hi_u, lo_du, hi_du,
            None if paper else model.input_rows, lo_x, hi_x,
            soft_states=bool(soft_state_bounds) and not paper,
            soft_penalty=tuple(soft_penalty), discretization="euler" if paper
            else discretization,
        )
        self.model, self.reference = model, reference
        self.formulation, self.N, self.Nu, self.dt = formulation, int(N), int(Nu), float(dt)
        self._sqp_iters = sqp_iters
        self._warm_start_on = bool(warm_start)
        self._reuse_workspace = bool(reuse_workspace)
        self._nx, self._nu = model.nx, model.nu
        self._x_shape = (model.nx,)
        self._rti = formulation == "rti"
        if codegen is None:
            codegen = os.environ.get("NMPC_VPC_CODEGEN", "auto")
        self.condensed = _condensed(self.settings, codegen, reference)
        #: The state carried from step to step (previous inputs, last successful plan
        #: and its multipliers), shared by the compiled and the Python step.
        self.memory = StepMemory(nu, nz, self.N, self.condensed.n_dec, self.condensed.n_rows)
        self._embedded = self.condensed.has_reference
        self._flat = ca.Function("flat", [v := ca.SX.sym("v"), w := ca.SX.sym("w")],
                                 [model.reference_input(v, w)])
        if compiled_step not in (None, True, False):
            raise ModelError(f"compiled_step = {compiled_step!r}: use None (when possible), "
                             "True (required) or False (the Python path).")
        self._compiled_request = compiled_step
        self._compiled = None
        self.set_solver(solver, **(solver_options or {}))
        self.reset()

    # ------------------------------------------------------------------ configuration
    def set_solver(self, solver: str, **options: Any) -> None:
        """Swap the QP solver (any registered name) in place; keeps the plan.

        Raises (and keeps the current solver) for an unknown solver or option, or when
        ``compiled_step=True`` and the new solver has no compiled step.
        """
        new = make_solver(solver, **options)
        reason = self._compiled_step_check(new, self._reuse_workspace)
        self.solver, self.solver_name, self.solver_options = new, solver, options
        self._use_compiled_step(reason)

    def _compiled_step_check(self, solver: Any, reuse_workspace: bool) -> str | None:
        """Why a configuration would not run the compiled step (None: it would); raises
        ModelError if ``compiled_step=True`` was asked for and it cannot."""
        if self._compiled_request is False:
            return "compiled_step=False"
        reason = unsupported_reason(self.condensed, solver, reuse_workspace)
        if reason is not None and self._compiled_request:
            raise ModelError(f"compiled_step=True, but {reason}.")
        return reason

    def _use_compiled_step(self, reason: str | None) -> None:
        self._compiled: CompiledStep | None = None
        self.compiled_step_reason: str | None = reason
        if reason is None:
            warm_up(self.solver.name)  # compile (or load) the kernel now, not in a step

    @property
    def sqp_iters(self) -> int:
        """QPs per step (``"rti"``); fixed at construction."""
        return self._sqp_iters

    @property
    def warm_start(self) -> bool:
        """Start each solve from the shifted previous plan and multipliers."""
        return self._warm_start_on

    @warm_start.setter
    def warm_start(self, value: bool) -> None:
        self._warm_start_on = bool(value)
        if self._compiled is not None:  # the kernel reads it from its context
            self._compiled.set_warm_start(self._warm_start_on)

    @property
    def reuse_workspace(self) -> bool:
        """Keep the solver's workspace between steps (False: set up at every step)."""
        return self._reuse_workspace

    @reuse_workspace.setter
    def reuse_workspace(self, value: bool) -> None:
        reason = self._compiled_step_check(self.solver, bool(value))
        if bool(value) != self._reuse_workspace:
            self._reuse_workspace = bool(value)
            self.solver.reset()  # both step paths start from a fresh workspace
            self._use_compiled_step(reason)

    @property
    def compiled_step(self) -> bool:
        """Whether steps run as one compiled kernel call (see :attr:`compiled_step_reason`
        when not)."""
        return self.compiled_step_reason is None

    def reset(self, u0: Any = None) -> None:
        """Start over as a new controller: forget the plan, the previous input (``u0``:
        the input applied before t = 0) and the solver's workspace (its active set)."""
        self.memory.clear(np.zeros(self.model.nu) if u0 is None else np.asarray(u0, float))
        self._fresh = True  # no step since the reset: w_prev is not set
        self._last_out = None
        self.solver.reset()
        self._compiled = None
        # Preallocated per-step arrays (shifted linearization plan, warm start).
        self._shift_x = np.zeros((self.N + 1, self._nx))
        self._shift_u = np.zeros((self.N, self._nu))
        self._warm_start: WarmStart | None = None
        self.fallbacks = {"shifted_plan": 0, "reference_input": 0}

    @property
    def input_limits(self) -> dict[str, Any]:
        """The limits the controller enforces, in the formulation's input ``w``."""
        s = self.settings
        return {"w_lb": s.input_lb, "w_ub": s.input_ub, "dw_lb": s.du_lb, "dw_ub": s.du_ub,
                "rows": s.input_rows, "state_lb": s.state_lb, "state_ub": s.state_ub,
                "soft_states": s.soft_states}

    def formulation_input(self, u: np.ndarray, x: np.ndarray, ref0: np.ndarray) -> np.ndarray:
        """The formulation's input ``w`` for a physical input ``u`` (``u_e`` of eq. 5 for
        ``"paper"``; ``u`` itself otherwise)."""
        if self.formulation != "paper":
            return np.asarray(u, dtype=float)
        d = float(ref0[2]) - float(x[self.model.pose[2]])
        theta_e = math.atan2(math.sin(d), math.cos(d))  # eq. (3), wrapped
        return np.array([ref0[3] * math.cos(theta_e) - u[0], ref0[4] - u[1]])

    # ------------------------------------------------------------------ the step
    def step(self, x: Any, t: float) -> tuple[np.ndarray, StepInfo]:
        """Compute the input to apply at time ``t`` for the measured state ``x``.

        Returns
        -------
        u : ndarray
            Finite, within the input limits and rows (see the failure policy).
        info : StepInfo
        """
        t0 = perf_counter()
        x = np.ascontiguousarray(x, dtype=float)  # the compiled step reads C order
        if x.shape != self._x_shape:
            raise ModelError(f"state {x!r} must be a vector of {self._nx} entries.")
        ref = None if self._embedded else self.reference.window(t, self.dt, self.N)
        if self._fresh or (self._rti and self.memory.plan_state != PLAN_SHIFT):
            if not math.isfinite(x.sum()):
                raise ModelError(f"state {x!r} must be finite.")
            self._first_step_state(x, t, ref)
        if self.compiled_step_reason is None:
            # The kernel takes exactly (C-contiguous, writeable) float64 x and float t.
            done = self._step_compiled(x if x.flags.writeable else x.copy(), float(t), t0,
                                       ref)
            if done is not None:
                return done
        elif not math.isfinite(x.sum()):  # x.sum() is NaN/inf whenever an entry is
            raise ModelError(f"state {x!r} must be finite.")
        return self._step_python(x, t, t0, ref)

    def _first_step_state(self, x: np.ndarray, t: float, ref: np.ndarray | None) -> None:
        """Before a step without history: the formulation input of the previous input
        and, for RTI without a successful plan, the reference's plan (from ``x``)."""
        mem = self.memory
        window = ref if ref is not None else self.reference.window(t, self.dt, self.N)
        if self._fresh:
            mem.w_prev[:] = self.formulation_input(mem.u_prev, x, window[0])
            self._fresh = False
        if self._rti and mem.plan_state != PLAN_SHIFT:
            mem.plan_x[:], mem.plan_u[:] = self._reference_plan(window)
            mem.plan_x[0] = x
            mem.plan_state = PLAN_AS_IS

    def _step_python(self, x: np.ndarray, t: float, t0: float, ref: np.ndarray | None
                     ) -> tuple[np.ndarray, StepInfo]:
        """:meth:`step` with the configured :class:`~nmpc_vpc.Solver`, in Python."""
        N, nu, mem = self.N, self._nu, self.memory
        embedded = self._embedded
        plan_x, plan_u = self._linearization_plan()
        build_time = solve_time = 0.0
        qp_iters = it = 0
        result: QPResult | None = None
        out = None
        warm = self._warm() if self.warm_start else None
        for it in range(self.sqp_iters):
            tb = perf_counter()
            out = self.condensed.evaluate(x, mem.w_prev, t if embedded else ref, plan_x,
                                          plan_u)
            ts = perf_counter()
            if not self.reuse_workspace:
                self.solver.reset()
            result = self.solver.solve(out.qp, warm)
            te = perf_counter()
            build_time += ts - tb
            solve_time += te - ts
            qp_iters += max(result.iterations, 0)
            if not result.success:
                break
            if it + 1 < self.sqp_iters:  # full-step SQP: relinearize along the new iterate
                plan_x = (out.z_free.ravel() + out.z_jac @ result.x).reshape(N + 1, -1)
                plan_u = (out.u_free.ravel() + out.u_jac @ result.x).reshape(N, nu)
        assert out is not None and result is not None
        if embedded:
            ref = out.ref
        self._last_out = out
        fallback = None
        if result.success:
            dec = result.x
            z_plan = (out.z_free.ravel() + out.z_jac @ dec).reshape(N + 1, -1)
            u_plan = (out.u_free.ravel() + out.u_jac @ dec).reshape(N, nu)
            u = u_plan[0].copy()
            mem.plan_x[:], mem.plan_u[:] = z_plan, u_plan
            mem.plan_state, mem.plan_age = PLAN_SHIFT, 0
            mem.last_d[:] = dec
            duals = result.z_box is not None and (result.z is not None or not mem.last_z.size)
            if duals:
                mem.last_zb[:] = result.z_box
                if mem.last_z.size:
                    mem.last_z[:] = result.z
            mem.has_warm, mem.has_duals = 1, int(duals)
            mem.w_prev[:] = self.formulation_input(u, x, ref[0])
            mem.u_prev[:] = u
        else:
            z_plan, u_plan = out.z_free.copy(), out.u_free.copy()
            u, fallback = self._fall_back(x, ref)
        total = perf_counter() - t0
        info = StepInfo(t, u, result, fallback, build_time, solve_time,
                        total - build_time - solve_time, total, qp_iters,
                        it + 1, z_plan, u_plan, out.error.copy())
        return u, info

    def _step_compiled(self, x: np.ndarray, t: float, t0: float, ref: np.ndarray | None
                       ) -> tuple[np.ndarray, StepInfo] | None:
        """:meth:`step` as one kernel call (None: let the Python path take this step)."""
        if ref is not None:
            self.condensed.set_reference(ref)
        cs = self._compiled
        if cs is None:
            if not math.isfinite(x.sum()):
                raise ModelError(f"state {x!r} must be finite.")
            try:
                cs = self._compiled = CompiledStep(self, x, t)
            except SetupFailed:
                return None  # the Python path solves this step (and reports the failure)
            except LayoutError as exc:
                self.compiled_step_reason = str(exc)
                return None
            self._last_out = self.condensed._output
        rec = np.zeros(cs.rec_len)  # the hot path: one kernel call
        code = cs.kernel(cs.ctx, x, t, rec)
        if code == SOLVED:
            u = rec[:self._nu]  # the record starts with u
            return u, _RecordStepInfo(t, u, None, perf_counter() - t0, cs, rec, None)
        if code == BAD_STATE:
            raise ModelError(f"state {x!r} must be finite.")
        if code == RESTRUCTURED:
            self._compiled = None  # set up again on a later step
            return None
        out = self.condensed._output
        result = (cs.infeasible_result(out.qp.trivially_infeasible()) if code == IMPOSSIBLE
                  else None)
        u, fallback = self._fall_back(x, out.ref if ref is None else ref)
        return u, _RecordStepInfo(t, u, fallback, perf_counter() - t0, cs, rec, result)

    @property
    def last_qp(self) -> QP | None:
        """A copy of the QP of the last step (for export), or None before the first."""
        return None if self._last_out is None else self._last_out.qp.copy()

    # ------------------------------------------------------------------ helpers
    def _reference_plan(self, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = self.model
        plan_x = np.zeros((self.N + 1, m.nx))
        plan_x[:, list(m.pose)] = ref[:, :3]
        plan_u = np.array([np.asarray(self._flat(r[3], r[4])).ravel() for r in ref[:-1]])
        return plan_x, plan_u

    def _linearization_plan(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """RTI: the last successful plan shifted by one stage (the last repeated), or the
        reference's plan before there is one (see :meth:`_first_step_state`)."""
        if self.formulation != "rti":
            return None, None
        mem = self.memory
        if mem.plan_state != PLAN_SHIFT:
            return mem.plan_x, mem.plan_u
        px, pu, sx, su = mem.plan_x, mem.plan_u, self._shift_x, self._shift_u
        sx[:-1], sx[-1] = px[1:], px[-1]
        su[:-1], su[-1] = pu[1:], pu[-1]
        return sx, su

    def _warm(self) -> WarmStart | None:
        """Shifted last decision (increments move up one stage) and its multipliers.

        One WarmStart and its array are reused from step to step (no allocation).
        """
        mem = self.memory
        if not mem.has_warm:
            return None
        d = mem.last_d
        ws = self._warm_start
        if ws is None:
            ws = self._warm_start = WarmStart(np.zeros_like(d))
        k, nu, x = self._nu * self.Nu, self._nu, ws.x
        x[:k - nu] = d[nu:k]
        x[k - nu:k] = 0.0
        x[k:] = d[k:]  # slacks
        duals = mem.has_duals == 1
        ws.z = mem.last_z if duals and mem.last_z.size else None
        ws.z_box = mem.last_zb if duals else None
        return ws

    def _physical_input(self, w: np.ndarray, x: np.ndarray, ref0: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`formulation_input`."""
        if self.formulation != "paper":
            return w
        d = float(ref0[2]) - float(x[self.model.pose[2]])
        theta_e = math.atan2(math.sin(d), math.cos(d))
        return np.array([ref0[3] * math.cos(theta_e) - w[0], ref0[4] - w[1]])

    def _saturate(self, u: np.ndarray, x: np.ndarray, ref0: np.ndarray) -> np.ndarray:
        """Clip a fallback input to the controller's limits, then to the model's.

        The formulation's input (``u_e`` for ``"paper"``) is clipped to its bounds and its
        increments from the last applied one; the physical input then to the model's
        limits, and scaled towards zero until the input rows hold: safety last.
        """
        m, s = self.model, self.settings
        w = self.formulation_input(np.asarray(u, dtype=float), x, ref0)
        w_prev = self.memory.w_prev
        w = np.clip(w, w_prev + s.du_lb, w_prev + s.du_ub)
        w = np.clip(w, s.input_lb, s.input_ub)
        u = np.clip(self._physical_input(w, x, ref0), m.input_lb, m.input_ub)
        if m.input_rows is not None:
            C, d = m.input_rows
            load = C @ u
            over = load > d
            if over.any():
                u = u * float(np.min(d[over] / load[over]))
        return np.where(np.isfinite(u), u, 0.0)

    def _fall_back(self, x: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, str]:
        """The failure policy (module docstring) for a step whose QP was not solved:
        the input and its policy; counted, and written to the memory (no warm start
        from this step)."""
        mem = self.memory
        mem.plan_age += 1
        if mem.plan_state == PLAN_SHIFT and mem.plan_age < self.N:
            u, fallback = self._saturate(mem.plan_u[mem.plan_age], x, ref[0]), "shifted_plan"
        else:
            u_r = np.asarray(self._flat(ref[0, 3], ref[0, 4])).ravel()
            u, fallback = self._saturate(u_r, x, ref[0]), "reference_input"
        self.fallbacks[fallback] += 1
        mem.has_warm = 0
        mem.w_prev[:] = self.formulation_input(u, x, ref[0])
        mem.u_prev[:] = u
        return u, fallback

    def __repr__(self) -> str:
        return (f"NMPC({self.model.name}, formulation={self.formulation!r}, N={self.N}, "
                f"Nu={self.Nu}, solver={self.solver_name!r})")


_CONDENSED_CACHE: dict[tuple[str, str, str], Condensed] = {}


def _condensed(settings: MPCSettings, codegen: str, reference: Reference) -> Condensed:
    """A build function for ``settings`` with buffers of its own.

    Deriving and compiling the function is the expensive part, so it is cached by the
    problem's settings (and the reference, when embedded); every controller gets a
    clone with its own evaluation buffers, since evaluation results are buffer views.
    """
    fn = getattr(reference, "function", None)  # a CasADi curve: embed it in the build
    ref_key = "" if fn is None else hashlib.sha256(fn.serialize().encode()).hexdigest()
    key = (settings.key(), codegen, ref_key)
    c = _CONDENSED_CACHE.get(key)
    if c is None:
        c = _CONDENSED_CACHE[key] = Condensed(settings, codegen, fn)
    return c.clone()
