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

from .condensing import FORMULATIONS, Condensed, MPCSettings
from .errors import ModelError
from .models import Model
from .qp import QP
from .references import Reference
from .solvers import QPResult, WarmStart, make_solver

#: The paper's error-input limits for the "paper" formulation (SPEC 2, ours).
PAPER_INPUT_BOUND = np.array([0.3, 0.6])
PAPER_INCREMENT_BOUND = np.array([0.03, 0.06])
PAPER_STATE_BOUND = np.ones(3)


@dataclass(slots=True)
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
        Seconds: QP construction (CasADi evaluation and the QP object), the solver
        call (its residual check included), everything else, and the whole step.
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

    The step's QP is :attr:`NMPC.last_qp` (a copy).
    """

    t: float
    u: np.ndarray
    result: QPResult | None
    fallback: str | None
    build_time: float
    solve_time: float
    glue_time: float
    total_time: float
    qp_iterations: int
    sqp_iterations: int
    predicted_states: np.ndarray
    predicted_inputs: np.ndarray
    error: np.ndarray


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
        self.sqp_iters = sqp_iters
        self.warm_start = warm_start
        self.reuse_workspace = reuse_workspace
        self._nx, self._nu = model.nx, model.nu
        if codegen is None:
            codegen = os.environ.get("NMPC_VPC_CODEGEN", "auto")
        self.condensed = _condensed(self.settings, codegen, reference)
        self._flat = ca.Function("flat", [v := ca.SX.sym("v"), w := ca.SX.sym("w")],
                                 [model.reference_input(v, w)])
        self.set_solver(solver, **(solver_options or {}))
        self.reset()

    # ------------------------------------------------------------------ configuration
    def set_solver(self, solver: str, **options: Any) -> None:
        """Swap the QP solver (any registered name) in place; keeps the plan."""
        self.solver = make_solver(solver, **options)
        self.solver_name = solver
        self.solver_options = options

    def reset(self, u0: Any = None) -> None:
        """Forget the plan and the previous input (``u0``: input applied before t = 0)."""
        self._u_prev = np.zeros(self.model.nu) if u0 is None else np.asarray(u0, float).copy()
        self._w_prev: np.ndarray | None = None
        self._plan_x: np.ndarray | None = None
        self._plan_u: np.ndarray | None = None
        self._plan_age = 0
        self._last_result: QPResult | None = None
        self._last_d: np.ndarray | None = None
        self._last_out = None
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
        x = np.asarray(x, dtype=float)
        # x.sum() is NaN/inf whenever an entry is; cheaper than isfinite().all() per step
        if x.shape != (self._nx,) or not math.isfinite(x.sum()):
            raise ModelError(f"state {x!r} must be a finite vector of {self._nx} entries.")
        N, nu = self.N, self._nu
        embedded = self.condensed.has_reference
        ref = None if embedded else self.reference.window(t, self.dt, N)
        if self._w_prev is None:
            first = ref if ref is not None else self.reference.window(t, self.dt, N)
            self._w_prev = self.formulation_input(self._u_prev, x, first[0])
        plan_x, plan_u = self._linearization_plan(x, t, ref)
        build_time = solve_time = 0.0
        qp_iters = it = 0
        result: QPResult | None = None
        out = None
        for it in range(self.sqp_iters):
            tb = perf_counter()
            out = self.condensed.evaluate(x, self._w_prev, t if embedded else ref, plan_x,
                                          plan_u)
            ts = perf_counter()
            if not self.reuse_workspace:
                self.solver.reset()
            result = self.solver.solve(out.qp, self._warm(out.qp) if self.warm_start else None)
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
            self._plan_x, self._plan_u, self._plan_age = z_plan, u_plan, 0
            self._last_result, self._last_d = result, dec
        else:
            z_plan, u_plan = out.z_free.copy(), out.u_free.copy()
            u, fallback = self._fallback(x, ref)
            self.fallbacks[fallback] += 1
            self._last_result = None
        self._w_prev = self.formulation_input(u, x, ref[0])
        self._u_prev = u
        total = perf_counter() - t0
        info = StepInfo(t, u, result, fallback, build_time, solve_time,
                        total - build_time - solve_time, total, qp_iters,
                        it + 1, z_plan, u_plan, out.error.copy())
        return u, info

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

    def _linearization_plan(self, x: np.ndarray, t: float, ref: np.ndarray | None):
        """RTI: the previous plan shifted by one step (the reference on the first step)."""
        if self.formulation != "rti":
            return None, None
        if self._plan_x is None:
            if ref is None:
                ref = self.reference.window(t, self.dt, self.N)
            plan_x, plan_u = self._reference_plan(ref)
            plan_x[0] = x
            return plan_x, plan_u
        # Shift: stage k of the new plan is stage k+1 of the old; the last is repeated.
        px, pu, sx, su = self._plan_x, self._plan_u, self._shift_x, self._shift_u
        sx[:-1], sx[-1] = px[1:], px[-1]
        su[:-1], su[-1] = pu[1:], pu[-1]
        return sx, su

    def _warm(self, qp: QP) -> WarmStart | None:
        """Shifted previous decision (increments move up one stage) and multipliers.

        One WarmStart and its array are reused from step to step (no allocation).
        """
        r, d = self._last_result, self._last_d
        if r is None:
            return None
        ws = self._warm_start
        if ws is None or ws.x.shape != d.shape:
            ws = self._warm_start = WarmStart(np.zeros_like(d))
        k, nu, x = self._nu * self.Nu, self._nu, ws.x
        x[:k - nu] = d[nu:k]
        x[k - nu:k] = 0.0
        x[k:] = d[k:]  # slacks
        ws.z, ws.z_box = r.z, r.z_box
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
        w = np.clip(w, self._w_prev + s.du_lb, self._w_prev + s.du_ub)
        w = np.clip(w, s.input_lb, s.input_ub)
        u = np.clip(self._physical_input(w, x, ref0), m.input_lb, m.input_ub)
        if m.input_rows is not None:
            C, d = m.input_rows
            load = C @ u
            over = load > d
            if over.any():
                u = u * float(np.min(d[over] / load[over]))
        return np.where(np.isfinite(u), u, 0.0)

    def _fallback(self, x: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, str]:
        self._plan_age += 1
        if self._plan_u is not None and self._plan_age < self.N:
            return self._saturate(self._plan_u[self._plan_age], x, ref[0]), "shifted_plan"
        u_r = np.asarray(self._flat(ref[0, 3], ref[0, 4])).ravel()
        return self._saturate(u_r, x, ref[0]), "reference_input"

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
