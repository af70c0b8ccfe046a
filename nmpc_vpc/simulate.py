"""Closed-loop simulation: an NMPC controller driving a plant, recorded in a SimResult.

>>> import nmpc_vpc as nv
>>> res = nv.simulate(nv.scenarios.paper_circle(), solver="daqp", formulation="ltv",
...                   duration=3.0)
>>> res.state.shape, res.input.shape
((31, 3), (30, 2))
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from .checks import is_real
from .controller import NMPC
from .errors import LowSuccessWarning, ModelError
from .margins import closed_loop_margins
from .models import Model, tracking_error
from .problem import Problem
from .qp import QP
from .scenarios import Scenario, get_scenario, same_setting
from .sim_result import SimResult
from .step import StepInfo

PLANTS = ("auto", "exact", "rk4", "cvodes")
#: :func:`simulate` warns (:class:`~nmpc_vpc.errors.LowSuccessWarning`) at the end of a run
#: in which a smaller fraction of the QPs was solved.
WARN_BELOW = 0.9


def plant_stepper(model: Model, dt: float, plant: str = "auto"
                  ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``x_next = step(x, u)`` over ``dt`` for the simulated plant.

    ``"exact"``: the model's closed form (the unicycle); ``"cvodes"``: CasADi's CVODES
    integrator (tolerances 1e-10); ``"rk4"``: RK4 with 20 sub-steps; ``"auto"``: exact
    where available, else CVODES.
    """
    if plant not in PLANTS:
        raise ModelError(f"plant {plant!r} is unknown; use one of {', '.join(PLANTS)}.")
    if plant == "auto":
        plant = "exact" if model.exact_step is not None else "cvodes"
    if plant == "exact":
        if model.exact_step is None:
            raise ModelError(f"model {model.name!r} has no closed-form step; use "
                             "plant='cvodes' or 'rk4'.")
        exact = model.exact_step
        return lambda x, u: exact(x, u, dt)
    if plant == "rk4":
        F = model.discretize(dt, "rk4", steps=20)
    else:
        F = ca.integrator("plant", "cvodes", {"x": model.x, "p": model.u, "ode": model.ode},
                          0.0, dt, {"abstol": 1e-10, "reltol": 1e-10})
        F = ca.Function("plant_step", [model.x, model.u],
                        [F(x0=model.x, p=model.u)["xf"]])
    return lambda x, u: np.asarray(F(x, u)).ravel()


def simulate(
    scenario: Scenario | str | None = None,
    *,
    controller: NMPC | None = None,
    solver: str | None = None,
    formulation: str | None = None,
    horizon: int | None = None,
    control_horizon: int | None = None,
    terminal_cost: Any = None,
    solver_options: dict[str, Any] | None = None,
    duration: float | None = None,
    x0: Any = None,
    plant: str = "auto",
    input_noise: Any = None,
    disturbance: Any = None,
    seed: int = 0,
    record_qps: bool = False,
    on_step: Callable[[int, int], None] | None = None,
    **controller_options: Any,
) -> SimResult:
    """Run a closed loop and record it.

    Parameters
    ----------
    scenario : Scenario or str
        The experiment (or its registered name). Its controller settings are the
        defaults; the keywords below override them.
    controller : NMPC, optional
        A ready controller (then solver, formulation, horizons and other controller
        options must not be given).
    solver, formulation, horizon, control_horizon, terminal_cost, solver_options
        Controller settings (see :class:`nmpc_vpc.NMPC`).
    duration : float, optional
        Seconds (default: the scenario's).
    x0 : array, optional
        Initial state (default: the scenario's).
    plant : {"auto", "exact", "cvodes", "rk4"}
        How the plant is integrated (see :func:`plant_stepper`).
    input_noise : float or array, optional
        Standard deviation of Gaussian noise added to the applied input.
    disturbance : float, array or callable, optional
        Additive state disturbance after each step: a standard deviation, or
        ``f(t, x) -> dx``.
    seed : int
        Seed of the noise generator (recorded).
    record_qps : bool
        Keep every step's QP in :attr:`SimResult.qps` (for export).
    on_step : callable, optional
        ``on_step(k, K)`` after each step (progress bars).
    **controller_options
        Further :class:`nmpc_vpc.NMPC` keywords (Q, R, terminal_scale, ...).

    See Also
    --------
    nmpc_vpc.simulate_batch : many closed loops at once, their steps batched.
    """
    if isinstance(scenario, str):
        scenario = get_scenario(scenario)
    given = controller_settings(solver=solver, formulation=formulation, horizon=horizon,
                                control_horizon=control_horizon, terminal_cost=terminal_cost,
                                solver_options=solver_options, **controller_options)
    ctrl = make_controller(scenario, controller, given)
    loop = ClosedLoop(scenario, ctrl, given, duration=duration, x0=x0, plant=plant,
                      input_noise=input_noise, disturbance=disturbance, seed=seed,
                      record_qps=record_qps)
    for k in range(loop.K):
        u, info = ctrl.step(loop.x, loop.time[k])
        loop.record(k, u, info)
        if on_step is not None:
            on_step(k, loop.K)
    return loop.result()


def controller_settings(**settings: Any) -> dict[str, Any]:
    """The controller settings a run was given (those that are not None)."""
    return {k: v for k, v in settings.items()
            if v is not None or k not in ("solver", "formulation", "horizon",
                                          "control_horizon", "terminal_cost",
                                          "solver_options")}


def make_controller(scenario: Scenario | None, controller: NMPC | None,
                    given: dict[str, Any]) -> NMPC:
    """The run's controller: ``controller`` itself, or the scenario's with ``given``."""
    if scenario is None and controller is None:
        raise ModelError("simulate needs a scenario, or a controller with x0 and duration.")
    if controller is not None:
        if given:
            raise ModelError(f"simulate got a ready controller and controller options "
                             f"{sorted(given)}: configure the controller instead.")
        return controller
    opts = {**scenario.controller, **given}
    if scenario.problem is not None:
        return _problem_controller(scenario.problem, opts)
    return NMPC(scenario.model, scenario.reference, **opts)


class ClosedLoop:
    """One closed loop while it runs: the plant, its noise, and the arrays of a
    :class:`SimResult`, filled step by step (:func:`simulate` and
    :func:`nmpc_vpc.simulate_batch` drive it; arguments as :func:`simulate`'s).

    Attributes
    ----------
    x : ndarray
        The plant's state now (the next step's measurement).
    time : (K + 1,) array
        Sample times; ``K``: steps.
    """

    def __init__(self, scenario: Scenario | None, ctrl: NMPC, given: dict[str, Any], *,
                 duration: float | None, x0: Any, plant: str, input_noise: Any,
                 disturbance: Any, seed: int, record_qps: bool,
                 meta: dict[str, Any] | None = None) -> None:
        self.scenario, self.ctrl, self.given = scenario, ctrl, given
        model, dt = ctrl.model, ctrl.dt
        self.ref = ctrl.reference if ctrl.reference is not None else (
            scenario.reference if scenario is not None else None)
        self.problem = problem = ctrl.problem
        if scenario is not None and abs(scenario.dt - dt) > 1e-12 and "dt" not in given:
            raise ModelError(f"controller dt = {dt} differs from the scenario's "
                             f"{scenario.dt}.")
        x = np.asarray(scenario.x0 if x0 is None else x0, dtype=float).copy() \
            if (x0 is not None or scenario is not None) else None
        if x is None:
            raise ModelError("simulate needs x0 when no scenario is given.")
        if x.shape != (model.nx,) or not np.isfinite(x).all():
            raise ModelError(f"x0 = {x!r}: give {model.nx} finite numbers.")
        T = duration if duration is not None else scenario.duration if scenario else None
        if not (is_real(T) and math.isfinite(T) and T > 0):
            raise ModelError(f"duration = {T!r}: give a positive, finite number of seconds.")
        self.K = K = round(T / dt)
        if K < 1:
            raise ModelError(f"duration = {T!r} is shorter than half a sample (dt = {dt}): "
                             "give at least one control step.")
        self.plant, self.seed, self.record_qps = plant, seed, record_qps
        self.extra_meta = meta or {}
        self.step_plant = plant_stepper(model, dt, plant)
        self.rng = np.random.default_rng(seed)
        self.noise = None if input_noise is None else np.broadcast_to(
            np.asarray(input_noise, float), (model.nu,))
        self.disturbance = disturbance
        ctrl.reset()
        nx, nu = model.nx, model.nu
        self.time = dt * np.arange(K + 1)
        self.states = np.empty((K + 1, nx))
        self.inputs, self.ws, self.wps = (np.empty((K, nu)) for _ in range(3))
        self.success = np.zeros(K, bool)
        self.iters, self.sqp = np.zeros(K, int), np.zeros(K, int)
        self.resid = np.full(K, np.nan)
        self.times = {k: np.zeros(K) for k in ("build", "solve", "glue", "step", "check")}
        self.fallback = np.empty(K, dtype=object)
        self.status = np.empty(K, dtype=object)
        self.qps: list[QP] = []
        # With a Problem, the stage parameters of each step: its parameters at stages 0
        # and 1 (the times t_k and t_k+1) and the output reference at stage 0.
        self.n_p = 0 if problem is None else int(problem.resolved.p.numel())
        self.params = np.zeros((K, 2, self.n_p))
        self.y_refs = None if problem is None else np.zeros((K, ctrl.parameters.size("y_ref")))
        self.states[0] = self.x = x
        self.w_prev: np.ndarray | None = None

    def record(self, k: int, u: np.ndarray, info: StepInfo) -> None:
        """Record step ``k`` (input ``u``, report ``info``) and move the plant on."""
        ctrl, x, t = self.ctrl, self.x, self.time[k]
        # The paper formulation's input u_e depends on the reference (eq. 5).
        ref0 = self.ref.window(t, ctrl.dt, 0)[0] if ctrl.formulation == "paper" else None
        if self.w_prev is None:
            self.w_prev = ctrl.formulation_input(np.zeros(ctrl.model.nu), x, ref0)
        if not np.isfinite(u).all():  # the failure policy guarantees this never happens
            raise AssertionError(f"non-finite input at t = {t}")  # pragma: no cover
        self.inputs[k] = u
        self.wps[k] = self.w_prev
        self.ws[k] = self.w_prev = ctrl.formulation_input(u, x, ref0)
        r = info.result
        self.success[k] = r is not None and r.success
        self.status[k] = r.status.value if r is not None else "none"
        self.resid[k] = r.residuals.max if r is not None else np.nan
        self.fallback[k] = info.fallback or ""
        self.iters[k], self.sqp[k] = info.qp_iterations, info.sqp_iterations
        times = self.times
        times["build"][k], times["solve"][k] = info.build_time, info.solve_time
        times["glue"][k], times["step"][k] = info.glue_time, info.total_time
        times["check"][k] = r.check_time if r is not None else 0.0
        if self.record_qps:
            self.qps.append(ctrl.last_qp)
        if self.problem is not None:
            used = ctrl.last_parameters
            self.params[k] = used[:2, :self.n_p]
            self.y_refs[k] = ctrl.parameters.block(used, "y_ref")[0]
        nx, nu = ctrl.model.nx, ctrl.model.nu
        u_apply = u if self.noise is None else u + self.noise * self.rng.standard_normal(nu)
        x = self.step_plant(x, u_apply)
        d = self.disturbance
        if d is not None:
            x = x + (d(t, x) if callable(d) else np.asarray(d, float)
                     * self.rng.standard_normal(nx))
        self.states[k + 1] = self.x = x

    def result(self) -> SimResult:
        """The run's :class:`SimResult` (after its ``K`` steps)."""
        ctrl, scenario, given, problem, ref = (self.ctrl, self.scenario, self.given,
                                               self.problem, self.ref)
        model, dt, K, time, states, inputs = (ctrl.model, ctrl.dt, self.K, self.time,
                                              self.states, self.inputs)
        n_p, params, noise = self.n_p, self.params, self.noise
        refs = error = u_ref = None
        if ref is not None and model.pose is not None:  # planar tracking
            refs = ref.sample(time)
            error = tracking_error(states[:, list(model.pose)], refs[:, :3])
            flat = ca.Function("flat", [v := ca.SX.sym("v"), w := ca.SX.sym("w")],
                               [model.reference_input(v, w)]).map(K + 1)
            u_ref = np.asarray(flat(refs[:, 3].reshape(1, -1), refs[:, 4].reshape(1, -1))).T
        outputs = None
        if problem is not None:
            y = problem.output_function().map(K)
            outputs = np.asarray(y(states[:-1].T, inputs.T, params[:, 0].T)).T.reshape(K, -1)
        margins = closed_loop_margins(ctrl, states, inputs, self.ws, self.wps, error,
                                      params[:, 0] if n_p else params[:, 0, :0],
                                      params[:, 1] if n_p else params[:, 1, :0])
        from . import __version__
        paper_setup = scenario is not None and scenario.is_paper_setup(given, ctrl.formulation)
        meta = {
            "scenario": scenario.name if scenario is not None else "custom",
            "model": model.name, "reference": ref.name if ref is not None else None,
            "problem": problem.name if problem is not None else None,
            "solver": ctrl.solver_name,
            "solver_options": {k: v for k, v in ctrl.solver_options.items()},
            "formulation": ctrl.formulation, "horizon": ctrl.N, "control_horizon": ctrl.Nu,
            "dt": dt, "duration": float(K * dt),
            "terminal_cost": _describe(ctrl.settings.terminal) if ctrl.settings else None,
            "terminal_scale": ctrl.settings.terminal_scale if ctrl.settings else None,
            "sqp_iters": ctrl.sqp_iters,
            "plant": self.plant, "seed": self.seed,
            "input_noise": None if noise is None else noise.tolist(),
            "transient": scenario.transient if scenario is not None else 10.0,
            "tuning": _tuning(scenario, given),
            "paper_setup": paper_setup,
            "figures": dict(scenario.figures) if paper_setup else {},
            "figure_note": scenario.figure_note if scenario is not None else "",
            "state_names": list(model.state_names), "input_names": list(model.input_names),
            "input_units": list(model.input_units),
            "nmpc_vpc": __version__,
            "compiled_step": ctrl.compiled_step,
            "qp_form": ctrl.qp_form,
            "condensed_horizon": ctrl.options.condensed_horizon,
            "margins": [{"name": n, "soft": sf} for n, sf in zip(margins.names, margins.soft,
                                                                 strict=True)],
            "band": {str(k): v for k, v in scenario.band.items()} if scenario is not None else {},
            "obstacles": [dataclasses.asdict(o) for o in scenario.obstacles]
            if scenario is not None else [],
        }
        if problem is not None:
            r = problem.resolved
            meta.update(output_names=list(r.output_names), angle_outputs=list(r.angles),
                        parameter_names=[str(r.p[i]) for i in range(n_p)])
        meta.update(self.extra_meta)
        success, status, times = self.success, self.status, self.times
        if K and success.mean() < WARN_BELOW:
            _warn_low_success(success, status, ctrl.solver_name)
        return SimResult(time, states, inputs, refs, u_ref, error, self.ws, self.wps, success,
                         self.iters, self.sqp, self.resid, times["build"], times["solve"],
                         times["glue"], times["step"], self.fallback.astype(str),
                         status.astype(str), check_time=times["check"], output=outputs,
                         output_reference=self.y_refs,
                         parameters=params[:, 0] if problem is not None else None,
                         margins=margins.values, meta=meta, limits=ctrl.input_limits,
                         qps=self.qps)


def _problem_controller(problem: Problem, options: dict[str, Any]) -> NMPC:
    """``NMPC(problem, ...)`` for a scenario that states its problem: the horizons among
    ``options`` remake the problem, the rest must be runtime options."""
    changes = {k: options.pop(k) for k in ("horizon", "control_horizon") if k in options}
    if options.get("formulation") == "rti":  # what a Problem is solved by anyway
        options.pop("formulation")
    if changes:
        if "horizon" in changes and "control_horizon" not in changes \
                and problem.control_horizon in (None, problem.horizon):
            changes["control_horizon"] = None  # N = Nu stays so
        problem = dataclasses.replace(problem, **changes)
    return NMPC(problem, **options)


def _warn_low_success(success: np.ndarray, status: np.ndarray, solver: str) -> None:
    """One line at the end of a run whose QPs were mostly not solved (see WARN_BELOW)."""
    values, counts = np.unique(status[~success].astype(str), return_counts=True)
    worst = ", ".join(f"{v} {c}" for v, c in sorted(zip(values, counts, strict=True),
                                                     key=lambda vc: -vc[1])[:3])
    warnings.warn(
        f"nmpc-vpc: solver {solver!r} solved {success.mean():.0%} of the {success.size} QPs "
        f"of this run ({worst}); the other steps ran on the fallback. A QP counts as solved "
        "only when our residuals meet tol (docs/formulation.md §4.4): a back-end must return "
        "accurate multipliers and stop on that test (docs/solvers.md).",
        LowSuccessWarning, stacklevel=4)  # user -> simulate[_batch] -> result -> here


#: Options that make a run's weights its own rather than its scenario's.
_WEIGHTS = ("Q", "R", "Ru", "terminal_scale")


def _tuning(scenario: Scenario | None, given: dict[str, Any]) -> str:
    """Whose weights a run has, for titles: the scenario's tuning, or "own"."""
    if scenario is None:
        return ""
    own = scenario.controller
    if any(k in given and (k not in own or not same_setting(given[k], own[k]))
           for k in _WEIGHTS):
        return "own"
    return scenario.tuning


def _describe(terminal: Any) -> Any:
    return terminal if terminal is None or isinstance(terminal, str) else "matrix"
