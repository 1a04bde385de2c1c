"""Constraints on the arm beyond obstacles: joint position limits, a workspace box, self-collision.

Each is a barrier of relative degree 2 in the same ``(a, b, bd, h)`` form as an obstacle's
(``gpcbf_gym.shapes``), so the filter's rows, their GP bounds and the sampled-data correction are
the obstacle rows' (NOTES section 12):

* joint limits ``q_lo + m <= q_j <= q_hi - m`` (margin ``m``): ``b = q_j - q_lo - m`` with
  ``a = e_j`` and ``b = q_hi - m - q_j`` with ``a = -e_j``; ``h = 0`` (units rad);
* workspace: the tool point's ball (radius ``rho``) inside the world box ``[lo, hi]``: six
  planes, ``b = p_x - lo_x - rho`` with ``a = J_x``, ``h = (Jdot qd)_x`` and the mirror rows
  (units m);
* self-collision of two control points ``i``, ``j`` on links that are not neighbours (both move):
  ``b = |p_i - p_j|^2 - (rho_i + rho_j)^2``, ``a = 2 (p_i - p_j)^T (J_i - J_j)``,
  ``h = 2 |v_i - v_j|^2 + 2 (p_i - p_j)^T (Jdot_i qd - Jdot_j qd)`` (units m^2).

The rows come after the obstacle rows: joint limits (lower then upper, per joint), the workspace
(``x``, ``y``, ``z`` lower then upper), the self-collision pairs. :meth:`ArmConstraints.of`
builds them for an arm: the limits from its :class:`~gpcbf_gym.robot.RobotSpec`, the pairs from
its control points (those whose frames hang on joints at least two apart in the chain and that
do not touch at the home pose), so they carry over to every arm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.robot._validate import nonnegative
from gpcbf_gym.robot.model import PointsKinematics
from gpcbf_gym.robot.points import ControlPoint

VIOLATION_KINDS = ("obstacle", "joint_limit", "workspace", "self_collision")
"""The kinds of ``info["violations"]``, in the order of a trajectory's ``violations`` columns."""

DEFAULT_JOINT_MARGIN = 0.05
"""rad: how far inside its position limits ``joint_limits=True`` keeps each joint."""

_AXES = "xyz"


@dataclass(frozen=True)
class ArmConstraints:
    """Joint limits, a workspace and self-collision pairs as barrier rows (module docstring).

    Attributes:
        joint_limits: (n, 2) lower and upper joint positions, rad, or None (no rows).
        joint_margin: how far inside them the rows hold, rad (>= 0).
        workspace: ``((x, y, z) low, (x, y, z) high)`` world box, m, the tool point stays
            inside, or None.
        tool_index: which of the control points (0 for the tool alone) the workspace is for.
        self_pairs: pairs ``(i, j)`` of control-point indices kept apart.
        point_names: the control points' names (for :meth:`names`).

    Raises:
        ValueError: limits not ordered or narrower than twice the margin, a workspace whose
            low corner is not below its high one, or a pair that repeats a point.
    """

    joint_limits: tuple[tuple[float, float], ...] | None = None
    joint_margin: float = DEFAULT_JOINT_MARGIN
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    tool_index: int = 0
    self_pairs: tuple[tuple[int, int], ...] = ()
    point_names: tuple[str, ...] = ("tool",)

    def __post_init__(self) -> None:
        margin = nonnegative("joint_margin", self.joint_margin)
        object.__setattr__(self, "joint_margin", margin)
        if self.joint_limits is not None:
            limits = np.asarray(self.joint_limits, dtype=np.float64)
            if limits.ndim != 2 or limits.shape[1] != 2 or not np.all(np.isfinite(limits)):
                raise ValueError(
                    f"joint_limits must be finite (low, high) pairs, got {self.joint_limits}"
                )
            if np.any(limits[:, 1] - limits[:, 0] <= 2.0 * margin):
                raise ValueError(
                    f"each joint limit must be wider than twice the margin {margin} rad, got "
                    f"{self.joint_limits}"
                )
            object.__setattr__(
                self, "joint_limits", tuple((float(lo), float(hi)) for lo, hi in limits)
            )
        if self.workspace is not None:
            box = np.asarray(self.workspace, dtype=np.float64)
            if box.shape != (2, 3) or not np.all(np.isfinite(box)) or np.any(box[0] >= box[1]):
                raise ValueError(
                    f"workspace must be ((x, y, z) low, (x, y, z) high) with low < high, got "
                    f"{self.workspace}"
                )
            low, high = (tuple(float(v) for v in corner) for corner in box)
            object.__setattr__(self, "workspace", (low, high))
        for i, j in self.self_pairs:
            if i == j or min(i, j) < 0:
                raise ValueError(f"self_pairs must join two different points, got {(i, j)}")

    @classmethod
    def of(
        cls,
        robot: Any,
        points: Sequence[ControlPoint] | None = None,
        joint_limits: bool | Sequence[Sequence[float]] = False,
        joint_margin: float = DEFAULT_JOINT_MARGIN,
        workspace: Any = None,
        self_collision: bool = False,
    ) -> ArmConstraints | None:
        """The constraints an environment or a filter asks for on ``robot`` (a
        :class:`~gpcbf_gym.robot.RobotModel`), or None if none is on.

        Args:
            robot: the arm's model (its spec gives the limits; its kinematics the pairs).
            points: the control points (None: the tool alone).
            joint_limits: True: the spec's position limits; a (n, 2) list: these; False: none.
            joint_margin: rad.
            workspace: ``{"low": [x, y, z], "high": [x, y, z]}`` or ``(low, high)``, m.
            self_collision: keep apart the points on links that are not neighbours.

        Raises:
            ValueError: bad limits or workspace, or self-collision without two such points.
        """
        spec = robot.spec
        points = (spec.tool_point,) if points is None else tuple(points)
        limits: Any = None
        if joint_limits is True:
            limits = spec.position_limits
        elif joint_limits is not False and joint_limits is not None:
            limits = joint_limits
            if len(limits) != spec.n_joints:
                raise ValueError(
                    f"joint_limits has {len(limits)} pairs for the {spec.n_joints} joints of "
                    f"{spec.name}"
                )
        box = None
        if workspace is not None:
            if isinstance(workspace, dict):
                if set(workspace) != {"low", "high"}:
                    raise ValueError(f"workspace needs the keys low and high, got {workspace}")
                box = (workspace["low"], workspace["high"])
            else:
                box = tuple(workspace)
        pairs: tuple[tuple[int, int], ...] = ()
        if self_collision:
            pairs = self_collision_pairs(robot, points)
            if not pairs:
                raise ValueError(
                    "self_collision needs control points on links at least two joints apart; "
                    f"got {[p.name for p in points]}"
                )
        if limits is None and box is None and not pairs:
            return None
        tool = next((i for i, p in enumerate(points) if p == spec.tool_point), None)
        if box is not None and tool is None:
            raise ValueError(f"a workspace needs the tool point {spec.tool_point} among the points")
        return cls(
            joint_limits=limits,
            joint_margin=joint_margin,
            workspace=box,
            tool_index=0 if tool is None else tool,
            self_pairs=pairs,
            point_names=tuple(p.name for p in points),
        )

    @property
    def n_rows(self) -> int:
        """How many rows: 2 per limited joint, 6 for a workspace, 1 per pair."""
        joints = 0 if self.joint_limits is None else 2 * len(self.joint_limits)
        return joints + (6 if self.workspace is not None else 0) + len(self.self_pairs)

    def names(self) -> tuple[str, ...]:
        """Each row's name, in row order: ``joint_limit:q3:lower``, ``workspace:z:upper``,
        ``self:elbow-tool``."""
        out: list[str] = []
        if self.joint_limits is not None:
            for j in range(len(self.joint_limits)):
                out += [f"joint_limit:q{j}:lower", f"joint_limit:q{j}:upper"]
        if self.workspace is not None:
            out += [f"workspace:{axis}:{side}" for side in ("lower", "upper") for axis in _AXES]
        names = self.point_names
        out += [f"self:{names[i]}-{names[j]}" for i, j in self.self_pairs]
        return tuple(out)

    def kinds(self) -> tuple[str, ...]:
        """Each row's kind (``joint_limit``, ``workspace``, ``self_collision``)."""
        return tuple(
            "self_collision" if name.startswith("self:") else name.split(":")[0]
            for name in self.names()
        )

    def arrays(
        self,
        q: NDArray[np.float64],
        qd: NDArray[np.float64],
        kinematics: PointsKinematics,
        ball_radii: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(a (r, n), b, bd, h (r,))`` of every row at ``(q, qd)`` (n,) rad, rad/s, with the
        control points' stacked kinematics and radii (n_points,) m."""
        n = len(q)
        a_rows: list[NDArray[np.float64]] = []
        b_rows: list[NDArray[np.float64]] = []
        h_rows: list[NDArray[np.float64]] = []
        if self.joint_limits is not None:
            directions, offsets = self._limit_rows  # b = directions q + offsets
            a_rows.append(directions)
            b_rows.append(directions @ q + offsets)
            h_rows.append(np.zeros(len(offsets)))
        if self.workspace is not None:
            t = self.tool_index
            low, high = np.asarray(self.workspace[0]), np.asarray(self.workspace[1])
            p, J, jdot, rho = kinematics.p[t], kinematics.J[t], kinematics.jdot_qd[t], ball_radii[t]
            a_rows.append(np.vstack([J, -J]))
            b_rows.append(np.concatenate([p - low - rho, high - rho - p]))
            h_rows.append(np.concatenate([jdot, -jdot]))
        if self.self_pairs:
            i, j = (np.array(side) for side in zip(*self.self_pairs, strict=True))
            w = kinematics.p[i] - kinematics.p[j]  # (r, 3)
            dJ = kinematics.J[i] - kinematics.J[j]  # (r, 3, n)
            dv = dJ @ qd
            reach = ball_radii[i] + ball_radii[j]
            a_rows.append(2.0 * np.einsum("rk,rkn->rn", w, dJ))
            b_rows.append(np.add.reduce(w * w, axis=1) - reach * reach)
            jerk = kinematics.jdot_qd[i] - kinematics.jdot_qd[j]
            h_rows.append(2.0 * np.add.reduce(dv * dv + w * jerk, axis=1))
        if not a_rows:
            return np.zeros((0, n)), np.zeros(0), np.zeros(0), np.zeros(0)
        a = np.vstack(a_rows)
        return a, np.concatenate(b_rows), a @ qd, np.concatenate(h_rows)

    @cached_property
    def _limit_rows(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The joint-limit rows' directions (2n, n), ``+e_j`` then ``-e_j`` per joint, and
        offsets (2n,): ``b = directions q + offsets`` (made once: the filter asks every step)."""
        limits = np.asarray(self.joint_limits)
        eye = np.eye(len(limits))
        directions = np.stack([eye, -eye], axis=1).reshape(2 * len(limits), len(limits))
        low = -limits[:, 0] - self.joint_margin
        high = limits[:, 1] - self.joint_margin
        offsets = np.stack([low, high], axis=1).reshape(-1)
        for array in (directions, offsets):
            array.flags.writeable = False
        return directions, offsets

    def violations(
        self, q: ArrayLike, positions: ArrayLike, ball_radii: ArrayLike
    ) -> dict[str, float]:
        """The worst violation of each kind at ``q`` (n,) rad with point positions (n_points, 3)
        m: ``joint_limit`` (rad past the true limit, not the margin), ``workspace`` (m the tool's
        ball sticks out), ``self_collision`` (m of overlap), each 0 when satisfied; only the
        kinds that are on."""
        q = np.asarray(q, dtype=np.float64)
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        rho = np.asarray(ball_radii, dtype=np.float64)
        out: dict[str, float] = {}
        if self.joint_limits is not None:
            limits = np.asarray(self.joint_limits)
            past = np.maximum(limits[:, 0] - q, q - limits[:, 1])
            out["joint_limit"] = max(0.0, float(past.max()))
        if self.workspace is not None:
            t = self.tool_index
            low, high = np.asarray(self.workspace[0]), np.asarray(self.workspace[1])
            outside = np.concatenate([low + rho[t] - p[t], p[t] + rho[t] - high])
            out["workspace"] = max(0.0, float(outside.max()))
        if self.self_pairs:
            i, j = (np.array(side) for side in zip(*self.self_pairs, strict=True))
            gap = np.linalg.norm(p[i] - p[j], axis=1) - rho[i] - rho[j]
            out["self_collision"] = max(0.0, float(-gap.min()))
        return out


def self_collision_pairs(robot: Any, points: Sequence[ControlPoint]) -> tuple[tuple[int, int], ...]:
    """The pairs ``(i, j)``, ``i < j``, of ``points`` on frames whose parent joints are at least
    two apart in ``robot``'s chain (a :class:`~gpcbf_gym.robot.RobotModel`) and whose balls do not
    touch at the home pose (touching there means the link geometry, not a collision)."""
    model = robot.model
    joints = [model.frames[robot.point_frame_id(point)].parentJoint for point in points]
    home = robot.point_positions(robot.spec.home_array, points)
    pairs = []
    for i in range(len(points)):
        for j in range(i + 1, len(points)):
            if abs(joints[i] - joints[j]) < 2:
                continue
            gap = np.linalg.norm(home[i] - home[j]) - points[i].radius - points[j].radius
            if gap > 0.0:
                pairs.append((i, j))
    return tuple(pairs)
