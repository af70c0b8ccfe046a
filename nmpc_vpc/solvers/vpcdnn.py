"""VPCDNN back-ends: the corrected network "vpcdnn" and eq. (35) as printed, "vpcdnn-paper".

"vpcdnn" (§7) drives the smoothed Fischer-Burmeister KKT error to zero,
``e' = -lambda(tau) F(e)`` with ``e = Phi_mu(d, y) = [P d + q + Gt' y + A' w ;
phi_mu(y_i, s_i) ; A d - b]``, bounds as rows ``Gt = [G; I; -I]``, ``s = ht - Gt d``.
Explicit Euler in network time ``tau`` with the capped step ``alpha_k = min(1, h
lambda(tau_k))`` gives ``J dp = -alpha_k F(e)``, solved through the reduced system
``P + Gt' diag(D_b/D_a) Gt`` (plus the equality rows): damped Newton on ``Phi_mu``
with a schedule set by the varying gain (docs/formulation.md §7). Three choices beyond
the capped Newton step of §7.3, the first two measured necessary on random QPs
(n <= 30, m <= 60, cond <= 1e3) and both switchable:

- ``backtrack`` (default on): Armijo backtracking on ``||Phi||`` (§7.5);
- ``resume`` (default on): a warm-started solve starts its network time where the
  capped step is full, ``h lambda(tau) = 1``, instead of at ``tau = 0``: the previous
  solution is close, so the damped start only spends steps (4 -> 2 per QP along the
  closed loop); backtracking keeps the full steps safe;
- ``smoothing="adaptive"`` (default): ``mu_k = max(mu, min(mu_{k-1}, 0.1
  ||e_k||_inf^2))``, a continuation that ends at §7.6's ``mu``. With a fixed
  ``mu = 1e-12`` the merit function has kinks of curvature ``~1/sqrt(mu)`` at every
  degenerate row, and Newton with backtracking stalls there on about 1% of such QPs
  (measured: 3 of 300; 0 with both safeguards).

It stops on our residuals (§4.3) at ``tol``; when it does not converge it returns
the state with the smallest residual, so a warm start is never made worse.

Given a stage-structured QP (:class:`~nmpc_vpc.ocp_qp.OcpQP`, ``NMPC(...,
qp_form="structured")``), the same network runs on its stages: the reduced system of
each step is a Newton LQ solved by a Riccati recursion (:mod:`.vpcdnn_structured`,
§12.7), so its cost grows linearly with the horizon. With an option only the dense
network has (``activation="power-sigmoid"``, ``record``, ``jit=False``) it solves the QP
assembled (:meth:`OcpQP.to_qp`) instead, as any solver of general QPs does, and says so
in the answer's ``info["qp"]``.

"vpcdnn-paper" (§6.3) is eq. (35) as printed: ``W p' = -lambda exp(kappa tau)
P_Omega(W p - l)`` with ``W = [[M, E'], [E, 0]]``, solved for ``p'`` by the
pseudo-inverse, explicit Euler in ``tau``, stop on a stalled step. It treats every row
of ``G`` (and of ``A``) as an equality and ignores the bounds, so it solves the QP only
when all inequality rows are active at the optimum with nonnegative multipliers; our
residual check then says "solved", and otherwise it does not.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ..ocp_qp import OcpQP
from ..qp import QP
from . import _neural_kernels as K
from . import _neural_numpy as NP
from ._neural import (
    ACTIVATIONS,
    GAINS,
    JIT_OPTION,
    RECORD_OPTION,
    STALL_FACTOR,
    NeuralBackend,
    Option,
    boolean,
    choice,
    nonnegative,
    positive,
    positive_or_inf,
)
from .base import RawSolution, SolverInfo
from .registry import solver_info
from .result import Status, WarmStart
from .vpcdnn_structured import StageNetwork, unsupported

#: The paper's constants (Section 5): lambda = 0.1, kappa = 1e-4.
PAPER_GAIN = {"lambda0": 0.1, "kappa": 1e-4}
#: The default gains (§7.3).
DEFAULT_GAIN = {"lambda0": 500.0, "kappa": 300.0}


def _gain_options(lambda0: float, kappa: float, presets: tuple[str, ...], preset: str
                  ) -> dict[str, Option]:
    return {
        "lambda0": Option(lambda0, positive, "a positive finite number",
                          "gain lambda(0) of the error dynamics"),
        "kappa": Option(kappa, nonnegative, "a nonnegative finite number",
                        "growth rate of the exponential gain lambda0 exp(kappa tau)"),
        "gain": choice("exp", tuple(GAINS), "gain type: lambda0 exp(kappa tau), "
                       "lambda0 (tau^q + q) with q = exponent, or lambda0"),
        "exponent": Option(2.0, positive, "a positive finite number",
                           "q of the power gain lambda0 (tau^q + q)"),
        "preset": choice(preset, presets, "named defaults of lambda0 and kappa: 'paper' = "
                         "the paper's 0.1 and 1e-4; explicit lambda0 / kappa override it"),
        "record": RECORD_OPTION,
        "jit": JIT_OPTION,
    }


class VPCDNNBackend(NeuralBackend):
    """Corrected VPCDNN (§7); see the module docstring."""

    KERNEL: ClassVar[str] = "vpcdnn_run"
    info: ClassVar[SolverInfo] = solver_info("vpcdnn")
    OPTIONS: ClassVar[dict[str, Option]] = {
        **_gain_options(DEFAULT_GAIN["lambda0"], DEFAULT_GAIN["kappa"],
                        ("default", "paper"), "default"),
        "h": Option(1e-3, positive, "a positive finite number",
                    "Euler step in network time tau; alpha_k = min(1, h lambda(tau_k))"),
        "mu": Option(1e-12, positive, "a positive finite number",
                     "smoothing of the Fischer-Burmeister function (the final value with "
                     "smoothing='adaptive'); keep it well below tol / rows"),
        "smoothing": choice("adaptive", ("adaptive", "fixed"),
                            "mu continuation max(mu, min(mu_prev, 0.1 ||e||_inf^2)), or "
                            "mu fixed (§7.6)"),
        "warm_smoothing": choice("floor", ("floor", "continuation"),
                                 "a resumed warm start near the solution takes its first "
                                 "step at mu itself, then the continuation (a stall "
                                 "restarts it as the continuation), or begins the "
                                 "continuation as a cold start does (§7.6)"),
        "activation": choice("linear", tuple(ACTIVATIONS),
                             "F of e' = -lambda F(e); power-sigmoid: e^3 outside [-1, 1]"),
        "backtrack": Option(True, boolean, "True or False",
                            "Armijo backtracking on ||Phi|| along each step"),
        "resume": Option(True, boolean, "True or False",
                         "a warm start resumes the gain schedule where the step is full "
                         "(Newton at once, from a point near the solution)"),
    }
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"default": DEFAULT_GAIN,
                                                    "paper": PAPER_GAIN}
    DEFAULT_MAX_ITER: ClassVar[int] = 50  # §7.8; measured worst case 25 (docs/neural.md)

    stage_network: StageNetwork | None = None
    #: Why an OcpQP is solved assembled (an option the network on stages lacks), or None.
    assembled: str | None = None

    def setup(self, qp: QP | OcpQP) -> None:
        self.stage_network = self.assembled = None
        if isinstance(qp, OcpQP):
            self.assembled = unsupported(self.settings)
            if self.assembled is None:  # the network on the stages (§12.7)
                self.stage_network = StageNetwork(qp, self.network_par(), self.max_iter)
                return
            qp = qp.to_qp()  # as every solver of general QPs takes it
        super().setup(qp)

    def update(self, qp: QP | OcpQP) -> bool:
        if self.stage_network is not None:
            return self.stage_network.update(qp)
        return super().update(qp.to_qp() if isinstance(qp, OcpQP) else qp)

    def solve(self, warm: WarmStart | None) -> RawSolution:
        if self.stage_network is not None:
            raw = self.stage_network.solve(warm is not None, self.same_horizon)
            if self.options.verbose:
                print(f"{self.info.name}: {raw.raw_status}")
            return raw
        raw = super().solve(warm)
        if self.assembled is not None:
            raw.info["qp"] = f"assembled, not on its stages: {self.assembled}"
        return raw

    @property
    def enforces_time_limit(self) -> bool:
        return self.stage_network is None  # the stages' network runs in one kernel call

    def network_par(self) -> np.ndarray:
        """The network's parameters, at the ``P_*`` indices the kernels read."""
        s = self.settings
        par = self.base_par()
        par[K.P_H], par[K.P_LAMBDA0], par[K.P_KAPPA] = s["h"], s["lambda0"], s["kappa"]
        par[K.P_EXPONENT], par[K.P_MU] = s["exponent"], s["mu"]
        par[K.P_GAIN], par[K.P_ACT] = GAINS[s["gain"]], ACTIVATIONS[s["activation"]]
        par[K.P_BACKTRACK] = float(s["backtrack"])
        par[K.P_ADAPTIVE] = float(s["smoothing"] == "adaptive")
        par[K.P_RESUME] = float(s["resume"])
        par[K.P_WARM_FLOOR] = float(s["warm_smoothing"] == "floor")
        return par

    def _make_network(self) -> None:
        pk = self.packed
        self.par = self.network_par()
        mg, nu, nl = pk.gidx.size, pk.uidx.size, pk.lidx.size
        self.nv = pk.n + mg + nu + nl + pk.pe
        self.state_blocks = (("d", pk.n), ("y_G", mg), ("y_ub", nu), ("y_lb", nl),
                             ("y_eq", pk.pe))
        twin = None if self.settings["jit"] else NP.VPCDNN(pk.numpy_problem())
        self._bind(K.vpcdnn_run, twin, K.vpcdnn_work(pk.n, mg, mg + nu + nl, pk.pe))

    def _claim(self, code: int, k: int, timed_out: bool) -> tuple[Status, str]:
        if code == K.STALLED:
            return (Status.NUMERICAL_ERROR,
                    f"line search failed at step {k}: no step along J^-1 F(e) decreases ||e||")
        return super()._claim(code, k, timed_out)


class WNetBackend(NeuralBackend):
    """The paper's ``W p = l`` networks (shared by "vpcdnn-paper" and "grnn-paper")."""

    KEEPS_BEST: ClassVar[bool] = False
    KERNEL: ClassVar[str] = "wnet_run"

    def _refresh(self) -> None:
        self._make_network()  # W and its pseudo-inverse follow the data

    def _w_system(self) -> tuple[np.ndarray, np.ndarray]:
        """``W = [[M, E'], [E, 0]]`` and ``l = (-c, r)`` (eq. 32) with ``E = [G_kept; A]``:
        every row an equality, the bounds absent (§6.2)."""
        pk = self.packed
        blocks = pk.blocks()
        E = np.vstack([blocks["G"][pk.gidx], blocks["A"]])
        r = np.concatenate([blocks["h"][pk.gidx], blocks["b"]])
        N = pk.n + E.shape[0]
        W = np.zeros((N, N))
        W[:pk.n, :pk.n] = blocks["P"]
        W[:pk.n, pk.n:] = E.T
        W[pk.n:, :pk.n] = E
        return W, np.concatenate([-blocks["q"], r])

    def _bind_w(self, W: np.ndarray, rhs: np.ndarray, S: np.ndarray) -> None:
        pk = self.packed
        self.nv = W.shape[0]
        self.state_blocks = (("d", pk.n), ("y_G", pk.gidx.size), ("y_eq", pk.pe))
        twin = None if self.settings["jit"] else NP.WNet(pk.numpy_problem(), W, rhs, S)
        wdata = np.concatenate([W.ravel(), rhs, S.ravel()])
        self._bind(K.wnet_run, twin, K.wnet_work(self.nv), wdata)

    def _claim(self, code: int, k: int, timed_out: bool) -> tuple[Status, str]:
        if code == K.STALLED:  # the network believes it has converged; our check decides
            return Status.SOLVED, f"stalled: the network came to rest after {k} steps"
        return super()._claim(code, k, timed_out)


class VPCDNNPaperBackend(WNetBackend):
    """Eq. (35) as printed (§6.3); see the module docstring."""

    info: ClassVar[SolverInfo] = solver_info("vpcdnn-paper")
    OPTIONS: ClassVar[dict[str, Option]] = {
        **_gain_options(PAPER_GAIN["lambda0"], PAPER_GAIN["kappa"], ("paper",), "paper"),
        "h": Option(None, lambda v: v is None or positive(v), "a positive finite number",
                    "Euler step in tau; default 1/lambda0, the largest step that does not "
                    "overshoot (smaller steps reach the same equilibrium, slower)"),
        "clip": Option(np.inf, positive_or_inf, "a positive number or inf",
                       "limits +-clip of the activation P_Omega (eq. 34)"),
    }
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": PAPER_GAIN}
    DEFAULT_MAX_ITER: ClassVar[int] = 50

    def _make_network(self) -> None:
        s = self.settings
        W, rhs = self._w_system()
        par = self.base_par()
        par[K.P_H] = s["h"] if s["h"] is not None else 1.0 / s["lambda0"]
        par[K.P_LAMBDA0], par[K.P_KAPPA] = s["lambda0"], s["kappa"]
        par[K.P_EXPONENT], par[K.P_GAIN] = s["exponent"], GAINS[s["gain"]]
        par[K.P_STALL], par[K.P_CLIP] = STALL_FACTOR * self.options.tol, s["clip"]
        self.par = par
        # W is singular on the MPC QP (§6.2): solve (35) for p' in the
        # least-squares sense, p' = -lambda exp(kappa tau) pinv(W) P_Omega(W p - l).
        self._bind_w(W, rhs, np.linalg.pinv(W))
