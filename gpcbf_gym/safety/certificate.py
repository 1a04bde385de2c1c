"""Whether any torque in the box satisfies the filter's rows, decided by certificates, not by one
solver's status flag.

In box units (:class:`~gpcbf_gym.safety.qp.ScaledQP`: ``|v| <= 1``, each row divided by its
scale) the question is the sign of the best achievable worst row,

    M* = max_{|v| <= 1} min_i r_i(v),        r_i(v) = c_i + G_i v - rho_i |v - v_c|   (concave).

Two numbers bracket it, each checked by plain arithmetic whatever solver proposed it:

* **a point** ``v`` in the box gives ``lower = min_i r_i(v) <= M*``;
* **row weights** ``w >= 0``, ``sum(w) = 1`` give ``upper >= M*`` (weak duality): the weighted
  row ``sum_i w_i r_i`` is separable in ``v``, so its maximum over the box is exact,

      upper(w) = w^T c + sum_j max_{v_j in {-1, v_c,j, 1}} (g_j v_j - r_j |v_j - v_c,j|),
      g = w^T G,  r = w^T rho

(a concave piecewise-linear function of each ``v_j`` peaks at a breakpoint; with ``v_c = 0`` the
sum is ``sum_j max(|g_j| - r_j, 0)``). For one row both are this closed form (``w = 1``), so
``lower = upper = M*``. For several rows (obstacles and joint-speed rows) the max-min LP
(epigraph ``t >= |v - v_c|``) is solved by HiGHS; its primal answer is the point and its
duals the weights. ``upper < 0`` certifies that no torque in the box meets every row; a point
with ``lower >= 0`` certifies that one does. By LP duality the two meet at ``M*``, so one of the
two certificates exists except when ``M*`` is within rounding of 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from gpcbf_gym.safety.qp import ScaledQP


@dataclass(frozen=True)
class FeasibilityCertificate:
    """Bounds on ``M*``, the largest worst scaled row value any torque in the box achieves.

    Attributes:
        lower: ``min_i r_i(point)``, scaled row units (``<= M*``).
        upper: ``upper(weights)`` (``>= M*``); ``< 0`` proves the rows infeasible in the box.
        point: (6,) the maximiser found, Nm.
        weights: (k,) the row weights of ``upper`` (>= 0, sum 1).
        method: ``"closed_form"`` (one row), ``"lp"`` (HiGHS) or ``"rows"`` (the LP failed: the
            best single-row maximiser and the tightest single-row bound).
    """

    lower: float
    upper: float
    point: NDArray[np.float64]
    weights: NDArray[np.float64]
    method: str

    @property
    def infeasible(self) -> bool:
        """Whether the weights prove that no torque in the box satisfies every row."""
        return self.upper < 0.0

    def as_dict(self) -> dict[str, object]:
        """Plain values for ``info["safety"]["certificate"]``."""
        return {
            "lower": self.lower,
            "upper": self.upper,
            "infeasible": self.infeasible,
            "method": self.method,
            "point": self.point.copy(),
            "weights": self.weights.copy(),
        }


def dual_bound(
    problem: ScaledQP, weights: NDArray[np.float64]
) -> tuple[float, NDArray[np.float64]]:
    """``upper(w)`` and the box point (6,) in box units that attains the weighted row's maximum."""
    g = weights @ problem.G
    r = weights @ problem.rho
    v_c = problem.v_c
    # each joint's best of its breakpoints -1, v_c, 1 (the centre first: ties keep it)
    points = np.stack([v_c, np.ones_like(v_c), -np.ones_like(v_c)])
    values = g * points - r * np.abs(points - v_c)
    best = np.argmax(values, axis=0)
    joints = np.arange(len(g))
    return float(weights @ problem.c + values[best, joints].sum()), points[best, joints]


def certify(problem: ScaledQP) -> FeasibilityCertificate:
    """Bracket ``M*`` (see the module docstring)."""
    k = len(problem.c)
    single = [dual_bound(problem, w) for w in np.eye(k)]
    if k == 1:
        upper, v = single[0]
        return _certificate(problem, v, np.ones(1), upper, "closed_form")
    best_row = int(np.argmin([bound for bound, _ in single]))
    row_upper = single[best_row][0]
    lp = _max_min_lp(problem)
    if lp is None:
        points = [v for _, v in single]
        v = max(points, key=lambda p: float(np.min(problem.margin(p))))
        return _certificate(problem, v, np.eye(k)[best_row], row_upper, "rows")
    v, weights = lp
    upper = dual_bound(problem, weights)[0]
    if row_upper < upper:
        upper, weights = row_upper, np.eye(k)[best_row]
    return _certificate(problem, v, weights, upper, "lp")


def _certificate(
    problem: ScaledQP, v: NDArray[np.float64], weights: NDArray[np.float64], upper: float, how: str
) -> FeasibilityCertificate:
    v = np.clip(v, -1.0, 1.0)
    lower = float(np.min(problem.margin(v)))
    return FeasibilityCertificate(lower, upper, v * problem.limits, weights, how)


def _max_min_lp(problem: ScaledQP) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """HiGHS on ``max m s.t. c + G v - rho t >= m, |v - v_c| <= t, |v| <= 1``:
    ``(v, weights)``."""
    k, n = problem.G.shape
    cost = np.zeros(2 * n + 1)
    cost[-1] = -1.0
    eye = np.eye(n)
    A = np.block(
        [
            [-problem.G, problem.rho, np.ones((k, 1))],
            [eye, -eye, np.zeros((n, 1))],
            [-eye, -eye, np.zeros((n, 1))],
        ]
    )
    b = np.concatenate([problem.c, problem.v_c, -problem.v_c])
    bounds = [(-1.0, 1.0)] * n + [(0.0, 2.0)] * n + [(None, None)]
    try:
        result = linprog(cost, A_ub=A, b_ub=b, bounds=bounds, method="highs")
    except (ValueError, RuntimeError):
        return None
    if result.status != 0 or result.x is None:
        return None
    weights = np.maximum(-np.asarray(result.ineqlin.marginals[:k], dtype=np.float64), 0.0)
    total = weights.sum()
    if not (np.isfinite(total) and total > 0.0):
        return None
    return np.asarray(result.x[:n], dtype=np.float64), weights / total
