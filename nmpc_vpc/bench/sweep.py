"""Running many benchmark configurations: inline, in local processes, or on Dask.

Timing runs stay one at a time per worker, so that they do not compete with each other
for a core: a local pool runs one configuration per process at a time, and on a Dask
cluster each worker receives one batch that it runs sequentially. Every row records the
worker that produced it. Non-timing columns do not depend on where a run happened.
"""

from __future__ import annotations

import multiprocessing
import platform
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np

from .closed_loop import RunConfig, run_config

Outcome = tuple[dict[str, Any], dict[str, np.ndarray]]


def _run_batch(configs: Sequence[RunConfig], worker: str | None = None) -> list[Outcome]:
    if worker is None:
        try:
            from distributed import get_worker

            worker = get_worker().address
        except (ImportError, ValueError):
            worker = platform.node()
    return [run_config(c, worker=worker) for c in configs]


def _local_worker(config: RunConfig) -> Outcome:
    pid = multiprocessing.current_process().pid
    return run_config(config, worker=f"{platform.node()}:pid{pid}")


def run_configs(configs: Sequence[RunConfig], jobs: int = 1, scheduler: str | None = None,
                progress: Callable[[int], None] | None = None, timeout: float = 5.0
                ) -> list[Outcome]:
    """Run configurations and return their outcomes in the order given.

    Parameters
    ----------
    configs : sequence of RunConfig
    jobs : int
        Local processes (1: in this process).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); overrides ``jobs``.
    progress : callable, optional
        Called with the number of configurations just finished.
    timeout : float
        Seconds to wait for the Dask scheduler to answer; then :class:`ConnectionError`.
    """
    configs = list(configs)
    tick = progress or (lambda k: None)
    if scheduler is not None:
        return _run_dask(configs, scheduler, tick, timeout)
    if jobs <= 1:
        out = []
        for c in configs:
            out.append(run_config(c))
            tick(1)
        return out
    results: list[Outcome | None] = [None] * len(configs)
    ctx = multiprocessing.get_context("spawn")  # a clean interpreter per worker
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        futures = {pool.submit(_local_worker, c): i for i, c in enumerate(configs)}
        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            tick(1)
    return [r for r in results if r is not None]


def _run_dask(configs: list[RunConfig], address: str, tick: Callable[[int], None],
              timeout: float) -> list[Outcome]:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError as exc:  # pragma: no cover - optional dependency
        raise RuntimeError("--scheduler needs dask.distributed: pip install 'nmpc-vpc[cluster]'"
                           ) from exc
    try:
        client = Client(address, timeout=f"{timeout}s")
    except (OSError, TimeoutError) as exc:
        raise ConnectionError(f"cannot connect to the Dask scheduler at {address} within "
                              f"{timeout:g} s ({(str(exc) or type(exc).__name__).splitlines()[0]}"
                              "); check the address, and that a Dask scheduler runs there"
                              ) from exc
    with client:
        workers = sorted(client.scheduler_info()["workers"])
        if not workers:
            raise RuntimeError(f"the Dask scheduler at {address} has no workers.")
        # Round-robin batches, one per worker, each run sequentially on its worker.
        batches = {w: [i for i in range(len(configs)) if i % len(workers) == k]
                   for k, w in enumerate(workers)}
        futures = {client.submit(_run_batch, [configs[i] for i in idx], pure=False,
                                 workers=[w], allow_other_workers=False): idx
                   for w, idx in batches.items() if idx}
        results: list[Outcome | None] = [None] * len(configs)
        for fut in dask_completed(list(futures)):
            for i, outcome in zip(futures[fut], fut.result(), strict=True):
                results[i] = outcome
            tick(len(futures[fut]))
    return [r for r in results if r is not None]
