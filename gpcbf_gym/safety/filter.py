"""GP-HOCBF safety filter: the minimal change of a nominal torque that keeps the tool safe.

At a state ``x`` with nominal torque ``u_nom`` the filter solves (paper eq. 41 with the sound,
element-wise input-gain bound of NOTES section 3)

    min_u   (u - u_nom)^T W (u - u_nom)
    s.t.    c_i + g_i^T u - rho_i^T |u| >= 0       for every obstacle i   (see ``hocbf.py``)
                                                   [and every joint, with joint_speed_limits]
            -u_max <= u <= u_max

with ``W = I`` (``cost="plain"``, the paper's) or ``W = Mh^-1 / ||Mh^-1||`` (``"inverse_inertia"``,
the default: a torque change is measured by the acceleration it causes, so corrections are made
by the joints that move the tool, not mostly by the light wrists). The problem is convex. It is
formulated in cvxpy with Parameters (DPP), ``|u|`` as ``cp.abs``: the reference
(``qp_solver="cvxpy"``); the default solves the same QP in epigraph form with DAQP
(``qp_solver="daqp"``, see ``qp.py``), about 10 times faster (``make bench``) and equal to
1e-6 (tested).

Order of attempts, each reported in :class:`SafetyReport`:

1. ``u_nom`` inside the box and satisfying every row: it is the optimum; returned as is
   (``solver_status="inactive"``, ``intervened=False``).
2. The hard QP. Accepted if the solver reports optimal and the answer is finite, in the box and
   meets every row to ``tolerance``.
3. Otherwise the relaxed QP, with a slack ``s >= 0`` on each row and the penalty
   ``slack_weight * (sum(s) + ||s||^2)`` (``feasible=False``, ``slack`` reported).
4. If that fails too (solver error, non-finite answer): the fallback torque, which maximises the
   most violated row inside the box: per joint ``u_j = u_max,j sign(g_j)`` where
   ``|g_j| > rho_j``, else 0 (``solver_status="fallback"``).

The filter computes from the nominal model, the obstacles, an uncertainty source and the state:
never from a simulator.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.barrier import Sphere
from gpcbf_gym.learning.uncertainty import UncertaintySource
from gpcbf_gym.robot._validate import as_vector
from gpcbf_gym.robot.limits import N_JOINTS
from gpcbf_gym.safety.config import FilterConfig
from gpcbf_gym.safety.hocbf import HOCBFRows, hocbf_rows
from gpcbf_gym.safety.qp import QP_BACKENDS, QPBackend
from gpcbf_gym.types import ControlModel


@dataclass(frozen=True)
class SafetyReport:
    """What one filter call did (all torques in Nm, barrier values in the units of ``b``).

    Attributes:
        mode: the uncertainty source's mode (``nominal``, ``gp``, ``oracle``).
        u_nominal, u_safe: (6,) torques.
        intervened: whether ``u_safe`` differs from ``u_nominal``.
        b: (k,) barrier values of the ``k`` obstacles, m^2. psi1: (k,) ``bd + k1 b``, m^2/s.
        margin: (r,) row values at ``u_safe`` (>= 0 when the row holds): the ``k`` obstacle rows,
            m^2/s^2, then the 12 joint-speed rows if configured (upper then lower), rad/s.
        slack: (r,) slack used by the relaxed QP (zeros otherwise).
        feasible: whether ``u_safe`` satisfies every row.
        solver_status: ``inactive``, ``optimal``, ``relaxed``, or ``fallback``, with the solver's
            own status after a colon where there is one.
        solve_time_s: wall time of the call, s.
        timings: its parts, s: ``model_s``, ``uncertainty_s``, ``assembly_s``, ``qp_s``.
        sig_a: (6,) drift GP std at ``x`` (gp mode), else None.
        sig_d: (6, 6) total GP std at the query points (gp mode), else None.
    """

    mode: str
    u_nominal: NDArray[np.float64]
    u_safe: NDArray[np.float64]
    intervened: bool
    b: NDArray[np.float64]
    psi1: NDArray[np.float64]
    margin: NDArray[np.float64]
    slack: NDArray[np.float64]
    feasible: bool
    solver_status: str
    solve_time_s: float
    timings: dict[str, float]
    sig_a: NDArray[np.float64] | None = None
    sig_d: NDArray[np.float64] | None = None

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (for ``info["safety"]``); ``None`` entries are left out."""
        return {k: v for k, v in asdict(self).items() if v is not None}


class GPHOCBFFilter:
    """The safety filter core (no Gymnasium, no simulator).

    Args:
        model: the nominal model (dynamics and exact kinematics), e.g. a
            :class:`~gpcbf_gym.robot.NominalModel`.
        obstacles: spheres the tool must stay out of (one row each).
        uncertainty: bounds on the model error (nominal, GP or oracle source).
        config: gains and options.
        control_dt: control period, s (each torque is held that long); needed only with
            ``config.joint_speed_limits``.
    """

    def __init__(
        self,
        model: ControlModel,
        obstacles: Sequence[Sphere],
        uncertainty: UncertaintySource,
        config: FilterConfig | None = None,
        control_dt: float | None = None,
    ) -> None:
        self.model = model
        self.uncertainty = uncertainty
        self.config = config if config is not None else FilterConfig()
        self.limits = np.asarray(self.config.torque_limits)
        self.qp: QPBackend = QP_BACKENDS[self.config.qp_solver](
            self.limits, self.config.slack_weight
        )
        self.obstacles = tuple(obstacles)
        speeds = self.config.joint_speed_limits
        self._speed_limits = None if speeds is None else np.asarray(speeds)
        if control_dt is not None and not (np.isfinite(control_dt) and control_dt > 0.0):
            raise ValueError(f"control_dt must be finite and > 0, got {control_dt}")
        if speeds is not None and control_dt is None:
            raise ValueError("joint_speed_limits need the control period: pass control_dt")
        self.control_dt = 0.0 if control_dt is None else float(control_dt)

    @property
    def obstacles(self) -> tuple[Sphere, ...]:
        """The spheres guarded against; may be replaced between calls (e.g. at a reset)."""
        return self._obstacles

    @obstacles.setter
    def obstacles(self, spheres: Sequence[Sphere]) -> None:
        spheres = tuple(spheres)
        if not spheres or not all(isinstance(s, Sphere) for s in spheres):
            raise ValueError(f"obstacles must be a non-empty sequence of Sphere, got {spheres}")
        self._obstacles = spheres

    @property
    def mode(self) -> str:
        """``nominal``, ``gp`` or ``oracle``: the uncertainty source's mode."""
        return str(self.uncertainty.mode)

    def rows(self, x: NDArray[np.float64]) -> HOCBFRows:
        """The constraint rows at ``x`` (12,)."""
        c = self.config
        return hocbf_rows(
            x,
            self.model,
            self._obstacles,
            self.uncertainty,
            c.k1,
            c.k2,
            c.k_delta,
            self._speed_limits,
            self.control_dt,
            c.speed_decay,
        )

    def filter(self, x: ArrayLike, u_nom: ArrayLike) -> tuple[NDArray[np.float64], SafetyReport]:
        """Safe torque (6,) Nm for state ``x`` (12,) and nominal torque ``u_nom`` (6,) Nm.

        Raises:
            ValueError: if ``x`` or ``u_nom`` has the wrong shape or is not finite.
        """
        start = time.perf_counter()
        x = as_vector("x", x, 2 * N_JOINTS)
        u_nom = as_vector("u_nom", u_nom, N_JOINTS)
        rows = self.rows(x)
        tol = self.config.tolerance
        in_box = bool(np.all(np.abs(u_nom) <= self.limits))
        slack = np.zeros(len(rows.c))
        solve_start = time.perf_counter()
        if in_box and np.all(rows.margin(u_nom) >= 0.0):
            u, status = u_nom.copy(), "inactive"
        else:
            u, status, slack = self._solve(rows, u_nom)
        qp_s = time.perf_counter() - solve_start
        margin = rows.margin(u)
        psi1 = np.array([t.psi1(self.config.k1) for t in rows.barriers])
        report = SafetyReport(
            mode=self.mode,
            u_nominal=u_nom,
            u_safe=u,
            intervened=bool(np.max(np.abs(u - u_nom)) > 1e-9),
            b=np.array([t.b for t in rows.barriers]),
            psi1=psi1,
            margin=margin,
            slack=slack,
            feasible=bool(np.all(margin >= -tol)),
            solver_status=status,
            solve_time_s=time.perf_counter() - start,
            timings={**rows.timings, "qp_s": qp_s},
            sig_a=rows.bounds.sig_a,
            sig_d=rows.bounds.sig_d,
        )
        return u, report

    def _cost_weight(self, rows: HOCBFRows) -> NDArray[np.float64]:
        """``W`` (6, 6): identity, or the symmetrised ``Mh^-1`` normalised to unit norm."""
        if self.config.cost == "plain":
            return np.eye(N_JOINTS)
        W = rows.g0_low / np.linalg.norm(rows.g0_low)
        return np.asarray(0.5 * (W + W.T))

    def _solve(
        self, rows: HOCBFRows, u_nom: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], str, NDArray[np.float64]]:
        W = self._cost_weight(rows)
        zero = np.zeros(len(rows.c))
        u, status, _ = self.qp.solve(rows.c, rows.G, rows.rho, W, u_nom, relaxed=False)
        if u is not None and _finite(u):
            u = self._clip(u)
            if np.all(rows.margin(u) >= -self.config.tolerance):
                return u, f"optimal:{self.qp.name}", zero
        u, status, slack = self.qp.solve(rows.c, rows.G, rows.rho, W, u_nom, relaxed=True)
        if u is not None and _finite(u):
            return self._clip(u), f"relaxed:{self.qp.name}", np.maximum(np.asarray(slack), 0.0)
        return self.fallback(rows), f"fallback:{self.qp.name}:{status}", zero

    def _clip(self, u: Any) -> NDArray[np.float64]:
        return np.clip(np.asarray(u, dtype=np.float64), -self.limits, self.limits)

    def fallback(self, rows: HOCBFRows) -> NDArray[np.float64]:
        """Torque (6,) Nm that maximises the most violated row inside the box.

        The row ``c + g^T u - rho^T |u|`` is separable in ``u``: its maximum over the box is at
        ``u_j = u_max,j sign(g_j)`` where ``|g_j| > rho_j`` and ``u_j = 0`` elsewhere.
        """
        worst = int(np.argmin(rows.margin(np.zeros(N_JOINTS))))
        g, rho = rows.G[worst], rows.rho[worst]
        return np.where(np.abs(g) > rho, np.sign(g) * self.limits, 0.0)


def _finite(u: Any) -> bool:
    return u is not None and bool(np.all(np.isfinite(u)))
