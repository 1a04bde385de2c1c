"""Controllers: the CBF velocity planner, the PID tracker, the baseline policy and the
joint-velocity command interface for learned agents."""

from gpcbf_gym.agents.baseline import PlannerPIDPolicy
from gpcbf_gym.agents.pid import PIDGains, PIDTracker
from gpcbf_gym.agents.planner import CBFVelocityPlanner, Plan, PlannerConfig, Reference
from gpcbf_gym.agents.references import minimum_jerk
from gpcbf_gym.agents.resolved_rate import ResolvedRateCommander
from gpcbf_gym.agents.velocity_command import (
    VelocityCommandConfig,
    VelocityCommandPolicy,
    VelocityCommandTracker,
)

__all__ = [
    "CBFVelocityPlanner",
    "PIDGains",
    "PIDTracker",
    "Plan",
    "PlannerConfig",
    "PlannerPIDPolicy",
    "Reference",
    "ResolvedRateCommander",
    "VelocityCommandConfig",
    "VelocityCommandPolicy",
    "VelocityCommandTracker",
    "minimum_jerk",
]
