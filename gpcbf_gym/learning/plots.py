"""The paper's figures 6 and 7: GP estimates of ``Da`` and ``Delta`` along a trajectory.

Figures are built with the object-oriented API (no pyplot, no global backend). Each figure
has one panel per acceleration dimension with the GP mean, its 95 % band
(mean +- 1.96 std) and the true value computed from the true and nominal models.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from gpcbf_gym.learning.gp import IndependentGP
from gpcbf_gym.robot.limits import JOINT_NAMES

Z95 = 1.959963984540054


def plot_estimates(
    t: NDArray[np.float64],
    mean: NDArray[np.float64],
    std: NDArray[np.float64],
    truth: NDArray[np.float64],
    title: str,
    symbol: str,
) -> Figure:
    """Six panels (3 x 2) of an estimate with its 95 % band against the truth.

    Args:
        t: (n,) time, s. mean, std, truth: (n, 6) rad/s^2.
        title: figure title. symbol: the quantity's name for the axis labels, e.g. ``"D_a"``.
    """
    figure = Figure(figsize=(10, 8), layout="constrained")
    axes = figure.subplots(3, 2, sharex=True)
    for i, axis in enumerate(axes.flat):
        axis.fill_between(
            t,
            mean[:, i] - Z95 * std[:, i],
            mean[:, i] + Z95 * std[:, i],
            color="0.8",
            label="95 % interval",
        )
        axis.plot(t, mean[:, i], color="tab:blue", lw=1.2, label="GP mean")
        axis.plot(t, truth[:, i], color="tab:red", lw=1.0, ls="--", label="true")
        axis.set_ylabel(f"$[{symbol}]_{i + 1}$ [rad/s$^2$]")
        axis.set_title(JOINT_NAMES[i], fontsize=9)
        axis.grid(alpha=0.3)
    for axis in axes[-1]:
        axis.set_xlabel("time [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    figure.suptitle(title)
    return figure


def coverage(
    gp: IndependentGP, inputs: NDArray[np.float64], truth: NDArray[np.float64], k: float = 2.0
) -> float:
    """Fraction of the components of ``truth`` (n, 6) inside ``mean +- k std`` at ``inputs``."""
    mean, std = gp.predict(inputs)
    return float(np.mean(np.abs(truth - mean) <= k * std))
