"""The GP-HOCBF safety filter core: constraint rows, QP, feasibility certificate, fallback (no
Gymnasium, no simulator)."""

from gpcbf_gym.safety.cone import solve_cone_qp
from gpcbf_gym.safety.config import BOUND_CENTRES, COST_METRICS, FilterConfig
from gpcbf_gym.safety.filter import GPHOCBFFilter, SafetyReport
from gpcbf_gym.safety.hocbf import HOCBFRows, hocbf_rows

__all__ = [
    "BOUND_CENTRES",
    "COST_METRICS",
    "FilterConfig",
    "GPHOCBFFilter",
    "HOCBFRows",
    "SafetyReport",
    "hocbf_rows",
    "solve_cone_qp",
]
