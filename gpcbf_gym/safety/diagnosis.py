"""Why the rows are infeasible: which bound takes the margin that the torque box cannot give.

When the certificate proves the rows infeasible (``upper < 0``), its row weights ``w`` give one
weighted row (in box units, :mod:`~gpcbf_gym.safety.certificate`) whose best value over the box
is ``upper``: the **shortfall** ``-upper`` is what is missing. The uncertainty bounds cost that
row two amounts, each exact for the weighted row:

* ``drift_sigma``: ``w^T spread``, the drift bound's ``k_delta`` standard deviations
  (:attr:`~gpcbf_gym.learning.RowBounds.drift_spread`);
* ``input_gain``: the loss of the box maximum to the input-gain half-width ``rho``,
  ``sum_j |g_j| - max_{|v| <= 1} (g^T v - r^T |v - v_c|)``, ``g = w^T G``, ``r = w^T rho``
  (``sum_j (|g_j| - max(|g_j| - r_j, 0))`` for ``v_c = 0``).

The **cause** is the first that alone covers the shortfall (``drift_sigma`` or ``input_gain``,
the larger first), else ``uncertainty`` when both together do, else ``torque_box``: even the
bounds' centre (the mean model) could not be met within the box.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.safety.certificate import FeasibilityCertificate, dual_bound
from gpcbf_gym.safety.qp import ScaledQP

CAUSES = ("drift_sigma", "input_gain", "uncertainty", "torque_box")
"""The values of ``info["safety"]["infeasibility"]["cause"]``."""


def diagnose(
    problem: ScaledQP, certificate: FeasibilityCertificate, drift_spread: NDArray[np.float64]
) -> dict[str, float | str]:
    """The shortfall, the two bounds' costs (box units: fractions of the rows' size) and the
    cause, for a certificate that proves infeasibility; ``drift_spread`` (k,) in row units."""
    w = certificate.weights
    shortfall = max(-certificate.upper, 0.0)
    drift = float(w @ (drift_spread / problem.row_scales))
    robust_best = dual_bound(problem, w)[0] - float(w @ problem.c)
    gain = float(np.sum(np.abs(w @ problem.G))) - robust_best
    if max(drift, gain) >= shortfall:
        cause = "drift_sigma" if drift >= gain else "input_gain"
    elif drift + gain >= shortfall:
        cause = "uncertainty"
    else:
        cause = "torque_box"
    return {"shortfall": shortfall, "drift_sigma": drift, "input_gain": gain, "cause": cause}
