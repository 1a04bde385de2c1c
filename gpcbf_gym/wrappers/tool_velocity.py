"""``ToolVelocityAction``: the agent commands the tool's velocity; joint commands follow.

It goes outside a :class:`~gpcbf_gym.wrappers.JointVelocityAction` and maps each normalised
tool velocity (3,) to that wrapper's joint command (6,) with the resolved-rate map of
:mod:`gpcbf_gym.agents.tool_velocity`, at the configuration of the observation the agent acted
on; the command is then held, shielded (the double level), tracked and filtered as every joint
command::

    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0")
    env = ToolVelocityAction(JointVelocityAction(RecordSafetyStats(SafetyFilter(env, "gp", m))))

``info["joint_command"]`` is the joint command (6,) the action became; everything else of
``info`` (costs, both safety levels, ``executed_command`` in joint units) is the inner wrapper's.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from gpcbf_gym.agents.tool_velocity import TOOL_DIM, ToolVelocityConfig, joint_command
from gpcbf_gym.wrappers.joint_velocity import JointVelocityAction
from gpcbf_gym.wrappers.safety_filter import find_wrapper


class ToolVelocityAction(gym.Wrapper[Any, NDArray[np.float32], Any, Any]):
    """Normalised tool velocities in ``[-1, 1]^3`` instead of joint-velocity commands.

    Args:
        env: an env with a :class:`JointVelocityAction` among its wrappers.
        config: tool speed scale and damping.

    Raises:
        TypeError: no :class:`JointVelocityAction` inside ``env``.
    """

    def __init__(self, env: gym.Env[Any, Any], config: ToolVelocityConfig | None = None) -> None:
        super().__init__(env)
        inner = find_wrapper(env, JointVelocityAction)
        if inner is None:
            raise TypeError("ToolVelocityAction goes outside a JointVelocityAction")
        self.config = config if config is not None else ToolVelocityConfig()
        self.max_speed = inner.config.max_speed
        self.robot = env.unwrapped.nominal_model.robot  # type: ignore[attr-defined]
        self._layout = inner.tracker.layout
        self.action_space = spaces.Box(-1.0, 1.0, shape=(TOOL_DIM,), dtype=np.float32)
        self._q: NDArray[np.float64] | None = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(**kwargs)
        self._q = np.asarray(observation, dtype=np.float64)[self._layout.q]
        return observation, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._q is None:
            raise RuntimeError("call reset() before step()")
        tool = np.asarray(action, dtype=np.float64)
        if tool.shape != (TOOL_DIM,) or not np.all(np.isfinite(tool)):
            raise ValueError(f"action must be 3 finite numbers, got {action!r}")
        # float32, as ToolVelocityCommander hands it on: a saved agent replays these commands
        command = joint_command(self.robot, self._q, tool, self.config, self.max_speed).astype(
            np.float32
        )
        observation, reward, terminated, truncated, info = self.env.step(command)
        self._q = np.asarray(observation, dtype=np.float64)[self._layout.q]
        return observation, reward, terminated, truncated, {**info, "joint_command": command}
