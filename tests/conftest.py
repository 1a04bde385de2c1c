"""Shared fixtures: models are built once per session; environments per test."""

from __future__ import annotations

from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401  (registers the environments)
from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import (
    AffineGPFitConfig,
    AffineGPUncertainty,
    UncertaintyDataset,
    collect,
    fit_affine_uncertainty,
)
from gpcbf_gym.robot import RobotModel


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    return RobotModel()


@pytest.fixture(scope="session")
def payload_env() -> ArmObstacleEnv:
    """A 1 s Track env whose arm carries an unknown 0.3 kg payload, nominal inertia 0.7x."""
    return ArmObstacleEnv(task="track", payload_kg=0.3, mass_scale=0.7, episode_s=1.0)


@pytest.fixture(scope="session")
def payload_data(payload_env: ArmObstacleEnv) -> UncertaintyDataset:
    """One baseline episode of :func:`payload_env`, every fourth step."""
    return collect(
        payload_env, PlannerPIDPolicy.from_env(payload_env), episodes=1, stride=4, seed=0
    )


@pytest.fixture(scope="session")
def payload_affine(payload_data: UncertaintyDataset) -> AffineGPUncertainty:
    """A small affine GP (N = 120, 20 Adam steps) on :func:`payload_data`."""
    return fit_affine_uncertainty(payload_data, AffineGPFitConfig(n_max=120, iterations=20))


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
