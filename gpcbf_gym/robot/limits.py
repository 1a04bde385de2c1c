"""The UR3's joint, velocity and torque limits as arrays (the default arm's; every other arm's
are in its :class:`~gpcbf_gym.robot.spec.RobotSpec`).

The torque limits are the UR3's rated joint torques (base and shoulder size 3, elbow size 2,
wrists size 1). The URDF shipped by example-robot-data carries effort limits of a different arm;
they are not used anywhere in this package.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.robot.arms import UR3

N_JOINTS: Final[int] = UR3.n_joints
"""Number of the UR3's actuated joints."""

JOINT_NAMES: Final[tuple[str, ...]] = UR3.joints
"""The UR3's actuated joints, in the order of its ``q``, ``qd`` and ``u`` vectors."""

TORQUE_LIMITS: Final[NDArray[np.float64]] = UR3.torque_limit_array
"""(6,) symmetric joint torque limits, Nm: ``|u_i| <= TORQUE_LIMITS[i]``."""

VELOCITY_LIMITS: Final[NDArray[np.float64]] = UR3.velocity_limit_array
"""(6,) symmetric joint speed limits of the UR3, rad/s (180 deg/s base joints, 360 deg/s wrists)."""

POSITION_LIMITS: Final[NDArray[np.float64]] = np.array([high for _, high in UR3.position_limits])
"""(6,) symmetric joint position limits, rad, as in the URDF (the elbow is limited to +-pi)."""
POSITION_LIMITS.setflags(write=False)
