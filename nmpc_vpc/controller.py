"""The NMPC controller: it configures a control step and dispatches to it.

>>> import nmpc_vpc as nv
>>> sc = nv.scenarios.paper_circle()
>>> ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", solver="daqp")
>>> u, info = ctrl.step(sc.x0, 0.0)
>>> info.result.status.value, u.shape
('solved', (2,))

Each :meth:`NMPC.step` builds the QP (one evaluation of the compiled CasADi build
function), solves it with the configured back-end (workspace kept between steps, warm
start from the shifted previous plan), and returns the first input of the plan. What a
step does is :mod:`nmpc_vpc.step`'s: the compiled step (:mod:`nmpc_vpc.step.compiled`,
one kernel call) whenever the configuration allows it, the Python step
(:mod:`nmpc_vpc.step.python_step`) otherwise, both over the same functions and the same
memory. When a QP is not ``solved`` by our residual check, the failure policy
(:mod:`nmpc_vpc.step.policy`) chooses a safe input; every fallback is counted and
reported in :class:`~nmpc_vpc.StepInfo`.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from time import perf_counter
from typing import Any

import numpy as np

from .condensing import BUILD_CACHE
from .errors import ModelError, NonFiniteError
from .formulations.base import Formulation
from .formulations.error import ErrorFormulation
from .formulations.ocp import OcpTranscription
from .formulations.rti import RTIFormulation
from .models import Model
from .problem import Problem
from .qp import QP
from .references import Reference
from .settings import AUTO_STRUCTURED_FROM, ControllerOptions
from .solvers import Solver, make_solver
from .solvers.daqp_capi import LayoutError
from .step import (
    FLAG_PLAN,
    PLAN_AS_IS,
    PLAN_SHIFT,
    CompiledStep,
    FallbackPolicy,
    PythonStep,
    SetupFailed,
    StepInfo,
    StepMemory,
    formulation_input,
    load_stage,
    load_step_kernel,
    unsupported_reason,
)
from .step.compiled import ready as kernel_ready
from .step.parameters import StageParameters
from .step.structured import StructuredStep
from .tracking import tracking_problem


class NMPC:
    """Nonlinear MPC with any registered QP solver.

    Two ways to state what it controls:

    - ``NMPC(problem, **options)``: any :class:`~nmpc_vpc.Problem` (any model, outputs,
      constraints, parameters), solved by real-time iterations; ``options`` are only
      how to solve it (:data:`~nmpc_vpc.settings.RUNTIME_OPTIONS`).
    - ``NMPC(model, reference, **options)``: a planar vehicle tracking a curve in time,
      the problem nmpc-vpc started from, stated by the options.

    Parameters
    ----------
    model : Problem or Model
        The problem, or the plant model of a tracking controller (a planar pose model:
        see :class:`nmpc_vpc.models.Model`).
    reference : Reference, optional
        The trajectory to track (tracking controllers only).
    **options
        The fields of :class:`~nmpc_vpc.settings.ControllerOptions` (each documented
        there): ``formulation`` ("rti", "ltv", "paper"), ``horizon``,
        ``control_horizon``, ``dt``, the weights ``Q``, ``R``, ``Ru``,
        ``terminal_cost``, ``terminal_scale``, the limits ``input_bounds``,
        ``increment_bounds``, ``state_bounds``, ``soft_state_bounds``,
        ``soft_penalty``, ``discretization``, ``sqp_iters``, ``solver``,
        ``solver_options``, ``warm_start``, ``reuse_workspace``, ``codegen``,
        ``compiled_step``. An unknown keyword is a :class:`~nmpc_vpc.ModelError`
        naming the closest option.

    Attributes
    ----------
    options : ControllerOptions
        The options as given (defaults filled in).
    problem : Problem or None
        The problem solved (a tracking controller's ``"rti"`` one is
        :func:`nmpc_vpc.tracking.tracking_problem`; None for ``"ltv"`` and ``"paper"``).
    settings : TrackingSettings or None
        A tracking controller's problem as its options define it (None with a Problem).
    transcription : Formulation
        The problem transcribed into the pieces of a condensed QP
        (:mod:`nmpc_vpc.formulations`).
    parameters : StageParameters
        The stage parameters and their sources (:meth:`set_parameters`).
    solver : Solver
        The configured back-end (:meth:`set_solver` swaps it).
    condensed : Condensed
        The compiled build function and its buffers.
    memory : StepMemory
        The state carried from step to step (previous inputs, the last successful plan
        and its multipliers), read and written by both step paths.
    policy : FallbackPolicy
        The failure policy; :attr:`fallbacks` counts what it did.
    compiled_step : bool
        Whether steps run as one compiled kernel call; ``compiled_step_reason`` says why
        not.
    """

    def __init__(self, model: Problem | Model, reference: Reference | None = None,
                 **options: Any) -> None:
        if isinstance(model, Problem):
            if reference is not None:
                raise ModelError("NMPC(problem, reference): a Problem states its own "
                                 "reference (Problem.reference); give the problem alone.")
            opts = ControllerOptions.for_problem(**options)
            self.problem, self.settings = model, None
            self.model, self.reference = model.model, None
            f: Formulation = RTIFormulation(model)
        else:
            opts = ControllerOptions.from_keywords(**options)
            s = self.settings = opts.resolve(model, reference)
            self.model, self.reference = model, reference
            if s.formulation == "rti":
                self.problem = tracking_problem(s, reference)
                f = RTIFormulation(self.problem)
            else:
                self.problem = None
                f = ErrorFormulation(s, reference)
        self.options, self.transcription = opts, f
        self.formulation, self.N, self.Nu, self.dt = f.name, f.N, f.Nu, f.dt
        self.policy = FallbackPolicy(f)
        solver = make_solver(opts.solver, **(opts.solver_options or {}))
        self.ocp: OcpTranscription | None = None
        self.qp_form = resolve_qp_form(opts.qp_form, solver.info.structured_only, f,
                                       opts.condensed_horizon is not None)
        if self.qp_form == "structured":  # §12: no build function, the stage functions
            self.ocp = OcpTranscription(self.problem)
            self.condensed = None
            self.parameters = StageParameters(f, np.zeros((f.N + 1) * f.n_params))
            self.memory = StepMemory(self.model.nu, f.nz, f.N, 0, 0)
            self._python = StructuredStep(self.ocp, self.memory, self.policy,
                                          self.parameters, solver, opts.sqp_iters,
                                          opts.codegen_mode, opts.condensed_horizon)
        else:
            self.condensed = c = BUILD_CACHE.get(f, opts.codegen_mode)
            self.parameters = StageParameters(f, c.parameter_input)
            self.memory = StepMemory(self.model.nu, f.nz, f.N, c.n_dec, c.n_rows)
            self._python = PythonStep(f, c, self.memory, self.policy, opts.sqp_iters, solver,
                                      opts.warm_start, opts.reuse_workspace)
        self.solver_name, self.solver_options = opts.solver, dict(opts.solver_options or {})
        self._x_shape = (self.model.nx,)
        self._linearizes = f.linearizes
        self._dynamic = self.parameters.dynamic
        self._use_compiled_step(self._compiled_step_check(solver, opts.reuse_workspace))
        self.reset()

    # ------------------------------------------------------------------ configuration
    @property
    def solver(self) -> Solver:
        """The QP solver (:meth:`set_solver` swaps it)."""
        return self._python.solver

    def set_solver(self, solver: str, **options: Any) -> None:
        """Swap the QP solver (any registered name) in place; keeps the plan.

        Raises (and keeps the current solver) for an unknown solver or option, when
        ``compiled_step=True`` and the new solver has no compiled step, or for a solver of
        stage-structured QPs in a controller of the condensed one.
        """
        new = make_solver(solver, **options)
        if new.info.structured_only and self.ocp is None:
            raise ModelError(f"solver {solver!r} solves stage-structured QPs only, and this "
                             "controller builds the condensed QP: make one with "
                             "qp_form='structured' (or 'auto').")
        reason = self._compiled_step_check(new, self.reuse_workspace)
        self._python.solver, self.solver_name, self.solver_options = new, solver, options
        self._use_compiled_step(reason)

    def _compiled_step_check(self, solver: Solver, reuse_workspace: bool) -> str | None:
        """Why a configuration would not run the compiled step (None: it would); raises
        ModelError if ``compiled_step=True`` was asked for and it cannot."""
        request = self.options.compiled_step
        if request is False:
            return "compiled_step=False"
        if self.ocp is not None:
            reason = self._python.compiled_reason(solver)
        else:
            reason = unsupported_reason(self.condensed, solver.name, solver.options,
                                        reuse_workspace)
        if reason is not None and request:
            raise ModelError(f"compiled_step=True, but {reason}.")
        return reason

    def _use_compiled_step(self, reason: str | None) -> None:
        self._drop_compiled_step()
        self.compiled_step_reason: str | None = reason
        if self.ocp is not None:  # the structured step owns its compiled step
            self._python.use_compiled(reason is None)
        elif reason is None:  # compile (or load) the kernel and the stage now, not in a step
            # (but for callbacks compiled for the QP's sizes, vpcdnn's solve: they compile
            # when the stage is set up on the first QP, docs/formulation.md §7.9)
            load_step_kernel()
            load_stage(self.solver.name)

    def _drop_compiled_step(self) -> None:
        """Forget the compiled step (the next step sets one up), and tell the memory
        (which a batch's kernel asks, :func:`nmpc_vpc.step.compiled.ready`)."""
        self._compiled = None
        self.memory.kernel_ready = 0

    @property
    def sqp_iters(self) -> int:
        """QPs per step (``"rti"``); fixed at construction."""
        return self._python.sqp_iters

    @property
    def warm_start(self) -> bool:
        """Start each solve from the shifted previous plan and multipliers."""
        return self._python.warm_start

    @warm_start.setter
    def warm_start(self, value: bool) -> None:
        self._python.warm_start = bool(value)
        if self._compiled is not None:  # the kernel reads it from its context
            self._compiled.set_warm_start(bool(value))

    @property
    def reuse_workspace(self) -> bool:
        """Keep the solver's workspace between steps (False: set up at every step)."""
        return self._python.reuse_workspace

    @reuse_workspace.setter
    def reuse_workspace(self, value: bool) -> None:
        reason = self._compiled_step_check(self.solver, bool(value))
        if bool(value) != self.reuse_workspace:
            self._python.reuse_workspace = bool(value)
            self.solver.reset()  # both step paths start from a fresh workspace
            self._use_compiled_step(reason)

    @property
    def compiled_step(self) -> bool:
        """Whether steps run as one compiled kernel call (see :attr:`compiled_step_reason`
        when not)."""
        return self.compiled_step_reason is None

    @property
    def fallbacks(self) -> dict[str, int]:
        """Fallbacks taken since the last :meth:`reset`, by policy."""
        return self.policy.counts

    def reset(self, u0: Any = None) -> None:
        """Start over as a new controller: forget the plan, the previous input (``u0``:
        the input applied before t = 0, default zeros) and the solver's workspace."""
        nu = self.model.nu
        given = np.zeros(nu) if u0 is None else u0
        try:
            u0 = np.asarray(given, dtype=float) if not np.iscomplexobj(given) else None
        except (TypeError, ValueError):
            u0 = None
        if u0 is None or u0.shape != (nu,) or not np.isfinite(u0).all():
            raise ModelError(f"u0 = {given!r}: the previous input must be {nu} finite real "
                             "numbers.")
        self.memory.clear(u0)  # kernel_ready included
        self._fresh = True  # no step since the reset: w_prev is not set
        self._has_qp = False
        if self.ocp is not None:
            self._python.reset()  # its compiled step's multipliers too
        else:
            self.solver.reset()
        self._compiled = None
        self.policy.reset()

    @property
    def input_limits(self) -> dict[str, Any]:
        """The limits the controller enforces, in the formulation's input ``w``."""
        f = self.transcription
        if self.settings is not None:
            s = self.settings
            states = (s.state_lb, s.state_ub, s.soft_states)
        else:
            r = self.problem.resolved
            states = (r.state_lb, r.state_ub, self.problem.soft_state_bounds)
        return {"w_lb": f.input_lb, "w_ub": f.input_ub, "dw_lb": f.du_lb, "dw_ub": f.du_ub,
                "rows": f.input_rows, "state_lb": states[0], "state_ub": states[1],
                "soft_states": states[2]}

    def formulation_input(self, u: np.ndarray, x: np.ndarray, params0: np.ndarray
                          ) -> np.ndarray:
        """The formulation's input ``w`` for a physical input ``u`` at the state ``x``
        and the stage-0 parameters ``params0`` (``u_e`` of eq. 5 for ``"paper"``, whose
        parameters are the reference sample; ``u`` itself otherwise)."""
        return formulation_input(u, x, params0, self.transcription.heading)

    def set_parameters(self, values: Any, name: str = "p") -> None:
        """Set stage parameters for the next steps (kept until set again).

        Parameters
        ----------
        values : array_like
            ``(size,)`` for every stage, or ``(N + 1, size)``, one row per stage
            ``0..N`` (stage ``k`` is the time ``t + k dt`` of the step).
        name : str
            The block: ``"p"`` (the problem's parameters), ``"y_ref"``, ``"y_ref_N"``
            (:attr:`parameters` ``.names``). A block given by a callable or a CasADi
            expression of time cannot be set.
        """
        self.parameters.set(name, values)

    def set_reference(self, y_ref: Any, terminal: Any = None) -> None:
        """Set the output reference ``y_ref`` (and the terminal one) for the next steps:
        a setpoint ``(ny,)`` or one row per stage ``(N + 1, ny)``."""
        self.parameters.set("y_ref", y_ref)
        if terminal is not None:
            self.parameters.set("y_ref_N", terminal)

    # ------------------------------------------------------------------ the step
    def step(self, x: Any, t: float) -> tuple[np.ndarray, StepInfo]:
        """Compute the input to apply at time ``t`` for the measured state ``x``.

        Returns
        -------
        u : ndarray
            Finite, within the input limits and rows (see the failure policy).
        info : StepInfo

        Raises
        ------
        ModelError
            ``x`` is not ``nx`` finite numbers, or ``t`` not a finite time.
        """
        t0 = perf_counter()
        # Fast paths for what a control loop passes (the checks cost a microsecond
        # otherwise): a C-ordered, writeable float64 state; a float time.
        if not (type(x) is np.ndarray and x.dtype is _FLOAT and x.shape == self._x_shape
                and x.flags.c_contiguous and x.flags.writeable):
            x = self._state(x)
        if type(t) is not float or t - t != 0.0:  # t - t is NaN for inf and NaN
            t = _time(t)
        if self._dynamic:  # stage parameters from Python callables of time
            self.parameters.refresh(t)
        if self._fresh or (self._linearizes and self.memory.flags[FLAG_PLAN] != PLAN_SHIFT):
            _check_state(x)
            self._first_step_state(x, t)
        self._has_qp = True
        self._t_last = t
        if self.compiled_step_reason is None and self.ocp is None:
            cs = self._compiled or self._set_up_compiled_step(x, t)
            if cs is not None:
                done = cs(x, t, t0)
                if done is not None:
                    return done
                self._drop_compiled_step()  # the QP no longer fits the stage: later
        elif self.compiled_step_reason is not None:  # (the compiled kernels check it)
            _check_state(x)
        return self._python(x, t, t0)

    @property
    def structured_step(self) -> StructuredStep | None:
        """The step of the stage-structured QP (``qp_form="structured"``; its
        ``compiled`` attribute is the compiled step when it runs), or None."""
        return self._python if self.ocp is not None else None

    @property
    def kernel_step(self) -> CompiledStep | None:
        """The compiled step when this controller's next step is nothing but its kernel
        call (None otherwise: :meth:`step` has work to do first, a first step, a plan to
        make, stage parameters from Python callables). For running many controllers'
        kernels together (:class:`nmpc_vpc.batch.ControllerBatch`, whose kernel asks
        the same question, :func:`nmpc_vpc.step.compiled.ready`), each then finished
        by :meth:`finish_kernel_step`."""
        cs = self._compiled
        return cs if cs is not None and kernel_ready(cs.ctx) else None

    def finish_kernel_step(self, compiled: CompiledStep, code: int, x: np.ndarray,
                           t: float, t0: float, rec: np.ndarray
                           ) -> tuple[np.ndarray, StepInfo]:
        """The rest of a step whose kernel ran outside :meth:`step`.

        Parameters
        ----------
        compiled : CompiledStep
            The :attr:`kernel_step` whose kernel ran.
        code : int
            The kernel's return code.
        x : ndarray
            The measured state it stepped from; ``t``: the step's time.
        t0 : float
            The step's start on ``perf_counter``.
        rec : ndarray
            The record the kernel wrote.

        Returns
        -------
        u : ndarray
            What :meth:`step` returns for this step (the failure policy's input when
            the QP was not solved; the Python step's when the QP no longer fit the
            solver's workspace).
        info : StepInfo
        """
        self._t_last = t
        done = compiled.finish(code, x, t, t0, rec)
        if done is not None:
            return done
        self._drop_compiled_step()  # the QP no longer fits the stage: set it up later
        return self._python(x, t, t0)

    def _state(self, x: Any) -> np.ndarray:
        """The measured state as the step takes it (C-ordered, writeable float64)."""
        if np.iscomplexobj(x):
            raise ModelError(f"state {x!r} is complex: a state is {self.model.nx} real "
                             "numbers.")
        try:
            arr = np.array(x, dtype=float, order="C")  # a copy: writeable, C order
        except (TypeError, ValueError) as exc:
            raise ModelError(f"state {x!r}: give {self.model.nx} real numbers.") from exc
        if arr.shape != self._x_shape:
            raise ModelError(f"state {x!r} must be a vector of {self.model.nx} entries.")
        return arr

    def _first_step_state(self, x: np.ndarray, t: float) -> None:
        """Before a step without history: the formulation input of the previous input
        and, for RTI without a successful plan, the problem's initial plan (from ``x``,
        §11.4)."""
        mem = self.memory
        params = self.parameters.at(t)
        if self._fresh:
            mem.w_prev[:] = self.formulation_input(mem.u_prev, x, params[0])
            self._fresh = False
        if self._linearizes and mem.plan_state != PLAN_SHIFT:
            mem.plan_x[:], mem.plan_u[:] = self.transcription.initial_plan(x, params,
                                                                           mem.u_prev)
            mem.plan_state = PLAN_AS_IS

    def _set_up_compiled_step(self, x: np.ndarray, t: float) -> CompiledStep | None:
        """The compiled step, set up on this step's QP (None: the Python step takes this
        step, and reports why the solver could not be set up)."""
        _check_state(x)
        solver = self.solver
        try:
            self._compiled = CompiledStep(
                self.transcription, self.condensed, self.memory, self.policy, solver.name,
                solver.options, self.sqp_iters, self.warm_start, x, t)
        except SetupFailed:
            return None
        except LayoutError as exc:
            self.compiled_step_reason = str(exc)
            return None
        if not self._dynamic:  # its kernel alone may run the next steps (kernel_step)
            self.memory.kernel_ready = self._compiled.id
        return self._compiled

    @property
    def last_parameters(self) -> np.ndarray | None:
        """The stage parameters the last step's QP was built with, ``(N + 1,
        n_params)`` (a copy; blocks: :attr:`parameters`), or None before the first."""
        if not self._has_qp:
            return None
        if self.condensed is None:  # the stage functions computed them: again, here
            return self.parameters.at(self._t_last)
        return self.condensed.output.params.copy()

    @property
    def last_qp(self) -> QP | None:
        """A copy of the QP of the last step (for export), or None before the first (and
        for a structured QP whose data were not finite)."""
        if not self._has_qp:
            return None
        if self.condensed is None:  # the structured QP, sparse (data not finite: None)
            try:
                return self._python.qp.to_qp(check_convexity=False)
            except NonFiniteError:
                return None
        return self.condensed.output.qp.copy()

    def __repr__(self) -> str:
        what = self.problem.name if self.settings is None else self.model.name
        return (f"NMPC({what}, formulation={self.formulation!r}, N={self.N}, "
                f"Nu={self.Nu}, solver={self.solver_name!r})")


# help(NMPC) and IDEs that read signatures at run time show the options as keywords.
NMPC.__init__.__signature__ = inspect.Signature(  # type: ignore[attr-defined]
    [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD),
     inspect.Parameter("model", inspect.Parameter.POSITIONAL_OR_KEYWORD,
                       annotation=Problem | Model),
     inspect.Parameter("reference", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=None,
                       annotation=Reference | None)]
    + [inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default,
                         annotation=f.type) for f in dataclasses.fields(ControllerOptions)])


_FLOAT = np.dtype(float)


def _time(t: Any) -> float:
    """The step's time as a float; a ModelError unless it is a finite real number."""
    real = isinstance(t, (int, float, np.integer, np.floating)) and not isinstance(
        t, (bool, np.bool_))
    if not (real and math.isfinite(t)):
        raise ModelError(f"t = {t!r}: the time of a step must be a finite number of seconds.")
    return float(t)


def _check_state(x: np.ndarray) -> None:
    if not math.isfinite(x.sum()):  # x.sum() is NaN/inf whenever an entry is
        raise ModelError(f"state {x!r} must be finite.")


def resolve_qp_form(qp_form: str | None, structured_only: bool, f: Formulation,
                    condensing: bool = False) -> str:
    """The QP a controller builds: ``qp_form``, with None and ``"auto"`` resolved (see
    :class:`~nmpc_vpc.settings.ControllerOptions`; ``condensing``: a
    ``condensed_horizon`` was given, which is of the structured QP); a ModelError where
    the solver cannot take the QP asked for."""
    if qp_form is None:  # the QP the solver takes
        qp_form = "structured" if structured_only or condensing else "condensed"
    if qp_form == "auto" and condensing:
        qp_form = "structured"
    if qp_form == "auto":
        long = f.name == "rti" and f.Nu == f.N >= AUTO_STRUCTURED_FROM
        qp_form = "structured" if structured_only or long else "condensed"
    if qp_form == "condensed" and structured_only:
        raise ModelError("this solver solves stage-structured QPs only: use "
                         "qp_form='structured' (or 'auto'), or another solver.")
    if qp_form == "structured" and f.name != "rti":
        raise ModelError(f"qp_form = 'structured' (asked for, or the only QP this solver "
                         f"takes): the structured QP is the real-time iteration's, not "
                         f"{f.name!r}'s; use formulation='rti' (or a Problem).")
    return qp_form
