"""``ResidualAction``: the agent's action corrects a scripted base controller's joint command.

It goes outside a :class:`~gpcbf_gym.wrappers.JointVelocityAction` and turns each residual
action (6,) into that wrapper's joint command with
:meth:`gpcbf_gym.agents.residual.ResidualConfig.command`, the base acting on the observation
the agent acted on (:mod:`gpcbf_gym.agents.residual`); the command is then held, shielded
(the double level), tracked and filtered as every joint command::

    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0")
    env = ResidualAction(JointVelocityAction(RecordSafetyStats(SafetyFilter(env, "gp", m))))

``info["base_command"]`` is the base's command (6,), ``info["residual_weight"]`` the goal
gate's weight ``w(o)`` of this step (1 without a gate) and ``info["joint_command"]`` the
command (6,) the action became; everything else of ``info`` is the inner wrapper's.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from gpcbf_gym.agents.residual import ResidualConfig
from gpcbf_gym.types import PolicyPredictor
from gpcbf_gym.wrappers.joint_velocity import JointVelocityAction
from gpcbf_gym.wrappers.safety_filter import find_wrapper


class ResidualAction(gym.Wrapper[Any, NDArray[np.float32], Any, Any]):
    """Residual joint-velocity commands in ``[-1, 1]^6`` on top of a base controller.

    Args:
        env: an env with a :class:`JointVelocityAction` among its wrappers.
        config: residual scale and the base's gain.
        base: the base controller (default: ``config.base()``, the resolved-rate commander).

    Raises:
        TypeError: no :class:`JointVelocityAction` inside ``env``.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        config: ResidualConfig | None = None,
        base: PolicyPredictor | None = None,
    ) -> None:
        super().__init__(env)
        inner = find_wrapper(env, JointVelocityAction)
        if inner is None:
            raise TypeError("ResidualAction goes outside a JointVelocityAction")
        self.config = config if config is not None else ResidualConfig()
        self.arm = inner.tracker.arm
        self.n_joints = self.arm.n_joints
        self.base = base if base is not None else self.config.base(self.arm)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.n_joints,), dtype=np.float32)
        self._observation: NDArray[np.float32] | None = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(**kwargs)
        self._observation = np.asarray(observation, dtype=np.float32)
        return observation, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._observation is None:
            raise RuntimeError("call reset() before step()")
        residual = np.asarray(action, dtype=np.float64)
        if residual.shape != (self.n_joints,) or not np.all(np.isfinite(residual)):
            raise ValueError(f"action must be {self.n_joints} finite numbers, got {action!r}")
        # the base sees the observation as the agent does (float32, as the env returns it)
        base, _ = self.base.predict(self._observation)
        base = np.asarray(base, dtype=np.float32).reshape(self.n_joints)
        command, weight = self.config.command(self._observation, base, residual, self.arm)
        observation, reward, terminated, truncated, info = self.env.step(command)
        self._observation = np.asarray(observation, dtype=np.float32)
        extra = {"base_command": base, "joint_command": command, "residual_weight": float(weight)}
        return observation, reward, terminated, truncated, {**info, **extra}
