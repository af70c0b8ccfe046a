"""Many closed loops at once: :func:`simulate_batch`, the batch form of ``simulate``.

>>> import numpy as np, nmpc_vpc as nv
>>> sc = nv.scenarios.paper_circle()
>>> runs = nv.simulate_batch(sc, x0=sc.x0 + np.array([[0, 0, 0], [0.05, 0, 0]]),
...                          duration=2.0)
>>> len(runs), runs[1].state.shape
(2, (21, 3))

Each run is the closed loop :func:`~nmpc_vpc.simulate` would record for its controller,
initial state and seed (the same arrays, to the last bit), and its :class:`SimResult`
feeds the same metrics, plots and files. The controllers' steps are batched
(:class:`~nmpc_vpc.ControllerBatch`): one call per sample time steps every run.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from .batch import ControllerBatch
from .checks import is_integer
from .controller import NMPC
from .errors import ModelError
from .scenarios import Scenario, get_scenario
from .sim_result import SimResult
from .simulate import ClosedLoop, controller_settings, make_controller


def simulate_batch(
    scenario: Scenario | str | None = None,
    *,
    size: int | None = None,
    x0: Any = None,
    seeds: Sequence[int] | None = None,
    parameters: Sequence[Mapping[str, Any]] | None = None,
    controllers: Sequence[NMPC] | None = None,
    threads: int | None = None,
    duration: float | None = None,
    plant: str = "auto",
    input_noise: Any = None,
    disturbance: Any = None,
    record_qps: bool = False,
    on_step: Callable[[int, int], None] | None = None,
    **controller_options: Any,
) -> list[SimResult]:
    """Run ``B`` closed loops of one scenario together, their steps batched.

    ``B`` is given by whichever of ``size``, ``x0``, ``seeds``, ``parameters`` and
    ``controllers`` vary per run (all that are given must agree).

    Parameters
    ----------
    scenario : Scenario or str
        The experiment, as for :func:`~nmpc_vpc.simulate`.
    size : int, optional
        ``B``, when nothing else varies (``B`` identical runs, seeds ``0..B-1``).
    x0 : (nx,) or (B, nx) array_like, optional
        The initial state of every run, or of each (default: the scenario's).
    seeds : sequence of int, optional
        Each run's noise seed (default ``0..B-1``), for ``input_noise`` and
        ``disturbance``.
    parameters : sequence of mappings, optional
        Each run's stage parameters: ``{block: values}`` given to its controller's
        :meth:`~nmpc_vpc.NMPC.set_parameters` (``"p"``, ``"y_ref"``, ...).
    controllers : sequence of NMPC, optional
        Ready controllers, one per run (then no controller options may be given).
    threads : int, optional
        Threads for the batched kernels (default: one per 64 runs, at most the cores).
    duration, plant, input_noise, disturbance, record_qps
        As :func:`~nmpc_vpc.simulate`, for every run.
    on_step : callable, optional
        ``on_step(k, K)`` after each batched step.
    **controller_options
        Controller settings for every run, as :func:`~nmpc_vpc.simulate` takes them
        (``solver``, ``formulation``, ``horizon``, ...).

    Returns
    -------
    list of SimResult
        One per run, in order; ``meta["batch"]`` records its index, the batch's size and
        threads, the median wall time of a batched step (the first, which sets the
        controllers up, left out) and the throughput, ``B`` control steps per that time.
    """
    if isinstance(scenario, str):
        scenario = get_scenario(scenario)
    for wrong, right in (("seed", "seeds"), ("controller", "controllers")):
        if wrong in controller_options:
            raise ModelError(f"simulate_batch takes {right}= (one per run), not {wrong}=.")
    if scenario is None and controllers is None:
        raise ModelError("simulate_batch needs a scenario, or controllers with x0 and "
                         "duration.")
    B = _batch_size(size, x0, seeds, parameters, controllers)
    given = controller_settings(**controller_options)
    if controllers is not None:
        if given:
            raise ModelError(f"simulate_batch got controllers and controller options "
                             f"{sorted(given)}: configure the controllers instead.")
        ctrls = list(controllers)
    else:
        ctrls = [make_controller(scenario, None, given) for _ in range(B)]
    batch = ControllerBatch(ctrls, threads=threads)
    starts = _initial_states(x0, B)
    run_seeds = list(range(B)) if seeds is None else _seeds(seeds)
    if parameters is not None:
        for b, entry in enumerate(parameters):
            if not isinstance(entry, Mapping):
                raise ModelError(f"parameters[{b}] is a {type(entry).__name__}: give one "
                                 "{block: values} mapping per run, e.g. {'y_ref': [...]}.")
    loops = []
    for b, ctrl in enumerate(ctrls):
        if parameters is not None:
            for name, values in parameters[b].items():
                ctrl.set_parameters(values, name)
        loops.append(ClosedLoop(
            scenario, ctrl, given, duration=duration, x0=starts[b], plant=plant,
            input_noise=input_noise, disturbance=disturbance, seed=run_seeds[b],
            record_qps=record_qps, meta={"batch": {"index": b, "size": B,
                                                   "threads": batch.threads}}))
    K = loops[0].K
    if any(loop.K != K or loop.ctrl.dt != ctrls[0].dt for loop in loops):
        raise ModelError("simulate_batch: the runs differ in dt or length; a batch steps "
                         "every run at the same sample times.")
    walls = np.zeros(K)
    for k in range(K):
        X = np.array([loop.x for loop in loops])
        U, info = batch.step(X, loops[0].time[k])
        walls[k] = info.wall_time
        for b, loop in enumerate(loops):
            loop.record(k, U[b], info[b])
        if on_step is not None:
            on_step(k, K)
    steady = walls[1:] if K > 1 else walls  # the first step sets the controllers up
    wall = float(np.median(steady)) if K else float("nan")
    for loop in loops:
        loop.extra_meta["batch"].update(step_wall_median=wall,
                                        throughput=B / wall if wall > 0 else float("nan"))
    results = []
    for loop in loops:  # not a comprehension: its frame would move the warnings' location
        results.append(loop.result())
    return results


def _batch_size(size: int | None, x0: Any, seeds: Sequence[int] | None,
                parameters: Sequence[Mapping[str, Any]] | None,
                controllers: Sequence[NMPC] | None) -> int:
    """``B`` from what varies per run; a ModelError naming the two that disagree."""
    given: dict[str, int] = {}
    if size is not None:
        if not is_integer(size) or size < 1:
            raise ModelError(f"size = {size!r}: give the number of runs, a positive integer.")
        given["size"] = int(size)
    if x0 is not None and np.ndim(x0) == 2:
        given["x0"] = int(np.shape(x0)[0])
    for name, seq in (("seeds", seeds), ("parameters", parameters),
                      ("controllers", controllers)):
        if seq is not None:
            try:
                given[name] = len(seq)
            except TypeError as exc:
                raise ModelError(f"{name} = {seq!r}: give a sequence, one entry per run."
                                 ) from exc
    if not given:
        raise ModelError("simulate_batch needs the runs: size, x0 of shape (B, nx), seeds, "
                         "parameters or controllers.")
    sizes = set(given.values())
    if len(sizes) > 1:
        raise ModelError("simulate_batch: " + ", ".join(f"{k} gives {v} runs"
                                                        for k, v in given.items())
                         + "; they must agree.")
    B = sizes.pop()
    if B < 1:
        raise ModelError("simulate_batch: no runs (" + ", ".join(given) + " is empty).")
    return B


def _initial_states(x0: Any, B: int) -> list[Any]:
    """Each run's initial state (None: the scenario's); a bad row is named."""
    if x0 is None:
        return [None] * B
    if np.iscomplexobj(x0):
        raise ModelError("x0 is complex: an initial state is real numbers.")
    try:
        arr = np.asarray(x0, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"x0 = {x0!r}: give one state (nx,) or one per run (B, nx).") from exc
    if arr.ndim == 2:
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if bad.size:
            raise ModelError(f"x0[{bad[0]}] = {arr[bad[0]]!r}: initial states must be finite.")
        return [arr[b] for b in range(B)]
    return [arr] * B


def _seeds(seeds: Sequence[int]) -> list[int]:
    """The runs' seeds: non-negative integers (numpy's generators take no others)."""
    try:
        values = list(seeds)
    except TypeError as exc:
        raise ModelError(f"seeds = {seeds!r}: give one non-negative integer per run.") from exc
    for b, s in enumerate(values):
        if not is_integer(s) or s < 0:
            raise ModelError(f"seeds[{b}] = {s!r}: give a non-negative integer.")
    return [int(s) for s in values]


__all__ = ["simulate_batch"]
