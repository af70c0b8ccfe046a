"""The failure policy: what the plant gets when a step's QP is not solved.

The policy is docs/formulation.md §5.4.

Never garbage to the plant: when our residual check does not accept a step's QP, the
input is, in order of preference,

1. ``"shifted_plan"``: the input the last successful plan scheduled for this step;
2. ``"reference_input"``: the problem's reference input (the reference's own input
   ``u_r(t)`` when tracking a curve; the last applied input, held, when the problem
   has none), when the plan is used up or there is none,

saturated to the formulation's input limits and to its increment limits relative to
the last applied input, then to the model's input limits, then moved towards the safe
input (the one nearest zero within the limits) until the input rows ``C u <= d`` hold.
An entry that is not a number keeps the last applied input's. The result is finite and
within every input bound. Both step paths call :meth:`FallbackPolicy.apply`.
"""

from __future__ import annotations

import numpy as np

from ..formulations.base import Formulation
from .core import formulation_input
from .layout import PLAN_SHIFT
from .memory import StepMemory

POLICIES = ("shifted_plan", "reference_input")


class FallbackPolicy:
    """The failure policy of one controller (see the module docstring).

    Parameters
    ----------
    problem : Formulation
        The controller's transcribed problem: its limits, horizon, reference input, and
        for the ``"paper"`` formulation (whose input is the error input, see
        :func:`nmpc_vpc.step.core.formulation_input`) the heading's index.

    Attributes
    ----------
    counts : dict
        Fallbacks taken since the last :meth:`reset`, by policy.
    """

    def __init__(self, problem: Formulation) -> None:
        self.problem = problem
        self.heading = problem.heading
        self.reset()

    def reset(self) -> None:
        """Zero the counts."""
        self.counts = dict.fromkeys(POLICIES, 0)

    def saturate(self, u: np.ndarray, x: np.ndarray, params0: np.ndarray,
                 memory: StepMemory) -> np.ndarray:
        """Clip an input to the controller's limits, then to the model's (see the module
        docstring): safety last. The result is finite and within every input bound."""
        s, m = self.problem, self.problem.model
        u = np.where(np.isfinite(u), u, memory.u_prev)  # no number: keep the last input
        w = formulation_input(u, x, params0, self.heading)
        w = np.clip(w, memory.w_prev + s.du_lb, memory.w_prev + s.du_ub)
        w = np.clip(w, s.input_lb, s.input_ub)
        u = np.clip(formulation_input(w, x, params0, self.heading), m.input_lb, m.input_ub)
        if m.input_rows is not None:
            C, d = m.input_rows
            safe = self.safe_input
            load, base = C @ u, C @ safe
            over = load > d
            if over.any():  # move towards the safe input, which meets the rows
                step = np.where(over, (d - base) / np.where(over, load - base, 1.0), 1.0)
                u = safe + float(np.clip(np.min(step), 0.0, 1.0)) * (u - safe)
        return u if np.isfinite(u).all() else self.safe_input.copy()

    @property
    def safe_input(self) -> np.ndarray:
        """The input closest to zero within the model's input limits (and, outside the
        ``"paper"`` formulation, the controller's): what the policy falls back on when
        nothing else is finite, and what it scales towards to meet the input rows."""
        s, m = self.problem, self.problem.model
        lo, hi = m.input_lb, m.input_ub
        if self.heading is None:  # the controller's bounds are on u itself
            lo, hi = np.maximum(lo, s.input_lb), np.minimum(hi, s.input_ub)
        return np.clip(np.zeros(m.nu), lo, np.maximum(lo, hi))

    def apply(self, memory: StepMemory, x: np.ndarray, params0: np.ndarray
              ) -> tuple[np.ndarray, str]:
        """The input for a step whose QP was not solved at the state ``x`` with the
        stage-0 parameters ``params0``, and its policy; counted and written to
        ``memory`` (the previous inputs; no warm start from this step)."""
        memory.plan_age += 1
        if memory.plan_state == PLAN_SHIFT and memory.plan_age < self.problem.N:
            u, policy = memory.plan_u[memory.plan_age], "shifted_plan"
        else:
            u = self.problem.reference_input(params0, memory.u_prev)
            policy = "reference_input"
        u = self.saturate(np.asarray(u, dtype=float), x, params0, memory)
        self.counts[policy] += 1
        memory.has_warm = 0
        memory.w_prev[:] = formulation_input(u, x, params0, self.heading)
        memory.u_prev[:] = u
        return u, policy
