"""Constraint margins along a closed loop: how far each constraint was from its bound.

What is measured is docs/formulation.md §11.5.

A *margin* is the distance of a constrained value to its nearest bound, positive inside
and negative outside: for ``lower <= v <= upper``, ``min(v - lower, upper - v)`` over
the entries (infinite bounds ignored). One margin per constraint group and step, the
least over its entries: the input bounds, the increment bounds, the input rows (hard),
the state bounds (hard or soft), each nonlinear constraint (hard or soft). A hard
constraint's negative margin is a *violation*; a soft one's is an *overshoot*, the
price of its slack, reported apart (:class:`Margins`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

if TYPE_CHECKING:  # the controller is read, not imported: metrics come after it
    from .controller import NMPC


@dataclass(frozen=True)
class Margins:
    """The constraint margins of a run.

    Attributes
    ----------
    names : tuple of str
        One per constraint group.
    soft : tuple of bool
        Whether each group is soft.
    values : (K, G) array
        The least margin of each group at each step (NaN: the group does not apply at
        that step, or has no finite bound).
    """

    names: tuple[str, ...]
    soft: tuple[bool, ...]
    values: np.ndarray

    def least(self) -> dict[str, float]:
        """The least margin of each group over the run (NaN: it never applied)."""
        out = {}
        for j, name in enumerate(self.names):
            col = self.values[:, j]
            out[name] = float(np.nanmin(col)) if np.isfinite(col).any() else math.nan
        return out

    def violation(self) -> float:
        """The largest violation of a hard constraint (0: all held)."""
        return self._worst(soft=False)

    def overshoot(self) -> float:
        """The largest overshoot of a soft constraint (0: none was used)."""
        return self._worst(soft=True)

    def _worst(self, soft: bool) -> float:
        cols = [j for j, s in enumerate(self.soft) if s == soft]
        if not cols:
            return 0.0
        sub = self.values[:, cols]
        if not np.isfinite(sub).any():
            return 0.0
        return float(max(0.0, -np.nanmin(sub)))


def bound_margin(values: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Per row of ``values`` (``(K, n)``), ``min(v - lower, upper - v)`` over the entries
    with a finite bound (NaN for a row with none)."""
    values = np.atleast_2d(values)
    lo = np.broadcast_to(np.asarray(lower, dtype=float), values.shape[1:])
    hi = np.broadcast_to(np.asarray(upper, dtype=float), values.shape[1:])
    with np.errstate(invalid="ignore"):
        m = np.minimum(np.where(np.isfinite(lo), values - lo, np.inf),
                       np.where(np.isfinite(hi), hi - values, np.inf))
    least = m.min(axis=1) if m.shape[1] else np.full(values.shape[0], np.inf)
    return np.where(np.isinf(least), np.nan, least)


def row_margin(u: np.ndarray, C: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Per row of ``u``, the least ``d - C u`` (the input rows' margin)."""
    return (d - u @ np.asarray(C).T).min(axis=1) if len(d) else np.full(u.shape[0], np.nan)


class MarginTable:
    """Collects the margin columns of a run, then makes :class:`Margins`."""

    def __init__(self, steps: int) -> None:
        self.steps = steps
        self.names: list[str] = []
        self.soft: list[bool] = []
        self.columns: list[np.ndarray] = []

    def add(self, name: str, soft: bool, values: np.ndarray) -> None:
        """One group's margin per step (``(K,)``)."""
        values = np.asarray(values, dtype=float).reshape(-1)
        if values.shape != (self.steps,):
            raise ValueError(f"margin {name!r}: {values.shape} values for {self.steps} "
                             "steps")  # pragma: no cover - a caller's bug
        self.names.append(name)
        self.soft.append(bool(soft))
        self.columns.append(values)

    def margins(self) -> Margins:
        """The collected margins."""
        values = np.column_stack(self.columns) if self.columns else np.zeros((self.steps, 0))
        return Margins(tuple(self.names), tuple(self.soft), values)


def closed_loop_margins(ctrl: NMPC, states: np.ndarray, inputs: np.ndarray, w: np.ndarray,
                        w_prev: np.ndarray, error: np.ndarray | None,
                        params0: np.ndarray | None, params1: np.ndarray | None) -> Margins:
    """The margins of every constraint of ``ctrl`` along a run (§11.5).

    Parameters
    ----------
    ctrl : NMPC
        The controller (its limits, and its problem's constraints).
    states : (K + 1, nx) array
        The plant's states.
    inputs, w, w_prev : (K, nu) arrays
        The inputs applied, their formulation inputs and the previous ones.
    error : (K + 1, 3) array or None
        The tracking error (the state of the ``"ltv"`` and ``"paper"`` formulations,
        whose state bounds act on it).
    params0, params1 : (K, n_p) arrays or None
        The problem's parameters at stage 0 and 1 of each step (at ``t_k`` and
        ``t_{k+1}``): constraints on the input are checked at ``(x_k, u_k, p_k)``, those
        on the state at ``(x_{k+1}, p_{k+1})`` (the state at stage 0 is measured, not
        decided).
    """
    K = inputs.shape[0]
    table = MarginTable(K)
    lim = ctrl.input_limits
    for name, values, lo, hi in (("input bounds", w, lim["w_lb"], lim["w_ub"]),
                                 ("increment bounds", w - w_prev, lim["dw_lb"], lim["dw_ub"])):
        if np.isfinite(lo).any() or np.isfinite(hi).any():  # groups that bound something
            table.add(name, False, bound_margin(values, lo, hi))
    if lim["rows"] is not None:
        table.add("input rows", False, row_margin(inputs, *lim["rows"]))
    if lim["state_lb"] is not None or lim["state_ub"] is not None:
        z = states[1:] if ctrl.problem is not None else error[1:]
        n = z.shape[1]
        lo = lim["state_lb"] if lim["state_lb"] is not None else np.full(n, -np.inf)
        hi = lim["state_ub"] if lim["state_ub"] is not None else np.full(n, np.inf)
        table.add("state bounds", bool(lim["soft_states"]), bound_margin(z, lo, hi))
    problem = ctrl.problem
    if problem is not None:
        r, m = problem.resolved, problem.model
        for i, c in enumerate(r.constraints):
            if c.stages == "terminal":  # a condition on the plan's end, not on the loop
                continue
            h = problem.constraint_function(i).map(K)
            if ca.depends_on(c.expr, m.u):
                values = h(states[:-1].T, inputs.T, params0.T)
            else:
                values = h(states[1:].T, np.zeros((m.nu, K)), params1.T)
            table.add(c.name, c.soft, bound_margin(np.asarray(values).T, c.lower, c.upper))
    return table.margins()
