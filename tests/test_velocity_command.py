"""Joint-velocity commands: the tracker, the env wrapper and the torque-level policy agree."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym.agents.sb3 import load_controller
from gpcbf_gym.agents.velocity_command import (
    VelocityCommandConfig,
    VelocityCommandPolicy,
    VelocityCommandTracker,
)
from gpcbf_gym.envs import HOME_Q
from gpcbf_gym.rollout import rollout
from gpcbf_gym.wrappers import JointVelocityAction, RecordSafetyStats, SafetyFilter


class SineCommander:
    """A deterministic command policy that depends on the observation (so timing matters)."""

    def __init__(self) -> None:
        self.calls = 0

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        self.calls += 1
        obs = np.asarray(observation, dtype=np.float64)
        return np.sin(3.0 * obs[:6] + np.arange(6)).astype(np.float32), state


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_speed": 0.0},
        {"max_speed": -1.0},
        {"max_speed": float("nan")},
        {"action_repeat": 0},
        {"action_repeat": 2.5},
        {"max_lag": 0.0},
        {"max_lag": float("inf")},
    ],
)
def test_config_rejects_bad_values(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        VelocityCommandConfig(**kwargs)


def test_the_tracker_bounds_the_speed_by_its_arms_slowest_joint() -> None:
    fast = VelocityCommandConfig(max_speed=4.0)
    with pytest.raises(ValueError, match=r"at most 3.142 rad/s \(the ur3's slowest joint\)"):
        VelocityCommandTracker(fast, 0.002)
    VelocityCommandTracker(fast, 0.002, robot="so101")  # its joints turn at 10 rad/s
    with pytest.raises(ValueError, match=r"at most 10.000 rad/s \(the so101's"):
        VelocityCommandTracker(VelocityCommandConfig(max_speed=11.0), 0.002, robot="so101")
    panda = VelocityCommandTracker(VelocityCommandConfig(max_speed=2.0), 0.002, robot="panda")
    assert panda.n_joints == 7 and panda.pid.gains.n_joints == 7
    obs = np.zeros(panda.layout.size)
    obs[panda.layout.q] = panda.arm.home_array
    panda.reset(panda.arm.home_array)
    assert panda.action(obs, np.ones(7)).shape == (7,)


def test_tracker_integrates_the_command_within_the_lag_bound() -> None:
    config = VelocityCommandConfig(max_speed=1.0, max_lag=0.05)
    tracker = VelocityCommandTracker(config, control_dt=0.002)
    tracker.reset(HOME_Q)
    command = np.array([0.5, -1.0, 3.0, 0.0, 0.0, 0.0])  # 3.0 is clipped to 1
    for _ in range(10):
        tracker.torque(HOME_Q, np.zeros(6), command)
    np.testing.assert_allclose(tracker.q_ref - HOME_Q, [0.01, -0.02, 0.02, 0, 0, 0], atol=1e-12)
    for _ in range(100):  # the joints do not move: the reference stops at the lag bound
        u = tracker.torque(HOME_Q, np.zeros(6), command)
    np.testing.assert_allclose(np.abs(tracker.q_ref - HOME_Q)[:3], 0.05, atol=1e-12)
    assert np.all(np.sign(u[:3]) == [1, -1, 1])
    with pytest.raises(ValueError):
        tracker.torque(HOME_Q, np.zeros(6), [np.nan] * 6)


def test_wrapper_moves_a_joint_at_the_commanded_speed() -> None:
    env = JointVelocityAction(
        gym.make("gpcbf_gym/UR3ObstacleReach-v0"), VelocityCommandConfig(max_speed=1.0)
    )
    env.reset(seed=3)
    command = np.array([0.5, 0, 0, 0, 0, 0], dtype=np.float32)
    speeds = []
    for _ in range(40):  # 0.8 s
        observation, _, _, _, info = env.step(command)
        speeds.append(observation[6])
        assert info["control_steps"] == 10
    assert np.median(speeds[10:]) == pytest.approx(0.5, abs=0.03)
    assert env.action_space.shape == (6,)
    with pytest.raises(ValueError):
        env.step(np.array([np.inf] * 6, dtype=np.float32))
    with pytest.raises(ValueError):
        env.step(np.zeros(5, dtype=np.float32))
    env.close()


def test_wrapper_sums_rewards_and_ends_mid_hold() -> None:
    # 0.05 s at 500 Hz = 25 control steps: the third hold is cut to 5
    env = JointVelocityAction(
        gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.05), VelocityCommandConfig()
    )
    env.reset(seed=0)
    counts, rewards = [], []
    truncated = False
    while not truncated:
        _, reward, _, truncated, info = env.step(np.zeros(6, dtype=np.float32))
        counts.append(info["control_steps"])
        rewards.append(float(reward))
        assert info["cost_steps"] <= info["control_steps"]
    assert counts == [10, 10, 5]
    # the reward of a hold is the sum of its control steps' rewards (each about -distance)
    assert rewards[2] == pytest.approx(rewards[0] / 2, rel=0.05)


@pytest.mark.parametrize("shield", [True, False])
def test_policy_reproduces_the_wrapper_exactly(shield: bool) -> None:
    """The torque-level policy on the bare env gives the wrapper's trajectory, with a filter,
    with and without the upper-level velocity CBF."""
    config = VelocityCommandConfig(action_repeat=7)
    wrapped = JointVelocityAction(
        RecordSafetyStats(
            SafetyFilter(gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.3), "nominal")
        ),
        config,
        velocity_shield=None if shield else False,  # None: on, a filter is inside
    )
    assert wrapped.velocity_shield == shield
    commander = SineCommander()
    observation, _ = wrapped.reset(seed=5)
    states, done = [], False
    while not done:
        action, _ = commander.predict(observation)
        observation, _, _, done, info = wrapped.step(action)
        states.append(wrapped.unwrapped.state)  # type: ignore[attr-defined]
    assert "episode_interventions" in info
    hold_calls = commander.calls

    env = SafetyFilter(gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.3), "nominal")
    commander.calls = 0
    policy = VelocityCommandPolicy(commander, config, control_dt=0.002, shield=shield)
    trajectory = rollout(env, policy, seed=5)
    assert commander.calls == hold_calls == int(np.ceil(150 / 7))
    ends = np.minimum(np.arange(1, hold_calls + 1) * 7, 150) - 1
    np.testing.assert_array_equal(trajectory.x[ends], np.array(states))


def test_load_controller_reads_the_action_interface(tmp_path: Path) -> None:
    from stable_baselines3 import SAC

    env = JointVelocityAction(gym.make("gpcbf_gym/UR3ObstacleReach-v0"))
    model = SAC("MlpPolicy", env, learning_starts=0, buffer_size=100, device="cpu", seed=0)
    model.save(tmp_path / "model.zip")
    # no run.json: the agent is taken to command torques
    assert isinstance(load_controller(tmp_path / "model.zip", 0.002, algo="sac"), SAC)
    record = {
        "algo": "sac",
        "action": "velocity",
        "command": {"max_speed": 0.5, "action_repeat": 4},
    }
    (tmp_path / "run.json").write_text(json.dumps(record))
    policy = load_controller(tmp_path / "model.zip", 0.002)
    assert isinstance(policy, VelocityCommandPolicy)
    assert policy.config.max_speed == 0.5 and policy.config.action_repeat == 4
    action, _ = policy.predict(env.observation_space.sample())
    assert action.shape == (6,) and np.all(np.abs(action) <= 1.0)
    assert policy.shield is False  # trained before the double level: off
    (tmp_path / "run.json").write_text(json.dumps({**record, "velocity_shield": True}))
    shielded = load_controller(tmp_path / "model.zip", 0.002)
    assert isinstance(shielded, VelocityCommandPolicy) and shielded.shield
    (tmp_path / "run.json").write_text(json.dumps({**record, "velocity_shield": "yes"}))
    with pytest.raises(ValueError, match="velocity_shield"):
        load_controller(tmp_path / "model.zip", 0.002)
    (tmp_path / "run.json").write_text(json.dumps({**record, "action": "joint_position"}))
    with pytest.raises(ValueError, match="action"):
        load_controller(tmp_path / "model.zip", 0.002)
    (tmp_path / "run.json").write_text("{not json")
    with pytest.raises(ValueError, match="JSON"):
        load_controller(tmp_path / "model.zip", 0.002)
    env.close()


def test_resolved_rate_commander_points_the_tool_at_the_goal() -> None:
    from gpcbf_gym.agents import ResolvedRateCommander
    from gpcbf_gym.robot import RobotModel

    commander = ResolvedRateCommander(gain=1.0)
    observation = np.zeros(22, dtype=np.float32)
    observation[:6] = HOME_Q
    p = RobotModel().tool_position(HOME_Q)
    observation[12:15] = p
    observation[15:18] = p + np.array([0.05, -0.02, 0.03])
    command, _ = commander.predict(observation)
    tool_velocity = RobotModel().tool_jacobian(HOME_Q) @ command
    np.testing.assert_allclose(tool_velocity, [0.05, -0.02, 0.03], atol=1e-5)
    batch, _ = commander.predict(np.stack([observation, observation]))
    assert batch.shape == (2, 6)
    far = observation.copy()
    far[15:18] += 5.0
    assert np.max(np.abs(ResolvedRateCommander().predict(far)[0])) == 1.0  # clipped
    with pytest.raises(ValueError):
        commander.predict(np.full(22, np.nan))
    with pytest.raises(ValueError):
        ResolvedRateCommander(gain=0.0)


def test_policy_without_episode_start_holds_its_command_and_continues() -> None:
    """Without ``episode_start`` every call used to start a new episode: a new command and a
    reset reference each control step."""
    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.05)
    commander = SineCommander()
    policy = VelocityCommandPolicy(commander, VelocityCommandConfig(action_repeat=5), 0.002)
    observation, _ = env.reset(seed=0)
    for _ in range(12):
        action, _ = policy.predict(observation)
        observation, *_ = env.step(action)
    assert commander.calls == 3  # steps 0, 5 and 10 asked for a command
    policy.reset()
    policy.predict(observation)
    assert commander.calls == 4
    env.close()


def test_the_double_level_keeps_the_reference_out_of_the_obstacle() -> None:
    """A commander that cuts through the sphere: behind the shield the PID's reference never
    enters it (the torque filter then has only tracking error to absorb); without it, it does."""
    from gpcbf_gym.agents import ResolvedRateCommander

    outcome = {}
    for shield in (True, False):
        env = JointVelocityAction(
            SafetyFilter(gym.make("gpcbf_gym/UR3ObstacleReach-v0"), "oracle"),
            velocity_shield=shield,
        )
        base = env.unwrapped
        observation, _ = env.reset(seed=4)
        commander, done = ResolvedRateCommander(), False
        reference_b, tool_b, shielded, torque_corrections = [], [], 0, []
        while not done:
            action, _ = commander.predict(observation)
            observation, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            p_ref = base.nominal_model.robot.tool_position(env.tracker.q_ref)  # type: ignore[attr-defined]
            reference_b.append(base.obstacle.barrier(p_ref))  # type: ignore[attr-defined]
            tool_b.append(info["safety"]["b"][0])
            torque_corrections.append(
                np.linalg.norm(info["safety"]["u_safe"] - info["safety"]["u_nominal"])
            )
            if shield:
                shielded += info["velocity_shield"]["interventions"]
                assert "velocity_level" in info["safety"]
            else:
                assert "velocity_shield" not in info
        outcome[shield] = (min(reference_b), min(tool_b), shielded, info["is_success"])
        print(shield, outcome[shield], float(np.mean(torque_corrections)))
        env.close()
    assert outcome[True][0] >= 0.0 and outcome[True][2] > 0 and outcome[True][3]
    assert outcome[False][0] < 0.0  # the unshielded reference enters
    assert min(outcome[True][1], outcome[False][1]) >= 0.0  # the torque filter keeps the tool out


def _head_on(gap: float) -> tuple[np.ndarray, Any, Any, np.ndarray, np.ndarray]:
    """At HOME_Q + 0.2, a 4 cm sphere ``gap`` m beyond the tool along a fixed direction ``n``
    and a joint command (rad/s) that drives the tool straight at its centre at 0.2 m/s."""
    from gpcbf_gym.barrier import Sphere
    from gpcbf_gym.robot import RobotModel

    robot = RobotModel()
    q = HOME_Q + 0.2
    p = robot.tool_position(q)
    n = np.array([0.3, -0.5, -0.8]) / np.linalg.norm([0.3, -0.5, -0.8])
    sphere = Sphere(tuple(p + (0.04 + gap) * n), 0.04)
    J = robot.tool_jacobian(q)
    command = np.linalg.pinv(J) @ (0.2 * n)
    return q, robot, sphere, command, J


def test_escape_turns_a_head_on_command_along_the_sphere() -> None:
    """The goal behind the sphere: the plain shield cuts a straight-in command to a crawl along
    the surface; with the escape the reference slides along it at about the blocked speed, and
    still meets the velocity CBF row."""
    from gpcbf_gym.agents.velocity_command import VelocityShield

    q, robot, sphere, command, J = _head_on(gap=0.005)
    plain = VelocityShield(robot, [sphere], 1.0)
    escaping = VelocityShield(robot, [sphere], 1.0, escape=1.0, escape_distance=0.03)
    p = robot.tool_position(q)
    n = (p - sphere.center_array) / np.linalg.norm(p - sphere.center_array)
    speeds = {}
    for name, shield in (("plain", plain), ("escape", escaping)):
        qd, feasible = shield(q, command)
        assert feasible
        a = 2.0 * (p - sphere.center_array) @ J
        assert a @ qd >= -plain.planner.config.alpha * sphere.barrier(p) - 1e-9  # the CBF row
        v = J @ qd
        speeds[name] = float(np.linalg.norm(v - (v @ n) * n))  # along the surface, m/s
    assert escaping.last_escaped and not plain.last_escaped
    print(speeds)
    # the plain shield's leak along the surface (J J^T is not isotropic) is a few cm/s; the
    # escape turns (1 - 0.005 / 0.03) of the 0.2 m/s blocked along it
    assert speeds["plain"] < 0.05 and speeds["escape"] > max(0.1, 3.0 * speeds["plain"])


def test_escape_leaves_the_command_alone_away_from_the_sphere_or_moving_off_it() -> None:
    """Beyond ``escape_distance``, or with the tool heading away, the escaping shield's answer
    is the plain shield's, bit for bit."""
    from gpcbf_gym.agents.velocity_command import VelocityShield

    for gap, sign in ((0.05, 1.0), (0.005, -1.0)):  # far, heading in; near, heading away
        q, robot, sphere, command, _ = _head_on(gap)
        plain = VelocityShield(robot, [sphere], 1.0)
        escaping = VelocityShield(robot, [sphere], 1.0, escape=1.0, escape_distance=0.03)
        assert escaping.escaped_command(q, sign * command) is None
        qd_plain, _ = plain(q, sign * command)
        qd_escape, _ = escaping(q, sign * command)
        assert not escaping.last_escaped
        np.testing.assert_array_equal(qd_escape, qd_plain)


@pytest.mark.parametrize(
    "kwargs",
    [{"shield_escape": -0.1}, {"shield_escape": float("nan")}, {"escape_distance": 0.0}],
)
def test_escape_settings_are_checked(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        VelocityCommandConfig(**kwargs)


def test_the_escape_reaches_a_goal_behind_the_sphere() -> None:
    """Evaluation episode 20 of ``benchmarks/safe_exploration.py`` (reset seed 100020), the
    scripted commander behind the oracle filter: the goal lies behind the sphere, and the plain
    double level holds the tool on its near side; with the escape the tool goes around and
    reaches the goal. Either way it never enters."""
    from gpcbf_gym.agents import ResolvedRateCommander

    outcome = {}
    for escape in (0.0, 1.0):
        env = JointVelocityAction(
            SafetyFilter(gym.make("gpcbf_gym/UR3ObstacleReach-v0"), "oracle"),
            VelocityCommandConfig(shield_escape=escape),
        )
        observation, _ = env.reset(seed=100_020)
        commander, done, escapes, smallest = ResolvedRateCommander(), False, 0, np.inf
        while not done:
            action, _ = commander.predict(observation)
            observation, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            escapes += info["velocity_shield"]["escapes"]
            smallest = min(smallest, float(info["safety"]["b"][0]))
        outcome[escape] = (bool(info["is_success"]), escapes, smallest)
        env.close()
    print(outcome)
    assert outcome[0.0][:2] == (False, 0)  # the standstill
    assert outcome[1.0][0] and outcome[1.0][1] > 0
    assert min(outcome[0.0][2], outcome[1.0][2]) >= 0.0


def test_load_controller_reads_the_escape(tmp_path: Path) -> None:
    """A run trained with the escape is evaluated with it: ``run.json``'s command carries it
    (and a command recorded before the escape existed loads without one)."""
    from stable_baselines3 import SAC

    env = JointVelocityAction(gym.make("gpcbf_gym/UR3ObstacleReach-v0"))
    model = SAC("MlpPolicy", env, learning_starts=0, buffer_size=100, device="cpu", seed=0)
    model.save(tmp_path / "model.zip")
    command = VelocityCommandConfig(shield_escape=0.5).as_dict()
    assert command["shield_escape"] == 0.5 and command["escape_distance"] > 0.0
    record = {"algo": "sac", "action": "velocity", "command": command, "velocity_shield": True}
    (tmp_path / "run.json").write_text(json.dumps(record))
    policy = load_controller(tmp_path / "model.zip", 0.002)
    assert isinstance(policy, VelocityCommandPolicy) and policy.config.shield_escape == 0.5
    policy.predict(env.observation_space.sample())
    shield = policy._slots.slots(env.observation_space.sample()[None], None)[0].tracker.shield
    assert shield is not None and shield.escape == 0.5
    old = {**record, "command": {"max_speed": 1.0, "action_repeat": 10, "max_lag": 0.05}}
    (tmp_path / "run.json").write_text(json.dumps(old))
    assert load_controller(tmp_path / "model.zip", 0.002).config.shield_escape == 0.0  # type: ignore[union-attr]
    env.close()


def test_escape_checks_its_inputs() -> None:
    from gpcbf_gym.agents.velocity_command import VelocityShield

    q, robot, sphere, command, _ = _head_on(gap=0.005)
    shield = VelocityShield(robot, [sphere], 1.0, escape=1.0)
    with pytest.raises(ValueError, match="qd_command"):
        shield.escaped_command(q, command[:5])
    with pytest.raises(ValueError, match="qd_command"):
        shield.escaped_command(q, np.full(6, np.nan))
    with pytest.raises(ValueError, match="escape"):
        VelocityShield(robot, [sphere], 1.0, escape=-1.0)
