"""Limits and weights as users give them: validated, with errors naming the option.

Wherever nmpc-vpc takes limits, a plain number or sequence means the symmetric
``|value| <= magnitude``; :class:`Bounds` gives asymmetric ones. A weight is a scalar
(times the identity), the diagonal, or the full symmetric matrix.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ModelError


@dataclass(frozen=True)
class Bounds:
    """Asymmetric limits ``lower <= value <= upper`` (scalars broadcast per entry).

    Wherever nmpc-vpc takes limits, a plain number or sequence means the symmetric
    ``|value| <= magnitude``; ``Bounds(lower, upper)`` says otherwise.
    """

    lower: Any
    upper: Any


def weight_matrix(value: Any, size: int, what: str, default: Any) -> np.ndarray:
    """A weight: a scalar (times I), ``size`` diagonal entries, or a square matrix."""
    if value is None:
        value = default
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{what} = {value!r} is not a number, a vector or a matrix.") from exc
    if arr.ndim == 0:
        arr = arr * np.eye(size)
    elif arr.ndim == 1:
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise ModelError(f"{what} has shape {arr.shape}; give a scalar, {size} diagonal "
                         f"entries or a ({size}, {size}) matrix.")
    if not np.isfinite(arr).all() or not np.allclose(arr, arr.T):
        raise ModelError(f"{what} must be finite and symmetric.")
    return arr


def bounds_pair(value: Any, size: int, what: str, default: Any) -> tuple[np.ndarray, np.ndarray]:
    """``value``: None (default), a symmetric magnitude, or :class:`Bounds`."""
    if value is None:
        value = default
    try:
        if isinstance(value, Bounds):
            lo, hi = (np.broadcast_to(np.asarray(v, dtype=float), (size,)).copy()
                      for v in (value.lower, value.upper))
        else:
            hi = np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
            if (hi < 0).any():
                raise ModelError(f"{what} = {value!r}: a magnitude must be >= 0; use "
                                 "Bounds(lower, upper) for asymmetric limits.")
            lo = -hi
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ModelError):
            raise
        raise ModelError(f"{what} = {value!r}: give a magnitude per entry ({size} entries) "
                         "or Bounds(lower, upper).") from exc
    if np.isnan(lo).any() or np.isnan(hi).any() or (lo > hi).any():
        raise ModelError(f"{what}: lower bounds {lo} must not exceed upper bounds {hi} "
                         "(NaN is not a bound; use inf).")
    return lo, hi
