"""Control points: points on the arm, each a ball the safety filter keeps out of every obstacle.

A :class:`ControlPoint` is rigidly attached to a frame of the Pinocchio model (``offset`` in that
frame's coordinates) and carries a radius ``rho``: the pair barrier with a sphere ``(p_o, r)`` is

    b(q) = ||p(q) - p_o||^2 - (r + rho)^2,

the tool's barrier with the obstacle inflated by ``rho`` (``gpcbf_gym.barrier``), so each (point,
obstacle) pair is one row in the filter and in the planner. ``rho = 0`` at the tool frame's
origin is the tool point of the paper. Each arm names its points in its
:class:`~gpcbf_gym.robot.RobotSpec` (``control_points``); the UR3's points
(:data:`UR3_CONTROL_POINTS`) are placed on the links of the example-robot-data URDF; their radii
cover the link's tube (UR3 datasheet: 64 mm wrists, 90 mm elbow housing). Several points on one link
sample it: between two points a link can come closer than ``rho`` to an obstacle, by at most the
sagitta of the gap.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gpcbf_gym.robot._validate import nonnegative


@dataclass(frozen=True)
class ControlPoint:
    """A ball on the arm that must stay out of every obstacle.

    Attributes:
        name: how reports and figures call it.
        frame: the Pinocchio frame it is fixed to.
        offset: (3,) its position in that frame, m.
        radius: its radius, m (>= 0; 0 is a point).

    Raises:
        ValueError: an empty name or frame, a non-finite offset or a negative radius.
    """

    name: str
    frame: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name and isinstance(self.frame, str)):
            raise ValueError(f"ControlPoint needs a name and a frame, got {self.name!r}")
        offset = np.asarray(self.offset, dtype=np.float64)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(f"ControlPoint.offset must be 3 finite numbers, got {self.offset}")
        radius = nonnegative("ControlPoint.radius", self.radius)
        object.__setattr__(self, "offset", tuple(float(v) for v in offset))
        object.__setattr__(self, "radius", radius)

    @property
    def at_frame_origin(self) -> bool:
        """Whether the point is its frame's origin (no extra frame is needed)."""
        return self.offset == (0.0, 0.0, 0.0)


TOOL_POINT = ControlPoint("tool", "tool0")
"""The tool point of the paper: the flange's origin, radius 0."""

UR3_CONTROL_POINTS: dict[str, ControlPoint] = {
    "tool": TOOL_POINT,
    "wrist": ControlPoint("wrist", "wrist_2_link", radius=0.04),
    "forearm": ControlPoint("forearm", "forearm_link", (0.0, 0.0, 0.1066), 0.035),
    "elbow": ControlPoint("elbow", "forearm_link", radius=0.045),
    "upper_arm": ControlPoint("upper_arm", "upper_arm_link", (0.0, 0.0, 0.12), 0.045),
}
"""The UR3's named points: the tool flange, the wrist (wrist 2's origin), the forearm's middle,
the elbow housing and the upper arm's middle."""


def control_points_from(spec: Any, robot: Any = None) -> tuple[ControlPoint, ...]:
    """Control points from names of ``robot``'s points (a :class:`~gpcbf_gym.robot.RobotSpec`;
    default the UR3's, :data:`UR3_CONTROL_POINTS`), ``ControlPoint`` objects or mappings of its
    fields (``{"name": ..., "frame": ..., "offset": [...], "radius": ...}``); ``None`` is the
    tool alone.

    Raises:
        ValueError: naming the item, for an unknown name, a bad mapping, a repeated name or an
            empty list.
    """
    if robot is None:
        named, tool = UR3_CONTROL_POINTS, TOOL_POINT
    else:
        named = {point.name: point for point in robot.control_points}
        tool = robot.tool_point
    if spec is None:
        return (tool,)
    if isinstance(spec, str | ControlPoint | Mapping) or not isinstance(spec, Sequence):
        raise ValueError(f"control_points must be a list, got {spec!r}")
    points = []
    for i, item in enumerate(spec):
        if isinstance(item, ControlPoint):
            points.append(item)
        elif isinstance(item, str):
            if item not in named:
                raise ValueError(
                    f"control_points[{i}]: unknown point {item!r}; named points: {sorted(named)}"
                )
            points.append(named[item])
        elif isinstance(item, Mapping):
            try:
                points.append(ControlPoint(**dict(item)))
            except TypeError as error:
                raise ValueError(f"control_points[{i}]: {error}") from error
        else:
            raise ValueError(f"control_points[{i}] must be a name or a point, got {item!r}")
    names = [p.name for p in points]
    if not points or len(set(names)) != len(names):
        raise ValueError(f"control_points must be non-empty with distinct names, got {names}")
    return tuple(points)


def beyond_tool(
    points: Sequence[ControlPoint] | None, robot: Any = None
) -> tuple[ControlPoint, ...] | None:
    """``points`` as a tuple, or None when they are ``robot``'s tool point alone (default the
    UR3's; or None): the form the filter, the planner and the tasks take, None meaning the
    model's own ``tool_kinematics``."""
    tool = TOOL_POINT if robot is None else robot.tool_point
    if points is None or tuple(points) == (tool,):
        return None
    return tuple(points)
