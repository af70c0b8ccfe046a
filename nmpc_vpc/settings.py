"""A controller's options, declared once and validated in one place.

:class:`ControllerOptions` lists every keyword :class:`~nmpc_vpc.NMPC` takes, with its
default, legal values and meaning; it checks what can be checked without the model
when it is made, and :meth:`ControllerOptions.resolve` turns it, for a model, into the
:class:`~nmpc_vpc.tracking.TrackingSettings` of the planar tracking problem
(docs/formulation.md §3), where the sizes and the model's own limits enter. A general
:class:`~nmpc_vpc.Problem` states the problem itself; the controller then takes only the
options of :data:`RUNTIME_OPTIONS` (how to solve it).
"""

from __future__ import annotations

import dataclasses
import difflib
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from .checks import is_integer, is_real
from .errors import ModelError
from .formulations import FORMULATIONS
from .limits import Bounds, bounds_pair, weight_matrix
from .models import DISCRETIZATIONS, Model
from .references import Reference
from .tracking import TrackingSettings

#: The paper formulation's limits on its error input ``u_e`` and state (§3.2).
PAPER_INPUT_BOUND = np.array([0.3, 0.6])
PAPER_INCREMENT_BOUND = np.array([0.03, 0.06])
PAPER_STATE_BOUND = np.ones(3)
CODEGENS = ("auto", "jit", "buffer")
#: The options that say how a problem is solved, not what it is: all that
#: ``NMPC(problem, ...)`` takes with a :class:`~nmpc_vpc.Problem`.
RUNTIME_OPTIONS = ("sqp_iters", "solver", "solver_options", "warm_start", "reuse_workspace",
                   "codegen", "compiled_step", "qp_form", "condensed_horizon")
#: The QPs a real-time iteration can be solved as (docs/formulation.md §3, §12).
QP_FORMS = ("condensed", "structured", "auto")

#: ``qp_form="auto"`` picks the structured QP from this horizon on (with ``Nu = N``): the
#: condensed QP's symbolic build and dense factorization grow like N^2 and (N nu)^3.
AUTO_STRUCTURED_FROM = 30
#: Where a tracking option lives in a Problem (for the error that says so).
PROBLEM_FIELDS = {"horizon": "horizon", "control_horizon": "control_horizon", "dt": "dt",
                  "Q": "weights", "R": "increment_weights", "Ru": "weights",
                  "terminal_cost": "terminal_weights", "terminal_scale": "terminal_weights",
                  "input_bounds": "input_bounds", "increment_bounds": "increment_bounds",
                  "state_bounds": "state_bounds", "soft_state_bounds": "soft_state_bounds",
                  "soft_penalty": "soft_penalty", "discretization": "discretization"}
TERMINAL_COSTS = (None, "riccati")


@dataclass(frozen=True)
class ControllerOptions:
    """Everything :class:`~nmpc_vpc.NMPC` can be told, with its default.

    Values are checked when the options are made (a :class:`~nmpc_vpc.ModelError`
    naming the option and its legal values), and against the model by :meth:`resolve`.

    Attributes
    ----------
    formulation : {"rti", "ltv", "paper"}
        The condensed formulation (docs/formulation.md §3).
    horizon : int
        Prediction horizon ``N`` (stages), default 3 (the paper's).
    control_horizon : int or None
        ``Nu <= N``: inputs are held after ``Nu`` stages (None: ``N``); default 2.
    dt : float
        Sampling period in seconds (0.1, the paper's).
    Q, R : scalar, diagonal or matrix
        Stage weights on the tracking error (the world state for ``"rti"``) and on the
        input increments (positive definite); defaults ``3 I`` and ``I``.
    Ru : optional
        Weight on ``u - u_r`` (``"ltv"``, ``"rti"``).
    terminal_cost : None, "riccati" or matrix
        ``"riccati"``: ``e_N' P e_N`` with ``P`` from the DARE of the error model at the
        terminal reference point (§3.6).
    terminal_scale : float
        Multiplies the terminal weight.
    input_bounds, increment_bounds : magnitude or Bounds, optional
        Limits on the formulation's input and its per-step increments. Defaults: the
        model's input limits and none; for ``"paper"``, ``|u_e| <= (0.3, 0.6)`` and
        ``|Du_e| <= (0.03, 0.06)`` (§3.2).
    state_bounds : magnitude or Bounds, optional
        Limits on the formulation's state (default none; ``|X_e| <= 1`` for ``"paper"``).
    soft_state_bounds : bool
        Penalized slacks instead of hard rows (always hard for ``"paper"``, as printed),
        so that a robot starting far off never meets an infeasible QP (§3.5).
    soft_penalty : (quadratic, linear)
        Slack penalty weights.
    discretization : {"rk4", "euler"}
        For ``"ltv"`` / ``"rti"`` (``"paper"`` is Euler, as printed).
    sqp_iters : int
        QPs per step for ``"rti"`` (more iterate towards the full NMPC solution).
    solver : str
        Any registered QP solver (:func:`nmpc_vpc.available_solvers`), default "daqp".
    solver_options : dict, optional
        Options for :func:`nmpc_vpc.make_solver` (``tol``, ``max_iter``, back-end ones).
    warm_start : bool
        Start each solve from the shifted previous plan and its multipliers (§5.2).
    reuse_workspace : bool
        Keep the solver's workspace between steps (in-place updates); False sets it up
        from scratch every step (a "cold" solver, for benchmarks).
    codegen : {"auto", "jit", "buffer"}, optional
        How the build function is evaluated (:class:`~nmpc_vpc.condensing.Condensed`).
        Default: the ``NMPC_VPC_CODEGEN`` environment variable, else ``"auto"``
        (compiled machine code when a C compiler is available).
    compiled_step : bool, optional
        Run each step as one compiled kernel call (:mod:`nmpc_vpc.step.compiled`; same
        results). None: whenever the configuration allows it; True: require it
        (ModelError with the reason otherwise); False: always the Python step.
    qp_form : {"condensed", "structured", "auto"}, optional
        The QP of a step (``"rti"`` and Problems): the condensed one in the inputs
        (§3.7), or the stage-structured multiple-shooting one (§12; the full control
        horizon), for long horizons and the solvers that use the structure
        (``"riccati"``, and ``"vpcdnn"``, whose steps are then Riccati recursions, §12.7;
        any other gets it assembled sparse). ``"auto"``: the structured one for a solver
        of stage-structured QPs only, or with ``Nu = N >=`` :data:`AUTO_STRUCTURED_FROM`
        under ``"rti"``; else the condensed one. None (default): the QP the solver takes,
        the structured one for a solver of stage-structured QPs only (``"riccati"``),
        else the condensed one (so that swapping the solver's name is enough).
    condensed_horizon : int, optional
        Partial condensing of the structured QP (§12.8; acados' ``qp_solver_cond_N``):
        the stages of the QP handed to the solver, blocks of ``N / condensed_horizon``
        stages each (it must divide ``N``). ``1`` condenses fully, for dense solvers
        (``"daqp"``) at long horizons; None (default): no condensing. Implies
        ``qp_form="structured"``.
    """

    formulation: str = "rti"
    horizon: int = 3
    control_horizon: int | None = 2
    dt: float = 0.1
    Q: Any = None
    R: Any = None
    Ru: Any = None
    terminal_cost: Any = None
    terminal_scale: float = 1.0
    input_bounds: Any = None
    increment_bounds: Any = None
    state_bounds: Any = None
    soft_state_bounds: bool = True
    soft_penalty: tuple[float, float] = (1e3, 1e2)
    discretization: str = "rk4"
    sqp_iters: int = 1
    solver: str = "daqp"
    solver_options: dict[str, Any] | None = None
    warm_start: bool = True
    reuse_workspace: bool = True
    codegen: str | None = None
    compiled_step: bool | None = None
    qp_form: str | None = None
    condensed_horizon: int | None = None

    def __post_init__(self) -> None:
        def fail(name: str, must: str) -> None:
            raise ModelError(f"{name} = {getattr(self, name)!r}: {must}.")

        if self.formulation not in FORMULATIONS:
            fail("formulation", f"use one of {', '.join(FORMULATIONS)}")
        if not is_integer(self.horizon) or self.horizon < 1:
            fail("horizon", "it must be an integer >= 1")
        Nu = self.horizon if self.control_horizon is None else self.control_horizon
        if not is_integer(Nu) or not 1 <= Nu <= self.horizon:
            fail("control_horizon", f"it must be an integer in [1, horizon = {self.horizon}]")
        if not (is_real(self.dt) and self.dt > 0 and np.isfinite(self.dt)):
            fail("dt", "the sampling period must be a positive finite number of seconds")
        if not (is_real(self.terminal_scale) and np.isfinite(self.terminal_scale)
                and self.terminal_scale >= 0):
            fail("terminal_scale", "it must be a finite number >= 0")
        if isinstance(self.terminal_cost, str) and self.terminal_cost not in TERMINAL_COSTS:
            fail("terminal_cost", "use None, 'riccati' or a weight matrix")
        if self.discretization not in DISCRETIZATIONS:
            fail("discretization", f"use one of {', '.join(DISCRETIZATIONS)}")
        if not is_integer(self.sqp_iters) or self.sqp_iters < 1:
            fail("sqp_iters", "it must be an integer >= 1")
        if self.sqp_iters > 1 and self.formulation != "rti":
            fail("sqp_iters", "more than one QP per step needs formulation='rti' (the "
                              "others are linear)")
        penalty = np.asarray(self.soft_penalty, dtype=float) if _reals(self.soft_penalty) \
            else None
        if penalty is None or penalty.shape != (2,) or not (np.isfinite(penalty).all()
                                                            and (penalty >= 0).all()):
            fail("soft_penalty", "give two finite weights >= 0: (quadratic, linear)")
        for name in ("soft_state_bounds", "warm_start", "reuse_workspace"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                fail(name, "it must be True or False")
        if self.compiled_step not in (None, True, False):
            fail("compiled_step", "use None (when possible), True (required) or False "
                                  "(the Python path)")
        if self.qp_form is not None and self.qp_form not in QP_FORMS:
            fail("qp_form", f"use one of {', '.join(QP_FORMS)}, or None (the QP the "
                            "solver takes)")
        if self.qp_form == "structured" and self.formulation != "rti":
            fail("qp_form", "the structured QP is the real-time iteration's: use "
                            "formulation='rti' (or a Problem)")
        if self.condensed_horizon is not None:
            if not is_integer(self.condensed_horizon) or self.condensed_horizon < 1:
                fail("condensed_horizon", "give the condensed QP's stages, a whole number "
                                          ">= 1 that divides the horizon (or None)")
            if self.qp_form == "condensed":
                fail("condensed_horizon", "partial condensing is of the stage-structured "
                                          "QP: use qp_form='structured' (or leave qp_form "
                                          "unset)")
            if self.formulation != "rti":
                fail("condensed_horizon", "partial condensing is of the stage-structured "
                                          "QP, the real-time iteration's: use "
                                          "formulation='rti' (or a Problem)")
        if self.codegen is not None and self.codegen not in CODEGENS:
            fail("codegen", f"use one of {', '.join(CODEGENS)}")
        if not isinstance(self.solver, str):
            fail("solver", "give a solver's name (nmpc_vpc.available_solvers())")
        if self.solver_options is not None and not isinstance(self.solver_options, dict):
            fail("solver_options", "give a dict of options")

    @classmethod
    def from_keywords(cls, **options: Any) -> ControllerOptions:
        """The options from keywords; an unknown keyword is a :class:`ModelError`
        naming the closest option."""
        names = [f.name for f in dataclasses.fields(cls)]
        for key in options:
            if key not in names:
                close = difflib.get_close_matches(key, names, n=1)
                hint = f" Did you mean {close[0]!r}?" if close else ""
                raise ModelError(f"NMPC has no option {key!r}.{hint} Options: "
                                 f"{', '.join(names)}.")
        return cls(**options)

    @classmethod
    def for_problem(cls, **options: Any) -> ControllerOptions:
        """The options of a controller of a :class:`~nmpc_vpc.Problem`: only
        :data:`RUNTIME_OPTIONS`; one that the problem states is a :class:`ModelError`
        naming the problem's field."""
        for key in options:
            if key == "formulation":
                raise ModelError("NMPC(problem, formulation=...): a Problem is solved by "
                                 "real-time iterations ('rti'); the 'ltv' and 'paper' "
                                 "formulations are NMPC(model, reference, ...)'s.")
            if key in PROBLEM_FIELDS:
                raise ModelError(f"NMPC(problem, {key}=...): {key!r} is part of the "
                                 f"problem; set Problem.{PROBLEM_FIELDS[key]} instead "
                                 "(with a Problem, NMPC takes only "
                                 f"{', '.join(RUNTIME_OPTIONS)}).")
        return cls.from_keywords(**options)

    @property
    def codegen_mode(self) -> str:
        """``codegen``, or its default (``NMPC_VPC_CODEGEN``, else ``"auto"``)."""
        return self.codegen or os.environ.get("NMPC_VPC_CODEGEN", "auto")

    def resolve(self, model: Model, reference: Reference) -> TrackingSettings:
        """The condensed problem of these options for ``model`` tracking ``reference``
        (the model's sizes and limits enter here)."""
        formulation = self.formulation
        if not isinstance(model, Model):
            raise ModelError("model must be a nmpc_vpc.models.Model (differential_drive(), "
                             "kinematic_bicycle(), or your own Model(...)).")
        if not isinstance(reference, Reference):
            raise ModelError("reference must be a nmpc_vpc.references.Reference (circle(), "
                             "figure8(), curve(...), waypoints(...)).")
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
        Q = weight_matrix(self.Q, nz, "Q", 3.0)
        R = weight_matrix(self.R, nu, "R", 1.0)
        if np.linalg.eigvalsh(R).min() <= 0:
            raise ModelError("R must be positive definite: the QP needs a strictly convex "
                             "cost in the increments.")
        if np.linalg.eigvalsh(Q).min() < 0:
            raise ModelError("Q must be positive semidefinite.")
        Ru = None if self.Ru is None else weight_matrix(self.Ru, nu, "Ru", None)
        term = self.terminal_cost
        if term is not None and not isinstance(term, str):
            term = weight_matrix(term, nz, "terminal_cost", None)
        lo_u, hi_u = bounds_pair(self.input_bounds, nu, "input_bounds",
                                 PAPER_INPUT_BOUND if paper
                                 else Bounds(model.input_lb, model.input_ub))
        lo_du, hi_du = bounds_pair(self.increment_bounds, nu, "increment_bounds",
                                   PAPER_INCREMENT_BOUND if paper else np.inf)
        state_bounds = PAPER_STATE_BOUND if self.state_bounds is None and paper \
            else self.state_bounds
        lo_x = hi_x = None
        if state_bounds is not None:
            lo_x, hi_x = bounds_pair(state_bounds, nz, "state_bounds", None)
        N = int(self.horizon)
        return TrackingSettings(
            model, formulation, N, int(N if self.control_horizon is None
                                       else self.control_horizon),
            float(self.dt), Q, R, Ru, term, float(self.terminal_scale), lo_u, hi_u,
            lo_du, hi_du, None if paper else model.input_rows, lo_x, hi_x,
            soft_states=bool(self.soft_state_bounds) and not paper,
            soft_penalty=(float(self.soft_penalty[0]), float(self.soft_penalty[1])),
            discretization="euler" if paper else self.discretization)



def _reals(v: Any) -> bool:
    try:
        return all(is_real(e) for e in v)
    except TypeError:
        return False
