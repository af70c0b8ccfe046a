"""Many compiled steps in one call: :func:`batch_kernel`, threads over the controllers.

Each controller keeps its own compiled step (its context, memory, build buffers and
solver workspace: :class:`~.compiled.CompiledStep`), so the controllers of a batch are
independent and the kernel only runs :func:`~.compiled.step_kernel` for each of them,
spread over numba's threads. A controller's step in a batch is the same machine code on
the same data as its step alone: the results are identical, bit for bit
(``tests/test_batch.py``). What the batch saves is the Python walk over the controllers
(a thousand stepped one at a time from Python cost 14-20 us each, where one alone takes
5-9 us: their objects have left the caches by their next turn) and the second core.

A thousand controllers' arrays (7 KB each at N = 3) do not stay in the caches from one
step to the next either, and each of a step's thirty arrays begins with a cache miss.
So while a thread steps controller ``b`` it asks the CPU to fetch controller ``b + 1``'s
arrays (their ``regions``, :attr:`~.compiled.CompiledStep.regions`; a prefetch is a hint:
it changes no result). Measured on the figure 8 at N = 3, B = 1024: 20-22 % less time
per controller, with one thread or two, for DAQP and vpcdnn alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import _native, kkt
from ..jit import HAVE_NUMBA, njit, refresh_stale_caches
from . import compiled, core, layout
from .compiled import (
    CTX_LEN,
    CTX_REC_LEN,
    STEP_SIGNATURE,
    load_step_kernel,
    now,
    ready,
    step_kernel,
)

if HAVE_NUMBA:
    from numba import config, get_num_threads, prange, set_num_threads

    from .._native import i64_array, prefetch

    def max_threads() -> int:
        """The threads numba may use here (``NUMBA_NUM_THREADS``, default the cores)."""
        return int(config.NUMBA_NUM_THREADS)
else:  # pragma: no cover - exercised with NMPC_VPC_NO_JIT=1
    prange = range

    def max_threads() -> int:
        """One thread without numba."""
        return 1

    def get_num_threads() -> int:
        """One thread without numba."""
        return 1

    def set_num_threads(n: int) -> None:
        """Nothing to set without numba."""

    def prefetch(address: int) -> None:
        """Nothing to prefetch without numba."""


#: A batch code: the controller's step has work to do in Python first (not ready).
STEP_NOT_READY = -1
#: Bytes per cache line, the prefetches' stride (64 on x86-64 and most ARM cores).
CACHE_LINE = 64


@njit(cache=True, nogil=True)
def prefetch_regions(regions):  # pragma: no cover - compiled
    """Prefetch every cache line of the ``(address, bytes)`` pairs in ``regions`` (a
    flat row; a pair of zeros ends it)."""
    for r in range(0, regions.shape[0] - 1, 2):
        start, size = regions[r], regions[r + 1]
        if size == 0:
            return
        for offset in range(0, size, CACHE_LINE):
            prefetch(start + offset)


@njit(cache=True, nogil=True, parallel=True)
def batch_kernel(ctxs, regions, X, t, recs, codes, seconds):  # pragma: no cover - compiled
    """The compiled step of every controller ``b`` whose step is ready, in parallel.

    ``ctxs[b]`` is the address of controller ``b``'s context (0: none), ``regions[b]``
    its step's arrays (flattened ``regions``, padded with zeros), ``X[b]``, ``t[b]`` its
    state and time, ``recs[b]`` its record (zeros on entry, at least its layout's
    length). ``codes[b]`` receives the step kernel's return code, or ``STEP_NOT_READY``
    (nothing done: :func:`~.compiled.ready` is false), and ``seconds[b]`` the time of
    its step (its kernel's, on its thread).
    """
    B = ctxs.shape[0]
    for b in prange(B):
        if b + 1 < B:  # the next controller's arrays come in while this one steps
            prefetch_regions(regions[b + 1])
        codes[b] = STEP_NOT_READY
        if ctxs[b] == 0:
            continue
        ctx = i64_array(ctxs[b], CTX_LEN)
        if ctx[CTX_REC_LEN] > recs.shape[1] or not ready(ctx):
            continue
        ta = now(ctx)
        codes[b] = step_kernel(ctx, X[b], t[b], recs[b])
        seconds[b] = (now(ctx) - ta) * 1e-9
    return 0


if HAVE_NUMBA:  # the kernel compiles the step kernel's code (and its imports) into its own
    refresh_stale_caches(globals(), [__file__, compiled.__file__, core.__file__,
                                     layout.__file__, kkt.__file__, _native.__file__],
                         "batch_step")

#: The batch kernel's argument types.
BATCH_SIGNATURE = ("int64(int64[::1], int64[:, ::1], float64[:, ::1], float64[::1], "
                   "float64[:, ::1], int64[::1], float64[::1])")


#: The compiled batch kernel, once loaded (a dispatcher's ``signatures`` costs about
#: 10 us to read: not per step).
_LOADED: list[Any] = []


def load_batch_kernel() -> Any:
    """The batch kernel, compiled (or loaded from numba's disk cache) now: about 20 s on
    the first use on a machine, well under a second from the cache."""
    if not _LOADED:
        load_step_kernel()
        if not batch_kernel.signatures:
            batch_kernel.compile(BATCH_SIGNATURE)
            batch_kernel.disable_compile()
        _LOADED.append(batch_kernel)
    return _LOADED[0]


def run_batch(ctxs: np.ndarray, regions: np.ndarray, X: np.ndarray, t: np.ndarray,
              recs: np.ndarray, threads: int) -> tuple[np.ndarray, np.ndarray]:
    """Run :func:`batch_kernel` on ``threads`` threads; ``(codes, seconds)`` per
    controller. The caller keeps the contexts' owners alive."""
    kernel = load_batch_kernel()
    codes = np.empty(ctxs.shape[0], dtype=np.int64)
    seconds = np.zeros(ctxs.shape[0])
    before = get_num_threads()  # numba's count for this thread: restored after the call
    if before == threads:
        kernel(ctxs, regions, X, t, recs, codes, seconds)
        return codes, seconds
    set_num_threads(threads)
    try:
        kernel(ctxs, regions, X, t, recs, codes, seconds)
    finally:
        set_num_threads(before)
    return codes, seconds


__all__ = ["BATCH_SIGNATURE", "CACHE_LINE", "STEP_NOT_READY", "STEP_SIGNATURE",
           "batch_kernel", "load_batch_kernel", "max_threads", "prefetch_regions", "run_batch"]
