"""The interface between a transcription and the condensing engine (docs/formulation.md §3).

A :class:`Formulation` turns an NMPC problem into the symbolic pieces of one step's
condensed QP: the predicted states and inputs as functions of the decision, the cost,
and the constraint blocks (:class:`Pieces`). The engine, :class:`nmpc_vpc.condensing.
Condensed`, adds what every formulation shares (the input increments and their hold
after the control horizon, the input bounds and rows, the slacks of soft constraints),
derives the QP with CasADi and compiles it. One transcription per module:
:mod:`.rti` (any :class:`~nmpc_vpc.Problem`), :mod:`.error` (the planar tracking error
formulations ``"ltv"`` and ``"paper"``).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..models import Model


@dataclass
class Block:
    """Rows ``lower <= expr <= upper`` at some stages: one expression per stage, all of
    the same size. ``soft`` blocks share one slack per entry over their stages."""

    exprs: list[ca.SX]
    stages: list[int]
    lower: np.ndarray
    upper: np.ndarray
    soft: bool
    penalty: tuple[float, float]
    name: str


@dataclass
class Pieces:
    """One step's condensed problem, symbolically (affine in the decision, quadratic
    cost)."""

    Z: list[ca.SX]  # N + 1 predicted formulation states
    U: list[ca.SX]  # N physical inputs
    J: ca.SX  # the cost, without the increment weights
    blocks: list[Block]
    report: ca.SX  # what StepInfo.error shows


@dataclass(frozen=True)
class StageParameterBlock:
    """A named block of the stage-parameter vector and where its values come from."""

    name: str
    size: int
    default: np.ndarray  # (N + 1, size)
    function: ca.Function | None = None  # t -> (size,), compiled into the build
    callable: Callable | None = None  # evaluated in Python before a step
    vectorized: bool = False  # callable takes the N + 1 times at once


class Formulation(abc.ABC):
    """A transcription of an NMPC problem into :class:`Pieces` (module docstring).

    Attributes (set by subclasses)
    ------------------------------
    name : str
        ``"rti"``, ``"ltv"``, ``"paper"``.
    model : Model
    N, Nu : int
        Horizon and control horizon.
    dt : float
    nz : int
        Size of the predicted (formulation) state.
    blocks : tuple of StageParameterBlock
        The stage-parameter vector, block by block.
    input_lb, input_ub, du_lb, du_ub : ndarray
        Hard limits on the formulation's input ``w`` and its increments.
    input_rows : (C, d) or None
        Rows ``C u <= d`` on the physical input.
    increment_weight : ndarray
        ``R`` on the increments.
    heading : int or None
        For the ``"paper"`` formulation, whose input is the error input: the heading's
        index in the state.
    linearizes : bool
        Whether the build linearizes along a plan (its ``plan_x``, ``plan_u`` inputs
        matter): the real-time iteration's, §11.4.
    n_report : int
        Size of what :attr:`nmpc_vpc.StepInfo.error` shows.
    decision : {"increments", "inputs"}
        What the QP decides for the first ``Nu`` stages (§3.1): the input increments
        (increment bounds are simple bounds, input bounds rows) or the inputs (the
        other way round).
    """

    name: str
    model: Model
    N: int
    Nu: int
    dt: float
    nz: int
    blocks: tuple[StageParameterBlock, ...]
    input_lb: np.ndarray
    input_ub: np.ndarray
    du_lb: np.ndarray
    du_ub: np.ndarray
    input_rows: tuple[np.ndarray, np.ndarray] | None
    increment_weight: np.ndarray
    heading: int | None = None
    linearizes: bool = False
    n_report: int = 0
    decision: str = "increments"

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return self.model.nu

    @property
    def n_params(self) -> int:
        """Length of one stage's parameter vector."""
        return sum(b.size for b in self.blocks)

    def stage_vector(self, t: ca.SX, given: ca.SX) -> ca.SX:
        """One stage's parameters, symbolically: each embedded block from the stage's
        time ``t``, the others from ``given`` (that stage's slice of the build's input)."""
        parts, o = [], 0
        for b in self.blocks:
            # A function's structural zeros are entries of the vector all the same.
            parts.append(ca.densify(b.function(t)) if b.function is not None
                         else given[o:o + b.size])
            o += b.size
        return ca.vertcat(*parts) if parts else ca.SX(0, 1)

    @abc.abstractmethod
    def pieces(self, x: ca.SX, w_prev: ca.SX, W: list[ca.SX], params: list[ca.SX],
               plan_x: ca.SX, plan_u: ca.SX) -> Pieces:
        """The symbolic pieces for the measured state ``x``, the previous formulation
        input ``w_prev``, the formulation inputs ``W`` (``w_prev`` plus the increments,
        held after ``Nu``), the stage parameters ``params`` (N + 1 vectors) and the
        linearization plan."""

    @abc.abstractmethod
    def key(self) -> str:
        """A hash identifying the transcribed problem (for caches of build functions)."""

    def initial_plan(self, x: np.ndarray, params: np.ndarray, u_prev: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray] | None:
        """The linearization plan of a step without a successful plan (None: the
        formulation does not linearize along a plan)."""
        return None

    def reference_input(self, params0: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """The input the failure policy falls back on when the plan is used up, from the
        stage-0 parameters (default: the last applied input, held)."""
        return np.asarray(u_prev, dtype=float).copy()
