"""The pieces of a control step, each written once (docs/formulation.md §5).

The Python step (:mod:`.python_step`) calls these functions one by one, with numpy
arrays; the compiled kernel (:mod:`.compiled`) calls the same functions on views of the
same buffers, in one call. They are numba functions (plain Python without numba, see
:mod:`nmpc_vpc.jit`) over flat arrays: the memory and its block ``bounds``
(:mod:`.layout`), the build function's buffers, and outputs given by the caller.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import njit, refresh_stale_caches
from . import layout
from .layout import (
    FLAG_AGE,
    FLAG_DUALS,
    FLAG_PLAN,
    FLAG_WARM,
    MEM_FLAGS,
    MEM_LAST_D,
    MEM_LAST_Z,
    MEM_LAST_ZB,
    MEM_PLAN_U,
    MEM_PLAN_X,
    MEM_U_PREV,
    MEM_W_PREV,
    PLAN_SHIFT,
)


@njit(cache=True, nogil=True)
def copy_into(dst, start, src):  # pragma: no cover - compiled
    """``dst[start:start + len(src)] = src`` as a loop: on the few entries of a step's
    blocks, a compiled slice assignment costs more than the copy itself."""
    for i in range(src.shape[0]):
        dst[start + i] = src[i]


@njit(cache=True, nogil=True)
def linearization_plan(mem, bounds, N, out_x, out_u):  # pragma: no cover - compiled
    """The plan the next QP is linearized along (``"rti"``, §3.3), into ``out_x``
    (``(N + 1) nx``) and ``out_u`` (``N nu``): the memory's plan shifted by one stage,
    the last stage repeated, if it is the last successful plan; as it is otherwise
    (the reference's plan before a first step)."""
    # Spelled out as loops: slices of tiny arrays cost more than the copy here.
    s = 1 if mem[bounds[MEM_FLAGS] + FLAG_PLAN] == PLAN_SHIFT else 0
    ox, ou = bounds[MEM_PLAN_X], bounds[MEM_PLAN_U]
    nx, nu = out_x.shape[0] // (N + 1), out_u.shape[0] // N
    for k in range(N + 1):
        src = ox + min(k + s, N) * nx
        for i in range(nx):
            out_x[k * nx + i] = mem[src + i]
    for k in range(N):
        src = ou + min(k + s, N - 1) * nu
        for i in range(nu):
            out_u[k * nu + i] = mem[src + i]


@njit(cache=True, nogil=True)
def shifted_warm_start(mem, bounds, n_held, nu, inputs, x, z, z_box):  # pragma: no cover
    """The warm start of the next QP (§5.2): the last decision with its ``n_held``
    input blocks moved up one stage (the slacks kept) into ``x``, and its multipliers
    into ``z``, ``z_box`` (zeros when it had none). The last block is zero when the
    decision is the input increments (hold the input), repeated when it is the inputs
    themselves (``inputs``, §3.1). Returns whether it had multipliers."""
    od = bounds[MEM_LAST_D]
    k = n_held * nu
    for i in range(x.shape[0]):
        if i < k - nu:
            x[i] = mem[od + i + nu]
        elif i < k:
            x[i] = mem[od + i] if inputs else 0.0
        else:
            x[i] = mem[od + i]
    duals = mem[bounds[MEM_FLAGS] + FLAG_DUALS] == 1.0
    oz, ozb = bounds[MEM_LAST_Z], bounds[MEM_LAST_ZB]
    for i in range(z.shape[0]):
        z[i] = mem[oz + i] if duals else 0.0
    for i in range(z_box.shape[0]):
        z_box[i] = mem[ozb + i] if duals else 0.0
    return duals


# Reassociation lets the row sums vectorize (1.5 us of a 17 us cart-pole step at N = 20);
# no assumption about NaN or inf is made.
@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def predict(free, jac, d, out):  # pragma: no cover - compiled
    """``out = free + jac @ d``: a predicted trajectory (flat) from the decision ``d``,
    the condensed prediction of §3.1 (also the SQP relinearization of §3.3)."""
    nd = d.shape[0]
    for i in range(out.shape[0]):
        s = free[i]
        for j in range(nd):
            s += jac[i, j] * d[j]
        out[i] = s


@njit(cache=True, nogil=True)
def error_input(u, heading, ref0, out):  # pragma: no cover - compiled
    """The paper's error input ``u_e = (v_r cos(theta_e) - v, omega_r - omega)`` of the
    input ``u = (v, omega)`` at the heading ``heading`` against the reference row
    ``ref0 = (x_r, y_r, theta_r, v_r, omega_r)`` (§2.2, eq. 5), into ``out``.

    The map is its own inverse: the same call turns ``u_e`` back into ``u``.
    """
    theta_e = ref0[2] - heading  # eq. (3); only its cosine enters, so no wrap
    a, b = u[0], u[1]
    out[0] = ref0[3] * math.cos(theta_e) - a
    out[1] = ref0[4] - b


@njit(cache=True, nogil=True)
def commit(mem, bounds, z_plan, u_plan, d, z, z_box, has_duals, w):  # pragma: no cover
    """Write a solved step into the memory (§5.3): its plan, its decision and
    multipliers (the next warm start), the input applied (``u_plan``'s first stage) and
    its formulation input ``w``."""
    copy_into(mem, bounds[MEM_PLAN_X], z_plan)
    copy_into(mem, bounds[MEM_PLAN_U], u_plan)
    copy_into(mem, bounds[MEM_LAST_D], d)
    if has_duals:
        copy_into(mem, bounds[MEM_LAST_Z], z)
        copy_into(mem, bounds[MEM_LAST_ZB], z_box)
    copy_into(mem, bounds[MEM_U_PREV], u_plan[:w.shape[0]])
    copy_into(mem, bounds[MEM_W_PREV], w)
    flags = bounds[MEM_FLAGS]
    mem[flags + FLAG_PLAN] = PLAN_SHIFT
    mem[flags + FLAG_AGE] = 0.0
    mem[flags + FLAG_WARM] = 1.0
    mem[flags + FLAG_DUALS] = 1.0 if has_duals else 0.0


def formulation_input(u: np.ndarray, x: np.ndarray, ref0: np.ndarray, heading: int | None
                      ) -> np.ndarray:
    """The formulation's input ``w`` for a physical input ``u`` at the state ``x``: the
    error input of :func:`error_input` (``heading``: the index of the heading in ``x``,
    the ``"paper"`` formulation), or ``u`` itself (``heading`` None). Also the inverse."""
    if heading is None:
        return np.array(u, dtype=float)
    out = np.empty(2)
    error_input(np.asarray(u, dtype=float), float(x[heading]), ref0, out)
    return out


# The kernels compile the layout's constants into their code.
refresh_stale_caches(globals(), [__file__, layout.__file__], "step_core")
