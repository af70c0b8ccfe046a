"""The solvers that run inside the compiled step: one module each (see
:mod:`nmpc_vpc.step.stage`)."""

from __future__ import annotations

import importlib

from ..stage import Stage

#: Solver name -> the module of its stage (its ``STAGE`` is the class). Imported on
#: first use: importing one compiles (or loads) its C callbacks.
STAGES = {
    "daqp": "nmpc_vpc.step.stages.daqp",
    "vpcdnn": "nmpc_vpc.step.stages.vpcdnn",
}


def stage_class(solver: str) -> type[Stage] | None:
    """The stage of ``solver`` (None: the solver has none)."""
    module = STAGES.get(solver)
    return None if module is None else importlib.import_module(module).STAGE
