"""Compiled kernels for the hot path of a control loop (numba, cached on disk).

Small dense QPs are solved thousands of times per closed-loop run; at that size
every numpy call costs 1-4 us of Python overhead, so the KKT check written with numpy
(:meth:`nmpc_vpc.QP.residuals`, the reference implementation) costs ~90 us, ten
times a DAQP solve. These loops do the same arithmetic in well under a microsecond.
Each kernel is tested against its numpy twin. ``NMPC_VPC_NO_JIT=1`` disables them
(the numpy paths then run everywhere).
"""

from __future__ import annotations

import math
import os

import numpy as np

try:  # numba is a dependency, but a broken install must not break the toolkit
    if os.environ.get("NMPC_VPC_NO_JIT"):
        raise ImportError("disabled by NMPC_VPC_NO_JIT")
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised with NMPC_VPC_NO_JIT=1
    HAVE_NUMBA = False

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        def wrap(f):
            return f

        return wrap if not (args and callable(args[0])) else args[0]


def refresh_stale_caches(namespace: dict, sources: list[str], tag: str) -> bool:
    """Flush the disk caches of the cached kernels in ``namespace`` if ``sources`` changed.

    Numba discards a cached kernel when the kernel's own file changes, not when a
    kernel it calls from another file does (its code is compiled into the caller's), so
    after an edit or an upgrade of, e.g., :func:`dense_kkt`, a caller in another module
    would keep running the old code. The hash of ``sources`` (file paths) is kept next
    to the cache, as ``<tag>.deps``; when it differs, every cached kernel of the module
    is flushed and compiles afresh. Returns whether it flushed. A cache directory that
    cannot be written is left alone (numba then cannot cache there either).
    """
    if not HAVE_NUMBA:
        return False
    import hashlib
    from pathlib import Path

    from numba.core.dispatcher import Dispatcher

    module = namespace["__name__"]
    kernels = [v for v in namespace.values()
               if isinstance(v, Dispatcher) and v.py_func.__module__ == module
               and hasattr(getattr(v, "_cache", None), "flush")]
    if not kernels:
        return False
    digest = hashlib.sha256(b"".join(Path(f).read_bytes() for f in sources)).hexdigest()
    try:
        stamp = Path(kernels[0]._cache.cache_path) / f"{tag}.deps"
        if stamp.exists() and stamp.read_text() == digest:
            return False
        for kernel in kernels:
            kernel._cache.flush()
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # pragma: no cover - read-only cache location
        return False
    return True


@njit(cache=True, nogil=True)
def dense_kkt(P, q, G, h, A, b, lb, ub, x, y, z, zb):  # pragma: no cover - compiled
    """Residuals and objective of a dense QP at ``(x, y, z, zb)``.

    ``G, h`` / ``A, b`` have zero rows when absent; ``lb, ub`` are full length with
    +-inf for absent bounds and ``zb`` is zeros when there are no bounds. Returns
    ``(primal, dual, gap, dual_sign, objective)`` with the definitions of
    :mod:`nmpc_vpc.qp`; all residuals infinite (objective NaN) if ``x`` is not finite.
    """
    n = x.shape[0]
    for i in range(n):
        if not math.isfinite(x[i]):  # no point: nothing to certify
            return math.inf, math.inf, math.inf, math.inf, math.nan
    grad = np.empty(n)
    xPx = 0.0
    qx = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * x[j]
        xPx += x[i] * s
        qx += q[i] * x[i]
        grad[i] = s + q[i]
    primal = 0.0
    gap = xPx + qx
    sign = 0.0
    for k in range(G.shape[0]):
        s = 0.0
        for j in range(n):
            s += G[k, j] * x[j]
        viol = s - h[k]
        if viol > primal:
            primal = viol
        zk = z[k]
        for j in range(n):
            grad[j] += G[k, j] * zk
        if math.isfinite(h[k]):
            gap += h[k] * zk
            if -zk > sign:
                sign = -zk
        elif abs(zk) > sign:
            sign = abs(zk)
    for k in range(A.shape[0]):
        s = 0.0
        for j in range(n):
            s += A[k, j] * x[j]
        viol = abs(s - b[k])
        if viol > primal:
            primal = viol
        for j in range(n):
            grad[j] += A[k, j] * y[k]
        gap += b[k] * y[k]
    dual = 0.0
    for i in range(n):
        if lb[i] - x[i] > primal:
            primal = lb[i] - x[i]
        if x[i] - ub[i] > primal:
            primal = x[i] - ub[i]
        zi = zb[i]
        g = grad[i] + zi
        if abs(g) > dual:
            dual = abs(g)
        if zi < 0.0:
            if math.isfinite(lb[i]):
                gap += lb[i] * zi
            elif -zi > sign:
                sign = -zi
        elif zi > 0.0:
            if math.isfinite(ub[i]):
                gap += ub[i] * zi
            elif zi > sign:
                sign = zi
    return primal, dual, abs(gap), sign, 0.5 * xPx + qx


@njit(cache=True, nogil=True)
def first_impossible(h, lb, ub):  # pragma: no cover - compiled
    """Index code of the first row no x satisfies: ``(field, i)`` with field 0 for
    ``h = -inf``, 1 for ``lb = +inf``, 2 for ``ub = -inf``; ``(-1, -1)`` if none."""
    for i in range(h.shape[0]):
        if h[i] == -np.inf:
            return 0, i
    for i in range(lb.shape[0]):
        if lb[i] == np.inf:
            return 1, i
    for i in range(ub.shape[0]):
        if ub[i] == -np.inf:
            return 2, i
    return -1, -1


@njit(cache=True, nogil=True)
def all_finite(x):  # pragma: no cover - compiled
    """Whether every entry of a vector is finite (no NaN, no inf)."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


@njit(cache=True, nogil=True)
def same_finite_pattern(v, mask):  # pragma: no cover - compiled
    """Whether ``isfinite(v)`` equals the boolean ``mask`` entry by entry."""
    if v.shape[0] != mask.shape[0]:
        return False
    for i in range(v.shape[0]):
        if math.isfinite(v[i]) != mask[i]:
            return False
    return True
