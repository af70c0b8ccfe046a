"""The gradient-network kernels, no factorization: :func:`grnn_run`, the projected
primal-dual network (§8.1) in extragradient form, and :func:`wnet_run`, the paper's
networks on ``W p = l`` (§6.3, §8.2). Packed arguments and return codes: :mod:`.core`.
"""

from __future__ import annotations

import math

from ... import kkt
from ...jit import njit, refresh_stale_caches
from ...kkt import certifies, dense_kkt
from . import core
from .core import (
    DIVERGED,
    FASTMATH,
    I_HEAD,
    NO_ROWS,
    OPTIONS,
    P_BEST,
    P_BETA,
    P_CLIP,
    P_EXPONENT,
    P_GAIN,
    P_H,
    P_KAPPA,
    P_LAMBDA0,
    P_STALL,
    P_TOL,
    RUNNING,
    S_BEST_K,
    S_TAU,
    STALLED,
    copy_into,
    data_views,
    finite_and_bounded,
    gain,
    init_scalars,
    norms,
    record,
    scratch,
    settle,
    state_views,
    unpack_rows,
    warm_plain,
)


@njit(fastmath=FASTMATH, **OPTIONS)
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


@njit(**OPTIONS)
def _gr_project(z, F, beta, lb, ub, n, mg, dst):  # pragma: no cover - compiled
    """``dst = P_Omega(z - beta F)``, ``Omega = [lb, ub] x R+^mg x R^p``."""
    for i in range(n):
        dst[i] = min(max(z[i] - beta * F[i], lb[i]), ub[i])
    for r in range(n, n + mg):
        dst[r] = max(z[r] - beta * F[r], 0.0)
    for r in range(n + mg, z.shape[0]):
        dst[r] = z[r] - beta * F[r]


@njit(**OPTIONS)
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


@njit(**OPTIONS)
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


@njit(**OPTIONS)
def grnn_work(n, nv):  # pragma: no cover - compiled
    """Scratch entries :func:`grnn_run` needs."""
    return 3 * nv + n


@njit(**OPTIONS)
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
    par, P, q, G, h, A, b, lb, ub, GT, hk, _ = data_views(data, n, m, pe, mg)
    k0, k1, final = ctl[0], ctl[1], ctl[2]
    nv = n + mg + pe
    out, z, zbest, sc = state_views(buf, n, m, pe, nv)
    tol, hstep, beta, keep = par[P_TOL], par[P_H], par[P_BETA], par[P_BEST]
    recording = rec.shape[0] > 0
    kbase = k0 if k0 == 0 else k0 + 1
    xo, yo, zo, zbo = out[:n], out[n:n + pe], out[n + pe:n + pe + m], out[n + pe + m:]
    work = scratch(buf, n, m, pe, nv, grnn_work(n, nv))
    F, zbar, znew, Pd = work[:nv], work[nv:2 * nv], work[2 * nv:3 * nv], work[3 * nv:]
    k = k0
    if k0 == 0:
        warm_plain(z, warm, n, m, pe, gidx, True)
        for i in range(n):  # the network lives in Omega
            z[i] = min(max(z[i], lb[i]), ub[i])
        init_scalars(sc, zbest, z)
    tau = sc[S_TAU]
    _gr_F(P, q, GT, hk, A, b, z, F, Pd)
    evaluated_new = k0 == 0
    code = RUNNING
    while True:
        if evaluated_new:
            err, einf, pri, du, gap = _gr_measures(q, hk, b, lb, ub, z, F, Pd)
            sg = 0.0  # y >= 0 and z_box of the right sign by construction
            rest = einf <= tol  # the network at rest, besides our residuals (§8.1)
            met = False
            if recording or (rest and max(pri, du, gap) <= tol):  # the screen passed
                _gr_unpack(z, F, n, m, pe, lb, ub, gidx, out)
                pri, du, gap, sg, _, s_pri, s_du, s_gap, s_sg = dense_kkt(
                    P, q, G, h, A, b, lb, ub, xo, yo, zo, zbo)
                met = rest and certifies(pri, du, gap, sg, s_pri, s_du, s_gap, s_sg, tol)
            code = settle(rec, k - kbase, sc, zbest, z, k, tau, err, pri, du, gap, sg, met)
        if code != RUNNING or k >= k1:
            break
        _gr_project(z, F, beta, lb, ub, n, mg, zbar)
        _gr_F(P, q, GT, hk, A, b, zbar, F, Pd)
        _gr_project(z, F, beta, lb, ub, n, mg, znew)
        if not finite_and_bounded(znew):
            code = DIVERGED
            break
        copy_into(z, znew)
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
@njit(**OPTIONS)
def _w_unpack(p, n, m, pe, gidx, out):  # pragma: no cover - compiled
    """``p = [d | y_E | w]``: z on the kept rows of G, y on the equalities, z_box = 0
    (the bounds never enter eq. 35): :func:`unpack_rows` without bound rows."""
    unpack_rows(p, n, m, pe, gidx, NO_ROWS, NO_ROWS, out)


@njit(fastmath=FASTMATH, **OPTIONS)
def _matvec(Mat, v, out, shift, scale):  # pragma: no cover - compiled
    """``out = scale (Mat v) - shift`` (``shift`` may be empty: then no shift)."""
    N = out.shape[0]
    for i in range(N):
        acc = 0.0
        for j in range(v.shape[0]):
            acc += Mat[i, j] * v[j]
        out[i] = scale * acc - (shift[i] if shift.shape[0] else 0.0)


@njit(**OPTIONS)
def wnet_work(nv):  # pragma: no cover - compiled
    """Scratch entries :func:`wnet_run` needs."""
    return 4 * nv


@njit(**OPTIONS)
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
    par, P, q, G, h, A, b, lb, ub, _, _, wdata = data_views(data, n, m, pe, mg)
    k0, k1 = ctl[0], ctl[1]
    N = n + mg + pe
    W = wdata[:N * N].reshape((N, N))
    rhs = wdata[N * N:N * N + N]  # l of eq. (32)
    S = wdata[N * N + N:].reshape((N, N))
    out, p, pbest, sc = state_views(buf, n, m, pe, N)
    hstep, stall, clip = par[P_H], par[P_STALL], par[P_CLIP]
    gcode = int(par[P_GAIN])
    recording = rec.shape[0] > 0
    kbase = k0 if k0 == 0 else k0 + 1
    xo, yo, zo, zbo = out[:n], out[n:n + pe], out[n + pe:n + pe + m], out[n + pe + m:]
    work = scratch(buf, n, m, pe, N, wnet_work(N))
    e, c, dp, pt = work[:N], work[N:2 * N], work[2 * N:3 * N], work[3 * N:]
    noshift = work[:0]
    k = k0
    if k0 == 0:
        warm_plain(p, warm, n, m, pe, gidx, False)
        init_scalars(sc, pbest, p)
    tau = sc[S_TAU]
    _matvec(W, p, e, rhs, 1.0)  # e = W p - l (eq. 33)
    evaluated_new = k0 == 0
    code = RUNNING
    stalled = False
    while True:
        if evaluated_new and recording:
            _w_unpack(p, n, m, pe, gidx, out)
            pri, du, gap, sg = dense_kkt(P, q, G, h, A, b, lb, ub, xo, yo, zo, zbo)[:4]
            record(rec, k - kbase, tau, norms(e)[0], pri, du, gap, sg, p)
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
        if not finite_and_bounded(pt):
            code = DIVERGED
            break
        stalled = norms(dp)[1] <= stall * max(1.0, norms(p)[1])
        copy_into(p, pt)
        _matvec(W, p, e, rhs, 1.0)
        k += 1
        tau += hstep
        evaluated_new = True
    sc[S_TAU] = tau
    _w_unpack(p, n, m, pe, gidx, out)
    return k, code


# The kernels above compile the helpers of .core and kkt.dense_kkt into their own code.
refresh_stale_caches(globals(), [__file__, core.__file__, kkt.__file__], "neural_gradient")
