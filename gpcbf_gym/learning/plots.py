"""The paper's figures 6 and 7: GP estimates of ``Da`` and ``Delta`` along a trajectory.

Figures are built with the object-oriented API (no pyplot, no global backend). Each figure
has one panel per acceleration dimension with the GP mean, its 95 % band
(mean +- 1.96 std) and the true value computed from the true and nominal models.
"""

from __future__ import annotations

from collections.abc import Sequence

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
    joint_names: Sequence[str] = JOINT_NAMES,
) -> Figure:
    """One panel per joint (two columns) of an estimate with its 95 % band against the truth.

    Args:
        t: (m,) time, s. mean, std, truth: (m, n) rad/s^2.
        title: figure title. symbol: the quantity's name for the axis labels, e.g. ``"D_a"``.
        joint_names: (n,) the panels' titles (default the UR3's joints).
    """
    n = mean.shape[1]
    rows = (n + 1) // 2
    figure = Figure(figsize=(10, 8 * rows / 3), layout="constrained")
    axes = figure.subplots(rows, 2, sharex=True, squeeze=False)
    for axis in axes.flat[n:]:
        axis.set_visible(False)
    for i, axis in enumerate(axes.flat[:n]):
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
        axis.set_title(joint_names[i] if i < len(joint_names) else f"joint {i + 1}", fontsize=9)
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
