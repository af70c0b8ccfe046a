"""The workspace of the ``"riccati"`` kernels (docs/formulation.md §12.2).

Apart from the kernels' template (:mod:`.riccati_kernels`) because every compiled copy
of it must share one :class:`Workspace` class: numba's dispatcher types a namedtuple by
its class, and a class per copy sends every call after the first copy's through its
slow path (about 1.5 ms per call measured, against 20 us).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from ..jit import njit


@njit(cache=True, nogil=True)
def slot_offsets(N: int, nx: int, nu: int, ng: int) -> tuple[int, int, int, int, int]:
    """Offsets of the state, input, general-row and slack-bound slots, and their count."""
    ox = 0
    ou = ox + (N + 1) * nx * 2
    og = ou + N * nu * 2
    os_ = og + (N + 1) * ng * 2
    return ox, ou, og, os_, os_ + (N + 1) * ng * 2


#: The arrays the solvers work in (:func:`workspace`), by name.
Workspace = namedtuple("Workspace", (
    "x u y sv dx du ynew dsv t lam dt dl rp ec act bnd sig w d zero Qt Rt St gx gu P p L Ls "
    "ls e fx fu hs gs gv gv_step z0 PA L0 PB Rk h v alm slots"))


def workspace(N: int, nx: int, nu: int, ng: int) -> Workspace:
    """The arrays the solvers work in, for QPs of these sizes."""
    M = slot_offsets(N, nx, nu, ng)[4]
    z = np.zeros
    return Workspace(
        # iterate: states, inputs, dynamics multipliers, slack variables (N+1, ng, 2)
        z((N + 1, nx)), z((N, nu)), z((N, nx)), z((N + 1, ng, 2)),
        # step of each
        z((N + 1, nx)), z((N, nu)), z((N, nx)), z((N + 1, ng, 2)),
        # slots: t, lam, dt, dlam, r_p, corrector term, active (1/0), bound; the Newton
        # system's weight (sigma) and right-hand side term (w); a'dv; zeros
        z(M), z(M), z(M), z(M), z(M), z(M), z(M), z(M), z(M), z(M), z(M), z(M),
        # the Newton LQ: Q~, R~, S~, gradients g_x, g_u
        z((N + 1, nx, nx)), z((N, nu, nu)), z((N, nu, nx)), z((N + 1, nx)), z((N, nu)),
        # Riccati: P, p, chol(R_k), L^-1 S_k, L^-1 r_k, dynamics defect e
        z((N + 1, nx, nx)), z((N + 1, nx)), z((N, nu, nu)), z((N, nu, nx)), z((N, nu)),
        z((N, nx)),
        # per stage: f's gradient in x and u; soft slacks' eliminated Hessian and rhs
        z((N + 1, nx)), z((N, nu)), z((N + 1, ng, 2)), z((N + 1, ng, 2)),
        # general row values and steps; the stage-0 bound multiplier if x0 is fixed
        z((N + 1, ng)), z((N + 1, ng)), z(nx),
        # scratch: P A, chol(P_0), P B, R_k, two vectors
        z((nx, nx)), z((nx, nx)), z((nx, nu)), z((nu, nu)), z(nx), z(nu),
        # the ALM's back-off: solves left to skip, hand-overs in a row, two flags, the
        # last IPM answer's active slots (riccati_kernels.solve's docstring)
        z(4 + M),
        # the slots that exist: their count, then their indices (riccati_kernels.
        # start_point), so that both methods' passes over slots skip the others
        np.zeros(M + 1, dtype=np.int64),
    )


#: The arrays of the stage-structured network (:mod:`.riccati_network`), by name: the
#: accepted point of each step (states, inputs, slacks, dynamics and slot multipliers),
#: the warm start's multipliers (for a restart), the best point so far, and per slot the
#: multiplier step and the Fischer-Burmeister terms ``phi``, ``1 / D_a``, ``D_b``, and a
#: stage's Hessian with its Cholesky factor (the convexity check).
NetworkWorkspace = namedtuple("NetworkWorkspace", (
    "x u sv y lam y_start lam_start x_best u_best sv_best y_best lam_best dlam phi ida db "
    "hk lk"))


def network_workspace(N: int, nx: int, nu: int, ng: int) -> NetworkWorkspace:
    """The network's arrays beside :func:`workspace`'s, for QPs of these sizes."""
    M = slot_offsets(N, nx, nu, ng)[4]
    z = np.zeros
    point = ((N + 1, nx), (N, nu), (N + 1, ng, 2), (N, nx), (M,))
    return NetworkWorkspace(*(z(s) for s in point), z((N, nx)), z(M),
                            *(z(s) for s in point), z(M), z(M), z(M), z(M),
                            z((nx + nu, nx + nu)), z((nx + nu, nx + nu)))
