"""Controllers: the CBF velocity planner, the PID tracker and the baseline policy."""

from gpcbf_gym.agents.baseline import PlannerPIDPolicy
from gpcbf_gym.agents.pid import PIDGains, PIDTracker
from gpcbf_gym.agents.planner import CBFVelocityPlanner, Plan, PlannerConfig, Reference
from gpcbf_gym.agents.references import minimum_jerk

__all__ = [
    "CBFVelocityPlanner",
    "PIDGains",
    "PIDTracker",
    "Plan",
    "PlannerConfig",
    "PlannerPIDPolicy",
    "Reference",
    "minimum_jerk",
]
