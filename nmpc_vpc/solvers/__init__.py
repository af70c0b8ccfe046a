"""One ``solve(qp)`` interface over a registry of QP back-ends.

>>> import nmpc_vpc as nv
>>> "daqp" in nv.available_solvers()
True
"""

from .base import COMMON_OPTIONS, Backend, SolverInfo, SolverOptions, native_settings
from .registry import (
    ENTRY_POINT_GROUP,
    available_solvers,
    backend_class,
    qpsolvers_solvers,
    register_solver,
    registered_solvers,
    reset_plugins,
    restore_solver,
    solver_info,
    unregister_solver,
)
from .result import QPResult, RawSolution, Status, WarmStart
from .solver import DEFAULT_SOLVER, Solver, make_solver, solve

__all__ = [
    "COMMON_OPTIONS",
    "DEFAULT_SOLVER",
    "ENTRY_POINT_GROUP",
    "Backend",
    "QPResult",
    "RawSolution",
    "Solver",
    "SolverInfo",
    "SolverOptions",
    "Status",
    "WarmStart",
    "available_solvers",
    "backend_class",
    "make_solver",
    "native_settings",
    "qpsolvers_solvers",
    "register_solver",
    "registered_solvers",
    "reset_plugins",
    "restore_solver",
    "solve",
    "solver_info",
    "unregister_solver",
]
