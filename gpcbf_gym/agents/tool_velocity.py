"""Tool-velocity commands: the agent asks for a Cartesian tool velocity, not joint speeds.

panda-gym's default (``control_type="ee"``): a reaching policy in the tool's space is close to
``a = k (goal - tool)``, where joint-velocity commands make a learner find the arm's inverse
kinematics too. (Measured here, SAC did not learn Reach better this way:
``docs/safe_exploration.md``, "Tool-velocity commands: not the remedy".) The resolved-rate
map is the :class:`~gpcbf_gym.agents.ResolvedRateCommander`'s, from the observation's ``q``
alone (kinematics are exact, so the nominal model's):

    qd_cmd = J(q)^T (J(q) J(q)^T + lambda^2 I)^-1 (a max_tool_speed)       (damped least squares)

and the joint command ``c = qd_cmd / max_speed`` is scaled down as a whole (not clipped joint by
joint, which would turn it) when its largest entry exceeds 1. The joint command then takes the
path of every velocity command: the upper-level velocity CBF (the double level), the PID, the
torque filter. Nothing here knows of the obstacle.

Shapes: a tool action is (3,) in ``[-1, 1]^3`` (units of ``max_tool_speed``, m/s, in the world
frame); a joint command (6,) in ``[-1, 1]^6`` (units of ``max_speed``, rad/s).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.envs.observation import observation_batch
from gpcbf_gym.robot._validate import as_vector, nonnegative, positive
from gpcbf_gym.robot.model import RobotModel
from gpcbf_gym.types import PolicyPredictor

TOOL_DIM = 3
"""Entries of a tool-velocity action (x, y, z)."""


@dataclass(frozen=True)
class ToolVelocityConfig:
    """How a normalised tool velocity becomes a normalised joint command.

    Attributes:
        max_tool_speed: tool speed of an action entry of 1, m/s (> 0).
        damping: ``lambda`` of the damped least squares, m (>= 0; 0 is the pseudo-inverse
            away from singularities).
    """

    max_tool_speed: float = 0.5
    damping: float = 0.02

    def __post_init__(self) -> None:
        positive("max_tool_speed", self.max_tool_speed, "m/s")
        nonnegative("damping", self.damping, "m")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {k: float(v) for k, v in asdict(self).items()}


def joint_command(
    robot: RobotModel,
    q: ArrayLike,
    tool_action: ArrayLike,
    config: ToolVelocityConfig,
    max_speed: float,
) -> NDArray[np.float64]:
    """Normalised joint command (6,) for a normalised tool velocity ``tool_action`` (3,) at
    configuration ``q`` (6,) rad (module docstring; ``max_speed`` rad/s per command unit).

    The action is clipped to ``[-1, 1]^3``.

    Raises:
        ValueError: a misshapen or non-finite ``q`` or ``tool_action``.
    """
    a = np.clip(as_vector("tool_action", tool_action, TOOL_DIM), -1.0, 1.0)
    J = robot.tool_jacobian(q)
    gram = J @ J.T + config.damping**2 * np.eye(TOOL_DIM)
    qd = J.T @ np.linalg.solve(gram, a * config.max_tool_speed)
    command = qd / float(max_speed)
    largest = float(np.max(np.abs(command)))
    return command / largest if largest > 1.0 else command


class ToolVelocityCommander:
    """A joint-velocity ``predict`` policy from a policy whose actions are tool velocities.

    It turns ``policy``'s (3,) tool actions into the (6,) joint commands
    :class:`~gpcbf_gym.wrappers.JointVelocityAction` and
    :class:`~gpcbf_gym.agents.velocity_command.VelocityCommandPolicy` take, with the same map
    as :class:`~gpcbf_gym.wrappers.ToolVelocityAction` (so a saved tool agent runs as it was
    trained).

    Args:
        policy: ``predict(observation) -> (tool action (3,) or (n, 3), state)``.
        config: the tool interface it was trained with.
        max_speed: joint speed of a joint command of 1, rad/s.
        robot: kinematics (default: the UR3 without payload).
    """

    def __init__(
        self,
        policy: PolicyPredictor,
        config: ToolVelocityConfig,
        max_speed: float,
        robot: RobotModel | None = None,
    ) -> None:
        self.policy = policy
        self.config = config
        self.max_speed = float(max_speed)
        self.robot = robot if robot is not None else RobotModel()
        self.observation_space = getattr(policy, "observation_space", None)

    def predict(
        self,
        observation: NDArray[np.floating[Any]],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Joint command (6,) for one observation (size,), or (n, 6) for a batch (n, size)."""
        batch, layout, batched = observation_batch(observation, self.robot.spec)
        actions, state = self.policy.predict(
            batch.astype(np.float32), state, episode_start, deterministic
        )
        actions = np.asarray(actions, dtype=np.float64).reshape(len(batch), TOOL_DIM)
        commands = np.empty((len(batch), self.robot.n_joints), dtype=np.float32)
        for i, (row, action) in enumerate(zip(batch, actions, strict=True)):
            commands[i] = joint_command(
                self.robot, row[layout.q], action, self.config, self.max_speed
            )
        return (commands if batched else commands[0]), state
