"""The UR3's rigid-body model (Pinocchio), its limits and the controller's nominal model."""

from gpcbf_gym.robot.limits import (
    JOINT_NAMES,
    N_JOINTS,
    POSITION_LIMITS,
    TORQUE_LIMITS,
    VELOCITY_LIMITS,
)
from gpcbf_gym.robot.model import PointsKinematics, RobotModel, ToolKinematics
from gpcbf_gym.robot.nominal import (
    ModelScales,
    NominalModel,
    model_uncertainty,
    model_uncertainty_along,
    split_state,
)
from gpcbf_gym.robot.points import (
    TOOL_POINT,
    UR3_CONTROL_POINTS,
    ControlPoint,
    control_points_from,
)
from gpcbf_gym.robot.scaling import UR3_TORQUE_SCALING, TorqueScaling
from gpcbf_gym.robot.urdf import resolved_ur3_urdf, ur3_urdf_path

__all__ = [
    "JOINT_NAMES",
    "N_JOINTS",
    "POSITION_LIMITS",
    "TOOL_POINT",
    "TORQUE_LIMITS",
    "UR3_CONTROL_POINTS",
    "UR3_TORQUE_SCALING",
    "VELOCITY_LIMITS",
    "ControlPoint",
    "ModelScales",
    "NominalModel",
    "PointsKinematics",
    "RobotModel",
    "ToolKinematics",
    "TorqueScaling",
    "control_points_from",
    "model_uncertainty",
    "model_uncertainty_along",
    "resolved_ur3_urdf",
    "split_state",
    "ur3_urdf_path",
]
