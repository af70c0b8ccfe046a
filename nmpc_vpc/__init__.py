"""nmpc-vpc: nonlinear MPC with CasADi and pluggable QP back-ends.

Reproduces and corrects Hu et al. (2019), "Nonlinear Model Predictive Control for
Mobile Robot Using Varying-Parameter Convergent Differential Neural Network".
"""

__version__ = "0.1.0"

from .errors import (
    BoundsOrderError,
    ModelError,
    NonFiniteError,
    NotConvexError,
    NotSymmetricError,
    QPValidationError,
    ShapeError,
    SolverOptionError,
    UnknownSolverError,
)
from .qp import QP, Residuals
from .solvers import (
    DEFAULT_SOLVER,
    Backend,
    QPResult,
    RawSolution,
    Solver,
    SolverInfo,
    SolverOptions,
    Status,
    WarmStart,
    available_solvers,
    make_solver,
    register_solver,
    solve,
    solver_info,
)

__all__ = [
    "DEFAULT_SOLVER",
    "QP",
    "Backend",
    "BoundsOrderError",
    "ModelError",
    "NonFiniteError",
    "NotConvexError",
    "NotSymmetricError",
    "QPResult",
    "QPValidationError",
    "RawSolution",
    "Residuals",
    "ShapeError",
    "Solver",
    "SolverInfo",
    "SolverOptionError",
    "SolverOptions",
    "Status",
    "UnknownSolverError",
    "WarmStart",
    "__version__",
    "available_solvers",
    "make_solver",
    "register_solver",
    "solve",
    "solver_info",
]
