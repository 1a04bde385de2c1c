"""Two solvers for the filter's QP: cvxpy (the readable reference) and DAQP (the hot path).

Both solve, for ``k`` rows and a positive definite cost weight ``W`` (6, 6),

    hard:     min (u - u_nom)^T W (u - u_nom)
              s.t. c + G u - rho |u| >= 0,  |u| <= u_max
    relaxed:  min (u - u_nom)^T W (u - u_nom) + w_s (sum(s) + ||s||^2)
              s.t. c + G u - rho |u| + s >= 0,  s >= 0,  |u| <= u_max

The L1 part makes the penalty exact (no slack when the hard QP is feasible and ``w_s`` is large);
the L2 part keeps the relaxed QP well conditioned (DAQP cycled on the pure L1 form).

cvxpy writes ``|u|`` as ``cp.abs`` (DPP, built once). DAQP gets the standard epigraph form with
``t >= |u|`` as two rows ``t - u >= 0``, ``t + u >= 0`` and ``-rho t`` in the barrier rows. The
``t`` block of the Hessian is ``2 eps I`` with a tiny ``eps`` (DAQP needs a positive
definite Hessian). It does not move the solution: at the optimum ``t = |u|`` (a larger ``t`` only
shrinks the row's margin, and ``eps`` breaks the tie where ``rho_j = 0``), and ``eps ||t||^2`` is
below 1e-9 relative to the cost; the test suite checks agreement with cvxpy to 1e-6.
"""

from __future__ import annotations

from typing import Protocol

import cvxpy as cp
import daqp
import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.robot.limits import N_JOINTS

_INF = 1e30
_CLARABEL_TOLERANCES = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11}
"""Tighter than Clarabel's defaults (1e-8): the Mh^-1-weighted cost is ill-conditioned, and at
the defaults the shoulder torques were off by up to 7e-6 Nm."""
_EPS = 1e-10
_DAQP_OPTIMAL = (1, 2)  # optimal, optimal with soft-constraint violations (not used here)


class QPBackend(Protocol):
    """Solves the hard or the relaxed filter QP."""

    name: str

    def solve(
        self,
        c: NDArray[np.float64],
        G: NDArray[np.float64],
        rho: NDArray[np.float64],
        W: NDArray[np.float64],
        u_nom: NDArray[np.float64],
        relaxed: bool,
    ) -> tuple[NDArray[np.float64] | None, str, NDArray[np.float64] | None]:
        """``(u, status, slack)``; ``u`` is None when the solver found no solution."""
        ...


class CvxpyQP:
    """The reference formulation in cvxpy (Parameters, DPP; one problem per row count)."""

    name = "cvxpy"

    def __init__(self, limits: NDArray[np.float64], slack_weight: float) -> None:
        self.limits, self.slack_weight = limits, slack_weight
        self._problems: dict[int, _CvxpyProblems] = {}

    def solve(
        self,
        c: NDArray[np.float64],
        G: NDArray[np.float64],
        rho: NDArray[np.float64],
        W: NDArray[np.float64],
        u_nom: NDArray[np.float64],
        relaxed: bool,
    ) -> tuple[NDArray[np.float64] | None, str, NDArray[np.float64] | None]:
        k = len(c)
        if k not in self._problems:
            self._problems[k] = _CvxpyProblems(k, self.limits, self.slack_weight)
        problems = self._problems[k]
        L = np.linalg.cholesky(W).T  # W = L^T L: the cost as a sum of squares (DPP)
        problems.L.value, problems.w.value = L, L @ u_nom
        problems.c.value, problems.G.value, problems.rho.value = c, G, np.maximum(rho, 0.0)
        problem = problems.relaxed if relaxed else problems.hard
        try:
            problem.solve(solver=cp.CLARABEL, **_CLARABEL_TOLERANCES)
        except cp.error.SolverError as error:
            return None, f"solver_error({error})", None
        status = str(problem.status)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or problems.u.value is None:
            return None, status, None
        slack = np.asarray(problems.slack.value, dtype=np.float64) if relaxed else None
        return np.asarray(problems.u.value, dtype=np.float64), status, slack


class _CvxpyProblems:
    def __init__(self, n_rows: int, limits: NDArray[np.float64], slack_weight: float) -> None:
        self.u = cp.Variable(N_JOINTS)
        self.slack = cp.Variable(n_rows, nonneg=True)
        self.L = cp.Parameter((N_JOINTS, N_JOINTS))  # cost factor: W = L^T L
        self.w = cp.Parameter(N_JOINTS)  # L u_nom
        self.c = cp.Parameter(n_rows)
        self.G = cp.Parameter((n_rows, N_JOINTS))
        self.rho = cp.Parameter((n_rows, N_JOINTS), nonneg=True)
        cost = cp.sum_squares(self.L @ self.u - self.w)
        row = self.c + self.G @ self.u - self.rho @ cp.abs(self.u)
        box = [self.u <= limits, self.u >= -limits]
        self.hard = cp.Problem(cp.Minimize(cost), [row >= 0, *box])
        self.relaxed = cp.Problem(
            cp.Minimize(cost + slack_weight * (cp.sum(self.slack) + cp.sum_squares(self.slack))),
            [row + self.slack >= 0, *box],
        )


class DaqpQP:
    """The same QPs in the epigraph form, solved by DAQP (dual active set, dense)."""

    name = "daqp"

    def __init__(self, limits: NDArray[np.float64], slack_weight: float) -> None:
        self.limits, self.slack_weight = limits, slack_weight

    def solve(
        self,
        c: NDArray[np.float64],
        G: NDArray[np.float64],
        rho: NDArray[np.float64],
        W: NDArray[np.float64],
        u_nom: NDArray[np.float64],
        relaxed: bool,
    ) -> tuple[NDArray[np.float64] | None, str, NDArray[np.float64] | None]:
        k, n = len(c), N_JOINTS
        n_slack = k if relaxed else 0
        n_var = 2 * n + n_slack
        H = np.zeros((n_var, n_var))
        H[:n, :n] = 2.0 * W
        H[n : 2 * n, n : 2 * n] = 2.0 * _EPS * np.eye(n)
        H[2 * n :, 2 * n :] = 2.0 * self.slack_weight * np.eye(n_slack)
        f = np.zeros(n_var)
        f[:n] = -2.0 * W @ u_nom
        f[2 * n :] = self.slack_weight
        eye = np.eye(n)
        A = np.zeros((k + 2 * n, n_var))
        A[:k, :n], A[:k, n : 2 * n] = G, -np.maximum(rho, 0.0)
        if relaxed:
            A[:k, 2 * n :] = np.eye(k)
        A[k : k + n, :n], A[k : k + n, n : 2 * n] = -eye, eye
        A[k + n :, :n], A[k + n :, n : 2 * n] = eye, eye
        lower = np.concatenate([-self.limits, np.zeros(n), np.zeros(n_slack), -c, np.zeros(2 * n)])
        upper = np.concatenate(
            [self.limits, self.limits, np.full(n_slack, _INF), np.full(k + 2 * n, _INF)]
        )
        x, _, exitflag, _ = daqp.solve(H, f, A, upper, lower, np.zeros(len(upper), np.int32))
        status = f"daqp_exitflag_{exitflag}"
        if exitflag not in _DAQP_OPTIMAL or not np.all(np.isfinite(x)):
            return None, status, None
        x = np.asarray(x, dtype=np.float64)
        return x[:n], "optimal", (x[2 * n :] if relaxed else None)


QP_BACKENDS: dict[str, type[DaqpQP] | type[CvxpyQP]] = {"daqp": DaqpQP, "cvxpy": CvxpyQP}
"""Backends by name: ``daqp`` (fast, default) and ``cvxpy`` (reference)."""
