"""Shared machinery of the compiled neural-network kernels (numba, cached on disk).

The kernels (:func:`~.vpcdnn.vpcdnn_run`, :func:`~.gradient.grnn_run`,
:func:`~.gradient.wnet_run`) take the same packed arguments, built by
:mod:`nmpc_vpc.solvers._neural`, in the layouts defined here:

``data``
    ``[par | P | q | G | h | A | b | lb | ub | GT | hk | extra]`` flattened (C order),
    absent blocks empty, bounds full length with ``+-inf``. ``par`` holds the network's
    parameters at the ``P_*`` indices below; the next eight blocks are the arguments of
    ``dense_kkt``; ``GT = G[gidx]'`` (``n x mg``) and ``hk = h[gidx]`` are the kept rows,
    transposed so that the loops over rows are contiguous (and vectorize); ``extra`` is
    ``[W | l | S]`` for :func:`~.gradient.wnet_run`. One array, because every argument
    costs dispatch time (~0.15 us each) on a solve that takes a few microseconds.
``ints``
    ``[n, m, p, mg, nu, nl, gidx (mg), uidx (nu), lidx (nl)]``: sizes, then the rows of
    ``G`` with finite ``h`` and the variables with a finite upper / lower bound, i.e.
    the rows of ``Gt = [G; I; -I]`` kept by §7.1.
``buf``
    ``[x (n) | y (p) | z (m) | z_box (n) | p (nv) | best p (nv) | scalars | work]``: the
    returned point in qpsolvers' signs, the network state carried from one chunk to the
    next, and the kernel's scratch (its ``*_work`` size; :func:`buffer_size`). One
    buffer, so that a solve allocates at most once (uninitialized: the kernels write
    everything they read); the compiled step keeps one for good and allocates nothing.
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
non-finite or beyond ``BLOWUP``; the state is left at the last good point), ``MISFIT``
(a kernel compiled for other sizes than ``ints`` gives, which ran nothing).

Besides the layouts (the constants, :func:`data_views`, :func:`state_views`,
:func:`warm_views`, :func:`refill`), the pieces of a step: the gain schedule and where a
warm start resumes it (§7.2, §7.7), the activation ``F`` (§7.2), :func:`lu_solve` (§7.4);
and the bookkeeping the kernels share: finiteness and norms, :func:`settle` (trace row,
best state, stop decision), the warm starts, and :func:`unpack_rows` (a state of the rows
of ``Gt`` in qpsolvers' form).

All kernels compile with :data:`OPTIONS`: ``error_model="numpy"`` (a division by zero
gives inf, which the finiteness checks catch, instead of a per-division Python exception
check that blocks vectorization); the numerical helpers and vpcdnn's kernel add
:data:`FASTMATH` (reassociation, contraction, no signed zeros, reciprocals): never
``nnan`` / ``ninf``, so NaN and inf tests stay valid.
"""

from __future__ import annotations

import math

import numpy as np

from ...jit import HAVE_NUMBA, njit

# Return codes.
RUNNING, CONVERGED, STALLED, DIVERGED, MISFIT = 0, 1, 2, 3, 4
# Gain types, lambda(tau) (§7.2): lambda0 exp(kappa tau), lambda0 (tau^q + q), lambda0.
GAIN_EXP, GAIN_POWER, GAIN_CONSTANT = 0, 1, 2
# Activation F of the error dynamics e' = -lambda F(e).
ACT_LINEAR, ACT_POWER_SIGMOID = 0, 1
# Indices into ``par``.
(P_TOL, P_H, P_LAMBDA0, P_KAPPA, P_EXPONENT, P_MU, P_GAIN, P_ACT, P_BACKTRACK, P_ADAPTIVE,
 P_BEST, P_STALL, P_CLIP, P_BETA, P_RESUME, P_WARM_FLOOR) = range(16)
N_PAR = 16
# Indices into the scalar tail of the state.
(S_TAU, S_MU, S_BEST, S_BEST_K, S_BEST_TAU, S_BEST_ERR, S_BEST_PRI, S_BEST_DUAL, S_BEST_GAP,
 S_BEST_SIGN, S_RESMOOTHED) = range(11)
N_SCALARS = 11
# Columns of ``rec``.
R_TAU, R_ERR, R_PRI, R_DUAL, R_GAP, R_SIGN = range(6)
R_STATE = 6
I_HEAD = 6  # ints[:6] are the sizes

#: Smoothing continuation of vpcdnn: mu_k = max(mu, min(mu_{k-1}, THETA ||e_k||_inf^2)).
THETA = 0.1
#: A warm start whose continuation would begin at most here (||e_0||_inf <= 10) takes its
#: first step unsmoothed (§7.6); a farther one (a start of zeros on a QP with large q,
#: say) starts the continuation. Measured: 1e-4 to 1 gave up most of the gain on the
#: full-horizon figure 8 (9.2 to 5.3 network steps per QP against 2.3), no threshold
#: lost 1 of 200 zero warm starts to max_iter.
FLOOR_NEAR = 10.0
#: The networks' screen (§7.8) certifies by itself below this fraction of ``tol`` times
#: the check's smallest scale (``kkt.smallest_scale``): the margin covers the rounding
#: between the screen's arithmetic and the check's; between it and ``tol`` the check
#: confirms. (A check costs ~0.4 us of a 2-us warm-started solve.)
SURE_MARGIN = 0.5
#: Armijo constant and number of halvings of the optional backtracking on ||Phi||.
ARMIJO = 1e-4
MAX_HALVINGS = 30
#: A state entry beyond this counts as divergence (keeps x'Px finite in the check).
BLOWUP = 1e100
#: Power-sigmoid activation (Zhang et al.): xi and the odd power p.
PS_XI = 4.0
PS_POWER = 3

FASTMATH = {"reassoc", "contract", "nsz", "arcp"}  # no nnan / ninf: NaN and inf checks stay valid
OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}
# The layout views and the bookkeeping helpers are inlined into the kernels
# (``inline="always"``): a call passes each array as its fields and returns views through
# a tuple, and a warm-started solve of about 1.5 us made dozens of them. Measured on the
# figure 8 at N = 3 (one network step per QP): 2.26 us per solve before, 1.50 us after,
# of which the views made without ``reshape`` (:func:`matrix_view`) gave 0.28 us. An
# inlined function is compiled with its caller's flags. The layout views here and every
# view vpcdnn's kernel makes are made from their addresses (:func:`vector_view`,
# :func:`matrix_view`), not by slicing: a slice clamps its bounds and counts a reference,
# some 30-40 instructions each, and a vpcdnn solve made about fifty (docs/formulation.md
# §7.8). The gradient kernels still slice their scratch: no target is on their path.

if HAVE_NUMBA:
    from ..._native import f64_array, f64_array2, i64_array

    @njit(inline="always", **OPTIONS)
    def vector_view(v, o, n):  # pragma: no cover - compiled
        """``v[o:o + n]`` of a C-contiguous float64 array, made at once from its
        address: no bounds clamped (``0 <= o``, ``o + n <= v.size`` are the caller's), no
        reference counted. The view does not keep ``v`` alive: for arrays the caller
        holds (the kernels' arguments), or ones kept alive by :func:`hold`."""
        return f64_array(v.ctypes.data + 8 * o, n)

    @njit(inline="always", **OPTIONS)
    def index_view(v, o, n):  # pragma: no cover - compiled
        """``v[o:o + n]`` of a C-contiguous int64 array (``ints``), as
        :func:`vector_view`."""
        return i64_array(v.ctypes.data + 8 * o, n)

    @njit(inline="always", **OPTIONS)
    def matrix_view(v, o, n0, n1):  # pragma: no cover - compiled
        """``v[o:o + n0 n1]`` of a C-contiguous float64 array as an ``(n0, n1)``
        C-ordered view: made at once from its address, not by ``reshape`` (a runtime call
        of some 20-60 ns per array, which the kernels would pay at every solve for each of
        their matrices). The view does not keep ``v`` alive, as :func:`vector_view`."""
        return f64_array2(v.ctypes.data + 8 * o, n0, n1)
else:  # pragma: no cover - exercised with NMPC_VPC_NO_JIT=1
    def vector_view(v, o, n):
        """``v[o:o + n]``."""
        return v[o:o + n]

    index_view = vector_view

    def matrix_view(v, o, n0, n1):
        """``v[o:o + n0 n1]`` as an ``(n0, n1)`` C-ordered view."""
        return v[o:o + n0 * n1].reshape((n0, n1))


@njit(**OPTIONS)
def hold(v):  # pragma: no cover - compiled
    """Use ``v`` here, so that it lives until this point: numba frees an array after its
    last use, and views made from its address (:func:`vector_view`) do not count. A call,
    not inlined: numba's dead-code pass would drop an inlined read whose value is unused
    (LLVM inlines the call afterwards all the same)."""
    return v.shape[0]


def out_size(n: int, m: int, p: int) -> int:
    """Length of the ``[x | y | z | z_box]`` head of ``buf``."""
    return 2 * n + m + p


def buffer_size(n: int, m: int, p: int, nv: int, work: int) -> int:
    """Length of ``buf`` for a network of ``nv`` state entries and ``work`` scratch."""
    return out_size(n, m, p) + 2 * nv + N_SCALARS + work


# --------------------------------------------------------------------------- layouts
@njit(inline="always", **OPTIONS)
def data_views(data, n, m, p, mg):  # pragma: no cover - compiled
    """``par, P, q, G, h, A, b, lb, ub, GT, hk, extra`` as views of the packed ``data``."""
    par = vector_view(data, 0, N_PAR)
    o = N_PAR
    P = matrix_view(data, o, n, n)
    o += n * n
    q = vector_view(data, o, n)
    o += n
    G = matrix_view(data, o, m, n)
    o += m * n
    h = vector_view(data, o, m)
    o += m
    A = matrix_view(data, o, p, n)
    o += p * n
    b = vector_view(data, o, p)
    o += p
    lb = vector_view(data, o, n)
    o += n
    ub = vector_view(data, o, n)
    o += n
    GT = matrix_view(data, o, n, mg)
    o += n * mg
    hk = vector_view(data, o, mg)
    o += mg
    return (par, P, q, G, h, A, b, lb, ub, GT, hk,
            vector_view(data, o, max(data.shape[0] - o, 0)))


@njit(**OPTIONS)
def _kept_at(v, idx):  # pragma: no cover - compiled
    """Whether the finite entries of ``v`` are exactly ``v[idx]`` (``idx`` ascending)."""
    k = 0
    for i in range(v.shape[0]):
        if math.isfinite(v[i]):
            if k == idx.shape[0] or idx[k] != i:
                return False
            k += 1
    return k == idx.shape[0]


@njit(**OPTIONS)
def refill(data, ints, P, q, G, h, A, b, lb, ub):  # pragma: no cover - compiled
    """Copy a dense QP of the packed structure into ``data``, in place.

    The blocks are those of the ``data`` layout (``lb``, ``ub`` full length with
    ``+-inf``). Returns False, copying nothing, if the QP's finite entries of ``h``,
    ``ub`` and ``lb`` (the rows of ``Gt``, docs/formulation.md §7.1) differ from those
    ``ints`` was packed with: the network's rows would change. The in-place update of
    the back-end and of the compiled step's vpcdnn stage alike.
    """
    n, m, pe, mg, nu, nl = ints[0], ints[1], ints[2], ints[3], ints[4], ints[5]
    gidx = index_view(ints, I_HEAD, mg)
    if not (_kept_at(h, gidx) and _kept_at(ub, index_view(ints, I_HEAD + mg, nu))
            and _kept_at(lb, index_view(ints, I_HEAD + mg + nu, nl))):
        return False
    _, Pd, qd, Gd, hd, Ad, bd, lbd, ubd, GT, hk, _ = data_views(data, n, m, pe, mg)
    # (loops, not slice assignments: numba's broadcasting copy costs more than these
    # few entries, at every step of the compiled step)
    for i in range(n):
        for j in range(n):
            Pd[i, j] = P[i, j]
        qd[i], lbd[i], ubd[i] = q[i], lb[i], ub[i]
    for r in range(m):
        for j in range(n):
            Gd[r, j] = G[r, j]
        hd[r] = h[r]
    for r in range(pe):
        for j in range(n):
            Ad[r, j] = A[r, j]
        bd[r] = b[r]
    for r in range(mg):  # the kept rows, transposed (the loops over rows run contiguous)
        i = gidx[r]
        hk[r] = h[i]
        for j in range(n):
            GT[j, r] = G[i, j]
    return True


@njit(inline="always", **OPTIONS)
def state_views(buf, n, m, pe, nv):  # pragma: no cover - compiled
    """``(out, p, best p, scalars)`` as views of ``buf``."""
    no = 2 * n + m + pe
    return (vector_view(buf, 0, no), vector_view(buf, no, nv), vector_view(buf, no + nv, nv),
            vector_view(buf, no + 2 * nv, N_SCALARS))


@njit(inline="always", **OPTIONS)
def scratch(buf, n, m, pe, nv, size):  # pragma: no cover - compiled
    """The kernel's ``size`` entries of scratch: the tail of ``buf`` when the caller made
    room for it (:func:`buffer_size`), else a fresh array. From ``buf`` it costs nothing;
    a fresh one costs an allocation, and numba then counts references to it at every
    view and call (atomic operations): about 0.4 us of a 2-us solve, measured.
    """
    o = 2 * n + m + pe + 2 * nv + N_SCALARS
    if buf.shape[0] >= o + size:
        return buf[o:o + size]
    return np.empty(size)


@njit(inline="always", **OPTIONS)
def warm_views(warm, n, m, pe):  # pragma: no cover - compiled
    """``(x, y, z, z_box)`` of a warm start in the layout of the head of ``buf``."""
    return (vector_view(warm, 0, n), vector_view(warm, n, pe), vector_view(warm, n + pe, m),
            vector_view(warm, n + pe + m, n))


# --------------------------------------------------------------------------- FB function
@njit(fastmath=FASTMATH, **OPTIONS)
def fb_terms(a, b, mu):  # pragma: no cover - compiled
    """``(phi_mu(a, b), 1 / D_a, D_b)`` of §7.4, each without cancellation.

    ``rho = sqrt(a^2 + b^2 + 2 mu)``; ``phi = a + b - rho`` is evaluated as
    ``2 (ab - mu) / (a + b + rho)`` when ``a + b > 0``; ``D_a = 1 - a/rho`` as
    ``(b^2 + 2 mu) / (rho (rho + a))`` when ``a > 0`` (``D_b`` likewise), so that
    ``D_a`` keeps its relative accuracy at an active row (``a >> b``), where the weight
    ``D_b / D_a`` of the reduced system is large. ``D_a`` is returned inverted: the
    step only ever divides by it. Branch-free, so that a loop over rows vectorizes.
    """
    rho = math.sqrt(a * a + b * b + 2.0 * mu)
    sp = a + b
    pos = sp > 0.0
    phi = (2.0 * (a * b - mu) if pos else sp - rho) / (sp + rho if pos else 1.0)
    apos = a > 0.0
    ida = (rho * (rho + a) if apos else rho) / (b * b + 2.0 * mu if apos else rho - a)
    bpos = b > 0.0
    db = (a * a + 2.0 * mu if bpos else rho - b) / (rho * (rho + b) if bpos else rho)
    return phi, ida, db


# --------------------------------------------------------------------------- gain and step
@njit(inline="always", **OPTIONS)
def gain(code, lambda0, kappa, exponent, tau):  # pragma: no cover - compiled
    """The varying gain lambda(tau) of §7.2."""
    if code == GAIN_EXP:
        return lambda0 * math.exp(kappa * tau)
    if code == GAIN_POWER:
        return lambda0 * (tau ** exponent + exponent)
    return lambda0


@njit(**OPTIONS)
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


@njit(**OPTIONS)
def power_sigmoid(e):  # pragma: no cover - compiled
    """Power-sigmoid activation: ``e^3`` for ``|e| >= 1``, a scaled sigmoid inside."""
    if abs(e) >= 1.0:
        return e ** PS_POWER
    c = (1.0 + math.exp(-PS_XI)) / (1.0 - math.exp(-PS_XI))
    t = math.exp(-PS_XI * e)
    return c * (1.0 - t) / (1.0 + t)


@njit(inline="always", **OPTIONS)
def activate(act, e, F):  # pragma: no cover - compiled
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


@njit(inline="always", fastmath=FASTMATH, **OPTIONS)  # (in vpcdnn's reduced solve: §7.9)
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


# --------------------------------------------------------------------------- bookkeeping
@njit(inline="always", **OPTIONS)
def finite_and_bounded(v):  # pragma: no cover - compiled
    """Whether every entry of ``v`` is within ``+-BLOWUP`` (False for NaN)."""
    for i in range(v.shape[0]):
        if not abs(v[i]) <= BLOWUP:  # also catches NaN
            return False
    return True


@njit(inline="always", **OPTIONS)
def norms(v):  # pragma: no cover - compiled
    """``(||v||_2, ||v||_inf)``."""
    s = 0.0
    mx = 0.0
    for i in range(v.shape[0]):
        s += v[i] * v[i]
        mx = max(mx, abs(v[i]))
    return math.sqrt(s), mx


@njit(inline="always", **OPTIONS)
def copy_into(dst, src):  # pragma: no cover - compiled
    """``dst[i] = src[i]`` for every entry of ``dst``."""
    for i in range(dst.shape[0]):
        dst[i] = src[i]


@njit(**OPTIONS)
def record(rec, row, tau, err, pri, du, gap, sg, p):  # pragma: no cover - compiled
    """Trace row ``row`` of ``rec``: ``[tau, ||e||, primal, dual, gap, dual_sign, p]``."""
    rec[row, R_TAU] = tau
    rec[row, R_ERR] = err
    rec[row, R_PRI] = pri
    rec[row, R_DUAL] = du
    rec[row, R_GAP] = gap
    rec[row, R_SIGN] = sg
    for i in range(p.shape[0]):
        rec[row, R_STATE + i] = p[i]


@njit(inline="always", **OPTIONS)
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
        copy_into(pbest, p)


@njit(inline="always", **OPTIONS)
def settle(rec, row, sc, pbest, p, k, tau, err, pri, du, gap, sg, met):
    # pragma: no cover - compiled
    """Record, keep the best and decide whether to stop, at an evaluated state ``p``.

    ``pri, du, gap, sg`` are our residuals (§4.3) at ``p`` (step ``k``): those of
    ``dense_kkt`` where the network's screen passed or the run records, the screen's
    otherwise; ``met`` says whether they certify ``p`` (§4.4) and the network's own
    criterion besides ours holds (grnn's projection residual, §8.1). Writes trace row
    ``row`` when recording and keeps the state with the smallest largest residual
    (§7.8). Returns ``CONVERGED`` when ``met``, ``DIVERGED`` when the error norm ``err``
    is not finite, else ``RUNNING``.
    """
    if rec.shape[0] > 0:
        record(rec, row, tau, err, pri, du, gap, sg, p)
    _keep_best(sc, pbest, p, k, tau, err, pri, du, gap, sg)
    if met:
        return CONVERGED
    if not math.isfinite(err):
        return DIVERGED
    return RUNNING


@njit(inline="always", **OPTIONS)
def init_scalars(sc, pbest, p):  # pragma: no cover - compiled
    """Start-of-solve scalars (``tau = 0``, no best yet) and ``best = p``: ``buf`` is
    allocated uninitialized, so everything a kernel reads later is written here."""
    for i in range(sc.shape[0]):
        sc[i] = 0.0
    sc[S_BEST] = np.inf
    copy_into(pbest, p)


# --------------------------------------------------------------------------- warm start
@njit(inline="always", **OPTIONS)
def warm_block(dst, src):  # pragma: no cover - compiled
    """Copy a warm-start block, non-finite entries as zeros."""
    for i in range(dst.shape[0]):
        v = src[i]
        dst[i] = v if math.isfinite(v) else 0.0


@njit(inline="always", **OPTIONS)
def warm_rows(dst, src, gidx, positive):  # pragma: no cover - compiled
    """``dst = src[gidx]`` (``max(., 0)`` if ``positive``), non-finite as zeros."""
    for r in range(gidx.shape[0]):
        v = src[gidx[r]]
        if not math.isfinite(v) or (positive and v < 0.0):
            v = 0.0
        dst[r] = v


@njit(**OPTIONS)
def warm_plain(p, warm, n, m, pe, gidx, nonneg):  # pragma: no cover - compiled
    """``p = [d | y_G | y_E]`` from a warm start, zeros without one (the networks
    without bound rows: grnn and the W networks)."""
    if warm.shape[0] == 0:
        for i in range(p.shape[0]):
            p[i] = 0.0
        return
    mg = gidx.shape[0]
    wx, wy, wz, _ = warm_views(warm, n, m, pe)
    warm_block(p[:n], wx)
    warm_rows(p[n:n + mg], wz, gidx, nonneg)
    warm_block(p[n + mg:], wy)


#: No rows: the bound rows of :func:`unpack_rows` for the W networks.
NO_ROWS = np.zeros(0, dtype=np.int64)


@njit(inline="always", **OPTIONS)
def unpack_rows(p, n, m, pe, gidx, uidx, lidx, out):  # pragma: no cover - compiled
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

