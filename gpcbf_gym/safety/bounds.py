"""What the filter needs from an uncertainty source: bounds on a HOCBF row's error terms.

For a barrier gradient row ``a = grad_b`` (1x6) the second-order condition contains ``a Da(x)`` and
``a Dm(x) u``. Every uncertainty source (nominal, oracle, the GP models in
:mod:`gpcbf_gym.learning`) returns, per row, bounds of the form

    a Da  >=  drift_lower                  a Dm u  >=  m^T u - rho^T |u|      (rho >= 0)

These types live in the filter core so that ``gpcbf_gym.safety`` needs no learning code, no
environment and no simulator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class RowBounds:
    """Bounds on the error terms of ``k`` HOCBF rows (see the module docstring).

    Attributes:
        drift_lower: (k,) lower bound on ``a Da``, m^2/s^2.
        m: (k, 6) centre of the ``a Dm`` interval, m^2/s^2 per Nm.
        rho: (k, 6) half-width of the ``a Dm`` interval (>= 0).
        sig_a: (6,) drift GP standard deviations at ``x`` (GP mode only), rad/s^2.
        sig_d: (6, 6) total GP standard deviations, row ``j`` at ``z_j`` (interval GP only).
        sig_dm: (6, 6) posterior std of ``Dm`` (output ``i``, torque ``j``), rad/s^2 per Nm
            (affine GP only).
        drift_spread: (k,) how far ``drift_lower`` lies below the drift's estimate (the
            ``k_delta`` standard deviations), m^2/s^2; None: 0 (no uncertainty in the drift).
    """

    drift_lower: NDArray[np.float64]
    m: NDArray[np.float64]
    rho: NDArray[np.float64]
    sig_a: NDArray[np.float64] | None = None
    sig_d: NDArray[np.float64] | None = None
    sig_dm: NDArray[np.float64] | None = None
    drift_spread: NDArray[np.float64] | None = None


class UncertaintySource(Protocol):
    """Anything that bounds the error terms of HOCBF rows ``A`` (k, 6) at a state ``x`` (12,)."""

    mode: str

    def row_bounds(
        self, x: NDArray[np.float64], A: NDArray[np.float64], k_delta: float | None = None
    ) -> RowBounds: ...
