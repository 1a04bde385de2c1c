"""The arm as a value (:class:`RobotSpec`), its rigid-body model (Pinocchio) and the
controller's nominal model."""

from gpcbf_gym.robot.arms import ROBOTS, robot_spec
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
from gpcbf_gym.robot.spec import RobotSpec, TaskSpace
from gpcbf_gym.robot.urdf import resolved_urdf, robot_data_dir, urdf_xml

__all__ = [
    "JOINT_NAMES",
    "N_JOINTS",
    "POSITION_LIMITS",
    "ROBOTS",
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
    "RobotSpec",
    "TaskSpace",
    "ToolKinematics",
    "TorqueScaling",
    "control_points_from",
    "model_uncertainty",
    "model_uncertainty_along",
    "resolved_urdf",
    "robot_data_dir",
    "robot_spec",
    "split_state",
    "urdf_xml",
]
