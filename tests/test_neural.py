"""The neural-dynamic solvers (issue 3): what must hold of vpcdnn, vpcdnn-paper, grnn and
grnn-paper beyond the generic suite of ``tests/test_solvers.py``.

Everything is seeded; no test asserts a time (``benchmarks/neural_bench.py`` reports those).
"""

from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc.solvers import _neural_kernels as K
from nmpc_vpc.solvers import _neural_numpy as NP
from nmpc_vpc.solvers import backend_class
from nmpc_vpc.solvers._neural import NeuralTrace
from nmpc_vpc.testing import infeasible_qp, paper_qp, paper_qp_sequence, random_qp, unbounded_qp

NETWORKS = ["vpcdnn", "vpcdnn-paper", "grnn", "grnn-paper"]
CONVERGENT = ["vpcdnn", "grnn"]
TOL = 1e-6
# Measured worst |x - x*| over these cases: 1e-7 (vpcdnn), 1e-5 (grnn, linear convergence).
X_ATOL = 1e-4
needs_numba = pytest.mark.skipif(not K.HAVE_NUMBA, reason="numba unavailable")


def _cases() -> list[tuple]:
    """Seeded random strictly convex QPs: n <= 30, m <= 60, cond <= 1e3, some rows inactive
    (random_qp leaves half the rows slack), some with equalities, some infinite entries."""
    rng = np.random.default_rng(2024)
    out = []
    for seed in range(24):
        n = int(rng.integers(1, 31))
        m = int(rng.integers(0, 61))
        m_eq = min(int(rng.integers(0, 4)), n - 1)
        out.append((seed, n, m, m_eq, float(10 ** rng.uniform(0, 3)), bool(rng.random() < 0.7),
                    float(rng.choice([0.0, 0.3]))))
    # The corners of the stated ranges.
    out += [(1000, 30, 60, 3, 1e3, True, 0.0), (1001, 30, 60, 0, 1e3, True, 0.3),
            (1002, 30, 0, 3, 1e3, False, 0.0), (1003, 1, 1, 0, 1.0, False, 0.0)]
    return out


CASES = _cases()


def _qp(case: tuple) -> nv.QP:
    seed, n, m, m_eq, cond, bounds, inf_frac = case
    return random_qp(seed, n, m, m_eq, cond=cond, bounds=bounds, infinite_fraction=inf_frac)


def assert_agrees(res: nv.QPResult, qp: nv.QP, tol: float = TOL) -> None:
    """Solved by our residuals, and the optimum of Clarabel and of DAQP."""
    assert res.status is nv.Status.SOLVED, res
    assert res.residuals.meets(tol)
    for ref_name in ("clarabel", "daqp"):
        ref = nv.solve(qp, ref_name, tol=1e-10)
        assert ref.residuals.max <= 1e-8, ref
        assert abs(res.objective - ref.objective) <= 10 * tol * (1 + abs(ref.objective))
        np.testing.assert_allclose(res.x, ref.x, atol=X_ATOL)


def all_active_qp(n: int = 4, seed: int = 5, bounds: bool = False) -> nv.QP:
    """A QP whose n rows are all active at the optimum with positive multipliers.

    Built from its KKT point: pick ``x*`` and ``z* > 0``, set ``h = G x*`` and
    ``q = -P x* - G' z*``. Then the unconstrained minimizer ``x* + P^-1 G' z*`` violates
    the rows, and eq. (35), which reads every row as an equality, is right.
    """
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    P = Q @ np.diag(np.linspace(1.0, 3.0, n)) @ Q.T
    P = 0.5 * (P + P.T)
    G = np.eye(n) + 0.3 * rng.standard_normal((n, n))
    x_star = rng.uniform(-0.5, 0.5, n)
    z_star = rng.uniform(0.5, 2.0, n)
    lb, ub = (x_star - 5.0, x_star + 5.0) if bounds else (None, None)
    return nv.QP(P, -P @ x_star - G.T @ z_star, G, G @ x_star, lb=lb, ub=ub)


# --------------------------------------------------------------------------- agreement
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"seed{c[0]}-n{c[1]}-m{c[2]}-eq{c[3]}")
@pytest.mark.parametrize("name", CONVERGENT)
def test_random_qps_agree_with_clarabel_and_daqp(name, case):
    qp = _qp(case)
    assert_agrees(nv.solve(qp, name, tol=TOL), qp)


@pytest.mark.parametrize("name", CONVERGENT)
@pytest.mark.parametrize("make", [paper_qp, lambda: paper_qp(N=10, Nu=5)],
                         ids=["paper", "paper-N10-Nu5"])
def test_mpc_qps_agree(name, make):
    qp = make()
    assert_agrees(nv.solve(qp, name, tol=TOL), qp)


@pytest.mark.parametrize("name", CONVERGENT)
def test_mpc_sequence_agrees_stateful(name):
    s = nv.make_solver(name, tol=TOL)
    prev = None
    for qp in paper_qp_sequence(30, seed=1):
        res = s.solve(qp, warm_start=prev)
        assert_agrees(res, qp)
        assert res.warm_started == (prev is not None)
        prev = res


def test_vpcdnn_steps_on_the_paper_sequence():
    """Measured (docs/formulation.md §7.8): median 6 steps cold to 1e-6 (worst 18). Fewer warm."""
    qps = paper_qp_sequence(50, seed=0)
    cold = [nv.solve(qp, "vpcdnn").iterations for qp in qps]
    s, prev, warm = nv.make_solver("vpcdnn"), None, []
    for qp in qps:
        prev = s.solve(qp, warm_start=prev)
        warm.append(prev.iterations)
    assert np.median(cold) <= 6 and max(cold) <= 18
    assert np.median(warm[1:]) < np.median(cold)


# --------------------------------------------------------------------------- warm starts
@pytest.mark.parametrize("name", CONVERGENT)
@pytest.mark.parametrize("max_iter", [1, 2, 3, None])
def test_warm_start_never_increases_the_residual(name, max_iter):
    """The residual reached from a warm start is never above the warm start's own: a
    network that does not converge within its budget returns its best state."""
    qps = paper_qp_sequence(20, seed=2)
    s = nv.make_solver(name, tol=TOL, max_iter=max_iter)
    prev = nv.solve(qps[0], name, tol=TOL)
    for qp in qps[1:]:
        start = qp.residuals(prev.x, prev.y, prev.z, prev.z_box).max
        res = s.solve(qp, warm_start=prev)
        assert res.residuals.max <= start
        if max_iter is None:
            assert res.success
        prev = res


@pytest.mark.parametrize("name", CONVERGENT)
def test_warm_start_at_the_solution_takes_no_step(name):
    qp = paper_qp()
    first = nv.solve(qp, name, tol=TOL)
    again = nv.solve(qp, name, tol=TOL, warm_start=first)
    assert again.iterations == 0 and again.success
    assert again.residuals.max <= first.residuals.max
    # A primal-only warm start is used too (multipliers start at zero).
    assert nv.solve(qp, name, tol=TOL, warm_start=first.x).success


@pytest.mark.parametrize("name", CONVERGENT)
def test_warm_start_from_an_edited_previous_result(name):
    """The previous result's arrays are views of the workspace's last buffer (passed
    without a copy); editing them in place, as a shifted plan does, must be seen."""
    qps = paper_qp_sequence(3, seed=4)
    s = nv.make_solver(name, tol=TOL)
    prev = s.solve(qps[0])
    prev.x[:] = 0.0  # as if shifted to something else
    prev.z[:] = 0.0
    if prev.z_box is not None:
        prev.z_box[:] = 0.0
    res = s.solve(qps[1], warm_start=prev)
    zeros = nv.WarmStart(np.zeros_like(prev.x), None, np.zeros_like(prev.z),
                         None if prev.z_box is None else np.zeros_like(prev.z_box))
    given = nv.solve(qps[1], name, tol=TOL, warm_start=zeros)
    assert res.success
    assert res.iterations == given.iterations  # the edited arrays: zeros, exactly
    np.testing.assert_array_equal(res.x, given.x)


# --------------------------------------------------------------------------- paper variants
def test_vpcdnn_paper_fails_with_inactive_rows():
    for qp in (paper_qp(), random_qp(3, n=5, m_ineq=8, bounds=False)):
        res = nv.solve(qp, "vpcdnn-paper")
        assert res.status is not nv.Status.SOLVED, res
        assert res.x is not None and np.isfinite(res.x).all()
        assert not res.residuals.meets(TOL)


@pytest.mark.parametrize("bounds", [False, True], ids=["no-bounds", "inactive-bounds"])
def test_vpcdnn_paper_solves_a_qp_with_every_row_active(bounds):
    qp = all_active_qp(bounds=bounds)
    ref = nv.solve(qp, "daqp", tol=1e-10)
    np.testing.assert_allclose(qp.G @ ref.x, qp.h, atol=1e-9)  # every row active ...
    assert (ref.z > 0.1).all()  # ... with a positive multiplier
    res = nv.solve(qp, "vpcdnn-paper")
    assert res.status is nv.Status.SOLVED, res
    assert "stalled" in res.raw_status
    np.testing.assert_allclose(res.x, ref.x, atol=1e-8)
    np.testing.assert_allclose(res.z, ref.z, atol=1e-8)


def test_grnn_paper_fails_on_the_paper_qp():
    res = nv.solve(paper_qp(), "grnn-paper")
    assert res.status is not nv.Status.SOLVED and res.x is not None


def test_vpcdnn_paper_diverges_honestly_with_too_large_a_step():
    """alpha = h lambda > 2 makes explicit Euler diverge: a numerical error, no NaN."""
    res = nv.solve(all_active_qp(), "vpcdnn-paper", h=50.0, max_iter=5000)
    assert res.status is nv.Status.NUMERICAL_ERROR and "diverged" in res.raw_status
    assert np.isfinite(res.x).all()


def test_paper_gain_is_constant_in_practice():
    """§6.2: lambda = 0.1, kappa = 1e-4 with h = 1e-3 shrink the error by a
    factor 1 - 1e-4 per step: the corrected network with the paper's gain crawls."""
    res = nv.solve(paper_qp(), "vpcdnn", preset="paper", smoothing="fixed", max_iter=20,
                   record=True)
    assert res.status is nv.Status.MAX_ITER
    ratio = res.trace.error_norm[1:] / res.trace.error_norm[:-1]
    np.testing.assert_allclose(ratio, 1 - 1e-4, atol=1e-6)


# --------------------------------------------------------------------------- variants
@pytest.mark.parametrize("options", [
    {"gain": "power"}, {"gain": "power", "exponent": 1.5}, {"gain": "constant"},
    {"activation": "power-sigmoid"}, {"backtrack": False}, {"smoothing": "fixed"},
    {"lambda0": 100.0, "kappa": 1000.0}, {"h": 1e-2},
])
def test_vpcdnn_options_still_solve_the_paper_qp(options):
    qp = paper_qp()
    assert_agrees(nv.solve(qp, "vpcdnn", max_iter=200, **options), qp)


def test_preset_and_explicit_options():
    b = nv.make_solver("vpcdnn", preset="paper").new_backend()
    assert (b.settings["lambda0"], b.settings["kappa"]) == (0.1, 1e-4)
    b = nv.make_solver("vpcdnn", preset="paper", lambda0=7.0).new_backend()
    assert (b.settings["lambda0"], b.settings["kappa"]) == (7.0, 1e-4)
    b = nv.make_solver("vpcdnn").new_backend()
    assert (b.settings["lambda0"], b.settings["kappa"], b.settings["h"], b.settings["mu"]) == \
        (500.0, 300.0, 1e-3, 1e-12)
    assert b.max_iter == 50
    p = nv.make_solver("vpcdnn-paper").new_backend()
    assert (p.settings["lambda0"], p.settings["kappa"]) == (0.1, 1e-4)


# --------------------------------------------------------------------------- traces
@pytest.mark.parametrize("name", NETWORKS)
def test_trace_is_consistent_with_the_result(name):
    qp = paper_qp()
    res = nv.solve(qp, name, record=True)
    tr = res.trace
    assert isinstance(tr, NeuralTrace) and tr.solver == name
    assert len(tr) == res.iterations + 1
    np.testing.assert_array_equal(tr.step, np.arange(res.iterations + 1))
    assert tr.tau[0] == 0.0 and np.all(np.diff(tr.tau) > 0)
    last = (tr.primal[-1], tr.dual[-1], tr.gap[-1], tr.dual_sign[-1])
    assert last == tuple(res.residuals)[:4]  # the last recorded residuals are the result's
    np.testing.assert_array_equal(tr.x[-1], res.x)
    assert tr.state.shape == (len(tr), sum(size for _, size in tr.blocks))
    assert np.isfinite(tr.error_norm).all()
    # Recording (which runs in chunks) changes nothing in the answer.
    plain = nv.solve(qp, name)
    np.testing.assert_array_equal(plain.x, res.x)
    assert plain.iterations == res.iterations


@pytest.mark.parametrize("name", CONVERGENT)
def test_trace_ends_with_the_returned_best_state(name):
    """Stopped early, a corrected network may return an earlier, better state; the
    trace then repeats it as its last row."""
    qps = paper_qp_sequence(6, seed=5)
    prev = nv.solve(qps[0], name)
    for qp in qps[1:]:
        res = nv.solve(qp, name, max_iter=2, record=True, warm_start=prev)
        tr = res.trace
        assert tuple(res.residuals)[:4] == (tr.primal[-1], tr.dual[-1], tr.gap[-1],
                                        tr.dual_sign[-1])
        assert tr.residual_max[-1] == tr.residual_max.min()
        np.testing.assert_array_equal(tr.x[-1], res.x)
        prev = res


def test_trace_blocks_and_time_axis():
    res = nv.solve(random_qp(1, n=5, m_ineq=6, m_eq=2), "vpcdnn", record=True, h=2e-3)
    tr = res.trace
    assert [b for b, _ in tr.blocks] == ["d", "y_G", "y_ub", "y_lb", "y_eq"]
    np.testing.assert_allclose(tr.tau, 2e-3 * tr.step)
    np.testing.assert_array_equal(tr.block("y_eq")[-1], res.y)
    with pytest.raises(KeyError, match="y_G"):
        tr.block("nope")


# --------------------------------------------------------------------------- jit / numpy
@needs_numba
@pytest.mark.parametrize("name", NETWORKS)
@pytest.mark.parametrize("make", [paper_qp, lambda: random_qp(3, 10, 15, 2, cond=100.0),
                                  lambda: random_qp(4, 6, 8, 1, infinite_fraction=0.3),
                                  infeasible_qp],
                         ids=["paper", "random-eq", "random-inf", "infeasible"])
def test_jit_and_numpy_paths_agree(name, make):
    qp = make()
    fast = nv.solve(qp, name, max_iter=3000, jit=True)
    slow = nv.solve(qp, name, max_iter=3000, jit=False)
    assert fast.status is slow.status and fast.iterations == slow.iterations
    # Equal up to rounding. After the converging Newton step both points are accurate
    # to far below tol, and so is their difference (measured: 2e-10); so are the residuals,
    # which are rounding noise themselves by then, hence absolute comparisons.
    np.testing.assert_allclose(fast.x, slow.x, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(tuple(fast.residuals), tuple(slow.residuals), rtol=1e-6,
                               atol=1e-8)


@needs_numba
def test_jit_and_numpy_agree_stateful_with_traces():
    qps = paper_qp_sequence(5, seed=6)
    runs = []
    for jit in (True, False):
        s, prev, out = nv.make_solver("vpcdnn", jit=jit, record=True), None, []
        for qp in qps:
            prev = s.solve(qp, warm_start=prev)
            out.append(prev)
        runs.append(out)
    for a, b in zip(*runs, strict=True):
        assert a.iterations == b.iterations
        np.testing.assert_allclose(a.trace.state, b.trace.state, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(a.trace.error_norm, b.trace.error_norm, rtol=1e-6,
                                   atol=1e-10)


@needs_numba
def test_jit_compile_time_is_recorded_and_kept_out_of_solves(monkeypatch):
    nv.solve(paper_qp(), "vpcdnn")  # the first setup warms the back-end's kernel
    assert "vpcdnn_run" in K.COMPILE_SECONDS
    first = dict(K.compile_kernels())  # and the others, once each
    assert set(first) == {"vpcdnn_run", "grnn_run", "wnet_run"}
    assert all(t >= 0 for t in first.values())
    assert K.compile_kernels(["grnn_run"]) is K.COMPILE_SECONDS  # once per process
    assert K.COMPILE_SECONDS == first
    with pytest.raises(ValueError, match=r"no kernel named.*the kernels: vpcdnn_run"):
        K.compile_kernels(["vpcdnn"])

    def build_nothing(*args):  # every setup asks: once compiled, nothing is built
        raise AssertionError("compile_kernels built its warm-up problem again")

    monkeypatch.setattr(K, "vpcdnn_work", build_nothing)
    assert K.compile_kernels(["vpcdnn_run"]) is K.COMPILE_SECONDS


@needs_numba
@pytest.mark.parametrize("name, kernel", [("vpcdnn", K.vpcdnn_run), ("grnn", K.grnn_run),
                                          ("vpcdnn-paper", K.wnet_run)])
def test_the_kernels_scratch_is_the_buffers_tail_or_a_fresh_array(name, kernel):
    """Sized by the back-end, ``buf`` holds the kernel's scratch (a warm-started solve
    then allocates nothing in the compiled step); a shorter one gets fresh scratch, and
    both give the same answer."""
    from nmpc_vpc.solvers._neural_kernels.core import scratch

    n, m, pe, states, size = 3, 2, 1, 9, 17
    buf = np.zeros(K.buffer_size(n, m, pe, states, size))
    tail = scratch(buf, n, m, pe, states, size)
    assert tail.size == size and np.shares_memory(tail, buf)
    assert tail.ctypes.data + 8 * size == buf.ctypes.data + 8 * buf.size
    fresh = scratch(buf[:-1], n, m, pe, states, size)
    assert fresh.size == size and not np.shares_memory(fresh, buf)

    backend = backend_class(name)(nv.SolverOptions())
    qp = random_qp(3, n=5, m_ineq=7, m_eq=1)
    backend.setup(qp)
    full = backend.solve(None)
    ctl = np.array([0, backend.max_iter, 1], dtype=np.int64)
    short = np.empty(backend.buf_size - 1)
    k, _ = kernel(backend.data, backend.packed.ints, short, short[:0], np.zeros((0, 1)), ctl)
    assert k == full.iterations
    np.testing.assert_array_equal(short[:qp.n], full.x)


@needs_numba
def test_the_kernel_compiled_for_a_problems_sizes_gives_the_packages_answers():
    """The copy of vpcdnn's kernel with the sizes filled in (§7.9) runs the same steps
    to the same point, up to the rounding its unrolled loops reorder, cold and warm; on
    a problem of other sizes it runs nothing and says so."""
    from nmpc_vpc.solvers.vpcdnn_codegen import kernel_for, kernel_source

    qps = paper_qp_sequence(4, seed=3)
    backend = backend_class("vpcdnn")(nv.SolverOptions())
    backend.setup(qps[0])
    sizes = tuple(int(v) for v in backend.packed.ints[:6])
    sized = kernel_for(sizes)
    assert sized.SIZES == sizes and kernel_for(sizes) is sized  # once per process
    ctl = np.array([0, backend.max_iter, 1], dtype=np.int64)
    solver, prev = nv.make_solver("vpcdnn"), None
    for qp in qps:
        ref = solver.solve(qp, warm_start=prev)
        backend.setup(qp)
        warm = np.empty(0) if prev is None else np.concatenate([prev.x, prev.z, prev.z_box])
        buf = np.zeros(backend.buf_size)
        k, code = sized.vpcdnn_run(backend.data, backend.packed.ints, buf, warm,
                                   np.zeros((0, 1)), ctl)
        # (the same steps; a residual at the margin could move the stop by one)
        assert code == K.CONVERGED and abs(k - ref.iterations) <= 1, (k, ref.iterations)
        np.testing.assert_allclose(buf[:qp.n], ref.x, rtol=1e-9, atol=1e-9)
        prev = ref
    # a damaged disk cache of the copy recompiles rather than crashes (as the package's)
    assert sized.vpcdnn_run._cache._nmpc_vpc_guard

    other = backend_class("vpcdnn")(nv.SolverOptions())
    other.setup(random_qp(3, n=5, m_ineq=7, m_eq=1))
    buf = np.full(other.buf_size, 7.0)
    k, code = sized.vpcdnn_run(other.data, other.packed.ints, buf, buf[:0], np.zeros((0, 1)),
                               ctl)
    assert (k, code) == (0, K.MISFIT) and np.all(buf == 7.0)
    status, text = other.claim(code, k, False)
    assert status is nv.Status.NUMERICAL_ERROR and "other sizes" in text
    with pytest.raises(ValueError, match="six counts"):
        kernel_source((4, 8, 0))


def test_fischer_burmeister_has_no_cancellation():
    """D_a = 1 - a/rho and phi at an active row (a >> b) and an inactive one, against
    60-digit arithmetic; the naive formulas lose every digit there."""
    mu = 1e-12
    for a, b in [(1e3, 1e-9), (1e-9, 1e3), (2.0, 3e-7), (-1e-3, 5.0), (0.0, 0.0)]:
        with localcontext() as ctx:
            ctx.prec = 60
            A, B, M = Decimal(a), Decimal(b), Decimal(mu)
            rho = (A * A + B * B + 2 * M).sqrt()
            exact = [float(v) for v in (A + B - rho, 1 - A / rho, 1 - B / rho)]
        ours = [tuple(float(v[0]) for v in NP.fischer_burmeister(np.array([a]), np.array([b]),
                                                                 mu))]
        if K.HAVE_NUMBA:
            ours.append(K.fischer_burmeister(a, b, mu))
        for phi, ida, db in ours:
            assert [phi, 1.0 / ida, db] == pytest.approx(exact, rel=1e-12, abs=1e-300)
    rho = math.sqrt(1e6 + 1e-18 + 2 * mu)
    assert 1.0 - 1e3 / rho == 0.0  # the naive D_a at the active row: every digit lost


# --------------------------------------------------------------------------- options
@pytest.mark.parametrize(("name", "kwargs", "fragments"), [
    ("vpcdnn", {"lambda0": -1.0}, ["lambda0", "-1.0", "positive"]),
    ("vpcdnn", {"lambda0": float("inf")}, ["lambda0", "inf", "finite"]),
    ("vpcdnn", {"kappa": -2}, ["kappa", "-2", "nonnegative"]),
    ("vpcdnn", {"gain": "linear"}, ["gain", "'linear'", "'exp'", "'power'", "'constant'"]),
    ("vpcdnn", {"exponent": 0.0}, ["exponent", "positive"]),
    ("vpcdnn", {"h": 0.0}, ["option h = 0.0", "positive"]),
    ("vpcdnn", {"mu": 0}, ["mu", "positive"]),
    ("vpcdnn", {"activation": "relu"}, ["activation", "'relu'", "'power-sigmoid'"]),
    ("vpcdnn", {"smoothing": "none"}, ["smoothing", "'adaptive'", "'fixed'"]),
    ("vpcdnn", {"backtrack": 1}, ["backtrack", "True or False"]),
    ("vpcdnn", {"record": "yes"}, ["record", "'yes'", "True or False"]),
    ("vpcdnn", {"preset": "fast"}, ["preset", "'fast'", "'paper'"]),
    ("vpcdnn", {"jit": "no"}, ["jit", "True or False"]),
    ("vpcdnn-paper", {"clip": -1.0}, ["clip", "positive number or inf"]),
    ("vpcdnn-paper", {"h": -1.0}, ["option h", "positive"]),
    ("grnn", {"h": float("nan")}, ["option h", "nan"]),
    ("grnn-paper", {"clip": 0}, ["clip"]),
])
def test_bad_option_values_are_named(name, kwargs, fragments):
    with pytest.raises(nv.SolverOptionError) as exc:
        nv.make_solver(name, **kwargs)
    msg = str(exc.value)
    for fragment in (name, *fragments):
        assert fragment in msg, msg


@pytest.mark.parametrize("name", NETWORKS)
def test_unknown_options_list_the_legal_ones(name):
    with pytest.raises(nv.SolverOptionError) as exc:
        nv.solve(paper_qp(), name, lamda0=1.0)
    msg = str(exc.value)
    assert "lamda0" in msg and "record" in msg and "jit" in msg


@pytest.mark.parametrize("name", NETWORKS)
def test_native_options_are_documented(name):
    opts = backend_class(name).native_options()
    assert {"record", "jit", "h"} <= set(opts) and all(opts.values())


# --------------------------------------------------------------------------- failures
@pytest.mark.parametrize("name", NETWORKS)
@pytest.mark.parametrize("make", [infeasible_qp, unbounded_qp])
def test_no_nan_and_no_exception_on_bad_problems(name, make):
    for kwargs in ({"max_iter": 300}, {"max_iter": 300, "jit": False}):
        res = nv.solve(make(), name, **kwargs)
        assert res.status in (nv.Status.MAX_ITER, nv.Status.NUMERICAL_ERROR,
                              nv.Status.SOLVED_INACCURATE), res
        assert "exception" not in res.raw_status
        assert res.x is not None and np.isfinite(res.x).all()
        assert not any(math.isnan(v) for v in res.residuals)
        assert 0 <= res.iterations <= 300


@pytest.mark.parametrize("name", NETWORKS)
def test_time_limit_stops_the_network(name):
    """The clock is read between chunks of steps (the first chunk has 8): grnn, which
    needs ~1.5e5 steps on this QP, stops on the time limit; the others may finish first."""
    qp = random_qp(12, n=4, m_ineq=13, cond=123.0)
    res = nv.solve(qp, name, time_limit=1e-9, max_iter=10**6)
    if name == "grnn":
        assert res.status is nv.Status.TIME_LIMIT and "time limit" in res.raw_status
    assert res.status is not nv.Status.NUMERICAL_ERROR
    assert res.iterations < 10**6 and np.isfinite(res.x).all()


def test_time_limit_with_record_keeps_the_trace_consistent():
    res = nv.solve(random_qp(12, n=4, m_ineq=13, cond=123.0), "grnn", time_limit=1e-9,
                   record=True)
    assert res.status is nv.Status.TIME_LIMIT
    tr = res.trace
    assert tuple(res.residuals)[:4] == (tr.primal[-1], tr.dual[-1], tr.gap[-1], tr.dual_sign[-1])


def test_nan_multipliers_in_a_warm_start_are_ignored():
    qp = paper_qp()
    first = nv.solve(qp, "vpcdnn")
    bad = nv.WarmStart(first.x, None, np.full(qp.m_ineq, np.nan), first.z_box)
    res = nv.solve(qp, "vpcdnn", warm_start=bad)
    assert res.success


def test_verbose_prints_one_line(capfd):
    nv.solve(paper_qp(), "vpcdnn", verbose=True)
    out, _ = capfd.readouterr()
    assert out.startswith("vpcdnn: converged") and out.count("\n") == 1


def test_sparse_input_is_densified():
    import scipy.sparse as sp

    qp = paper_qp()
    sparse = nv.QP(sp.csc_matrix(qp.P), qp.q, sp.csc_matrix(qp.G), qp.h, lb=qp.lb, ub=qp.ub)
    a, b = nv.solve(qp, "vpcdnn"), nv.solve(sparse, "vpcdnn")
    assert b.success
    np.testing.assert_allclose(a.x, b.x, atol=1e-12)


def test_structure_change_in_the_finite_pattern_falls_back_to_setup():
    s = nv.make_solver("vpcdnn")
    qp = random_qp(2, n=4, m_ineq=5)
    assert s.solve(qp).success
    h = qp.h.copy()
    h[0] = np.inf  # same shapes, one row fewer in Gt
    res = s.solve(nv.QP(qp.P, qp.q, qp.G, h, lb=qp.lb, ub=qp.ub))
    assert res.success and res.info["workspace"] == "setup"


# --------------------------------------------------------------------------- warm smoothing
def _perturbed_twin(seed, cfg, frac):
    """A random QP, solved, and a perturbed twin warm-started from that solution (the
    review's construction: q moved by ``frac`` of its largest entry, h by 0.2 frac)."""
    rng = np.random.default_rng(seed)
    base = random_qp(rng, **cfg)
    prev = nv.solve(base, "vpcdnn")
    q = base.q + frac * np.max(np.abs(base.q)) * rng.standard_normal(base.q.size)
    h = None if base.h is None else base.h + frac * 0.2 * rng.standard_normal(
        base.h.size) * np.isfinite(base.h)
    qp = nv.QP(base.P, q, base.G, h, base.A, base.b, base.lb, base.ub)
    return qp, nv.WarmStart(prev.x, prev.y, prev.z, prev.z_box)


@pytest.mark.parametrize(("seed", "cfg"), [
    (260, dict(n=20, m_ineq=40, cond=1e5)), (272, dict(n=20, m_ineq=40, cond=1e5)),
    (497, dict(n=25, m_ineq=50, cond=1e6, infinite_fraction=0.2))])
def test_warm_smoothing_floor_solves_what_the_continuation_solves(seed, cfg):
    """These warm starts stalled at a kink after the unsmoothed first step; the run
    then starts again from the warm start as the continuation does (§7.6)."""
    qp, warm = _perturbed_twin(seed, cfg, 0.05)
    cont = nv.solve(qp, "vpcdnn", tol=TOL, warm_start=warm, warm_smoothing="continuation")
    floor = nv.solve(qp, "vpcdnn", tol=TOL, warm_start=warm)
    assert cont.success and floor.success, (cont.status, floor.status)


def test_warm_smoothing_floor_on_far_and_zero_warm_starts():
    """A warm start of zeros (far from the solution) starts the continuation, and
    solves; from a QP moved by half its q, the floor start solves every QP the
    continuation solves."""
    zeros_solved = far_cont = far_floor = 0
    for seed in range(20):
        qp = random_qp(seed, n=18, m_ineq=40, m_eq=2, cond=500.0)
        zeros = nv.WarmStart(np.zeros(qp.n), np.zeros(qp.m_eq), np.zeros(qp.m_ineq),
                             np.zeros(qp.n))
        zeros_solved += nv.solve(qp, "vpcdnn", tol=TOL, warm_start=zeros).success
        far, warm = _perturbed_twin(1000 + seed, dict(n=18, m_ineq=40, m_eq=2, cond=500.0),
                                    0.5)
        cont = nv.solve(far, "vpcdnn", tol=TOL, warm_start=warm,
                        warm_smoothing="continuation").success
        far_cont += cont
        far_floor += cont and nv.solve(far, "vpcdnn", tol=TOL, warm_start=warm).success
    assert zeros_solved == 20
    assert far_cont >= 15 and far_floor == far_cont


def test_warm_smoothing_floor_in_the_obstacles_loop():
    """The shipped obstacles scenario, where the first version of the floor start
    failed 3 QPs near t = 17 s (max_iter): every QP solved, in fewer steps than the
    continuation's."""
    floor = nv.simulate("obstacles", solver="vpcdnn", duration=20.0)
    cont = nv.simulate("obstacles", solver="vpcdnn", duration=20.0,
                       solver_options={"warm_smoothing": "continuation"})
    assert floor.success.all() and cont.success.all()
    assert floor.qp_iterations.mean() < cont.qp_iterations.mean()
