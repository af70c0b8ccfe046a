"""Matrix conversions shared by the back-ends."""

from __future__ import annotations

import sys
import threading
from typing import Any

import numpy as np
import scipy.sparse as sp


def full_pattern_csc(M: np.ndarray) -> sp.csc_matrix:
    """CSC matrix storing every entry of a dense ``M``, zeros included.

    ``scipy.sparse.csc_matrix(M)`` drops zeros, so the sparsity pattern of a dense
    input would change whenever an entry happens to be 0 and in-place updates (which
    need the same pattern) would silently stop applying.
    """
    m, n = M.shape
    indices = np.tile(np.arange(m, dtype=np.int32), n)
    indptr = np.arange(0, m * n + 1, m, dtype=np.int32)
    return sp.csc_matrix((np.asfortranarray(M).ravel(order="F"), indices, indptr), shape=(m, n))


def upper_full_pattern_csc(P: np.ndarray) -> sp.csc_matrix:
    """Upper triangle of a dense square ``P`` as CSC with every upper entry stored."""
    n = P.shape[0]
    rows = np.concatenate([np.arange(j + 1, dtype=np.int32) for j in range(n)]) if n else \
        np.zeros(0, dtype=np.int32)
    indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))]).astype(np.int32)
    data = np.concatenate([P[: j + 1, j] for j in range(n)]) if n else np.zeros(0)
    return sp.csc_matrix((data, rows, indptr), shape=(n, n))


def upper_triangle_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the upper triangle of an n x n matrix in CSC order.

    ``P[rows, cols]`` is the ``data`` of :func:`upper_full_pattern_csc` ``(P)``: the fast
    way to refresh a CSC upper triangle from a dense ``P`` of fixed pattern.
    """
    rows = np.concatenate([np.arange(j + 1) for j in range(n)]) if n else np.zeros(0, int)
    cols = np.concatenate([np.full(j + 1, j) for j in range(n)]) if n else np.zeros(0, int)
    return rows, cols


def as_csc(M, upper: bool = False) -> sp.csc_matrix:
    """Dense or sparse ``M`` as CSC (dense inputs keep a full pattern)."""
    if sp.issparse(M):
        M = sp.triu(M, format="csc") if upper else sp.csc_matrix(M)
        M.sort_indices()
        return M
    return upper_full_pattern_csc(M) if upper else full_pattern_csc(M)


def same_pattern(a: sp.csc_matrix, b: sp.csc_matrix) -> bool:
    """Whether two CSC matrices have the same shape and sparsity pattern."""
    return (a.shape == b.shape and a.nnz == b.nnz and np.array_equal(a.indptr, b.indptr)
            and np.array_equal(a.indices, b.indices))


def dense(M) -> np.ndarray:
    """``M`` as a dense C-contiguous float array."""
    return np.ascontiguousarray(M.toarray() if sp.issparse(M) else M, dtype=np.float64)


def stack_multipliers(parts: list[tuple[np.ndarray | None, int]]) -> np.ndarray | None:
    """Concatenate warm-start multipliers in a back-end's row order.

    ``parts`` lists ``(multipliers or None, row count)`` per block; a missing block
    becomes zeros. Returns None when no block with rows has multipliers.
    """
    if all(v is None for v, size in parts if size):
        return None
    return np.concatenate([np.zeros(size) if v is None else np.asarray(v, dtype=np.float64)
                           for v, size in parts])


class _ThreadQuiet:
    """A stand-in for ``sys.stdout`` that drops what the silenced threads write and
    passes everything else on to the stream it replaced."""

    def __init__(self, target: Any) -> None:
        self.target = target

    def write(self, text: str) -> int:
        if threading.get_ident() in _SILENCED:
            return len(text)
        return self.target.write(text)

    def flush(self) -> None:
        self.target.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.target, name)


_LOCK = threading.Lock()
_SILENCED: dict[int, int] = {}  # thread id -> nesting depth


class _Silenced:
    """The context manager of :func:`silenced_stdout` (a class: cheaper than a
    generator-based one, and it runs at every solve of a quiet OSQP)."""

    __slots__ = ("me",)

    def __enter__(self) -> None:
        self.me = me = threading.get_ident()
        _LOCK.acquire()
        try:
            if not isinstance(sys.stdout, _ThreadQuiet):
                sys.stdout = _ThreadQuiet(sys.stdout)  # type: ignore[assignment]
            _SILENCED[me] = _SILENCED.get(me, 0) + 1
        finally:
            _LOCK.release()

    def __exit__(self, *exc: object) -> None:
        me = self.me
        _LOCK.acquire()
        try:
            _SILENCED[me] -= 1
            if not _SILENCED[me]:
                del _SILENCED[me]
            if not _SILENCED and isinstance(sys.stdout, _ThreadQuiet):
                sys.stdout = sys.stdout.target
        finally:
            _LOCK.release()


def silenced_stdout() -> _Silenced:
    """Drop what this thread writes to ``sys.stdout`` while a back-end runs.

    OSQP's C code prints through Python's ``sys.stdout`` even when not verbose
    (osqp/osqp#785), at setup ("ERROR in LDL_factor") and at solve ("Polishing not
    needed"). A stand-in stream drops the silenced threads' writes only: other threads
    print as usual, and the stream in place before is restored exactly once no thread is
    silenced (a plain swap of ``sys.stdout`` from two threads at once could leave the
    process silenced for good).
    """
    return _Silenced()
