"""What a closed-loop experiment is, and the registry of experiments by name.

A :class:`Scenario` bundles a plant model, what to control (a planar reference tracked
by the options of :attr:`Scenario.controller`, or a :class:`~nmpc_vpc.Problem`), an
initial state and a duration; :func:`nmpc_vpc.simulate` runs it with any solver.
Scenarios are registered by name for the command line and the benchmark suites
(:func:`register_scenario`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ModelError
from ..models import Model
from ..problem import Problem
from ..problems import Obstacle
from ..references import Reference


@dataclass(frozen=True, eq=False)
class Scenario:
    """A closed-loop experiment.

    Attributes
    ----------
    name : str
        Registry name.
    model : Model
        Plant and prediction model.
    reference : Reference or None
        A planar trajectory to track (tracked by the options of :attr:`controller`, or
        part of :attr:`problem`); None for other problems.
    x0 : ndarray
        Initial state; the plant starts with a zero input before it (``u0 = 0``).
    duration : float
        Seconds simulated.
    dt : float
        Sampling period.
    controller : dict
        Default :class:`nmpc_vpc.NMPC` keyword arguments of the experiment (with a
        :attr:`problem`, only how to solve it: the runtime options).
    transient : float
        Seconds excluded from the "after transient" metrics.
    figures : dict
        Paper figure numbers of this scenario's plots, for the titles of a run of the
        paper's set-up (:meth:`is_paper_setup`) only.
    description : str
        One line.
    tuning : str
        Whose weights the controller settings are ("paper", "tuned"; "" for none in
        particular), for titles.
    setup : dict
        What a run needs beyond :attr:`controller` to be the paper's set-up (the paper's
        scenarios: ``{"formulation": "paper"}``).
    figure_note : str
        How a title cites the paper's figure ``{num}`` for such a run.
    problem : Problem, optional
        The problem the controller solves, when the experiment states one
        (``NMPC(problem, **controller)``); None: ``NMPC(model, reference, **controller)``.
    band : dict
        Output entries and their tolerance, for the metrics' "time into the band"
        (e.g. the pole angle within 0.1 rad of upright).
    obstacles : tuple of Obstacle
        Discs to draw on the path (those the problem keeps the robot out of).
    """

    name: str
    model: Model
    reference: Reference | None
    x0: np.ndarray
    duration: float
    dt: float = 0.1
    controller: dict[str, Any] = field(default_factory=dict)
    transient: float = 10.0
    figures: dict[str, int] = field(default_factory=dict)
    description: str = ""
    tuning: str = ""
    setup: dict[str, Any] = field(default_factory=dict)
    figure_note: str = "paper Fig. {num}"
    problem: Problem | None = None
    band: dict[int, float] = field(default_factory=dict)
    obstacles: tuple[Obstacle, ...] = ()

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (``controller`` entries are merged)."""
        if "controller" in changes:
            changes["controller"] = {**self.controller, **changes["controller"]}
        return dataclasses.replace(self, **changes)

    @property
    def steps(self) -> int:
        """Number of control steps."""
        return round(self.duration / self.dt)

    def is_paper_setup(self, options: dict[str, Any], formulation: str) -> bool:
        """Whether a run with controller ``options`` (those given on top of
        :attr:`controller`) and ``formulation`` is the experiment :attr:`figures` cites:
        the scenario's settings and :attr:`setup`, any solver and implementation."""
        if not self.figures:
            return False
        required = {**self.controller, **self.setup}
        if formulation != required.get("formulation", formulation):
            return False
        for key, value in options.items():
            if key in IMPLEMENTATION or key == "formulation":
                continue
            if key not in required or not same_setting(value, required[key]):
                return False
        return True


#: Controller options that change how a problem is solved, not which problem it is.
IMPLEMENTATION = frozenset({"solver", "solver_options", "warm_start", "reuse_workspace",
                            "codegen", "compiled_step"})


def same_setting(a: Any, b: Any) -> bool:
    """Whether two values of a controller option are the same (arrays by value)."""
    try:
        return bool(np.array_equal(np.asarray(a, dtype=object), np.asarray(b, dtype=object)))
    except (TypeError, ValueError):
        return a == b


_SCENARIOS: dict[str, Callable[[], Scenario]] = {}


def register_scenario(name: str, factory: Callable[[], Scenario], replace: bool = False
                      ) -> None:
    """Make ``factory()`` available by ``name`` (CLI, benchmark suites)."""
    if name in _SCENARIOS and not replace:
        raise ValueError(f"scenario {name!r} exists; pass replace=True to override it.")
    _SCENARIOS[name] = factory


def available_scenarios() -> list[str]:
    """Registered scenario names."""
    return list(_SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """The scenario registered as ``name``."""
    factory = _SCENARIOS.get(name)
    if factory is None:
        raise ModelError(f"unknown scenario {name!r}; available: "
                         f"{', '.join(available_scenarios())}.")
    return factory()


