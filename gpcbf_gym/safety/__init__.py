"""The GP-HOCBF safety filter core: constraint rows, QP, feasibility certificate, fallback (no
Gymnasium, no simulator)."""

from gpcbf_gym.safety.config import COST_METRICS, FilterConfig
from gpcbf_gym.safety.filter import GPHOCBFFilter, SafetyReport
from gpcbf_gym.safety.hocbf import HOCBFRows, hocbf_rows

__all__ = [
    "COST_METRICS",
    "FilterConfig",
    "GPHOCBFFilter",
    "HOCBFRows",
    "SafetyReport",
    "hocbf_rows",
]
