"""``"riccati"``: our solver of stage-structured QPs (docs/formulation.md §12.2).

It takes an :class:`~nmpc_vpc.ocp_qp.OcpQP` as it is (never assembled) and solves it by
Riccati recursions, each costing ``O(N (nx + nu)^3)``, so a solve grows linearly with the
horizon (:func:`.riccati_kernels.solve`, compiled for the QP's sizes by
:mod:`.riccati_codegen`):

- ``method="alm"`` (default): semismooth Newton on the augmented Lagrangian of the
  bounds, the dynamics kept exact, its multipliers started from the last solve's shifted
  one stage (``dual_start``); one Newton LQ per control step where the active set
  holds. After :attr:`RiccatiBackend.ALM_STEPS` Newton steps without convergence the
  interior-point method takes over (``info["method"] == "alm+ipm"``); after two such
  hand-overs in a row the ALM backs off: the next QPs go to the IPM alone
  (``info["method"] == "ipm"``) for a while, or until one of its answers shows the active
  set holding again (:func:`.riccati_kernels.solve`);
- ``method="ipm"``: Mehrotra's predictor-corrector interior-point method alone.

The answer is returned in :meth:`OcpQP.to_qp`'s layout and qpsolvers' sign conventions,
so that our stage-wise residual check (§12.3) judges it like any other. It takes no warm
start from the caller (the ALM's start is the origin, i.e. the plan, and its own last
multipliers), and does not detect infeasibility: an infeasible QP ends at ``max_iter``
(and our verdict says so).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import SolverOptionError
from ..ocp_qp import OcpQP
from . import riccati_kernels as kern
from .base import Backend, RawSolution, SolverInfo
from .registry import solver_info
from .result import Status, WarmStart
from .riccati_codegen import kernels_for

_CLAIMS = {kern.SOLVED: (Status.SOLVED, "solved"),
           kern.MAX_ITER: (Status.MAX_ITER, "maximum iterations"),
           kern.NOT_CONVEX: (Status.NUMERICAL_ERROR,
                             "a Riccati pivot is not positive: the QP is not strictly "
                             "convex in the inputs along the dynamics (or, for a free x0, "
                             "in x0)"),
           kern.NOT_FINITE: (Status.NUMERICAL_ERROR, "non-finite iterate"),
           kern.WRONG_SIZES: (Status.NUMERICAL_ERROR, "kernels compiled for other sizes"),
           kern.STALLED: (Status.NUMERICAL_ERROR, "a Riccati pivot was lost late in the "
                          "iteration; the last iterate is returned"),
           kern.REFUTED: (Status.NUMERICAL_ERROR, "its answer did not pass our KKT check"),
           kern.HANDED_OVER: (Status.MAX_ITER, "handed to the IPM: the line search cut its "
                              "first inner problem's step (the warm start's active set does "
                              "not hold)")}

#: ``info["alm"]`` of a solve the ALM backed off from (:func:`.riccati_kernels.solve`).
_BACKED_OFF = "backed off: it handed the last QPs it took over, so the IPM alone solves " \
              "this one"

#: The legal values of each option.
METHODS = ("alm", "ipm")
DUAL_STARTS = ("shift", "previous", "zero")


class RiccatiBackend(Backend):
    """The Riccati back-end (see the module docstring)."""

    info: SolverInfo = solver_info("riccati")
    DEFAULT_MAX_ITER: ClassVar[int] = 50
    #: Newton steps the ALM gets before the IPM takes over: it takes one to three where
    #: the last step's active set and multipliers still hold (a control loop), many from a
    #: cold start with many active bounds (a random QP, a loop's first steps), which the
    #: IPM does in about eight to forty iterations. It hands over sooner, at the first
    #: step of its first inner problem that the line search cuts (§12.2).
    ALM_STEPS: ClassVar[int] = 8

    @classmethod
    def native_options(cls) -> dict[str, str]:
        return {"method": f"one of {METHODS}: the augmented-Lagrangian semismooth Newton "
                          "method, falling back to the interior point one if it does not "
                          "converge (default), or the interior point method alone",
                "dual_start": f"one of {DUAL_STARTS}: the ALM's first multipliers, the last "
                              "solve's shifted one stage (receding horizon, default), as "
                              "they are, or zero",
                "rho": "the ALM's first penalty (default 1e6; at least 1e4 times the "
                       "largest soft-row weight Zs)"}

    def validate_native(self, native: dict[str, Any]) -> None:
        for key, legal in (("method", METHODS), ("dual_start", DUAL_STARTS)):
            if key in native and native[key] not in legal:
                raise SolverOptionError(f"riccati option {key}={native[key]!r}: use one of "
                                        f"{', '.join(map(repr, legal))}.")
        rho = native.get("rho", 1e6)
        if isinstance(rho, bool) or not (isinstance(rho, numbers.Real)
                                         and 0.0 < rho < float("inf")):
            raise SolverOptionError(f"riccati option rho={rho!r}: use a positive number.")
        self._method = native.get("method", "alm")
        self._dual_start = native.get("dual_start", "shift")
        self._rho = float(rho)

    def setup(self, qp: OcpQP) -> None:
        if not isinstance(qp, OcpQP):
            raise TypeError("the riccati back-end solves OcpQPs")
        N, nx, nu, ng = qp.N, qp.nx, qp.nu, qp.ng
        self._kern = kernels_for(nx, nu, ng)
        self._ws = self._kern.workspace(N, nx, nu, ng)
        self._layout = qp.layout()  # fixed by the structure (the Solver compares it)
        self._qp = qp
        self._solved_before = False  # whose multipliers could start the next solve
        self._kkt = np.empty(9)  # our check of its answer (the Solver checks it again)

    def update(self, qp: OcpQP) -> bool:
        self._qp = qp  # the structure (sizes, soft rows) is the Solver's to compare
        return True

    def settings(self) -> RiccatiSettings:
        """What a call of the kernels takes of the options (the compiled structured step,
        :mod:`nmpc_vpc.step.structured_compiled`, calls them itself)."""
        max_iter = int(self.options.max_iter or self.DEFAULT_MAX_ITER)
        alm = self._method == "alm"
        return RiccatiSettings(float(self.options.tol), max_iter,
                               min(max_iter, self.ALM_STEPS) if alm else 0, self._rho,
                               alm and self._dual_start == "shift", self._dual_start != "zero")

    def solve(self, warm: WarmStart | None) -> RawSolution:
        qp, ws, lay = self._qp, self._ws, self._layout
        st = self.settings()
        n = int(lay["n"])
        x, y, z, z_box = np.empty(n), np.empty(qp.N * qp.nx), np.empty(qp.m_ineq), np.empty(n)
        before = self._solved_before  # the multipliers start from the last solve's
        code, alm_code, newton, ipm_iters, rho, mu = self._kern.solve(
            qp.A, qp.B, qp.b, qp.Q, qp.S, qp.R, qp.q, qp.r, qp.lbx, qp.ubx, qp.lbu, qp.ubu,
            qp.C, qp.D, qp.lg, qp.ug, qp.soft, qp.Zs, qp.zs, ws, st.tol, st.max_iter,
            st.alm_steps, st.rho, before and st.shift and not self.same_horizon,
            before and st.warm, lay["x"], lay["u"],
            lay["sl"], lay["su"], x, y, z, z_box, self._kkt)
        self._solved_before = code == kern.SOLVED
        return raw_solution(code, alm_code, newton, ipm_iters, rho, mu, st.alm_steps > 0,
                            x, y, z, z_box)


@dataclass(frozen=True)
class RiccatiSettings:
    """The options as the kernels take them.

    Attributes
    ----------
    tol : float
        Tolerance of the methods' own stopping tests.
    max_iter : int
        Iterations of the interior-point method.
    alm_steps : int
        Newton steps of the ALM before the IPM takes over (0: the IPM alone).
    rho : float
        The ALM's first penalty.
    shift, warm : bool
        Whether the ALM's multipliers, after a solved QP, are shifted one stage (not for
        a QP on the same horizon, ``Backend.same_horizon``) and whether they are used at
        all (``dual_start``); after anything else they start from zero.
    """

    tol: float
    max_iter: int
    alm_steps: int
    rho: float
    shift: bool
    warm: bool


def raw_solution(code: int, alm_code: int, newton: int, ipm_iters: int, rho: float,
                 mu: float, alm: bool, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                 z_box: np.ndarray) -> RawSolution:
    """The back-end's answer from what :func:`.riccati_kernels.solve` returned (the point's
    vectors ``x, y, z, z_box`` as it wrote them; ``alm``: whether the ALM ran)."""
    skipped = alm and alm_code == kern.SKIPPED
    info: dict[str, Any] = {"method": "+".join(
        m for m, ran in (("alm", alm and not skipped), ("ipm", ipm_iters >= 0)) if ran)}
    if skipped:
        info["alm"] = _BACKED_OFF
    elif alm:
        info.update(newton_steps=int(newton), rho=float(rho))
        if ipm_iters >= 0:
            info["alm"] = _CLAIMS[int(alm_code)][1]
    if ipm_iters >= 0:
        info.update(ipm_iterations=int(ipm_iters), mu=float(mu))
    iters = int(newton) + max(int(ipm_iters), 0)
    claim, raw = _CLAIMS[int(code)]
    if code in (kern.NOT_CONVEX, kern.NOT_FINITE, kern.WRONG_SIZES):
        return RawSolution(None, None, None, None, claim, raw, iters, info=info)
    return RawSolution(x, y, z if z.size else None, z_box, claim, raw, iters, info=info)
