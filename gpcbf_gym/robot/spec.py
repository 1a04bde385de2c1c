"""The robot as a value: which URDF, which joints move, where the tool is, its limits and tasks.

A :class:`RobotSpec` is everything the library needs to know about an arm, so that the model,
the plant, the observation, the tasks, the controllers and the safety filter all read one value
instead of UR3 constants. ``robot_spec("ur3")`` is the default and behaves as the first release;
``"ur5"``, ``"ur10"``, ``"panda"``, ``"z1"`` and ``"so101"`` are example-robot-data's other arms
(:data:`ROBOTS`), and :meth:`RobotSpec.from_urdf` makes a spec for a user's own URDF.

Joints: ``joints`` are the actuated arm joints, in the order of every ``q``, ``qd`` and ``u``
(the action space). Every other movable joint of the URDF (fingers, a gripper) must be named in
``fixed_joints`` with the position it is held at: the URDF is rewritten with those joints made
``fixed`` at that position (:mod:`gpcbf_gym.robot.urdf`), so Pinocchio and the simulator read the
very same rigid chain. Revolute, continuous and prismatic joints are supported; a floating or
planar base is not (the base is fixed to the world).

Limits: torque and velocity limits default to the URDF's ``effort`` and ``velocity``; position
limits to its ``lower`` / ``upper`` (a continuous joint: +-2 pi).

Tasks (:class:`TaskSpace`): the Track path's depth and its obstacle, the Reach task's sampling
spread around the home pose and its obstacle sizes, in metres and radians sized to the arm.

A URDF link without ``<inertial>`` is massless in both the model and the plant
(:mod:`gpcbf_gym.robot.urdf`; PyBullet alone would give it 1 kg): that is what made xArm7's
mass matrices differ, and xArm7 now goes through :meth:`RobotSpec.from_urdf` (``docs/arms.md``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.robot._validate import positive
from gpcbf_gym.robot.points import ControlPoint

SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "prismatic")
"""URDF joint types an arm joint (or a held joint) may have."""


def _floats(name: str, values: Any, size: int | None = None) -> tuple[float, ...]:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1 or (size is not None and array.shape != (size,)):
        want = f"{size} numbers" if size is not None else "a list of numbers"
        raise ValueError(f"{name} must be {want}, got {values!r}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {values!r}")
    return tuple(float(v) for v in array)


@dataclass(frozen=True)
class TaskSpace:
    """Where the tasks put the tool and the obstacles for one arm.

    Attributes:
        track_depth_m: how far the Track path goes down from the home tool position, m.
        track_obstacle_depth_m: how far below the home tool position the Track obstacle's centre
            is, m.
        track_obstacle_radius_m: the Track obstacle's radius, m.
        reach_joint_spread: (n,) half-width of the uniform start / goal draws around the home
            pose, rad (or m for a prismatic joint).
        reach_min_travel_m: the shortest tool travel of a Reach episode, m.
        reach_radius_range_m: (low, high) radius of the Reach obstacles, m.
        reach_min_goal_height_m: the lowest Reach goal (world z), m.
    """

    track_depth_m: float = 0.20
    track_obstacle_depth_m: float = 0.17
    track_obstacle_radius_m: float = 0.05
    reach_joint_spread: tuple[float, ...] = (0.6, 0.4, 0.4, 0.4, 0.4, 0.4)
    reach_min_travel_m: float = 0.15
    reach_radius_range_m: tuple[float, float] = (0.03, 0.05)
    reach_min_goal_height_m: float = 0.05

    def __post_init__(self) -> None:
        for name in ("track_depth_m", "track_obstacle_depth_m", "track_obstacle_radius_m"):
            positive(f"TaskSpace.{name}", getattr(self, name))
        positive("TaskSpace.reach_min_travel_m", self.reach_min_travel_m)
        spread = _floats("TaskSpace.reach_joint_spread", self.reach_joint_spread)
        if any(v < 0.0 for v in spread):
            raise ValueError(f"TaskSpace.reach_joint_spread must be >= 0, got {spread}")
        low, high = _floats("TaskSpace.reach_radius_range_m", self.reach_radius_range_m, 2)
        if not 0.0 < low <= high:
            raise ValueError(
                f"TaskSpace.reach_radius_range_m must be 0 < low <= high, got {low, high}"
            )
        object.__setattr__(self, "reach_joint_spread", spread)
        object.__setattr__(self, "reach_radius_range_m", (low, high))
        if not math.isfinite(self.reach_min_goal_height_m):
            raise ValueError("TaskSpace.reach_min_goal_height_m must be finite")

    def scaled(self, factor: float, spread: Sequence[float] | None = None) -> TaskSpace:
        """The UR3's distances times ``factor`` (another arm's reach / the UR3's), with its own
        joint ``spread``."""
        return replace(
            self,
            track_depth_m=self.track_depth_m * factor,
            track_obstacle_depth_m=self.track_obstacle_depth_m * factor,
            track_obstacle_radius_m=self.track_obstacle_radius_m * factor,
            reach_min_travel_m=self.reach_min_travel_m * factor,
            reach_radius_range_m=(
                self.reach_radius_range_m[0] * factor,
                self.reach_radius_range_m[1] * factor,
            ),
            reach_joint_spread=self.reach_joint_spread if spread is None else tuple(spread),
        )


@dataclass(frozen=True, repr=False)
class RobotSpec:
    """One arm: its URDF, its joints, its tool, its limits, its home pose and its tasks.

    Attributes:
        name: the arm's name (``"ur3"``; recorded in model files and results).
        urdf: the URDF, a path relative to example-robot-data's share folder or an absolute one.
        joints: the actuated joints, in the order of ``q``, ``qd`` and ``u`` (n of them).
        fixed_joints: every other movable joint and the position it is held at (rad or m).
        tool_frame: the frame whose origin is the tool point.
        torque_limits: (n,) ``|u_i| <= torque_limits[i]``, Nm.
        velocity_limits: (n,) joint speed limits, rad/s.
        position_limits: (n, 2) lower and upper joint positions, rad.
        home: (n,) the Track task's start and the Reach task's centre, rad.
        control_points: named balls on the arm (:class:`~gpcbf_gym.robot.ControlPoint`); the
            ``"tool"`` point (the tool frame's origin, radius 0) is always among them.
        tasks: where the tasks put the tool and the obstacles.
        pid_inertia: (n,) the unit inertias the default PID gains are tuned for, kg m^2 (None:
            from the nominal mass matrix at ``home``, :mod:`gpcbf_gym.agents.pid`).

    Raises:
        ValueError: naming the field, for sizes that do not match ``joints``, non-finite or
            non-positive limits, a home pose outside the position limits or a control point
            named twice.
    """

    name: str
    urdf: str
    joints: tuple[str, ...]
    tool_frame: str
    torque_limits: tuple[float, ...]
    velocity_limits: tuple[float, ...]
    position_limits: tuple[tuple[float, float], ...]
    home: tuple[float, ...]
    fixed_joints: Mapping[str, float] = field(default_factory=dict)
    control_points: tuple[ControlPoint, ...] = ()
    tasks: TaskSpace = field(default_factory=TaskSpace)
    pid_inertia: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name):
            raise ValueError(f"RobotSpec.name must be a non-empty string, got {self.name!r}")
        joints = tuple(self.joints)
        if not joints or len(set(joints)) != len(joints):
            raise ValueError(f"RobotSpec.joints must be distinct names, got {joints}")
        n = len(joints)
        fixed = {str(k): float(v) for k, v in dict(self.fixed_joints).items()}
        if set(fixed) & set(joints) or not all(map(math.isfinite, fixed.values())):
            raise ValueError(
                f"RobotSpec.fixed_joints must be other joints at finite positions, got {fixed}"
            )
        for name in ("torque_limits", "velocity_limits"):
            values = _floats(f"RobotSpec.{name}", getattr(self, name), n)
            if min(values) <= 0.0:
                raise ValueError(f"RobotSpec.{name} must be > 0, got {values}")
            object.__setattr__(self, name, values)
        limits = np.asarray(self.position_limits, dtype=np.float64)
        if (
            limits.shape != (n, 2)
            or not np.all(np.isfinite(limits))
            or np.any(limits[:, 0] >= limits[:, 1])
        ):
            raise ValueError(
                f"RobotSpec.position_limits must be {n} finite (low < high) pairs, got "
                f"{self.position_limits}"
            )
        home = _floats("RobotSpec.home", self.home, n)
        if np.any(np.asarray(home) < limits[:, 0]) or np.any(np.asarray(home) > limits[:, 1]):
            raise ValueError(f"RobotSpec.home {home} is outside the position limits")
        if len(self.tasks.reach_joint_spread) != n:
            raise ValueError(f"RobotSpec.tasks.reach_joint_spread must have {n} entries")
        if self.pid_inertia is not None:
            inertia = _floats("RobotSpec.pid_inertia", self.pid_inertia, n)
            if min(inertia) <= 0.0:
                raise ValueError(f"RobotSpec.pid_inertia must be > 0, got {inertia}")
            object.__setattr__(self, "pid_inertia", inertia)
        points = tuple(self.control_points)
        if not any(p.name == "tool" for p in points):
            points = (ControlPoint("tool", self.tool_frame), *points)
        names = [p.name for p in points]
        if len(set(names)) != len(names):
            raise ValueError(f"RobotSpec.control_points are named twice: {names}")
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "fixed_joints", fixed)
        object.__setattr__(self, "position_limits", tuple((float(a), float(b)) for a, b in limits))
        object.__setattr__(self, "home", home)
        object.__setattr__(self, "control_points", points)

    def __repr__(self) -> str:
        return f"RobotSpec({self.name!r}, {self.n_joints} joints, urdf={self.urdf!r})"

    def __hash__(self) -> int:
        return hash((self.name, self.urdf, self.joints, self.tool_frame, self.home))

    @property
    def n_joints(self) -> int:
        """The number of actuated joints ``n``."""
        return len(self.joints)

    @property
    def tool_point(self) -> ControlPoint:
        """The tool frame's origin, radius 0: the paper's tool point."""
        return self.point("tool")

    def point(self, name: str) -> ControlPoint:
        """The control point called ``name``.

        Raises:
            ValueError: naming the arm's points, if there is none of that name.
        """
        for point in self.control_points:
            if point.name == name:
                return point
        raise ValueError(
            f"{self.name} has no control point {name!r}; its points: "
            f"{[p.name for p in self.control_points]}"
        )

    @property
    def torque_limit_array(self) -> NDArray[np.float64]:
        """(n,) :attr:`torque_limits` as a read-only array, Nm."""
        return _frozen(self.torque_limits)

    @property
    def velocity_limit_array(self) -> NDArray[np.float64]:
        """(n,) :attr:`velocity_limits` as a read-only array, rad/s."""
        return _frozen(self.velocity_limits)

    @property
    def home_array(self) -> NDArray[np.float64]:
        """(n,) :attr:`home` as a new array, rad."""
        return np.array(self.home, dtype=np.float64)

    def urdf_path(self) -> Path:
        """The URDF file (example-robot-data's share folder for a relative :attr:`urdf`).

        Raises:
            FileNotFoundError: example-robot-data is not installed (relative paths only).
        """
        path = Path(self.urdf)
        if path.is_absolute():
            return path
        from gpcbf_gym.robot.urdf import robot_data_dir

        return robot_data_dir() / path

    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        tool_frame: str,
        *,
        name: str | None = None,
        joints: Sequence[str] | None = None,
        fixed_joints: Mapping[str, float] | None = None,
        home: Sequence[float] | None = None,
        torque_limits: Sequence[float] | None = None,
        velocity_limits: Sequence[float] | None = None,
        control_points: Sequence[ControlPoint] = (),
        tasks: TaskSpace | None = None,
    ) -> RobotSpec:
        """A spec for a user's own URDF, reading what the file gives.

        Args:
            path: the URDF file (mesh paths relative to it or absolute).
            tool_frame: the link whose origin is the tool point.
            name: the arm's name (default: the file's ``<robot name=...>``).
            joints: the actuated joints (default: every movable joint not in ``fixed_joints``,
                in the file's order).
            fixed_joints: joints held fixed and their positions.
            home: home pose (default: the middle of each joint's position limits).
            torque_limits: (n,) Nm (default: the URDF's ``effort``; an error if the file
                gives none).
            velocity_limits: (n,) rad/s (default: the URDF's ``velocity``; an error if the
                file gives none).
            control_points: more points than the tool.
            tasks: task sizes (default: the UR3's scaled by the arm's reach at home).

        Raises:
            ValueError: an unreadable or unparsable file, no link named ``tool_frame``, a
                floating or planar joint, a joint type it does not support, a movable joint
                neither actuated nor held, or missing limits.
        """
        file = Path(path)
        try:
            root = ET.fromstring(file.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ET.ParseError) as error:
            raise ValueError(f"cannot read URDF {path}: {error}") from error
        if root.tag != "robot":
            raise ValueError(f"{path} is not a URDF (its root element is <{root.tag}>)")
        links = {link.get("name") for link in root.findall("link")}
        if tool_frame not in links:
            raise ValueError(f"{path}: no link named {tool_frame!r} for the tool frame")
        held = dict(fixed_joints or {})
        movable: dict[str, ET.Element] = {}
        for joint in root.findall("joint"):
            kind, joint_name = joint.get("type"), str(joint.get("name"))
            if kind == "fixed":
                continue
            if kind not in SUPPORTED_JOINT_TYPES:
                raise ValueError(
                    f"{path}: joint {joint_name!r} is {kind!r}; supported: "
                    f"{SUPPORTED_JOINT_TYPES} (the base is fixed to the world)"
                )
            movable[joint_name] = joint
        arm = tuple(joints) if joints is not None else tuple(j for j in movable if j not in held)
        unknown = [j for j in (*arm, *held) if j not in movable]
        if unknown:
            raise ValueError(f"{path}: no movable joints named {unknown}; it has {list(movable)}")
        neither = [j for j in movable if j not in arm and j not in held]
        if neither:
            raise ValueError(
                f"{path}: joints {neither} are neither actuated (joints=) nor held (fixed_joints=)"
            )
        limits = [_urdf_limits(movable[j]) for j in arm]
        if torque_limits is None:
            if any(lim["effort"] is None for lim in limits):
                raise ValueError(f"{path}: give torque_limits= (the URDF has no effort limits)")
            torque_limits = [float(lim["effort"] or 0.0) for lim in limits]
        if velocity_limits is None:
            if any(lim["velocity"] is None for lim in limits):
                raise ValueError(f"{path}: give velocity_limits= (the URDF has no velocity limits)")
            velocity_limits = [float(lim["velocity"] or 0.0) for lim in limits]
        position = tuple((lim["lower"], lim["upper"]) for lim in limits)
        home = tuple(home) if home is not None else tuple(0.5 * (a + b) for a, b in position)
        spec = cls(
            name=name or str(root.get("name") or file.stem),
            urdf=str(file.resolve()),
            joints=arm,
            tool_frame=tool_frame,
            torque_limits=tuple(torque_limits),
            velocity_limits=tuple(velocity_limits),
            position_limits=position,
            home=home,
            fixed_joints=held,
            control_points=tuple(control_points),
            tasks=tasks or TaskSpace(reach_joint_spread=(0.4,) * len(arm)),
        )
        if tasks is None:
            spec = replace(spec, tasks=TaskSpace().scaled(_reach_factor(spec), (0.4,) * len(arm)))
        return spec


def _urdf_limits(joint: ET.Element) -> dict[str, Any]:
    limit = joint.find("limit")
    get = (lambda key: None) if limit is None else limit.get
    effort, velocity = get("effort"), get("velocity")
    if joint.get("type") == "continuous" or get("lower") is None or get("upper") is None:
        lower, upper = -2.0 * math.pi, 2.0 * math.pi
    else:
        lower, upper = float(get("lower")), float(get("upper"))  # type: ignore[arg-type]
    return {
        "effort": None if effort is None or float(effort) <= 0 else float(effort),
        "velocity": None if velocity is None or float(velocity) <= 0 else float(velocity),
        "lower": lower,
        "upper": upper,
    }


def _reach_factor(spec: RobotSpec) -> float:
    """How far the tool is from the first joint at home, over the UR3's (0.358 m)."""
    import pinocchio as pin

    from gpcbf_gym.robot.urdf import pinocchio_model

    model = pinocchio_model(spec)
    data = model.createData()
    pin.forwardKinematics(model, data, np.zeros(model.nq))
    base = np.array(data.oMi[1].translation)
    pin.framesForwardKinematics(model, data, spec.home_array)
    tool = data.oMf[model.getFrameId(spec.tool_frame)].translation
    return float(np.linalg.norm(tool - base) / 0.358)


def _frozen(values: Sequence[float]) -> NDArray[np.float64]:
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array
