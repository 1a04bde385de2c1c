"""A check shared by the action-interface tests: a loaded agent replays its training stack."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from gpcbf_gym.rollout import rollout
from gpcbf_gym.types import PolicyPredictor


def assert_replays(
    wrapped: gym.Env[Any, Any],
    agent: PolicyPredictor,
    make: Callable[[], gym.Env[Any, Any]],
    policy: PolicyPredictor,
    seed: int,
    action_repeat: int,
) -> None:
    """``policy`` (the torque-level replay of ``agent``, e.g. from ``load_controller``) on
    ``make()`` reaches, bit for bit, the states the training stack ``wrapped`` reached with
    ``agent``'s deterministic actions at the end of each held agent step."""
    observation, _ = wrapped.reset(seed=seed)
    states, done = [], False
    while not done:
        action, _ = agent.predict(observation, deterministic=True)
        observation, _, terminated, truncated, _ = wrapped.step(action)
        states.append(wrapped.unwrapped.state)  # type: ignore[attr-defined]
        done = terminated or truncated
    trajectory = rollout(make(), policy, seed=seed)
    ends = np.minimum(np.arange(1, len(states) + 1) * action_repeat, len(trajectory.x)) - 1
    np.testing.assert_array_equal(trajectory.x[ends], np.array(states))
