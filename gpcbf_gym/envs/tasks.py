"""Tasks: where the arm starts, where the obstacle is, what the tool should do, how it is scored.

A task knows nothing of PyBullet; it uses the (exact) kinematics of a :class:`RobotModel` to
place targets and obstacles. Two tasks are registered as environments:

* :class:`TrackTask`: the paper's scenario, a fixed tool path ``P(t)`` that leaves a home pose,
  goes straight down into the obstacle and comes back (approach from above, the direction in
  which the unknown gravity makes a model-only safety filter too permissive).
* :class:`ReachTask`: every reset samples a start configuration and a tool goal, with the
  obstacle near the straight line between them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Final

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.barrier import Sphere, pair_distances
from gpcbf_gym.constraints import ArmConstraints
from gpcbf_gym.robot.arms import UR3
from gpcbf_gym.robot.model import PointsKinematics, RobotModel
from gpcbf_gym.robot.points import ControlPoint, beyond_tool
from gpcbf_gym.shapes import Obstacle, obstacle_distances

HOME_Q: Final = UR3.home_array
"""(6,) the UR3's home configuration, rad: tool at about (0.30, 0.11, 0.31) m, pointing down
(every arm's is its spec's ``home``)."""


class Task(ABC):
    """What the tool should do in one episode.

    Attributes:
        duration_s: default episode length, s.
        q0: (n,) start configuration of the current episode, rad.
        obstacles: the current episode's obstacles (one or more).
    """

    duration_s: float
    q0: NDArray[np.float64]
    obstacles: tuple[Sphere, ...]
    reports_success: bool = False
    """Whether :meth:`is_success` means anything (Reach: at the goal; Track: never reported)."""

    @property
    def obstacle(self) -> Sphere:
        """The first of the current obstacles (the one of a one-obstacle scene)."""
        return self.obstacles[0]

    @abstractmethod
    def reset(self, rng: np.random.Generator, obstacles: Sequence[Sphere] | None = None) -> None:
        """Sample (or re-set) the episode's start configuration, obstacles and target;
        ``obstacles`` replace the task's for this episode only.

        Raises:
            ValueError: if no episode can be drawn with ``obstacles``.
        """

    @abstractmethod
    def target(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Tool target ``P(t)`` (3,) m and its velocity ``Pdot(t)`` (3,) m/s at time ``t`` s."""

    @abstractmethod
    def reward(self, p: NDArray[np.float64], t: float, action: NDArray[np.float64]) -> float:
        """Reward for tool position ``p`` (3,) m at time ``t`` after normalised ``action`` (n,)."""

    def is_success(self, p: NDArray[np.float64], t: float) -> bool:
        """Whether the tool is where it should be (default: never reported)."""
        return False


class TrackTask(Task):
    """Track a tool path from the home pose down through the obstacle and back.

    Timeline: hold at the home tool position ``P0`` (the arm's ``home`` pose) for ``hold_s``
    (the PID integral settles), go ``depth_m`` straight down and back along a cosine profile in
    ``move_s``, then hold for ``end_hold_s``. The default obstacle sits on the path, so the
    reference enters it from above; the UR3's (radius 0.05 m, centre 0.17 m below ``P0``, a
    0.20 m path) by 0.08 m, another arm's by its :class:`~gpcbf_gym.robot.TaskSpace`'s sizes.

    Args:
        robot: model used to place the path at the tool's home position (its spec gives the
            home pose and the sizes).
        obstacles: the scene's obstacles instead of the default one.
    """

    hold_s: Final = 1.0
    move_s: Final = 1.5
    end_hold_s: Final = 0.5

    def __init__(self, robot: RobotModel, obstacles: Sequence[Sphere] | None = None) -> None:
        space = robot.spec.tasks
        self.depth_m = space.track_depth_m
        self.obstacle_depth_m = space.track_obstacle_depth_m
        self.obstacle_radius_m = space.track_obstacle_radius_m
        self.q0 = robot.spec.home_array
        self.p0 = robot.tool_position(self.q0)
        self.duration_s = self.hold_s + self.move_s + self.end_hold_s
        default = Sphere(
            tuple(self.p0 - np.array([0.0, 0.0, self.obstacle_depth_m])), self.obstacle_radius_m
        )
        self.default_obstacles = tuple(obstacles) if obstacles else (default,)
        self.obstacles = self.default_obstacles

    @property
    def default_obstacle(self) -> Sphere:
        """The first of the scene's own obstacles."""
        return self.default_obstacles[0]

    def reset(self, rng: np.random.Generator, obstacles: Sequence[Sphere] | None = None) -> None:
        """The scenario is fixed: nothing is sampled; ``obstacles`` (this episode only) or the
        task's."""
        self.obstacles = tuple(obstacles) if obstacles else self.default_obstacles

    def target(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = (t - self.hold_s) / self.move_s
        if s <= 0.0 or s >= 1.0:
            return self.p0.copy(), np.zeros(3)
        down = np.array([0.0, 0.0, -self.depth_m])
        position = self.p0 + down * 0.5 * (1.0 - np.cos(2.0 * np.pi * s))
        velocity = down * np.pi * np.sin(2.0 * np.pi * s) / self.move_s
        return position, velocity

    def reward(self, p: NDArray[np.float64], t: float, action: NDArray[np.float64]) -> float:
        """Negative tracking error ``-||p - P(t)||``, m."""
        return -float(np.linalg.norm(p - self.target(t)[0]))


class ReachTask(Task):
    """Reach a sampled tool goal past an obstacle placed near the straight line to it.

    Each reset samples a start configuration and a goal configuration around the arm's home
    pose (uniform, ``+-joint_spread`` rad, the spec's ``reach_joint_spread``), uses the goal
    configuration's tool position as the goal (so it is reachable), and places the obstacle near the
    segment between the start and goal tool positions, with both ends at least ``clearance_m``
    outside it. With fixed obstacles
    (one or several) only the start and goal are sampled, both ``clearance_m`` clear of every
    obstacle. With ``obstacle_count = n > 1`` it samples ``n`` spheres per episode: the first as
    for one (on the way), the others flanking the way: centred between 0.2 and 0.8 of it, at
    ``flank_m`` (uniform) from the line in a random direction perpendicular to it. With control
    points (``points``) every point's ball, not only the tool, starts and ends ``clearance_m``
    clear.

    Args:
        robot: model used for the kinematics of the sampled configurations.
        obstacles: fixed obstacles instead of sampled ones.
        success_m: success radius around the goal, m.
        obstacle_count: spheres sampled per episode (1 to 8; ignored with ``obstacles``).
        points: control points whose balls must start and end clear (None: the tool point).
        static: the scene's other obstacles (planes, boxes, capsules), which the start and the
            goal must be as clear of as of the spheres.
        constraints: arm constraints the start and goal configurations must satisfy (with their
            margins).
    """

    clearance_m: Final = 0.03
    lateral_noise_m: Final = 0.01
    flank_m: Final = (0.06, 0.10)

    def __init__(
        self,
        robot: RobotModel,
        obstacles: Sequence[Sphere] | None = None,
        success_m: float = 0.02,
        obstacle_count: int = 1,
        points: Sequence[ControlPoint] | None = None,
        static: Sequence[Obstacle] = (),
        constraints: ArmConstraints | None = None,
    ) -> None:
        self.static = tuple(static)
        self.constraints = constraints
        if not (isinstance(obstacle_count, int) and 1 <= obstacle_count <= 8):
            raise ValueError(f"obstacle_count must be an integer in [1, 8], got {obstacle_count}")
        self.obstacle_count = obstacle_count
        self.points = beyond_tool(points, robot.spec)
        self.robot = robot
        space = robot.spec.tasks
        self.home = robot.spec.home_array
        self.joint_spread = np.array(space.reach_joint_spread)
        self.min_travel_m = space.reach_min_travel_m
        self.radius_range_m = space.reach_radius_range_m
        self.min_goal_height_m = space.reach_min_goal_height_m
        self.fixed_obstacles = tuple(obstacles) if obstacles else None
        self.success_m = success_m
        self.duration_s = 2.0
        self.q0 = self.home.copy()
        self.goal = robot.tool_position(self.home)
        self.obstacles = self.fixed_obstacles or (Sphere((0.0, 0.0, -1.0), 0.05),) * (
            1 if self.fixed_obstacles else obstacle_count
        )

    def reset(self, rng: np.random.Generator, obstacles: Sequence[Sphere] | None = None) -> None:
        fixed = tuple(obstacles) if obstacles else self.fixed_obstacles
        for _ in range(1000):
            n = len(self.home)
            q0 = self.home + rng.uniform(-1.0, 1.0, n) * self.joint_spread
            q_goal = self.home + rng.uniform(-1.0, 1.0, n) * self.joint_spread
            start, goal = self.robot.tool_position(q0), self.robot.tool_position(q_goal)
            if goal[2] < self.min_goal_height_m or np.linalg.norm(goal - start) < self.min_travel_m:
                continue
            if not (self._admissible(q0) and self._admissible(q_goal)):
                continue
            spheres = fixed if fixed is not None else self._sample_obstacles(rng, start, goal)
            if self._clearance(spheres, q0, q_goal, start, goal) > self.clearance_m:
                self.q0, self.goal, self.obstacles = q0, goal, spheres
                return
        raise ValueError(
            f"no reach episode has start and goal {self.clearance_m} m clear of the obstacles "
            f"{fixed} in 1000 draws: move them or make them smaller"
        )

    def _sample_obstacles(
        self, rng: np.random.Generator, start: NDArray[np.float64], goal: NDArray[np.float64]
    ) -> tuple[Sphere, ...]:
        center = start + rng.uniform(0.4, 0.6) * (goal - start)
        center = center + rng.uniform(-1.0, 1.0, 3) * self.lateral_noise_m
        spheres = [Sphere(tuple(center), float(rng.uniform(*self.radius_range_m)))]
        way = (goal - start) / np.linalg.norm(goal - start)
        for _ in range(self.obstacle_count - 1):
            side = rng.normal(size=3)
            side = side - (side @ way) * way
            side = side / np.linalg.norm(side)
            center = start + rng.uniform(0.2, 0.8) * (goal - start)
            center = center + rng.uniform(*self.flank_m) * side
            spheres.append(Sphere(tuple(center), float(rng.uniform(*self.radius_range_m))))
        return tuple(spheres)

    def _clearance(
        self,
        spheres: tuple[Sphere, ...],
        q0: NDArray[np.float64],
        q_goal: NDArray[np.float64],
        start: NDArray[np.float64],
        goal: NDArray[np.float64],
    ) -> float:
        """The smallest distance from the tool (or every control point's ball) at the start and
        at the goal configuration to any obstacle (the spheres and the static shapes), m."""
        if self.points is None:
            near = min(min(s.surface_distance(start), s.surface_distance(goal)) for s in spheres)
            if not self.static:
                return near
            tool = (self.robot.spec.tool_point,)
            far = (obstacle_distances(self.static, tool, p[None]).min() for p in (start, goal))
            return min(near, *(float(d) for d in far))
        ends = [self.robot.point_positions(q, self.points) for q in (q0, q_goal)]
        if not self.static:
            return min(float(pair_distances(spheres, self.points, p).min()) for p in ends)
        every = (*spheres, *self.static)
        return min(float(obstacle_distances(every, self.points, p).min()) for p in ends)

    def _admissible(self, q: NDArray[np.float64]) -> bool:
        """Whether ``q`` meets every arm constraint's row (joint limits with their margin, the
        workspace, self-collision), or there are none."""
        if self.constraints is None:
            return True
        points = (self.robot.spec.tool_point,) if self.points is None else self.points
        positions = self.robot.point_positions(q, points)
        n = len(q)
        at_rest = PointsKinematics(
            p=positions, J=np.zeros((len(points), 3, n)), jdot_qd=np.zeros((len(points), 3))
        )
        radii = np.array([point.radius for point in points])
        _, b, _, _ = self.constraints.arrays(q, np.zeros(n), at_rest, radii)
        return bool(np.all(b > 0.0))

    def target(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.goal.copy(), np.zeros(3)

    def reward(self, p: NDArray[np.float64], t: float, action: NDArray[np.float64]) -> float:
        """``-||p - goal||`` (m) minus ``0.01 * mean(action^2)``."""
        return -float(np.linalg.norm(p - self.goal)) - 0.01 * float(np.mean(action**2))

    reports_success = True

    def is_success(self, p: NDArray[np.float64], t: float) -> bool:
        return bool(np.linalg.norm(p - self.goal) < self.success_m)


TASKS: Final[dict[str, Callable[[RobotModel, Sequence[Sphere] | None], Task]]] = {
    "reach": ReachTask,
    "track": TrackTask,
}
"""Task classes by the name the environments are registered with."""
