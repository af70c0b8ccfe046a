"""The compiled control step computes what the Python step computes, step by step.

These tests are skipped only where the compiled step cannot exist: without a C compiler,
or with numba missing or switched off (``NMPC_VPC_NO_JIT``). Where both are present, as
in CI, :func:`test_the_compiled_step_is_available` fails if a solver with a stage cannot
run it, so the comparison cannot vanish quietly.
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest

import nmpc_vpc as nv
import nmpc_vpc.testing
from nmpc_vpc import codegen, jit
from nmpc_vpc.solvers import daqp_capi
from nmpc_vpc.step import STAGES, compiled
from nmpc_vpc.step.layout import FLAG_KERNEL, MEM_FLAGS

NUMBA_INSTALLED = importlib.util.find_spec("numba") is not None
NUMBA_WANTED = NUMBA_INSTALLED and not os.environ.get("NMPC_VPC_NO_JIT")
pytestmark = pytest.mark.skipif(codegen.compiler() is None or not NUMBA_WANTED,
                                reason="needs a C compiler and numba (not disabled)")


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def test_the_compiled_step_is_available():
    """With numba and a C compiler present, every solver with a stage runs in it."""
    assert jit.HAVE_NUMBA, "numba is installed but does not import"
    sc = nv.scenarios.paper_circle()
    for solver in STAGES:
        ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", solver=solver,
                       codegen="jit")
        assert ctrl.compiled_step, f"{solver}: {ctrl.compiled_step_reason}"
        assert ctrl.step(sc.x0, 0.0)[1].result.info["workspace"] == "compiled step"


def _pair(scenario, **kw):
    """The same controller twice: compiled step, and the Python path."""
    sc = scenario
    opts = {**sc.controller, **kw}
    a = nv.NMPC(sc.model, sc.reference, codegen="jit", compiled_step=True, **opts)
    b = nv.NMPC(sc.model, sc.reference, codegen="jit", compiled_step=False, **opts)
    assert a.compiled_step and a.compiled_step_reason is None
    assert not b.compiled_step and b.compiled_step_reason == "compiled_step=False"
    return a, b


def _same_steps(a, b, sc, steps=40, x0=None, swap=None):
    """Run both in the same closed loop (the plant driven by ``a``); compare every step."""
    x = (sc.x0 if x0 is None else x0).copy()
    infos = []
    for k in range(steps):
        if swap is not None and k in swap:
            a.set_solver(swap[k])
            b.set_solver(swap[k])
        t = 0.1 * k
        ua, ia = a.step(x, t)
        ub, ib = b.step(x, t)
        np.testing.assert_allclose(ua, ub, rtol=0, atol=1e-10, err_msg=f"step {k}")
        assert ia.fallback == ib.fallback, k
        ra, rb = ia.result, ib.result
        assert ra.status == rb.status, (k, ra, rb)
        assert ra.raw_status == rb.raw_status and ra.solver == rb.solver
        assert ra.iterations == rb.iterations and ia.qp_iterations == ib.qp_iterations
        assert ra.warm_started == rb.warm_started, k
        assert ia.sqp_iterations == ib.sqp_iterations
        for f in ("x", "z", "z_box"):
            va, vb = getattr(ra, f), getattr(rb, f)
            assert (va is None) == (vb is None), (k, f)
            if va is not None:
                np.testing.assert_allclose(va, vb, rtol=0, atol=1e-10)
        np.testing.assert_allclose(ra.residuals, rb.residuals, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(ia.predicted_states, ib.predicted_states, atol=1e-10)
        np.testing.assert_allclose(ia.predicted_inputs, ib.predicted_inputs, atol=1e-10)
        np.testing.assert_allclose(ia.error, ib.error, atol=1e-12)
        for name in ("build_time", "solve_time", "glue_time", "total_time"):
            # (a step that sets the compiled step up, the first and a swap's, compiles
            # a stage's callbacks for the QP's sizes on their first use on a machine)
            set_up = k == 0 or (swap is not None and k in swap)
            assert 0.0 <= getattr(ia, name) < (np.inf if set_up else 1.0), name
        infos.append(ia)
        x = sc.model.exact_step(x, ua, 0.1)
    assert a.fallbacks == b.fallbacks
    # The same memory, but for the flag naming the compiled step (the Python step has none).
    same = np.ones(a.memory.array.size, dtype=bool)
    same[a.memory.bounds[MEM_FLAGS] + FLAG_KERNEL] = False
    np.testing.assert_allclose(a.memory.array[same], b.memory.array[same], atol=1e-10)
    assert b.memory.kernel_ready == 0  # a Python step never names a compiled step
    return infos


@pytest.mark.parametrize("solver", ["daqp", "vpcdnn"])
@pytest.mark.parametrize("formulation", ["paper", "ltv", "rti"])
def test_compiled_step_equals_python_step(solver, formulation):
    sc = nv.scenarios.paper_figure8()
    a, b = _pair(sc, formulation=formulation, solver=solver)
    infos = _same_steps(a, b, sc)
    assert all(i.result.success for i in infos)
    # What a caller keeps of a step is never overwritten by the next one.
    first = infos[0]
    assert not np.shares_memory(first.u, infos[1].u)
    assert not np.shares_memory(first.result.x, infos[1].result.x)


def test_sqp_iterations_and_tuned_scenario():
    sc = nv.scenarios.paper_figure8(tuning="tuned")
    a, b = _pair(sc, formulation="rti", sqp_iters=3)
    infos = _same_steps(a, b, sc, steps=25)
    assert max(i.sqp_iterations for i in infos) == 3


def test_reference_window_from_python():
    """A reference that is not a CasADi curve (waypoints) is written by the controller."""
    sc = nv.scenarios.paper_circle()
    ref = nv.references.waypoints(sc.reference.sample(np.arange(0, 12, 0.5))[:, :2], speed=0.3)
    a = nv.NMPC(sc.model, ref, codegen="jit", formulation="ltv")
    b = nv.NMPC(sc.model, ref, codegen="jit", formulation="ltv", compiled_step=False)
    assert a.compiled_step and a.parameters.dynamic  # sampled in Python each step
    x0 = np.r_[ref.window(0.0, 0.1, 0)[0, :2] + [0.05, -0.05], ref.window(0.0, 0.1, 0)[0, 2]]
    _same_steps(a, b, sc, steps=30, x0=x0)


def test_failures_take_the_same_fallbacks():
    """DAQP capped at one iteration fails on some steps: both paths fall back alike."""
    sc = nv.scenarios.paper_figure8()
    a, b = _pair(sc, formulation="rti", solver_options={"max_iter": 1})
    infos = _same_steps(a, b, sc, steps=40)
    assert a.fallbacks["shifted_plan"] + a.fallbacks["reference_input"] > 0
    failed = [i for i in infos if i.fallback]
    assert failed and all(i.result.status is nv.Status.MAX_ITER for i in failed)
    assert all(i.result.x is None for i in failed)


def test_a_trivially_infeasible_qp_is_never_solved():
    sc = nv.scenarios.paper_circle()
    a, b = _pair(sc, formulation="ltv")
    assert a.condensed.lb is not b.condensed.lb  # each controller owns its bounds
    for c in (a, b):
        c.condensed.lb[0] = np.inf  # no decision satisfies d[0] >= inf
    infos = _same_steps(a, b, sc, steps=3)
    r = infos[0].result
    assert r.status is nv.Status.PRIMAL_INFEASIBLE and "QP.lb[0] = inf" in r.raw_status
    assert infos[0].fallback == "reference_input"


def test_swapping_solvers_keeps_both_paths_in_step():
    sc = nv.scenarios.paper_figure8()
    a, b = _pair(sc, formulation="ltv")
    _same_steps(a, b, sc, steps=30, swap={10: "vpcdnn", 20: "daqp"})
    with pytest.raises(nv.ModelError, match="compiled_step=True, but solver 'osqp'"):
        a.set_solver("osqp")
    c = nv.NMPC(sc.model, sc.reference, codegen="jit", formulation="ltv")
    c.set_solver("osqp")
    assert not c.compiled_step and "osqp" in c.compiled_step_reason
    c.set_solver("daqp")
    assert c.compiled_step


def test_reset_starts_over():
    sc = nv.scenarios.paper_circle()
    a, b = _pair(sc, formulation="rti")
    _same_steps(a, b, sc, steps=10)
    a.reset()
    b.reset()
    _same_steps(a, b, sc, steps=10)
    a.reset()  # as a new controller, iteration counts included
    fresh = nv.NMPC(sc.model, sc.reference, codegen="jit", formulation="rti",
                    compiled_step=False, **sc.controller)
    _same_steps(a, fresh, sc, steps=10)


def test_non_finite_state_is_refused():
    sc = nv.scenarios.paper_circle()
    a, _ = _pair(sc, formulation="ltv")
    a.step(sc.x0, 0.0)
    before = a.memory.array.copy()
    with pytest.raises(nv.ModelError, match="finite"):
        a.step(np.array([np.nan, 0.0, 0.0]), 0.1)
    np.testing.assert_array_equal(a.memory.array, before)  # nothing was written
    with pytest.raises(nv.ModelError, match="3 entries"):
        a.step(np.zeros(4), 0.1)


def test_quick_start_gets_the_compiled_step(monkeypatch):
    monkeypatch.delenv("NMPC_VPC_CODEGEN", raising=False)
    sc = nv.scenarios.paper_figure8()
    ctrl = nv.NMPC(sc.model, sc.reference)  # the README's quick start
    assert ctrl.compiled_step
    _u, info = ctrl.step(sc.x0, 0.0)
    assert info.result.success and info.result.info["workspace"] == "compiled step"
    assert "StepInfo" in repr(info) and "solved" in repr(info)


@pytest.mark.parametrize(("kw", "reason"), [
    ({"solver": "osqp"}, "solver 'osqp' has no compiled step"),
    ({"codegen": "buffer"}, "not compiled to C"),
    ({"reuse_workspace": False}, "reuse_workspace=False"),
    ({"solver": "vpcdnn", "solver_options": {"record": True}}, "record=True"),
    ({"solver": "vpcdnn", "solver_options": {"time_limit": 1.0}}, "time_limit"),
])
def test_unsupported_configurations_say_why(kw, reason):
    sc = nv.scenarios.paper_circle()
    kw = {"codegen": "jit", **kw}
    ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", **kw)
    assert not ctrl.compiled_step and reason in ctrl.compiled_step_reason
    _u, info = ctrl.step(sc.x0, 0.0)  # the Python path
    assert info.result.success
    with pytest.raises(nv.ModelError, match="compiled_step=True, but"):
        nv.NMPC(sc.model, sc.reference, formulation="ltv", compiled_step=True, **kw)
    with pytest.raises(nv.ModelError, match="compiled_step"):
        nv.NMPC(sc.model, sc.reference, compiled_step="yes")


def test_an_unknown_daqp_layout_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(daqp_capi, "SUPPORTED_VERSIONS", ("9.9.",))
    sc = nv.scenarios.paper_circle()
    with pytest.raises(nv.UnknownSolverError, match=r"C-structure mirror.*pip install"):
        nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="jit")
    ctrl = nv.NMPC(sc.model, sc.reference, formulation="ltv", codegen="jit", solver="vpcdnn")
    with pytest.raises(nv.UnknownSolverError, match="daqp"):
        ctrl.set_solver("daqp")
    assert ctrl.solver.name == "vpcdnn" and ctrl.step(sc.x0, 0.0)[1].result.success


def test_daqp_c_api_matches_daqp_model():
    import daqp

    rng = np.random.default_rng(3)
    for _ in range(20):
        qp = nv.testing.random_qp(rng, n=6, m_ineq=9)
        n, m = qp.n, qp.m_ineq
        H, f, A = np.ascontiguousarray(qp.P), qp.q.copy(), np.ascontiguousarray(qp.G)
        bu = np.concatenate([qp.ub, qp.h])
        bl = np.concatenate([qp.lb, np.full(m, -np.inf)])
        ws = daqp_capi.DAQPWorkspace(H, f, A, bu, bl, n, {"primal_tol": 1e-9})
        assert ws.setup() >= 0 and ws.ready
        flag = ws.update_and_solve()
        model = daqp.Model()
        model.settings = {"primal_tol": 1e-9}
        model.setup(H, f, A, bu, bl, np.zeros(n + m, dtype=np.intc))
        x, _, flag_ref, info = model.solve()
        assert flag == flag_ref
        if flag > 0:
            np.testing.assert_allclose(ws.x, x, atol=1e-12)
            np.testing.assert_allclose(ws.lam, info["lam"], atol=1e-12)
        ws.free()
        assert not ws.ready
        ws.free()  # idempotent


def test_kernels_load_from_cache():
    kernel = compiled.load_step_kernel()
    assert kernel is compiled.load_step_kernel() and kernel.signatures


def test_changing_warm_start_or_workspace_reuse_reconfigures():
    sc = nv.scenarios.paper_figure8()
    a, b = _pair(sc, formulation="ltv", solver="vpcdnn")
    _same_steps(a, b, sc, steps=5)
    a.warm_start = b.warm_start = False
    assert a.compiled_step
    infos = _same_steps(a, b, sc, steps=5)
    assert not any(i.result.warm_started for i in infos)
    c = nv.NMPC(sc.model, sc.reference, codegen="jit", formulation="ltv")
    c.reuse_workspace = False
    assert not c.compiled_step and "reuse_workspace" in c.compiled_step_reason
    c.reuse_workspace = True
    assert c.compiled_step


def test_no_constraint_rows():
    """Without input limits (m = 0) both steps solve every QP alike (DAQP with no rows)."""
    sc = nv.scenarios.paper_circle()
    a, b = _pair(sc, formulation="ltv", input_bounds=np.inf)
    assert a.condensed.n_rows == 0
    infos = _same_steps(a, b, sc, steps=20)
    assert all(i.result.success for i in infos)


def test_failed_reconfiguration_keeps_the_controller_usable():
    sc = nv.scenarios.paper_circle()
    a, _ = _pair(sc, formulation="ltv")
    with pytest.raises(nv.ModelError, match="compiled_step=True, but"):
        a.set_solver("osqp")
    with pytest.raises(nv.ModelError, match="compiled_step=True, but"):
        a.reuse_workspace = False
    assert a.solver.name == "daqp" and a.reuse_workspace and a.compiled_step
    assert a.step(sc.x0, 0.0)[1].result.success


def test_argument_types_never_recompile_the_kernel():
    sc = nv.scenarios.paper_circle()
    a, b = _pair(sc, formulation="ltv")
    x = sc.x0.astype(np.float32)  # converted
    ro = sc.x0.copy()
    ro.setflags(write=False)
    for k, state in enumerate((x, ro, list(sc.x0))):
        ua, _ = a.step(state, k)  # integer time
        ub, _ = b.step(state, k)
        np.testing.assert_allclose(ua, ub, atol=1e-10)
    assert len(compiled.step_kernel.signatures) == 1


def test_step_info_pickles_as_a_plain_step_info():
    import pickle

    sc = nv.scenarios.paper_circle()
    a, _ = _pair(sc, formulation="ltv")
    _, info = a.step(sc.x0, 0.0)
    back = pickle.loads(pickle.dumps(info))
    assert type(back) is nv.StepInfo and back.result.status is nv.Status.SOLVED
    np.testing.assert_array_equal(back.predicted_states, info.predicted_states)
    assert back.build_time == info.build_time and back.qp_iterations == info.qp_iterations


def test_dependency_changes_flush_the_kernel_caches(tmp_path, monkeypatch):
    """A kernel's cache is flushed when a file whose code it compiles in changes."""
    src = tmp_path / "dep.py"
    src.write_text("A = 1\n")
    flushed = []

    class Cache:
        cache_path = str(tmp_path / "cache")

        def flush(self):
            flushed.append(1)

    kernel = compiled.step_kernel
    monkeypatch.setattr(kernel, "_cache", Cache())
    ns = {"__name__": compiled.__name__, "kernel": kernel,
          "imported": nv.kkt.dense_kkt}  # another module's kernel: not flushed
    assert jit.refresh_stale_caches(ns, [str(src)], "test") and flushed == [1]
    assert not jit.refresh_stale_caches(ns, [str(src)], "test")  # unchanged
    src.write_text("A = 2\n")
    assert jit.refresh_stale_caches(ns, [str(src)], "test") and flushed == [1, 1]


def test_toggling_workspace_reuse_keeps_both_paths_in_step():
    sc = nv.scenarios.paper_figure8()
    opts = {**sc.controller, "formulation": "rti", "codegen": "jit"}
    a = nv.NMPC(sc.model, sc.reference, **opts)
    b = nv.NMPC(sc.model, sc.reference, compiled_step=False, **opts)
    _same_steps(a, b, sc, steps=5)
    a.reuse_workspace = b.reuse_workspace = False  # a: the Python step, cold solves
    assert not a.compiled_step
    _same_steps(a, b, sc, steps=5)
    a.reuse_workspace = b.reuse_workspace = True
    assert a.compiled_step
    _same_steps(a, b, sc, steps=5)
