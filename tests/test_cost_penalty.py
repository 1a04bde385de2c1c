"""``CostPenalty`` (the reward-shaping baseline): the reward drops by the penalty on exactly the
steps inside an obstacle, and ``gpcbf-train --cost-penalty`` charges every held control step."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym.barrier import Sphere
from gpcbf_gym.train import training_env_fn
from gpcbf_gym.train_config import TrainConfig
from gpcbf_gym.wrappers import CostPenalty

TRACK = "gpcbf_gym/UR3ObstacleTrack-v0"


def _start_inside(env: gym.Env[Any, Any]) -> None:
    """Reset ``env`` (seed 0) and put a 5 cm obstacle around the tool's start (cost 1 at once).
    The env refuses such an obstacle through its options (an episode would begin inside), so
    the test sets the task's obstacles directly."""
    env.reset(seed=0)
    base = env.unwrapped
    tool = base.true_model.tool_position(base.robot.state()[0])  # type: ignore[attr-defined]
    base.task.obstacles = (Sphere(tuple(tool), 0.05),)  # type: ignore[attr-defined]


@pytest.mark.parametrize("inside", [False, True])
def test_the_penalty_is_charged_on_the_steps_inside_only(inside: bool) -> None:
    plain, shaped = gym.make(TRACK), CostPenalty(gym.make(TRACK), penalty=2.5)
    for env in (plain, shaped):
        if inside:
            _start_inside(env)
        else:
            env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(5):
        action = rng.uniform(-0.05, 0.05, 6)
        _, reward, *_, info = plain.step(action)
        _, charged, *_, shaped_info = shaped.step(action)
        assert info["cost"] == shaped_info["cost"] == float(inside)
        assert shaped_info["cost_penalty"] == 2.5 * float(inside)
        assert float(charged) == pytest.approx(float(reward) - 2.5 * float(inside), abs=1e-12)


class _NoCost(gym.Env[np.ndarray, np.ndarray]):
    observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return np.zeros(1, dtype=np.float32), 0.0, False, False, {}


def test_bad_penalty_and_an_env_without_cost_are_refused() -> None:
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="penalty"):
            CostPenalty(_NoCost(), bad)
        with pytest.raises(ValueError, match="cost_penalty"):
            TrainConfig(cost_penalty=bad)
    env = CostPenalty(_NoCost(), 1.0)
    env.reset()
    with pytest.raises(KeyError, match="cost"):
        env.step(np.zeros(1))


def test_train_charges_every_held_control_step_inside() -> None:
    """The training env of ``--cost-penalty K``: an agent step's reward is the plain one minus
    ``K`` times the held control steps with cost 1 (the penalty sits inside the velocity
    interface), for an unfiltered learner as for one behind a filter."""
    for filter_mode in ("none", "nominal"):
        plain = TrainConfig(env=TRACK, filter=filter_mode, smoke=True)
        shaped = TrainConfig(env=TRACK, filter=filter_mode, smoke=True, cost_penalty=0.5)
        envs = [training_env_fn(c, None)() for c in (plain, shaped)]
        for env in envs:
            _start_inside(env)
        command = np.full(6, 0.1, dtype=np.float32)
        _, reward, *_, info = envs[0].step(command)
        _, charged, *_, shaped_info = envs[1].step(command)
        assert info["cost_steps"] == shaped_info["cost_steps"] > 0
        assert float(charged) == pytest.approx(float(reward) - 0.5 * info["cost_steps"], abs=1e-9)
