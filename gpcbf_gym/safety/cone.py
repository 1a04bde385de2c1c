"""The reference for the filter's exact bound: the QP with its second-order cone, in cvxpy.

For a source with an exact row bound (the affine-kernel GP: ``a Delta(x, u) = beta^T [1, u]``
Gaussian with covariance ``S``, :attr:`~gpcbf_gym.safety.bounds.RowBounds.cone`), the filter's
problem with the exact chance constraint is the second-order cone program

    min (u - u_nom)^T W (u - u_nom)
    s.t. c_i + g_i^T u + beta_i^T [1, u] - k_delta ||S_i^1/2 [1, u]|| >= 0,   |u| <= u_max

where ``c_i + g_i^T u`` is the row's nominal-model part. The filter's fast path solves QPs on
inner approximations of this cone (step 6 of the filter, ``docs/concepts.md``): each answer
meets it, at a cost never below its optimum. :func:`solve_cone_qp` solves it as written
(Clarabel), to measure that gap.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.safety.hocbf import HOCBFRows


def solve_cone_qp(
    rows: HOCBFRows,
    u_nom: NDArray[np.float64],
    W: NDArray[np.float64],
    limits: NDArray[np.float64],
) -> NDArray[np.float64] | None:
    """The exact-cone optimum (6,) Nm for ``rows`` (built by a source with a cone), nominal
    torque ``u_nom`` (6,) Nm, cost weight ``W`` (6, 6) and box ``limits`` (6,) Nm; None if the
    cone program is infeasible or the solver fails.

    Raises:
        ValueError: if the rows' source has no exact cone.
    """
    if rows.bounds.cone is None:
        raise ValueError("these rows' uncertainty source has no exact cone bound")
    mean, cov, k = rows.bounds.cone
    c_model = rows.c - rows.bounds.drift_lower  # the nominal-model part of each row
    g_model = rows.G - rows.bounds.m
    scale = np.concatenate([[1.0], limits])  # v = u / u_max keeps the program well scaled
    v = cp.Variable(len(limits))
    y = cp.hstack([1.0, v])
    constraints = [cp.abs(v) <= 1.0]
    for i in range(len(c_model)):
        S = scale[:, None] * cov[i] * scale[None, :]
        eigen, vectors = np.linalg.eigh(0.5 * (S + S.T))
        root = (vectors * np.sqrt(np.maximum(eigen, 0.0))).T  # root^T root = S
        row_scale = max(abs(c_model[i]), float(np.abs(g_model[i] * limits).sum()), 1e-300)
        linear = (c_model[i] + (g_model[i] * limits) @ v + (mean[i] * scale) @ y) / row_scale
        constraints.append(linear - (k / row_scale) * cp.norm(root @ y) >= 0)
    Wv = limits[:, None] * W * limits[None, :]
    Wv = 0.5 * (Wv + Wv.T) / np.linalg.norm(Wv)
    factor = np.linalg.cholesky(Wv).T
    problem = cp.Problem(cp.Minimize(cp.sum_squares(factor @ (v - u_nom / limits))), constraints)
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        return None
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or v.value is None:
        return None
    return np.clip(np.asarray(v.value) * limits, -limits, limits)
