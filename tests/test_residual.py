"""Residual policies (``gpcbf-train --residual-scale S``): the agent's action corrects the
scripted commander's joint command, ``clip(base(o) + S clip(a), -1, 1)``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym.agents import ResolvedRateCommander
from gpcbf_gym.agents.residual import (
    ResidualCommander,
    ResidualConfig,
    residual_command,
    residual_weight,
)
from gpcbf_gym.agents.sb3 import load_controller
from gpcbf_gym.agents.velocity_command import VelocityCommandConfig, VelocityCommandPolicy
from gpcbf_gym.envs.observation import ObservationLayout
from gpcbf_gym.train import main, make_env_fn
from gpcbf_gym.train_config import TrainConfig
from gpcbf_gym.wrappers import JointVelocityAction, RecordSafetyStats, SafetyFilter
from gpcbf_gym.wrappers.residual_action import ResidualAction
from tests.replay import assert_replays


class _Fixed:
    """The same residual for every observation."""

    def __init__(self, residual: list[float]) -> None:
        self.residual = np.asarray(residual, dtype=np.float32)

    def predict(self, observation: Any, state: Any = None, *_: Any, **__: Any) -> Any:
        rows = np.atleast_2d(observation)
        out = np.tile(self.residual, (len(rows), 1))
        return (out if np.ndim(observation) == 2 else out[0]), state


def test_the_command_is_the_clipped_sum() -> None:
    base = np.array([0.2, -0.9, 0.5, 1.0, 0.0, -0.3])
    np.testing.assert_array_equal(residual_command(base, np.zeros(6), 0.5), base.astype("f4"))
    # the residual is clipped to [-1, 1] before scaling, the sum to [-1, 1]
    residual = np.array([1.0, -3.0, 0.2, 0.5, -1.0, 0.0])
    expected = [0.7, -1.0, 0.6, 1.0, -0.5, -0.3]
    np.testing.assert_allclose(residual_command(base, residual, 0.5), expected, atol=1e-7)
    for bad in (np.zeros(5), np.array([np.nan, 0, 0, 0, 0, 0])):
        with pytest.raises(ValueError):
            residual_command(base, bad, 0.5)
    with pytest.raises(ValueError, match="finite"):
        residual_command(base, residual, float("nan"))
    for kwargs in (
        {"scale": 0.0},
        {"scale": float("inf")},
        {"base_gain": -1.0},
        {"gate": -0.1},
        {"gate": float("nan")},
    ):
        with pytest.raises(ValueError):
            ResidualConfig(**kwargs)
    # a scale per command (a gated residual's scale * w(o))
    pair = np.stack([base, base])
    np.testing.assert_allclose(
        residual_command(pair, np.stack([residual, residual]), np.array([0.5, 0.0])),
        np.stack([expected, np.clip(base, -1, 1)]),
        atol=1e-7,
    )


def test_the_goal_gate_fades_the_residual_with_the_distance_to_the_goal() -> None:
    layout = ObservationLayout()
    observations = np.zeros((4, layout.size))
    observations[:, layout.target] = [0.3, 0.1, 0.2]
    observations[:, layout.tool] = observations[:, layout.target]
    observations[:, layout.tool.start] += [0.0, 0.05, 0.1, 0.4]  # distances to the goal, m
    np.testing.assert_allclose(residual_weight(observations, 0.1), [0.0, 0.5, 1.0, 1.0])
    np.testing.assert_array_equal(residual_weight(observations, 0.0), np.ones(4))
    assert residual_weight(observations[1], 0.1).shape == ()
    assert float(residual_weight(observations[1], 0.2)) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="gate"):
        residual_weight(observations, -1.0)
    with pytest.raises(ValueError, match="finite"):
        residual_weight(np.full(layout.size, np.nan), 0.1)
    assert "gate" not in ResidualConfig().as_dict()
    assert ResidualConfig(gate=0.1).as_dict()["gate"] == 0.1


def test_a_gated_residual_cannot_hold_the_tool_off_the_goal() -> None:
    """A constant residual at full scale 0.5 holds the commander 3 cm off the goal (outside the
    task's 2 cm); gated at 0.1 m (the radius the module docstring argues for) the commander
    settles on it."""
    ends, weights = {}, {}
    for gate in (0.0, 0.1):
        env = ResidualAction(
            JointVelocityAction(gym.make("gpcbf_gym/UR3ObstacleReach-v0")),
            ResidualConfig(scale=0.5, gate=gate),
        )
        observation, _ = env.reset(seed=2)
        done = False
        while not done:
            observation, _, terminated, truncated, info = env.step(
                np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
            )
            done = terminated or truncated
        weights[gate] = info["residual_weight"]
        layout = ObservationLayout()
        ends[gate] = float(np.linalg.norm(observation[layout.target] - observation[layout.tool]))
        env.close()
    assert ends[0.0] > 0.02, ends  # outside the task's 2 cm
    assert ends[0.1] < 0.005, ends
    assert weights[0.0] == 1.0 and weights[0.1] < 0.05, weights


def test_the_wrapper_adds_the_residual_to_the_commanders_command() -> None:
    """``info["base_command"]`` is the commander's command at the observation the agent acted
    on and ``info["joint_command"]`` the clipped sum; a zero residual drives the arm exactly as
    the commander does through the bare joint-velocity interface, to the goal and with the
    double level keeping the tool out."""
    make = lambda: JointVelocityAction(  # noqa: E731
        RecordSafetyStats(SafetyFilter(gym.make("gpcbf_gym/UR3ObstacleReach-v0"), "oracle"))
    )
    env = ResidualAction(make(), ResidualConfig(scale=0.5))
    assert env.action_space.shape == (6,)
    commander = ResolvedRateCommander()
    residual = np.array([0.4, -0.4, 0.0, 0.2, 0.0, 1.0], dtype=np.float32)
    observation, _ = env.reset(seed=4)
    for _ in range(5):
        base, _ = commander.predict(observation)
        observation, _, _, _, info = env.step(residual)
        np.testing.assert_array_equal(info["base_command"], base)
        np.testing.assert_array_equal(info["joint_command"], residual_command(base, residual, 0.5))
        assert info["residual_weight"] == 1.0

    plain = make()
    states: dict[str, list[np.ndarray]] = {"residual": [], "plain": []}
    for name, wrapped in (("residual", env), ("plain", plain)):
        observation, _ = wrapped.reset(seed=4)
        done, inside = False, 0
        while not done:
            action = np.zeros(6) if name == "residual" else commander.predict(observation)[0]
            observation, _, terminated, truncated, info = wrapped.step(action)
            states[name].append(np.asarray(observation))
            inside += info["cost_steps"]
            done = terminated or truncated
        assert inside == 0 and info["is_success"]
    np.testing.assert_array_equal(np.array(states["residual"]), np.array(states["plain"]))
    env.close()
    plain.close()


def test_bad_actions_and_a_missing_interface_raise() -> None:
    with pytest.raises(TypeError, match="JointVelocityAction"):
        ResidualAction(gym.make("gpcbf_gym/UR3ObstacleReach-v0"))
    env = ResidualAction(JointVelocityAction(gym.make("gpcbf_gym/UR3ObstacleReach-v0")))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(6))
    env.reset(seed=0)
    for bad in (np.zeros(3), np.array([0, 0, np.inf, 0, 0, 0])):
        with pytest.raises(ValueError, match="6 finite"):
            env.step(bad)
    env.close()


def test_the_commander_replays_single_and_batched_observations() -> None:
    env = ResidualAction(JointVelocityAction(gym.make("gpcbf_gym/UR3ObstacleReach-v0")))
    first, _ = env.reset(seed=1)
    second, _, _, _, _ = env.step(np.zeros(6))
    policy = ResidualCommander(_Fixed([1.0, 0.0, -1.0, 0.5, 0.0, 0.0]), ResidualConfig(0.25))
    batch, _ = policy.predict(np.stack([first, second]))
    for row, observation in zip(batch, (first, second), strict=True):
        single, _ = policy.predict(observation)
        base, _ = ResolvedRateCommander().predict(observation)
        np.testing.assert_array_equal(single, row)
        np.testing.assert_array_equal(
            single, residual_command(base, [1.0, 0.0, -1.0, 0.5, 0.0, 0.0], 0.25)
        )
    env.close()


@pytest.mark.parametrize("gate", [0.0, 1.0])
def test_a_saved_residual_agent_replays_the_training_wrappers(tmp_path: Path, gate: float) -> None:
    """``load_controller`` of a residual agent (run.json ``residual``) gives the states the
    training stack reached, on the bare env behind the same filter (single level: with the
    velocity shield the states part in the last float32 digit, as for plain joint commands,
    because the loaded policy's shield reads the sphere from the float32 observation and the
    training wrapper's from the scene)."""
    from stable_baselines3 import SAC

    make = lambda: SafetyFilter(  # noqa: E731
        gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.2), "nominal"
    )
    residual = ResidualConfig(scale=0.7, gate=gate)
    command = VelocityCommandConfig(action_repeat=5)
    inner = JointVelocityAction(RecordSafetyStats(make()), command, velocity_shield=False)
    wrapped = ResidualAction(inner, residual)
    model = SAC("MlpPolicy", wrapped, learning_starts=0, buffer_size=100, device="cpu", seed=0)
    model.save(tmp_path / "model.zip")
    record = {
        "algo": "sac",
        "action": "velocity",
        "command": command.as_dict(),
        "residual": residual.as_dict(),
        "velocity_shield": False,
    }
    (tmp_path / "run.json").write_text(json.dumps(record))
    policy = load_controller(tmp_path / "model.zip", 0.002)
    assert isinstance(policy, VelocityCommandPolicy)
    assert isinstance(policy.commander, ResidualCommander)

    assert_replays(wrapped, model, make, policy, seed=3, action_repeat=5)

    for bad in ({"base": "Other", "scale": 0.5}, {"base": "ResolvedRateCommander", "x": 1}):
        (tmp_path / "run.json").write_text(json.dumps({**record, "residual": bad}))
        with pytest.raises(ValueError, match="residual"):
            load_controller(tmp_path / "model.zip", 0.002)


def test_gpcbf_train_learns_a_residual_and_refuses_what_does_not_combine(tmp_path: Path) -> None:
    out = tmp_path / "residual"
    argv = ["--smoke", "--filter", "oracle", "--timesteps", "40", "--residual-scale", "0.5"]
    assert main([*argv, "--out", str(out)]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["residual"] == {"base": "ResolvedRateCommander", "scale": 0.5, "base_gain": 8.0}
    assert run["config"]["residual_scale"] == 0.5 and run["training"]["cost_steps"] == 0
    # a continued run keeps the residual interface: without it, or at another scale, refused
    more = ["--trained-agent", str(out / "model.zip"), "--out", str(tmp_path / "more")]
    assert main([*argv[:-2], *more]) == 2
    assert main([*argv[:-1], "0.25", *more]) == 2
    assert main([*argv, "--residual-gate", "0.1", *more]) == 2
    assert main([*argv, *more]) == 0
    gated = tmp_path / "gated"
    assert main([*argv, "--residual-gate", "0.1", "--out", str(gated)]) == 0
    assert json.loads((gated / "run.json").read_text())["residual"]["gate"] == 0.1
    for bad in (
        {"residual_scale": -0.5},
        {"residual_scale": float("nan")},
        {"residual_scale": 0.5, "action": "torque"},
        {"residual_scale": 0.5, "action": "tool"},
        {"residual_scale": 0.5, "algo": "sac", "guide_steps": 10},
        {"residual_scale": 0.5, "filter": "oracle", "buffer_action": "executed"},
    ):
        with pytest.raises(ValueError, match="residual_scale"):
            TrainConfig(**bad)
    for bad in ({"residual_gate": 0.1}, {"residual_scale": 0.5, "residual_gate": -0.1}):
        with pytest.raises(ValueError, match="residual_gate"):
            TrainConfig(**bad)
    assert TrainConfig().residual_config() is None
    with pytest.raises(ValueError, match="do not combine"):
        make_env_fn(
            "gpcbf_gym/UR3ObstacleReach-v0",
            "none",
            None,
            None,
            {},
            VelocityCommandConfig(),
            tool=TrainConfig(action="tool").tool_config(),
            residual=ResidualConfig(),
        )
    refused = ["--smoke", "--action", "torque", "--residual-scale", "0.5", "--out", str(out)]
    assert main(refused) == 2
