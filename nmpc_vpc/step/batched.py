"""Many compiled steps in one call: :func:`batch_kernel`, threads over the controllers.

Each controller keeps its own compiled step (its context, memory, build buffers and
solver workspace: :class:`~.compiled.CompiledStep`), so the controllers of a batch are
independent and the kernel only runs :func:`~.compiled.step_kernel` for each of them,
spread over numba's threads. A controller's step in a batch is the same machine code on
the same data as its step alone: the results are identical, bit for bit
(``tests/test_batch.py``). What the batch saves is the Python walk over the controllers
(a thousand stepped one at a time from Python cost 14-20 us each, where one alone takes
5-9 us: their objects have left the caches by their next turn) and the second core.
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

    from .._native import i64_array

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


#: A batch code: the controller's step has work to do in Python first (not ready).
STEP_NOT_READY = -1


@njit(cache=True, nogil=True, parallel=True)
def batch_kernel(ctxs, X, t, recs, codes, seconds):  # pragma: no cover - compiled
    """The compiled step of every controller ``b`` whose step is ready, in parallel.

    ``ctxs[b]`` is the address of controller ``b``'s context (0: none), ``X[b]``,
    ``t[b]`` its state and time, ``recs[b]`` its record (zeros on entry, at least its
    layout's length). ``codes[b]`` receives the step kernel's return code, or
    ``STEP_NOT_READY`` (nothing done: :func:`~.compiled.ready` is false), and
    ``seconds[b]`` the time of its step (its kernel's, on its thread).
    """
    for b in prange(ctxs.shape[0]):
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
BATCH_SIGNATURE = ("int64(int64[::1], float64[:, ::1], float64[::1], float64[:, ::1], "
                   "int64[::1], float64[::1])")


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


def run_batch(ctxs: np.ndarray, X: np.ndarray, t: np.ndarray, recs: np.ndarray,
              threads: int) -> tuple[np.ndarray, np.ndarray]:
    """Run :func:`batch_kernel` on ``threads`` threads; ``(codes, seconds)`` per
    controller. The caller keeps the contexts' owners alive."""
    kernel = load_batch_kernel()
    codes = np.empty(ctxs.shape[0], dtype=np.int64)
    seconds = np.zeros(ctxs.shape[0])
    before = get_num_threads()  # numba's count for this thread: restored after the call
    if before == threads:
        kernel(ctxs, X, t, recs, codes, seconds)
        return codes, seconds
    set_num_threads(threads)
    try:
        kernel(ctxs, X, t, recs, codes, seconds)
    finally:
        set_num_threads(before)
    return codes, seconds


__all__ = ["BATCH_SIGNATURE", "STEP_NOT_READY", "STEP_SIGNATURE", "batch_kernel",
           "load_batch_kernel", "max_threads", "run_batch"]
