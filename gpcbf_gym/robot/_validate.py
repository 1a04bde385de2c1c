"""Shape and finiteness checks shared by the model classes."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

_SMALL = 64
"""Up to this many entries, :func:`all_finite` checks a Python list (a state, a torque: about
3x faster than numpy's reduction, whose fixed cost dominates on a dozen numbers)."""


def all_finite(array: NDArray[np.float64]) -> bool:
    """Whether every entry of the float64 ``array`` is finite (no NaN, no infinity)."""
    if array.size <= _SMALL:
        return all(map(math.isfinite, array.ravel().tolist()))
    return bool(np.isfinite(array).all())


def as_vector(name: str, value: ArrayLike, size: int) -> NDArray[np.float64]:
    """Return ``value`` as a finite float64 vector of shape ``(size,)`` or raise ``ValueError``."""
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {array.shape}")
    if not all_finite(array):
        raise ValueError(f"{name} must be finite, got {array}")
    return array
