"""One parametrized suite over every registered back-end, driven by its capabilities.

Each test runs for every solver in ``available_solvers()`` (the native back-ends, the
neural ones and any plug-in) and one ``qpsolvers:<name>`` route; what is expected of a
solver (infeasibility detection, in-place updates, warm starts) is read from its
``SolverInfo``, as CasADi's plugin tests read their capability table.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import nmpc_vpc as nv
from nmpc_vpc.solvers import RawSolution, backend_class, unregister_solver
from nmpc_vpc.testing import (
    infeasible_qp,
    paper_qp,
    paper_qp_sequence,
    random_qp,
    registered_solver,
    unbounded_qp,
)

#: The solvers of general QPs (the stage-structured ones: tests/test_structured_solvers.py).
SOLVERS = [*(s for s in nv.available_solvers() if not nv.solver_info(s).structured_only),
           "qpsolvers:clarabel"]
REFERENCE = "clarabel"
TOL = 1e-7
# Residuals within TOL bound x - x* by O(sqrt(TOL / mu)) in theory (mu: smallest
# eigenvalue of P); this is the bound the solvers meet in practice on these problems.
X_ATOL = 1e-4


def reference(qp: nv.QP) -> nv.QPResult:
    ref = nv.solve(qp, REFERENCE, tol=1e-10)
    assert ref.residuals.max <= TOL / 5 * (1.0 + abs(ref.objective)), ref
    return ref


def assert_agrees(res: nv.QPResult, ref: nv.QPResult, tol: float = TOL,
                  x_atol: float = X_ATOL) -> None:
    """Certified by our residuals, and the same optimum as the reference."""
    assert res.status is nv.Status.SOLVED, res
    assert res.residuals.meets(tol)
    scale = 1.0 + abs(ref.objective)
    assert abs(res.objective - ref.objective) <= 10 * tol * scale, (res.objective, ref.objective)
    np.testing.assert_allclose(res.x, ref.x, atol=x_atol)


def info(name: str) -> nv.SolverInfo:
    return nv.solver_info(name)


@pytest.fixture(params=SOLVERS)
def solver(request) -> str:
    """Every solver (failure-handling tests apply to all)."""
    return request.param


@pytest.fixture(params=[s for s in SOLVERS if nv.solver_info(s).convergent])
def exact(request) -> str:
    """The solvers expected to solve every convex QP (agreement tests)."""
    return request.param


# --------------------------------------------------------------------------- agreement
@settings(max_examples=15, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 12), m=st.integers(0, 20),
       m_eq=st.integers(0, 3), log_cond=st.floats(0.0, 3.0), bounds=st.booleans(),
       inf_frac=st.sampled_from([0.0, 0.3]))
def test_random_strictly_convex_qps(exact, seed, n, m, m_eq, log_cond, bounds, inf_frac):
    m_eq = min(m_eq, n - 1)
    qp = random_qp(seed, n, m, m_eq, cond=10.0**log_cond, bounds=bounds,
                   infinite_fraction=inf_frac)
    assert_agrees(nv.solve(qp, exact, tol=TOL), reference(qp))


def test_paper_qp(exact):
    qp = paper_qp()
    assert_agrees(nv.solve(qp, exact, tol=TOL), reference(qp))


def test_equality_constrained(exact):
    qp = random_qp(7, n=6, m_ineq=0, m_eq=3, bounds=False)
    res = nv.solve(qp, exact, tol=TOL)
    assert_agrees(res, reference(qp))
    np.testing.assert_allclose(qp.A @ res.x, qp.b, atol=TOL)


def test_infinite_bounds_everywhere(exact):
    qp = nv.QP(np.diag([1.0, 2.0]), [-1.0, 1.0], G=[[1.0, 1.0], [1.0, -1.0]],
               h=[np.inf, 0.25], lb=[-np.inf, -np.inf], ub=[np.inf, np.inf])
    assert_agrees(nv.solve(qp, exact, tol=TOL), reference(qp))


def test_unconstrained_and_tiny(exact):
    qp = nv.QP([[2.0]], [-4.0])
    res = nv.solve(qp, exact, tol=TOL)
    assert res.success and res.x == pytest.approx([2.0], abs=1e-6)
    qp = nv.QP([[2.0]], [-4.0], lb=[0.0], ub=[1.0])
    res = nv.solve(qp, exact, tol=TOL)
    assert res.success and res.x == pytest.approx([1.0], abs=1e-6)
    assert res.z_box[0] > 0  # upper bound active: qpsolvers' sign


def test_degenerate_duplicate_and_redundant_rows(exact):
    # Same active row twice plus a weakly active bound: multipliers are not unique.
    G = np.array([[1.0, 1.0], [1.0, 1.0], [2.0, 2.0]])
    qp = nv.QP(np.eye(2), [-2.0, -2.0], G=G, h=[1.0, 1.0, 2.0], lb=[0.5, -5.0], ub=[5, 5])
    res = nv.solve(qp, exact, tol=TOL)
    # Degenerate: the cost rises only quadratically along the active face, so a gap of
    # TOL leaves x within sqrt(TOL) of the optimum, and no closer.
    assert_agrees(res, reference(qp), x_atol=3 * np.sqrt(TOL))
    np.testing.assert_allclose(res.x, [0.5, 0.5], atol=3 * np.sqrt(TOL))


# --------------------------------------------------------------------------- failures
@pytest.mark.parametrize("make", [infeasible_qp, unbounded_qp])
def test_infeasible_and_unbounded_are_never_solved(solver, make):
    res = nv.solve(make(), solver, tol=TOL, max_iter=5000)
    assert res.status is not nv.Status.SOLVED
    if info(solver).detects_infeasibility:
        expected = (nv.Status.PRIMAL_INFEASIBLE if make is infeasible_qp
                    else nv.Status.DUAL_INFEASIBLE)
        assert res.status in (expected, nv.Status.MAX_ITER, nv.Status.NUMERICAL_ERROR)


def test_trivially_infeasible_bound_is_caught_for_every_solver(solver):
    qp = nv.QP(np.eye(2), np.zeros(2), lb=[np.inf, 0.0], ub=[np.inf, 1.0])
    res = nv.solve(qp, solver)
    assert res.status is nv.Status.PRIMAL_INFEASIBLE and "lb[0]" in res.raw_status


def test_results_always_carry_timings_and_residuals(solver):
    res = nv.solve(paper_qp(), solver)
    assert res.setup_time >= 0 and res.solve_time > 0 and res.check_time >= 0
    assert res.solver == solver and res.raw_status
    assert res.residuals == paper_qp().residuals(res.x, res.y, res.z, res.z_box)


# --------------------------------------------------------------------------- loops
def test_stateful_sequence_matches_cold_solves(exact):
    qps = paper_qp_sequence(25, seed=3)
    s = nv.make_solver(exact, tol=TOL)
    prev = None
    workspaces = []
    for qp in qps:
        res = s.solve(qp, warm_start=prev)
        cold = nv.solve(qp, exact, tol=TOL)
        assert_agrees(res, reference(qp))
        np.testing.assert_allclose(res.x, cold.x, atol=X_ATOL)
        workspaces.append(res.info["workspace"])
        prev = res
    if info(exact).stateful_update:
        assert workspaces.count("updated") == len(qps) - 1
    else:
        assert set(workspaces) == {"setup"}


def test_structure_change_falls_back_to_setup(exact):
    s = nv.make_solver(exact)
    a = s.solve(paper_qp())
    b = s.solve(random_qp(0, n=4, m_ineq=5))  # different number of rows
    c = s.solve(paper_qp(N=4, Nu=3))  # different n
    assert a.success and b.success and c.success
    assert b.info["workspace"] == c.info["workspace"] == "setup"


def test_warm_start_is_used_where_supported(exact):
    qp = paper_qp()
    first = nv.solve(qp, exact, tol=TOL)
    res = nv.solve(qp, exact, tol=TOL, warm_start=first)
    assert res.success
    assert res.warm_started == info(exact).warm_start
    assert nv.solve(qp, exact, warm_start=first.x).success


class _Liar(nv.Backend):
    """Claims success with a wrong answer."""

    info = nv.SolverInfo("liar", "test double", None, None, warm_start=False, duals=True,
                         detects_infeasibility=False, stateful_update=False, sparse=False,
                         dense=True)

    def setup(self, qp):
        self.qp = qp

    def solve(self, warm):
        n = self.qp.n
        return RawSolution(np.full(n, 0.123), None, np.zeros(self.qp.m_ineq), np.zeros(n),
                           nv.Status.SOLVED, "OPTIMAL (trust me)", 1)


def test_a_wrong_answer_claimed_solved_is_reported_inaccurate():
    with registered_solver(_Liar):
        res = nv.solve(paper_qp(), "liar")
        assert res.status is nv.Status.SOLVED_INACCURATE and not res.success
        assert res.raw_status == "OPTIMAL (trust me)"


class _Crasher(_Liar):
    info = nv.SolverInfo("crasher", "test double", None, None, False, True, False, False,
                         False, True)

    def solve(self, warm):
        raise RuntimeError("segfault-ish")


def test_a_crashing_backend_is_a_status_not_an_exception():
    with registered_solver(_Crasher):
        res = nv.solve(paper_qp(), "crasher")
        assert res.status is nv.Status.NUMERICAL_ERROR and "segfault-ish" in res.raw_status
        assert res.x is None and "Traceback" in res.info["traceback"]


class _Slow(_Liar):
    info = nv.SolverInfo("slow", "test double", None, None, False, True, False, False,
                         False, True, time_limit=False)

    def solve(self, warm):
        import time

        time.sleep(0.02)
        r = nv.solve(self.qp, "daqp")
        return RawSolution(r.x, r.y, r.z, r.z_box, nv.Status.SOLVED, "ok", 1)


def test_time_limit_is_checked_after_the_fact_when_not_native():
    with registered_solver(_Slow):
        assert nv.solve(paper_qp(), "slow").success
        res = nv.solve(paper_qp(), "slow", time_limit=1e-3)
        assert res.status is nv.Status.TIME_LIMIT and res.x is not None


# --------------------------------------------------------------------------- errors
def test_unknown_solver_lists_available_and_how_to_install():
    with pytest.raises(nv.UnknownSolverError) as exc:
        nv.solve(paper_qp(), "gurobix")
    msg = str(exc.value)
    assert "gurobix" in msg and "daqp" in msg and "pip install" in msg
    assert isinstance(exc.value, ValueError)
    with pytest.raises(nv.UnknownSolverError, match="qpsolvers cannot reach"):
        nv.solve(paper_qp(), "qpsolvers:nonexistent")


@pytest.mark.parametrize("name", ["daqp", "osqp", "clarabel", "proxsuite"])
def test_unknown_option_lists_the_legal_ones(name):
    with pytest.raises(nv.SolverOptionError) as exc:
        nv.solve(paper_qp(), name, no_such_option=1)
    msg = str(exc.value)
    assert "no_such_option" in msg and "tol" in msg and "max_iter" in msg
    assert name in msg


def test_native_options_pass_when_legal():
    res = nv.solve(paper_qp(), "osqp", polishing=False, eps_abs=1e-3)
    assert res.status in (nv.Status.SOLVED, nv.Status.SOLVED_INACCURATE)
    assert nv.solve(paper_qp(), "clarabel", equilibrate_enable=False).success


# What the back-ends' hand-written mappings passed to their solvers before
# native_settings replaced them, for tol=1e-8, max_iter=50, time_limit=2, verbose=True
# (first) and for the defaults with one native setting overriding ours (second).
OLD_SETTINGS = {
    "osqp": ({"eps_abs": 1e-8, "eps_rel": 0.0, "polishing": True, "verbose": True,
              "max_iter": 50, "time_limit": 2.0},
             {"eps_rel": 1e-3}, {"eps_abs": 1e-6, "eps_rel": 1e-3, "polishing": True,
                                 "verbose": False}),
    "clarabel": ({"tol_feas": 1e-8, "tol_gap_abs": 1e-8, "tol_gap_rel": 0.0, "verbose": True,
                  "presolve_enable": False, "max_iter": 50, "time_limit": 2.0},
                 {"tol_gap_rel": 1e-3}, {"tol_feas": 1e-6, "tol_gap_abs": 1e-6,
                                         "tol_gap_rel": 1e-3, "verbose": False,
                                         "presolve_enable": False}),
    "proxsuite": ({"eps_abs": 1e-8, "eps_rel": 0.0, "check_duality_gap": True,
                   "eps_duality_gap_abs": 1e-8, "eps_duality_gap_rel": 0.0, "verbose": True,
                   "max_iter": 50},
                  {"eps_rel": 1e-3}, {"eps_abs": 1e-6, "eps_rel": 1e-3, "check_duality_gap": True,
                                      "eps_duality_gap_abs": 1e-6, "eps_duality_gap_rel": 0.0,
                                      "verbose": False}),
    "daqp": ({"primal_tol": 1e-8, "dual_tol": 1e-8, "iter_limit": 50, "time_limit": 2.0},
             {"dual_tol": 1e-3}, {"primal_tol": 1e-6, "dual_tol": 1e-3}),
    # qpsolvers:<name> (verbose is solve_problem's own argument, not in these).
    "clarabel*": ({"tol_feas": 1e-8, "tol_gap_abs": 1e-8, "tol_gap_rel": 0.0, "max_iter": 50,
                   "time_limit": 2.0},),
    "cvxopt": ({"feastol": 1e-8, "maxiters": 50},),
    "daqp*": ({"dual_tol": 1e-8, "primal_tol": 1e-8, "iter_limit": 50},),
    "ecos": ({"feastol": 1e-8, "max_iters": 50},),
    "highs": ({"dual_feasibility_tolerance": 1e-8, "primal_feasibility_tolerance": 1e-8,
               "time_limit": 2.0},),
    "hpipm": ({"tol_dual_gap": 1e-8, "tol_eq": 1e-8, "tol_ineq": 1e-8, "tol_stat": 1e-8},),
    "osqp*": ({"eps_abs": 1e-8, "eps_rel": 0.0, "polishing": True, "max_iter": 50,
               "time_limit": 2.0},
              {"eps_abs": 1e-3}, {"eps_abs": 1e-3, "eps_rel": 0.0, "polishing": True}),
    "piqp": ({"eps_abs": 1e-8, "eps_duality_gap_abs": 1e-8, "eps_rel": 0.0,
              "eps_duality_gap_rel": 0.0, "max_iter": 50},),
    "proxqp": ({"eps_abs": 1e-8, "eps_duality_gap_abs": 1e-8, "eps_rel": 0.0,
                "eps_duality_gap_rel": 0.0, "check_duality_gap": True, "max_iter": 50},),
    "qpalm": ({"eps_abs": 1e-8, "eps_rel": 0.0, "max_iter": 50, "time_limit": 2.0},),
    "qpoases": ({"time_limit": 2.0},),
    "quadprog": ({}, {"eps_abs": 1e-3}, {"eps_abs": 1e-3}),
    "scs": ({"eps_abs": 1e-8, "eps_rel": 0.0, "max_iters": 50, "time_limit_secs": 2.0},),
    "sip": ({"eps_abs": 1e-8, "eps_rel": 0.0, "time_limit": 2.0},),
}
NATIVE_BACKENDS = ("osqp", "clarabel", "proxsuite", "daqp")


def _mapped(key: str, options: nv.SolverOptions) -> dict:
    from nmpc_vpc.solvers import native_settings
    from nmpc_vpc.solvers.daqp_backend import daqp_settings
    from nmpc_vpc.solvers.qpsolvers_backend import qpsolvers_entry

    if key == "daqp":
        return daqp_settings(options)
    if key in NATIVE_BACKENDS:
        cls = backend_class(key)
    else:
        cls = qpsolvers_entry(key.rstrip("*"))[1]
    return native_settings(options, cls.COMMON, cls.FIXED)


@pytest.mark.parametrize("key", list(OLD_SETTINGS))
def test_common_options_map_onto_the_same_native_settings_as_before(key):
    full, *override = OLD_SETTINGS[key]
    got = _mapped(key, nv.SolverOptions(tol=1e-8, max_iter=50, time_limit=2, verbose=True))
    assert got == full
    assert all(type(got[k]) is type(v) for k, v in full.items())  # int 2 became 2.0
    if override:
        native, expected = override
        assert _mapped(key, nv.SolverOptions(native=native)) == expected


def test_qpsolvers_settings_reach_solve_problem(monkeypatch):
    import qpsolvers

    seen = {}

    def solve_problem(problem, solver, initvals=None, verbose=False, **kwargs):
        seen.update(kwargs, solver=solver, verbose=verbose)
        return qpsolvers.Solution(problem)

    monkeypatch.setattr(qpsolvers, "solve_problem", solve_problem)
    nv.solve(paper_qp(), "qpsolvers:clarabel", tol=1e-8, max_iter=50, time_limit=2,
             verbose=True)
    assert seen == {**OLD_SETTINGS["clarabel*"][0], "solver": "clarabel", "verbose": True}


def test_native_settings_rejects_an_unknown_common_option():
    from nmpc_vpc.solvers import native_settings

    with pytest.raises(ValueError, match="max_iters"):
        native_settings(nv.SolverOptions(), {"max_iters": "max_iter"})


@pytest.mark.parametrize(("kwargs", "fragment"), [
    ({"tol": -1.0}, "tol"), ({"tol": float("nan")}, "tol"), ({"max_iter": 0}, "max_iter"),
    ({"max_iter": 2.5}, "max_iter"), ({"time_limit": -1}, "time_limit"),
    ({"verbose": "yes"}, "verbose"),
])
def test_bad_common_option_values(kwargs, fragment):
    with pytest.raises(nv.SolverOptionError, match=fragment):
        nv.solve(paper_qp(), "daqp", **kwargs)


def test_bad_warm_start_shape():
    with pytest.raises(nv.SolverOptionError, match="warm_start"):
        nv.solve(paper_qp(), "daqp", warm_start=np.zeros(3))


def test_quiet_by_default(capfd, solver):
    nv.solve(paper_qp(), solver)
    nv.solve(infeasible_qp(), solver, max_iter=5000)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


# --------------------------------------------------------------------------- registry
def test_capability_table_is_complete():
    for name in nv.available_solvers():
        i = nv.solver_info(name)
        assert i.name == name and i.kind and (i.sparse or i.dense or i.structured)
        assert i.version is not None
        assert isinstance(i.as_dict()["warm_start"], bool)


def test_entry_point_plugins_are_loaded(monkeypatch):
    from nmpc_vpc.solvers import registry

    class EP:
        name, value = "liar", "tests:_Liar"

        def load(self):
            return _Liar

    monkeypatch.setattr(registry, "_plugins_loaded", False)
    monkeypatch.setattr(registry, "entry_points", lambda group: [EP()] if group ==
                        registry.ENTRY_POINT_GROUP else [])
    try:
        assert "liar" in nv.available_solvers()
    finally:
        unregister_solver("liar")


def test_a_broken_plugin_warns_and_does_not_break(monkeypatch):
    from nmpc_vpc.solvers import registry

    class EP:
        name, value = "broken", "nowhere:Nothing"

        def load(self):
            raise ImportError("no module named nowhere")

    monkeypatch.setattr(registry, "_plugins_loaded", False)
    monkeypatch.setattr(registry, "entry_points", lambda group: [EP()])
    with pytest.warns(RuntimeWarning, match="broken"):
        names = nv.available_solvers()
    assert "daqp" in names


def test_register_rejects_duplicates_and_non_backends():
    with pytest.raises(ValueError, match="already registered"):
        nv.register_solver(type("D", (_Liar,), {"info": nv.solver_info("daqp")}))
    with pytest.raises(TypeError):
        nv.register_solver(object)  # type: ignore[arg-type]


def test_registered_solver_unregisters_and_restores_what_it_replaced():
    builtin = nv.solver_info("daqp")
    impostor = type("D", (_Liar,), {"info": builtin})
    with pytest.raises(ValueError, match="already registered"):
        with registered_solver(impostor):
            pass
    assert backend_class("daqp") is not impostor
    with pytest.raises(RuntimeError, match="inside"):
        with registered_solver(impostor, replace=True) as info:
            assert info is builtin and backend_class("daqp") is impostor
            raise RuntimeError("inside")
    assert backend_class("daqp") is not impostor and nv.solver_info("daqp") is builtin
    assert nv.solve(paper_qp(), "daqp").success
    with registered_solver(_Liar) as info:
        assert info.name == "liar" and "liar" in nv.available_solvers()
    assert "liar" not in nv.available_solvers()


def test_quiet_without_active_constraints(capfd, exact):
    # OSQP prints about skipped polishing here whatever its verbose flag (osqp#785).
    qp = nv.QP(np.eye(2), np.ones(2), G=[[1.0, 1.0]], h=[10.0], lb=[-10, -10], ub=[10, 10])
    assert nv.solve(qp, exact).success
    s = nv.make_solver(exact)
    for _ in range(3):
        s.solve(qp)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_sparse_input_gives_the_dense_answer(exact):
    import scipy.sparse as sp

    dense = random_qp(11, n=8, m_ineq=10, m_eq=2)
    sparse = nv.QP(sp.csc_matrix(dense.P), dense.q, sp.csr_matrix(dense.G), dense.h,
                   sp.csc_matrix(dense.A), dense.b, dense.lb, dense.ub)
    assert sparse.is_sparse
    assert_agrees(nv.solve(sparse, exact, tol=TOL), reference(dense))
