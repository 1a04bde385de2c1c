"""What an off-policy learner sees of the velocity shield: the executed command it can store in
its replay buffer (``--buffer-action executed``) and the reward cost of a correction
(``JointVelocityAction(shield_penalty=...)``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from gpcbf_gym.agents import ResolvedRateCommander
from gpcbf_gym.agents.sb3 import algorithm_class
from gpcbf_gym.agents.velocity_command import VelocityCommandConfig, VelocityCommandPolicy
from gpcbf_gym.train_cli import config_from_argv as train_config_from_argv
from gpcbf_gym.train_config import TrainConfig
from gpcbf_gym.wrappers import JointVelocityAction, SafetyFilter


def _shielded_episode(penalty: float, agent_steps: int) -> list[dict[str, Any]]:
    """``agent_steps`` steps of a commander that cuts through the sphere (Reach seed 4), with
    the tracker's per-control-step reference and correction recorded."""
    env = JointVelocityAction(
        SafetyFilter(gym.make("gpcbf_gym/UR3ObstacleReach-v0"), "oracle"),
        shield_penalty=penalty,
    )
    tracker = env.tracker
    held: list[tuple[np.ndarray, float]] = []
    torque = tracker.torque

    def recording(q: Any, qd: Any, command: Any) -> np.ndarray:
        out = torque(q, qd, command)
        held.append((tracker.last_reference.copy(), tracker.last_correction_norm))
        return out

    tracker.torque = recording  # type: ignore[method-assign]
    observation, _ = env.reset(seed=4)
    commander, steps = ResolvedRateCommander(), []
    for _ in range(agent_steps):
        command, _ = commander.predict(observation)
        held.clear()
        observation, reward, terminated, truncated, info = env.step(command)
        steps.append(
            {
                "command": np.clip(np.asarray(command, dtype=np.float64), -1.0, 1.0),
                "reward": float(reward),
                "executed": info["executed_command"],
                "interventions": info["velocity_shield"]["interventions"],
                "references": np.array([r for r, _ in held]),
                "norms": np.array([n for _, n in held]),
            }
        )
        if terminated or truncated:
            break
    env.close()
    return steps


def test_executed_command_is_the_held_references_mean_and_the_penalty_their_correction() -> None:
    plain = _shielded_episode(0.0, 40)
    penalised = _shielded_episode(0.5, 40)
    speed = 1.0  # VelocityCommandConfig's default max_speed
    assert len(plain) == len(penalised) == 40
    assert sum(s["interventions"] for s in plain) > 0  # the commander meets the shield
    for a, b in zip(plain, penalised, strict=True):
        # the penalty changes the reward only: the same motion
        np.testing.assert_array_equal(a["references"], b["references"])
        expected = np.clip(a["references"].mean(axis=0) / speed, -1.0, 1.0)
        np.testing.assert_allclose(a["executed"], expected, atol=1e-6)
        if a["interventions"] == 0:
            np.testing.assert_allclose(a["executed"], a["command"], atol=1e-6)
            assert b["reward"] == pytest.approx(a["reward"], abs=1e-12)
        else:
            assert b["reward"] == pytest.approx(
                a["reward"] - 0.5 * a["norms"].sum() / speed, abs=1e-9
            )
            assert b["reward"] < a["reward"]
    assert any(np.max(np.abs(s["executed"] - s["command"])) > 0.05 for s in plain)


class _HalvingEnv(gym.Env[np.ndarray, np.ndarray]):
    """Reports half of each action as the executed one and remembers what it received."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)

    def __init__(self) -> None:
        self.received: list[np.ndarray] = []
        self.t = 0

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(3, dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.received.append(np.asarray(action, dtype=np.float64).copy())
        self.t += 1
        observation = np.full(3, 0.1 * (self.t % 5), dtype=np.float32)
        info = {"executed_command": (0.5 * np.asarray(action)).astype(np.float32)}
        return observation, -float(np.sum(action**2)), False, self.t >= 10, info


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_executed_buffer_action_stores_what_the_env_reports(algo: str) -> None:
    env = _HalvingEnv()
    model = algorithm_class(algo, "executed")(
        "MlpPolicy", env, learning_starts=8, batch_size=8, buffer_size=100, seed=0, device="cpu"
    )
    model.learn(total_timesteps=30)
    stored = model.replay_buffer.actions[:30, 0]
    np.testing.assert_allclose(stored, 0.5 * np.array(env.received), atol=1e-6)
    plain = algorithm_class(algo)(
        "MlpPolicy", _HalvingEnv(), learning_starts=8, batch_size=8, buffer_size=100, seed=0
    )
    assert type(plain) is not type(model) and isinstance(model, type(plain))


def test_executed_buffer_action_needs_the_report() -> None:
    class Silent(_HalvingEnv):
        def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
            observation, reward, terminated, truncated, _ = super().step(action)
            return observation, reward, terminated, truncated, {}

    model = algorithm_class("sac", "executed")("MlpPolicy", Silent(), learning_starts=4)
    with pytest.raises(KeyError, match="executed_command"):
        model.learn(total_timesteps=5)


def test_bad_shielded_learning_options_are_rejected() -> None:
    with pytest.raises(ValueError, match="off-policy"):
        algorithm_class("ppo", "executed")
    with pytest.raises(ValueError, match="buffer_action"):
        algorithm_class("sac", "shielded")
    with pytest.raises(ValueError, match="buffer_action 'executed'"):
        TrainConfig(buffer_action="executed")  # no filter: no shield
    with pytest.raises(ValueError, match="buffer_action 'executed'"):
        TrainConfig(buffer_action="executed", filter="oracle", action="torque")
    assert TrainConfig(buffer_action="executed", filter="oracle").shielded
    with pytest.raises(ValueError, match="shield_escape"):
        TrainConfig(shield_escape=-1.0, filter="oracle")
    with pytest.raises(ValueError, match="shield_escape"):
        TrainConfig(shield_escape=1.0)  # no filter: no shield
    with pytest.raises(ValueError, match="shield_escape"):
        TrainConfig(shield_escape=1.0, filter="oracle", action="torque")
    escaping = train_config_from_argv(["--filter", "oracle", "--shield-escape", "0.5"])
    assert escaping.command_config().shield_escape == 0.5  # type: ignore[union-attr]
    assert escaping.as_dict()["shield_escape"] == 0.5
    base = gym.make("gpcbf_gym/UR3ObstacleReach-v0")
    with pytest.raises(ValueError, match="shield_penalty"):
        JointVelocityAction(base, shield_penalty=float("nan"))
    with pytest.raises(ValueError, match="needs the velocity shield"):
        JointVelocityAction(base, shield_penalty=0.1)  # no filter inside: no shield
    with pytest.raises(ValueError, match="shield_escape"):
        JointVelocityAction(base, VelocityCommandConfig(shield_escape=1.0))
    with pytest.raises(ValueError, match="shield_escape"):
        VelocityCommandPolicy(
            ResolvedRateCommander(), VelocityCommandConfig(shield_escape=1.0), 0.002
        )
    base.close()
