"""The corrected VPCDNN kernel (§7), :func:`vpcdnn_run`: zeroing dynamics on the smoothed
Fischer-Burmeister KKT map, one reduced ``(n + p)``-square solve per step, with its error
evaluation (§7.1), residual screen and reduced system (§7.4). Packed arguments and return
codes: :mod:`.core`.

This file is also a template: :data:`SIZES` holds ``-1`` here, and the kernels read the
problem's sizes from ``ints`` and the arrays' shapes; a copy compiled for one problem's
sizes (:func:`nmpc_vpc.solvers.vpcdnn_codegen.kernel_for`) has them on that line, so that
every loop's bound is a constant the compiler unrolls (§7.9).
"""

from __future__ import annotations

import math

from ... import kkt
from ...jit import guard_caches, njit, refresh_stale_caches
from ...kkt import certifies, dense_kkt, smallest_scale
from . import core
from .core import (
    ACT_LINEAR,
    ARMIJO,
    DIVERGED,
    FASTMATH,
    FLOOR_NEAR,
    I_HEAD,
    MAX_HALVINGS,
    MISFIT,
    OPTIONS,
    P_ACT,
    P_ADAPTIVE,
    P_BACKTRACK,
    P_BEST,
    P_EXPONENT,
    P_GAIN,
    P_H,
    P_KAPPA,
    P_LAMBDA0,
    P_MU,
    P_RESUME,
    P_TOL,
    P_WARM_FLOOR,
    RUNNING,
    S_BEST_K,
    S_MU,
    S_RESMOOTHED,
    S_TAU,
    STALLED,
    SURE_MARGIN,
    THETA,
    activate,
    copy_into,
    data_views,
    fb_terms,
    finite_and_bounded,
    full_step_tau,
    gain,
    hold,
    index_view,
    init_scalars,
    lu_solve,
    matrix_view,
    norms,
    scratch,
    settle,
    state_views,
    unpack_rows,
    vector_view,
    warm_block,
    warm_rows,
    warm_views,
)

#: The sizes ``(n, m, pe, mg, nu, nl)`` of the packed problems (:mod:`.core`) these
#: kernels are compiled for; ``-1``: any, read at run time (the package's kernels).
SIZES = (-1, -1, -1, -1, -1, -1)  # @sizes
N_AT, M_AT, PE_AT, MG_AT, NU_AT, NL_AT = range(6)


@njit(inline="always", **OPTIONS)
def _size(at, runtime):  # pragma: no cover - compiled
    """``SIZES[at]`` in a copy compiled for its sizes (a constant), else ``runtime``."""
    return SIZES[at] if SIZES[at] >= 0 else runtime


@njit(inline="always", **OPTIONS)
def _sizes(n, pe, mg, uidx, lidx):  # pragma: no cover - compiled
    """``(n, pe, mg, nu, nl, mt)`` of the problem whose arrays' shapes give ``n``, ``pe``,
    ``mg`` and whose bound rows are ``uidx``, ``lidx`` (``mt = mg + nu + nl``): the
    constants of :data:`SIZES` in a copy compiled for them."""
    mg, nu, nl = _size(MG_AT, mg), _size(NU_AT, uidx.shape[0]), _size(NL_AT, lidx.shape[0])
    return _size(N_AT, n), _size(PE_AT, pe), mg, nu, nl, mg + nu + nl


@njit(inline="always", **OPTIONS)
def _fits(ints):  # pragma: no cover - compiled
    """Whether the packed problem has the sizes these kernels are compiled for."""
    fits = True
    for at in range(6):
        fits = fits and (SIZES[at] < 0 or ints[at] == SIZES[at])
    return fits


@njit(fastmath=FASTMATH, **OPTIONS)
def _fb_rows(a, b, mu, phi, ida, db):  # pragma: no cover - compiled
    """:func:`~.core.fb_terms` of every row: ``phi_mu(a_i, b_i)``, ``1 / D_a``, ``D_b``."""
    rows = a.shape[0] if SIZES[0] < 0 else SIZES[MG_AT] + SIZES[NU_AT] + SIZES[NL_AT]
    for r in range(rows):
        phi[r], ida[r], db[r] = fb_terms(a[r], b[r], mu)


@njit(inline="always", **OPTIONS)
def _vp_eval(P, q, GT, hk, A, b, lb, ub, uidx, lidx, p, mu, e, s, iDa, Db, Pd):
    # pragma: no cover - compiled
    """Error ``e = Phi_mu(p)`` (§7.1), slacks ``s = ht - Gt d``, ``1/D_a``, ``D_b``
    and ``P d``. (Inlined into the kernel, it is compiled with the kernel's flags:
    :data:`~.core.FASTMATH`, as :func:`_fb_rows`.)

    ``p = [d | y_G | y_ub | y_lb | w]``, ``e`` in the same layout: the Lagrangian
    gradient ``P d + q + Gt' y + A' w``, then ``phi_mu(y_i, s_i)`` per row of ``Gt``,
    then ``A d - b``.
    """
    n, pe, mg, nu, nl, mt = _sizes(q.shape[0], b.shape[0], hk.shape[0], uidx, lidx)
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
    _fb_rows(vector_view(p, n, mt), s, mu, vector_view(e, n, mt), iDa, Db)


@njit(inline="always", **OPTIONS)
def _vp_inline(q, hk, b, lb, ub, uidx, lidx, p, e, s, Pd, zb):  # pragma: no cover - compiled
    """Our residuals (§4.3) at ``p`` from the quantities the error evaluation has
    already computed: the formulas of ``dense_kkt`` in ``O(n + m)``, equal to its result
    up to rounding. A screen: convergence is confirmed by ``dense_kkt`` itself."""
    n, pe, mg, nu, nl, mt = _sizes(q.shape[0], b.shape[0], hk.shape[0], uidx, lidx)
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
    for r in range(pe):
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


@njit(inline="always", fastmath=FASTMATH, **OPTIONS)
def _vp_direction(P, GT, A, uidx, lidx, F, iDa, Db, scale, M, rhs, dp, wv, ry, tmp):
    # pragma: no cover - compiled
    """Solve ``J dp = -scale F`` (§7.4) through the reduced system. (Inlined, with
    :func:`~.core.lu_solve`: in a copy compiled for its sizes, ``M`` then has the
    constant shape the kernel made it with, and the elimination is unrolled, §7.9.)

    Eliminating the row multipliers, ``dy = (-r_y + D_b Gt dd) / D_a``, leaves
    ``[[P + Gt' diag(D_b/D_a) Gt, A'], [A, 0]] [dd; dw] = [-r_d + Gt'(r_y / D_a); -r_eq]``
    with ``r = scale F``: one ``(n + p)``-square solve per step (:func:`lu_solve`).
    ``wv, ry, tmp`` are scratch of length ``mg``.
    """
    n, pe, mg, nu, nl, mt = _sizes(P.shape[0], A.shape[0], GT.shape[1], uidx, lidx)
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


@njit(**OPTIONS)
def vpcdnn_work(n, mg, mt, pe):  # pragma: no cover - compiled
    """Scratch entries :func:`vpcdnn_run` needs (``mt = mg + nu + nl`` rows of ``Gt``)."""
    nv, nk = n + mt + pe, n + pe
    return 6 * nv + 6 * mt + 3 * mg + 3 * n + nk * (nk + 1)


@njit(fastmath=FASTMATH, **OPTIONS)
def vpcdnn_run(data, ints, buf, warm, rec, ctl):
    # pragma: no cover - compiled
    """Corrected VPCDNN (§7) from step ``k0`` to at most ``k1`` (arguments: :mod:`.core`).

    Per step: ``alpha_k = min(h lambda(tau_k), 1 / max_i F(e_i)/e_i)`` (``min(1, h
    lambda)`` for the linear activation), ``dp`` from ``J dp = -alpha_k F(e)``, optional
    Armijo backtracking on ``||Phi||``, then the smoothing continuation ``mu_k``.
    """
    if not _fits(ints):  # a copy compiled for other sizes: touch nothing
        return 0, MISFIT
    n, m, pe = _size(N_AT, ints[0]), _size(M_AT, ints[1]), _size(PE_AT, ints[2])
    mg, nu, nl = _size(MG_AT, ints[3]), _size(NU_AT, ints[4]), _size(NL_AT, ints[5])
    gidx = index_view(ints, I_HEAD, mg)
    uidx = index_view(ints, I_HEAD + mg, nu)
    lidx = index_view(ints, I_HEAD + mg + nu, nl)
    par, P, q, G, h, A, b, lb, ub, GT, hk, _ = data_views(data, n, m, pe, mg)
    k0, k1, final = ctl[0], ctl[1], ctl[2]
    mt = mg + nu + nl
    nv = n + mt + pe
    out, p, pbest, sc = state_views(buf, n, m, pe, nv)
    tol, hstep, mu = par[P_TOL], par[P_H], par[P_MU]
    # Below this the screen alone decides (§7.8): it is under every scale of the check.
    sure = SURE_MARGIN * tol * smallest_scale(P, q, G, h, A, b, lb, ub)
    gcode, act = int(par[P_GAIN]), int(par[P_ACT])
    backtrack, adaptive, keep = par[P_BACKTRACK] != 0.0, par[P_ADAPTIVE] != 0.0, par[P_BEST]
    recording = rec.shape[0] > 0
    kbase = k0 if k0 == 0 else k0 + 1
    xo, yo, zo, zbo = warm_views(out, n, m, pe)  # the same layout
    nk = n + pe
    work = scratch(buf, n, m, pe, nv, vpcdnn_work(n, mg, mt, pe))
    # Views from addresses (.core.vector_view); ``work`` may be a fresh array (a short
    # ``buf``), which ``hold(work)`` at the end keeps alive as long as they are used.
    e, e2, F, dp, pt, p0 = (vector_view(work, 0, nv), vector_view(work, nv, nv),
                            vector_view(work, 2 * nv, nv), vector_view(work, 3 * nv, nv),
                            vector_view(work, 4 * nv, nv), vector_view(work, 5 * nv, nv))
    o = 6 * nv
    s, s2, iDa, iDa2, Db, Db2 = (vector_view(work, o, mt), vector_view(work, o + mt, mt),
                                 vector_view(work, o + 2 * mt, mt),
                                 vector_view(work, o + 3 * mt, mt),
                                 vector_view(work, o + 4 * mt, mt),
                                 vector_view(work, o + 5 * mt, mt))
    o += 6 * mt
    wv, ry, tmp = (vector_view(work, o, mg), vector_view(work, o + mg, mg),
                   vector_view(work, o + 2 * mg, mg))
    o += 3 * mg
    Pd, Pd2, zb = (vector_view(work, o, n), vector_view(work, o + n, n),
                   vector_view(work, o + 2 * n, n))
    o += 3 * n
    rhs = vector_view(work, o, nk)
    M = matrix_view(work, o + nk, nk, nk)

    k = k0
    if k0 == 0:  # start at zero or at the warm start (§7.7)
        if warm.shape[0] == 0:
            for i in range(nv):
                p[i] = 0.0
        else:
            wx, wy, wz, wzb = warm_views(warm, n, m, pe)
            warm_block(vector_view(p, 0, n), wx)
            warm_rows(vector_view(p, n, mg), wz, gidx, False)  # y_G = z on the kept rows
            for r in range(nu):  # y_ub, y_lb from the sign of z_box
                v = wzb[uidx[r]]
                p[n + mg + r] = v if (v > 0.0 and math.isfinite(v)) else 0.0
            for r in range(nl):
                v = -wzb[lidx[r]]
                p[n + mg + nu + r] = v if (v > 0.0 and math.isfinite(v)) else 0.0
            warm_block(vector_view(p, n + mt, pe), wy)
        init_scalars(sc, pbest, p)
        sc[S_MU] = mu
        if warm.shape[0] != 0 and par[P_RESUME] != 0.0:
            sc[S_TAU] = full_step_tau(int(par[P_GAIN]), par[P_LAMBDA0], par[P_KAPPA],
                                      par[P_EXPONENT], hstep)
    # A warm start near the solution (FLOOR_NEAR) takes its first step unsmoothed
    # (§7.6): Newton on the unsmoothed map converges at once where the active set is
    # right. Should that
    # stall, the run starts again from the warm start as the continuation would (``p0``,
    # ``tau0``, ``mu0``: that start), once; only within the first chunk, which has them.
    floor_start = (adaptive and k0 == 0 and warm.shape[0] != 0 and par[P_RESUME] != 0.0
                   and par[P_WARM_FLOOR] != 0.0)
    restarted = False
    tau = tau0 = sc[S_TAU]
    mu_k = mu0 = sc[S_MU]
    copy_into(p0, p)
    # One loop evaluates every point, so that the error evaluation is compiled once:
    # ``pt`` is the point to evaluate; ``stepping`` says it is a trial step from ``p``
    # (else it is ``p`` itself, at entry); ``fresh`` that an entry point is new (step
    # 0) rather than the last point of the previous chunk, already processed.
    copy_into(pt, p)
    fresh = k0 == 0
    stepping = False
    t = alpha = slope = psi0 = 0.0
    halvings = 0
    code = RUNNING
    while True:
        bounded = finite_and_bounded(pt)
        if bounded:
            _vp_eval(P, q, GT, hk, A, b, lb, ub, uidx, lidx, pt, mu_k, e2, s2, iDa2, Db2, Pd2)
        if stepping:
            if not bounded and not backtrack:
                code = DIVERGED
                break
            if not bounded or (backtrack and 0.5 * norms(e2)[0] ** 2
                               > psi0 - ARMIJO * t * alpha * slope):
                halvings += 1  # Armijo backtracking on ||Phi||
                if halvings == MAX_HALVINGS:
                    if floor_start and sc[S_RESMOOTHED] == 0.0:
                        # The unsmoothed start stalled at a kink: start again from the
                        # warm start, as the continuation (§7.6); its steps still count.
                        sc[S_RESMOOTHED] = 1.0
                        floor_start = False
                        restarted = True
                        mu_k, tau = mu0, tau0
                        copy_into(pt, p0)
                        stepping = False
                        fresh = True  # evaluate the start, then test and step as usual
                        continue
                    code = STALLED
                    break
                t *= 0.5
                for i in range(nv):
                    pt[i] = p[i] + t * dp[i]
                continue
            k += 1
            tau += hstep
        copy_into(p, pt)  # accept
        e, e2 = e2, e
        s, s2 = s2, s
        iDa, iDa2 = iDa2, iDa
        Db, Db2 = Db2, Db
        Pd, Pd2 = Pd2, Pd
        err, emax = norms(e)
        if stepping or fresh:
            pri, du, gap, sg = _vp_inline(q, hk, b, lb, ub, uidx, lidx, p, e, s, Pd, zb)
            met = pri <= sure and du <= sure and gap <= sure and sg <= sure  # NaN: False
            if recording or (not met and max(pri, du, gap, sg) <= tol):  # confirm
                unpack_rows(p, n, m, pe, gidx, uidx, lidx, out)
                pri, du, gap, sg, _, s_pri, s_du, s_gap, s_sg = dense_kkt(
                    P, q, G, h, A, b, lb, ub, xo, yo, zo, zbo)
                met = certifies(pri, du, gap, sg, s_pri, s_du, s_gap, s_sg, tol)
            if adaptive and (recording or not met):
                # The smoothing continuation, at the point just reached (a converged run
                # skips it: our residuals do not depend on mu, so they come first).
                cand = THETA * emax * emax
                if restarted:  # the continuation's start, as set at the stall
                    new = mu_k
                    restarted = False
                elif k == 0:
                    new = max(mu, cand)
                    if floor_start and new <= FLOOR_NEAR:  # near: unsmoothed; keep the
                        mu0 = new  # continuation's start for a restart
                        new = mu
                    else:  # cold, or a warm start far from the solution
                        floor_start = False
                elif k == 1 and floor_start:
                    # One unsmoothed step is what a close warm start needs; from here
                    # on, the continuation, as from any start (§7.6).
                    new = max(mu, cand)
                else:
                    new = max(mu, min(mu_k, cand))
                if new != mu_k:
                    mu_k = new
                    _fb_rows(vector_view(p, n, mt), s, mu_k, vector_view(e, n, mt), iDa, Db)
                    err = norms(e)[0]
            code = settle(rec, k - kbase, sc, pbest, p, k, tau, err, pri, du, gap, sg, met)
        if code != RUNNING or k >= k1:
            break
        # Euler step in tau with the capped gain (§7.3): J dp = -alpha_k F(e).
        if act == ACT_LINEAR:
            Fe, ratio, slope = e, 1.0, err * err
        else:
            ratio, slope = activate(act, e, F)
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
    unpack_rows(pbest if (done and keep != 0.0 and sc[S_BEST_K] != k) else p,
               n, m, pe, gidx, uidx, lidx, out)
    hold(work)
    return k, code


# The kernels above compile the helpers of .core and kkt.dense_kkt into their own code.
if all(size < 0 for size in SIZES):  # the package's kernels
    refresh_stale_caches(globals(), [__file__, core.__file__, kkt.__file__], "neural_vpcdnn")
else:  # a copy, named by the digest of its text and theirs: never stale, maybe damaged
    guard_caches(globals())
