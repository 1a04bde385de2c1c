"""Range checks of scalar parameters, with the one error message every config uses.

``positive("dt", dt)`` and ``nonnegative("k_delta", k)`` raise ``ValueError("dt must be finite
and > 0, got nan")`` for a value out of range (NaN and infinities included) and return the value
as a ``float``, so a constructor can check and store in one line.
"""

from __future__ import annotations

import math
from typing import Any


def _number(name: str, value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a number, got {value!r}") from error


def positive(name: str, value: Any, unit: str = "") -> float:
    """``value`` as a float, checked finite and ``> 0`` (``unit`` is named in the error).

    Raises:
        ValueError: naming ``name``, for a non-number, NaN, an infinity or a value ``<= 0``.
    """
    number = _number(name, value)
    if not (math.isfinite(number) and number > 0.0):
        raise ValueError(f"{name} must be finite and > 0{' ' + unit if unit else ''}, got {value}")
    return number


def nonnegative(name: str, value: Any, unit: str = "") -> float:
    """``value`` as a float, checked finite and ``>= 0`` (``unit`` is named in the error).

    Raises:
        ValueError: naming ``name``, for a non-number, NaN, an infinity or a value ``< 0``.
    """
    number = _number(name, value)
    if not (math.isfinite(number) and number >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0{' ' + unit if unit else ''}, got {value}")
    return number
