"""The environments' observation: one flat ``Box`` with named slots, defined here only.

Layout (float32, length ``18 + 4 * obstacle_slots``):

==========================  ============  ==================================================
slot                        entries       meaning
==========================  ============  ==================================================
``q``                       0-5           joint positions, rad
``qd``                      6-11          joint velocities, rad/s
``tool``                    12-14         tool position, world frame, m
``target``                  15-17         tool target, m
obstacle ``i``              18+4i..21+4i  centre (3) m and radius (1) m of obstacle ``i``
==========================  ============  ==================================================

An environment with fewer obstacles than slots fills the rest with zeros: **a slot whose radius
is 0 is empty** (the mask is ``radius > 0``, :meth:`ObservationLayout.mask`). With one slot (the
default of a one-obstacle scene) the observation is the 22 numbers of the first release, so
agents trained on it still load and run.

Why a flat ``Box`` and not a ``Dict``: stable-baselines3's ``MlpPolicy`` and every SB3 algorithm
take a ``Box`` as is (a ``Dict`` needs ``MultiInputPolicy`` and breaks saved agents), and a fixed
size with a radius-0 mask is how a fixed-size network reads a varying number of obstacles.
Readers use the slot names (:meth:`ObservationLayout.q`, :meth:`~ObservationLayout.obstacles`),
never literal indices.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.barrier import MAX_OBSTACLES, Sphere
from gpcbf_gym.robot.limits import N_JOINTS, POSITION_LIMITS

MAX_JOINT_SPEED = 100.0
"""PyBullet's default joint speed cap, rad/s; the observation bound on ``qd``."""

WORKSPACE_M = 1.5
"""Bound on every position in the observation, m."""

OBSTACLE_SLOT = 4
"""Numbers per obstacle slot: centre (3) and radius (1)."""


@dataclass(frozen=True)
class ObservationLayout:
    """Where everything is in an observation with ``obstacle_slots`` obstacle slots.

    Attributes:
        obstacle_slots: number of obstacle slots, 1 to :data:`MAX_OBSTACLES`.

    Raises:
        ValueError: for a slot count out of range.
    """

    obstacle_slots: int = 1

    q = slice(0, N_JOINTS)
    qd = slice(N_JOINTS, 2 * N_JOINTS)
    tool = slice(2 * N_JOINTS, 2 * N_JOINTS + 3)
    target = slice(2 * N_JOINTS + 3, 2 * N_JOINTS + 6)
    obstacles_start = 2 * N_JOINTS + 6

    def __post_init__(self) -> None:
        slots = self.obstacle_slots
        if not (isinstance(slots, int | np.integer) and 1 <= slots <= MAX_OBSTACLES):
            raise ValueError(
                f"obstacle_slots must be an integer in [1, {MAX_OBSTACLES}], got {slots}"
            )
        object.__setattr__(self, "obstacle_slots", int(slots))

    @property
    def size(self) -> int:
        """Length of the observation."""
        return self.obstacles_start + OBSTACLE_SLOT * self.obstacle_slots

    @classmethod
    def for_size(cls, size: int) -> ObservationLayout:
        """The layout of observations of length ``size``.

        Raises:
            ValueError: no layout has that length.
        """
        slots, rest = divmod(size - cls.obstacles_start, OBSTACLE_SLOT)
        if rest or not 1 <= slots <= MAX_OBSTACLES:
            raise ValueError(
                f"an observation has 18 + 4 k numbers (k = 1..{MAX_OBSTACLES} obstacle slots), "
                f"got {size}"
            )
        return cls(slots)

    def obstacle(self, index: int) -> slice:
        """Entries of obstacle slot ``index`` (centre then radius)."""
        if not 0 <= index < self.obstacle_slots:
            raise IndexError(f"obstacle slot {index} of {self.obstacle_slots}")
        start = self.obstacles_start + OBSTACLE_SLOT * index
        return slice(start, start + OBSTACLE_SLOT)

    def space(self) -> spaces.Box:
        """The ``Box`` of these observations (float32)."""
        low, high = _bounds(self.obstacle_slots)
        return spaces.Box(low=low.copy(), high=high.copy(), dtype=np.float32)

    def build(
        self,
        q: ArrayLike,
        qd: ArrayLike,
        tool: ArrayLike,
        target: ArrayLike,
        obstacles: tuple[Sphere, ...] | list[Sphere],
    ) -> NDArray[np.float32]:
        """The observation (clipped to :meth:`space`).

        Raises:
            ValueError: more obstacles than slots (or none).
        """
        if not 1 <= len(obstacles) <= self.obstacle_slots:
            raise ValueError(
                f"{len(obstacles)} obstacles do not fit {self.obstacle_slots} observation slots"
            )
        slots = np.zeros(OBSTACLE_SLOT * self.obstacle_slots)
        for i, sphere in enumerate(obstacles):
            slots[OBSTACLE_SLOT * i : OBSTACLE_SLOT * (i + 1)] = (*sphere.center, sphere.radius)
        observation = np.concatenate([q, qd, tool, target, slots]).astype(np.float32)
        low, high = _bounds(self.obstacle_slots)  # the space's, without building a Box a step
        return np.clip(observation, low, high)

    def checked(self, observation: ArrayLike) -> NDArray[np.float64]:
        """``observation`` as float64 if it has this layout's length.

        Raises:
            ValueError: another shape.
        """
        obs = np.asarray(observation, dtype=np.float64)
        if obs.shape != (self.size,):
            raise ValueError(f"observation must have shape ({self.size},), got {obs.shape}")
        return obs

    def mask(self, observation: ArrayLike) -> NDArray[np.bool_]:
        """(obstacle_slots,) which slots hold an obstacle (radius > 0)."""
        obs = self.checked(observation)
        radii = obs[self.obstacles_start + OBSTACLE_SLOT - 1 :: OBSTACLE_SLOT]
        return np.asarray(radii > 0.0)

    def obstacles(self, observation: ArrayLike) -> list[Sphere]:
        """The obstacles in the filled slots, in slot order."""
        obs = self.checked(observation)
        spheres = []
        for i, filled in enumerate(self.mask(obs)):
            if filled:
                values = obs[self.obstacle(i)]
                spheres.append(Sphere((values[0], values[1], values[2]), float(values[3])))
        return spheres


def observation_batch(
    observation: ArrayLike,
) -> tuple[NDArray[np.float64], ObservationLayout, bool]:
    """``(batch (n, size) float64, its layout, batched)`` for one observation (size,) or a
    batch (n, size): how a stateless ``predict`` policy reads its input.

    Raises:
        ValueError: another shape, a length no layout has, or a non-finite entry.
    """
    obs = np.asarray(observation, dtype=np.float64)
    batch = obs if obs.ndim == 2 else obs[None]
    if batch.ndim != 2 or not np.all(np.isfinite(batch)):
        raise ValueError(f"observation must be finite, (size,) or (n, size), got {obs.shape}")
    return batch, ObservationLayout.for_size(batch.shape[1]), obs.ndim == 2


def layout_of(observation: Any) -> ObservationLayout:
    """The layout of one observation (size,) or of a batch's rows (n, size).

    Raises:
        ValueError: no layout has that length.
    """
    return ObservationLayout.for_size(int(np.shape(observation)[-1]))


@functools.lru_cache(maxsize=MAX_OBSTACLES)
def _bounds(obstacle_slots: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """``low`` and ``high`` (read-only, float32) of the observations with that many slots."""
    w = np.full(3, WORKSPACE_M)
    slot_high = np.concatenate([w, [WORKSPACE_M]])
    slot_low = np.concatenate([-w, [0.0]])
    high = np.concatenate(
        [POSITION_LIMITS, np.full(N_JOINTS, MAX_JOINT_SPEED), w, w] + [slot_high] * obstacle_slots
    ).astype(np.float32)
    low = np.concatenate(
        [-POSITION_LIMITS, np.full(N_JOINTS, -MAX_JOINT_SPEED), -w, -w]
        + [slot_low] * obstacle_slots
    ).astype(np.float32)
    low.flags.writeable = high.flags.writeable = False
    return low, high
