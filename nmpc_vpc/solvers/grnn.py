"""Gradient recurrent networks: "grnn" (correct baseline) and "grnn-paper" (on ``W p = l``).

"grnn" (§8.1) is the projected primal-dual gradient network, the paper's
time-invariant baseline (its ref. [31]) done correctly: state ``z = (d, y_G, w)``,
``F(z) = Ht z + qt`` with ``Ht = [[P, G', A'], [-G, 0, 0], [-A, 0, 0]]``,
``qt = (q, h, b)``, ``Omega = [lb, ub] x R+ x R^p``; its equilibria are exactly the
KKT points. No factorization, a constant gain, many cheap steps.

Discretization (docs/formulation.md §8.1). The plain network is ``z' = gamma (P_Omega(z
- F(z)) - z)`` with explicit Euler at ``h gamma = 1/||Ht||_2``. That Euler map is ``I -
Ht/||Ht||`` near the optimum, whose eigenvalues leave the unit disc whenever an active
row couples strongly to a weakly curved direction of ``P`` (``Ht`` has eigenvalues ``~
eps/2 +- i g``): measured, it converges on the paper QP (33 median steps) but diverges
or stalls on 23 of 30 random QPs of ``tests/test_solvers.py``. We keep the network and
its constant gain and use the extragradient (predictor-corrector) form of the same
projection dynamics, ``z' = gamma (P_Omega(z - beta F(zbar)) - z)``, ``zbar = P_Omega(z
- beta F(z))``, ``beta = 0.9/||Ht||_2``, Euler with ``h gamma = 1``: Korpelevich's
method, which converges for every monotone affine ``F`` (ours: ``Ht + Ht'`` is PSD) when
``beta < 1/||Ht||_2``. Stop when the projection residual ``||z - P_Omega(z -
F(z))||_inf`` and our residuals (§4.3) are both within ``tol``. The bound multipliers
are implied by the projection, ``z_box = w - P_box(w)`` with ``w = d - F_d(z)``.

"grnn-paper" (§8.2) is the gradient network on the paper's ``W p = l``,
``p' = -gamma W' P_Omega(W p - l)`` with ``h gamma = 1/||W||_2^2`` (gradient descent on
``1/2 ||W p - l||^2``), for reproducing the paper's comparison (Figs. 16-18). Like
eq. (35) it reads every inequality as an equality and ignores the bounds.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from . import _neural_kernels as K
from . import _neural_numpy as NP
from ._neural import JIT_OPTION, RECORD_OPTION, STALL_FACTOR, NeuralBackend, Option, positive
from .base import SolverInfo
from .registry import solver_info
from .vpcdnn import WNetBackend

#: Default step cap of "grnn". Measured (docs/neural.md) on 83 seeded random QPs (n <= 30,
#: m <= 60, cond <= 1e3): median ~500 steps, worst 1.5e5 at tol 1e-7; the paper QP needs
#: ~40. The cap leaves a factor 3 over that worst case.
GRNN_MAX_ITER = 500_000
#: Default step cap of "grnn-paper": gradient descent on ||W p - l||^2 comes to rest on
#: the paper QP after ~1.8e3 steps; no number of steps solves a QP with an inactive row.
GRNN_PAPER_MAX_ITER = 20_000

#: ``beta = BETA_FRACTION / ||Ht||_2``. The extragradient method needs ``beta < 1/L``: at
#: ``beta = 1/L`` its map has eigenvalue 1 on the top of the spectrum (it does not move at
#: all on ``min x^2/2 + q x``). Measured on 40 random QPs (n <= 12, cond <= 1e3, tol 1e-7),
#: median / max steps 930 / 2.1e5 at 0.5, 660 / 1.5e5 at 0.7, 495 / 1.1e5 at 0.9.
BETA_FRACTION = 0.9

_H_OPTION = Option(1e-3, positive, "a positive finite number",
                   "network time per Euler step (tau_k = k h); the product h gamma is "
                   "fixed by the network, so h only scales the time axis of the trace")


class GRNNBackend(NeuralBackend):
    """Projected primal-dual gradient network (§8.1); see the module docstring."""

    KERNEL: ClassVar[str] = "grnn_run"
    info: ClassVar[SolverInfo] = solver_info("grnn")
    OPTIONS: ClassVar[dict[str, Option]] = {"h": _H_OPTION, "record": RECORD_OPTION,
                                            "jit": JIT_OPTION}
    DEFAULT_MAX_ITER: ClassVar[int] = GRNN_MAX_ITER

    def _refresh(self) -> None:
        self._make_network()  # the gain follows ||Ht||_2

    def _make_network(self) -> None:
        pk = self.packed
        blocks = pk.blocks()
        n, mg, pe = pk.n, pk.gidx.size, pk.pe
        Gk = blocks["G"][pk.gidx]
        nv = n + mg + pe
        Ht = np.zeros((nv, nv))  # only for its norm; the kernels apply it blockwise
        Ht[:n, :n] = blocks["P"]
        Ht[:n, n:n + mg] = Gk.T
        Ht[:n, n + mg:] = blocks["A"].T
        Ht[n:n + mg, :n] = -Gk
        Ht[n + mg:, :n] = -blocks["A"]
        norm = float(np.linalg.norm(Ht, 2)) if nv else 0.0
        par = self.base_par()
        par[K.P_H] = self.settings["h"]
        par[K.P_BETA] = BETA_FRACTION / norm if norm > 0.0 else 1.0
        self.par = par
        self.nv = nv
        self.state_blocks = (("d", n), ("y_G", mg), ("y_eq", pe))
        twin = None if self.settings["jit"] else NP.GRNN(pk.numpy_problem())
        self._bind(K.grnn_run, twin, K.grnn_work(n, nv))


class GRNNPaperBackend(WNetBackend):
    """Gradient network on the paper's ``W p = l`` (§8.2); see the module docstring."""

    info: ClassVar[SolverInfo] = solver_info("grnn-paper")
    OPTIONS: ClassVar[dict[str, Option]] = {
        "h": _H_OPTION,
        "clip": Option(np.inf, lambda v: positive(v) or v == np.inf, "a positive number or inf",
                       "limits +-clip of the activation P_Omega"),
        "record": RECORD_OPTION,
        "jit": JIT_OPTION,
    }
    DEFAULT_MAX_ITER: ClassVar[int] = GRNN_PAPER_MAX_ITER

    def _make_network(self) -> None:
        W, rhs = self._w_system()
        norm = float(np.linalg.norm(W, 2)) if W.size else 0.0
        h = self.settings["h"]
        par = self.base_par()
        par[K.P_H] = h
        par[K.P_GAIN] = K.GAIN_CONSTANT
        par[K.P_LAMBDA0] = 1.0 / (h * norm * norm) if norm > 0.0 else 1.0 / h  # h gamma
        par[K.P_STALL], par[K.P_CLIP] = STALL_FACTOR * self.options.tol, self.settings["clip"]
        self.par = par
        self._bind_w(W, rhs, np.ascontiguousarray(W.T))
