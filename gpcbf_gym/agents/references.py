"""Tool reference paths ``P(t)``, ``Pdot(t)`` for the planner."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.agents.planner import Reference
from gpcbf_gym.robot._validate import positive


def minimum_jerk(start: ArrayLike, goal: ArrayLike, move_s: float) -> Reference:
    """Straight-line minimum-jerk path from ``start`` to ``goal`` (3,) m in ``move_s`` s.

    ``P(t) = start + (goal - start) s(t / move_s)`` with ``s(x) = 10x^3 - 15x^4 + 6x^5``; the
    path holds at ``goal`` after ``move_s``.
    """
    p0 = np.asarray(start, dtype=np.float64)
    delta = np.asarray(goal, dtype=np.float64) - p0
    positive("move_s", move_s)

    def reference(t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x = min(max(t / move_s, 0.0), 1.0)
        s = x**3 * (10.0 - 15.0 * x + 6.0 * x**2)
        ds = 30.0 * x**2 * (1.0 - x) ** 2 / move_s
        return p0 + delta * s, delta * ds

    return reference
