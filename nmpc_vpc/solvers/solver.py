"""One ``solve(qp)`` over every back-end, and the stateful :class:`Solver` for loops."""

from __future__ import annotations

import traceback
from time import perf_counter
from typing import Any

from ..errors import ModelError, NonFiniteError, SolverOptionError
from ..ocp_qp import OcpQP
from ..qp import QP
from .base import COMMON_OPTIONS, Backend, SolverInfo, SolverOptions
from .registry import backend_class, solver_info
from .result import (
    QPResult,
    RawSolution,
    Status,
    WarmStart,
    assemble_result,
    checked_claim,
    infeasible_result,
    not_finite_result,
)

#: Claims that are checked before they are passed on (docs/formulation.md §4.6).
INFEASIBLE = (Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE)

#: Default back-end of :func:`solve`. Chosen by measurement (``benchmarks/solver_micro.py``):
#: on the paper's 4-variable, 26-row QP DAQP is the fastest exact solver cold and
#: stateful, it returns exact active-set solutions (residuals ~1e-15), detects
#: infeasibility, and takes warm starts. Clarabel is the robust choice for large
#: sparse problems.
DEFAULT_SOLVER = "daqp"


class Solver:
    """A configured back-end that keeps its workspace between solves.

    Create one with :func:`make_solver`. :meth:`solve` updates the back-end's
    workspace in place when the QP's structure is unchanged (OSQP / Clarabel /
    ProxSuite ``update``, a DAQP ``Model``) and sets it up afresh otherwise; results
    equal those of a cold :func:`solve` within ``tol``.

    Attributes
    ----------
    name : str
        Registry name of the back-end.
    info : SolverInfo
        Its capabilities.
    options : SolverOptions
        Common and back-end specific options.
    """

    def __init__(self, name: str, backend_cls: type[Backend], options: SolverOptions) -> None:
        self.name = name
        self.info: SolverInfo = getattr(backend_cls, "info", None) or solver_info(name)
        self.options = options
        self._backend_cls = backend_cls
        self._backend: Backend | None = None
        self._structure: tuple | None = None
        self._tol = options.tol
        self._time_limit = options.time_limit

    def reset(self) -> None:
        """Drop the workspace: the next solve sets up from scratch."""
        self._backend = None
        self._structure = None

    def new_backend(self) -> Backend:
        """A fresh back-end configured with :attr:`options`, not set up for any QP.

        Its option values are checked here (:meth:`Backend.validate_native`); the solver's
        own workspace is not touched.
        """
        return self._backend_cls(self.options)

    def solve(self, qp: QP | OcpQP, warm_start: Any = None,
              same_horizon: bool = False) -> QPResult:
        """Solve ``qp``, reusing the workspace where the structure allows.

        Parameters
        ----------
        qp : QP or OcpQP
            The problem (a stage-structured one goes to a structured back-end as it is,
            to any other assembled: sparse, or dense for a solver of dense QPs only; the
            result's vectors are in :meth:`OcpQP.to_qp`'s layout then).
        warm_start : array, WarmStart or QPResult, optional
            Primal start, or primal and duals (used where the back-end takes them).
        same_horizon : bool
            ``qp`` is on the horizon of the last QP this solver solved (a later QP of
            one SQP step), not the next control step's: a back-end that carries its
            multipliers from solve to solve (``"riccati"``, ``"vpcdnn"`` on an OcpQP)
            keeps them as they are instead of shifting them one stage.

        Returns
        -------
        QPResult
            Never raises for a hard or infeasible problem: the status says what happened.
        """
        if isinstance(qp, OcpQP) and not self.info.structured:
            # the same problem, for a solver of general QPs: dense for one of dense QPs
            try:
                qp = qp.to_qp(dense=self.info.dense and not self.info.sparse)
            except NonFiniteError as exc:  # in a closed loop: a status, as riccati says
                return not_finite_result(str(exc), self.name, self._tol)
        elif self.info.structured_only and not isinstance(qp, OcpQP):
            raise ModelError(f"solver {self.name!r} solves stage-structured QPs (OcpQP, "
                             "NMPC(..., qp_form='structured')); give it one, or choose "
                             "another solver for this QP.")
        warm = WarmStart.coerce(warm_start, qp.n)
        reason = qp.trivially_infeasible()
        if reason is not None:
            return infeasible_result(reason, self.name, self._tol)
        structure = qp.structure()
        t0 = perf_counter()
        try:
            reused = (self._backend is not None and structure == self._structure
                      and self._backend.update(qp))
            if not reused:
                self._backend = self.new_backend()
                self._backend.setup(qp)
                self._structure = structure
            t1 = perf_counter()
            self._backend.same_horizon = bool(same_horizon)
            raw = self._backend.solve(warm)
            if not isinstance(raw, RawSolution):
                raise TypeError(f"{type(self._backend).__name__}.solve returned "
                                f"{type(raw).__name__}, not a RawSolution")
        except SolverOptionError:
            raise
        except Exception as exc:  # a back-end crash is a status, not a crash of the loop
            self.reset()
            t1 = perf_counter()
            return QPResult(None, None, None, None, Status.NUMERICAL_ERROR,
                            f"exception: {type(exc).__name__}: {exc}", self.name, self._tol,
                            setup_time=t1 - t0, info={"exception": repr(exc),
                                                      "traceback": traceback.format_exc()})
        t2 = perf_counter()
        residuals, objective = qp.check(raw.x, raw.y, raw.z, raw.z_box)
        status = None
        if (self._time_limit is not None and not self._backend.enforces_time_limit
                and t2 - t1 > self._time_limit):
            status = Status.TIME_LIMIT  # checked after the fact; see SolverInfo.time_limit
        t3 = perf_counter()
        raw.info["workspace"] = "updated" if reused else "setup"
        result = assemble_result(raw, self.name, self._tol, residuals, objective, t1 - t0,
                                 t2 - t1, t3 - t2, status)
        return checked_claim(qp, result) if result.status in INFEASIBLE else result

    def __repr__(self) -> str:
        return f"Solver({self.name!r}, tol={self._tol:g})"


def make_solver(
    name: str = DEFAULT_SOLVER,
    *,
    tol: float = 1e-6,
    max_iter: int | None = None,
    time_limit: float | None = None,
    verbose: bool = False,
    **solver_options: Any,
) -> Solver:
    """Configure a back-end once, for many solves (see :class:`Solver`).

    Parameters
    ----------
    name : str
        A registered name (:func:`available_solvers`) or ``"qpsolvers:<name>"``.
    tol : float, default 1e-6
        Absolute tolerance on our KKT residuals, mapped onto the back-end's own.
    max_iter : int, optional
        Iteration cap (back-end default when None).
    time_limit : float, optional
        Seconds per solve.
    verbose : bool, default False
        Let the back-end print.
    **solver_options
        Back-end specific options; unknown names raise :class:`SolverOptionError`
        listing the legal ones (``qpsolvers:<name>`` passes them through to qpsolvers).

    Raises
    ------
    UnknownSolverError
        Unknown or uninstalled solver; the message lists the available ones.
    SolverOptionError
        Unknown option or invalid value.
    """
    backend_cls = backend_class(name)
    if "warm_start" in solver_options:
        raise SolverOptionError("warm_start is given per solve: solver.solve(qp, "
                                "warm_start=...), or solve(qp, warm_start=...).")
    legal = backend_cls.native_options()
    if legal is not None:  # None: the back-end passes options through unchecked
        unknown = sorted(set(solver_options) - set(legal))
        if unknown:
            raise SolverOptionError(
                f"unknown option(s) {', '.join(map(repr, unknown))} for solver {name!r}. "
                f"Common options: {', '.join(COMMON_OPTIONS)}. {name}-specific options: "
                f"{', '.join(sorted(legal)) or 'none'}."
            )
    options = SolverOptions(tol=tol, max_iter=max_iter, time_limit=time_limit,
                            verbose=verbose, native=solver_options)
    solver = Solver(name, backend_cls, options)
    solver.new_backend()  # validate option values now, not at the first solve
    return solver


def solve(
    qp: QP,
    solver: str = DEFAULT_SOLVER,
    *,
    tol: float = 1e-6,
    max_iter: int | None = None,
    time_limit: float | None = None,
    warm_start: Any = None,
    verbose: bool = False,
    **solver_options: Any,
) -> QPResult:
    """Solve a QP with any registered back-end.

    Parameters
    ----------
    qp : QP
        The problem.
    solver : str, default ``DEFAULT_SOLVER`` ("daqp")
        A name from :func:`available_solvers`, or ``"qpsolvers:<name>"``.
    tol : float, default 1e-6
        Absolute tolerance: the result is ``solved`` only if our primal and dual
        residuals, duality gap and multiplier signs are all within it.
    max_iter, time_limit, verbose
        See :func:`make_solver`.
    warm_start : array, WarmStart or QPResult, optional
        Starting point (primal, and duals where the back-end takes them).
    **solver_options
        Back-end specific options.

    Returns
    -------
    QPResult

    Examples
    --------
    >>> import numpy as np, nmpc_vpc as nv
    >>> qp = nv.QP(np.eye(2), [1.0, 1.0], lb=[0.0, -np.inf], ub=[1.0, np.inf])
    >>> res = nv.solve(qp, "clarabel")
    >>> res.status.value, np.round(res.x, 6).tolist()
    ('solved', [0.0, -1.0])
    """
    return make_solver(solver, tol=tol, max_iter=max_iter, time_limit=time_limit,
                       verbose=verbose, **solver_options).solve(qp, warm_start)
