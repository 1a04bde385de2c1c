"""A scripted velocity-command policy: drive the tool straight at the goal.

``ResolvedRateCommander`` is resolved-rate control from the observation alone,
``c = clip(gain J(q)^+ (goal - p), -1, 1)``, with the (exact) kinematics of a
:class:`~gpcbf_gym.robot.RobotModel`. It knows nothing of the obstacle, so it cuts through the
sphere whenever the sphere lies on the way: a reference "agent" for the joint-velocity interface
(:class:`~gpcbf_gym.wrappers.JointVelocityAction`, or wrapped in a
:class:`~gpcbf_gym.agents.velocity_command.VelocityCommandPolicy`) that shows what the filter
must do, with no training.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.envs.observation import observation_batch
from gpcbf_gym.robot._validate import positive
from gpcbf_gym.robot.model import RobotModel


class ResolvedRateCommander:
    """Straight-at-the-goal joint-velocity commands (normalised, (6,)) from an observation (22,).

    Args:
        gain: tool-error gain, 1/s per unit command (with ``max_speed`` 1 rad/s, a command of 1
            is 1 rad/s).
        robot: kinematics (default: the UR3 without payload).
    """

    def __init__(self, gain: float = 8.0, robot: RobotModel | None = None) -> None:
        self.gain = positive("gain", gain)
        self.robot = robot if robot is not None else RobotModel()

    def predict(
        self,
        observation: NDArray[np.floating[Any]],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Command (6,) for one observation (size,), or (n, 6) for a batch (n, size): any
        obstacle slot count (:class:`~gpcbf_gym.envs.observation.ObservationLayout`)."""
        batch, layout, batched = observation_batch(observation, self.robot.spec)
        commands = np.empty((len(batch), self.robot.n_joints), dtype=np.float32)
        for i, row in enumerate(batch):
            jacobian = self.robot.tool_jacobian(row[layout.q])
            command = self.gain * np.linalg.pinv(jacobian) @ (row[layout.target] - row[layout.tool])
            commands[i] = np.clip(command, -1.0, 1.0)
        return (commands if batched else commands[0]), state
