"""Gymnasium environment: a torque-controlled arm (PyBullet or MuJoCo) among obstacles.

The arm is a value, ``robot=`` (a :class:`~gpcbf_gym.robot.RobotSpec` or a shipped arm's name,
:data:`~gpcbf_gym.robot.ROBOTS`; default ``"ur3"``): it sizes the action and observation, places
the tasks and gives the torque limits. The environment composes a :class:`PyBulletSim`
(physics), an :class:`ArmSim` (the true plant),
a :class:`Task` (start, obstacles, target, reward) and the Pinocchio models (the true one and
the controller's nominal one). Obstacles are visual only: the simulator does not stop the tool,
so a violation is measured (``info["cost"] = 1.0`` when ``b(q) < 0`` for any obstacle), not
prevented.

Obstacles: one sphere by default (the task's); ``obstacle_center`` / ``obstacle_radius`` are the
one-sphere shorthand, ``obstacles=[...]`` gives up to 16 obstacles of any shape
(:mod:`gpcbf_gym.shapes`): shape objects, ``{"type": "plane" | "box" | "capsule" | "sphere",
...}`` mappings, and for spheres also ``(centre, radius)`` pairs or ``{"center", "radius"}``
mappings. Its spheres (at most :data:`~gpcbf_gym.envs.observation.MAX_OBSTACLES`) replace the
task's (and are the observation's obstacle slots); its other shapes are static scenery (a table,
walls, boxes, poles) added to them, not observed. A list without spheres keeps the task's own.

Arm constraints (:mod:`gpcbf_gym.constraints`), all off by default: ``joint_limits=True`` (the
arm's position limits, or an explicit (n, 2) list, rad), ``workspace={"low": [x, y, z], "high":
[x, y, z]}`` (m; the tool stays inside) and ``self_collision=True`` (control points on links at
least two joints apart stay apart). ``env.constraints`` holds them for a filter, and
``info["violations"]`` the worst violation of each kind this step (m or rad, 0 when satisfied).

Action: normalised joint torque in ``[-1, 1]^n`` (``n`` the arm's joints), scaled by the arm's
torque limits (Nm; the UR3's :data:`~gpcbf_gym.robot.TORQUE_LIMITS`). Observation: float32
``[q (n) rad, qd (n) rad/s,
tool position (3) m, target (3) m, then per obstacle slot centre (3) m and radius (1) m]``,
``obstacle_slots`` slots (default: as many as obstacles; empty slots are zeros, radius 0 means
empty), so a one-obstacle UR3 env has the 22 numbers of the first release
(:class:`~gpcbf_gym.envs.observation.ObservationLayout`, ``env.layout``).

Control points: ``control_points=["tool", "forearm", ...]`` (names of the arm's points, the
UR3's :data:`~gpcbf_gym.robot.UR3_CONTROL_POINTS`, or :class:`~gpcbf_gym.robot.ControlPoint`
objects; default the tool alone) are the balls on the arm that must stay out of every obstacle.
``info["distance_m"]`` is the minimum over every (point, obstacle) pair of the ball's surface to
the obstacle's (negative: inside), ``info["b"]`` that pair's barrier (in its shape's units),
``info["closest_pair"]`` names it as ``(point name, obstacle index)`` (index into
``env.obstacles``), and ``info["cost"]`` is 1 when any pair overlaps or any arm constraint is
violated.

``reset(options=...)`` takes per-episode options (domain randomisation at reset), validated like
the constructor's arguments; any other key is rejected:

* ``obstacles``: this episode's obstacles (as the constructor's ``obstacles``: its spheres, at
  most ``obstacle_slots``, in place of the env's own, Reach: in place of the sampled one; its
  other shapes, if any, in place of the env's static ones);
* ``obstacle_center`` (3,) m and ``obstacle_radius`` m: this episode's obstacle, one-sphere
  envs only (Track: either alone keeps the other at the env's own value; Reach: both together).

Actions must be real numbers (bool, string, complex and object arrays raise ``ValueError``), as
must the torques passed to :meth:`measure_acceleration`.

The plant (module :mod:`gpcbf_gym.envs.plant`): ``backend="pybullet"`` (the default) or
``"mujoco"`` (the same URDF and shapes, the same spaces and ``info``); ``plant={...}``
(:class:`~gpcbf_gym.envs.plant.PlantConfig`: joint damping, Coulomb friction, armature, actuator
lag, none known to the controller's model) and ``sensing={...}``
(:class:`~gpcbf_gym.envs.plant.SensingConfig`: quantised encoders, velocities by filtered
differences, latency). With sensing, :attr:`state` and the observation are what the sensors
give; ``info["cost"]``, ``info["b"]``, the violations, the reward and success are judged on the
true state (:attr:`true_state`).

What a safety filter needs is exposed without any PyBullet call: :attr:`state` ``x = [q, qd]``,
:attr:`time`, :attr:`nominal_model`, :attr:`obstacles`, and :meth:`measure_acceleration`, which
measures ``qdd`` at the current state for a given torque without changing the episode.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.barrier import Sphere, pair_barriers, pair_distances
from gpcbf_gym.constraints import ArmConstraints
from gpcbf_gym.envs.arm_sim import ArmSim
from gpcbf_gym.envs.observation import ObservationLayout
from gpcbf_gym.envs.plant import (
    BACKENDS,
    PlantConfig,
    SensingConfig,
    StateSensor,
    check_joint_count,
    first_order_lag,
)
from gpcbf_gym.envs.sim import PyBulletSim
from gpcbf_gym.envs.tasks import TASKS, ReachTask, Task, TrackTask
from gpcbf_gym.robot._validate import nonnegative, positive, real_array
from gpcbf_gym.robot.arms import robot_spec
from gpcbf_gym.robot.model import RobotModel
from gpcbf_gym.robot.nominal import ModelScales, NominalModel
from gpcbf_gym.robot.points import beyond_tool, control_points_from
from gpcbf_gym.robot.scaling import TorqueScaling
from gpcbf_gym.robot.spec import RobotSpec
from gpcbf_gym.shapes import Obstacle, obstacle_barriers, obstacle_distances, obstacles_from

RESET_OPTIONS = ("obstacles", "obstacle_center", "obstacle_radius")
"""The keys :meth:`ArmObstacleEnv.reset` accepts in ``options``."""


def _real_array(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """:func:`~gpcbf_gym.robot._validate.real_array` as a copy the env may keep."""
    return real_array(name, value).copy()


def _real_scalar(name: str, value: Any) -> float:
    array = _real_array(name, value)
    if array.shape != ():
        raise ValueError(f"{name} must be a number, got shape {array.shape}")
    return float(array)


class ArmObstacleEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """An arm under torque control that must reach or track a target past spherical obstacles.

    Args:
        task: ``"track"`` (the paper's path) or ``"reach"`` (sampled start and goal).
        obstacle_center: (3,) obstacle centre, m; default: the task's.
        obstacle_radius: obstacle radius, m (> 0); default: the task's.
        mass_scale: the nominal model's inertia over the true one (eq. 43).
        coriolis_scale: the nominal model's Coriolis terms over the true ones.
        gravity_scale: the fraction of gravity the nominal model knows (0: unknown).
        payload_kg: unknown payload at the tool, kg: part of the true plant and the true model,
            never of the nominal model.
        noise_std: standard deviation of the Gaussian noise added to measured accelerations
            (:meth:`measure_acceleration`, ``info["measured_acceleration"]``), rad/s^2.
        control_hz: control rate, Hz (one env step = ``1 / control_hz`` s).
        physics_substeps: physics steps per control step (torque held constant).
        episode_s: episode length, s; default: the task's.
        render_mode: ``None``, ``"rgb_array"`` (headless: PyBullet's TinyRenderer, MuJoCo's
            OpenGL renderer) or ``"human"`` (PyBullet's GUI).
        obstacles: 1 to 16 obstacles of any shape, at most 8 spheres (module docstring).
        obstacle_slots: obstacle slots in the observation (>= the obstacles; default: as many
            as obstacles), so that envs with different obstacle counts share one space.
        control_points: the points on the arm kept out of the obstacles (module docstring).
        obstacle_count: Reach only: spheres drawn per episode (1 to 8,
            :class:`~gpcbf_gym.envs.tasks.ReachTask`), unless ``obstacles`` fixes them.
        robot: the arm (a :class:`~gpcbf_gym.robot.RobotSpec` or a shipped arm's name).
        joint_limits: True: keep the joints inside the arm's position limits; or (n, 2) limits,
            rad; False: no joint-limit rows (module docstring).
        workspace: a world box ``{"low": [x, y, z], "high": [x, y, z]}`` m the tool stays in.
        self_collision: keep control points on non-neighbouring links apart.
        backend: the simulator, ``"pybullet"`` or ``"mujoco"`` (:data:`~gpcbf_gym.envs.plant.
            BACKENDS`).
        plant: effects of the true plant the controller's model does not know (a
            :class:`~gpcbf_gym.envs.plant.PlantConfig` or a mapping of its fields).
        sensing: what the controller sees of the state (a :class:`~gpcbf_gym.envs.plant.
            SensingConfig` or a mapping of its fields).
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 25}  # noqa: RUF012

    def __init__(
        self,
        task: str = "track",
        obstacle_center: ArrayLike | None = None,
        obstacle_radius: float | None = None,
        mass_scale: float = 0.8,
        coriolis_scale: float = 0.9,
        gravity_scale: float = 0.0,
        payload_kg: float = 0.0,
        noise_std: float = 0.0,
        control_hz: float = 500.0,
        physics_substeps: int = 1,
        episode_s: float | None = None,
        render_mode: str | None = None,
        obstacles: Sequence[Any] | None = None,
        obstacle_slots: int | None = None,
        control_points: Sequence[Any] | None = None,
        obstacle_count: int = 1,
        robot: RobotSpec | str = "ur3",
        joint_limits: bool | Sequence[Sequence[float]] = False,
        workspace: Any = None,
        self_collision: bool = False,
        backend: str = "pybullet",
        plant: PlantConfig | Mapping[str, Any] | None = None,
        sensing: SensingConfig | Mapping[str, Any] | None = None,
    ) -> None:
        self.arm = robot_spec(robot)
        """The arm (:class:`~gpcbf_gym.robot.RobotSpec`)."""
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if backend == "mujoco" and render_mode == "human":
            raise ValueError("render_mode='human' is PyBullet's GUI; MuJoCo renders 'rgb_array'")
        self.backend = backend
        """The simulator, ``"pybullet"`` or ``"mujoco"``."""
        self.plant = PlantConfig.of(plant)
        """What the true plant adds (:class:`~gpcbf_gym.envs.plant.PlantConfig`)."""
        check_joint_count(self.plant, self.arm.n_joints)
        self.sensing = SensingConfig.of(sensing)
        """What the controller sees (:class:`~gpcbf_gym.envs.plant.SensingConfig`)."""
        if task not in TASKS:
            raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        if not (isinstance(physics_substeps, int | np.integer) and physics_substeps >= 1):
            raise ValueError(f"physics_substeps must be an integer >= 1, got {physics_substeps}")
        self.noise_std = nonnegative("noise_std", noise_std)
        self.control_dt = 1.0 / positive("control_hz", control_hz)
        self.physics_substeps = int(physics_substeps)
        self.render_mode = render_mode

        self.control_points = control_points_from(control_points, self.arm)
        """The balls on the arm kept out of every obstacle (:mod:`gpcbf_gym.robot.points`)."""
        self.true_model = RobotModel(self.arm, payload_kg=payload_kg)
        self.nominal_model = NominalModel(
            RobotModel(self.arm), ModelScales(mass_scale, coriolis_scale, gravity_scale)
        )
        self.n_joints = self.arm.n_joints
        """``n``, the arm's actuated joints (the action's length)."""
        self.task_name = task
        self.constraints: ArmConstraints | None = ArmConstraints.of(
            self.true_model,
            self.control_points,
            joint_limits=joint_limits,
            workspace=workspace,
            self_collision=self_collision,
        )
        """Joint limits, workspace and self-collision pairs (None: none is on)."""
        self.static_obstacles: tuple[Obstacle, ...] = ()
        """The scene's obstacles other than spheres (fixed, not in the observation)."""
        scene: tuple[Sphere, ...] | None = None
        if obstacles is not None:
            scene, self.static_obstacles = _split(obstacles_from("obstacles", obstacles))
            if scene and (obstacle_center is not None or obstacle_radius is not None):
                raise ValueError("give obstacles or obstacle_center/obstacle_radius, not both")
        if scene is None:
            one = self._obstacle_option(task, obstacle_center, obstacle_radius, self.arm)
            scene = None if one is None else (one,)
        kinematics = self.nominal_model.robot
        if task == "reach":
            points = self.control_points
            self.task: Task = ReachTask(
                kinematics,
                scene,
                obstacle_count=obstacle_count,
                points=points,
                static=self.static_obstacles,
                constraints=self.constraints,
            )
        elif obstacle_count != 1:
            raise ValueError(f"obstacle_count is for the reach task, got task={task!r}")
        else:
            self.task = TASKS[task](kinematics, scene)
        self._check_clear_of_start(self.obstacles, "obstacles")
        count = len(self.task.obstacles)
        self.layout = ObservationLayout(
            count if obstacle_slots is None else obstacle_slots, self.arm
        )
        """Where everything is in the observation (:mod:`gpcbf_gym.envs.observation`)."""
        if count > self.layout.obstacle_slots:
            raise ValueError(
                f"{count} obstacles need obstacle_slots >= {count}, got {obstacle_slots}"
            )
        duration = self.task.duration_s if episode_s is None else positive("episode_s", episode_s)
        self.max_steps = max(1, round(duration / self.control_dt))

        physics_dt = self.control_dt / self.physics_substeps
        self.sim: Any
        self.robot: Any
        if backend == "pybullet":
            self.sim = PyBulletSim(physics_dt, gui=render_mode == "human")
            self.robot = ArmSim(self.sim, self.arm, payload_kg=payload_kg, plant=self.plant)
        else:
            from gpcbf_gym.envs.mujoco_sim import MuJoCoSim

            self.sim = MuJoCoSim(physics_dt, self.arm, payload_kg=payload_kg, plant=self.plant)
            self.robot = self.sim.arm
        self._lag = first_order_lag(self.plant.actuator_lag_s, physics_dt)
        self._applied = np.zeros(self.arm.n_joints)  # the torque the actuators apply, Nm
        self._sensor = StateSensor(self.sensing, self.arm.n_joints, self.control_dt)
        self._sensor.reset(*self.robot.state())  # before the first reset: the state as loaded
        self._obstacle_markers: list[tuple[int, float]] = []  # (body, radius drawn)
        self._shape_markers: tuple[tuple[Obstacle, ...], list[int]] = ((), [])
        self._target_marker = self.sim.add_marker(0.01, (0.1, 0.8, 0.2, 1.0))

        self.torque_scaling = TorqueScaling.of(self.arm)
        """Normalised action <-> Nm (:class:`~gpcbf_gym.robot.TorqueScaling`)."""
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.n_joints,), dtype=np.float32)
        self.observation_space = self.layout.space()  # type: ignore[assignment]
        self._step_count = 0
        self._noise_rng = np.random.default_rng()
        self._sensor_rng = np.random.default_rng()

    @staticmethod
    def _obstacle_option(
        task: str,
        center: ArrayLike | None,
        radius: float | None,
        spec: RobotSpec,
        default: Sphere | None = None,
    ) -> Sphere | None:
        """The sphere from a centre and a radius, either taken from ``default`` (or the task's
        default) when not given; None when neither is given."""
        if center is None and radius is None:
            return None
        if radius is not None:
            radius = positive("obstacle_radius", _real_scalar("obstacle_radius", radius))
        if center is not None:
            center = _real_array("obstacle_center", center)
            if center.shape != (3,) or not np.all(np.isfinite(center)):
                raise ValueError(f"obstacle_center must be 3 finite numbers in m, got {center}")
        if center is None or radius is None:
            if task == "reach":
                raise ValueError("the reach task needs both obstacle_center and obstacle_radius")
            defaults = (
                default if default is not None else TASKS[task](RobotModel(spec), None).obstacle
            )
            center = defaults.center_array if center is None else center
            radius = defaults.radius if radius is None else radius
        x, y, z = (float(v) for v in np.asarray(center))
        return Sphere((x, y, z), float(radius))

    # -- what a filter reads --------------------------------------------------------------
    @property
    def state(self) -> NDArray[np.float64]:
        """(2n,) the state ``x = [q rad, qd rad/s]`` the controller sees (a copy): the true
        one, or with ``sensing`` what the sensors give (module docstring)."""
        if self.sensing.exact:
            return self.true_state
        return self._sensor.state

    @property
    def true_state(self) -> NDArray[np.float64]:
        """(2n,) the plant's true state ``[q rad, qd rad/s]`` (a copy)."""
        q, qd = self.robot.state()
        return np.concatenate([q, qd])

    @property
    def time(self) -> float:
        """Time since the episode started, s."""
        return self._step_count * self.control_dt

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The current episode's obstacles: the task's spheres, then the static shapes."""
        return (*self.task.obstacles, *self.static_obstacles)

    @property
    def obstacle(self) -> Sphere:
        """The first of the current episode's obstacles (the one of a one-obstacle scene)."""
        return self.task.obstacle

    @property
    def torque_limits(self) -> NDArray[np.float64]:
        """(n,) torque limits, Nm; an action of 1 is the limit."""
        return self.torque_scaling.limits.copy()

    def reference(self, t: float | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Tool target ``P(t)`` (3,) m and ``Pdot(t)`` (3,) m/s (default: now)."""
        return self.task.target(self.time if t is None else t)

    def measure_acceleration(
        self, u: ArrayLike, state: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Measured ``qdd`` (n,) rad/s^2 under torque ``u`` (n,) Nm, at the current state or at
        ``state`` (2n,) ``[q, qd]`` if given.

        Applies ``u`` for one physics step (through the actuator lag from the torque applied
        now, if the plant has one), reads the velocity, and restores the state exactly, so the
        episode is unchanged: a simulator's measurement of the plant at that state (with
        sensing, at the state given, which data collection takes from the sensed one). Adds
        Gaussian noise of ``noise_std`` (its own generator, seeded at reset, so measuring does
        not change the episode's random stream).
        """
        u = self._checked_torque(u)
        q, qd = self.robot.state()
        if state is not None:
            x = np.asarray(state, dtype=np.float64)
            n = self.n_joints
            if x.shape != (2 * n,) or not np.all(np.isfinite(x)):
                raise ValueError(f"state must be {2 * n} finite numbers [q, qd], got {x!r}")
            self.robot.set_state(x[:n], x[n:])
        _, qd_at = self.robot.state()
        self.robot.apply_torque(self._lagged(u))
        self.sim.step()
        _, qd_next = self.robot.state()
        self.robot.set_state(q, qd)
        qdd = (qd_next - qd_at) / self.sim.physics_dt
        if self.noise_std > 0.0:
            qdd = qdd + self._noise_rng.normal(0.0, self.noise_std, self.n_joints)
        return qdd

    def _lagged(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """The torque the actuators apply over the next physics step under the command ``u``
        (``u`` itself without a lag)."""
        if self._lag == 1.0:
            return u
        return self._applied + self._lag * (u - self._applied)

    def _checked_torque(self, u: ArrayLike) -> NDArray[np.float64]:
        u = _real_array("torque", u)
        if u.shape != (self.n_joints,) or not np.all(np.isfinite(u)):
            raise ValueError(f"torque must be {self.n_joints} finite numbers in Nm, got {u!r}")
        return u

    # -- Gymnasium API --------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        obstacles, static = self._episode_obstacles(options)
        if obstacles is not None or static is not None:  # refused before the episode changes
            self._check_clear_of_start(
                (*(obstacles or self.task.obstacles), *(static or self.static_obstacles)),
                "reset options",
            )
        before = self.static_obstacles
        if static is not None:
            self._set_static(static)
        super().reset(seed=seed)
        noise_seed = int(self.np_random.integers(2**63))
        self._noise_rng = np.random.default_rng(noise_seed)
        self._sensor_rng = np.random.default_rng([noise_seed, 1])  # the episode's own stream
        try:
            self.task.reset(self.np_random, obstacles)
        except ValueError:  # Reach found no clear start: the env keeps its static shapes
            self._set_static(before)
            raise
        self._step_count = 0
        self.robot.set_state(self.task.q0, np.zeros(self.n_joints))
        self._applied = np.zeros(self.n_joints)
        self._sensor.reset(np.array(self.task.q0, dtype=np.float64), np.zeros(self.n_joints))
        self._sync_markers()
        observation, info = self._observe(np.zeros(self.n_joints))
        return observation, info

    def _set_static(self, static: tuple[Obstacle, ...]) -> None:
        """Make ``static`` the scene's static shapes (the Reach task draws clear of them)."""
        self.static_obstacles = static
        if isinstance(self.task, ReachTask):
            self.task.static = static

    def _check_clear_of_start(self, spheres: Sequence[Obstacle], where: str) -> None:
        """Refuse obstacles that cover a control point at a fixed start pose (the Track task's
        home pose: the episode would begin inside; Reach draws its starts clear of them).

        Raises:
            ValueError: naming the obstacle, the point and how deep it starts inside.
        """
        if not isinstance(self.task, TrackTask):
            return
        points = self.control_points
        positions = self.nominal_model.robot.point_positions(self.task.q0, points)
        distances = obstacle_distances(spheres, points, positions)  # (points, obstacles)
        if self.constraints is not None:
            violated = {
                kind: amount
                for kind, amount in self.constraints.violations(
                    self.task.q0, positions, [p.radius for p in points]
                ).items()
                if amount > 0.0
            }
            if violated:
                raise ValueError(f"{where}: the start pose violates {violated}")
        if distances.min() < 0.0:
            i, j = np.unravel_index(int(np.argmin(distances)), distances.shape)
            raise ValueError(
                f"{where}: obstacle {int(j)} {spheres[int(j)]} covers the start pose's "
                f"{points[int(i)].name!r} point ({-distances[i, j] * 1e3:.1f} mm inside): the "
                "episode would begin inside it"
            )

    def _episode_obstacles(
        self, options: dict[str, Any] | None
    ) -> tuple[tuple[Sphere, ...] | None, tuple[Obstacle, ...] | None]:
        """The spheres and the static shapes ``options`` ask for (module docstring), each None
        for the env's own."""
        if options is None:
            return None, None
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None, got {type(options).__name__}")
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; accepted: {list(RESET_OPTIONS)}")
        shorthand = "obstacle_center" in options or "obstacle_radius" in options
        if "obstacles" in options:
            if shorthand:
                raise ValueError("give obstacles or obstacle_center/obstacle_radius, not both")
            spheres, static = _split(obstacles_from("options['obstacles']", options["obstacles"]))
            if spheres is not None and len(spheres) > self.layout.obstacle_slots:
                raise ValueError(
                    f"{len(spheres)} spheres do not fit the observation's "
                    f"{self.layout.obstacle_slots} slots (obstacle_slots)"
                )
            return spheres, static or None
        if not shorthand:
            return None, None
        own = getattr(self.task, "default_obstacles", None) or getattr(
            self.task, "fixed_obstacles", None
        )
        if own is not None and len(own) > 1:
            raise ValueError(
                "obstacle_center/obstacle_radius are for one-obstacle envs; use "
                "options['obstacles']"
            )
        one = self._obstacle_option(
            self.task_name,
            options.get("obstacle_center"),
            options.get("obstacle_radius"),
            self.arm,
            own[0] if own else None,
        )
        return (None if one is None else (one,)), None

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        normalised = _real_array("action", action)
        if normalised.shape != (self.n_joints,):
            raise ValueError(f"action must have shape ({self.n_joints},), got {normalised.shape}")
        if not np.all(np.isfinite(normalised)):
            raise ValueError(f"action must be finite, got {normalised}")
        clipped = np.clip(normalised, -1.0, 1.0)
        torque = self.torque_scaling.torque(clipped)
        _, qd_before = self.robot.state()
        for _ in range(self.physics_substeps):
            self._applied = self._lagged(torque)
            self.robot.apply_torque(self._applied)
            self.sim.step()
        if not self.sensing.exact:
            self._sensor.sample(*self.robot.state())
        self._step_count += 1
        self._sync_markers()
        observation, info = self._observe(torque)
        info["action_clipped"] = bool(np.any(clipped != normalised))
        qdd = (self.robot.state()[1] - qd_before) / self.control_dt
        if self.noise_std > 0.0:
            qdd = qdd + self._sensor_rng.normal(0.0, self.noise_std, self.n_joints)
        info["measured_acceleration"] = qdd
        reward = self.task.reward(info["tool_position"], self.time, clipped)
        truncated = self._step_count >= self.max_steps
        return observation, reward, False, truncated, info

    def _observe(self, torque: NDArray[np.float64]) -> tuple[NDArray[np.float32], dict[str, Any]]:
        q, qd = self.robot.state()
        p = self.true_model.tool_position(q)
        target, _ = self.task.target(self.time)
        spheres = self.task.obstacles
        points = self.control_points
        tool_only = beyond_tool(points, self.arm) is None
        positions = p[None] if tool_only else self.true_model.point_positions(q, points)
        if self.static_obstacles:  # the closest pair by distance (barriers differ in units)
            obstacles = self.obstacles
            distances = obstacle_distances(obstacles, points, positions)
            i, j = np.unravel_index(int(np.argmin(distances)), distances.shape)
            b = float(obstacle_barriers((obstacles[j],), (points[i],), positions[i])[0, 0])
        else:  # spheres: the pair of least barrier (the first release's)
            distances = pair_distances(spheres, points, positions)
            barriers = pair_barriers(spheres, points, positions)
            i, j = np.unravel_index(int(np.argmin(barriers)), barriers.shape)
            b = float(barriers[i, j])
        name, index = points[i].name, int(j)
        violations = {"obstacle": max(0.0, -float(distances.min()))}
        if self.constraints is not None:
            radii = [point.radius for point in points]
            violations.update(self.constraints.violations(q, positions, radii))
        if self.sensing.exact:
            observation = self.layout.build(q, qd, p, target, spheres)
        else:  # what the controller sees: the sensed state and the tool there
            n = self.n_joints
            sensed = self._sensor.state
            p_seen = self.true_model.tool_position(sensed[:n])
            observation = self.layout.build(sensed[:n], sensed[n:], p_seen, target, spheres)
        info = {
            "cost": float(any(v > 0.0 for v in violations.values())),
            "b": b,
            "violations": violations,
            "distance_m": float(distances.min()),
            "closest_pair": (name, index),
            "tool_position": p,
            "target": target,
            "torque": torque.copy(),
            "time": self.time,
            "is_success": self.task.is_success(p, self.time),
        }
        return observation, info

    def _sync_markers(self) -> None:
        """One marker per obstacle, redrawn when the count or a radius changes."""
        obstacles = self.task.obstacles
        drawn = [radius for _, radius in self._obstacle_markers]
        if drawn != [sphere.radius for sphere in obstacles]:
            for body, _ in self._obstacle_markers:
                self.sim.remove(body)
            self._obstacle_markers = [
                (self.sim.add_marker(sphere.radius, (0.9, 0.2, 0.2, 0.6)), sphere.radius)
                for sphere in obstacles
            ]
        self._sync_shapes()
        if self.render_mode is None:
            return
        for (body, _), sphere in zip(self._obstacle_markers, obstacles, strict=True):
            self.sim.move_marker(body, sphere.center)
        self.sim.move_marker(self._target_marker, self.task.target(self.time)[0])

    def _sync_shapes(self) -> None:
        """One static body per plane, box or capsule, rebuilt when the static shapes change."""
        drawn, bodies = self._shape_markers
        if drawn == self.static_obstacles:
            return
        for body in bodies:
            self.sim.remove(body)
        colour = (0.55, 0.45, 0.35, 0.7)
        self._shape_markers = (
            self.static_obstacles,
            [self.sim.add_shape(shape, colour) for shape in self.static_obstacles],
        )

    def render(self) -> NDArray[np.uint8] | None:
        """``rgb_array``: an (H, W, 3) uint8 frame; ``human``: the GUI is live, returns None."""
        if self.render_mode == "rgb_array":
            size = self.arm.tasks.track_depth_m / 0.20  # the camera frames the UR3 at 1
            target = (0.15 * size, 0.05 * size, 0.25 * size)
            return self.sim.render(target=target, distance=0.9 * size)
        return None

    def close(self) -> None:
        self.sim.close()


def _split(shapes: tuple[Obstacle, ...]) -> tuple[tuple[Sphere, ...] | None, tuple[Obstacle, ...]]:
    """The spheres of ``shapes`` (None: there are none) and the rest."""
    spheres = tuple(shape for shape in shapes if isinstance(shape, Sphere))
    return spheres or None, tuple(shape for shape in shapes if not isinstance(shape, Sphere))


def make_env(
    task: str = "track",
    scenario: str | os.PathLike[str] | Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> ArmObstacleEnv:
    """The registered entry point: ``gym.make(id, scenario=PATH, **kwargs)``.

    ``scenario`` (a scenario file or mapping, :mod:`gpcbf_gym.scenarios`) gives the model
    errors, payload, noise and obstacle; keywords given explicitly override its fields.

    Raises:
        ValueError: an invalid scenario, or one of another task than the environment's.
        FileNotFoundError: no scenario file at the path.
    """
    if scenario is not None:
        from gpcbf_gym.scenarios import env_kwargs, read_scenario

        fields = read_scenario(scenario)
        if fields["task"] != task:
            raise ValueError(
                f"the scenario is a {fields['task']!r} scenario; this environment runs {task!r}"
            )
        kwargs = {**env_kwargs(fields), **kwargs}
    return ArmObstacleEnv(task=task, **kwargs)
