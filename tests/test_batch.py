"""Batched stepping (nmpc_vpc.batch): every controller of a batch takes the step it would
take alone, bit for bit, through every path (batched kernel, Python step, failure policy).
"""

from __future__ import annotations

import numpy as np
import pytest

import nmpc_vpc as nv
from nmpc_vpc import codegen, jit

pytestmark = pytest.mark.skipif(codegen.compiler() is None or not jit.HAVE_NUMBA,
                                reason="needs a C compiler and numba (not disabled)")

SC = nv.scenarios.paper_figure8()
#: The compiled step needs the build function in C ("jit": compiled in memory).
OPTIONS = {**SC.controller, "formulation": "rti", "codegen": "jit"}


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("NMPC_VPC_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def _make(solver: str = "daqp", **options) -> nv.NMPC:
    return nv.NMPC(SC.model, SC.reference, **{**OPTIONS, "solver": solver, **options})


def _states(B: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.asarray(SC.x0, float) + 0.05 * rng.standard_normal((B, 3))


def _same_step(u_a, info_a, u_b, info_b) -> None:
    np.testing.assert_array_equal(u_a, u_b)
    assert info_a.fallback == info_b.fallback
    ra, rb = info_a.result, info_b.result
    assert (ra is None) == (rb is None)
    if ra is not None:
        assert ra.status == rb.status and ra.iterations == rb.iterations
        np.testing.assert_array_equal(ra.x, rb.x)
        np.testing.assert_array_equal(ra.residuals, rb.residuals)
    np.testing.assert_array_equal(info_a.predicted_states, info_b.predicted_states)
    assert info_a.qp_iterations == info_b.qp_iterations


def _run_pair(batch: nv.ControllerBatch, twins: list[nv.NMPC], steps: int, seed: int = 0,
              between=None):
    """Step the batch and each twin alone on the same states; compare every step."""
    X = _states(len(batch), seed)
    Xs = X.copy()
    batched = []
    for k in range(steps):
        t = 0.1 * k
        if between is not None:
            between(k)
        U, info = batch.step(X, t)
        batched.append(info.batched.copy())
        for b, c in enumerate(twins):
            u, i1 = c.step(Xs[b].copy(), t)
            _same_step(U[b], info[b], u, i1)
            assert info.success[b] == (i1.result is not None and i1.result.success)
            Xs[b] = SC.model.exact_step(Xs[b], u, SC.dt)
        X = np.array([SC.model.exact_step(X[b], U[b], SC.dt) for b in range(len(batch))])
    for b, c in enumerate(twins):
        assert batch[b].fallbacks == c.fallbacks, b
    return np.array(batched)


@pytest.mark.parametrize("solver", ["daqp", "vpcdnn"])
def test_batch_equals_each_controller_alone(solver):
    B = 5
    batch = nv.ControllerBatch.replicate(B, SC.model, SC.reference, **OPTIONS,
                                         solver=solver)
    twins = [_make(solver) for _ in range(B)]
    batched = _run_pair(batch, twins, 25)
    assert not batched[0].any()  # a first step sets the compiled step up, in Python
    assert batched[1:].all()  # then every step runs in the batch kernel


@pytest.mark.parametrize("solver", ["daqp", "vpcdnn"])
def test_the_prefetched_regions_are_the_steps_arrays(solver):
    """What the batch prefetches for a controller: its context, memory, build buffers and
    the stage's arrays, each whole; and a prefetch of any address is harmless."""
    from nmpc_vpc.step.batched import prefetch_regions

    ctrl = _make(solver)
    ctrl.step(np.asarray(SC.x0, float), 0.0)
    cs = ctrl.kernel_step
    regions = {(int(a), int(size)) for a, size in cs.regions}
    for a in (cs.ctx, cs.memory.array, *cs.condensed.outputs, *cs.stage.arrays()):
        assert (a.ctypes.data, a.nbytes) in regions
    assert (cs.regions[:, 1] > 0).all()
    prefetch_regions(np.array([0, 4096, 1 << 47, 256, 8, 64, 0, 0, 1, 1 << 20],
                              dtype=np.int64))  # nowhere, unmapped: no fault; ends at 0, 0


def test_threads_do_not_change_results():
    B = 6
    one = nv.ControllerBatch([_make("vpcdnn") for _ in range(B)], threads=1)
    two = nv.ControllerBatch([_make("vpcdnn") for _ in range(B)], threads=2)
    X = _states(B, 3)
    for k in range(10):
        U1, _ = one.step(X, 0.1 * k)
        U2, _ = two.step(X, 0.1 * k)
        np.testing.assert_array_equal(U1, U2)
        X = np.array([SC.model.exact_step(X[b], U1[b], SC.dt) for b in range(B)])


def test_mixed_batch_with_failures_python_steps_and_resets():
    """Different solvers, a network capped at one step (its QPs fail: the failure policy
    answers, within the bounds), a controller without a compiled step, and a reset of
    one member mid-run: each still equals its twin."""
    kinds = [dict(solver="daqp"), dict(solver="vpcdnn"),
             dict(solver="vpcdnn", solver_options={"max_iter": 1}),
             dict(solver="daqp", compiled_step=False), dict(solver="vpcdnn", horizon=5)]
    batch = nv.ControllerBatch([_make(**k) for k in kinds])
    twins = [_make(**k) for k in kinds]

    def between(k):
        if k == 12:
            batch[1].reset()
            twins[1].reset()
        if k == 15:
            batch[0].warm_start = twins[0].warm_start = False

    batched = _run_pair(batch, twins, 20, seed=1, between=between)
    assert not batched[:, 3].any()  # no compiled step: always the Python step
    assert batched[13:, 0].all() and not batched[12, 1] and batched[14:, 1].all()
    assert batch[2].fallbacks["shifted_plan"] + batch[2].fallbacks["reference_input"] > 0


def test_fallback_inputs_respect_the_bounds():
    B = 4
    batch = nv.ControllerBatch([_make("vpcdnn", solver_options={"max_iter": 1})
                                for _ in range(B)])
    X = _states(B, 2)
    lim = batch[0].input_limits
    lb, ub = lim["w_lb"], lim["w_ub"]
    failed = 0
    for k in range(15):
        U, info = batch.step(X, 0.1 * k)
        assert np.isfinite(U).all() and (U >= lb - 1e-12).all() and (U <= ub + 1e-12).all()
        failed += int((~info.success).sum())
        for b in np.flatnonzero(~info.success):
            assert info[b].fallback in ("shifted_plan", "reference_input")
        X = np.array([SC.model.exact_step(X[b], U[b], SC.dt) for b in range(B)])
    assert failed > 0


def test_batch_info():
    batch = nv.ControllerBatch.replicate(3, SC.model, SC.reference, **OPTIONS)
    X = _states(3)
    batch.step(X, 0.0)
    U, info = batch.step(X, 0.1)
    assert len(info) == 3 and info.threads >= 1 and info.wall_time > 0
    assert info.throughput > 0 and (info.step_time > 0).all()
    assert [i.result.status.value for i in info] == ["solved"] * 3
    np.testing.assert_array_equal(info[-1].u, U[2])
    with pytest.raises(IndexError, match="controller 3 of a batch of 3"):
        info[3]
    np.testing.assert_array_equal(info.t, [0.1] * 3)


def test_bad_input_is_named():
    batch = nv.ControllerBatch([_make(), _make()])
    with pytest.raises(nv.ModelError, match=r"shape \(3,\).*\(2, 3\)"):
        batch.step(np.zeros(3), 0.0)
    X = _states(2)
    X[1, 2] = np.nan
    with pytest.raises(nv.ModelError, match=r"X\[1\]"):
        batch.step(X, 0.0)
    with pytest.raises(nv.ModelError, match="complex"):
        batch.step(X.astype(complex), 0.0)
    with pytest.raises(nv.ModelError, match=r"t\[1\] is not finite"):
        batch.step(_states(2), [0.0, np.inf])
    with pytest.raises(nv.ModelError, match="one time, or one per controller"):
        batch.step(_states(2), [0.0, 0.1, 0.2])
    with pytest.raises(nv.ModelError, match="at least one"):
        nv.ControllerBatch([])
    c = _make()
    with pytest.raises(nv.ModelError, match=r"controllers\[1\] is given twice"):
        nv.ControllerBatch([c, c])
    with pytest.raises(nv.ModelError, match=r"controllers\[1\] has nx = 4"):
        nv.ControllerBatch([c, nv.NMPC(nv.scenarios.get_scenario("cartpole").problem)])
    with pytest.raises(nv.ModelError, match="threads = 0"):
        nv.ControllerBatch([c], threads=0)
    with pytest.raises(nv.ModelError, match="size = 0"):
        nv.ControllerBatch.replicate(0, SC.model, SC.reference)
    with pytest.raises(nv.ModelError, match=r"controllers\[0\] is a str"):
        nv.ControllerBatch(["daqp"])


# ---------------------------------------------------------------- simulate_batch
def test_simulate_batch_equals_simulate_per_run():
    X0 = np.asarray(SC.x0, float) + np.array([[0.0, 0.0, 0.0], [0.05, -0.02, 0.1]])
    kw = dict(solver="vpcdnn", formulation="rti", codegen="jit", duration=3.0,
              input_noise=0.01)
    runs = nv.simulate_batch(SC, x0=X0, seeds=[4, 7], **kw)
    assert [r.meta["batch"]["index"] for r in runs] == [0, 1]
    for b, seed in enumerate([4, 7]):
        one = nv.simulate(SC, x0=X0[b], seed=seed, **kw)
        for name in ("state", "input", "success", "residual", "qp_iterations", "fallback",
                     "status", "w", "w_prev", "error"):
            np.testing.assert_array_equal(getattr(runs[b], name), getattr(one, name), name)
        assert runs[b].meta["seed"] == seed
        assert runs[b].metrics.rmse_position == one.metrics.rmse_position


def test_simulate_batch_parameter_sweep():
    sc = nv.scenarios.get_scenario("cartpole")
    setpoints = [{"y_ref": [0.0, 0.0, 0.0, 0.0, 0.0]}, {"y_ref": [0.3, 0.0, 0.0, 0.0, 0.0]}]
    size = nv.NMPC(sc.problem).parameters.size("y_ref")
    setpoints = [{"y_ref": np.r_[v["y_ref"][:1], np.zeros(size - 1)]} for v in setpoints]
    runs = nv.simulate_batch(sc, parameters=setpoints, duration=1.0)
    for b in range(2):
        ctrl = nv.NMPC(sc.problem)
        ctrl.set_parameters(setpoints[b]["y_ref"], "y_ref")
        one = nv.simulate(sc, controller=ctrl, duration=1.0, seed=b)
        np.testing.assert_array_equal(runs[b].state, one.state)
        np.testing.assert_array_equal(runs[b].output_reference, one.output_reference)
    assert not np.array_equal(runs[0].state, runs[1].state)


def test_simulate_batch_bad_input():
    with pytest.raises(nv.ModelError, match="x0 gives 2 runs, seeds gives 3 runs"):
        nv.simulate_batch(SC, x0=np.zeros((2, 3)), seeds=[0, 1, 2])
    with pytest.raises(nv.ModelError, match="needs the runs"):
        nv.simulate_batch(SC)
    with pytest.raises(nv.ModelError, match="size = 0"):
        nv.simulate_batch(SC, size=0)
    with pytest.raises(nv.ModelError, match="controllers and controller options"):
        nv.simulate_batch(SC, controllers=[_make()], solver="daqp")
    with pytest.raises(nv.ModelError, match=r"x0 = .*give 3 finite numbers"):
        nv.simulate_batch(SC, x0=np.zeros((2, 4)))


def test_threads_default_and_setting():
    from nmpc_vpc.batch import PER_THREAD
    from nmpc_vpc.step.batched import max_threads

    small = nv.ControllerBatch([_make() for _ in range(3)])
    assert small.threads == 1  # waking a thread costs more than three steps
    assert PER_THREAD * max_threads() > 3
    small.threads = max_threads()
    assert small.threads == max_threads()
    with pytest.raises(nv.ModelError, match="threads = 99"):
        small.threads = 99
    with pytest.raises(nv.ModelError, match="threads = True"):
        small.threads = True


def test_read_only_states_and_fixed_members():
    batch = nv.ControllerBatch([_make(), _make()])
    X = _states(2)
    X.flags.writeable = False  # NMPC.step takes a read-only state; so does the batch
    batch.step(X, 0.0)
    U, info = batch.step(X, 0.1)
    assert info.batched.all() and np.isfinite(U).all()
    assert isinstance(batch.controllers, tuple)
    with pytest.raises(AttributeError):
        batch.controllers = [_make()]
    with pytest.raises(nv.ModelError, match=r"t = '0\.1'"):
        batch.step(_states(2), "0.1")
    with pytest.raises(nv.ModelError, match="t = True"):
        batch.step(_states(2), True)


def test_reset_checks_every_row_first():
    batch = nv.ControllerBatch([_make(), _make()])
    X = _states(2)
    batch.step(X, 0.0)
    batch.step(X, 0.1)
    with pytest.raises(nv.ModelError, match=r"u0\[1\]"):
        batch.reset([[0.0, 0.0], [np.nan, 0.0]])
    assert batch[0].kernel_step is not None  # nothing was reset
    batch.reset([[0.1, 0.0], [0.0, 0.1]])
    np.testing.assert_array_equal(batch[1].memory.u_prev, [0.0, 0.1])


def test_a_raising_member_does_not_stop_the_others():
    """A controller whose step raises (its reference, sampled from Python each step,
    fails once): the others take their step, and the error says which and carries
    their inputs."""
    circle = nv.scenarios.paper_circle()
    ref = nv.references.waypoints(circle.reference.sample(np.arange(0, 12, 0.5))[:, :2],
                                  speed=0.3)
    armed = {"on": False}
    sample = ref.sample

    def flaky_sample(*args, **kwargs):
        if armed["on"]:
            armed["on"] = False
            raise RuntimeError("sensor dropout")
        return sample(*args, **kwargs)

    ref.sample = flaky_sample
    opts = dict(codegen="jit", formulation="ltv", solver="daqp")
    flaky = nv.NMPC(circle.model, ref, **opts)
    assert flaky.parameters.dynamic  # its steps run in Python, never batched
    others = [nv.NMPC(circle.model, circle.reference, **opts) for _ in range(2)]
    twins = [nv.NMPC(circle.model, circle.reference, **opts) for _ in range(2)]
    batch = nv.ControllerBatch([others[0], flaky, others[1]])
    X = np.tile(np.asarray(circle.x0, float), (3, 1))
    raised = 0
    for k in range(6):
        t = 0.1 * k
        armed["on"] = k == 3
        try:
            U, info = batch.step(X, t)
        except nv.BatchStepError as exc:
            raised += 1
            assert sorted(exc.failed) == [1] and "controllers [1]" in str(exc)
            assert isinstance(exc.failed[1], RuntimeError)
            U, info = exc.inputs, exc.info
            assert np.isnan(U[1]).all() and not info.success[1]
            with pytest.raises(LookupError, match="controller 1 has no report"):
                info[1]
            assert info[0].u is not None
        for j, tw in zip((0, 2), twins, strict=True):
            u, _ = tw.step(X[j].copy(), t)
            np.testing.assert_array_equal(U[j], u)  # stepped once, as alone
        X = np.array([circle.model.exact_step(X[b], np.nan_to_num(U[b]), circle.dt)
                      for b in range(3)])
    assert raised == 1


def test_simulate_batch_names_what_is_wrong():
    sc = nv.scenarios.paper_circle()
    cases = [(dict(seed=3, size=2), "takes seeds="), (dict(seeds=[0.5]), r"seeds\[0\] = 0.5"),
             (dict(seeds=3), "seeds = 3: give a sequence"),
             (dict(parameters=[[1.0]]), r"parameters\[0\] is a list"),
             (dict(x0=np.array([[0.0, 0, 0], [np.nan, 0, 0]])), r"x0\[1\]"),
             (dict(x0=np.zeros((2, 3)) + 0j), "complex"),
             (dict(size=2, duration=0.04), "shorter than half a sample"),
             (dict(size=2, duration=float("nan")), "positive, finite")]
    for kw, message in cases:
        with pytest.raises(nv.ModelError, match=message):
            nv.simulate_batch(sc, **kw)
    with pytest.raises(nv.ModelError, match="needs a scenario"):
        nv.simulate_batch(None, size=2)


def test_low_success_warning_points_at_the_caller():
    sc = nv.scenarios.paper_circle()
    with pytest.warns(nv.LowSuccessWarning) as caught:
        nv.simulate(sc, solver="vpcdnn-paper", formulation="ltv", duration=1.0)
    assert caught[0].filename == __file__
    with pytest.warns(nv.LowSuccessWarning) as caught:
        nv.simulate_batch(sc, size=2, solver="vpcdnn-paper", formulation="ltv", duration=1.0)
    assert caught[0].filename == __file__
