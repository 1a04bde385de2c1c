"""The environment: physics against the model, Gymnasium/SB3 conformance, determinism, bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from gpcbf_gym import ENV_IDS
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.robot import TORQUE_LIMITS, UR3_TORQUE_SCALING, TorqueScaling


def test_one_step_matches_semi_implicit_euler_of_the_model() -> None:
    env = ArmObstacleEnv(task="track")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    q0 = np.array([0.2, -1.3, 1.2, -1.4, -1.6, 0.3])
    qd0 = rng.uniform(-1, 1, 6)
    env.robot.set_state(q0, qd0)
    action = rng.uniform(-0.5, 0.5, 6)
    u = action * TORQUE_LIMITS
    env.step(action.astype(np.float32).astype(np.float64))
    qd_next = env.state[6:]
    model = env.true_model
    expected = qd0 + env.control_dt * np.linalg.solve(
        model.mass_matrix(q0), u - model.bias_forces(q0, qd0)
    )
    assert np.linalg.norm(qd_next - expected) / np.linalg.norm(qd_next - qd0) < 1e-6
    env.close()


def test_measure_acceleration_is_exact_and_leaves_the_episode_alone() -> None:
    env = ArmObstacleEnv(task="track")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.full(6, 0.1, dtype=np.float32))
    x_before = env.state
    u = np.array([5.0, -3.0, 2.0, 0.5, -0.2, 0.1])
    qdd = env.measure_acceleration(u)
    np.testing.assert_array_equal(env.state, x_before)
    expected = env.true_model.forward_dynamics(x_before[:6], x_before[6:], u)
    np.testing.assert_allclose(qdd, expected, rtol=1e-6, atol=1e-6)
    # the episode continues exactly as if nothing had been measured
    twin = ArmObstacleEnv(task="track")
    twin.reset(seed=0)
    for _ in range(5):
        twin.step(np.full(6, 0.1, dtype=np.float32))
    a = env.step(np.zeros(6, dtype=np.float32))[0]
    b = twin.step(np.zeros(6, dtype=np.float32))[0]
    np.testing.assert_array_equal(a, b)
    env.close()
    twin.close()


def test_measurement_noise_has_the_configured_spread() -> None:
    env = ArmObstacleEnv(task="track", noise_std=0.5)
    env.reset(seed=0)
    exact = env.true_model.forward_dynamics(env.state[:6], env.state[6:], np.zeros(6))
    samples = np.array([env.measure_acceleration(np.zeros(6)) for _ in range(400)]) - exact
    assert samples.std() == pytest.approx(0.5, rel=0.1)
    assert abs(samples.mean()) < 0.1
    env.close()


def test_payload_changes_the_true_plant_only() -> None:
    env = ArmObstacleEnv(task="track", payload_kg=1.0)
    env.reset(seed=0)
    x = env.state
    qdd = env.measure_acceleration(np.zeros(6))
    np.testing.assert_allclose(
        qdd, env.true_model.forward_dynamics(x[:6], x[6:], np.zeros(6)), atol=1e-6
    )
    assert env.nominal_model.robot.payload_kg == 0.0
    light = env.nominal_model.robot.forward_dynamics(x[:6], x[6:], np.zeros(6))
    assert np.max(np.abs(light - qdd)) > 0.1
    env.close()


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_gymnasium_and_sb3_check_env_without_warnings(env_id: str) -> None:
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=True)
    env.close()


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_same_seed_same_rollout(env_id: str) -> None:
    def rollout(seed: int) -> np.ndarray:
        env = gym.make(env_id)
        env.action_space.seed(seed)
        observations = [env.reset(seed=seed)[0]]
        for _ in range(30):
            observations.append(env.step(env.action_space.sample())[0])
        env.close()
        return np.array(observations)

    np.testing.assert_array_equal(rollout(3), rollout(3))
    if env_id.endswith("Reach-v0"):
        assert not np.array_equal(rollout(3)[0], rollout(4)[0])


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_rgb_array_frames(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray)
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 1.0  # not a blank image
    env.close()


def test_observation_layout_and_info(track_env: gym.Env) -> None:
    observation, info = track_env.reset(seed=0)
    env = track_env.unwrapped
    assert isinstance(env, ArmObstacleEnv)
    np.testing.assert_allclose(observation[:12], env.state, atol=1e-6)
    np.testing.assert_allclose(observation[12:15], info["tool_position"], atol=1e-6)
    np.testing.assert_allclose(observation[15:18], env.reference()[0], atol=1e-6)
    np.testing.assert_allclose(observation[18:21], env.obstacle.center, atol=1e-6)
    assert observation[21] == pytest.approx(env.obstacle.radius)
    assert info["cost"] == 0.0 and info["b"] > 0
    _, reward, terminated, truncated, info = track_env.step(np.zeros(6, dtype=np.float32))
    assert set(info) >= {"cost", "b", "tool_position", "torque", "action_clipped", "time"}
    assert reward == pytest.approx(-np.linalg.norm(info["tool_position"] - info["target"]))
    assert not terminated and not truncated


def test_episode_truncates_at_its_length() -> None:
    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0", episode_s=0.01, control_hz=500.0)
    env.reset(seed=0)
    flags = [env.step(np.zeros(6, dtype=np.float32))[3] for _ in range(5)]
    assert flags == [False, False, False, False, True]
    env.close()


def test_cost_is_one_inside_the_obstacle() -> None:
    env = ArmObstacleEnv(task="track")
    env.reset(seed=0)
    p = env.true_model.tool_position(env.state[:6])
    env.task.obstacles = (type(env.obstacle)(tuple(p), 0.05),)
    _, _, _, _, info = env.step(np.zeros(6, dtype=np.float32))
    assert info["cost"] == 1.0 and info["b"] < 0 and info["distance_m"] < 0
    env.close()


def test_reach_samples_clear_start_and_goal() -> None:
    env = ArmObstacleEnv(task="reach")
    for seed in range(10):
        _, info = env.reset(seed=seed)
        assert env.obstacle.surface_distance(info["tool_position"]) > 0.02
        assert env.obstacle.surface_distance(env.task.goal) > 0.02  # type: ignore[attr-defined]
    env.close()


def test_out_of_range_actions_are_clipped_and_reported(track_env: gym.Env) -> None:
    track_env.reset(seed=0)
    _, _, _, _, info = track_env.step(np.array([2.0, 0, 0, 0, 0, -3.0], dtype=np.float32))
    assert info["action_clipped"] is True
    np.testing.assert_allclose(info["torque"][[0, 5]], [56.0, -12.0])
    _, _, _, _, info = track_env.step(np.zeros(6, dtype=np.float32))
    assert info["action_clipped"] is False


@pytest.mark.parametrize(
    "action, message",
    [
        (np.zeros(5), "shape"),
        (np.zeros((2, 6)), "shape"),
        (np.array([0, 0, np.nan, 0, 0, 0]), "finite"),
        (np.array([0, np.inf, 0, 0, 0, 0]), "finite"),
        (np.ones(6, bool), "real numbers"),  # used to apply the full torque limits
        (np.array(["0.5"] * 6), "real numbers"),
        (np.zeros(6, complex), "real numbers"),
        (np.array([0.1, None, 0, 0, 0, 0], dtype=object), "real numbers"),
    ],
)
def test_bad_actions_raise(track_env: gym.Env, action: np.ndarray, message: str) -> None:
    track_env.reset(seed=0)
    x_before = track_env.unwrapped.state  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match=message):
        track_env.unwrapped.step(action)
    np.testing.assert_array_equal(track_env.unwrapped.state, x_before)  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"obstacle_radius": -0.1}, "obstacle_radius"),
        ({"control_hz": 0.0}, "control_hz"),
        ({"control_hz": -5.0}, "control_hz"),
        ({"mass_scale": 0.0}, "mass"),
        ({"mass_scale": -0.5}, "mass"),
        ({"physics_substeps": 0}, "physics_substeps"),
        ({"noise_std": -1.0}, "noise_std"),
        ({"payload_kg": -1.0}, "payload"),
        ({"episode_s": 0.0}, "episode_s"),
        ({"task": "fly"}, "task"),
        ({"render_mode": "ascii"}, "render_mode"),
        ({"obstacle_center": (0.0, 0.0)}, "obstacle_center"),
        ({"obstacle_center": (0.0, np.nan, 0.0)}, "obstacle_center"),
        ({"obstacle_radius": True}, "obstacle_radius"),
    ],
)
def test_invalid_options_raise_at_construction(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ArmObstacleEnv(**kwargs)


def test_reach_needs_a_complete_obstacle() -> None:
    with pytest.raises(ValueError, match="both"):
        ArmObstacleEnv(task="reach", obstacle_radius=0.05)


def test_options_reach_the_models() -> None:
    env = gym.make(
        "gpcbf_gym/UR3ObstacleTrack-v0",
        obstacle_center=(0.3, 0.1, 0.15),
        obstacle_radius=0.03,
        mass_scale=0.7,
        gravity_scale=0.5,
        control_hz=250.0,
        physics_substeps=2,
    ).unwrapped
    assert env.obstacle.radius == 0.03 and env.obstacle.center == (0.3, 0.1, 0.15)
    assert env.nominal_model.scales.mass == 0.7 and env.nominal_model.scales.gravity == 0.5
    assert env.control_dt == pytest.approx(0.004) and env.sim.physics_dt == pytest.approx(0.002)
    env.close()


def test_reset_options_set_this_episodes_obstacle() -> None:
    env = ArmObstacleEnv(task="track")
    default = env.obstacle
    obs, _ = env.reset(
        seed=0, options={"obstacle_center": (0.3, 0.1, 0.12), "obstacle_radius": 0.04}
    )
    assert env.obstacle.center == (0.3, 0.1, 0.12) and env.obstacle.radius == 0.04
    np.testing.assert_allclose(obs[18:22], [0.3, 0.1, 0.12, 0.04], rtol=1e-6)
    env.reset(options={"obstacle_radius": 0.02})  # the other field stays the env's own
    assert env.obstacle.center == default.center and env.obstacle.radius == 0.02
    env.reset()
    assert env.obstacle == default  # options hold for one episode
    reach = ArmObstacleEnv(task="reach")
    reach.reset(seed=1, options={"obstacle_center": (0.0, 0.0, 2.0), "obstacle_radius": 0.05})
    assert reach.obstacle.center == (0.0, 0.0, 2.0)
    reach.reset(seed=1)
    assert reach.obstacle.center != (0.0, 0.0, 2.0)  # sampled again
    env.close()
    reach.close()


@pytest.mark.parametrize(
    "options, message",
    [
        ({"obstacle_radius": -1}, "obstacle_radius"),  # used to be silently ignored
        ({"obstacle_radius": np.nan}, "obstacle_radius"),
        ({"obstacle_center": (0.0, 0.0)}, "obstacle_center"),
        ({"goal": (0.1, 0.2, 0.3)}, "unknown reset options"),
        ({"obstacle_centre": (0.1, 0.2, 0.3)}, "unknown reset options"),
    ],
)
def test_bad_reset_options_raise_and_change_nothing(options: dict, message: str) -> None:
    env = ArmObstacleEnv(task="track")
    env.reset(seed=0)
    env.step(np.full(6, 0.1))
    x_before, obstacle = env.state, env.obstacle
    with pytest.raises(ValueError, match=message):
        env.reset(options=options)
    np.testing.assert_array_equal(env.state, x_before)
    assert env.obstacle == obstacle
    env.close()


def test_an_obstacle_covering_the_start_pose_is_refused() -> None:
    """Track starts at a fixed pose: an obstacle over any control point there is refused at
    construction (gym.make's keywords) and at a reset (its options), naming the point; the
    refused reset changes nothing. One that only touches the path is accepted."""
    env = ArmObstacleEnv(task="track", control_points=["tool", "wrist"])
    env.reset(seed=0)
    x_before, obstacle = env.state, env.obstacle
    tool, wrist = env.true_model.point_positions(env.task.q0, env.control_points)
    for centre, name in ((tool, "'tool'"), (wrist + [0.0, 0.0, 0.07], "'wrist'")):
        with pytest.raises(ValueError, match=f"covers the start pose's {name} point"):
            env.reset(options={"obstacle_center": tuple(centre), "obstacle_radius": 0.05})
        np.testing.assert_array_equal(env.state, x_before)
        assert env.obstacle == obstacle
    with pytest.raises(ValueError, match=r"obstacles: obstacle 1 .* covers the start pose"):
        gym.make("gpcbf_gym/UR3ObstacleTrack-v0", obstacles=[obstacle, [*tool, 0.02]])
    beside = tuple(tool + [0.0, 0.0, -0.1])  # 0.1 m below the tool: on the path, clear of it
    env.reset(options={"obstacle_center": beside, "obstacle_radius": 0.05})
    env.close()


def test_reach_reset_options_need_both_fields_and_a_possible_episode() -> None:
    env = ArmObstacleEnv(task="reach")
    with pytest.raises(ValueError, match="both"):
        env.reset(options={"obstacle_radius": 0.05})
    home_tool = env.true_model.tool_position(env.task.q0)
    with pytest.raises(ValueError, match="no reach episode"):  # used to be a RuntimeError
        env.reset(seed=0, options={"obstacle_center": tuple(home_tool), "obstacle_radius": 1.0})
    env.close()


def test_one_torque_scaling_converts_actions_everywhere() -> None:
    env = ArmObstacleEnv(task="track", episode_s=0.01)
    assert env.torque_scaling is UR3_TORQUE_SCALING
    np.testing.assert_array_equal(env.torque_limits, TORQUE_LIMITS)
    action = np.array([0.5, -2.0, 1.0, 0.0, -0.25, 3.0])
    torque = UR3_TORQUE_SCALING.torque(action)
    np.testing.assert_array_equal(torque, np.clip(action, -1, 1) * TORQUE_LIMITS)
    back = UR3_TORQUE_SCALING.action(torque)
    assert back.dtype == np.float32
    np.testing.assert_allclose(back, np.clip(action, -1, 1), atol=1e-7)
    env.reset(seed=0)
    _, _, _, _, info = env.step(action)
    np.testing.assert_array_equal(info["torque"], torque)
    assert TorqueScaling(np.array([1.0, 2.0])).n_joints == 2  # any arm's length
    with pytest.raises(ValueError, match="finite numbers > 0"):
        TorqueScaling(np.array([1.0, 2.0, 3.0, 4.0, 5.0, 0.0]))
    with pytest.raises(ValueError, match="finite numbers > 0"):
        TorqueScaling(np.array([[1.0, 2.0]]))
    with pytest.raises(ValueError, match="finite numbers > 0"):
        TorqueScaling(np.array([1.0, np.nan]))
    with pytest.raises(ValueError):  # read-only: the env's limits cannot be changed by accident
        UR3_TORQUE_SCALING.limits[0] = 1.0
    env.close()
