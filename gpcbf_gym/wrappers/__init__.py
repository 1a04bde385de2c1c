"""Gymnasium wrappers: the GP-HOCBF safety filter."""

from gpcbf_gym.wrappers.episode_stats import SAFETY_KEYWORDS, RecordSafetyStats
from gpcbf_gym.wrappers.safety_filter import MODES, SafetyFilter, make_gp_filter, uncertainty_for

__all__ = [
    "MODES",
    "SAFETY_KEYWORDS",
    "RecordSafetyStats",
    "SafetyFilter",
    "make_gp_filter",
    "uncertainty_for",
]
