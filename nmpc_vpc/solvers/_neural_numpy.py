"""Pure-numpy twins of :mod:`nmpc_vpc.solvers._neural_kernels` (option ``jit=False``).

Same algorithms, same state layout, same stopping rules; vectorized numpy (and
``scipy.linalg`` triangular solves) instead of compiled loops, so answers agree with
the compiled kernels up to rounding. The bounds are materialized as the rows
``Gt = [G; I; -I]`` of docs/formulation.md §7.1 here, where the kernels address them by index. Our
residuals come from :meth:`nmpc_vpc.QP.check`, as they do in the
:class:`~nmpc_vpc.solvers.Solver`. These run at Python speed (tens of microseconds per
step): they are the readable reference, and the fallback when numba is unavailable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

from ..kkt import smallest_scale
from ..qp import QP, Residuals
from . import _neural_kernels as K


@dataclass
class Problem:
    """The packed problem unpacked for numpy: QP blocks and the kept rows.

    ``gidx`` are the rows of ``G`` with finite ``h``; ``uidx`` / ``lidx`` the
    variables with a finite upper / lower bound. ``lb``, ``ub`` are full length.
    """

    qp: QP
    P: np.ndarray
    q: np.ndarray
    G: np.ndarray
    h: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    gidx: np.ndarray
    uidx: np.ndarray
    lidx: np.ndarray

    @property
    def n(self) -> int:
        return self.q.shape[0]

    @property
    def m(self) -> int:
        return self.h.shape[0]

    @property
    def pe(self) -> int:
        return self.b.shape[0]

    def rows(self) -> tuple[np.ndarray, np.ndarray]:
        """``Gt = [G_kept; I_ub; -I_lb]`` and ``ht = [h_kept; ub; -lb]`` (§7.1)."""
        eye = np.eye(self.n)
        Gt = np.vstack([self.G[self.gidx], eye[self.uidx], -eye[self.lidx]])
        ht = np.concatenate([self.h[self.gidx], self.ub[self.uidx], -self.lb[self.lidx]])
        return Gt, ht

    def check(self, out: np.ndarray) -> Residuals:
        """Our residuals (and their scales) of the point packed in
        ``out = [x | y | z | z_box]``."""
        n, m, pe = self.n, self.m, self.pe
        qp = self.qp
        return qp.check(out[:n], out[n:n + pe] if pe else None,
                        out[n + pe:n + pe + m] if m else None,
                        out[n + pe + m:] if (qp.lb is not None or qp.ub is not None) else None)[0]


def _state(buf: np.ndarray, n: int, m: int, pe: int, nv: int):
    """``(out, p, best p, scalars)`` as views of ``buf`` (the kernels' layout)."""
    no = K.out_size(n, m, pe)
    return buf[:no], buf[no:no + nv], buf[no + nv:no + 2 * nv], buf[no + 2 * nv:]


def _warm(warm: np.ndarray, n: int, m: int, pe: int) -> tuple[np.ndarray, ...]:
    """The warm start ``(x, y, z, z_box)`` (zeros if ``warm`` is empty), non-finite
    entries as zeros."""
    size = K.out_size(n, m, pe)
    w = np.zeros(size) if warm.shape[0] == 0 else warm[:size]
    w = np.where(np.isfinite(w), w, 0.0)
    return w[:n], w[n:n + pe], w[n + pe:n + pe + m], w[n + pe + m:]


def _bounded(v: np.ndarray) -> bool:
    return bool(np.all(np.abs(v) <= K.BLOWUP))


def _record(rec: np.ndarray, row: int, tau: float, err: float, res: tuple, p: np.ndarray):
    rec[row, :K.R_STATE] = (tau, err, *res)
    rec[row, K.R_STATE:] = p


def _init_scalars(sc: np.ndarray, pbest: np.ndarray, p: np.ndarray) -> None:
    sc[:] = 0.0
    sc[K.S_BEST] = np.inf
    pbest[:] = p


def _keep_best(sc, pbest, p, k, tau, err, res) -> None:
    val = max(res)
    if val < sc[K.S_BEST]:
        sc[K.S_BEST], sc[K.S_BEST_K], sc[K.S_BEST_TAU], sc[K.S_BEST_ERR] = val, k, tau, err
        sc[K.S_BEST_PRI:K.S_BEST_SIGN + 1] = res
        pbest[:] = p


def _settle(rec: np.ndarray, row: int, sc: np.ndarray, pbest: np.ndarray, p: np.ndarray,
            k: int, tau: float, err: float, res: tuple, met: bool) -> int:
    """Record, keep the best and decide whether to stop, at an evaluated state ``p``, as
    :func:`nmpc_vpc.solvers._neural_kernels.core.settle`: ``res`` are our four residuals
    (§4.3) at ``p``; ``met`` says whether they certify it (§4.4) and, for grnn, the
    projection residual is within tol (§8.1)."""
    if rec.shape[0] > 0:
        _record(rec, row, tau, err, res, p)
    _keep_best(sc, pbest, p, k, tau, err, res)
    if met:
        return K.CONVERGED
    if not math.isfinite(err):
        return K.DIVERGED
    return K.RUNNING


def gain(code: int, lambda0: float, kappa: float, exponent: float, tau: float) -> float:
    """lambda(tau), as :func:`nmpc_vpc.solvers._neural_kernels.core.gain`."""
    if code == K.GAIN_EXP:
        try:
            return lambda0 * math.exp(kappa * tau)
        except OverflowError:
            return math.inf
    if code == K.GAIN_POWER:
        return lambda0 * (tau ** exponent + exponent)
    return lambda0


def power_sigmoid(e: np.ndarray) -> np.ndarray:
    """Elementwise power-sigmoid activation (``xi = 4``, power 3)."""
    xi = K.PS_XI
    c = (1.0 + math.exp(-xi)) / (1.0 - math.exp(-xi))
    with np.errstate(over="ignore"):  # a diverging run: inf, caught by the caller
        t = np.exp(-xi * np.clip(e, -1.0, 1.0))
        return np.where(np.abs(e) >= 1.0, e ** K.PS_POWER, c * (1.0 - t) / (1.0 + t))


def activate(act: int, e: np.ndarray) -> tuple[np.ndarray, float, float]:
    """``(F(e), max_i F_i/e_i, e'F)``, as
    :func:`nmpc_vpc.solvers._neural_kernels.core.activate`."""
    if act == K.ACT_LINEAR:
        return e.copy(), 1.0, float(e @ e)
    F = power_sigmoid(e)
    c0 = (1.0 + math.exp(-K.PS_XI)) / (1.0 - math.exp(-K.PS_XI)) * K.PS_XI / 2.0
    with np.errstate(all="ignore"):
        ratio = np.where(e != 0.0, F / e, c0)
        return F, max(1.0, float(np.max(ratio, initial=1.0))), float(e @ F)


def fischer_burmeister(a: np.ndarray, b: np.ndarray, mu: float):
    """``(phi_mu(a, b), 1 / D_a, D_b)`` elementwise, without cancellation (§7.4), as
    :func:`nmpc_vpc.solvers._neural_kernels.core.fb_terms`."""
    rho = np.sqrt(a * a + b * b + 2.0 * mu)
    s = a + b
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        phi = np.where(s > 0.0, 2.0 * (a * b - mu) / (s + rho), s - rho)
        ida = np.where(a > 0.0, rho * (rho + a) / (b * b + 2.0 * mu), rho / (rho - a))
        db = np.where(b > 0.0, (a * a + 2.0 * mu) / (rho * (rho + b)), (rho - b) / rho)
    return phi, ida, db


def lu_solve(M: np.ndarray, rhs: np.ndarray, eps: float) -> np.ndarray:
    """Gaussian elimination with partial pivoting and the pivot floor of
    :func:`~nmpc_vpc.solvers._neural_kernels.core.lu_solve` (``M``, ``rhs`` are copied)."""
    M, u = M.copy(), rhs.copy()
    N = M.shape[0]
    for j in range(N):
        piv = j + int(np.argmax(np.abs(M[j:, j])))
        if piv != j:
            M[[j, piv]] = M[[piv, j]]
            u[[j, piv]] = u[[piv, j]]
        d = M[j, j]
        if not abs(d) > eps:
            d = M[j, j] = eps if not d < 0.0 else -eps
        f = M[j + 1:, j] / d
        M[j + 1:, j + 1:] -= np.outer(f, M[j, j + 1:])
        u[j + 1:] -= f * u[j]
    return solve_triangular(np.triu(M), u, lower=False, check_finite=False)


# --------------------------------------------------------------------------- vpcdnn
class VPCDNN:
    """Numpy twin of :func:`~nmpc_vpc.solvers._neural_kernels.vpcdnn.vpcdnn_run`."""

    def __init__(self, prob: Problem) -> None:
        self.prob = prob
        self.Gt, self.ht = prob.rows()
        self.eps = 1e-30 * max(1.0, float(np.max(np.abs(prob.P), initial=0.0)))

    def _eval(self, p: np.ndarray, mu: float):
        """``(e, s, 1/D_a, D_b, P d)`` at ``p`` (§7.1)."""
        pr, Gt, ht = self.prob, self.Gt, self.ht
        n, mt = pr.n, Gt.shape[0]
        d, y, w = p[:n], p[n:n + mt], p[n + mt:]
        s = ht - Gt @ d
        phi, ida, db = fischer_burmeister(y, s, mu)
        Pd = pr.P @ d
        e = np.concatenate([Pd + pr.q + Gt.T @ y + pr.A.T @ w, phi, pr.A @ d - pr.b])
        return e, s, ida, db, Pd

    def _zbox(self, p: np.ndarray) -> np.ndarray:
        pr = self.prob
        n, mg, nu = pr.n, pr.gidx.size, pr.uidx.size
        zb = np.zeros(n)
        zb[pr.uidx] += p[n + mg:n + mg + nu]
        zb[pr.lidx] -= p[n + mg + nu:n + self.Gt.shape[0]]
        return zb

    def _inline(self, p, e, s, Pd) -> tuple[float, float, float, float]:
        """Our residuals from the evaluation's quantities (the kernel's screen)."""
        pr = self.prob
        n, mg, mt = pr.n, pr.gidx.size, self.Gt.shape[0]
        d, yG, w = p[:n], p[n:n + mg], p[n + mt:]
        zb = self._zbox(p)
        lo, hi = np.minimum(zb, 0.0), np.maximum(zb, 0.0)
        flb, fub = np.isfinite(pr.lb), np.isfinite(pr.ub)
        gap = (d @ Pd + pr.q @ d + pr.h[pr.gidx] @ yG + pr.b @ w
               + pr.lb[flb] @ lo[flb] + pr.ub[fub] @ hi[fub])
        pri = max(float(np.max(-s, initial=0.0)), float(np.max(np.abs(e[n + mt:]), initial=0.0)))
        sign = max(float(np.max(-yG, initial=0.0)), float(np.max(-lo[~flb], initial=0.0)),
                   float(np.max(hi[~fub], initial=0.0)))
        return pri, float(np.max(np.abs(e[:n]), initial=0.0)), abs(float(gap)), sign

    def _unpack(self, p: np.ndarray, out: np.ndarray) -> None:
        pr = self.prob
        n, m, pe = pr.n, pr.m, pr.pe
        mg, mt = pr.gidx.size, self.Gt.shape[0]
        out[:n] = p[:n]
        out[n:n + pe] = p[n + mt:]
        z = out[n + pe:n + pe + m]
        z[:] = 0.0
        z[pr.gidx] = p[n:n + mg]
        out[n + pe + m:] = self._zbox(p)

    def _direction(self, F, ida, db, scale) -> np.ndarray:
        pr, Gt = self.prob, self.Gt
        n, pe, mt = pr.n, pr.pe, Gt.shape[0]
        r = scale * F
        M = np.zeros((n + pe, n + pe))
        M[:n, :n] = pr.P + Gt.T @ ((db * ida)[:, None] * Gt)
        M[n:, :n] = pr.A
        M[:n, n:] = pr.A.T
        rhs = np.concatenate([-r[:n] + Gt.T @ (r[n:n + mt] * ida), -r[n + mt:]])
        with np.errstate(all="ignore"):  # a diverging step is caught by the caller
            u = lu_solve(M, rhs, self.eps)
            dd = u[:n]
            dy = (-r[n:n + mt] + db * (Gt @ dd)) * ida
        return np.concatenate([dd, dy, u[n:]])

    def run(self, par, buf, warm, rec, ctl):
        k0, k1, final = int(ctl[0]), int(ctl[1]), int(ctl[2])
        pr = self.prob
        n, m, pe = pr.n, pr.m, pr.pe
        mg, nu, nl = pr.gidx.size, pr.uidx.size, pr.lidx.size
        mt = mg + nu + nl
        nv = n + mt + pe
        out, p, pbest, sc = _state(buf, n, m, pe, nv)
        tol, hstep, mu = par[K.P_TOL], par[K.P_H], par[K.P_MU]
        sure = K.SURE_MARGIN * tol * smallest_scale(pr.P, pr.q, pr.G, pr.h, pr.A, pr.b,
                                                    pr.lb, pr.ub)
        gcode, act = int(par[K.P_GAIN]), int(par[K.P_ACT])
        backtrack, adaptive = par[K.P_BACKTRACK] != 0.0, par[K.P_ADAPTIVE] != 0.0
        recording = rec.shape[0] > 0
        kbase = k0 if k0 == 0 else k0 + 1
        k = k0
        if k0 == 0:  # start at zero or at the warm start
            wx, wy, wz, wzb = _warm(warm, n, m, pe)
            p[:n] = wx
            p[n:n + mg] = wz[pr.gidx]
            p[n + mg:n + mg + nu] = np.maximum(wzb[pr.uidx], 0.0)
            p[n + mg + nu:n + mt] = np.maximum(-wzb[pr.lidx], 0.0)
            p[n + mt:] = wy
            _init_scalars(sc, pbest, p)
            sc[K.S_MU] = mu
            if warm.shape[0] != 0 and par[K.P_RESUME] != 0.0:
                sc[K.S_TAU] = K.full_step_tau(gcode, par[K.P_LAMBDA0], par[K.P_KAPPA],
                                              par[K.P_EXPONENT], hstep)
        # The first step of a warm start unsmoothed; on a stall, again from the warm
        # start as the continuation (the kernel's p0, tau0, mu0).
        floor_start = (adaptive and k0 == 0 and warm.shape[0] != 0
                       and par[K.P_RESUME] != 0.0 and par[K.P_WARM_FLOOR] != 0.0)
        restarted = False
        tau, mu_k = sc[K.S_TAU], sc[K.S_MU]
        tau0, mu0, p0 = tau, mu_k, p.copy()
        e, s, ida, db, Pd = self._eval(p, mu_k)
        evaluated_new = k0 == 0
        code = K.RUNNING
        while True:
            if evaluated_new:
                err = float(np.linalg.norm(e))
                res = self._inline(p, e, s, Pd)
                met = all(r <= sure for r in res)  # below every scale of the check
                if recording or (not met and max(res) <= tol):  # confirm
                    self._unpack(p, out)
                    checked = pr.check(out)
                    res, met = tuple(checked[:4]), checked.meets(tol)
                if adaptive and (recording or not met):  # skipped once converged
                    emax = float(np.max(np.abs(e), initial=0.0))
                    cand = K.THETA * emax * emax
                    if restarted:
                        new, restarted = mu_k, False
                    elif k == 0:
                        new = max(mu, cand)
                        if floor_start and new <= K.FLOOR_NEAR:
                            mu0, new = new, mu
                        else:
                            floor_start = False
                    elif k == 1 and floor_start:  # one unsmoothed step, then continuation
                        new = max(mu, cand)
                    else:
                        new = max(mu, min(mu_k, cand))
                    if new != mu_k:
                        mu_k = new
                        phi, ida, db = fischer_burmeister(p[n:n + mt], s, mu_k)
                        e[n:n + mt] = phi
                        err = float(np.linalg.norm(e))
                code = _settle(rec, k - kbase, sc, pbest, p, k, tau, err, res, met)
            if code != K.RUNNING or k >= k1:
                break
            F, ratio, slope = activate(act, e)
            alpha = min(hstep * gain(gcode, par[K.P_LAMBDA0], par[K.P_KAPPA],
                                     par[K.P_EXPONENT], tau), 1.0 / ratio)
            dp = self._direction(F, ida, db, alpha)
            if backtrack:
                psi0 = 0.5 * float(e @ e)
                t = 1.0
                accepted = False
                for _ in range(K.MAX_HALVINGS):
                    pt = p + t * dp
                    if _bounded(pt):
                        trial = self._eval(pt, mu_k)
                        if 0.5 * float(trial[0] @ trial[0]) <= psi0 - K.ARMIJO * t * alpha * slope:
                            accepted = True
                            break
                    t *= 0.5
                if not accepted:
                    if floor_start and sc[K.S_RESMOOTHED] == 0.0:
                        sc[K.S_RESMOOTHED] = 1.0  # again from the warm start, once
                        floor_start, restarted = False, True
                        mu_k, tau = mu0, tau0
                        p[:] = p0
                        e, s, ida, db, Pd = self._eval(p, mu_k)
                        evaluated_new = True
                        continue
                    code = K.STALLED
                    break
                p[:] = pt
                e, s, ida, db, Pd = trial
            else:
                pt = p + dp
                if not _bounded(pt):
                    code = K.DIVERGED
                    break
                p[:] = pt
                e, s, ida, db, Pd = self._eval(p, mu_k)
            k += 1
            tau += hstep
            evaluated_new = True
        sc[K.S_TAU], sc[K.S_MU] = tau, mu_k
        done = code != K.RUNNING or final != 0
        best = done and par[K.P_BEST] != 0.0 and sc[K.S_BEST_K] != k
        self._unpack(pbest if best else p, out)
        return k, code


# --------------------------------------------------------------------------- grnn
class GRNN:
    """Numpy twin of :func:`~nmpc_vpc.solvers._neural_kernels.gradient.grnn_run`."""

    def __init__(self, prob: Problem) -> None:
        self.prob = prob
        pr = prob
        self.Gk, self.hk = pr.G[pr.gidx], pr.h[pr.gidx]
        mg, pe = pr.gidx.size, pr.pe
        self.lo = np.concatenate([pr.lb, np.zeros(mg), np.full(pe, -np.inf)])
        self.hi = np.concatenate([pr.ub, np.full(mg + pe, np.inf)])

    def _F(self, z: np.ndarray) -> np.ndarray:
        """``F(z) = Ht z + qt`` (§8.1)."""
        pr = self.prob
        n, mg = pr.n, self.hk.size
        d, y, w = z[:n], z[n:n + mg], z[n + mg:]
        return np.concatenate([pr.P @ d + pr.q + self.Gk.T @ y + pr.A.T @ w,
                               self.hk - self.Gk @ d, pr.b - pr.A @ d])

    def _measures(self, z: np.ndarray, F: np.ndarray):
        pr = self.prob
        n = pr.n
        r = z - np.clip(z - F, self.lo, self.hi)
        d = z[:n]
        wv = d - F[:n]
        zb = wv - np.clip(wv, pr.lb, pr.ub)
        mg = self.hk.size
        pri = max(float(np.max(-F[n:n + mg], initial=0.0)),
                  float(np.max(np.abs(F[n + mg:]), initial=0.0)),
                  float(np.max(pr.lb - d, initial=0.0)), float(np.max(d - pr.ub, initial=0.0)))
        du = float(np.max(np.abs(r[:n]), initial=0.0))
        lbf = np.where(zb < 0.0, pr.lb, 0.0)
        ubf = np.where(zb > 0.0, pr.ub, 0.0)
        gap = abs(float(d @ (pr.P @ d) + pr.q @ d + self.hk @ z[n:n + mg] + pr.b @ z[n + mg:]
                        + lbf @ zb + ubf @ zb))
        return float(np.linalg.norm(r)), float(np.max(np.abs(r), initial=0.0)), (pri, du, gap)

    def _unpack(self, z: np.ndarray, F: np.ndarray, out: np.ndarray) -> None:
        pr = self.prob
        n, m, pe, mg = pr.n, pr.m, pr.pe, self.hk.size
        wv = z[:n] - F[:n]
        out[:n] = z[:n]
        out[n:n + pe] = z[n + mg:]
        zz = out[n + pe:n + pe + m]
        zz[:] = 0.0
        zz[pr.gidx] = z[n:n + mg]
        out[n + pe + m:] = wv - np.clip(wv, pr.lb, pr.ub)

    def run(self, par, buf, warm, rec, ctl):
        k0, k1, final = int(ctl[0]), int(ctl[1]), int(ctl[2])
        pr = self.prob
        n, m, pe, mg = pr.n, pr.m, pr.pe, self.hk.size
        nv = n + mg + pe
        out, z, zbest, sc = _state(buf, n, m, pe, nv)
        tol, hstep, beta = par[K.P_TOL], par[K.P_H], par[K.P_BETA]
        recording = rec.shape[0] > 0
        kbase = k0 if k0 == 0 else k0 + 1
        k = k0
        if k0 == 0:
            wx, wy, wz, _ = _warm(warm, n, m, pe)
            z[:n] = np.clip(wx, pr.lb, pr.ub)
            z[n:n + mg] = np.maximum(wz[pr.gidx], 0.0)
            z[n + mg:] = wy
            _init_scalars(sc, zbest, z)
        tau = sc[K.S_TAU]
        F = self._F(z)
        evaluated_new = k0 == 0
        code = K.RUNNING
        while True:
            if evaluated_new:
                err, einf, res = self._measures(z, F)
                rest = einf <= tol  # the network at rest, besides our residuals (§8.1)
                met = False
                if recording or (rest and max(res) <= tol):  # the screen passed
                    self._unpack(z, F, out)
                    checked = pr.check(out)
                    res, met = tuple(checked[:4]), rest and checked.meets(tol)
                else:
                    res = (*res, 0.0)  # dual_sign: 0 by construction
                code = _settle(rec, k - kbase, sc, zbest, z, k, tau, err, res, met)
            if code != K.RUNNING or k >= k1:
                break
            zbar = np.clip(z - beta * F, self.lo, self.hi)
            znew = np.clip(z - beta * self._F(zbar), self.lo, self.hi)
            if not _bounded(znew):
                code = K.DIVERGED
                break
            z[:] = znew
            F = self._F(z)
            k += 1
            tau += hstep
            evaluated_new = True
        sc[K.S_TAU] = tau
        src = z
        if (code != K.RUNNING or final != 0) and par[K.P_BEST] != 0.0 and sc[K.S_BEST_K] != k:
            src = zbest
            F = self._F(src)
        self._unpack(src, F, out)
        return k, code


# --------------------------------------------------------------------------- W p = l
class WNet:
    """Numpy twin of :func:`~nmpc_vpc.solvers._neural_kernels.gradient.wnet_run`."""

    def __init__(self, prob: Problem, W: np.ndarray, rhs: np.ndarray, S: np.ndarray) -> None:
        self.prob, self.W, self.rhs, self.S = prob, W, rhs, S  # rhs: l of eq. (32)

    def _unpack(self, p: np.ndarray, out: np.ndarray) -> None:
        pr = self.prob
        n, m, pe, mg = pr.n, pr.m, pr.pe, pr.gidx.size
        out[:n] = p[:n]
        out[n:n + pe] = p[n + mg:]
        z = out[n + pe:n + pe + m]
        z[:] = 0.0
        z[pr.gidx] = p[n:n + mg]
        out[n + pe + m:] = 0.0

    def run(self, par, buf, warm, rec, ctl):
        k0, k1 = int(ctl[0]), int(ctl[1])
        pr = self.prob
        n, m, pe, mg = pr.n, pr.m, pr.pe, pr.gidx.size
        N = n + mg + pe
        out, p, pbest, sc = _state(buf, n, m, pe, N)
        hstep, stall, clip = par[K.P_H], par[K.P_STALL], par[K.P_CLIP]
        gcode = int(par[K.P_GAIN])
        recording = rec.shape[0] > 0
        kbase = k0 if k0 == 0 else k0 + 1
        k = k0
        if k0 == 0:
            wx, wy, wz, _ = _warm(warm, n, m, pe)
            p[:n] = wx
            p[n:n + mg] = wz[pr.gidx]
            p[n + mg:] = wy
            _init_scalars(sc, pbest, p)
        tau = sc[K.S_TAU]
        e = self.W @ p - self.rhs
        evaluated_new = k0 == 0
        code = K.RUNNING
        stalled = False
        while True:
            if evaluated_new and recording:
                self._unpack(p, out)
                _record(rec, k - kbase, tau, float(np.linalg.norm(e)), tuple(pr.check(out)[:4]), p)
            if stalled:
                code = K.STALLED
                break
            if k >= k1:
                break
            g = hstep * gain(gcode, par[K.P_LAMBDA0], par[K.P_KAPPA], par[K.P_EXPONENT], tau)
            dp = -g * (self.S @ np.clip(e, -clip, clip))  # eq. (35) solved for p'
            pt = p + dp
            if not _bounded(pt):
                code = K.DIVERGED
                break
            stalled = (float(np.max(np.abs(dp), initial=0.0))
                       <= stall * max(1.0, float(np.max(np.abs(p), initial=0.0))))
            p[:] = pt
            e = self.W @ p - self.rhs
            k += 1
            tau += hstep
            evaluated_new = True
        sc[K.S_TAU] = tau
        self._unpack(p, out)
        return k, code
