"""One GP product for the filters of a vector env: the same answers, the rows computed once."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import AffineGPFitConfig, collect, fit_affine_uncertainty
from gpcbf_gym.safety import FilterConfig
from gpcbf_gym.wrappers import SafetyFilter
from gpcbf_gym.wrappers.vec_prefetch import VecPrefetchPosterior, prefetch_posteriors


@pytest.fixture(scope="module")
def model():  # type: ignore[no-untyped-def]
    env = ArmObstacleEnv(task="track", episode_s=0.6)
    data = collect(env, PlannerPIDPolicy.from_env(env), episodes=1, stride=3, seed=0)
    env.close()
    return fit_affine_uncertainty(data, AffineGPFitConfig(n_max=80, n_hyper=80, iterations=5))


def test_prefetched_rows_equal_the_one_state_rows(model) -> None:  # type: ignore[no-untyped-def]
    gp = model.gp
    rng = np.random.default_rng(0)
    states = np.hstack([rng.uniform(-1, 1, (5, 6)), rng.uniform(-0.5, 0.5, (5, 6))])
    alone = [tuple(np.copy(a) for a in gp.training_rows(x)) for x in states]
    gp.prefetch_rows(states)
    for x, want in zip(states, alone, strict=True):
        got = gp.training_rows(x)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-13)
    gp.training_rows(states[0] + 1.0)  # a state besides them keeps the prefetched ones
    assert gp.training_rows(states[4]) is gp.training_rows(states[4])
    with pytest.raises(ValueError, match="states"):
        gp.prefetch_rows(states[:, :6])


def _venv(model, n: int, prefetch: bool):  # type: ignore[no-untyped-def]
    def make():  # type: ignore[no-untyped-def]
        return SafetyFilter(ArmObstacleEnv(task="reach", episode_s=0.2), "gp", model)

    venv = DummyVecEnv([make] * n)
    return VecPrefetchPosterior(venv) if prefetch else venv


def test_vec_env_with_prefetch_steps_like_without(model) -> None:  # type: ignore[no-untyped-def]
    plain, fetched = _venv(model, 3, False), _venv(model, 3, True)
    for venv in (plain, fetched):
        venv.seed(4)
    first, second = plain.reset(), fetched.reset()
    np.testing.assert_array_equal(first, second)
    actions = np.random.default_rng(1).uniform(-0.3, 0.3, (20, 3, 6)).astype(np.float32)
    for a in actions:
        o1, _, _, i1 = plain.step(a)
        o2, _, _, i2 = fetched.step(a)
        np.testing.assert_allclose(o1, o2, atol=1e-5)
        for x, y in zip(i1, i2, strict=True):
            np.testing.assert_allclose(x["safety"]["u_safe"], y["safety"]["u_safe"], atol=1e-7)
    assert prefetch_posteriors(fetched.venv.envs) == 3
    assert prefetch_posteriors([ArmObstacleEnv(task="track")]) == 0  # no filter: nothing to do
    with pytest.raises(TypeError, match="DummyVecEnv"):
        VecPrefetchPosterior(object())


def test_anchored_and_screening_filters_are_not_prefetched(model) -> None:  # type: ignore[no-untyped-def]
    from gpcbf_gym.learning import AffineGPUncertainty, AnchoredConfig

    anchored = AffineGPUncertainty(model.gp, approximation=AnchoredConfig())
    envs = [SafetyFilter(ArmObstacleEnv(task="reach", episode_s=0.2), "gp", anchored)] * 2
    for env in envs:
        env.reset(seed=0)
    assert prefetch_posteriors(envs) == 0  # it would be the exact rows' O(N^2), unused
    exact = [SafetyFilter(ArmObstacleEnv(task="reach", episode_s=0.2), "gp", model)] * 2
    for env in exact:
        env.reset(seed=0)
    assert prefetch_posteriors(exact) == 2
    screening = FilterConfig(screen=True)
    screened = [SafetyFilter(ArmObstacleEnv(task="reach"), "gp", model, screening)] * 2
    for env in screened:
        env.reset(seed=0)
    assert prefetch_posteriors(screened) == 0  # its screen needs no rows on most steps
