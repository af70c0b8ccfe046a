"""What the validators count as an integer or a real number: one definition for all.

A ``bool`` is an ``int`` to Python, and ``True`` passes ``>= 1``; an option, a size or a
horizon given as ``True`` is a mistake to report, not a 1. NumPy's scalars count.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def is_integer(value: Any) -> bool:
    """Whether ``value`` is an integer (Python's or NumPy's), not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_real(value: Any) -> bool:
    """Whether ``value`` is a real number (an integer or a float, Python's or NumPy's),
    not a bool and not complex."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_)))


__all__ = ["is_integer", "is_real"]
