"""Figures of the evaluation (paper figs. 4 and 5); figs. 6 and 7 are in ``learning.plots``.

Built with Matplotlib's object-oriented API (no pyplot state, no global backend).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from gpcbf_gym.barrier import Sphere, barrier_terms
from gpcbf_gym.rollout import Trajectory
from gpcbf_gym.types import ControlModel

COLORS = {"pid": "tab:orange", "nominal": "tab:purple", "gp": "tab:blue", "oracle": "tab:green"}


def _color(name: str, index: int) -> str:
    return COLORS.get(name, f"C{(index + 4) % 10}")


def plot_trajectories(
    runs: Mapping[str, Trajectory],
    obstacle: Sphere,
    planned: NDArray[np.float64] | None = None,
    reference: NDArray[np.float64] | None = None,
) -> Figure:
    """Tool paths of every controller with the obstacle drawn to scale (paper fig. 4).

    Left: 3D view. Right: the x-z plane through the obstacle centre, zoomed on the obstacle.

    Args:
        runs: controller name -> trajectory.
        obstacle: the sphere.
        planned: (n, 3) planned tool path (high level), m. reference: (n, 3) ``P(t)``, m.
    """
    figure = Figure(figsize=(13, 6), layout="constrained")
    ax3d = figure.add_subplot(1, 2, 1, projection="3d")
    ax2d = figure.add_subplot(1, 2, 2)
    c, r = obstacle.center_array, obstacle.radius
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 30), np.linspace(0, np.pi, 15))
    ax3d.plot_surface(
        c[0] + r * np.cos(u) * np.sin(v),
        c[1] + r * np.sin(u) * np.sin(v),
        c[2] + r * np.cos(v),
        color="tab:red",
        alpha=0.25,
        linewidth=0,
    )
    angle = np.linspace(0, 2 * np.pi, 200)
    ax2d.fill(
        c[0] + r * np.cos(angle),
        c[2] + r * np.sin(angle),
        color="tab:red",
        alpha=0.2,
        label=f"obstacle (r = {r * 100:.1f} cm)",
    )
    extras = [
        (reference, "reference P(t)", ":", "0.5"),
        (planned, "planned (CBF planner)", "--", "k"),
    ]
    for path, label, style, color in extras:
        if path is not None:
            ax3d.plot(*path.T, ls=style, color=color, lw=1.2, label=label)
            ax2d.plot(path[:, 0], path[:, 2], ls=style, color=color, lw=1.2, label=label)
    for i, (name, tr) in enumerate(runs.items()):  # earlier runs wider, so overlaps stay visible
        width = max(3.5 - 0.6 * i, 1.2)
        ax3d.plot(*tr.tool.T, color=_color(name, i), lw=width, label=name)
        ax2d.plot(tr.tool[:, 0], tr.tool[:, 2], color=_color(name, i), lw=width, label=name)
    ax3d.set_xlabel("x [m]")
    ax3d.set_ylabel("y [m]")
    ax3d.set_zlabel("z [m]")
    ax3d.set_box_aspect((1, 1, 1))
    _equal_3d(ax3d, np.vstack([tr.tool for tr in runs.values()] + [c[None]]))
    ax3d.set_title("tool trajectories (3D)")
    ax2d.set_xlim(c[0] - 2.5 * r, c[0] + 2.5 * r)
    ax2d.set_ylim(c[2] - 1.5 * r, c[2] + 3.5 * r)
    ax2d.set_aspect("equal")
    ax2d.set_xlabel("x [m]")
    ax2d.set_ylabel("z [m]")
    ax2d.set_title("x-z plane through the obstacle centre")
    ax2d.grid(alpha=0.3)
    ax2d.legend(loc="upper right", fontsize=8)
    return figure


def _equal_3d(axis: object, points: NDArray[np.float64]) -> None:
    centre = (points.max(axis=0) + points.min(axis=0)) / 2
    half = max(float((points.max(axis=0) - points.min(axis=0)).max()) / 2, 0.05)
    for name, value in zip("xyz", centre, strict=True):
        getattr(axis, f"set_{name}lim")(value - half, value + half)


def barrier_history(
    tr: Trajectory, model: ControlModel, obstacle: Sphere, k1: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``b`` (m^2) and ``psi1 = bd + k1 b`` (m^2/s) along a trajectory, from its states."""
    b, psi1 = [], []
    for x in tr.x:
        terms = barrier_terms(obstacle, model.tool_kinematics(x[:6], x[6:]), x[6:])
        b.append(terms.b)
        psi1.append(terms.psi1(k1))
    return np.array(b), np.array(psi1)


def plot_barriers(
    runs: Mapping[str, Trajectory], model: ControlModel, obstacle: Sphere, k1: float
) -> Figure:
    """``b(q)`` and ``psi1(q, qd)`` over time for every controller (paper fig. 5)."""
    figure = Figure(figsize=(10, 6), layout="constrained")
    ax_b, ax_psi = figure.subplots(2, 1, sharex=True)
    for i, (name, tr) in enumerate(runs.items()):
        b, psi1 = barrier_history(tr, model, obstacle, k1)
        width = max(3.5 - 0.6 * i, 1.2)
        ax_b.plot(tr.t, b, color=_color(name, i), lw=width, label=name)
        ax_psi.plot(tr.t, psi1, color=_color(name, i), lw=width, label=name)
    for axis, label in ((ax_b, "b(q) [m$^2$]"), (ax_psi, r"$\psi_1 = \dot b + k_1 b$ [m$^2$/s]")):
        axis.axhline(0.0, color="k", lw=0.8)
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    ax_b.set_title("barrier b(q) (unsafe below 0)")
    ax_psi.set_title(r"first HOCBF function $\psi_1$")
    ax_psi.set_xlabel("time [s]")
    ax_b.legend(fontsize=8)
    return figure
