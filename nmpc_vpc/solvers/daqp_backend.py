"""DAQP (dual active-set, dense) through its own ``daqp.Model`` workspace.

DAQP stores simple bounds as the first ``n`` constraints, then the rows of ``G`` and
``A`` (equalities flagged with ``sense = 5``). Its multipliers come back in one vector
``lam`` with qpsolvers' signs (positive where an upper bound is active).

Warm starts: an explicit ``warm_start`` is passed as ``primal_start`` / ``dual_start``
when the workspace is set up. A stateful DAQP (``make_solver``) updated in place keeps
the active set of its previous solve instead, which is what a warm start from the
previous (shifted) plan gives in an MPC loop, without paying for a new setup.
"""

from __future__ import annotations

from typing import Any

import daqp
import numpy as np

from ..qp import QP
from ._convert import dense, stack_multipliers
from .base import Backend, RawSolution, SolverInfo, SolverOptions, native_settings
from .registry import solver_info
from .result import Status, WarmStart

_EXITFLAGS = {
    flag: (status, f"exitflag {flag}: {text}") for flag, (status, text) in {
        5: (Status.SOLVED_INACCURATE, "feasible point (no optimality check)"),
        4: (Status.SOLVED_INACCURATE, "optimal, inexact"),
        3: (Status.SOLVED_INACCURATE, "constrained stationary point"),
        2: (Status.SOLVED_INACCURATE, "soft optimal"),
        1: (Status.SOLVED, "optimal"),
        -1: (Status.PRIMAL_INFEASIBLE, "infeasible"),
        -2: (Status.NUMERICAL_ERROR, "cycling"),
        -3: (Status.DUAL_INFEASIBLE, "unbounded"),
        -4: (Status.MAX_ITER, "iteration limit"),
        -5: (Status.NUMERICAL_ERROR, "nonconvex"),
        -6: (Status.NUMERICAL_ERROR, "overdetermined initial active set"),
        -7: (Status.TIME_LIMIT, "time limit"),
        -8: (Status.NUMERICAL_ERROR, "unsupported problem"),
    }.items()
}


def exitflag_claim(flag: int) -> tuple[Status, str]:
    """DAQP's claim and raw status text for an exit flag (DAQP's constants.h)."""
    return _EXITFLAGS.get(flag) or (Status.NUMERICAL_ERROR, f"exitflag {flag}: unknown")


def _direct(M) -> bool:
    """Whether DAQP can read ``M`` as it is (dense, float64, C order)."""
    return isinstance(M, np.ndarray) and M.dtype == np.float64 and M.flags.c_contiguous


_SETTINGS = ("primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol", "cycle_tol",
             "iter_limit", "fval_bound", "eps_prox", "eta_prox", "rho_soft", "rel_subopt",
             "abs_subopt", "sing_tol", "refactor_tol", "time_limit", "eq_reduction")


# DAQP's names for the common options (it has no verbose setting).
COMMON = {"tol": ("primal_tol", "dual_tol"), "max_iter": "iter_limit",
          "time_limit": "time_limit"}


def daqp_settings(options: SolverOptions) -> dict[str, Any]:
    """DAQP settings for our options: ``tol`` is its primal and dual tolerance (as
    qpbenchmark maps it), ``max_iter`` its ``iter_limit``, then the native settings."""
    return native_settings(options, COMMON)


class DAQPBackend(Backend):
    """DAQP back-end (see the module docstring)."""

    info: SolverInfo = solver_info("daqp")

    @classmethod
    def native_options(cls) -> dict[str, str]:
        return {k: "DAQP setting" for k in _SETTINGS}

    def _allocate(self, qp: QP) -> None:
        n, mi, me = qp.n, qp.m_ineq, qp.m_eq
        ms = n if (qp.lb is not None or qp.ub is not None) else 0
        self._sizes = (ms, mi, me)
        self._A_buffer: np.ndarray | None = None
        self._bu = np.empty(ms + mi + me)
        self._bl = np.full(ms + mi + me, -np.inf)
        self._sense = np.zeros(ms + mi + me, dtype=np.intc)
        self._sense[ms + mi:] = 5  # equality rows

    def _fill(self, qp: QP) -> None:
        """Point DAQP at the QP's data, copying only what must be stacked.

        DAQP copies what it is given into its own workspace, so dense C-contiguous
        ``P`` and ``G`` (without equality rows) are handed over as they are.
        """
        ms, mi, me = self._sizes
        P, G = qp.P, qp.G
        self._H = P if _direct(P) else dense(P)
        self._f = qp.q
        if mi and not me and _direct(G):
            self._A = G
        else:
            if self._A_buffer is None:
                self._A_buffer = np.empty((mi + me, qp.n))
            if mi:
                self._A_buffer[:mi] = dense(G)
            if me:
                self._A_buffer[mi:] = dense(qp.A)
            self._A = self._A_buffer
        if mi:
            self._bu[ms:ms + mi] = qp.h
        if me:
            self._bu[ms + mi:] = qp.b
            self._bl[ms + mi:] = qp.b
        if ms:
            self._bu[:ms] = np.inf if qp.ub is None else qp.ub
            self._bl[:ms] = -np.inf if qp.lb is None else qp.lb

    def setup(self, qp: QP) -> None:
        self._allocate(qp)
        self._fill(qp)
        self._model: daqp.Model | None = None
        self._fresh = True
        self._update_flag = 0

    def stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                               np.ndarray, int]:
        """The problem as DAQP reads it, after :meth:`setup`: ``(H, f, A, bupper, blower,
        sense, ms)``. ``H``, ``f`` and ``A`` are the QP's own arrays when they are dense
        C-order float64 without equality rows (else stacked copies); ``bupper`` /
        ``blower`` are ``[bounds; rows]``, refreshed in place by :meth:`update`."""
        return self._H, self._f, self._A, self._bu, self._bl, self._sense, self._sizes[0]

    def dual_start(self, warm: WarmStart) -> np.ndarray | None:
        """A warm start's multipliers in DAQP's order (None without any)."""
        ms, mi, me = self._sizes
        return stack_multipliers([(warm.z_box, ms), (warm.z, mi), (warm.y, me)])

    def update(self, qp: QP) -> bool:
        # The Solver only calls update for an unchanged structure (sizes, bounds).
        if self._model is None:
            return False
        self._fill(qp)
        # A = None without rows: daqp.Model.update indexes A[0, 0] when it is given.
        self._update_flag = self._model.update(H=self._H, f=self._f,
                                               A=self._A if self._A.shape[0] else None,
                                               bupper=self._bu, blower=self._bl)
        self._fresh = False
        return True

    def solve(self, warm: WarmStart | None) -> RawSolution:
        if self._model is None:
            primal, dual = (None, None) if warm is None else (warm.x, self.dual_start(warm))
            self._model = daqp.Model()
            self._model.settings = daqp_settings(self.options)
            exitflag, _ = self._model.setup(self._H, self._f, self._A, self._bu, self._bl,
                                            self._sense, primal_start=primal,
                                            dual_start=dual)
            if exitflag < 0:
                claim, text = exitflag_claim(exitflag)
                self._model = None
                return RawSolution(None, None, None, None, claim, f"setup {text}")
        if self._update_flag < 0:  # DAQP keeps the failed parts pending for the next update
            claim, text = exitflag_claim(self._update_flag)
            return RawSolution(None, None, None, None, claim, f"update {text}")
        x, _fval, exitflag, info = self._model.solve()
        claim, text = exitflag_claim(exitflag)
        ms, mi, _me = self._sizes
        lam = np.asarray(info["lam"])
        found = exitflag > 0
        z_box = lam[:ms] if ms else None
        return RawSolution(
            np.asarray(x) if found else None,
            lam[ms + mi:] if found and self._sizes[2] else None,
            lam[ms:ms + mi] if found and mi else None,
            z_box if found else None,
            claim, text, int(info["iterations"]),
            warm_started=warm is not None or not self._fresh,
            info={"daqp_solve_time": info["solve_time"]},
        )
