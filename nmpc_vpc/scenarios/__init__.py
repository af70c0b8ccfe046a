"""Ready-made closed-loop experiments, registered by name.

- the paper's (:mod:`.paper`): ``paper-circle``, ``paper-figure8`` and their variants,
  ``sinusoid-bicycle``; docs/formulation.md §9;
- general problems (:mod:`.systems`): ``cartpole``, ``obstacles``, ``quadrotor``;
  docs/formulation.md §11.6.

:func:`nmpc_vpc.simulate` runs any of them with any solver; add yours with
:func:`register_scenario`.
"""

from .base import (
    IMPLEMENTATION,
    Scenario,
    available_scenarios,
    get_scenario,
    register_scenario,
    same_setting,
)
from .paper import (
    PAPER_INCREMENTS,
    TUNED,
    TUNINGS,
    paper_circle,
    paper_figure8,
    sinusoid_bicycle,
)
from .systems import cartpole_scenario, obstacles_scenario, quadrotor_scenario

for _name, _factory in {
    "paper-circle": paper_circle,
    "paper-circle-behind": lambda: paper_circle("behind"),
    "paper-figure8": paper_figure8,
    "paper-circle-tuned": lambda: paper_circle(tuning="tuned"),
    "paper-figure8-tuned": lambda: paper_figure8(tuning="tuned"),
    "sinusoid-bicycle": sinusoid_bicycle,
    "cartpole": cartpole_scenario,
    "obstacles": obstacles_scenario,
    "quadrotor": quadrotor_scenario,
}.items():
    register_scenario(_name, _factory)
del _name, _factory

__all__ = ["IMPLEMENTATION", "PAPER_INCREMENTS", "TUNED", "TUNINGS", "Scenario",
           "available_scenarios", "cartpole_scenario", "get_scenario",
           "obstacles_scenario", "paper_circle", "paper_figure8", "quadrotor_scenario",
           "register_scenario", "same_setting", "sinusoid_bicycle"]
