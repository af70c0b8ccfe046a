"""nmpc-vpc: nonlinear MPC with CasADi and pluggable QP back-ends.

Reproduces and corrects Hu et al. (2019), "Nonlinear Model Predictive Control for
Mobile Robot Using Varying-Parameter Convergent Differential Neural Network".
"""

__version__ = "0.1.0"

from . import models, notices, references, scenarios
from .batch import BatchStepInfo, ControllerBatch
from .controller import NMPC
from .errors import (
    BatchStepError,
    BoundsOrderError,
    FileFormatError,
    LowSuccessWarning,
    ModelError,
    NonFiniteError,
    NotConvexError,
    NotSymmetricError,
    QPValidationError,
    ShapeError,
    SolverOptionError,
    UnknownSolverError,
)
from .limits import Bounds
from .metrics import Metrics
from .models import Model
from .ocp_qp import OcpQP
from .problem import Constraint, Parameters, Problem
from .qp import QP, Residuals
from .settings import ControllerOptions
from .sim_result import SimResult
from .simulate import simulate
from .simulate_batch import simulate_batch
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
from .step import StepInfo

__all__ = [
    "DEFAULT_SOLVER",
    "NMPC",
    "QP",
    "Backend",
    "BatchStepError",
    "BatchStepInfo",
    "Bounds",
    "BoundsOrderError",
    "Constraint",
    "ControllerBatch",
    "ControllerOptions",
    "FileFormatError",
    "LowSuccessWarning",
    "Metrics",
    "Model",
    "ModelError",
    "NonFiniteError",
    "NotConvexError",
    "NotSymmetricError",
    "OcpQP",
    "Parameters",
    "Problem",
    "QPResult",
    "QPValidationError",
    "RawSolution",
    "Residuals",
    "ShapeError",
    "SimResult",
    "Solver",
    "SolverInfo",
    "SolverOptionError",
    "SolverOptions",
    "Status",
    "StepInfo",
    "UnknownSolverError",
    "WarmStart",
    "__version__",
    "available_solvers",
    "make_solver",
    "models",
    "notices",
    "references",
    "register_solver",
    "scenarios",
    "simulate",
    "simulate_batch",
    "solve",
    "solver_info",
]
