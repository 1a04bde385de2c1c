"""Tool-velocity commands: the resolved-rate map, the wrapper, and a saved agent's replay."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym.agents.sb3 import load_controller
from gpcbf_gym.agents.tool_velocity import ToolVelocityConfig, joint_command
from gpcbf_gym.agents.velocity_command import VelocityCommandConfig, VelocityCommandPolicy
from gpcbf_gym.envs import HOME_Q
from gpcbf_gym.robot.model import RobotModel
from gpcbf_gym.wrappers import JointVelocityAction, RecordSafetyStats, SafetyFilter
from gpcbf_gym.wrappers.tool_velocity import ToolVelocityAction
from tests.replay import assert_replays

ROBOT = RobotModel()


class GoalSeeker:
    """Tool actions toward the observation's target (what a reaching agent learns)."""

    def __init__(self) -> None:
        self.calls = 0

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        self.calls += 1
        obs = np.asarray(observation, dtype=np.float64)
        error = obs[..., 15:18] - obs[..., 12:15]
        return np.clip(8.0 * error, -1.0, 1.0).astype(np.float32), state


@pytest.mark.parametrize(
    "kwargs", [{"max_tool_speed": 0.0}, {"max_tool_speed": float("inf")}, {"damping": -0.1}]
)
def test_config_rejects_bad_values(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        ToolVelocityConfig(**kwargs)


def test_joint_command_moves_the_tool_at_the_asked_velocity() -> None:
    """Without damping the joint velocity's tool velocity is the action times the speed
    scale; with the default damping it is within 1 % away from singularities."""
    q = HOME_Q + np.array([0.2, -0.3, 0.4, 0.1, -0.2, 0.3])
    J = ROBOT.tool_jacobian(q)
    action = np.array([0.3, -0.2, 0.1])
    exact = joint_command(ROBOT, q, action, ToolVelocityConfig(damping=0.0), max_speed=1.0)
    np.testing.assert_allclose(J @ exact, 0.5 * action, atol=1e-12)
    damped = joint_command(ROBOT, q, action, ToolVelocityConfig(), max_speed=1.0)
    np.testing.assert_allclose(J @ damped, 0.5 * action, rtol=0.01)


def test_a_command_beyond_the_joint_box_is_scaled_down_not_turned() -> None:
    q = HOME_Q.copy()
    action = np.array([1.0, 1.0, -1.0])
    free = joint_command(ROBOT, q, action, ToolVelocityConfig(max_tool_speed=0.01), 1.0)
    fast = joint_command(ROBOT, q, action, ToolVelocityConfig(max_tool_speed=10.0), 1.0)
    assert np.max(np.abs(free)) < 1.0
    assert np.max(np.abs(fast)) == pytest.approx(1.0)
    np.testing.assert_allclose(fast / np.linalg.norm(fast), free / np.linalg.norm(free), atol=1e-9)


@pytest.mark.parametrize("action", [[np.nan, 0.0, 0.0], [0.0, 0.0], [0.0, np.inf, 0.0]])
def test_bad_actions_raise(action: list[float]) -> None:
    with pytest.raises(ValueError):
        joint_command(ROBOT, HOME_Q, action, ToolVelocityConfig(), 1.0)
    env = ToolVelocityAction(JointVelocityAction(gym.make("gpcbf_gym/UR3ObstacleReach-v0")))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="3 finite"):
        env.step(np.array(action))
    env.close()


def test_wrapper_needs_the_joint_velocity_interface() -> None:
    with pytest.raises(TypeError, match="JointVelocityAction"):
        ToolVelocityAction(gym.make("gpcbf_gym/UR3ObstacleReach-v0"))


def test_a_goal_seeking_tool_policy_reaches_behind_the_filter() -> None:
    """The action space is (3,); ``info["joint_command"]`` is the map at the observation the
    agent acted on; straight-at-the-goal tool actions reach the goal with the filter and the
    double level guarding them, the tool never inside."""
    base = SafetyFilter(gym.make("gpcbf_gym/UR3ObstacleReach-v0"), "oracle")
    env = ToolVelocityAction(JointVelocityAction(RecordSafetyStats(base)))
    assert env.action_space.shape == (3,)
    seeker = GoalSeeker()
    observation, _ = env.reset(seed=4)
    done, inside = False, 0
    while not done:
        action, _ = seeker.predict(observation)
        q = np.asarray(observation, dtype=np.float64)[:6]
        observation, _, terminated, truncated, info = env.step(action)
        expected = joint_command(ROBOT, q, action, env.config, 1.0).astype(np.float32)
        np.testing.assert_array_equal(info["joint_command"], expected)
        inside += info["cost_steps"]
        done = terminated or truncated
    assert inside == 0 and info["is_success"]
    env.close()


def test_a_saved_tool_agent_replays_the_training_wrappers(tmp_path: Path) -> None:
    """``load_controller`` of a tool agent (run.json ``action: tool``) gives the torques the
    training stack sent, on the bare env behind the same filter."""
    from stable_baselines3 import SAC

    make = lambda: SafetyFilter(  # noqa: E731
        gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.2), "nominal"
    )
    tool, command = ToolVelocityConfig(max_tool_speed=0.3), VelocityCommandConfig(action_repeat=5)
    wrapped = ToolVelocityAction(JointVelocityAction(RecordSafetyStats(make()), command), tool)
    model = SAC("MlpPolicy", wrapped, learning_starts=0, buffer_size=100, device="cpu", seed=0)
    model.save(tmp_path / "model.zip")
    record = {
        "algo": "sac",
        "action": "tool",
        "command": command.as_dict(),
        "tool_command": tool.as_dict(),
        "velocity_shield": True,
    }
    (tmp_path / "run.json").write_text(json.dumps(record))
    policy = load_controller(tmp_path / "model.zip", 0.002)
    assert isinstance(policy, VelocityCommandPolicy) and policy.shield

    assert_replays(wrapped, model, make, policy, seed=3, action_repeat=5)
