"""Shared fixtures: models are built once per session; environments per test."""

from __future__ import annotations

from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401  (registers the environments)
from gpcbf_gym.robot import RobotModel


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    return RobotModel()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def track_env() -> Iterator[gym.Env]:
    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0")
    yield env
    env.close()


def random_states(rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` random ``(q, qd)`` pairs inside the UR3's joint range, moderate speeds."""
    return [(rng.uniform(-np.pi, np.pi, 6), rng.uniform(-2.0, 2.0, 6)) for _ in range(n)]
