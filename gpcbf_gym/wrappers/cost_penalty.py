"""``CostPenalty``: the reward-shaping baseline of safe RL, a penalty on every unsafe step.

The unfiltered learner of the Reach task is free to go through the obstacle, so comparing a
learner behind the safety filter with it compares a constrained task with an unconstrained one.
The simplest reference for the constrained task, the fixed-penalty reward shaping that safe-RL
benchmarks set their Lagrangian and constrained methods against, is the same learner told the
cost in its reward::

    env = CostPenalty(gym.make("gpcbf_gym/UR3ObstacleReach-v0"), penalty=1.0)

Every step's reward becomes ``reward - penalty * info["cost"]`` (the env's cost is 1 when the
tool or a control point's ball is inside an obstacle, else 0), and ``info["cost_penalty"]`` is
what was subtracted. Wrap it around the torque-level env, inside a
:class:`~gpcbf_gym.wrappers.JointVelocityAction`, so the penalty counts control steps (the
Reach reward is ``-distance`` in m per control step: a penalty of 1 makes a step inside cost as
much as a step 1 m from the goal). It only changes the reward: the learner may still enter.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

from gpcbf_gym.robot._validate import nonnegative


class CostPenalty(gym.Wrapper[Any, Any, Any, Any]):
    """Subtract ``penalty * info["cost"]`` from every step's reward.

    Args:
        env: an env whose ``step`` reports ``info["cost"]`` (a UR3 obstacle env, possibly
            wrapped by a safety filter).
        penalty: reward subtracted per unit of cost, >= 0 (per control step inside an obstacle).

    Raises:
        ValueError: a negative or non-finite ``penalty``.
    """

    def __init__(self, env: gym.Env[Any, Any], penalty: float) -> None:
        super().__init__(env)
        self.penalty = nonnegative("penalty", penalty)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and charge its cost.

        Raises:
            KeyError: if the env's ``info`` has no ``"cost"`` (the penalty would silently be 0).
        """
        observation, reward, terminated, truncated, info = self.env.step(action)
        if "cost" not in info:
            raise KeyError("CostPenalty needs an env that reports info['cost']")
        charged = self.penalty * float(info["cost"])
        info["cost_penalty"] = charged
        return observation, float(reward) - charged, terminated, truncated, info
