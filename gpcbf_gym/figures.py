"""Figures of the evaluation (paper figs. 4 and 5); figs. 6 and 7 are in ``learning.plots``.

Built with Matplotlib's object-oriented API (no pyplot state, no global backend).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from gpcbf_gym.barrier import BarrierTerms, Sphere, barrier_terms, pair_terms
from gpcbf_gym.robot.points import ControlPoint
from gpcbf_gym.rollout import Trajectory
from gpcbf_gym.types import ControlModel

COLORS = {"pid": "tab:orange", "nominal": "tab:purple", "gp": "tab:blue", "oracle": "tab:green"}


def _color(name: str, index: int) -> str:
    return COLORS.get(name, f"C{(index + 4) % 10}")


def _spheres(obstacles: Sphere | Sequence[Sphere]) -> list[Sphere]:
    return [obstacles] if isinstance(obstacles, Sphere) else list(obstacles)


def plot_trajectories(
    runs: Mapping[str, Trajectory],
    obstacles: Sphere | Sequence[Sphere],
    planned: NDArray[np.float64] | None = None,
    reference: NDArray[np.float64] | None = None,
) -> Figure:
    """Tool paths of every controller with the obstacles drawn to scale (paper fig. 4).

    Left: 3D view. Right: the x-z plane (each sphere's section through its centre), zoomed on
    the obstacles.

    Args:
        runs: controller name -> trajectory.
        obstacles: the sphere, or the spheres.
        planned: (n, 3) planned tool path (high level), m. reference: (n, 3) ``P(t)``, m.
    """
    spheres = _spheres(obstacles)
    figure = Figure(figsize=(13, 6), layout="constrained")
    ax3d = figure.add_subplot(1, 2, 1, projection="3d")
    ax2d = figure.add_subplot(1, 2, 2)
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 30), np.linspace(0, np.pi, 15))
    angle = np.linspace(0, 2 * np.pi, 200)
    for k, sphere in enumerate(spheres):
        c, r = sphere.center_array, sphere.radius
        ax3d.plot_surface(
            c[0] + r * np.cos(u) * np.sin(v),
            c[1] + r * np.sin(u) * np.sin(v),
            c[2] + r * np.cos(v),
            color="tab:red",
            alpha=0.25,
            linewidth=0,
        )
        name = "obstacle" if len(spheres) == 1 else f"obstacle {k}"
        ax2d.fill(
            c[0] + r * np.cos(angle),
            c[2] + r * np.sin(angle),
            color="tab:red",
            alpha=0.2,
            label=f"{name} (r = {r * 100:.1f} cm)",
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
    centres = np.array([s.center_array for s in spheres])
    _equal_3d(ax3d, np.vstack([tr.tool for tr in runs.values()] + [centres]))
    ax3d.set_title("tool trajectories (3D)")
    radii = np.array([s.radius for s in spheres])
    ax2d.set_xlim((centres[:, 0] - 2.5 * radii).min(), (centres[:, 0] + 2.5 * radii).max())
    ax2d.set_ylim((centres[:, 2] - 1.5 * radii).min(), (centres[:, 2] + 3.5 * radii).max())
    ax2d.set_aspect("equal")
    ax2d.set_xlabel("x [m]")
    ax2d.set_ylabel("z [m]")
    ax2d.set_title(
        "x-z plane through the obstacle centre"
        if len(spheres) == 1
        else "x-z plane (sections through each centre)"
    )
    ax2d.grid(alpha=0.3)
    ax2d.legend(loc="upper right", fontsize=8)
    return figure


def _equal_3d(axis: object, points: NDArray[np.float64]) -> None:
    centre = (points.max(axis=0) + points.min(axis=0)) / 2
    half = max(float((points.max(axis=0) - points.min(axis=0)).max()) / 2, 0.05)
    for name, value in zip("xyz", centre, strict=True):
        getattr(axis, f"set_{name}lim")(value - half, value + half)


def barrier_history(
    tr: Trajectory,
    model: ControlModel,
    obstacles: Sphere | Sequence[Sphere],
    k1: float,
    points: Sequence[ControlPoint] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``b`` (m^2) and ``psi1 = bd + k1 b`` (m^2/s) along a trajectory, from its states: of the
    closest (point, obstacle) pair at each state (the one with the smallest ``b``)."""
    spheres = _spheres(obstacles)
    b, psi1 = [], []
    n = tr.x.shape[1] // 2
    for x in tr.x:
        pairs: tuple[BarrierTerms, ...]
        q, qd = x[:n], x[n:]
        if points is None:
            kinematics = model.tool_kinematics(q, qd)
            pairs = tuple(barrier_terms(s, kinematics, qd) for s in spheres)
        else:
            many = model.points_kinematics(q, qd, points)  # type: ignore[attr-defined]
            pairs = pair_terms(spheres, points, many, qd)
        closest = min(pairs, key=lambda terms: terms.b)
        b.append(closest.b)
        psi1.append(closest.psi1(k1))
    return np.array(b), np.array(psi1)


def plot_barriers(
    runs: Mapping[str, Trajectory],
    model: ControlModel,
    obstacles: Sphere | Sequence[Sphere],
    k1: float,
    points: Sequence[ControlPoint] | None = None,
) -> Figure:
    """``b(q)`` and ``psi1(q, qd)`` of the closest (point, obstacle) pair over time for every
    controller (paper fig. 5)."""
    figure = Figure(figsize=(10, 6), layout="constrained")
    ax_b, ax_psi = figure.subplots(2, 1, sharex=True)
    for i, (name, tr) in enumerate(runs.items()):
        b, psi1 = barrier_history(tr, model, obstacles, k1, points)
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


def plot_closest_distance(runs: Mapping[str, Trajectory], pairs: int) -> Figure:
    """The closest (control point, obstacle) distance over time for every controller (m; the
    ball's surface to the sphere's, negative inside), from the env's ``distance_m``."""
    figure = Figure(figsize=(10, 4), layout="constrained")
    axis = figure.subplots()
    for i, (name, tr) in enumerate(runs.items()):
        width = max(3.5 - 0.6 * i, 1.2)
        axis.plot(tr.t, 1000.0 * tr.distance, color=_color(name, i), lw=width, label=name)
    axis.axhline(0.0, color="k", lw=0.8)
    axis.set_xlabel("time [s]")
    axis.set_ylabel("closest distance [mm]")
    axis.set_title(f"closest of {pairs} (point, obstacle) pairs (inside below 0)")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    return figure
