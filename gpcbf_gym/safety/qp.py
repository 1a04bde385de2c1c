"""The filter's QP, its well-scaled form, and two solvers for it: cvxpy (the readable reference)
and DAQP (the hot path).

For ``k`` rows and a positive definite cost weight ``W`` (n, n), :class:`RobustQP` is

    hard:     min (u - u_nom)^T W (u - u_nom)
              s.t. c + G u - rho |u - u_c| >= 0,  |u| <= u_max
    relaxed:  min (u - u_nom)^T W (u - u_nom) + w_s (sum(s) + ||s||^2)
              s.t. c + G u - rho |u - u_c| + s >= 0,  s >= 0,  |u| <= u_max

with the robust part centred at a torque ``u_c`` in the box (zero unless the uncertainty source
linearised its bound there: see :mod:`gpcbf_gym.safety.bounds`).

Both backends solve the same **scaled** problem (:func:`scale`), so that their answers agree and
no input is harder than another: torques in units of the box, ``v = u / u_max`` (``|v| <= 1``);
each row divided by its scale ``r_i = max(|c_i|, sum_j |G_ij| u_max_j + rho_ij (u_max_j +
|u_c,j|))``; the cost
weight ``D W D`` (``D = diag(u_max)``) normalised to unit norm and divided by
``sigma = max(1, ||v_nom||_inf)``, so that an ``u_nom`` of 1e6 Nm gives a linear term of the same
size as one of 1 Nm (the minimiser is unchanged: the cost is only multiplied by a positive
number). The slack ``s`` is in scaled row units; it is reported in the rows' own units.

The L1 part makes the penalty exact (no slack when the hard QP is feasible and ``w_s`` is large);
the L2 part keeps the relaxed QP well conditioned (DAQP cycled on the pure L1 form).

cvxpy writes ``|v|`` as ``cp.abs`` (DPP, built once). DAQP gets the epigraph form with
``t >= |v - v_c|`` (two rows ``t - v >= -v_c``, ``t + v >= v_c``, and ``-rho t`` in the barrier
rows), for
the joints with some ``rho_j > 0`` only. The ``t`` block of the Hessian is ``2 eps I`` with a tiny
``eps`` (DAQP needs a positive definite Hessian); the answer it moves by up to ~1e-6 Nm is made
exact afterwards by :func:`~gpcbf_gym.safety.kkt.polish`, for both backends.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Protocol

import cvxpy as cp
import daqp
import numpy as np
from numpy.typing import NDArray

_INF = 1e30
_CLARABEL_TOLERANCES = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11}
"""Tighter than Clarabel's defaults (1e-8): the Mh^-1-weighted cost is ill-conditioned, and at
the defaults the shoulder torques were off by up to 7e-6 Nm."""
_EPS = 1e-10
_DAQP_OPTIMAL = (1, 2)  # optimal, optimal with soft-constraint violations (not used here)


@dataclass(frozen=True)
class RobustQP:
    """One filter QP (see the module docstring), in the rows' own units.

    Attributes:
        c: (k,) constant part of the rows. G: (k, n) linear part, per Nm. rho: (k, n) robust part
            (>= 0), per Nm.
        W: (n, n) positive definite cost weight. u_nom: (n,) nominal torque, Nm.
        limits: (n,) box ``|u| <= limits``, Nm.
        centre: (n,) ``u_c``, Nm, inside the box; None: zero.
    """

    c: NDArray[np.float64]
    G: NDArray[np.float64]
    rho: NDArray[np.float64]
    W: NDArray[np.float64]
    u_nom: NDArray[np.float64]
    limits: NDArray[np.float64]
    centre: NDArray[np.float64] | None = None

    def margin(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """(k,) row values ``c + G u - rho |u - u_c|`` at torque ``u`` (n,) Nm."""
        return self.c + self.G @ u - self.rho @ np.abs(u - self.u_c)

    @property
    def u_c(self) -> NDArray[np.float64]:
        """(n,) the centre of the robust part, Nm."""
        return np.zeros(len(self.limits)) if self.centre is None else self.centre

    @property
    def row_scales(self) -> NDArray[np.float64]:
        """(k,) ``r_i = max(|c_i|, sum_j |G_ij| u_max_j + rho_ij (u_max_j + |u_c,j|))`` (> 0):
        the size of row ``i`` over the box."""
        spread = np.abs(self.G) @ self.limits + self.rho @ (self.limits + np.abs(self.u_c))
        return np.maximum(np.maximum(np.abs(self.c), spread), 1e-300)


@dataclass(frozen=True)
class ScaledQP:
    """:class:`RobustQP` in box units (see :func:`scale`); ``|v| <= 1``.

    Attributes:
        c: (k,) ``c_i / r_i``. G: (k, n) ``G_ij u_max_j / r_i``. rho: (k, n) likewise.
        H: (n, n) cost Hessian ``2 D W D / (||D W D|| sigma)``. f: (n,) linear term
            ``-H v_nom``. v_nom: (n,) ``u_nom / u_max``.
        row_scales: (k,) ``r``. limits: (n,) ``u_max``, Nm.
        v_c: (n,) the robust part's centre ``u_c / u_max`` (``|v_c| <= 1``).
    """

    c: NDArray[np.float64]
    G: NDArray[np.float64]
    rho: NDArray[np.float64]
    H: NDArray[np.float64]
    f: NDArray[np.float64]
    v_nom: NDArray[np.float64]
    row_scales: NDArray[np.float64]
    limits: NDArray[np.float64]
    v_c: NDArray[np.float64]

    def margin(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """(k,) scaled row values at ``v`` (n,)."""
        return self.c + self.G @ v - self.rho @ np.abs(v - self.v_c)


def scale(problem: RobustQP) -> ScaledQP:
    """The well-scaled form both backends solve (module docstring)."""
    r, lim = problem.row_scales, problem.limits
    Wv = problem.W * lim[:, None] * lim[None, :]
    Wv = 0.5 * (Wv + Wv.T) / np.linalg.norm(Wv)
    v_nom = problem.u_nom / lim
    H = 2.0 * Wv / max(1.0, float(np.max(np.abs(v_nom))))
    return ScaledQP(
        c=problem.c / r,
        G=problem.G * lim[None, :] / r[:, None],
        rho=np.maximum(problem.rho, 0.0) * lim[None, :] / r[:, None],
        H=H,
        f=-H @ v_nom,
        v_nom=v_nom,
        row_scales=r,
        limits=lim,
        v_c=np.clip(problem.u_c / lim, -1.0, 1.0),
    )


@dataclass(frozen=True)
class QPResult:
    """A backend's answer: ``u`` (n,) Nm, None when the solver found none; ``status`` its own
    word; ``slack`` (k,) in the rows' units (relaxed QP only)."""

    u: NDArray[np.float64] | None
    status: str
    slack: NDArray[np.float64] | None = None


class QPBackend(Protocol):
    """Solves the hard or the relaxed scaled filter QP."""

    name: str

    def solve(self, problem: ScaledQP, relaxed: bool) -> QPResult:
        """The answer in Nm (``v * u_max``)."""
        ...


class CvxpyQP:
    """The reference formulation in cvxpy (Parameters, DPP; one problem per row count)."""

    name = "cvxpy"

    def __init__(self, slack_weight: float) -> None:
        self.slack_weight = slack_weight
        self._problems: dict[tuple[int, int], _CvxpyProblems] = {}

    def solve(self, problem: ScaledQP, relaxed: bool) -> QPResult:
        shape = problem.G.shape  # (rows, joints): one problem per shape
        if shape not in self._problems:
            self._problems[shape] = _CvxpyProblems(shape[0], shape[1], self.slack_weight)
        problems = self._problems[shape]
        L = np.linalg.cholesky(0.5 * problem.H).T  # H / 2 = L^T L (DPP: no quad_form of a
        # Parameter); no constant term, so a large v_nom adds no large number to the cost
        problems.L.value, problems.f.value = L, problem.f
        problems.c.value, problems.G.value, problems.rho.value = problem.c, problem.G, problem.rho
        problems.v_c.value = problem.v_c
        cvx_problem = problems.relaxed if relaxed else problems.hard
        try:
            with warnings.catch_warnings():
                # "Solution may be inaccurate": the status says so, and the filter checks and
                # polishes every answer anyway
                warnings.simplefilter("ignore", UserWarning)
                cvx_problem.solve(solver=cp.CLARABEL, **_CLARABEL_TOLERANCES)
        except cp.error.SolverError as error:
            return QPResult(None, f"solver_error({error})")
        status = str(cvx_problem.status)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or problems.v.value is None:
            return QPResult(None, status)
        v = np.asarray(problems.v.value, dtype=np.float64)
        slack = None
        if relaxed:
            slack = np.asarray(problems.slack.value, dtype=np.float64) * problem.row_scales
        return QPResult(v * problem.limits, status, slack)


class _CvxpyProblems:
    def __init__(self, n_rows: int, n_joints: int, slack_weight: float) -> None:
        n = n_joints
        self.v = cp.Variable(n)
        self.slack = cp.Variable(n_rows, nonneg=True)
        self.L = cp.Parameter((n, n))  # cost factor: H / 2 = L^T L
        self.f = cp.Parameter(n)  # linear term
        self.c = cp.Parameter(n_rows)
        self.G = cp.Parameter((n_rows, n))
        self.rho = cp.Parameter((n_rows, n), nonneg=True)
        self.v_c = cp.Parameter(n)  # centre of the robust part
        cost = cp.sum_squares(self.L @ self.v) + self.f @ self.v  # 0.5 v^T H v + f^T v
        row = self.c + self.G @ self.v - self.rho @ cp.abs(self.v - self.v_c)
        box = [self.v <= 1.0, self.v >= -1.0]
        self.hard = cp.Problem(cp.Minimize(cost), [row >= 0, *box])
        self.relaxed = cp.Problem(
            cp.Minimize(cost + slack_weight * (cp.sum(self.slack) + cp.sum_squares(self.slack))),
            [row + self.slack >= 0, *box],
        )


class DaqpQP:
    """The same QPs in the epigraph form, solved by DAQP (dual active set, dense)."""

    name = "daqp"

    def __init__(self, slack_weight: float) -> None:
        self.slack_weight = slack_weight

    def solve(self, problem: ScaledQP, relaxed: bool) -> QPResult:
        k, n = problem.G.shape
        robust = np.flatnonzero(np.any(problem.rho > 0.0, axis=0))  # joints that need t_j
        n_t, n_slack = len(robust), (k if relaxed else 0)
        n_var = n + n_t + n_slack
        H = np.zeros((n_var, n_var))
        H[:n, :n] = problem.H
        H[n : n + n_t, n : n + n_t] = 2.0 * _EPS * np.eye(n_t)
        H[n + n_t :, n + n_t :] = 2.0 * self.slack_weight * np.eye(n_slack)
        f = np.zeros(n_var)
        f[:n] = problem.f
        f[n + n_t :] = self.slack_weight
        A = np.zeros((k + 2 * n_t, n_var))
        A[:k, :n], A[:k, n : n + n_t] = problem.G, -problem.rho[:, robust]
        if relaxed:
            A[:k, n + n_t :] = np.eye(k)
        picks = np.eye(n)[robust]  # (n_t, n): v_j for the robust joints
        A[k : k + n_t, :n], A[k : k + n_t, n : n + n_t] = -picks, np.eye(n_t)
        A[k + n_t :, :n], A[k + n_t :, n : n + n_t] = picks, np.eye(n_t)
        v_c = problem.v_c[robust]  # t >= |v - v_c|: t - v >= -v_c, t + v >= v_c
        lower = np.concatenate(
            [-np.ones(n), np.zeros(n_t), np.zeros(n_slack), -problem.c, -v_c, v_c]
        )
        upper = np.concatenate(
            [np.ones(n), 1.0 + np.abs(v_c), np.full(n_slack, _INF), np.full(k + 2 * n_t, _INF)]
        )
        x, _, exitflag, _ = daqp.solve(H, f, A, upper, lower, np.zeros(len(upper), np.int32))
        status = f"daqp_exitflag_{exitflag}"
        if exitflag not in _DAQP_OPTIMAL or not np.all(np.isfinite(x)):
            return QPResult(None, status)
        x = np.asarray(x, dtype=np.float64)
        slack = x[n + n_t :] * problem.row_scales if relaxed else None
        return QPResult(x[:n] * problem.limits, "optimal", slack)


QP_BACKENDS: dict[str, type[DaqpQP] | type[CvxpyQP]] = {"daqp": DaqpQP, "cvxpy": CvxpyQP}
"""Backends by name: ``daqp`` (fast, default) and ``cvxpy`` (reference)."""
