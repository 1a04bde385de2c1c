"""A point-mass stand-in for the arm: a model and an env with no Pinocchio and no PyBullet.

The "tool" is the first three coordinates of ``q`` (m), so ``p = q[:3]``, ``J = [I 0]`` and
``Jdot qd = 0``. The nominal model believes ``qdd = u / m_hat``; the stub env integrates
``qdd = (u + m g e_z) / m`` with an unknown downward force.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gpcbf_gym.barrier import Sphere
from gpcbf_gym.learning.uncertainty import RowBounds
from gpcbf_gym.robot.model import ToolKinematics

LIMITS = np.full(6, 10.0)


class PointMassModel:
    """``qdd = f0_low + g0_low u`` with ``f0_low = drift`` and ``g0_low = I / mass``."""

    def __init__(self, mass: float = 1.0, drift: np.ndarray | None = None) -> None:
        self.mass = mass
        self.drift = np.zeros(6) if drift is None else drift

    def tool_kinematics(self, q: np.ndarray, qd: np.ndarray) -> ToolKinematics:
        J = np.hstack([np.eye(3), np.zeros((3, 3))])
        return ToolKinematics(p=np.array(q[:3], dtype=float), J=J, jdot_qd=np.zeros(3))

    def acceleration_terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.drift.copy(), np.eye(6) / self.mass


class FixedBounds:
    """An uncertainty source with given bounds (same for every row)."""

    mode = "gp"

    def __init__(self, drift_lower: float, m: np.ndarray, rho: np.ndarray) -> None:
        self.drift_lower, self.m, self.rho = drift_lower, m, rho

    def row_bounds(self, x: np.ndarray, A: np.ndarray, k_delta: float | None = None) -> RowBounds:
        k = len(A)
        return RowBounds(
            np.full(k, self.drift_lower),
            np.tile(self.m, (k, 1)),
            np.tile(self.rho, (k, 1)),
            sig_a=np.zeros(6),
            sig_d=np.zeros((6, 6)),
        )


class PointMassEnv(gym.Env[np.ndarray, np.ndarray]):
    """A point mass pushed towards a sphere; exposes what ``SafetyFilter`` reads."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, mass: float = 1.2, gravity: float = 3.0, dt: float = 0.01) -> None:
        self.nominal_model = PointMassModel(mass=1.0)
        self.mass, self.gravity, self.dt = mass, gravity, dt
        self.obstacle = Sphere((0.0, 0.0, 0.0), 0.2)
        self.torque_limits = LIMITS.copy()
        self.action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (12,), np.float64)
        self._x = np.zeros(12)

    @property
    def state(self) -> np.ndarray:
        return self._x.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        super().reset(seed=seed)
        self._x = np.zeros(12)
        self._x[2] = 0.5  # 0.3 m above the sphere's surface
        return self.state, {}

    def step(self, action: np.ndarray) -> tuple:
        u = np.asarray(action, dtype=float) * self.torque_limits
        qdd = u / self.mass
        qdd[2] -= self.gravity
        self._x[6:] += self.dt * qdd
        self._x[:6] += self.dt * self._x[6:]
        b = self.obstacle.barrier(self._x[:3])
        return self.state, 0.0, False, False, {"b": b, "cost": float(b < 0)}


class ConeBounds:
    """A source with an exact cone bound, the same for every row: ``a Delta ~ N(beta^T y,
    y^T S y)``, ``y = [1, u]``; it centres its bound like the affine-kernel GP
    (:func:`~gpcbf_gym.safety.bounds.cone_bounds`)."""

    mode = "gp"
    centres = True

    def __init__(self, beta: np.ndarray, cov: np.ndarray, k_delta: float = 2.0) -> None:
        self.beta, self.cov, self.k_delta = beta, cov, k_delta

    def row_bounds(
        self,
        x: np.ndarray,
        A: np.ndarray,
        k_delta: float | None = None,
        centre: np.ndarray | None = None,
        gradient: bool = False,
    ) -> RowBounds:
        from gpcbf_gym.safety.bounds import cone_bounds

        k = len(A)
        beta = np.tile(self.beta, (k, 1))
        cov = np.tile(self.cov, (k, 1, 1))
        k_delta = self.k_delta if k_delta is None else k_delta
        return cone_bounds(beta, cov, k_delta, centre, gradient)
