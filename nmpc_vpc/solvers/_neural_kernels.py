"""Compiled inner loops of the neural-dynamic QP solvers (numba, cached on disk).

One kernel per network family, each running the network's explicit Euler steps from
step ``k0`` to at most ``k1`` on a packed problem, so that a Python driver can run
them in chunks (time limits, traces) or in a single call (the fast path):

- :func:`vpcdnn_run`: the corrected VPCDNN (§7), zeroing dynamics on the smoothed
  Fischer-Burmeister KKT map, one reduced ``(n + p)``-square solve per step;
- :func:`grnn_run`: the projected primal-dual gradient network (§8.1), extragradient
  form, no factorization;
- :func:`wnet_run`: the paper's networks on ``W p = l`` (§6.3): ``dp = -g(tau) S
  P_Omega(W p - l)`` with ``S = pinv(W)`` ("vpcdnn-paper") or ``S = W'`` ("grnn-paper").

Every kernel has a numpy twin in :mod:`nmpc_vpc.solvers._neural_numpy` with the same
semantics. Stopping decisions use the compiled KKT check
:func:`nmpc_vpc.kkt.dense_kkt`, the arithmetic :meth:`nmpc_vpc.QP.check` performs
on the result, so the residuals a kernel stops on are the residuals the
:class:`~nmpc_vpc.solvers.Solver` reports (cheaper in-loop estimates only screen).

Packed arguments (built by :mod:`nmpc_vpc.solvers._neural`):

``data``
    ``[par | P | q | G | h | A | b | lb | ub | GT | hk | extra]`` flattened (C order),
    absent blocks empty, bounds full length with ``+-inf``. ``par`` holds the network's
    parameters at the ``P_*`` indices below; the next eight blocks are the arguments of
    ``dense_kkt``; ``GT = G[gidx]'`` (``n x mg``) and ``hk = h[gidx]`` are the kept rows,
    transposed so that the loops over rows are contiguous (and vectorize); ``extra`` is
    ``[W | l | S]`` for :func:`wnet_run`. One array, because every argument costs
    dispatch time (~0.15 us each) on a solve that takes a few microseconds.
``ints``
    ``[n, m, p, mg, nu, nl, gidx (mg), uidx (nu), lidx (nl)]``: sizes, then the rows of
    ``G`` with finite ``h`` and the variables with a finite upper / lower bound, i.e.
    the rows of ``Gt = [G; I; -I]`` kept by §7.1.
``buf``
    ``[x (n) | y (p) | z (m) | z_box (n) | p (nv) | best p (nv) | scalars]``: the
    returned point in qpsolvers' signs, then the network state carried from one chunk
    to the next. One buffer, so that a solve allocates once (uninitialized: the kernels
    write everything they read).
``warm``
    The warm start ``[x | y | z | z_box]`` in the layout of the head of ``buf`` (for
    example the ``buf`` of the previous solve), read when ``k0 == 0``; non-finite
    entries are read as zeros. Empty: start at zero.
``rec``
    ``(rows, R_STATE + nv)`` trace rows ``[tau, ||e||, primal, dual, gap, dual_sign,
    state]``, or zero rows when not recording. Row ``k - k0`` holds step ``k`` when
    ``k0 == 0``; later chunks start with the already recorded step ``k0`` and write step
    ``k`` at row ``k - k0 - 1``.
``ctl``
    Integers ``[k0, k1, final]``: the first and last step of this call, and nonzero
    ``final`` when no further chunk will run (the corrected networks then return their
    best state rather than the last one).

Each kernel returns ``(k, code)``: the last step evaluated and one of ``RUNNING``
(reached ``k1``), ``CONVERGED`` (our residuals meet ``tol``), ``STALLED`` (the step
vanished, or no step decreases ``||e||``), ``DIVERGED`` (the next state would be
non-finite or beyond ``BLOWUP``; the state is left at the last good point).

All kernels compile with ``error_model="numpy"`` (a division by zero gives inf, which
the finiteness checks catch, instead of a per-division Python exception check that
blocks vectorization) and the numerical helpers with ``fastmath`` restricted to
reassociation and contraction: never ``nnan`` / ``ninf``, so NaN and inf tests stay
valid.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .. import kkt
from ..jit import HAVE_NUMBA, njit, refresh_stale_caches
from ..kkt import dense_kkt

# Return codes.
RUNNING, CONVERGED, STALLED, DIVERGED = 0, 1, 2, 3
# Gain types, lambda(tau) (§7.2): lambda0 exp(kappa tau), lambda0 (tau^q + q), lambda0.
GAIN_EXP, GAIN_POWER, GAIN_CONSTANT = 0, 1, 2
# Activation F of the error dynamics e' = -lambda F(e).
ACT_LINEAR, ACT_POWER_SIGMOID = 0, 1
# Indices into ``par``.
(P_TOL, P_H, P_LAMBDA0, P_KAPPA, P_EXPONENT, P_MU, P_GAIN, P_ACT, P_BACKTRACK, P_ADAPTIVE,
 P_BEST, P_STALL, P_CLIP, P_BETA, P_RESUME) = range(15)
N_PAR = 15
# Indices into the scalar tail of the state.
(S_TAU, S_MU, S_BEST, S_BEST_K, S_BEST_TAU, S_BEST_ERR, S_BEST_PRI, S_BEST_DUAL, S_BEST_GAP,
 S_BEST_SIGN) = range(10)
N_SCALARS = 10
# Columns of ``rec``.
R_TAU, R_ERR, R_PRI, R_DUAL, R_GAP, R_SIGN = range(6)
R_STATE = 6
I_HEAD = 6  # ints[:6] are the sizes

#: Smoothing continuation of vpcdnn: mu_k = max(mu, min(mu_{k-1}, THETA ||e_k||_inf^2)).
THETA = 0.1
#: Armijo constant and number of halvings of the optional backtracking on ||Phi||.
ARMIJO = 1e-4
MAX_HALVINGS = 30
#: A state entry beyond this counts as divergence (keeps x'Px finite in the check).
BLOWUP = 1e100
#: Power-sigmoid activation (Zhang et al.): xi and the odd power p.
PS_XI = 4.0
PS_POWER = 3

_FM = {"reassoc", "contract", "nsz", "arcp"}  # no nnan / ninf: NaN and inf checks stay valid
_OPT = {"cache": True, "nogil": True, "error_model": "numpy"}


def out_size(n: int, m: int, p: int) -> int:
    """Length of the ``[x | y | z | z_box]`` head of ``buf``."""
    return 2 * n + m + p


# --------------------------------------------------------------------------- shared
@njit(**_OPT)
def _views(data, n, m, p, mg):  # pragma: no cover - compiled
    """``par, P, q, G, h, A, b, lb, ub, GT, hk, extra`` as views of the packed ``data``."""
    par = data[:N_PAR]
    o = N_PAR
    P = data[o:o + n * n].reshape((n, n))
    o += n * n
    q = data[o:o + n]
    o += n
    G = data[o:o + m * n].reshape((m, n))
    o += m * n
    h = data[o:o + m]
    o += m
    A = data[o:o + p * n].reshape((p, n))
    o += p * n
    b = data[o:o + p]
    o += p
    lb = data[o:o + n]
    o += n
    ub = data[o:o + n]
    o += n
    GT = data[o:o + n * mg].reshape((n, mg))
    o += n * mg
    hk = data[o:o + mg]
    o += mg
    return par, P, q, G, h, A, b, lb, ub, GT, hk, data[o:]


@njit(**_OPT)
def _kept_at(v, idx):  # pragma: no cover - compiled
    """Whether the finite entries of ``v`` are exactly ``v[idx]`` (``idx`` ascending)."""
    k = 0
    for i in range(v.shape[0]):
        if math.isfinite(v[i]):
            if k == idx.shape[0] or idx[k] != i:
                return False
            k += 1
    return k == idx.shape[0]


@njit(**_OPT)
def refill(data, ints, P, q, G, h, A, b, lb, ub):  # pragma: no cover - compiled
    """Copy a dense QP of the packed structure into ``data``, in place.

    The blocks are those of the ``data`` layout (``lb``, ``ub`` full length with
    ``+-inf``). Returns False, copying nothing, if the QP's finite entries of ``h``,
    ``ub`` and ``lb`` (the rows of ``Gt``, docs/formulation.md §7.1) differ from those
    ``ints`` was packed with: the network's rows would change. The in-place update of
    the back-end and of the compiled step's vpcdnn stage alike.
    """
    n, m, pe, mg, nu, nl = ints[0], ints[1], ints[2], ints[3], ints[4], ints[5]
    gidx = ints[I_HEAD:I_HEAD + mg]
    if not (_kept_at(h, gidx) and _kept_at(ub, ints[I_HEAD + mg:I_HEAD + mg + nu])
            and _kept_at(lb, ints[I_HEAD + mg + nu:I_HEAD + mg + nu + nl])):
        return False
    _, Pd, qd, Gd, hd, Ad, bd, lbd, ubd, GT, hk, _ = _views(data, n, m, pe, mg)
    Pd[:, :] = P
    qd[:] = q
    Gd[:, :] = G
    hd[:] = h
    Ad[:, :] = A
    bd[:] = b
    lbd[:] = lb
    ubd[:] = ub
    for r in range(mg):  # the kept rows, transposed (the loops over rows run contiguous)
        hk[r] = h[gidx[r]]
        GT[:, r] = G[gidx[r], :]
    return True


@njit(**_OPT)
def gain(code, lambda0, kappa, exponent, tau):  # pragma: no cover - compiled
    """The varying gain lambda(tau) of §7.2."""
    if code == GAIN_EXP:
        return lambda0 * math.exp(kappa * tau)
    if code == GAIN_POWER:
        return lambda0 * (tau ** exponent + exponent)
    return lambda0


@njit(**_OPT)
def full_step_tau(code, lambda0, kappa, exponent, h):  # pragma: no cover - compiled
    """The network time from which the capped Euler step is full, ``h lambda(tau) >= 1``.

    A warm start from the previous solution resumes the gain schedule there (vpcdnn's
    ``resume`` option): the network takes Newton steps at once instead of restarting
    from its damped start. 0 when the step is full from the start or never is.
    """
    need = 1.0 / (h * lambda0)  # lambda(tau) / lambda0 at the full step
    if need <= 1.0:
        return 0.0
    if code == GAIN_EXP:
        return math.log(need) / kappa if kappa > 0.0 else 0.0
    if code == GAIN_POWER:
        rest = need - exponent
        return rest ** (1.0 / exponent) if rest > 0.0 else 0.0
    return 0.0


@njit(**_OPT)
def power_sigmoid(e):  # pragma: no cover - compiled
    """Power-sigmoid activation: ``e^3`` for ``|e| >= 1``, a scaled sigmoid inside."""
    if abs(e) >= 1.0:
        return e ** PS_POWER
    c = (1.0 + math.exp(-PS_XI)) / (1.0 - math.exp(-PS_XI))
    t = math.exp(-PS_XI * e)
    return c * (1.0 - t) / (1.0 + t)


@njit(**_OPT)
def _activate(act, e, F):  # pragma: no cover - compiled
    """``F = act(e)``; returns ``(max_i F_i / e_i, e'F)``, the gain ratio the step cap
    divides by (1 for the linear activation) and the slope of ``1/2 ||e||^2``."""
    ratio = 1.0
    slope = 0.0
    if act == ACT_LINEAR:
        for i in range(e.shape[0]):
            F[i] = e[i]
            slope += e[i] * e[i]
        return ratio, slope
    c0 = (1.0 + math.exp(-PS_XI)) / (1.0 - math.exp(-PS_XI)) * PS_XI / 2.0  # F'(0)
    for i in range(e.shape[0]):
        F[i] = power_sigmoid(e[i])
        slope += e[i] * F[i]
        r = F[i] / e[i] if e[i] != 0.0 else c0
        if r > ratio:
            ratio = r
    return ratio, slope


@njit(fastmath=_FM, **_OPT)
def lu_solve(M, rhs, eps):  # pragma: no cover - compiled
    """Solve ``M u = rhs`` in place (``u`` in ``rhs``) by Gaussian elimination with
    partial pivoting; ``M`` is overwritten.

    The reduced system of vpcdnn, ``[[K, A'], [A, 0]]``, is symmetric quasidefinite, but
    ``K = P + Gt' diag(D_b/D_a) Gt`` carries weights up to ``~1/mu`` at active rows, and
    an ``L D L'`` factorization without pivoting lost the last digits of the step near
    convergence on equality-constrained QPs (the line search then stalls; measured on 3
    of 300 random QPs). A pivot below ``eps`` (a singular direction: an unbounded QP) is
    replaced by ``eps``: the step is then huge but finite, and the line search or the
    divergence test takes over. ``eps`` must stay far below the legitimate pivots, which
    reach ``~||a||^2 / max(D_b/D_a) ~ 1e-13`` in the equality block (a floor of ``1e-14
    max|P|`` cost 2 of the 300).
    """
    N = M.shape[0]
    for j in range(N):
        piv = j
        big = abs(M[j, j])
        for i in range(j + 1, N):
            if abs(M[i, j]) > big:
                big = abs(M[i, j])
                piv = i
        if piv != j:
            for k in range(N):
                M[j, k], M[piv, k] = M[piv, k], M[j, k]
            rhs[j], rhs[piv] = rhs[piv], rhs[j]
        d = M[j, j]
        if not abs(d) > eps:  # also catches NaN
            d = eps if not d < 0.0 else -eps
            M[j, j] = d
        for i in range(j + 1, N):
            f = M[i, j] / d
            if f != 0.0:
                for k in range(j + 1, N):
                    M[i, k] -= f * M[j, k]
                rhs[i] -= f * rhs[j]
    for i in range(N - 1, -1, -1):
        s = rhs[i]
        for k in range(i + 1, N):
            s -= M[i, k] * rhs[k]
        rhs[i] = s / M[i, i]


@njit(**_OPT)
def _finite_and_bounded(v):  # pragma: no cover - compiled
    for i in range(v.shape[0]):
        if not abs(v[i]) <= BLOWUP:  # also catches NaN
            return False
    return True


@njit(**_OPT)
def _norms(v):  # pragma: no cover - compiled
    """``(||v||_2, ||v||_inf)``."""
    s = 0.0
    mx = 0.0
    for i in range(v.shape[0]):
        s += v[i] * v[i]
        mx = max(mx, abs(v[i]))
    return math.sqrt(s), mx


@njit(**_OPT)
def _copy(dst, src):  # pragma: no cover - compiled
    for i in range(dst.shape[0]):
        dst[i] = src[i]


@njit(**_OPT)
def _record(rec, row, tau, err, pri, du, gap, sg, p):  # pragma: no cover - compiled
    rec[row, R_TAU] = tau
    rec[row, R_ERR] = err
    rec[row, R_PRI] = pri
    rec[row, R_DUAL] = du
    rec[row, R_GAP] = gap
    rec[row, R_SIGN] = sg
    for i in range(p.shape[0]):
        rec[row, R_STATE + i] = p[i]


@njit(**_OPT)
def _keep_best(sc, pbest, p, k, tau, err, pri, du, gap, sg):  # pragma: no cover - compiled
    val = max(pri, du, gap, sg)
    if val < sc[S_BEST]:  # NaN never wins
        sc[S_BEST] = val
        sc[S_BEST_K] = k
        sc[S_BEST_TAU] = tau
        sc[S_BEST_ERR] = err
        sc[S_BEST_PRI] = pri
        sc[S_BEST_DUAL] = du
        sc[S_BEST_GAP] = gap
        sc[S_BEST_SIGN] = sg
        _copy(pbest, p)


@njit(**_OPT)
def _settle(rec, row, sc, pbest, p, k, tau, err, pri, du, gap, sg, gate, tol):
    # pragma: no cover - compiled
    """Record, keep the best and decide whether to stop, at an evaluated state ``p``.

    ``pri, du, gap, sg`` are our residuals (§4.3) at ``p`` (step ``k``): those of
    ``dense_kkt`` where the network's screen passed or the run records, the screen's
    otherwise. Writes trace row ``row`` when recording and keeps the state with the
    smallest largest residual (§7.8). Returns ``CONVERGED`` when ``gate`` (the network's
    own criterion besides ours: grnn's projection residual, §8.1) holds and the residuals
    meet ``tol``, ``DIVERGED`` when the error norm ``err`` is not finite, else ``RUNNING``.
    """
    if rec.shape[0] > 0:
        _record(rec, row, tau, err, pri, du, gap, sg, p)
    _keep_best(sc, pbest, p, k, tau, err, pri, du, gap, sg)
    if gate and max(pri, du, gap, sg) <= tol:
        return CONVERGED
    if not math.isfinite(err):
        return DIVERGED
    return RUNNING


@njit(**_OPT)
def _init_scalars(sc, pbest, p):  # pragma: no cover - compiled
    """Start-of-solve scalars (``tau = 0``, no best yet) and ``best = p``: ``buf`` is
    allocated uninitialized, so everything a kernel reads later is written here."""
    for i in range(sc.shape[0]):
        sc[i] = 0.0
    sc[S_BEST] = np.inf
    _copy(pbest, p)


@njit(**_OPT)
def _warm_block(dst, src):  # pragma: no cover - compiled
    """Copy a warm-start block, non-finite entries as zeros."""
    for i in range(dst.shape[0]):
        v = src[i]
        dst[i] = v if math.isfinite(v) else 0.0


@njit(**_OPT)
def _warm_rows(dst, src, gidx, positive):  # pragma: no cover - compiled
    """``dst = src[gidx]`` (``max(., 0)`` if ``positive``), non-finite as zeros."""
    for r in range(gidx.shape[0]):
        v = src[gidx[r]]
        if not math.isfinite(v) or (positive and v < 0.0):
            v = 0.0
        dst[r] = v


@njit(**_OPT)
def _warm_views(warm, n, m, pe):  # pragma: no cover - compiled
    """``(x, y, z, z_box)`` of a warm start in the layout of the head of ``buf``."""
    return warm[:n], warm[n:n + pe], warm[n + pe:n + pe + m], warm[n + pe + m:2 * n + pe + m]


@njit(**_OPT)
def _state(buf, n, m, pe, nv):  # pragma: no cover - compiled
    """``(out, p, best p, scalars)`` as views of ``buf``."""
    no = 2 * n + m + pe
    return (buf[:no], buf[no:no + nv], buf[no + nv:no + 2 * nv],
            buf[no + 2 * nv:no + 2 * nv + N_SCALARS])


# --------------------------------------------------------------------------- vpcdnn
@njit(fastmath=_FM, **_OPT)
def _fb_rows(a, b, mu, phi, ida, db):  # pragma: no cover - compiled
    """``phi_mu(a_i, b_i)``, ``1 / D_a`` and ``D_b`` (§7.4) for every row, each
    without cancellation; see :func:`fischer_burmeister`. Branch-free, so it vectorizes.
    """
    for r in range(a.shape[0]):
        ar = a[r]
        br = b[r]
        rho = math.sqrt(ar * ar + br * br + 2.0 * mu)
        sp = ar + br
        pos = sp > 0.0
        phi[r] = (2.0 * (ar * br - mu) if pos else sp - rho) / (sp + rho if pos else 1.0)
        apos = ar > 0.0
        ida[r] = (rho * (rho + ar) if apos else rho) / (br * br + 2.0 * mu if apos else rho - ar)
        bpos = br > 0.0
        db[r] = (ar * ar + 2.0 * mu if bpos else rho - br) / (rho * (rho + br) if bpos else rho)


@njit(**_OPT)
def fischer_burmeister(a, b, mu):  # pragma: no cover - compiled
    """``(phi_mu(a, b), 1 / D_a, D_b)`` of §7.4, each without cancellation.

    ``rho = sqrt(a^2 + b^2 + 2 mu)``; ``phi = a + b - rho`` is evaluated as
    ``2 (ab - mu) / (a + b + rho)`` when ``a + b > 0``; ``D_a = 1 - a/rho`` as
    ``(b^2 + 2 mu) / (rho (rho + a))`` when ``a > 0`` (``D_b`` likewise), so that
    ``D_a`` keeps its relative accuracy at an active row (``a >> b``), where the weight
    ``D_b / D_a`` of the reduced system is large. ``D_a`` is returned inverted: the
    step only ever divides by it.
    """
    x = np.array([a])
    phi, ida, db = np.empty(1), np.empty(1), np.empty(1)
    _fb_rows(x, np.array([b]), mu, phi, ida, db)
    return phi[0], ida[0], db[0]


@njit(fastmath=_FM, **_OPT)
def _vp_eval(P, q, GT, hk, A, b, lb, ub, uidx, lidx, p, mu, e, s, iDa, Db, Pd):
    # pragma: no cover - compiled
    """Error ``e = Phi_mu(p)`` (§7.1), slacks ``s = ht - Gt d``, ``1/D_a``, ``D_b``
    and ``P d``.

    ``p = [d | y_G | y_ub | y_lb | w]``, ``e`` in the same layout: the Lagrangian
    gradient ``P d + q + Gt' y + A' w``, then ``phi_mu(y_i, s_i)`` per row of ``Gt``,
    then ``A d - b``.
    """
    n = q.shape[0]
    mg, nu, nl = hk.shape[0], uidx.shape[0], lidx.shape[0]
    mt = mg + nu + nl
    pe = b.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * p[j]
        gy = 0.0
        for r in range(mg):  # G' y_G
            gy += GT[i, r] * p[n + r]
        Pd[i] = acc
        e[i] = acc + q[i] + gy
    for r in range(mg):
        s[r] = hk[r]
    for j in range(n):  # s_G = hk - G d
        dj = p[j]
        for r in range(mg):
            s[r] -= GT[j, r] * dj
    for r in range(nu):
        i = uidx[r]
        s[mg + r] = ub[i] - p[i]
        e[i] += p[n + mg + r]
    for r in range(nl):
        i = lidx[r]
        s[mg + nu + r] = p[i] - lb[i]
        e[i] -= p[n + mg + nu + r]
    for r in range(pe):
        ad = 0.0
        w = p[n + mt + r]
        for j in range(n):
            ad += A[r, j] * p[j]
            e[j] += A[r, j] * w
        e[n + mt + r] = ad - b[r]
    _fb_rows(p[n:n + mt], s, mu, e[n:n + mt], iDa, Db)


@njit(**_OPT)
def _vp_inline(q, hk, b, lb, ub, uidx, lidx, p, e, s, Pd, zb):  # pragma: no cover - compiled
    """Our residuals (§4.3) at ``p`` from the quantities the error evaluation has
    already computed: the formulas of ``dense_kkt`` in ``O(n + m)``, equal to its result
    up to rounding. A screen: convergence is confirmed by ``dense_kkt`` itself."""
    n = q.shape[0]
    mg, nu, nl = hk.shape[0], uidx.shape[0], lidx.shape[0]
    mt = mg + nu + nl
    pri = 0.0
    du = 0.0
    gap = 0.0
    sg = 0.0
    for i in range(n):
        du = max(du, abs(e[i]))  # e_d = P d + q + G' z + A' y + z_box
        gap += p[i] * Pd[i] + q[i] * p[i]
        zb[i] = 0.0
    for r in range(mg):
        y = p[n + r]
        pri = max(pri, -s[r])
        gap += hk[r] * y
        sg = max(sg, -y)
    for r in range(nu):
        pri = max(pri, -s[mg + r])
        zb[uidx[r]] += p[n + mg + r]
    for r in range(nl):
        pri = max(pri, -s[mg + nu + r])
        zb[lidx[r]] -= p[n + mg + nu + r]
    for r in range(b.shape[0]):
        pri = max(pri, abs(e[n + mt + r]))
        gap += b[r] * p[n + mt + r]
    for i in range(n):
        z = zb[i]
        if z < 0.0:
            if math.isfinite(lb[i]):
                gap += lb[i] * z
            else:
                sg = max(sg, -z)
        elif z > 0.0:
            if math.isfinite(ub[i]):
                gap += ub[i] * z
            else:
                sg = max(sg, z)
    return pri, du, abs(gap), sg


_NO_ROWS = np.zeros(0, dtype=np.int64)


@njit(**_OPT)
def _warm_plain(p, warm, n, m, pe, gidx, nonneg):  # pragma: no cover - compiled
    """``p = [d | y_G | y_E]`` from a warm start, zeros without one (the networks
    without bound rows: grnn and the W networks)."""
    if warm.shape[0] == 0:
        for i in range(p.shape[0]):
            p[i] = 0.0
        return
    mg = gidx.shape[0]
    wx, wy, wz, _ = _warm_views(warm, n, m, pe)
    _warm_block(p[:n], wx)
    _warm_rows(p[n:n + mg], wz, gidx, nonneg)
    _warm_block(p[n + mg:], wy)


@njit(**_OPT)
def _vp_unpack(p, n, m, pe, gidx, uidx, lidx, out):  # pragma: no cover - compiled
    """Multipliers of the rows of ``Gt`` onto qpsolvers' ``(x, y, z, z_box)``."""
    mg, nu, nl = gidx.shape[0], uidx.shape[0], lidx.shape[0]
    mt = mg + nu + nl
    zo = n + pe
    zbo = n + pe + m
    for i in range(n):
        out[i] = p[i]
        out[zbo + i] = 0.0
    for r in range(pe):
        out[n + r] = p[n + mt + r]
    for i in range(m):
        out[zo + i] = 0.0
    for r in range(mg):
        out[zo + gidx[r]] = p[n + r]
    for r in range(nu):
        out[zbo + uidx[r]] += p[n + mg + r]
    for r in range(nl):
        out[zbo + lidx[r]] -= p[n + mg + nu + r]


@njit(fastmath=_FM, **_OPT)
def _vp_direction(P, GT, A, uidx, lidx, F, iDa, Db, scale, M, rhs, dp, wv, ry, tmp):
    # pragma: no cover - compiled
    """Solve ``J dp = -scale F`` (§7.4) through the reduced system.

    Eliminating the row multipliers, ``dy = (-r_y + D_b Gt dd) / D_a``, leaves
    ``[[P + Gt' diag(D_b/D_a) Gt, A'], [A, 0]] [dd; dw] = [-r_d + Gt'(r_y / D_a); -r_eq]``
    with ``r = scale F``: one ``(n + p)``-square solve per step (:func:`lu_solve`).
    ``wv, ry, tmp`` are scratch of length ``mg``.
    """
    n = P.shape[0]
    mg, nu, nl = GT.shape[1], uidx.shape[0], lidx.shape[0]
    mt = mg + nu + nl
    pe = A.shape[0]
    scl = 1.0
    for r in range(mg):
        wv[r] = Db[r] * iDa[r]
        ry[r] = scale * F[n + r] * iDa[r]
    for i in range(n):
        acc = 0.0
        for r in range(mg):
            acc += GT[i, r] * ry[r]
            tmp[r] = GT[i, r] * wv[r]
        rhs[i] = acc - scale * F[i]
        for j in range(i + 1):  # P + G' diag(w) G, symmetric
            acc = 0.0
            for r in range(mg):
                acc += tmp[r] * GT[j, r]
            M[i, j] = P[i, j] + acc
            M[j, i] = M[i, j]
            scl = max(scl, abs(P[i, j]))
    for r in range(nu):
        i, k = uidx[r], mg + r
        M[i, i] += Db[k] * iDa[k]
        rhs[i] += scale * F[n + k] * iDa[k]
    for r in range(nl):
        i, k = lidx[r], mg + nu + r
        M[i, i] += Db[k] * iDa[k]
        rhs[i] -= scale * F[n + k] * iDa[k]
    for r in range(pe):
        for j in range(n):
            M[n + r, j] = A[r, j]
            M[j, n + r] = A[r, j]
        for j in range(n, n + pe):
            M[n + r, j] = 0.0
        rhs[n + r] = -scale * F[n + mt + r]
    lu_solve(M, rhs, 1e-30 * scl)  # catches exact zeros only: legit pivots reach 1e-13
    for i in range(n):
        dp[i] = rhs[i]
    for r in range(pe):
        dp[n + mt + r] = rhs[n + r]
    for r in range(mg):
        tmp[r] = 0.0
    for j in range(n):  # tmp = G dd
        dj = rhs[j]
        for r in range(mg):
            tmp[r] += GT[j, r] * dj
    for r in range(mg):
        dp[n + r] = (Db[r] * tmp[r] - scale * F[n + r]) * iDa[r]
    for r in range(nu):
        k = mg + r
        dp[n + k] = (Db[k] * rhs[uidx[r]] - scale * F[n + k]) * iDa[k]
    for r in range(nl):
        k = mg + nu + r
        dp[n + k] = (-Db[k] * rhs[lidx[r]] - scale * F[n + k]) * iDa[k]


@njit(**_OPT)
def vpcdnn_run(data, ints, buf, warm, rec, ctl):
    # pragma: no cover - compiled
    """Corrected VPCDNN (§7) from step ``k0`` to at most ``k1`` (module docstring).

    Per step: ``alpha_k = min(h lambda(tau_k), 1 / max_i F(e_i)/e_i)`` (``min(1, h
    lambda)`` for the linear activation), ``dp`` from ``J dp = -alpha_k F(e)``, optional
    Armijo backtracking on ``||Phi||``, then the smoothing continuation ``mu_k``.
    """
    n, m, pe, mg, nu, nl = ints[0], ints[1], ints[2], ints[3], ints[4], ints[5]
    gidx = ints[I_HEAD:I_HEAD + mg]
    uidx = ints[I_HEAD + mg:I_HEAD + mg + nu]
    lidx = ints[I_HEAD + mg + nu:I_HEAD + mg + nu + nl]
    par, P, q, G, h, A, b, lb, ub, GT, hk, _ = _views(data, n, m, pe, mg)
    k0, k1, final = ctl[0], ctl[1], ctl[2]
    mt = mg + nu + nl
    nv = n + mt + pe
    out, p, pbest, sc = _state(buf, n, m, pe, nv)
    tol, hstep, mu = par[P_TOL], par[P_H], par[P_MU]
    gcode, act = int(par[P_GAIN]), int(par[P_ACT])
    backtrack, adaptive, keep = par[P_BACKTRACK] != 0.0, par[P_ADAPTIVE] != 0.0, par[P_BEST]
    recording = rec.shape[0] > 0
    kbase = k0 if k0 == 0 else k0 + 1
    xo, yo, zo, zbo = out[:n], out[n:n + pe], out[n + pe:n + pe + m], out[n + pe + m:]
    nk = n + pe
    work = np.empty(5 * nv + 6 * mt + 3 * mg + 3 * n + nk * (nk + 1))
    e, e2, F, dp, pt = (work[:nv], work[nv:2 * nv], work[2 * nv:3 * nv],
                        work[3 * nv:4 * nv], work[4 * nv:5 * nv])
    o = 5 * nv
    s, s2, iDa, iDa2, Db, Db2 = (work[o:o + mt], work[o + mt:o + 2 * mt],
                                 work[o + 2 * mt:o + 3 * mt], work[o + 3 * mt:o + 4 * mt],
                                 work[o + 4 * mt:o + 5 * mt], work[o + 5 * mt:o + 6 * mt])
    o += 6 * mt
    wv, ry, tmp = work[o:o + mg], work[o + mg:o + 2 * mg], work[o + 2 * mg:o + 3 * mg]
    o += 3 * mg
    Pd, Pd2, zb = work[o:o + n], work[o + n:o + 2 * n], work[o + 2 * n:o + 3 * n]
    o += 3 * n
    rhs = work[o:o + nk]
    M = work[o + nk:o + nk * (nk + 1)].reshape((nk, nk))

    k = k0
    if k0 == 0:  # start at zero or at the warm start (§7.7)
        if warm.shape[0] == 0:
            for i in range(nv):
                p[i] = 0.0
        else:
            wx, wy, wz, wzb = _warm_views(warm, n, m, pe)
            _warm_block(p[:n], wx)
            _warm_rows(p[n:n + mg], wz, gidx, False)  # y_G = z on the kept rows
            for r in range(nu):  # y_ub, y_lb from the sign of z_box
                v = wzb[uidx[r]]
                p[n + mg + r] = v if (v > 0.0 and math.isfinite(v)) else 0.0
            for r in range(nl):
                v = -wzb[lidx[r]]
                p[n + mg + nu + r] = v if (v > 0.0 and math.isfinite(v)) else 0.0
            _warm_block(p[n + mt:], wy)
        _init_scalars(sc, pbest, p)
        sc[S_MU] = mu
        if warm.shape[0] != 0 and par[P_RESUME] != 0.0:
            sc[S_TAU] = full_step_tau(int(par[P_GAIN]), par[P_LAMBDA0], par[P_KAPPA],
                                      par[P_EXPONENT], hstep)
    tau = sc[S_TAU]
    mu_k = sc[S_MU]
    # One loop evaluates every point, so that the error evaluation is compiled once:
    # ``pt`` is the point to evaluate; ``stepping`` says it is a trial step from ``p``
    # (else it is ``p`` itself, at entry); ``fresh`` that an entry point is new (step
    # 0) rather than the last point of the previous chunk, already processed.
    _copy(pt, p)
    fresh = k0 == 0
    stepping = False
    t = alpha = slope = psi0 = 0.0
    halvings = 0
    code = RUNNING
    while True:
        bounded = _finite_and_bounded(pt)
        if bounded:
            _vp_eval(P, q, GT, hk, A, b, lb, ub, uidx, lidx, pt, mu_k, e2, s2, iDa2, Db2, Pd2)
        if stepping:
            if not bounded and not backtrack:
                code = DIVERGED
                break
            if not bounded or (backtrack and 0.5 * _norms(e2)[0] ** 2
                               > psi0 - ARMIJO * t * alpha * slope):
                halvings += 1  # Armijo backtracking on ||Phi||
                if halvings == MAX_HALVINGS:
                    code = STALLED
                    break
                t *= 0.5
                for i in range(nv):
                    pt[i] = p[i] + t * dp[i]
                continue
            k += 1
            tau += hstep
        _copy(p, pt)  # accept
        e, e2 = e2, e
        s, s2 = s2, s
        iDa, iDa2 = iDa2, iDa
        Db, Db2 = Db2, Db
        Pd, Pd2 = Pd2, Pd
        err, emax = _norms(e)
        if stepping or fresh:
            if adaptive:  # smoothing continuation, at the point just reached
                cand = THETA * emax * emax
                new = max(mu, cand) if k == 0 else max(mu, min(mu_k, cand))
                if new != mu_k:
                    mu_k = new
                    _fb_rows(p[n:n + mt], s, mu_k, e[n:n + mt], iDa, Db)
                    err = _norms(e)[0]
            pri, du, gap, sg = _vp_inline(q, hk, b, lb, ub, uidx, lidx, p, e, s, Pd, zb)
            if recording or max(pri, du, gap, sg) <= tol:  # the screen passed: confirm
                _vp_unpack(p, n, m, pe, gidx, uidx, lidx, out)
                pri, du, gap, sg, _ = dense_kkt(P, q, G, h, A, b, lb, ub, xo, yo, zo, zbo)
            code = _settle(rec, k - kbase, sc, pbest, p, k, tau, err, pri, du, gap, sg, True, tol)
        if code != RUNNING or k >= k1:
            break
        # Euler step in tau with the capped gain (§7.3): J dp = -alpha_k F(e).
        if act == ACT_LINEAR:
            Fe, ratio, slope = e, 1.0, err * err
        else:
            ratio, slope = _activate(act, e, F)
            Fe = F
        alpha = min(hstep * gain(gcode, par[P_LAMBDA0], par[P_KAPPA], par[P_EXPONENT], tau),
                    1.0 / ratio)
        _vp_direction(P, GT, A, uidx, lidx, Fe, iDa, Db, alpha, M, rhs, dp, wv, ry, tmp)
        psi0 = 0.5 * err * err
        t = 1.0
        halvings = 0
        stepping = True
        for i in range(nv):
            pt[i] = p[i] + dp[i]
    sc[S_TAU] = tau
    sc[S_MU] = mu_k
    done = code != RUNNING or final != 0
    _vp_unpack(pbest if (done and keep != 0.0 and sc[S_BEST_K] != k) else p,
               n, m, pe, gidx, uidx, lidx, out)
    return k, code


# --------------------------------------------------------------------------- grnn
@njit(fastmath=_FM, **_OPT)
def _gr_F(P, q, GT, hk, A, b, z, F, Pd):  # pragma: no cover - compiled
    """``F(z) = Ht z + qt`` (§8.1) for ``z = [d | y_G | w]``:
    ``(P d + q + G' y + A' w, h - G d, b - A d)``; also ``P d``."""
    n = q.shape[0]
    mg = hk.shape[0]
    pe = b.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * z[j]
        gy = 0.0
        for r in range(mg):
            gy += GT[i, r] * z[n + r]
        Pd[i] = acc
        F[i] = acc + q[i] + gy
    for r in range(mg):
        F[n + r] = hk[r]
    for j in range(n):
        dj = z[j]
        for r in range(mg):
            F[n + r] -= GT[j, r] * dj
    for r in range(pe):
        w = z[n + mg + r]
        ad = 0.0
        for j in range(n):
            ad += A[r, j] * z[j]
            F[j] += A[r, j] * w
        F[n + mg + r] = b[r] - ad


@njit(**_OPT)
def _gr_project(z, F, beta, lb, ub, n, mg, dst):  # pragma: no cover - compiled
    """``dst = P_Omega(z - beta F)``, ``Omega = [lb, ub] x R+^mg x R^p``."""
    for i in range(n):
        dst[i] = min(max(z[i] - beta * F[i], lb[i]), ub[i])
    for r in range(n, n + mg):
        dst[r] = max(z[r] - beta * F[r], 0.0)
    for r in range(n + mg, z.shape[0]):
        dst[r] = z[r] - beta * F[r]


@njit(**_OPT)
def _gr_measures(q, hk, b, lb, ub, z, F, Pd):  # pragma: no cover - compiled
    """Projection residual ``||z - P_Omega(z - F(z))||`` (2-norm and inf-norm) and a
    screen of our residuals at ``z`` from ``F`` (the formulas of ``dense_kkt``)."""
    n = q.shape[0]
    mg = hk.shape[0]
    pe = b.shape[0]
    e2 = 0.0
    einf = 0.0
    pri = 0.0
    du = 0.0
    gap = 0.0
    for i in range(n):
        d = z[i]
        w = d - F[i]
        pw = min(max(w, lb[i]), ub[i])
        r = d - pw  # = F_i + z_box_i: the dual residual
        e2 += r * r
        einf = max(einf, abs(r))
        du = max(du, abs(r))
        pri = max(pri, lb[i] - d, d - ub[i])
        zb = w - pw
        gap += d * Pd[i] + q[i] * d
        if zb < 0.0:
            gap += lb[i] * zb
        elif zb > 0.0:
            gap += ub[i] * zb
    for r in range(mg):
        y = z[n + r]
        slack = F[n + r]  # h - G d
        pri = max(pri, -slack)
        res = y - max(y - slack, 0.0)
        e2 += res * res
        einf = max(einf, abs(res))
        gap += hk[r] * y
    for r in range(pe):
        res = -F[n + mg + r]  # A d - b
        pri = max(pri, abs(res))
        e2 += res * res
        einf = max(einf, abs(res))
        gap += b[r] * z[n + mg + r]
    return math.sqrt(e2), einf, pri, du, abs(gap)


@njit(**_OPT)
def _gr_unpack(z, F, n, m, pe, lb, ub, gidx, out):  # pragma: no cover - compiled
    """``x = d``, ``z`` on the kept rows, ``y = w`` and ``z_box = w - P_box(w)`` with
    ``w = d - F_d``: the bound multipliers implied by the projection."""
    mg = gidx.shape[0]
    zo = n + pe
    zbo = n + pe + m
    for i in range(n):
        out[i] = z[i]
        w = z[i] - F[i]
        out[zbo + i] = w - min(max(w, lb[i]), ub[i])
    for r in range(pe):
        out[n + r] = z[n + mg + r]
    for i in range(m):
        out[zo + i] = 0.0
    for r in range(mg):
        out[zo + gidx[r]] = z[n + r]


@njit(**_OPT)
def grnn_run(data, ints, buf, warm, rec, ctl):
    # pragma: no cover - compiled
    """Projected primal-dual gradient network (§8.1) from step ``k0`` to ``k1``.

    Extragradient form with the constant gain ``beta = 0.9/||Ht||_2``:
    ``zbar = P_Omega(z - beta F(z))``, ``z+ = P_Omega(z - beta F(zbar))`` (an Euler step
    with ``h gamma = 1`` of ``z' = gamma (P_Omega(z - beta F(zbar(z))) - z)``). Stops when
    the projection residual and our residuals are both within ``tol``.
    """
    n, m, pe, mg = ints[0], ints[1], ints[2], ints[3]
    gidx = ints[I_HEAD:I_HEAD + mg]
    par, P, q, G, h, A, b, lb, ub, GT, hk, _ = _views(data, n, m, pe, mg)
    k0, k1, final = ctl[0], ctl[1], ctl[2]
    nv = n + mg + pe
    out, z, zbest, sc = _state(buf, n, m, pe, nv)
    tol, hstep, beta, keep = par[P_TOL], par[P_H], par[P_BETA], par[P_BEST]
    recording = rec.shape[0] > 0
    kbase = k0 if k0 == 0 else k0 + 1
    xo, yo, zo, zbo = out[:n], out[n:n + pe], out[n + pe:n + pe + m], out[n + pe + m:]
    work = np.empty(3 * nv + n)
    F, zbar, znew, Pd = work[:nv], work[nv:2 * nv], work[2 * nv:3 * nv], work[3 * nv:]
    k = k0
    if k0 == 0:
        _warm_plain(z, warm, n, m, pe, gidx, True)
        for i in range(n):  # the network lives in Omega
            z[i] = min(max(z[i], lb[i]), ub[i])
        _init_scalars(sc, zbest, z)
    tau = sc[S_TAU]
    _gr_F(P, q, GT, hk, A, b, z, F, Pd)
    evaluated_new = k0 == 0
    code = RUNNING
    while True:
        if evaluated_new:
            err, einf, pri, du, gap = _gr_measures(q, hk, b, lb, ub, z, F, Pd)
            sg = 0.0  # y >= 0 and z_box of the right sign by construction
            rest = einf <= tol  # the network at rest, besides our residuals (§8.1)
            if recording or (rest and max(pri, du, gap) <= tol):  # the screen passed
                _gr_unpack(z, F, n, m, pe, lb, ub, gidx, out)
                pri, du, gap, sg, _ = dense_kkt(P, q, G, h, A, b, lb, ub, xo, yo, zo, zbo)
            code = _settle(rec, k - kbase, sc, zbest, z, k, tau, err, pri, du, gap, sg, rest, tol)
        if code != RUNNING or k >= k1:
            break
        _gr_project(z, F, beta, lb, ub, n, mg, zbar)
        _gr_F(P, q, GT, hk, A, b, zbar, F, Pd)
        _gr_project(z, F, beta, lb, ub, n, mg, znew)
        if not _finite_and_bounded(znew):
            code = DIVERGED
            break
        _copy(z, znew)
        _gr_F(P, q, GT, hk, A, b, z, F, Pd)
        k += 1
        tau += hstep
        evaluated_new = True
    sc[S_TAU] = tau
    src = z
    if (code != RUNNING or final != 0) and keep != 0.0 and sc[S_BEST_K] != k:
        src = zbest
        _gr_F(P, q, GT, hk, A, b, src, F, Pd)
    _gr_unpack(src, F, n, m, pe, lb, ub, gidx, out)
    return k, code


# --------------------------------------------------------------------------- W p = l
@njit(**_OPT)
def _w_unpack(p, n, m, pe, gidx, out):  # pragma: no cover - compiled
    """``p = [d | y_E | w]``: z on the kept rows of G, y on the equalities, z_box = 0
    (the bounds never enter eq. 35): :func:`_vp_unpack` without bound rows."""
    _vp_unpack(p, n, m, pe, gidx, _NO_ROWS, _NO_ROWS, out)


@njit(fastmath=_FM, **_OPT)
def _matvec(Mat, v, out, shift, scale):  # pragma: no cover - compiled
    """``out = scale (Mat v) - shift`` (``shift`` may be empty: then no shift)."""
    N = out.shape[0]
    for i in range(N):
        acc = 0.0
        for j in range(v.shape[0]):
            acc += Mat[i, j] * v[j]
        out[i] = scale * acc - (shift[i] if shift.shape[0] else 0.0)


@njit(**_OPT)
def wnet_run(data, ints, buf, warm, rec, ctl):
    # pragma: no cover - compiled
    """The paper's networks on ``W p = l`` from step ``k0`` to at most ``k1``.

    ``dp = -h lambda(tau) S P_Omega(W p - l)``: with ``S = pinv(W)`` this is eq. (35)
    solved for ``p'`` in the least-squares sense ("vpcdnn-paper"); with ``S = W'`` and a
    constant ``h lambda = 1/||W||_2^2`` the gradient network on ``1/2 ||W p - l||^2``
    ("grnn-paper"). ``P_Omega`` clips each entry to ``[-clip, clip]``. Stops on a stalled
    step, ``||dp||_inf <= stall max(1, ||p||_inf)``, the network's own notion of done.
    ``W, l, S`` are the ``extra`` of ``data``. Our residuals are computed only for the
    trace.
    """
    n, m, pe, mg = ints[0], ints[1], ints[2], ints[3]
    gidx = ints[I_HEAD:I_HEAD + mg]
    par, P, q, G, h, A, b, lb, ub, _, _, wdata = _views(data, n, m, pe, mg)
    k0, k1 = ctl[0], ctl[1]
    N = n + mg + pe
    W = wdata[:N * N].reshape((N, N))
    rhs = wdata[N * N:N * N + N]  # l of eq. (32)
    S = wdata[N * N + N:].reshape((N, N))
    out, p, pbest, sc = _state(buf, n, m, pe, N)
    hstep, stall, clip = par[P_H], par[P_STALL], par[P_CLIP]
    gcode = int(par[P_GAIN])
    recording = rec.shape[0] > 0
    kbase = k0 if k0 == 0 else k0 + 1
    xo, yo, zo, zbo = out[:n], out[n:n + pe], out[n + pe:n + pe + m], out[n + pe + m:]
    work = np.empty(4 * N)
    e, c, dp, pt = work[:N], work[N:2 * N], work[2 * N:3 * N], work[3 * N:]
    noshift = work[:0]
    k = k0
    if k0 == 0:
        _warm_plain(p, warm, n, m, pe, gidx, False)
        _init_scalars(sc, pbest, p)
    tau = sc[S_TAU]
    _matvec(W, p, e, rhs, 1.0)  # e = W p - l (eq. 33)
    evaluated_new = k0 == 0
    code = RUNNING
    stalled = False
    while True:
        if evaluated_new and recording:
            _w_unpack(p, n, m, pe, gidx, out)
            pri, du, gap, sg, _ = dense_kkt(P, q, G, h, A, b, lb, ub, xo, yo, zo, zbo)
            _record(rec, k - kbase, tau, _norms(e)[0], pri, du, gap, sg, p)
        if stalled:
            code = STALLED
            break
        if k >= k1:
            break
        g = hstep * gain(gcode, par[P_LAMBDA0], par[P_KAPPA], par[P_EXPONENT], tau)
        for i in range(N):
            c[i] = min(max(e[i], -clip), clip)  # P_Omega (eq. 34)
        _matvec(S, c, dp, noshift, -g)
        for i in range(N):
            pt[i] = p[i] + dp[i]
        if not _finite_and_bounded(pt):
            code = DIVERGED
            break
        stalled = _norms(dp)[1] <= stall * max(1.0, _norms(p)[1])
        _copy(p, pt)
        _matvec(W, p, e, rhs, 1.0)
        k += 1
        tau += hstep
        evaluated_new = True
    sc[S_TAU] = tau
    _w_unpack(p, n, m, pe, gidx, out)
    return k, code


# --------------------------------------------------------------------------- warm-up
#: Seconds spent compiling (or loading from numba's on-disk cache) each kernel in this
#: process, filled by :func:`compile_kernels`.
COMPILE_SECONDS: dict[str, float] = {}


def compile_kernels() -> dict[str, float]:
    """Compile every kernel (or load it from the cache) once, on a tiny problem.

    Called by the first ``setup`` of a neural back-end so that JIT cost never lands in
    a measured solve. Returns the seconds per kernel (also kept in
    :data:`COMPILE_SECONDS`); later calls return the first call's figures.
    """
    if COMPILE_SECONDS or not HAVE_NUMBA:
        return COMPILE_SECONDS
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
    kernels = {"vpcdnn_run": (vpcdnn_run, data, n + mg + 2 * n + pe),
               "grnn_run": (grnn_run, data, N), "wnet_run": (wnet_run, wdata, N)}
    for name, (kernel, d, nv) in kernels.items():
        buf = np.zeros(out_size(n, m, pe) + 2 * nv + N_SCALARS)
        rec = np.zeros((3, R_STATE + nv))
        t0 = time.perf_counter()
        kernel(d, ints, buf, buf[:0], rec, ctl)
        COMPILE_SECONDS[name] = time.perf_counter() - t0
    return COMPILE_SECONDS


# The kernels above compile kkt.dense_kkt into their own code.
refresh_stale_caches(globals(), [__file__, kkt.__file__], "neural_kernels")
