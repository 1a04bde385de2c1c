"""Gymnasium wrappers: the GP-HOCBF safety filter, episode safety stats, velocity commands (joint,
tool or residual on a scripted commander), the cost penalty of the reward-shaping baseline."""

from gpcbf_gym.wrappers.cost_penalty import CostPenalty
from gpcbf_gym.wrappers.episode_stats import SAFETY_KEYWORDS, RecordSafetyStats
from gpcbf_gym.wrappers.infeasible_log import RecordInfeasible, summarise_infeasible
from gpcbf_gym.wrappers.joint_velocity import JointVelocityAction
from gpcbf_gym.wrappers.residual_action import ResidualAction
from gpcbf_gym.wrappers.safety_filter import (
    MODES,
    SafetyFilter,
    find_safety_filter,
    make_gp_filter,
    uncertainty_for,
)
from gpcbf_gym.wrappers.tool_velocity import ToolVelocityAction

__all__ = [
    "MODES",
    "SAFETY_KEYWORDS",
    "CostPenalty",
    "JointVelocityAction",
    "RecordInfeasible",
    "RecordSafetyStats",
    "ResidualAction",
    "SafetyFilter",
    "ToolVelocityAction",
    "find_safety_filter",
    "make_gp_filter",
    "summarise_infeasible",
    "uncertainty_for",
]
