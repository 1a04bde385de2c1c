"""The environments' observation: one flat ``Box`` with named slots, defined here only.

Layout (float32, length ``2 n + 6 + 4 * obstacle_slots`` for an arm of ``n`` joints; the
entries below are the UR3's, ``n = 6``):

==========================  ============  ==================================================
slot                        entries       meaning
==========================  ============  ==================================================
``q``                       0-5           joint positions, rad
``qd``                      6-11          joint velocities, rad/s
``tool``                    12-14         tool position, world frame, m
``target``                  15-17         tool target, m
obstacle ``i``              18+4i..21+4i  centre (3) m and radius (1) m of obstacle ``i``
==========================  ============  ==================================================

The length alone does not tell the arm (a 5-joint arm's 1-slot observation is as long as a
7-joint arm's with no slot ... and 16 + 4 k = 20 + 4 (k - 1)): readers that infer a layout from a
length (:meth:`ObservationLayout.for_size`) are told the arm.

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
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.barrier import MAX_OBSTACLES, Sphere
from gpcbf_gym.robot.arms import UR3
from gpcbf_gym.robot.spec import RobotSpec

MAX_JOINT_SPEED = 100.0
"""PyBullet's default joint speed cap, rad/s; the observation bound on ``qd``."""

WORKSPACE_M = 1.5
"""Bound on every position in the observation, m."""

OBSTACLE_SLOT = 4
"""Numbers per obstacle slot: centre (3) and radius (1)."""


@dataclass(frozen=True)
class ObservationLayout:
    """Where everything is in an observation of ``robot`` with ``obstacle_slots`` slots.

    Attributes:
        obstacle_slots: number of obstacle slots, 1 to :data:`MAX_OBSTACLES`.
        robot: the arm (its joint count and position limits; default the UR3).

    Raises:
        ValueError: for a slot count out of range.
    """

    obstacle_slots: int = 1
    robot: RobotSpec = UR3

    def __post_init__(self) -> None:
        slots = self.obstacle_slots
        if not (isinstance(slots, int | np.integer) and 1 <= slots <= MAX_OBSTACLES):
            raise ValueError(
                f"obstacle_slots must be an integer in [1, {MAX_OBSTACLES}], got {slots}"
            )
        if not isinstance(self.robot, RobotSpec):
            raise ValueError(f"robot must be a RobotSpec, got {self.robot!r}")
        object.__setattr__(self, "obstacle_slots", int(slots))
        n = self.robot.n_joints
        for name, where in (
            ("q", slice(0, n)),
            ("qd", slice(n, 2 * n)),
            ("tool", slice(2 * n, 2 * n + 3)),
            ("target", slice(2 * n + 3, 2 * n + 6)),
        ):
            object.__setattr__(self, name, where)
        object.__setattr__(self, "obstacles_start", 2 * n + 6)

    q: slice = field(init=False, repr=False, compare=False)
    """Joint positions ``q`` (n,), rad."""
    qd: slice = field(init=False, repr=False, compare=False)
    """Joint velocities ``qd`` (n,), rad/s."""
    tool: slice = field(init=False, repr=False, compare=False)
    """Tool position (3,), m."""
    target: slice = field(init=False, repr=False, compare=False)
    """Tool target (3,), m."""
    obstacles_start: int = field(init=False, repr=False, compare=False)
    """Index of the first obstacle slot."""

    @property
    def size(self) -> int:
        """Length of the observation."""
        return self.obstacles_start + OBSTACLE_SLOT * self.obstacle_slots

    @classmethod
    def for_size(cls, size: int, robot: RobotSpec = UR3) -> ObservationLayout:
        """The layout of ``robot``'s observations of length ``size``.

        Raises:
            ValueError: no layout of that arm has that length.
        """
        start = 2 * robot.n_joints + 6
        slots, rest = divmod(size - start, OBSTACLE_SLOT)
        if rest or not 1 <= slots <= MAX_OBSTACLES:
            raise ValueError(
                f"an observation of the {robot.name} has {start} + 4 k numbers "
                f"(k = 1..{MAX_OBSTACLES} obstacle slots), got {size}"
            )
        return cls(slots, robot)

    def obstacle(self, index: int) -> slice:
        """Entries of obstacle slot ``index`` (centre then radius)."""
        if not 0 <= index < self.obstacle_slots:
            raise IndexError(f"obstacle slot {index} of {self.obstacle_slots}")
        start = self.obstacles_start + OBSTACLE_SLOT * index
        return slice(start, start + OBSTACLE_SLOT)

    def space(self) -> spaces.Box:
        """The ``Box`` of these observations (float32)."""
        low, high = _bounds(self.obstacle_slots, self.robot)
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
        low, high = _bounds(
            self.obstacle_slots, self.robot
        )  # the space's, without building a Box a step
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
    observation: ArrayLike, robot: RobotSpec = UR3
) -> tuple[NDArray[np.float64], ObservationLayout, bool]:
    """``(batch (k, size) float64, its layout, batched)`` for one observation (size,) or a
    batch (k, size) of ``robot``'s: how a stateless ``predict`` policy reads its input.

    Raises:
        ValueError: another shape, a length no layout has, or a non-finite entry.
    """
    obs = np.asarray(observation, dtype=np.float64)
    batch = obs if obs.ndim == 2 else obs[None]
    if batch.ndim != 2 or not np.all(np.isfinite(batch)):
        raise ValueError(f"observation must be finite, (size,) or (n, size), got {obs.shape}")
    return batch, ObservationLayout.for_size(batch.shape[1], robot), obs.ndim == 2


def layout_of(observation: Any, robot: RobotSpec = UR3) -> ObservationLayout:
    """The layout of one observation (size,) or of a batch's rows (k, size) of ``robot``'s.

    Raises:
        ValueError: no layout of that arm has that length.
    """
    return ObservationLayout.for_size(int(np.shape(observation)[-1]), robot)


@functools.lru_cache(maxsize=8 * MAX_OBSTACLES)
def _bounds(
    obstacle_slots: int, robot: RobotSpec
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """``low`` and ``high`` (read-only, float32) of ``robot``'s observations with that many
    slots (joint positions: the larger of the limits' magnitudes, symmetric)."""
    n = robot.n_joints
    limits = np.abs(np.asarray(robot.position_limits, dtype=np.float64)).max(axis=1)
    w = np.full(3, WORKSPACE_M)
    slot_high = np.concatenate([w, [WORKSPACE_M]])
    slot_low = np.concatenate([-w, [0.0]])
    high = np.concatenate(
        [limits, np.full(n, MAX_JOINT_SPEED), w, w] + [slot_high] * obstacle_slots
    ).astype(np.float32)
    low = np.concatenate(
        [-limits, np.full(n, -MAX_JOINT_SPEED), -w, -w] + [slot_low] * obstacle_slots
    ).astype(np.float32)
    low.flags.writeable = high.flags.writeable = False
    return low, high
