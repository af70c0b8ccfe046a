"""DAQP (dual active-set, dense) through its C API (:mod:`.daqp_capi`).

DAQP stores simple bounds as the first ``n`` constraints, then the rows of ``G`` and
``A`` (equalities flagged ``EQUALITY``). Its multipliers come back in one vector
``lam`` with qpsolvers' signs (positive where an upper bound is active).

The workspace is DAQP's own, reached through ``ctypes``; each QP is one
:func:`.daqp_capi.update` and one :func:`.daqp_capi.solve`, the same compiled functions
the compiled control step calls (:mod:`nmpc_vpc.step.stages.daqp`), so that both step
paths run the same code. DAQP reads ``H``, ``f`` and ``A`` where they are (dense,
float64, C order: no copy) or from copies of this back-end's.

Warm starts: an explicit ``warm_start`` is passed as the primal / dual start when the
workspace is set up (at the first solve). A stateful DAQP (``make_solver``) updated in
place keeps the active set of its previous solve instead, which is what a warm start
from the previous (shifted) plan gives in an MPC loop, without paying for a new setup.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import UnknownSolverError
from ..qp import QP
from . import daqp_capi
from ._convert import dense, stack_multipliers
from .base import Backend, RawSolution, SolverInfo, SolverOptions, native_settings
from .registry import solver_info
from .result import Status, WarmStart

_EMPTY = np.zeros(0)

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


def _direct(M: Any) -> bool:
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
    """DAQP back-end (see the module docstring).

    Attributes
    ----------
    workspace : daqp_capi.DAQPWorkspace or None
        DAQP's workspace, set up at the first solve.
    bupper, blower : ndarray
        ``[bounds; G rows; A rows]`` as DAQP reads them (refreshed by each update).
    """

    info: SolverInfo = solver_info("daqp")

    def __init__(self, options: SolverOptions) -> None:
        super().__init__(options)
        try:
            daqp_capi.check_version()
        except daqp_capi.LayoutError as exc:
            raise UnknownSolverError(
                f"solver 'daqp' cannot run: {exc}. nmpc-vpc calls DAQP's C API; install "
                "the release it mirrors: pip install 'daqp>=0.11,<0.12'.") from exc

    @classmethod
    def native_options(cls) -> dict[str, str]:
        return {k: "DAQP setting" for k in _SETTINGS}

    def setup(self, qp: QP) -> None:
        n, mi, me = qp.n, qp.m_ineq, qp.m_eq
        ms = n if (qp.lb is not None or qp.ub is not None) else 0
        self._sizes = (ms, mi, me)
        self._A_buffer: np.ndarray | None = None
        self.bupper = np.empty(ms + mi + me)
        self.blower = np.full(ms + mi + me, -np.inf)
        self._sense = np.zeros(ms + mi + me, dtype=np.intc)
        self._sense[ms + mi:] = daqp_capi.EQUALITY
        self.workspace: daqp_capi.DAQPWorkspace | None = None
        self._update_flag = 0
        self._fill(qp)

    def _fill(self, qp: QP) -> None:
        """Point DAQP at the QP's data, copying only what must be stacked or converted."""
        ms, mi, me = self._sizes
        P, G = qp.P, qp.G
        self._H = P if _direct(P) else dense(P)
        self._f = qp.q if _direct(qp.q) else np.ascontiguousarray(qp.q, dtype=np.float64)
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
        daqp_capi.stack_bounds(self.bupper, self.blower,
                               qp.lower_bounds() if ms else _EMPTY,
                               qp.upper_bounds() if ms else _EMPTY,
                               qp.h if mi else _EMPTY, qp.b if me else _EMPTY)
        if self.workspace is not None:
            self.workspace.point_at(self._H, self._f, self._A)

    def reads_in_place(self, qp: QP) -> bool:
        """Whether DAQP reads ``qp``'s ``P``, ``q`` and ``G`` where they are (no copies),
        so that an update sees what is written into those arrays."""
        return (self._H is qp.P and self._f is qp.q
                and (self._A is qp.G or not self._A.shape[0]))

    def dual_start(self, warm: WarmStart) -> np.ndarray | None:
        """A warm start's multipliers in DAQP's order (None without any)."""
        ms, mi, me = self._sizes
        return stack_multipliers([(warm.z_box, ms), (warm.z, mi), (warm.y, me)])

    def start(self, warm: WarmStart | None) -> int:
        """Set DAQP's workspace up on the data given last, from ``warm``'s active set;
        DAQP's exit flag (< 0: failed, and no workspace is kept)."""
        ws = daqp_capi.DAQPWorkspace(self._H, self._f, self._A, self.bupper, self.blower,
                                     self._sizes[0], daqp_settings(self.options), self._sense)
        primal, dual = (None, None) if warm is None else (warm.x, self.dual_start(warm))
        flag = ws.setup(primal, dual)
        if flag >= 0:
            self.workspace = ws
        return flag

    def update(self, qp: QP) -> bool:
        # The Solver only calls update for an unchanged structure (sizes, bounds).
        if self.workspace is None:
            return False
        self._fill(qp)
        self._update_flag = daqp_capi.update(self.workspace.handle)
        return True

    def solve(self, warm: WarmStart | None) -> RawSolution:
        if self.workspace is None:
            flag = self.start(warm)
            if flag < 0:
                claim, text = exitflag_claim(flag)
                return RawSolution(None, None, None, None, claim, f"setup {text}")
        elif self._update_flag < 0:
            claim, text = exitflag_claim(self._update_flag)
            return RawSolution(None, None, None, None, claim, f"update {text}")
        ws = self.workspace
        ms, mi, me = self._sizes
        n = ws.n
        out = np.empty(n + me + mi + ms)  # a fresh answer: results outlive the next solve
        x, y, z, z_box = out[:n], out[n:n + me], out[n + me:n + me + mi], out[n + me + mi:]
        exitflag, iterations, warm_started = daqp_capi.solve(ws.handle, ws.x, ws.lam,
                                                             x, y, z, z_box)
        claim, text = exitflag_claim(exitflag)
        found = exitflag > 0
        return RawSolution(
            x if found else None, y if found and me else None,
            z if found and mi else None, z_box if found and ms else None,
            claim, text, int(iterations), warm_started=bool(warm_started))
