"""The arms shipped with the library: example-robot-data's UR3, UR5, UR10, Panda, Z1 and SO-101.

:func:`robot_spec` turns a name (or a spec) into a :class:`~gpcbf_gym.robot.spec.RobotSpec`;
:data:`ROBOTS` holds them all. The UR3 (the default) keeps the first release's numbers: the
UR3's rated torques, its speed limits, the home pose and the named control points of
:data:`~gpcbf_gym.robot.points.UR3_CONTROL_POINTS`. The others take torque and speed limits
from their URDF's ``effort`` and ``velocity`` and a home pose with the tool in front of the
base, pointing down; their tasks are the UR3's scaled by the arm's reach (tool distance from the
first joint at home) and their control points cover the links' tubes.

Held joints (made fixed in the URDF the model and the plant read): the Panda's two fingers
(open, 0.04 m), the Z1's gripper (closed, 0 rad) and the SO-101's gripper (closed, 0 rad).
"""

from __future__ import annotations

import math
from typing import Final

from gpcbf_gym.robot.points import UR3_CONTROL_POINTS, ControlPoint
from gpcbf_gym.robot.spec import RobotSpec, TaskSpace

_UR_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
_UR_HOME = (0.0, -1.57, 1.57, -1.57, -1.57, 0.0)
_UR_LIMITS = (
    ((-2 * math.pi, 2 * math.pi),) * 2 + ((-math.pi, math.pi),) + ((-2 * math.pi, 2 * math.pi),) * 3
)


def _ur_points(
    forearm: float, upper_arm: float, radii: tuple[float, float, float, float]
) -> tuple[ControlPoint, ...]:
    wrist, forearm_r, elbow, upper_r = radii
    return (
        ControlPoint("tool", "tool0"),
        ControlPoint("wrist", "wrist_2_link", radius=wrist),
        ControlPoint("forearm", "forearm_link", (0.0, 0.0, forearm), forearm_r),
        ControlPoint("elbow", "forearm_link", radius=elbow),
        ControlPoint("upper_arm", "upper_arm_link", (0.0, 0.0, upper_arm), upper_r),
    )


UR3: Final = RobotSpec(
    name="ur3",
    urdf="robots/ur_description/urdf/ur3_robot.urdf",
    joints=_UR_JOINTS,
    tool_frame="tool0",
    torque_limits=(56.0, 56.0, 28.0, 12.0, 12.0, 12.0),
    velocity_limits=(math.pi, math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi),
    position_limits=_UR_LIMITS,
    home=_UR_HOME,
    control_points=tuple(UR3_CONTROL_POINTS.values()),
    tasks=TaskSpace(),
    pid_inertia=(0.17, 0.32, 0.11, 0.006, 0.005, 0.005),
)
"""The UR3 (rated torques 56, 56, 28, 12, 12, 12 Nm; the URDF's effort limits are another
arm's), the first release's arm and the default everywhere."""

UR5: Final = RobotSpec(
    name="ur5",
    urdf="robots/ur_description/urdf/ur5_robot.urdf",
    joints=_UR_JOINTS,
    tool_frame="tool0",
    torque_limits=(150.0, 150.0, 150.0, 28.0, 28.0, 28.0),
    velocity_limits=(3.15, 3.15, 3.15, 3.2, 3.2, 3.2),
    position_limits=_UR_LIMITS,
    home=_UR_HOME,
    control_points=_ur_points(0.196, 0.2125, (0.05, 0.05, 0.06, 0.06)),
    tasks=TaskSpace().scaled(1.7),
)
"""The UR5 (URDF limits)."""

UR10: Final = RobotSpec(
    name="ur10",
    urdf="robots/ur_description/urdf/ur10_robot.urdf",
    joints=_UR_JOINTS,
    tool_frame="tool0",
    torque_limits=(330.0, 330.0, 150.0, 54.0, 54.0, 54.0),
    velocity_limits=(2.16, 2.16, 3.15, 3.2, 3.2, 3.2),
    position_limits=_UR_LIMITS,
    home=_UR_HOME,
    control_points=_ur_points(0.286, 0.306, (0.06, 0.06, 0.075, 0.075)),
    tasks=TaskSpace().scaled(2.45),
)
"""The UR10 (URDF limits)."""

PANDA: Final = RobotSpec(
    name="panda",
    urdf="robots/panda_description/urdf/panda.urdf",
    joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
    fixed_joints={"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04},
    tool_frame="panda_hand_tcp",
    torque_limits=(87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
    velocity_limits=(2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61),
    position_limits=(
        (-2.8973, 2.8973),
        (-1.7628, 1.7628),
        (-2.8973, 2.8973),
        (-3.0718, -0.0698),
        (-2.8973, 2.8973),
        (-0.0175, 3.7525),
        (-2.8973, 2.8973),
    ),
    home=(0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785),
    control_points=(
        ControlPoint("tool", "panda_hand_tcp"),
        ControlPoint("hand", "panda_hand", radius=0.06),
        ControlPoint("wrist", "panda_link6", radius=0.06),
        ControlPoint("elbow", "panda_link4", radius=0.07),
        ControlPoint("upper_arm", "panda_link3", radius=0.07),
    ),
    tasks=TaskSpace(reach_joint_spread=(0.5, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3)).scaled(1.3),
)
"""The Franka Emika Panda (7 joints: redundant; the fingers held open)."""

Z1: Final = RobotSpec(
    name="z1",
    urdf="robots/z1_description/urdf/z1.urdf",
    joints=tuple(f"joint{i}" for i in range(1, 7)),
    fixed_joints={"jointGripper": 0.0},
    tool_frame="gripperMover",
    torque_limits=(30.0, 60.0, 30.0, 30.0, 30.0, 30.0),
    velocity_limits=(3.1415,) * 6,
    position_limits=(
        (-2.6179938779914944, 2.6179938779914944),
        (0.0, 2.9670597283903604),
        (-2.8797932657906435, 0.0),
        (-1.5184364492350666, 1.5184364492350666),
        (-1.3439035240356338, 1.3439035240356338),
        (-2.792526803190927, 2.792526803190927),
    ),
    home=(0.0, 1.37, -0.74, -0.34, 0.0, 0.0),
    control_points=(
        ControlPoint("tool", "gripperMover"),
        ControlPoint("wrist", "link05", radius=0.04),
        ControlPoint("elbow", "link03", radius=0.045),
    ),
    tasks=TaskSpace(reach_joint_spread=(0.6, 0.3, 0.3, 0.3, 0.3, 0.3)).scaled(1.2),
)
"""The Unitree Z1 (6 joints; the gripper held closed)."""

SO101: Final = RobotSpec(
    name="so101",
    urdf="robots/so_arm_description/urdf/so101.urdf",
    joints=("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"),
    fixed_joints={"gripper": 0.0},
    tool_frame="gripper_frame_link",
    torque_limits=(10.0,) * 5,
    velocity_limits=(10.0,) * 5,
    position_limits=(
        (-1.91986, 1.91986),
        (-1.74533, 1.74533),
        (-1.69, 1.69),
        (-1.65806, 1.65806),
        (-2.74385, 2.84121),
    ),
    home=(0.0, -1.0, 0.5, 1.2, 0.0),
    control_points=(
        ControlPoint("tool", "gripper_frame_link"),
        ControlPoint("wrist", "wrist_link", radius=0.025),
        ControlPoint("elbow", "lower_arm_link", radius=0.025),
    ),
    tasks=TaskSpace(reach_joint_spread=(0.5, 0.3, 0.3, 0.3, 0.3)).scaled(0.58),
)
"""The SO-101 low-cost arm (5 arm joints; the gripper held closed)."""

ROBOTS: Final[dict[str, RobotSpec]] = {
    spec.name: spec for spec in (UR3, UR5, UR10, PANDA, Z1, SO101)
}
"""The shipped arms by name."""


def robot_spec(robot: RobotSpec | str) -> RobotSpec:
    """``robot`` itself, or the shipped arm of that name.

    Raises:
        ValueError: naming the shipped arms, for an unknown name or a value of another type.
    """
    if isinstance(robot, RobotSpec):
        return robot
    if isinstance(robot, str) and robot in ROBOTS:
        return ROBOTS[robot]
    raise ValueError(f"robot must be a RobotSpec or one of {sorted(ROBOTS)}, got {robot!r}")
