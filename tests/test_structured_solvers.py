"""The solvers of stage-structured QPs (docs/formulation.md §12.2), one suite for each.

Each test runs for every solver whose ``SolverInfo.structured`` is set (``"riccati"``,
and ``"vpcdnn"``, whose network steps are Riccati recursions on an OcpQP, §12.7), and for
the Riccati solver's methods apart, on :class:`~nmpc_vpc.ocp_qp.OcpQP` s; the reference
is Clarabel on the same QP assembled sparse. Sizes are few on purpose: the Riccati kernels
are compiled per (nx, nu, ng) (§12.2).
"""

from __future__ import annotations

import importlib.util
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_ocp import random_ocp_qp

import nmpc_vpc as nv
from nmpc_vpc import sized
from nmpc_vpc.errors import ModelError, SolverOptionError
from nmpc_vpc.solvers import riccati_kernels as kern
from nmpc_vpc.solvers.riccati import RiccatiBackend
from nmpc_vpc.solvers.riccati_codegen import kernel_source, kernels_for, ocp_kkt_source
from nmpc_vpc.solvers.riccati_unrolled import unrolls

STRUCTURED = [s for s in nv.available_solvers() if nv.solver_info(s).structured]
#: (solver, native options): each structured solver, and the Riccati methods apart.
CASES = [(s, {}) for s in STRUCTURED] + [("riccati", {"method": "ipm"})]
IDS = [f"{s}-{o.get('method', 'default')}" for s, o in CASES]
NX, NU, NG = 3, 2, 2


def test_the_riccati_solver_is_registered_as_structured():
    info = nv.solver_info("riccati")
    assert "riccati" in STRUCTURED and info.structured and info.duals
    assert info.structured_only  # a general QP is refused
    assert not info.detects_infeasibility  # it says max_iter, our verdict says the rest
    net = nv.solver_info("vpcdnn")  # both: a dense QP packed, an OcpQP on its stages
    assert "vpcdnn" in STRUCTURED and net.dense and not net.structured_only


@pytest.mark.parametrize(("solver", "opts"), CASES, ids=IDS)
@pytest.mark.parametrize("seed", range(8))
def test_random_ocp_qps_have_the_reference_solution(solver, opts, seed):
    rng = np.random.default_rng(seed)
    N = int(rng.integers(1, 9))
    o = random_ocp_qp(rng, N, NX, NU, NG)
    ref = nv.solve(o, "clarabel", tol=1e-9)
    res = nv.solve(o, solver, tol=1e-9, **opts)
    if not ref.success:  # infeasible draws: never "solved" (our verdict)
        assert not res.success
        return
    assert res.success, (res.status, res.raw_status, res.info)
    assert res.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-7)
    np.testing.assert_allclose(res.x, ref.x, atol=1e-4)
    # the multipliers are in to_qp's conventions: our check of the assembled QP agrees
    want, _ = o.to_qp().check(res.x, res.y, res.z, res.z_box)
    assert want.meets(1e-9)


@pytest.mark.parametrize(("solver", "opts"), CASES, ids=IDS)
def test_a_free_initial_state_and_one_sided_soft_rows(solver, opts):
    """x0 with bounds but not fixed; soft rows with one infinite side (its slack has no
    row) and a negative linear penalty (the slack's own minimizer is positive)."""
    rng = np.random.default_rng(3)
    o = random_ocp_qp(rng, 5, NX, NU, NG)
    o.lbx[0], o.ubx[0] = -3.0, 3.0
    o.lg[:, 0], o.ug[:, 0] = -1.0, np.inf
    o.soft[:, 0] = True
    o.zs[:, 0] = -0.5
    o.lg[:, 1], o.ug[:, 1] = -5.0, 5.0
    ref = nv.solve(o, "clarabel", tol=1e-9)
    res = nv.solve(o, solver, tol=1e-9, **opts)
    assert ref.success and res.success, (res.status, res.raw_status)
    assert res.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-7)


@pytest.mark.parametrize(("solver", "opts"), CASES, ids=IDS)
def test_an_infeasible_ocp_qp_is_never_solved(solver, opts, capfd):
    o = random_ocp_qp(np.random.default_rng(0), 4, NX, NU, NG)
    o.lg[2, 0], o.ug[2, 0], o.soft[2, 0] = 1.0, 2.0, False
    o.C[2, 0], o.D[2, 0] = 0.0, 0.0  # 1 <= 0 <= 2: no point
    res = nv.solve(o, solver, max_iter=30, **opts)
    assert not res.success and res.status is not nv.Status.SOLVED_INACCURATE
    assert res.solve_time > 0.0 and res.check_time >= 0.0  # timings always recorded
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # quiet


@pytest.mark.parametrize(("solver", "opts"), CASES, ids=IDS)
def test_a_non_convex_stage_is_refused(solver, opts):
    o = random_ocp_qp(np.random.default_rng(1), 3, NX, NU, NG)
    o.R[1] = -np.eye(NU)
    with pytest.raises(nv.NotConvexError, match="OcpQP stage 1"):
        o.check_convexity()
    res = nv.solve(o, solver, **opts)
    assert not res.success


def test_a_structured_solver_refuses_a_dense_qp():
    qp = nv.QP(np.eye(2), np.ones(2))
    with pytest.raises(ModelError, match="solves stage-structured QPs"):
        nv.solve(qp, "riccati")


@pytest.mark.parametrize(("option", "value"), [("method", "newton"), ("dual_start", "warm"),
                                               ("rho", -1.0), ("speed", 1)])
def test_riccati_options_list_their_legal_values(option, value):
    with pytest.raises(SolverOptionError, match=option):
        nv.make_solver("riccati", **{option: value})


def test_the_alm_hands_a_hard_qp_to_the_ipm():
    """A start far from the solution (many coupled bounds switching): the line search
    cuts the first inner problem's step, so the ALM hands the QP to the IPM at once rather
    than spend its Newton steps finding the active set (§12.2), and says so."""
    o = random_ocp_qp(np.random.default_rng(5), 8, NX, NU, NG)
    o.lbu[:], o.ubu[:] = -0.05, 0.05
    o.b[:] *= 20.0
    o.lbx[1:], o.ubx[1:] = -np.inf, np.inf
    o.lg[:], o.ug[:] = -np.inf, np.inf
    ref = nv.solve(o, "clarabel", tol=1e-9)
    solver = nv.make_solver("riccati", tol=1e-9)
    solver.new_backend()
    res = solver.solve(o)
    assert ref.success and res.success
    assert res.info["method"] == "alm+ipm" and res.info["alm"].startswith("handed to the IPM")
    assert res.info["newton_steps"] < RiccatiBackend.ALM_STEPS  # before its budget ran out
    assert res.objective == pytest.approx(ref.objective, rel=1e-6)


def _hard_qp():
    """A QP whose start is far from its solution: the ALM hands it over (test above)."""
    o = random_ocp_qp(np.random.default_rng(5), 8, NX, NU, NG)
    o.lbu[:], o.ubu[:] = -0.05, 0.05
    o.b[:] *= 20.0
    o.lbx[1:], o.ubx[1:] = -np.inf, np.inf
    o.lg[:], o.ug[:] = -np.inf, np.inf
    return o


def test_the_alm_backs_off_and_an_ipm_answer_whose_active_set_held_calls_it_back():
    """From the second hand-over in a row the next QPs go to the IPM alone; once an IPM
    answer to a skipped QP has the last one's active slots, the ALM takes the next QP,
    before its back-off would have ended (§12.2). If it then fails all the same, that test
    is not trusted again until the ALM succeeds: the back-off alone counts."""
    hard, easy = _hard_qp(), _hard_qp()
    easy.lbu[:], easy.ubu[:] = -1e3, 1e3  # no bound active: the ALM's at once
    solver = nv.make_solver("riccati", tol=1e-9)
    res = [solver.solve(qp, same_horizon=i > 0)
           for i, qp in enumerate([hard, hard, hard, hard, hard, easy])]
    # (the ALM hands the hard QP over whatever its multipliers: its start is far away)
    # hand-over, hand-over (skip 1), skipped, hand-over (skip 2), skipped and called back
    assert [r.info["method"] for r in res] == ["alm+ipm", "alm+ipm", "ipm", "alm+ipm",
                                               "ipm", "alm"]
    assert res[2].info["alm"].startswith("backed off") and "newton_steps" not in res[2].info
    assert all(r.success for r in res)
    for r in res[:5]:
        assert r.objective == pytest.approx(res[0].objective, rel=1e-7)
    again = [solver.solve(hard, same_horizon=True).info["method"] for _ in range(11)]
    # as above, but the call fails: distrusted, four skipped (not called back at once)
    assert again == ["alm+ipm", "alm+ipm", "ipm", "alm+ipm", "ipm", "alm+ipm",
                     *["ipm"] * 4, "alm+ipm"]


def test_the_active_set_test_compares_only_the_qps_own_slots():
    """A state bound active at every stage (x0 fixed, so stage 0's are no slots): the
    next IPM answer has the shifted active set, and the test says so, although the shift
    moves stage 1's active bound into stage 0's place (§12.2)."""
    from nmpc_vpc.ocp_qp import OcpQP

    N = 6
    o = OcpQP.zeros(N, NX, NU, NG)
    o.A[:] = np.eye(NX)
    o.B[:, 0, 0] = o.B[:, 1, 1] = 1.0
    o.Q[:] = np.eye(NX)
    o.q[:, 0] = -10.0  # pulls x[0] to 10, against its bound 1
    o.R[:] = np.eye(NU)
    o.lbx[0] = o.ubx[0] = [1.0, 0.0, 0.0][:NX]
    o.ubx[1:, 0] = 1.0
    mod = kernels_for(NX, NU, NG)
    ws = mod.workspace(N, NX, NU, NG)
    lay = o.layout()
    n = int(lay["n"])
    out = (lay["x"], lay["u"], lay["sl"], lay["su"], np.empty(n), np.empty(N * NX),
           np.empty(o.m_ineq), np.empty(n), np.empty(9))
    data = (o.A, o.B, o.b, o.Q, o.S, o.R, o.q, o.r, o.lbx, o.ubx, o.lbu, o.ubu, o.C, o.D,
            o.lg, o.ug, o.soft, o.Zs, o.zs)
    ws.alm[0] = ws.alm[1] = 3.0  # backing off: the next QPs go to the IPM alone
    first = mod.solve(*data, ws, 1e-9, 50, 8, 1e6, False, True, *out)
    assert first[0] == kern.SOLVED and first[1] == kern.SKIPPED and ws.alm[0] == 2.0
    second = mod.solve(*data, ws, 1e-9, 50, 8, 1e6, True, True, *out)  # a shifted horizon
    assert second[0] == kern.SOLVED and second[1] == kern.SKIPPED
    assert ws.alm[0] == 0.0 and ws.alm[3] == 1.0  # held: the ALM is called back


def test_the_alm_back_off_doubles_up_to_its_cap():
    """With multipliers that always start at zero the ALM hands every QP over (and the
    active-set test has nothing to compare); from the second hand-over in a row it skips
    1, 2, 4, 8, 8, ... QPs (``ALM_BACKOFF_MAX``), and the IPM solves them."""
    o = _hard_qp()
    solver = nv.make_solver("riccati", tol=1e-9, dual_start="zero")
    tried = []
    for i in range(39):
        res = solver.solve(o)
        assert res.success
        if res.info["method"] != "ipm":
            tried.append(i)
    assert kern.ALM_BACKOFF_MAX == 8
    assert tried == [0, 1, 3, 6, 11, 20, 29, 38]
    solver.reset()  # a fresh workspace: the ALM is tried again
    assert solver.solve(o).info["method"] == "alm+ipm"


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2 if hasattr(os, "sched_getaffinity")
                    else (os.cpu_count() or 1) < 2, reason="one core: no helper process")
def test_the_first_compilation_shares_the_alm_with_a_helper_process(tmp_path, monkeypatch):
    """On the first use of sizes the ALM is compiled by a helper process while this one
    compiles the IPM; the kernels then load the helper's machine code from numba's cache
    (so the helper compiled what solve calls, types and all), and once they are compiled
    here no helper is started again (docs/formulation.md §12.6)."""
    from nmpc_vpc.solvers import riccati_codegen

    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path))
    monkeypatch.setattr(riccati_codegen, "_loaded", {})
    helpers = []

    def watched(*args):
        helpers.append(sized.compile_aside(*args))
        return helpers[-1]

    monkeypatch.setattr(riccati_codegen, "compile_aside", watched)
    mod = kernels_for(1, 1, 0)
    assert len(helpers) == 1 and helpers[0] is not None and helpers[0].returncode == 0
    stats = mod.solve_alm.stats
    assert sum(stats.cache_hits.values()) == 1 and not stats.cache_misses
    assert sum(mod.solve_ipm.stats.cache_misses.values()) == 1  # compiled here
    assert sized.compile_aside([mod], "solve_alm", ()) is None  # built: no helper


def test_a_compilation_helper_that_fails_or_overruns_costs_only_time(tmp_path, monkeypatch):
    """A helper whose function does not exist, or that takes too long, ends (the caller
    then compiles what it would have); on one core none is started."""
    src = tmp_path / "nap_copy.py"
    src.write_text("import time\n\n\ndef nap(seconds):\n    time.sleep(seconds)\n")
    spec = importlib.util.spec_from_file_location("nap_copy", src)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(sized, "_usable_cores", lambda: 2)
    stopped = sized.compile_aside([module], "nap", (60.0,))
    sized.join_aside(stopped, stop=True)  # the caller's compilation failed: ended at once
    assert stopped.returncode not in (None, 0)
    failed = sized.compile_aside([module], "missing", ())
    sized.join_aside(failed)
    assert failed.returncode not in (None, 0)
    monkeypatch.setattr(sized, "ASIDE_TIMEOUT", 0.5)
    slow = sized.compile_aside([module], "nap", (60.0,))
    t0 = time.perf_counter()
    sized.join_aside(slow)
    assert time.perf_counter() - t0 < 30.0 and slow.returncode not in (None, 0)
    sized.join_aside(None)  # none started: nothing to wait for
    monkeypatch.setattr(sys, "frozen", True, raising=False)  # no interpreter to start
    assert sized.compile_aside([module], "nap", (0.0,)) is None
    monkeypatch.delattr(sys, "frozen")
    monkeypatch.setattr(sized, "_usable_cores", lambda: 1)
    assert sized.compile_aside([module], "nap", (0.0,)) is None


@pytest.mark.parametrize("solver", STRUCTURED)
def test_the_shifted_multipliers_start_the_next_step(solver):
    """In a closed loop nearly every step is one Newton LQ (the shifted multipliers and
    the plan are the start), and it equals the condensed loop with DAQP."""
    sc = nv.scenarios.paper_figure8(tuning="tuned")
    kw = dict(formulation="rti", horizon=15, control_horizon=15, duration=12.0)
    a = nv.simulate(sc, solver="daqp", **kw)
    b = nv.simulate(sc, solver=solver, qp_form="structured",
                    solver_options={"tol": 1e-9}, **kw)
    assert b.metrics.solve_success_rate == 1.0
    np.testing.assert_allclose(b.state, a.state, atol=1e-6)
    assert np.median(b.qp_iterations) == 1


@pytest.mark.parametrize(("nx", "nu"), [(4, 1), (3, 2)])
def test_the_written_out_riccati_recursion_gives_the_loops_bits(tmp_path, monkeypatch, nx, nu):
    """§12.9: the straight-line ``_factor`` and ``_solve`` sum in the order of the
    template's loops, so both give the same numbers, bit for bit (x0 fixed and free)."""
    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path))
    assert unrolls(nx, nu) and not unrolls(12, 4)
    mods = [sized.load_copy(kernel_source(nx, nu, 0, unrolled=flag), "riccati",
                            f"riccati_{'unrolled' if flag else 'loops'}_{nx}_{nu}", [],
                            lambda copy: None) for flag in (True, False)]
    assert "Written out" in Path(mods[0].__file__).read_text()
    assert "Written out" not in Path(mods[1].__file__).read_text()
    rng = np.random.default_rng(nx * 10 + nu)
    N = 7
    A = np.eye(nx) + 0.3 * rng.standard_normal((N, nx, nx))
    B = rng.standard_normal((N, nx, nu))
    Qt = np.array([m @ m.T + np.eye(nx) for m in rng.standard_normal((N + 1, nx, nx))])
    Rt = np.array([m @ m.T + np.eye(nu) for m in rng.standard_normal((N, nu, nu))])
    St = 0.1 * rng.standard_normal((N, nu, nx))
    vec = [rng.standard_normal(s) for s in ((N + 1, nx), (N, nu), (N, nx))]  # gx, gu, e
    outs = []
    for mod in mods:
        P, L, Ls = np.zeros((N + 1, nx, nx)), np.zeros((N, nu, nu)), np.zeros((N, nu, nx))
        assert mod._factor(A, B, Qt, Rt, St, P, L, Ls, np.zeros((nx, nx)),
                           np.zeros((nx, nu)), np.zeros((nu, nu)), N)
        got = [P, L, Ls]
        for fix0 in (True, False):
            p, ls, dx = np.zeros((N + 1, nx)), np.zeros((N, nu)), np.zeros((N + 1, nx))
            du, ynew = np.zeros((N, nu)), np.zeros((N, nx))
            assert mod._solve(A, B, P, p, L, Ls, ls, *vec, dx, du, ynew, np.zeros((nx, nx)),
                              np.zeros(nx), np.zeros(nu), fix0, N)
            got += [p, ls, dx, du, ynew]
        outs.append(got)
    for a, b in zip(*outs, strict=True):
        assert np.array_equal(a, b)
    assert np.abs(outs[0][0][0] - outs[0][0][0].T).max() == 0.0  # P_0 exactly symmetric
    Rt[3] = -1e12 * np.eye(nu)  # R_3 + B'P B not positive definite: both refuse
    assert not any(m._factor(A, B, Qt, Rt, St, np.zeros((N + 1, nx, nx)), np.zeros((N, nu, nu)),
                             np.zeros((N, nu, nx)), np.zeros((nx, nx)), np.zeros((nx, nu)),
                             np.zeros((nu, nu)), N) for m in mods)


def test_the_generated_kernels_are_rewritten_when_damaged(tmp_path, monkeypatch):
    """A copy whose text is not the template's (damaged, or an older template) is
    rewritten before it is imported (compiling is stubbed here: it is what every other
    test of this file exercises)."""
    from nmpc_vpc.solvers import riccati_codegen

    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path))
    monkeypatch.setattr(riccati_codegen, "_loaded", {})
    monkeypatch.setattr(riccati_codegen, "_compile", lambda module, *sizes: None)
    mod = kernels_for(NX, NU, NG)
    path = next(tmp_path.rglob("riccati_*.py"))
    check = next(tmp_path.rglob("ocp_kkt_*.py"))  # our residual check, of these sizes
    text = kernel_source(NX, NU, NG, f"nmpc_vpc_{check.stem}")
    assert path.read_text() == text
    assert check.read_text() == ocp_kkt_source(NX, NU, NG)
    path.write_text("this is not python")
    monkeypatch.setattr(riccati_codegen, "_loaded", {})
    again = kernels_for(NX, NU, NG)
    assert path.read_text() == text
    assert (again.NX, again.NU, again.NG) == (mod.NX, mod.NU, mod.NG) == (NX, NU, NG)


def test_qp_form_auto_and_the_structured_solver_are_consistent():
    sc = nv.scenarios.paper_figure8(tuning="tuned")
    kw = {**sc.controller, "formulation": "rti"}
    from nmpc_vpc.settings import AUTO_STRUCTURED_FROM

    long = AUTO_STRUCTURED_FROM
    ctrl = nv.NMPC(sc.model, sc.reference, **{**kw, "horizon": long,
                                              "control_horizon": long}, qp_form="auto")
    assert ctrl.qp_form == "structured"
    ctrl = nv.NMPC(sc.model, sc.reference, **kw, qp_form="auto")  # N = 3, Nu = 2
    assert ctrl.qp_form == "condensed"
    # no qp_form: the QP the solver takes (swapping the solver's name is enough)
    assert nv.NMPC(sc.model, sc.reference, **kw).qp_form == "condensed"
    ctrl_r = nv.NMPC(sc.model, sc.reference, **{**kw, "horizon": 5, "control_horizon": 5},
                     solver="riccati")
    assert ctrl_r.qp_form == "structured" and ctrl_r.structured_step is not None
    with pytest.raises(ModelError, match="qp_form"):
        nv.NMPC(sc.model, sc.reference, **kw, qp_form="sparse")
    with pytest.raises(ModelError, match="solves stage-structured QPs only"):
        nv.NMPC(sc.model, sc.reference, **kw, solver="riccati", qp_form="condensed")
    with pytest.raises(ModelError, match="solves stage-structured QPs only"):
        ctrl.set_solver("riccati")
    with pytest.raises(ModelError, match="the real-time iteration's"):
        nv.NMPC(sc.model, sc.reference, **{**kw, "formulation": "ltv"}, solver="riccati",
                qp_form="auto")


def test_the_alm_alone_solves_a_qp_near_its_start_and_its_duals_pass_our_check():
    """Where the start's active set is the solution's (no bound active here), the ALM
    ends alone in a few Newton LQs; its answer is verified by our residuals."""
    o = random_ocp_qp(np.random.default_rng(2), 6, NX, NU, NG)
    o.lbx[1:], o.ubx[1:] = -1e3, 1e3
    o.lbu[:], o.ubu[:] = -1e3, 1e3
    o.lg[:], o.ug[:] = -1e3, 1e3
    res = nv.solve(o, "riccati", tol=1e-9)
    assert res.success and res.info["method"] == "alm" and res.info["newton_steps"] <= 3
    want, _ = o.to_qp().check(res.x, res.y, res.z, res.z_box)
    assert want.meets(1e-9)


@pytest.mark.parametrize("scale", [1e-4, 1e4])
def test_a_badly_scaled_cost_is_still_solved_by_our_verdict(scale):
    """The ALM's own stopping test is absolute; its answer goes to our scale-aware check
    first, and to the interior-point method when it does not pass."""
    o = random_ocp_qp(np.random.default_rng(2), 5, NX, NU, NG)
    for name in ("Q", "S", "R", "q", "r", "Zs", "zs"):
        setattr(o, name, getattr(o, name) * scale)
    ref = nv.solve(o, "clarabel", tol=1e-9)
    res = nv.solve(o, "riccati", tol=1e-9)
    assert res.success, (res.status, res.info)
    assert res.objective == pytest.approx(ref.objective, rel=1e-6)


# ---------------------------------------------------------------- vpcdnn on the stages
@pytest.mark.parametrize("seed", range(6))
def test_the_network_on_the_stages_is_the_dense_network_on_the_assembled_qp(seed):
    """The same network (§7) with its linear solve on the stages (§12.7): the same answer
    as the dense network given the same QP assembled, within the tolerance."""
    rng = np.random.default_rng(100 + seed)
    o = random_ocp_qp(rng, int(rng.integers(2, 8)), NX, NU, NG)
    o.soft[:] = True  # feasible: the hard bounds are on the inputs and x0 only
    o.lbx[1:], o.ubx[1:] = np.where(o.lbx[1:] > -np.inf, -1e3, -np.inf), 1e3
    dense = nv.solve(o.to_qp(), "vpcdnn", tol=1e-9)
    res = nv.solve(o, "vpcdnn", tol=1e-9)
    assert dense.success, (dense.status, dense.raw_status)
    assert res.success, (res.status, res.raw_status)
    assert res.info["linear_solve"] == "riccati" and res.info["network_steps"] == res.iterations
    assert res.objective == pytest.approx(dense.objective, rel=1e-6, abs=1e-7)
    np.testing.assert_allclose(res.x, dense.x, atol=1e-4)
    if seed == 0:  # a start from the caller is not used, and the answer says so
        again = nv.solve(o, "vpcdnn", tol=1e-9, warm_start=res)
        assert again.success and "not used" in again.info["warm_start"]


def test_the_network_says_when_it_runs_out_of_steps_and_returns_its_best_point():
    o = random_ocp_qp(np.random.default_rng(4), 6, NX, NU, NG)
    full = nv.solve(o, "vpcdnn", tol=1e-9)
    assert full.success and full.iterations > 2
    res = nv.solve(o, "vpcdnn", tol=1e-9, max_iter=2)
    assert res.status is nv.Status.MAX_ITER and "2 steps" in res.raw_status
    assert res.x is not None and np.isfinite(res.residuals.max)  # ours, of its best point
    # with tiny gains (no resume) the network crawls: never solved, never worse than its start
    crawl = nv.solve(o, "vpcdnn", lambda0=1e-3, kappa=0.0, resume=False)
    assert crawl.status is nv.Status.MAX_ITER and crawl.iterations == 50


def test_the_network_on_the_stages_prints_only_when_asked(capfd):
    o = random_ocp_qp(np.random.default_rng(4), 6, NX, NU, NG)
    nv.solve(o, "vpcdnn")
    assert capfd.readouterr().out == ""
    nv.solve(o, "vpcdnn", verbose=True)
    assert capfd.readouterr().out.startswith("vpcdnn: converged")


def test_a_time_limit_is_checked_after_the_network_ran():
    o = random_ocp_qp(np.random.default_rng(4), 6, NX, NU, NG)
    res = nv.solve(o, "vpcdnn", time_limit=1e-9)
    assert res.status is nv.Status.TIME_LIMIT and res.solve_time > 1e-9
    assert res.x is not None  # the answer it found, as "riccati" returns it
    assert nv.solve(o, "vpcdnn", time_limit=10.0).success


@pytest.mark.parametrize(("option", "value"), [("activation", "power-sigmoid"),
                                               ("record", True), ("jit", False)])
def test_options_only_the_dense_network_has_solve_the_qp_assembled(option, value):
    """As any solver of general QPs takes an OcpQP, and the answer says why."""
    o = random_ocp_qp(np.random.default_rng(0), 3, NX, NU, NG)
    res = nv.solve(o, "vpcdnn", **{option: value})
    assert res.success and f"{option} = " in res.info["qp"]
    assert "linear_solve" not in res.info  # the dense network's answer
    ref = nv.solve(o, "vpcdnn")
    assert res.objective == pytest.approx(ref.objective, rel=1e-6)


def test_a_nonconvex_qp_is_never_solved_at_a_saddle_point():
    """A KKT point of a nonconvex QP is no minimizer: the network checks each stage's
    Hessian (and the soft penalties) first, and gives no answer."""
    from nmpc_vpc.ocp_qp import OcpQP

    o = OcpQP.zeros(2, 3, 2, 2)
    o.A[:], o.B[:] = np.eye(3), np.eye(3, 2)
    o.Q[:], o.R[:] = np.eye(3), np.eye(2)
    o.Q[1] = -10.0 * np.eye(3)  # the origin is a KKT point; u0 = (1, 1) is better
    o.lbx[0] = o.ubx[0] = 0.0
    o.lbx[1:], o.ubx[1:] = -1.0, 1.0
    res = nv.solve(o, "vpcdnn")
    assert not res.success and res.x is None and "not convex" in res.raw_status
    soft = random_ocp_qp(np.random.default_rng(1), 5, NX, NU, NG)
    soft.soft[:] = True
    soft.Zs[:] = -1.0  # unbounded below along the slacks
    assert nv.solve(soft, "vpcdnn").x is None


def test_data_that_is_not_finite_gives_no_answer():
    o = random_ocp_qp(np.random.default_rng(0), 3, NX, NU, NG)
    o.q *= 1e155
    res = nv.solve(o, "vpcdnn")
    assert not res.success and res.x is None and "not finite" in res.raw_status
    o = random_ocp_qp(np.random.default_rng(0), 3, NX, NU, NG)
    o.Q[1, 0, 0] = np.nan  # not "not convex": the data is not finite
    res = nv.solve(o, "vpcdnn")
    assert res.x is None and "not finite" in res.raw_status


def test_equalities_beyond_x0_are_met_with_capped_weights():
    """Both sides of an equality (a terminal state fixed) get weights without bound as the
    smoothing ends; where the recursion then loses a pivot, the step is solved again
    with capped weights (§12.7). Most such QPs are solved; none is claimed wrongly."""
    solved = 0
    for seed in range(300, 312):
        o = random_ocp_qp(np.random.default_rng(seed), 6, NX, NU, NG)
        o.soft[:] = True
        o.lbx[1:], o.ubx[1:] = -1e3, 1e3
        o.lbu[:], o.ubu[:] = -1e3, 1e3
        o.lbx[-1] = o.ubx[-1] = 0.0
        res, ref = nv.solve(o, "vpcdnn", tol=1e-8), nv.solve(o, "clarabel", tol=1e-9)
        assert ref.success
        if res.success:
            solved += 1
            assert res.objective == pytest.approx(ref.objective, rel=1e-6)
    assert solved >= 10


def test_qp_form_with_the_network_follows_the_solver_and_the_horizon():
    """vpcdnn takes both QPs: without qp_form the condensed one (the paper's); 'auto'
    the structured one from AUTO_STRUCTURED_FROM on, as for any solver."""
    from nmpc_vpc.settings import AUTO_STRUCTURED_FROM

    sc = nv.scenarios.paper_figure8(tuning="tuned")
    kw = {**sc.controller, "formulation": "rti", "solver": "vpcdnn"}
    assert nv.NMPC(sc.model, sc.reference, **kw).qp_form == "condensed"
    long = {**kw, "horizon": AUTO_STRUCTURED_FROM, "control_horizon": AUTO_STRUCTURED_FROM}
    ctrl = nv.NMPC(sc.model, sc.reference, **long, qp_form="auto")
    assert ctrl.qp_form == "structured"
    ctrl.set_solver("vpcdnn", mu=1e-11)  # a structured controller takes it, as riccati
    _, info = ctrl.step(np.asarray(sc.x0, float), 0.0)
    assert info.result.success and info.result.info["linear_solve"] == "riccati"


def test_the_network_on_the_stages_meets_a_tight_tolerance_in_as_many_steps():
    """Its screen scales the complementarity as our check does: at tol = 1e-9 it stops
    where our check passes, not at its line search's end (measured: 11-30 steps cold on
    these QPs at 1e-6, 1e-8 and 1e-9 alike; up to 50 with an absolute screen)."""
    rng = np.random.default_rng(7)
    for _ in range(4):
        o = random_ocp_qp(rng, 8, NX, NU, NG)
        o.soft[:] = True  # feasible: the hard bounds are on the inputs and x0 only
        o.lbx[1:], o.ubx[1:] = -1e3, 1e3
        loose, tight = nv.solve(o, "vpcdnn", tol=1e-6), nv.solve(o, "vpcdnn", tol=1e-9)
        assert loose.success and tight.success, (tight.status, tight.raw_status)
        assert tight.raw_status.startswith("converged")  # the network's own verdict
        assert tight.iterations <= loose.iterations + 4


@pytest.mark.parametrize("solver", STRUCTURED)
def test_two_sqp_iterations_cost_about_one_qp_more(solver):
    """With sqp_iters=2 the step's second QP starts where the first ended (its
    multipliers unshifted): a step takes well under twice the iterations of one QP (the
    shifted start took twice as many: 50 against 25 per step for riccati here)."""
    sc = nv.scenarios.get_scenario("obstacles")
    runs = {n: nv.simulate(sc, solver=solver, qp_form="structured", compiled_step=False,
                           duration=6.0, sqp_iters=n) for n in (1, 2)}
    for r in runs.values():
        assert r.metrics.solve_success_rate == 1.0
    one, two = (float(np.median(runs[n].qp_iterations)) for n in (1, 2))
    assert two <= 1.5 * one, (one, two)


def test_soft_rows_are_solved_by_the_alm_without_the_interior_point_method():
    """A soft row's multiplier converges like Zs / (Zs + rho) per ALM update: with the
    first penalty at least 1e4 Zs (RHO_OVER_SOFT) the obstacles problem's QPs (Zs = 2e5,
    soft distance rows) are solved by the ALM alone in a few Newton steps, where every one
    of them used to end its 8 steps unsolved and take the interior point method (25
    iterations per QP at the median)."""
    sc = nv.scenarios.get_scenario("obstacles")
    ctrl = nv.NMPC(sc.problem, solver="riccati", qp_form="structured", compiled_step=False)
    from nmpc_vpc.simulate import plant_stepper

    plant = plant_stepper(sc.model, sc.dt, "auto")
    x, methods, iters = np.array(sc.x0, float), [], []
    for k in range(60):
        u, info = ctrl.step(x, k * sc.dt)
        assert info.result.success
        methods.append(info.result.info["method"])
        iters.append(info.qp_iterations)
        x = plant(x, u)
    assert methods.count("alm") >= 0.8 * len(methods), methods
    assert np.median(iters) <= 6


def test_the_alm_penalty_floor_is_capped_for_huge_soft_weights():
    """Soft rows of Zs = 1e14: the floor 1e4 Zs would be 1e18, where the Newton LQ loses
    its pivots and the ALM said "not strictly convex" of a convex QP (review); capped at
    RHO_MAX it never says so, and the QP is solved."""
    from nmpc_vpc.solvers.riccati_kernels import RHO_MAX

    said = 0
    for seed in range(6):
        o = random_ocp_qp(np.random.default_rng(seed), 5, NX, NU, NG)
        o.Zs[:] = 1e14
        res = nv.solve(o, "riccati", tol=1e-8)
        said += "not strictly convex" in str(res.info.get("alm", ""))
        assert res.info.get("rho", 0.0) <= RHO_MAX
    assert said == 0
