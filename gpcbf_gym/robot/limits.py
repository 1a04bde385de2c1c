"""UR3 joint, velocity and torque limits, in one place.

The torque limits are the UR3's rated joint torques (base and shoulder size 3, elbow size 2,
wrists size 1). The URDF shipped by example-robot-data carries effort limits of a different arm;
they are not used anywhere in this package.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

N_JOINTS: Final[int] = 6
"""Number of actuated joints."""

JOINT_NAMES: Final[tuple[str, ...]] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
"""Actuated joints, in the order of every ``q``, ``qd`` and ``u`` vector in this package."""


def _frozen(values: list[float]) -> NDArray[np.float64]:
    array = np.asarray(values, dtype=np.float64)
    array.setflags(write=False)
    return array


TORQUE_LIMITS: Final[NDArray[np.float64]] = _frozen([56.0, 56.0, 28.0, 12.0, 12.0, 12.0])
"""(6,) symmetric joint torque limits, Nm: ``|u_i| <= TORQUE_LIMITS[i]``."""

VELOCITY_LIMITS: Final[NDArray[np.float64]] = _frozen(
    [np.pi, np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi]
)
"""(6,) symmetric joint speed limits of the UR3, rad/s (180 deg/s base joints, 360 deg/s wrists)."""

POSITION_LIMITS: Final[NDArray[np.float64]] = _frozen(
    [2 * np.pi, 2 * np.pi, np.pi] + [2 * np.pi] * 3
)
"""(6,) symmetric joint position limits, rad, as in the URDF (the elbow is limited to +-pi)."""
