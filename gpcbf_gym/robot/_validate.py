"""Shape, finiteness and range checks shared by the package's classes and configs.

``positive("dt", dt)`` and ``nonnegative("k_delta", k)`` raise ``ValueError("dt must be finite
and > 0, got nan")`` for a scalar out of range (NaN and infinities included) and return it as a
``float``, so a constructor can check and store in one line.
"""

from __future__ import annotations

import math
from typing import Any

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


def real_array(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """``value`` as float64 if it holds real numbers (integers or floats), else ``ValueError``:
    a bool, string, complex or object array is a caller's mistake, not a number (NumPy would
    turn ``True`` into 1.0 and ``"0.5"`` into 0.5 without a word, and drop an imaginary part
    with only a warning)."""
    array = np.asarray(value)
    if array.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be real numbers, got dtype {array.dtype}: {value!r}")
    return array.astype(np.float64, copy=False)


def as_vector(name: str, value: ArrayLike, size: int) -> NDArray[np.float64]:
    """Return ``value`` as a finite float64 vector of shape ``(size,)`` or raise ``ValueError``
    (also for bools, strings, complex or object values: :func:`real_array`)."""
    array = real_array(name, value)
    if array.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {array.shape}")
    if not all_finite(array):
        raise ValueError(f"{name} must be finite, got {array}")
    return array


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool | np.bool_):  # float(True) is 1.0: a flag passed for a number
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a number, got {value!r}") from error


def positive(name: str, value: Any, unit: str = "") -> float:
    """``value`` as a float, checked finite and ``> 0`` (``unit`` is named in the error).

    Raises:
        ValueError: naming ``name``, for a non-number (a bool included), NaN, an infinity or a
            value ``<= 0``.
    """
    number = _number(name, value)
    if not (math.isfinite(number) and number > 0.0):
        raise ValueError(f"{name} must be finite and > 0{' ' + unit if unit else ''}, got {value}")
    return number


def nonnegative(name: str, value: Any, unit: str = "") -> float:
    """``value`` as a float, checked finite and ``>= 0`` (``unit`` is named in the error).

    Raises:
        ValueError: naming ``name``, for a non-number (a bool included), NaN, an infinity or a
            value ``< 0``.
    """
    number = _number(name, value)
    if not (math.isfinite(number) and number >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0{' ' + unit if unit else ''}, got {value}")
    return number
