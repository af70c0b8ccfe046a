"""The corrected VPCDNN on the stage-structured QP (docs/formulation.md §12.7).

:func:`solve` runs the network of §7 on an :class:`~nmpc_vpc.ocp_qp.OcpQP` as it is:
the same error map (stationarity, the smoothed Fischer-Burmeister function of every slot,
the dynamics), the same capped Euler step in network time, backtracking, smoothing
continuation, warm start and resume. Only its linear solve differs: eliminating the slot
multipliers from ``J dp = -F(e)`` leaves a Newton LQ whose slot weights are ``D_b / D_a``,
solved by the Riccati recursion of the ``"riccati"`` kernels in ``O(N (nx + nu)^3)``
instead of a dense factorization of ``O((N (nx + nu))^3)``.

This file is a template, like :mod:`nmpc_vpc.step.structured_solve`: the import marked
``@riccati`` names the riccati kernels of the QP's sizes in each copy
(:func:`nmpc_vpc.solvers.riccati_codegen.network_for`). Its imports are absolute, so that
the copy (a module outside the package) reads the same.
"""

from __future__ import annotations

import math

from nmpc_vpc.jit import njit
from nmpc_vpc.solvers._neural_kernels.core import (
    ARMIJO,
    BLOWUP,
    FLOOR_NEAR,
    MAX_HALVINGS,
    P_ADAPTIVE,
    P_BACKTRACK,
    P_EXPONENT,
    P_GAIN,
    P_H,
    P_KAPPA,
    P_LAMBDA0,
    P_MU,
    P_RESUME,
    P_TOL,
    P_WARM_FLOOR,
    THETA,
    fb_terms,
    full_step_tau,
    gain,
)
from nmpc_vpc.solvers.riccati_kernels import (  # @riccati
    NG,
    NU,
    NX,
    certified,
    checked_point,
    cholesky,
    newton_lq_step,
    shift_multipliers,
    slot_residuals,
    start_point,
)

#: Return codes (those the riccati kernels have too with their meaning): converged (our
#: check passed), out of steps, not convex (a stage's Hessian, a soft row's penalty, or a
#: Riccati pivot not positive even with capped weights), not finite (the data, or a trial
#: point without backtracking), kernels of other sizes, no step along the Newton
#: direction decreases ``||Phi||``. After NOT_CONVEX, NOT_FINITE and WRONG_SIZES there is
#: no answer (nothing is written), as from the riccati kernels.
SOLVED, MAX_ITER, NOT_CONVEX, NOT_FINITE, WRONG_SIZES, STALLED = 0, 1, 2, 3, 4, 5
#: :func:`qp_solve` takes the network's workspace (the compiled structured step's solver
#: callback makes it for this solver only).
TAKES_NETWORK = True
#: When a Riccati pivot is lost, the step is solved again with every slot's weight
#: ``D_b / D_a`` capped at this times the stationarity's scale: the weights of both sides
#: of an equality (equal bounds, ``lg = ug``) grow without bound as the smoothing ends
#: (the smoothed complementarity cannot hold on both sides), and the recursion's
#: cancellations then lose its pivots; capped, the step is an inexact Newton step.
WEIGHT_CAP = 1e8
#: A stage's Hessian counts as positive semidefinite down to this relative eigenvalue
#: (as :meth:`OcpQP.check_convexity <nmpc_vpc.ocp_qp.OcpQP.check_convexity>`).
PSD_TOL = 1e-9


@njit(cache=True, nogil=True)
def _stages_convex(Q, S, R, Zs, soft, nw, N):  # pragma: no cover - compiled
    """SOLVED if every stage's Hessian ``[Q S'; S R]`` is positive semidefinite (a
    Cholesky factorization of it shifted by ``PSD_TOL`` times its largest entry) and every
    soft row's ``Zs >= 0``: the QP's convexity, stage by stage, whose KKT points are then
    its minimizers (a network converges to a KKT point, a saddle point of a nonconvex QP
    too); else NOT_CONVEX, or NOT_FINITE for a Hessian entry that is not finite."""
    H, L = nw.hk, nw.lk
    for k in range(N + 1):
        big = 1.0
        total = 0.0  # (NaN or inf if an entry is)
        for i in range(NX):
            for j in range(NX):
                H[i, j] = Q[k, i, j]
                big = max(big, abs(Q[k, i, j]))
                total += Q[k, i, j]
        if k < N:
            for i in range(NU):
                for j in range(NU):
                    H[NX + i, NX + j] = R[k, i, j]
                    big = max(big, abs(R[k, i, j]))
                    total += R[k, i, j]
                for j in range(NX):
                    H[NX + i, j] = S[k, i, j]
                    H[j, NX + i] = S[k, i, j]
                    big = max(big, abs(S[k, i, j]))
                    total += S[k, i, j]
        if not math.isfinite(total):
            return NOT_FINITE
        if k < N:  # (each call with a size known to the compiler)
            for i in range(NX + NU):
                H[i, i] += PSD_TOL * big
            if not cholesky(H, L, NX + NU):
                return NOT_CONVEX
        else:
            for i in range(NX):
                H[i, i] += PSD_TOL * big
            if not cholesky(H, L, NX):
                return NOT_CONVEX
        for i in range(NG):
            if soft[k, i] and not Zs[k, i] >= 0.0:
                return NOT_FINITE if math.isnan(Zs[k, i]) else NOT_CONVEX
    return SOLVED


@njit(cache=True, nogil=True)
def _fb_slots(ws, nw, mu):  # pragma: no cover - compiled
    """``phi_mu(lam_j, s_j)``, ``1 / D_a``, ``D_b`` of every slot (``s_j = b_j - a_j'v =
    -r_p``, as :func:`slot_residuals` left it with ``t = 0``); returns the sum of the
    squares of ``phi`` and its largest magnitude."""
    act, lam, rp = ws.act, ws.lam, ws.rp
    phi, ida, db = nw.phi, nw.ida, nw.db
    sq = mx = 0.0
    for j in range(act.shape[0]):
        if act[j] > 0.0:
            f, a, d = fb_terms(lam[j], -rp[j], mu)
            phi[j], ida[j], db[j] = f, a, d
            sq += f * f
            mx = max(mx, abs(f))
        else:
            phi[j], ida[j], db[j] = 0.0, 1.0, 0.0
    return sq, mx


@njit(cache=True, nogil=True)
def _evaluate(A, B, b, Q, S, R, q, r, C, D, Zs, zs, ws, fix0, N):  # pragma: no cover - compiled
    """The smooth parts of the error at the point in ``ws`` (stationarity and dynamics,
    which do not depend on the smoothing): ``(their sum of squares, largest magnitude,
    max stationarity, its scale, max dynamics defect)``; ``ws.rp`` then holds every
    slot's ``a'v - b``."""
    _, e_max, rd_max, _, _, dscale, rd_sq = slot_residuals(
        A, B, b, Q, S, R, q, r, C, D, Zs, zs, ws.x, ws.u, ws.y, ws.sv, ws.zero, ws.lam,
        ws.act, ws.bnd, ws.rp, ws.e, ws.fx, ws.fu, ws.gv, ws.z0, fix0, N)
    e_sq = 0.0
    for k in range(N):
        for i in range(NX):
            e_sq += ws.e[k, i] * ws.e[k, i]
    return rd_sq + e_sq, max(rd_max, e_max), rd_max, dscale, e_max


@njit(cache=True, nogil=True)
def _screen(ws, rd_max, dscale, e_max):  # pragma: no cover - compiled
    """A cheap stand-in for our check (§4.3) from what :func:`_evaluate` computed: the
    largest of the slots' violation, the multipliers' wrong sign, the dynamics defect,
    and the stationarity and the complementarity sum (the duality gap at a stationary
    point) relative to the stationarity's scale, as our check scales them. Convergence is
    confirmed by the check itself (an absolute complementarity test here was stricter
    than it: the network's smoothing leaves ``lam_j s_j = mu`` per slot, a sum of some
    ``1e-10``, and at ``tol = 1e-9`` it ran on to its line search's end)."""
    act, lam, rp = ws.act, ws.lam, ws.rp
    viol = sign = comp = 0.0
    for j in range(act.shape[0]):
        if act[j] > 0.0:
            viol = max(viol, rp[j])
            sign = max(sign, -lam[j])
            comp += abs(lam[j] * rp[j])
    return max(viol, sign, e_max, rd_max / dscale, comp / dscale)


@njit(cache=True, nogil=True)
def _copy_point(x, u, sv, y, lam, x2, u2, sv2, y2, lam2):  # pragma: no cover - compiled
    """``(x2, u2, sv2, y2, lam2) <- (x, u, sv, y, lam)``."""
    x2[:, :] = x
    u2[:, :] = u
    sv2[:, :, :] = sv
    y2[:, :] = y
    lam2[:] = lam


@njit(cache=True, nogil=True)
def _trial(ws, nw, step, N):  # pragma: no cover - compiled
    """The point ``p + step dp`` into ``ws`` from the accepted point ``p`` in ``nw`` and
    the direction in ``ws`` (dynamics multipliers: ``ynew - y`` is their step); False if
    it is not finite or beyond :data:`BLOWUP`."""
    big = 0.0
    for k in range(N + 1):
        for i in range(NX):
            ws.x[k, i] = nw.x[k, i] + step * ws.dx[k, i]
            big = max(big, abs(ws.x[k, i]))
        for i in range(NG):
            for side in range(2):
                ws.sv[k, i, side] = nw.sv[k, i, side] + step * ws.dsv[k, i, side]
                big = max(big, abs(ws.sv[k, i, side]))
    for k in range(N):
        for i in range(NU):
            ws.u[k, i] = nw.u[k, i] + step * ws.du[k, i]
            big = max(big, abs(ws.u[k, i]))
        for i in range(NX):
            ws.y[k, i] = nw.y[k, i] + step * (ws.ynew[k, i] - nw.y[k, i])
            big = max(big, abs(ws.y[k, i]))
    for j in range(ws.lam.shape[0]):
        ws.lam[j] = nw.lam[j] + step * nw.dlam[j]
        big = max(big, abs(ws.lam[j]))
    return big <= BLOWUP  # False for NaN too


@njit(cache=True, nogil=True)
def _start_multipliers(ws, nw):  # pragma: no cover - compiled
    """The start's multipliers into the point."""
    ws.y[:, :] = nw.y_start
    ws.lam[:] = nw.lam_start


@njit(cache=True, nogil=True)
def _restart(lbx, ubx, lbu, ubu, lg, ug, soft, ws, nw, N):  # pragma: no cover - compiled
    """Back to the start: the origin (the plan) and the start's multipliers."""
    fix0 = start_point(lbx, ubx, lbu, ubu, lg, ug, soft, ws, N)
    _start_multipliers(ws, nw)
    return fix0


@njit(cache=True, nogil=True)
def solve(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs, ws, nw,
          par, max_iter, warm, shift, xi, ui, sli, sui, v, y, z, zb, kkt
          ):  # pragma: no cover - compiled
    """The network (§7 on the structure, §12.7) on the OcpQP given by its arrays.

    ``ws`` and ``nw`` are the riccati and network workspaces
    (:func:`~nmpc_vpc.solvers.riccati_workspace.workspace`, ``network_workspace``);
    ``par`` holds the options at the ``P_*`` indices of the dense network. The start is
    the origin (for an RTI step, the shifted plan) with the multipliers in ``ws`` if
    ``warm`` (shifted one stage first if ``shift``), zero otherwise; a warm start resumes
    the gain schedule where the step is full (``resume``). The point returned, the
    converged one or else the best seen, is written as :meth:`OcpQP.to_qp`'s vectors
    ``v, y, z, zb`` (layout ``xi, ui, sli, sui``) with our check of it in ``kkt``.

    Returns ``(code, steps, mu)``: one of the codes above, the network steps taken, the
    smoothing reached.
    """
    N = A.shape[0]
    for i in range(9):
        kkt[i] = math.inf if i < 4 else (math.nan if i == 4 else 1.0)
    if A.shape[1] != NX or B.shape[2] != NU or C.shape[1] != NG:
        return WRONG_SIZES, 0, 0.0
    convex = _stages_convex(Q, S, R, Zs, soft, nw, N)
    if convex != SOLVED:
        return convex, 0, 0.0
    tol, h, mu = par[P_TOL], par[P_H], par[P_MU]
    gcode, lam0, kappa, expo = int(par[P_GAIN]), par[P_LAMBDA0], par[P_KAPPA], par[P_EXPONENT]
    backtrack, adaptive = par[P_BACKTRACK] != 0.0, par[P_ADAPTIVE] != 0.0
    resume = warm and par[P_RESUME] != 0.0
    # the start: the plan, with the last solve's multipliers (shifted) or zeros
    if warm and shift:
        shift_multipliers(ws.lam, N)
        for k in range(N - 1):
            for i in range(NX):
                ws.y[k, i] = ws.y[k + 1, i]
    for k in range(N):
        for i in range(NX):
            nw.y_start[k, i] = ws.y[k, i] if warm else 0.0
    fix0 = start_point(lbx, ubx, lbu, ubu, lg, ug, soft, ws, N)  # also which slots exist
    act = ws.act
    for j in range(act.shape[0]):
        nw.lam_start[j] = max(ws.lam[j], 0.0) * act[j] if warm else 0.0
    _start_multipliers(ws, nw)
    tau = tau0 = full_step_tau(gcode, lam0, kappa, expo, h) if resume else 0.0
    # A warm start near the solution takes its first step unsmoothed (§7.6), and starts
    # again as the continuation (once) should the line search fail on the way.
    floor = adaptive and resume and par[P_WARM_FLOOR] != 0.0
    smooth_sq, lin_max, rd_max, dscale, e_max = _evaluate(A, B, b, Q, S, R, q, r, C, D, Zs,
                                                          zs, ws, fix0, N)
    mu_k = mu0 = mu
    phi_sq, phi_max = _fb_slots(ws, nw, mu_k)
    if adaptive:
        new = max(mu, THETA * max(lin_max, phi_max) ** 2)
        mu0 = new
        # Near is read on the slots' complementarity alone: the plan's shift leaves a
        # stationarity residual at the horizon's end (the terminal stage's multipliers
        # moved one stage), which one Newton step removes whatever the smoothing.
        if floor and max(mu, THETA * phi_max ** 2) <= FLOOR_NEAR:
            new = mu
        else:
            floor = False
        if new != mu_k:
            mu_k = new
            phi_sq, phi_max = _fb_slots(ws, nw, mu_k)
    psi = 0.5 * (smooth_sq + phi_sq)
    if not math.isfinite(psi):
        return NOT_FINITE, 0, mu_k
    best = math.inf
    k = 0
    code = MAX_ITER
    while True:
        score = _screen(ws, rd_max, dscale, e_max)
        if score <= tol:  # the screen passed: our check decides
            res = checked_point(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug,
                                soft, Zs, zs, ws, xi, ui, sli, sui, v, y, z, zb)
            if certified(res, tol):
                for i in range(9):
                    kkt[i] = res[i]
                return SOLVED, k, mu_k
        if score < best:
            best = score
            _copy_point(ws.x, ws.u, ws.sv, ws.y, ws.lam, nw.x_best, nw.u_best, nw.sv_best,
                        nw.y_best, nw.lam_best)
        if k >= max_iter:
            break
        # Euler step in tau with the capped gain (§7.3): J dp = -alpha F(e), F linear.
        # Its slot rows give dlam = (D_b a'dv - phi) / D_a: a Newton LQ with the weights
        # D_b / D_a and the new multipliers' constant part lam - phi / D_a (§12.7).
        alpha = min(1.0, h * gain(gcode, lam0, kappa, expo, tau))
        for j in range(act.shape[0]):
            ws.sig[j] = nw.db[j] * nw.ida[j]
            ws.w[j] = ws.lam[j] - nw.phi[j] * nw.ida[j]
        if not newton_lq_step(A, B, Q, S, R, C, D, Zs, zs, ws, fix0, N):
            cap = WEIGHT_CAP * dscale
            for j in range(act.shape[0]):
                ws.sig[j] = min(ws.sig[j], cap)
            if not newton_lq_step(A, B, Q, S, R, C, D, Zs, zs, ws, fix0, N):
                return NOT_CONVEX, k, mu_k
        # the new multipliers the LQ's stationarity holds with: sigma a'dv + w (with the
        # weights uncapped, the slot rows' dlam = (D_b a'dv - phi) / D_a)
        for j in range(act.shape[0]):
            nw.dlam[j] = ws.sig[j] * ws.d[j] + ws.w[j] - ws.lam[j] if act[j] > 0.0 else 0.0
        _copy_point(ws.x, ws.u, ws.sv, ws.y, ws.lam, nw.x, nw.u, nw.sv, nw.y, nw.lam)
        psi0 = psi
        t = 1.0
        accepted = diverged = False
        for _ in range(MAX_HALVINGS):
            if _trial(ws, nw, t * alpha, N):
                smooth_sq, lin_max, rd_max, dscale, e_max = _evaluate(
                    A, B, b, Q, S, R, q, r, C, D, Zs, zs, ws, fix0, N)
                phi_sq, phi_max = _fb_slots(ws, nw, mu_k)
                psi = 0.5 * (smooth_sq + phi_sq)
                # Armijo on 1/2 ||Phi||^2, whose slope along the step is -alpha ||Phi||^2
                if not backtrack or psi <= psi0 - ARMIJO * t * alpha * 2.0 * psi0:
                    accepted = True
                    break
            elif not backtrack:
                diverged = True
                break
            t *= 0.5
        if not accepted:
            if floor and not diverged:  # start again, as the continuation would have
                floor = False
                fix0 = _restart(lbx, ubx, lbu, ubu, lg, ug, soft, ws, nw, N)
                tau, mu_k = tau0, mu0
                smooth_sq, lin_max, rd_max, dscale, e_max = _evaluate(
                    A, B, b, Q, S, R, q, r, C, D, Zs, zs, ws, fix0, N)
                phi_sq, phi_max = _fb_slots(ws, nw, mu_k)
                psi = 0.5 * (smooth_sq + phi_sq)
                continue
            if diverged:
                return NOT_FINITE, k, mu_k
            code = STALLED
            break
        k += 1
        tau += h
        if adaptive:  # the smoothing continuation, at the point just reached (§7.6)
            cand = THETA * max(lin_max, phi_max) ** 2
            new = max(mu, cand) if (k == 1 and floor) else max(mu, min(mu_k, cand))
            if new != mu_k:
                mu_k = new
                phi_sq, phi_max = _fb_slots(ws, nw, mu_k)
                psi = 0.5 * (smooth_sq + phi_sq)
    # not converged: the best point seen, judged by our check
    _copy_point(nw.x_best, nw.u_best, nw.sv_best, nw.y_best, nw.lam_best, ws.x, ws.u, ws.sv,
                ws.y, ws.lam)
    _evaluate(A, B, b, Q, S, R, q, r, C, D, Zs, zs, ws, fix0, N)  # x0's bound multiplier
    res = checked_point(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs,
                        ws, xi, ui, sli, sui, v, y, z, zb)
    for i in range(9):
        kkt[i] = res[i]
    return code, k, mu_k


@njit(cache=True, nogil=True, inline="always")
def qp_solve(qp, ws, nw, npar, tol, max_iter, alm_steps, rho, shift, warm, xi, ui, sli, sui,
             v, y, z, zb, kkt):  # pragma: no cover - compiled
    """:func:`solve` called as the compiled structured step calls a QP solver
    (:func:`nmpc_vpc.solvers.riccati_kernels.qp_solve`'s arguments and results, inlined
    as that one is; ``tol``, ``alm_steps`` and ``rho`` are the ALM's and unused: the
    tolerance is ``npar``'s).

    Returns ``(code, -1, network steps, -1, 0.0, mu)``.
    """
    A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft, Zs, zs = qp
    code, steps, mu = solve(A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug, soft,
                            Zs, zs, ws, nw, npar, max_iter, warm, shift, xi, ui, sli, sui,
                            v, y, z, zb, kkt)
    return code, -1, steps, -1, 0.0, mu
