"""Compiled inner loops of the neural-dynamic QP solvers (numba, cached on disk).

One kernel per network family, each running the network's explicit Euler steps from
step ``k0`` to at most ``k1`` on a packed problem, so that a Python driver can run
them in chunks (time limits, traces) or in a single call (the fast path):

- :func:`~.vpcdnn.vpcdnn_run`: the corrected VPCDNN (§7), zeroing dynamics on the
  smoothed Fischer-Burmeister KKT map, one reduced ``(n + p)``-square solve per step;
- :func:`~.gradient.grnn_run`: the projected primal-dual gradient network (§8.1),
  extragradient form, no factorization;
- :func:`~.gradient.wnet_run`: the paper's networks on ``W p = l`` (§6.3): ``dp = -g(tau)
  S P_Omega(W p - l)`` with ``S = pinv(W)`` ("vpcdnn-paper") or ``S = W'`` ("grnn-paper").

Every kernel has a numpy twin in :mod:`nmpc_vpc.solvers._neural_numpy` with the same
semantics. Stopping decisions use the compiled KKT check
:func:`nmpc_vpc.kkt.dense_kkt`, the arithmetic :meth:`nmpc_vpc.QP.check` performs
on the result, so the residuals a kernel stops on are the residuals the
:class:`~nmpc_vpc.solvers.Solver` reports. Cheaper in-loop estimates screen; vpcdnn's
decides alone only where it is far below every scale of the check (``SURE_MARGIN``,
docs/formulation.md §7.8).

The packed arguments, the return codes and what the kernels share are in :mod:`.core`.
This module gathers what the back-ends, the compiled step and the tests use, and warms
the kernels up (:func:`compile_kernels`).
"""

from __future__ import annotations

import time
from collections.abc import Iterable

import numpy as np

from ...jit import HAVE_NUMBA
from .core import (
    ACT_LINEAR,
    ACT_POWER_SIGMOID,
    ARMIJO,
    BLOWUP,
    CONVERGED,
    DIVERGED,
    FLOOR_NEAR,
    GAIN_CONSTANT,
    GAIN_EXP,
    GAIN_POWER,
    I_HEAD,
    MAX_HALVINGS,
    MISFIT,
    N_PAR,
    N_SCALARS,
    P_ACT,
    P_ADAPTIVE,
    P_BACKTRACK,
    P_BEST,
    P_BETA,
    P_CLIP,
    P_EXPONENT,
    P_GAIN,
    P_H,
    P_KAPPA,
    P_LAMBDA0,
    P_MU,
    P_RESUME,
    P_STALL,
    P_TOL,
    P_WARM_FLOOR,
    PS_POWER,
    PS_XI,
    R_DUAL,
    R_ERR,
    R_GAP,
    R_PRI,
    R_SIGN,
    R_STATE,
    R_TAU,
    RUNNING,
    S_BEST,
    S_BEST_DUAL,
    S_BEST_ERR,
    S_BEST_GAP,
    S_BEST_K,
    S_BEST_PRI,
    S_BEST_SIGN,
    S_BEST_TAU,
    S_MU,
    S_RESMOOTHED,
    S_TAU,
    STALLED,
    SURE_MARGIN,
    THETA,
    buffer_size,
    full_step_tau,
    out_size,
    refill,
)
from .core import fb_terms as fischer_burmeister
from .gradient import grnn_run, grnn_work, wnet_run, wnet_work
from .vpcdnn import vpcdnn_run, vpcdnn_work

__all__ = [
    "ACT_LINEAR",
    "ACT_POWER_SIGMOID",
    "ARMIJO",
    "BLOWUP",
    "COMPILE_SECONDS",
    "CONVERGED",
    "DIVERGED",
    "FLOOR_NEAR",
    "GAIN_CONSTANT",
    "GAIN_EXP",
    "GAIN_POWER",
    "HAVE_NUMBA",
    "I_HEAD",
    "MAX_HALVINGS",
    "MISFIT",
    "N_PAR",
    "N_SCALARS",
    "PS_POWER",
    "PS_XI",
    "P_ACT",
    "P_ADAPTIVE",
    "P_BACKTRACK",
    "P_BEST",
    "P_BETA",
    "P_CLIP",
    "P_EXPONENT",
    "P_GAIN",
    "P_H",
    "P_KAPPA",
    "P_LAMBDA0",
    "P_MU",
    "P_RESUME",
    "P_STALL",
    "P_TOL",
    "P_WARM_FLOOR",
    "RUNNING",
    "R_DUAL",
    "R_ERR",
    "R_GAP",
    "R_PRI",
    "R_SIGN",
    "R_STATE",
    "R_TAU",
    "STALLED",
    "SURE_MARGIN",
    "S_BEST",
    "S_BEST_DUAL",
    "S_BEST_ERR",
    "S_BEST_GAP",
    "S_BEST_K",
    "S_BEST_PRI",
    "S_BEST_SIGN",
    "S_BEST_TAU",
    "S_MU",
    "S_RESMOOTHED",
    "S_TAU",
    "THETA",
    "buffer_size",
    "compile_kernels",
    "fischer_burmeister",
    "full_step_tau",
    "grnn_run",
    "grnn_work",
    "out_size",
    "refill",
    "vpcdnn_run",
    "vpcdnn_work",
    "wnet_run",
    "wnet_work",
]

#: The kernels' names, as :func:`compile_kernels` takes them.
KERNELS = ("vpcdnn_run", "grnn_run", "wnet_run")
#: Seconds spent compiling (or loading from numba's on-disk cache) each kernel in this
#: process, filled by :func:`compile_kernels`.
COMPILE_SECONDS: dict[str, float] = {}


def compile_kernels(names: Iterable[str] | None = None) -> dict[str, float]:
    """Compile the kernels ``names`` (default: every kernel), or load them from the cache,
    once per process, on a tiny problem.

    Called by the first ``setup`` of a neural back-end, for its own kernel, so that JIT
    cost never lands in a measured solve.

    Parameters
    ----------
    names : iterable of str, optional
        Kernel names: ``"vpcdnn_run"``, ``"grnn_run"``, ``"wnet_run"``.

    Returns
    -------
    dict
        :data:`COMPILE_SECONDS`: the seconds per kernel compiled so far in this process
        (a kernel is compiled once; later calls keep the first call's figure).

    Raises
    ------
    ValueError
        An unknown name (the message lists the kernels).
    """
    wanted = list(KERNELS) if names is None else list(names)
    unknown = sorted(set(wanted) - set(KERNELS))
    if unknown:
        raise ValueError(f"no kernel named {unknown}; the kernels: {', '.join(KERNELS)}")
    if not HAVE_NUMBA or all(name in COMPILE_SECONDS for name in wanted):
        return COMPILE_SECONDS  # (the common case, at every setup: nothing to build)
    n, m, pe, mg = 2, 1, 1, 1
    G = np.ones((m, n))
    par = np.zeros(N_PAR)
    par[P_TOL], par[P_H], par[P_LAMBDA0], par[P_MU], par[P_BETA] = 1e-6, 1e-3, 500.0, 1e-12, 0.5
    par[P_BACKTRACK] = par[P_ADAPTIVE] = par[P_BEST] = 1.0
    par[P_STALL], par[P_CLIP] = 1e-9, np.inf
    data = np.concatenate([par, np.eye(n).ravel(), np.zeros(n), G.ravel(), [1.0], np.ones(n),
                           [0.5], -np.ones(n), np.ones(n), G.T.ravel(), [1.0]])
    ints = np.array([n, m, pe, mg, n, n, 0, 0, 1, 0, 1], dtype=np.int64)
    N = n + mg + pe
    wdata = np.concatenate([data, np.eye(N).ravel(), np.zeros(N), np.eye(N).ravel()])
    ctl = np.array([0, 2, 1], dtype=np.int64)
    nv = n + mg + 2 * n + pe
    kernels = {"vpcdnn_run": (vpcdnn_run, data, nv, vpcdnn_work(n, mg, mg + 2 * n, pe)),
               "grnn_run": (grnn_run, data, N, grnn_work(n, N)),
               "wnet_run": (wnet_run, wdata, N, wnet_work(N))}
    for name in wanted:
        if name in COMPILE_SECONDS:
            continue
        kernel, d, nv, work = kernels[name]
        buf = np.zeros(buffer_size(n, m, pe, nv, work))
        rec = np.zeros((3, R_STATE + nv))
        t0 = time.perf_counter()
        kernel(d, ints, buf, buf[:0], rec, ctl)
        COMPILE_SECONDS[name] = time.perf_counter() - t0
    return COMPILE_SECONDS
