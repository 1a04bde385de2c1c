"""Joint-velocity commands tracked by the PID: the action interface for learned agents.

A learned agent can replace the paper's CBF velocity planner at the upper level of the double-level
framework: every ``action_repeat`` control steps it commands normalised joint velocities
``c in [-1, 1]^6``; the lower level turns them into torques exactly as for the planner's path,

    qd_ref = c * max_speed,    q_ref <- clip(q_ref + qd_ref dt, q - max_lag, q + max_lag),
    u_nom  = PID(q, qd, q_ref, qd_ref)

and the GP-HOCBF filter (if any) guards ``u_nom`` at every control step. The lag bound keeps the
reference from running away from a joint the filter or the torque limits hold back (the integral
would wind up otherwise).

**The double level for agents** (:class:`VelocityShield`, the default of
:class:`~gpcbf_gym.wrappers.JointVelocityAction` when a safety filter is inside it): the command
first passes the paper's upper-level velocity CBF QP (eq. 38) at the reference configuration,

    qd_ref = argmin ||qd - c max_speed||^2  s.t.  grad_b(q_ref) qd + alpha b(q_ref) >= 0,
             |qd| <= max_speed,

so the reference the PID tracks stays outside the obstacle and the torque filter only absorbs
the tracking error, as it does for the planner's path.

**The escape** (``VelocityCommandConfig.shield_escape = kappa > 0``; default 0, off). The QP
removes only the part of the command that would take the tool into a sphere, so a command
pointing straight through it (the goal behind the sphere) is cut to almost nothing and the tool
stands on the near side: the CBF's standstill, not a collision, but the task is lost. With the
escape, before the QP, at the reference configuration (tool position ``p``, Jacobian ``J``),
for each sphere whose surface is closer than ``escape_distance = d`` with the commanded tool
velocity ``v = J qd_c`` heading into it (``v_n = v . n < 0``, ``n`` the outward normal at the
tool), a tangential tool velocity is added to the command,

    e = kappa sum_spheres (1 - gap / d) (-v_n) t,    qd_c <- qd_c + J^T (J J^T + lambda I)^-1 e,

``t`` the unit direction of ``v``'s tangential part (where that part is at least 5 % of
``|v|``), else of the world ``z`` axis projected on the tangent plane (over the top; the
world ``x`` axis if ``n`` is vertical). The blocked normal part is turned along the surface,
fading in over the last ``d`` of approach and out as the tool turns around the sphere (``v_n``
shrinks). The QP's rows are unchanged, so the reference is exactly as safe; its answer is then
the closest safe velocity to the escaped command, not to the command itself. Measured: the
scripted commander behind the gp filter, 50 evaluation episodes, reached the goal in 50 with
``kappa = 1``, ``d = 0.03`` m against 48 without (its two standstills), with 0 steps inside
either way (``docs/safe_exploration.md``, "The shield's escape on seed 0").

Two ways to use it, with the same arithmetic:

* :class:`~gpcbf_gym.wrappers.JointVelocityAction` (training): an env wrapper whose action is the
  velocity command; put it outside the :class:`~gpcbf_gym.wrappers.SafetyFilter`.
* :class:`VelocityCommandPolicy` (evaluation): wraps a command policy (an SB3 agent trained with
  that wrapper) into an ordinary torque-level ``predict`` policy for the unwrapped env, so
  ``gpcbf-eval`` and :func:`gpcbf_gym.rollout.rollout` treat it like the baseline.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.agents.episodes import EpisodeSlots
from gpcbf_gym.agents.pid import PIDGains, PIDTracker
from gpcbf_gym.agents.planner import CBFVelocityPlanner, PlannerConfig
from gpcbf_gym.barrier import Sphere
from gpcbf_gym.constraints import ArmConstraints
from gpcbf_gym.envs.observation import ObservationLayout
from gpcbf_gym.robot._validate import as_vector, nonnegative, positive
from gpcbf_gym.robot.arms import robot_spec
from gpcbf_gym.robot.model import RobotModel, ToolKinematics
from gpcbf_gym.robot.points import ControlPoint
from gpcbf_gym.robot.scaling import TorqueScaling
from gpcbf_gym.robot.spec import RobotSpec
from gpcbf_gym.shapes import Obstacle
from gpcbf_gym.types import PolicyPredictor

ESCAPE_DISTANCE = 0.03
"""Default ``VelocityCommandConfig.escape_distance``, m."""

_ESCAPE_DAMPING = 1e-6
"""``lambda`` of the escape's least-norm joint velocity, m^2/rad^2 (``J J^T``'s smallest
eigenvalue was at least 4e-3, median 0.02, at 200 random configurations within about 0.5 rad
of ``HOME_Q``)."""

_TANGENT_SHARE = 0.05
"""Below this share of ``|v|`` the tangential part gives no direction (the world's ``z`` does)."""


@dataclass(frozen=True)
class VelocityCommandConfig:
    """How a normalised velocity command becomes a joint reference.

    Attributes:
        max_speed: joint speed of a command of 1, rad/s (> 0, at most the arm's joint speed
            limits: checked by the tracker, which knows the arm).
        action_repeat: control steps each command is held for (>= 1): at the env's 500 Hz, 10
            gives a 50 Hz agent.
        max_lag: bound on ``|q_ref - q|`` per joint, rad (> 0).
        shield_escape: the velocity shield's escape gain ``kappa`` (module docstring), >= 0;
            0: no escape (the shield's QP on the command itself).
        escape_distance: gap to a sphere's surface within which the escape acts, m (> 0).
        gains: the PID's (None: the arm's defaults, :meth:`PIDGains.for_robot`).
    """

    max_speed: float = 1.0
    action_repeat: int = 10
    max_lag: float = 0.05
    gains: PIDGains | None = None
    shield_escape: float = 0.0
    escape_distance: float = ESCAPE_DISTANCE

    def __post_init__(self) -> None:
        speed = float(self.max_speed)
        if not (np.isfinite(speed) and speed > 0.0):
            raise ValueError(f"max_speed must be a finite speed > 0 rad/s, got {speed}")
        if not (isinstance(self.action_repeat, int | np.integer) and self.action_repeat >= 1):
            raise ValueError(f"action_repeat must be an integer >= 1, got {self.action_repeat}")
        positive("max_lag", self.max_lag)
        nonnegative("shield_escape", self.shield_escape)
        positive("escape_distance", self.escape_distance)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (without the PID gains, which are the defaults unless changed)."""
        values = asdict(self)
        values.pop("gains")
        return values


class VelocityShield:
    """The upper level of the double-level framework for commanded velocities (module
    docstring): the planner's velocity CBF QP (:class:`~gpcbf_gym.agents.CBFVelocityPlanner`).

    Args:
        robot: kinematics (the nominal model's: kinematics are exact).
        obstacles: the obstacles of any shape (replace them per episode with
            :attr:`obstacles`).
        max_speed: box of the QP, rad/s (the command's range).
        alpha: class-K gain of the velocity CBF, 1/s (the planner's default 10).
        points: control points kept out of every sphere (None: the tool point).
        escape: the escape gain ``kappa`` (module docstring), >= 0; 0: none. It steers the
            tool point (the point a command drives), with or without control points.
        escape_distance: gap within which the escape acts, m (> 0).
        constraints: joint limits, a workspace and self-collision pairs for the QP
            (:class:`~gpcbf_gym.constraints.ArmConstraints`, indices into ``points``).

    Attributes:
        last_escaped: whether the last call's escape changed the command.
    """

    def __init__(
        self,
        robot: RobotModel,
        obstacles: Sequence[Obstacle],
        max_speed: float,
        alpha: float = PlannerConfig().alpha,
        points: Sequence[ControlPoint] | None = None,
        escape: float = 0.0,
        escape_distance: float = ESCAPE_DISTANCE,
        constraints: ArmConstraints | None = None,
    ) -> None:
        config = PlannerConfig(alpha=alpha, velocity_limits=(float(max_speed),) * robot.n_joints)
        self.planner = CBFVelocityPlanner(robot, obstacles, config, points, constraints)
        self.escape = nonnegative("escape", escape)
        self.escape_distance = positive("escape_distance", escape_distance)
        self.last_escaped = False

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The spheres the reference must stay out of."""
        return self.planner.obstacles

    @obstacles.setter
    def obstacles(self, spheres: Sequence[Obstacle]) -> None:
        self.planner.obstacles = tuple(spheres)

    def __call__(
        self, q_ref: NDArray[np.float64], qd_command: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], bool]:
        """The safe reference velocity (6,) rad/s at ``q_ref`` (6,) rad and whether the QP was
        feasible (else the planner's relaxed answer)."""
        self.last_escaped = False
        if self.escape == 0.0:
            return self.planner.safe_velocity(q_ref, qd_command)
        # one kinematics pass for the escape and the QP's rows
        kinematics = self.planner.robot.tool_kinematics_at_rest(q_ref)
        escaped = self._escaped(kinematics, qd_command)  # the tracker checked the command
        self.last_escaped = escaped is not None
        command = qd_command if escaped is None else escaped
        return self.planner.safe_velocity(q_ref, command, kinematics)

    def escaped_command(
        self, q_ref: NDArray[np.float64], qd_command: NDArray[np.float64]
    ) -> NDArray[np.float64] | None:
        """The command (6,) rad/s with the escape's tangential tool velocity added (module
        docstring), or None where the escape does not act (every sphere farther than
        ``escape_distance``, or the commanded tool velocity not heading into the near ones).

        Raises:
            ValueError: if ``q_ref`` or ``qd_command`` is not 6 finite numbers.
        """
        qd_command = as_vector("qd_command", qd_command, self.planner.n_joints)
        kinematics = self.planner.robot.tool_kinematics_at_rest(q_ref)
        return self._escaped(kinematics, qd_command)

    def _escaped(
        self, kinematics: ToolKinematics, qd_command: NDArray[np.float64]
    ) -> NDArray[np.float64] | None:
        """:meth:`escaped_command` from the tool's kinematics at ``q_ref`` (zero joint
        speeds) and a checked command."""
        J = kinematics.J
        v = J @ qd_command
        speed = float(np.sqrt(v @ v))
        extra = np.zeros(3)
        for sphere in self.planner.obstacles:
            if not isinstance(sphere, Sphere):  # the escape steers around spheres only
                continue
            offset = kinematics.p - sphere.center_array
            distance = float(np.sqrt(offset @ offset))
            gap = distance - sphere.radius
            if gap >= self.escape_distance or distance == 0.0:
                continue
            n = offset / distance
            v_n = float(v @ n)
            if v_n >= 0.0:
                continue
            extra += (min(1.0, 1.0 - gap / self.escape_distance) * -v_n) * _tangent(
                v, v_n, n, speed
            )
        if not np.any(extra):
            return None
        gram = J @ J.T + _ESCAPE_DAMPING * np.eye(3)
        return np.asarray(qd_command + self.escape * (J.T @ np.linalg.solve(gram, extra)))


def _tangent(
    v: NDArray[np.float64], v_n: float, n: NDArray[np.float64], speed: float
) -> NDArray[np.float64]:
    """The escape's unit tangent (3,) at outward normal ``n`` (3,): along the tangential part of
    ``v`` (3,) if it is at least :data:`_TANGENT_SHARE` of ``speed = |v|``, else along the
    world ``z`` axis's projection on the tangent plane (``x``'s if ``n`` is vertical)."""
    tangential = v - v_n * n
    size = float(np.sqrt(tangential @ tangential))
    if size >= _TANGENT_SHARE * speed and size > 0.0:
        return np.asarray(tangential / size)
    for axis in (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])):
        projected = axis - (axis @ n) * n
        size = float(np.sqrt(projected @ projected))
        if size > 1e-6:
            return np.asarray(projected / size)
    raise AssertionError("unreachable: z and x cannot both be parallel to a unit normal")


class VelocityCommandTracker:
    """Stateful lower level: velocity command -> joint reference -> PID torque.

    Args:
        config: command scaling, hold and lag bound.
        control_dt: control period, s.
        shield: the upper-level velocity CBF (None: the command goes to the PID as is).
        robot: the arm (a spec or a shipped arm's name; default the UR3): its joints, speed
            limits, default PID gains and torque scaling.

    Raises:
        ValueError: if ``config.max_speed`` exceeds the arm's slowest joint's speed limit, or
            the gains are for another number of joints.

    Attributes:
        last_correction: ``max |qd_ref - c max_speed|`` of the last step, rad/s (0 unshielded).
        last_correction_norm: ``||qd_ref - c max_speed||_2`` of the last step, rad/s.
        last_reference: the last step's reference velocity ``qd_ref`` (6,), rad/s (after the
            shield).
        last_feasible: whether the shield's QP was feasible at the last step.
    """

    def __init__(
        self,
        config: VelocityCommandConfig,
        control_dt: float,
        shield: VelocityShield | None = None,
        robot: RobotSpec | str = "ur3",
    ) -> None:
        arm = robot_spec(robot)
        slowest = float(arm.velocity_limit_array.min())
        if config.max_speed > slowest:
            raise ValueError(
                f"max_speed must be at most {slowest:.3f} rad/s (the {arm.name}'s slowest "
                f"joint), got {config.max_speed}"
            )
        gains = config.gains if config.gains is not None else PIDGains.for_robot(arm)
        if gains.n_joints != arm.n_joints:
            raise ValueError(f"gains have {gains.n_joints} joints, {arm.name} {arm.n_joints}")
        self.config = config
        self.arm = arm
        self.n_joints = arm.n_joints
        self.pid = PIDTracker(gains, control_dt)
        self.layout = ObservationLayout(robot=arm)
        self.torque_scaling = TorqueScaling.of(arm)
        self.q_ref = np.zeros(self.n_joints)
        self.shield = shield
        self.last_correction = 0.0
        self.last_correction_norm = 0.0
        self.last_reference = np.zeros(self.n_joints)
        self.last_feasible = True

    def reset(self, q: ArrayLike) -> None:
        """Start an episode at configuration ``q`` (n,) rad: the reference starts there."""
        self.q_ref = as_vector("q", q, self.n_joints).copy()
        self.pid.reset()

    def torque(self, q: ArrayLike, qd: ArrayLike, command: ArrayLike) -> NDArray[np.float64]:
        """PID torque (n,) Nm for state ``(q, qd)`` under normalised ``command`` (n,).

        The command is clipped to ``[-1, 1]``; a non-finite one raises ``ValueError``.
        """
        q = as_vector("q", q, self.n_joints)
        c = np.clip(as_vector("command", command, self.n_joints), -1.0, 1.0)
        qd_ref = c * self.config.max_speed
        if self.shield is not None:
            commanded = qd_ref
            qd_ref, self.last_feasible = self.shield(self.q_ref, commanded)
            change = qd_ref - commanded
            self.last_correction = float(np.max(np.abs(change)))
            self.last_correction_norm = float(np.sqrt(change @ change))
        self.last_reference = qd_ref
        lag = self.config.max_lag
        self.q_ref = np.clip(self.q_ref + qd_ref * self.pid.dt, q - lag, q + lag)
        return self.pid.torque(q, qd, self.q_ref, qd_ref)

    def action(self, observation: ArrayLike, command: ArrayLike) -> NDArray[np.float32]:
        """The env's normalised torque action (n,) for an observation starting ``[q, qd]``."""
        obs = np.asarray(observation, dtype=np.float64)
        u = self.torque(obs[self.layout.q], obs[self.layout.qd], command)
        return self.torque_scaling.action(u)


@dataclass
class _Slot:
    tracker: VelocityCommandTracker
    command: NDArray[np.float64]
    step: int = 0


class VelocityCommandPolicy:
    """A torque-level ``predict`` policy from a velocity-command policy.

    Every ``action_repeat`` calls it asks ``commander`` for a new command from the observation
    (22,) and in between tracks the held command, returning normalised torque actions for the
    unwrapped env, exactly the actions :class:`~gpcbf_gym.wrappers.JointVelocityAction` sends.
    Episodes start as for every stateful policy here (:mod:`~gpcbf_gym.agents.episodes`): on
    the first call, ``episode_start=True`` or after :meth:`reset`; otherwise they continue.

    Args:
        commander: policy whose actions are normalised velocity commands (6,).
        config: the command interface it was trained with.
        control_dt: the env's control period, s.
        shield: pass each command through the upper-level velocity CBF (:class:`VelocityShield`,
            the obstacle read from each episode's first observation), as the training wrapper
            did when it had a filter inside.
        layout: the observation's slots (default: the commander's ``observation_space``
            length, else one obstacle slot).
        points: control points the shield keeps out of the obstacles (None: the tool point).
        robot: the arm (a spec or a shipped arm's name; default the UR3).
    """

    def __init__(
        self,
        commander: PolicyPredictor,
        config: VelocityCommandConfig,
        control_dt: float,
        shield: bool = False,
        layout: ObservationLayout | None = None,
        points: Sequence[ControlPoint] | None = None,
        robot: RobotSpec | str = "ur3",
    ) -> None:
        self.arm = robot_spec(robot)
        self.commander = commander
        self.points = None if points is None else tuple(points)
        self.config = config
        self.control_dt = float(control_dt)
        self.shield = bool(shield)
        if config.shield_escape > 0.0 and not self.shield:
            raise ValueError(
                "config.shield_escape > 0 needs shield=True (the escape is the shield's)"
            )
        if layout is None:
            space = getattr(commander, "observation_space", None)
            shape = getattr(space, "shape", None)
            arm = self.arm
            layout = (
                ObservationLayout.for_size(shape[0], arm) if shape else ObservationLayout(robot=arm)
            )
        self.layout = layout
        self._robot = RobotModel(self.arm) if self.shield else None
        self._slots = EpisodeSlots(self._start_episode, layout.size)

    def reset(self) -> None:
        """Forget the current episodes: the next call starts new ones."""
        self._slots.reset()

    def _start_episode(self, observation: NDArray[np.float64]) -> _Slot:
        shield = None
        if self._robot is not None:
            obstacles = self.layout.obstacles(observation)
            shield = VelocityShield(
                self._robot,
                obstacles,
                self.config.max_speed,
                points=self.points,
                escape=self.config.shield_escape,
                escape_distance=self.config.escape_distance,
            )
        tracker = VelocityCommandTracker(self.config, self.control_dt, shield, self.arm)
        tracker.reset(observation[self.layout.q])
        return _Slot(tracker, np.zeros(self.arm.n_joints))

    def predict(
        self,
        observation: NDArray[np.floating[Any]],
        state: Any = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Normalised torque action(s) for one observation (22,) or a batch (n, 22)."""
        batch, batched = self._slots.batch(observation)
        slots = self._slots.slots(batch, episode_start)
        n = self.arm.n_joints
        actions = np.empty((len(batch), n), dtype=np.float32)
        for i, (slot, row) in enumerate(zip(slots, batch, strict=True)):
            if slot.step % self.config.action_repeat == 0:
                command, _ = self.commander.predict(
                    row.astype(np.float32), deterministic=deterministic
                )
                slot.command = np.asarray(command, dtype=np.float64).reshape(n)
            actions[i] = slot.tracker.action(row, slot.command)
            slot.step += 1
        return (actions if batched else actions[0]), state
