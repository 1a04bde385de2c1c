"""Guided warm-up (``gpcbf-train --guide-steps N``): an off-policy learner's first N agent steps
are the guide's, stored in its replay buffer as its own; from step N it acts alone."""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from gpcbf_gym.agents import ResolvedRateCommander
from gpcbf_gym.agents.sb3 import algorithm_class, load_agent
from gpcbf_gym.train import main
from gpcbf_gym.train_config import TrainConfig


class _CountingEnv(gym.Env[np.ndarray, np.ndarray]):
    """Observation ``[t/10, 0, 0]`` within an episode of 10 steps; remembers every action."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)

    def __init__(self) -> None:
        self.received: list[np.ndarray] = []
        self.t = 0

    def _observation(self) -> np.ndarray:
        return np.array([0.1 * self.t, 0.0, 0.0], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._observation(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.received.append(np.asarray(action, dtype=np.float64).copy())
        self.t += 1
        return self._observation(), -float(np.sum(action**2)), False, self.t >= 10, {}


class _Guide:
    """Commands ``0.9 - 2 x_0`` on every joint (0.9 at an episode's start), saturating at -1."""

    def __init__(self) -> None:
        self.calls = 0

    def predict(self, observation: Any, state: Any = None, **_: Any) -> tuple[np.ndarray, Any]:
        self.calls += 1
        x = np.asarray(observation)[:, :1]
        return np.repeat(0.9 - 2.0 * x, 6, axis=1), state


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_the_guide_takes_the_first_steps_and_the_buffer_keeps_them(algo: str) -> None:
    env, guide = _CountingEnv(), _Guide()
    model = algorithm_class(algo, guided=True)(
        "MlpPolicy", env, learning_starts=8, batch_size=8, buffer_size=100, seed=0, device="cpu"
    )
    model.set_guide(guide, 25)
    model.learn(total_timesteps=40)
    received = np.array(env.received)
    expected = np.clip(0.9 - 2.0 * 0.1 * (np.arange(25) % 10), -1.0, 1.0)
    np.testing.assert_allclose(received[:25], np.repeat(expected[:, None], 6, axis=1), atol=1e-6)
    assert guide.calls == 25 and not model.guiding
    # stored as the learner's own actions, what the env received
    np.testing.assert_allclose(model.replay_buffer.actions[:40, 0], received, atol=1e-6)
    # from step 25 the learner acts (its actions are not the guide's rule)
    later = np.repeat(np.clip(0.9 - 2.0 * 0.1 * (np.arange(25, 40) % 10), -1, 1)[:, None], 6, 1)
    assert np.max(np.abs(received[25:] - later)) > 0.05


def test_jump_start_hands_each_episode_over_ever_earlier() -> None:
    """``horizon = H``: at agent step ``t`` the guide takes the first ``ceil(H (1 - t / N))``
    steps of each episode (10-step episodes here), the learner the rest; after ``N`` none."""
    env, guide = _CountingEnv(), _Guide()
    model = algorithm_class("sac", guided=True)(
        "MlpPolicy", env, learning_starts=8, batch_size=8, buffer_size=200, seed=0, device="cpu"
    )
    model.set_guide(guide, 40, horizon=10)
    model.learn(total_timesteps=60)
    received = np.array(env.received)[:, 0]
    t = np.arange(60)
    rule = np.clip(0.9 - 2.0 * 0.1 * (t % 10), -1.0, 1.0)
    by_guide = np.isclose(received, rule, atol=1e-6)
    expected = (t < 40) & (t % 10 < np.ceil(10 * (1 - t / 40) - 1e-9))
    np.testing.assert_array_equal(by_guide, expected)
    # the first episode nearly all guided, the handover ever earlier, none near the end
    assert expected[:8].all() and not expected[35:].any() and 0 < expected[10:30].sum() < 16
    assert guide.calls == int(expected.sum())
    np.testing.assert_allclose(model.replay_buffer.actions[:60, 0, 0], received, atol=1e-6)


def test_without_a_guide_it_is_the_algorithm(tmp_path: Path) -> None:
    """No guide set: the uniform random warm-up (the same actions as the plain class with the
    same seed); a saved guided agent loads with the plain class, without its guide."""
    plain_env, guided_env = _CountingEnv(), _CountingEnv()
    kwargs: dict[str, Any] = {"learning_starts": 8, "batch_size": 8, "buffer_size": 100}
    algorithm_class("sac")("MlpPolicy", plain_env, seed=3, **kwargs).learn(12)
    guided = algorithm_class("sac", guided=True)("MlpPolicy", guided_env, seed=3, **kwargs)
    guided.learn(12)
    np.testing.assert_allclose(np.array(guided_env.received), np.array(plain_env.received))

    guided.set_guide(_Guide(), 20)
    guided.save(tmp_path / "guided.zip")
    loaded = algorithm_class("sac").load(tmp_path / "guided.zip", device="cpu")
    assert type(loaded).__name__ == "SAC" and "guide" not in vars(loaded)
    action, _ = loaded.predict(np.zeros(3, dtype=np.float32), deterministic=True)
    assert action.shape == (6,)


def test_bad_guides_and_guided_options_are_rejected() -> None:
    model = algorithm_class("sac", guided=True)("MlpPolicy", _CountingEnv(), learning_starts=4)
    for steps in (-1, 2.5, True):
        with pytest.raises(ValueError, match="guide steps"):
            model.set_guide(_Guide(), steps)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="guide horizon"):
            model.set_guide(_Guide(), 10, horizon=steps)  # type: ignore[arg-type]

    class Wrong(_Guide):
        def predict(self, observation: Any, state: Any = None, **_: Any) -> Any:
            return np.full((1, 6), np.nan), state

    model.set_guide(Wrong(), 10)
    with pytest.raises(ValueError, match="finite actions"):
        model.learn(total_timesteps=5)
    with pytest.raises(ValueError, match="guided warm-up needs an off-policy"):
        algorithm_class("ppo", guided=True)
    for bad in (
        {"guide_steps": -1},
        {"guide_steps": 10, "algo": "ppo"},
        {"guide_steps": 10, "action": "torque"},
        {"guide_steps": 10, "action": "tool"},
        {"guide_steps": 10, "trained_agent": Path("run/model.zip")},
        {"guide_horizon": 5},
        {"guide_steps": 10, "guide_horizon": -1},
    ):
        with pytest.raises(ValueError, match=r"guide_(steps|horizon)"):
            TrainConfig(**bad)


def test_gpcbf_train_guides_behind_the_filter(tmp_path: Path) -> None:
    """``--guide-steps``: the replay buffer's first actions are the resolved-rate commander's
    on the observations stored with them; run.json records the guide; the filter kept the
    guided episodes out of the sphere."""
    out = tmp_path / "guided"
    argv = ["--smoke", "--filter", "oracle", "--timesteps", "60", "--guide-steps", "40"]
    assert main([*argv, "--save-replay-buffer", "--out", str(out)]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["guide"] == {
        "policy": "ResolvedRateCommander",
        "gain": 8.0,
        "steps": 40,
        "horizon": 0,
    }
    assert run["config"]["guide_steps"] == 40 and run["training"]["cost_steps"] == 0
    with (out / "replay_buffer.pkl").open("rb") as handle:
        buffer = pickle.load(handle)
    observations, actions = buffer.observations[:60, 0], buffer.actions[:60, 0]
    commands, _ = ResolvedRateCommander().predict(observations[:40])
    np.testing.assert_allclose(actions[:40], commands, atol=1e-5)
    learner, _ = ResolvedRateCommander().predict(observations[40:])
    assert np.max(np.abs(actions[40:] - learner)) > 0.05
    assert load_agent(out / "model.zip").num_timesteps == 60
    # guided warm-up refused: on-policy, another interface, a continued agent
    assert main(["--smoke", "--algo", "ppo", "--guide-steps", "5", "--out", str(out)]) == 2
    assert main(["--smoke", "--action", "torque", "--guide-steps", "5", "--out", str(out)]) == 2
    more = ["--trained-agent", str(out / "model.zip"), "--out", str(tmp_path / "more")]
    assert main(["--smoke", "--guide-steps", "5", *more]) == 2
