"""Controllers: the CBF velocity planner, the PID tracker, the baseline policy and the
joint- and tool-velocity command interfaces for learned agents, their guided warm-up and the
residual interface on the scripted commander."""

from gpcbf_gym.agents.baseline import PlannerPIDPolicy
from gpcbf_gym.agents.guided_warmup import GuidedWarmup
from gpcbf_gym.agents.pid import PIDGains, PIDTracker
from gpcbf_gym.agents.planner import CBFVelocityPlanner, Plan, PlannerConfig, Reference
from gpcbf_gym.agents.references import minimum_jerk
from gpcbf_gym.agents.residual import ResidualCommander, ResidualConfig
from gpcbf_gym.agents.resolved_rate import ResolvedRateCommander
from gpcbf_gym.agents.tool_velocity import ToolVelocityCommander, ToolVelocityConfig
from gpcbf_gym.agents.velocity_command import (
    VelocityCommandConfig,
    VelocityCommandPolicy,
    VelocityCommandTracker,
)

__all__ = [
    "CBFVelocityPlanner",
    "GuidedWarmup",
    "PIDGains",
    "PIDTracker",
    "Plan",
    "PlannerConfig",
    "PlannerPIDPolicy",
    "Reference",
    "ResidualCommander",
    "ResidualConfig",
    "ResolvedRateCommander",
    "ToolVelocityCommander",
    "ToolVelocityConfig",
    "VelocityCommandConfig",
    "VelocityCommandPolicy",
    "VelocityCommandTracker",
    "minimum_jerk",
]
