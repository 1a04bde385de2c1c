"""Exact polish of an approximate QP answer: guess the active set, solve its KKT system, verify.

For the scaled problem (:class:`~gpcbf_gym.safety.qp.ScaledQP`)

    min 0.5 v^T H v + f^T v   s.t.   r_i(v) = c_i + G_i v - rho_i |v - v_c| >= 0,   |v| <= 1

a solver's answer ``v~`` (DAQP moves it by up to ~1e-6 Nm through the epigraph form's tiny
``t``-Hessian; Clarabel stops at its tolerance) names a candidate active set: rows with
``r_i(v~) ~ 0``, joints at the box ``|v~_j| ~ 1``, joints at the kink ``v~_j ~ v_c,j`` (where
some ``rho_ij > 0``), and the signs ``s_j`` of ``v~_j - v_c,j`` for the others. On that set every
row is linear, ``c_i + rho_i (s * v_c) + (G_i - rho_i * s) v``, and the optimum solves one linear
system

    [H_ff   -E_f^T] [v_f   ]   [-f_f - H_fF v_F]
    [E_f     0    ] [lambda] = [-e_A - E_F v_F ]   (E = G - rho * s, e = c + rho (s * v_c),
                                                       on the active rows)

with the fixed joints ``F`` (box and kink) at their values. The candidate is accepted only if it
meets the KKT conditions of the original problem: every row and the box hold, the free joints keep
their signs, ``lambda >= 0``, the box multipliers have the right sign, and at each kink
``|(H v + f)_j - lambda^T G_j| <= lambda^T rho_j`` (the subgradient of ``|v_j - v_c,j|``; one-sided
for a kink on the box's edge). Then it is the
unique optimum (the problem is strictly convex), to the precision of a 6x6 solve: both backends
polished give the same torques. Otherwise :func:`polish` returns None and the caller keeps the
solver's answer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.safety.qp import ScaledQP

_ACTIVITY = ((1e-7, 1e-6), (1e-5, 1e-4), (1e-3, 1e-3))
"""(joint, row) thresholds tried in turn to read the active set off the approximate answer."""

_RELATIVE_TOL = 1e-9
"""KKT residuals accepted, relative to the size of each joint's own terms."""


def polish(problem: ScaledQP, v: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The exact optimum (6,) in box units if an active set read off ``v`` (6,) is optimal.

    When the set read off ``v`` is not quite right (a solver that stopped at its tolerance), the
    KKT check names the most violated condition and the set is corrected by one change (a row
    or a bound added or dropped, a joint fixed at or released from the kink), a bounded number
    of times. Only a point that passes every check is returned, so the corrections cannot make
    the answer wrong, only find it more often.
    """
    robust = np.any(problem.rho > 0.0, axis=0)
    for joint_tol, row_tol in _ACTIVITY:
        kink = (np.abs(v - problem.v_c) <= joint_tol) & robust
        box = (np.abs(v) >= 1.0 - joint_tol) & ~kink
        sets = _ActiveSet(
            box=box,
            kink=kink,
            signs=np.where(kink, 0.0, np.where(box, np.sign(v), np.sign(v - problem.v_c))),
            rows=problem.margin(v) <= row_tol,
        )
        for _ in range(_MAX_CORRECTIONS):
            solved = _solve_active_set(problem, sets)
            if solved is None:
                break
            candidate, weights = solved
            correction = _kkt_correction(problem, candidate, weights, sets, robust)
            if correction is None:
                return candidate
            if not correction.apply(sets):
                break
    return None


_MAX_CORRECTIONS = 12


@dataclass
class _ActiveSet:
    """Joints at the box (at ``signs``), joints at the kink (at ``v_c``), the signs of
    ``v - v_c`` of the others, and the active rows. At the box, ``sign(v - v_c)`` is the box's
    side (a centre on the box's edge with ``v`` there is a kink)."""

    box: NDArray[np.bool_]
    kink: NDArray[np.bool_]
    signs: NDArray[np.float64]
    rows: NDArray[np.bool_]


@dataclass(frozen=True)
class _Correction:
    """One change of the active set: ``kind`` in ``drop_row``, ``add_row``, ``to_box``,
    ``to_kink``, ``release`` (from the box or the kink, with ``sign``), or ``give_up``."""

    kind: str
    index: int = 0
    sign: float = 0.0

    def apply(self, sets: _ActiveSet) -> bool:
        j = self.index
        if self.kind == "drop_row":
            sets.rows[j] = False
        elif self.kind == "add_row":
            sets.rows[j] = True
        elif self.kind == "to_box":
            sets.box[j], sets.signs[j] = True, self.sign
        elif self.kind == "to_kink":
            sets.kink[j], sets.signs[j] = True, 0.0
        elif self.kind == "release":
            sets.box[j], sets.kink[j], sets.signs[j] = False, False, self.sign
        return self.kind != "give_up"


def _solve_active_set(
    problem: ScaledQP, sets: _ActiveSet
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The KKT system of the module docstring: ``(v, lambda)``, or None if it is singular."""
    box, kink, signs, active = sets.box, sets.kink, sets.signs, sets.rows
    fixed, free = kink | box, ~(kink | box)
    v_fixed = np.where(box, signs, np.where(kink, problem.v_c, 0.0))
    E = (problem.G - problem.rho * signs)[active]
    e = (problem.c + problem.rho @ (signs * problem.v_c))[active]
    n_free, n_active = int(free.sum()), int(active.sum())
    if n_active > n_free:
        return None  # degenerate: more active rows than free joints
    K = np.zeros((n_free + n_active, n_free + n_active))
    K[:n_free, :n_free] = problem.H[np.ix_(free, free)]
    K[:n_free, n_free:] = -E[:, free].T
    K[n_free:, :n_free] = E[:, free]
    rhs = np.concatenate(
        [
            -problem.f[free] - problem.H[np.ix_(free, fixed)] @ v_fixed[fixed],
            -e - E[:, fixed] @ v_fixed[fixed],
        ]
    )
    try:
        solution = np.linalg.solve(K, rhs)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(solution)):
        return None
    candidate = v_fixed.copy()
    candidate[free] = solution[:n_free]
    weights = np.zeros(len(problem.c))
    weights[active] = solution[n_free:]
    return candidate, weights


def _kkt_correction(
    problem: ScaledQP,
    v: NDArray[np.float64],
    weights: NDArray[np.float64],
    sets: _ActiveSet,
    robust: NDArray[np.bool_],
) -> _Correction | None:
    """None if ``v`` (with row multipliers ``weights``) is the optimum, else the change of the
    active set that mends the most violated KKT condition."""
    box, kink, signs = sets.box, sets.kink, sets.signs
    free = ~(box | kink)
    signed = free & robust  # where |v_j - v_c,j| was linearised as s_j (v_j - v_c,j)
    if np.any(weights < -1e-9 * max(1.0, float(np.max(np.abs(weights), initial=0.0)))):
        return _Correction("drop_row", int(np.argmin(weights)))
    outside = np.where(free, np.abs(v) - 1.0, -np.inf)
    if np.max(outside) > 1e-12:
        j = int(np.argmax(outside))
        return _Correction("to_box", j, float(np.sign(v[j])))
    flipped = np.where(signed, -signs * (v - problem.v_c), -np.inf)
    if np.max(flipped) > 1e-12:
        return _Correction("to_kink", int(np.argmax(flipped)))
    margin = problem.margin(v)
    if np.min(margin) < -1e-10:
        return _Correction("add_row", int(np.argmin(margin)))
    Hv = problem.H @ v
    pull = Hv + problem.f - weights @ problem.G  # the Lagrangian's gradient without |v|
    robust_pull = weights @ problem.rho
    size = np.abs(Hv) + np.abs(problem.f) + np.abs(weights) @ (np.abs(problem.G) + problem.rho)
    tol = _RELATIVE_TOL * np.maximum(size, 1e-300)
    lagrangian = pull + robust_pull * signs  # where v_j != v_c,j: d|v_j - v_c,j| = s_j
    if np.any(np.abs(lagrangian[free]) > 1e3 * tol[free]):
        return _Correction("give_up")  # the linear solve itself is off: nothing to mend
    wrong_side = np.where(box, signs * lagrangian / tol, -np.inf)  # at the box: s_j L_j <= 0
    # at a kink inside the box |L'_j| <= rho_j; on the box's edge (v_c,j = +-1) only the
    # inward direction is open, so only a pull outward past rho_j is a violation
    edge = np.where(np.abs(problem.v_c) >= 1.0, np.sign(problem.v_c), 0.0)
    kink_excess = np.where(edge == 0.0, np.abs(pull), edge * pull) - robust_pull
    leaving = np.where(kink, kink_excess / tol, -np.inf)
    if max(np.max(wrong_side), np.max(leaving)) <= 1.0:
        return None
    if np.max(wrong_side) >= np.max(leaving):
        j = int(np.argmax(wrong_side))
        return _Correction("release", j, float(signs[j]))
    j = int(np.argmax(leaving))
    return _Correction("release", j, -float(np.sign(pull[j])))
