"""Every shipped arm through every layer: model against plant, env, baseline, filter, model file.

The UR3's own checks are in ``test_robot_model.py`` and the rest of the suite; here each arm of
:data:`gpcbf_gym.robot.ROBOTS` is one parameter, and a user's URDF goes through
:meth:`RobotSpec.from_urdf`.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest
from gymnasium.utils.env_checker import check_env

import gpcbf_gym  # noqa: F401  (registers the environments)
from gpcbf_gym.agents import PIDGains, PlannerPIDPolicy
from gpcbf_gym.agents.velocity_command import VelocityCommandConfig
from gpcbf_gym.envs.arm_sim import ArmSim
from gpcbf_gym.envs.sim import PyBulletSim
from gpcbf_gym.learning import AffineGPFitConfig, collect, fit_affine_uncertainty
from gpcbf_gym.robot import ROBOTS, RobotModel, RobotSpec, robot_data_dir
from gpcbf_gym.wrappers import JointVelocityAction, ResidualAction, SafetyFilter, ToolVelocityAction
from gpcbf_gym.wrappers.safety_filter import scene_points

ARMS = sorted(ROBOTS)


def _states(spec: RobotSpec, rng: np.random.Generator, count: int) -> list[tuple[np.ndarray, ...]]:
    """Random ``(q, qd)`` inside the arm's position limits (a margin of 5 % of each range)."""
    low, high = np.asarray(spec.position_limits).T
    margin = 0.05 * (high - low)
    return [
        (rng.uniform(low + margin, high - margin), rng.uniform(-1.0, 1.0, spec.n_joints))
        for _ in range(count)
    ]


@pytest.fixture(scope="module")
def sim() -> PyBulletSim:
    return PyBulletSim(physics_dt=0.002)


@pytest.mark.parametrize("name", ARMS)
def test_the_model_is_the_plant(name: str, sim: PyBulletSim) -> None:
    """Pinocchio's mass matrix and bias forces equal PyBullet's to 1e-8 at random states (held
    joints fixed in both), and every control point is where PyBullet puts its link (PyBullet
    keeps link frames in single precision: 1e-6 m)."""
    spec = ROBOTS[name]
    model, plant = RobotModel(spec), ArmSim(sim, spec)
    client = sim.client
    assert client.getNumJoints(plant.body) >= spec.n_joints
    links = {
        client.getJointInfo(plant.body, j)[12].decode(): j
        for j in range(client.getNumJoints(plant.body))
    }
    for q, qd in _states(spec, np.random.default_rng(0), 5):
        M = np.array(client.calculateMassMatrix(plant.body, list(q)))
        bias = np.array(
            client.calculateInverseDynamics(plant.body, list(q), list(qd), [0.0] * len(q))
        )
        scale = max(1.0, float(np.abs(M).max()))
        np.testing.assert_allclose(model.mass_matrix(q), M, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(
            model.bias_forces(q, qd), bias, rtol=0, atol=1e-8 * max(1.0, float(np.abs(bias).max()))
        )
        plant.set_state(q, qd)
        positions = model.point_positions(q, spec.control_points)
        for point, position in zip(spec.control_points, positions, strict=True):
            state = client.getLinkState(plant.body, links[point.frame], computeForwardKinematics=1)
            rotation = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            expected = np.array(state[4]) + rotation @ np.asarray(point.offset)
            np.testing.assert_allclose(position, expected, atol=1e-6, err_msg=point.name)


@pytest.mark.parametrize("name", ARMS)
@pytest.mark.parametrize("task", ["Track", "Reach"])
def test_every_arm_is_a_gymnasium_env(name: str, task: str) -> None:
    env = gym.make(f"gpcbf_gym/ArmObstacle{task}-v0", robot=name)
    spec = ROBOTS[name]
    assert env.action_space.shape == (spec.n_joints,)
    assert env.observation_space.shape == (2 * spec.n_joints + 10,)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("name", ARMS)
def test_every_env_id_takes_the_arm(name: str) -> None:
    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0", robot=name)
    observation, _ = env.reset(seed=0)
    layout = env.unwrapped.layout
    np.testing.assert_allclose(observation[layout.q], ROBOTS[name].home_array, atol=1e-6)
    # the arm's tool point alone: the filter takes the model's tool_kinematics, not the points
    assert scene_points(env.unwrapped) is None
    env.close()


@pytest.mark.parametrize(
    ("name", "interface"), [("panda", "joint"), ("so101", "residual"), ("z1", "tool")]
)
def test_the_agent_interfaces_take_the_arm(name: str, interface: str) -> None:
    """The velocity, residual and tool-velocity action wrappers are sized to the arm and step."""
    env: gym.Env = JointVelocityAction(
        SafetyFilter(gym.make("gpcbf_gym/ArmObstacleReach-v0", robot=name), "oracle"),
        VelocityCommandConfig(action_repeat=2),
    )
    if interface == "residual":
        env = ResidualAction(env)
    elif interface == "tool":
        env = ToolVelocityAction(env)
    n = 3 if interface == "tool" else ROBOTS[name].n_joints
    assert env.action_space.shape == (n,)
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, _, info = env.step(env.action_space.sample())
    assert info["safety"]["feasible"]
    with pytest.raises(ValueError, match="finite numbers"):
        env.step(np.zeros(n + 1))


@pytest.mark.slow
@pytest.mark.parametrize("name", ARMS)
def test_the_baseline_reaches_and_tracks_on_every_arm(name: str) -> None:
    """The CBF planner + PID reaches the Reach goal and ends the Track circle near its
    reference (the arm's own gains, :meth:`PIDGains.for_robot`)."""
    reach = gym.make("gpcbf_gym/ArmObstacleReach-v0", robot=name)
    policy = PlannerPIDPolicy.from_env(reach)
    assert policy.gains == PIDGains.for_robot(name)
    observation, _ = reach.reset(seed=0)
    done, info = False, {}
    while not done:
        action, _ = policy.predict(observation)
        observation, _, terminated, truncated, info = reach.step(action)
        done = terminated or truncated
    assert info["is_success"], f"{name}: the baseline did not reach its goal"
    track = gym.make("gpcbf_gym/ArmObstacleTrack-v0", robot=name)
    policy = PlannerPIDPolicy.from_env(track)
    observation, _ = track.reset(seed=0)
    errors = []
    for _ in range(track.unwrapped.max_steps):
        action, _ = policy.predict(observation)
        observation, _, _, truncated, info = track.step(action)
        errors.append(np.linalg.norm(info["tool_position"] - info["target"]))
    depth = ROBOTS[name].tasks.track_depth_m
    assert np.median(errors) < 0.25 * depth, f"{name}: median tool error {np.median(errors)}"


@pytest.mark.slow
@pytest.mark.parametrize("name", ARMS)
def test_a_short_filtered_episode_on_every_arm(name: str, tmp_path: Path) -> None:
    """A GP fitted on one baseline episode of the arm filters 0.6 s of Track: every step
    checked and feasible, no pair inside; the model file names its arm and another arm's env
    refuses it."""
    env = gym.make("gpcbf_gym/ArmObstacleTrack-v0", robot=name, episode_s=0.6)
    data = collect(env, PlannerPIDPolicy.from_env(env), episodes=1, stride=4, seed=0)
    assert data.robot == name and data.n_joints == ROBOTS[name].n_joints
    model = fit_affine_uncertainty(data, AffineGPFitConfig(n_max=120, iterations=20))
    filtered = SafetyFilter(env, "gp", model)
    policy = PlannerPIDPolicy.from_env(filtered)
    observation, _ = filtered.reset(seed=0)
    for _ in range(env.unwrapped.max_steps):
        action, _ = policy.predict(observation)
        observation, _, _, truncated, info = filtered.step(action)
        assert info["safety"]["feasible"] and info["cost"] == 0.0
        assert np.all(np.abs(info["safety"]["u_safe"]) <= ROBOTS[name].torque_limit_array + 1e-9)
    assert truncated
    path = tmp_path / "model.npz"
    model.save(path)
    SafetyFilter(gym.make("gpcbf_gym/ArmObstacleTrack-v0", robot=name), "gp", path)
    other = "ur5" if name == "ur3" else "ur3"
    with pytest.raises(ValueError, match=f"fitted on the {name!r} arm; this env is the {other!r}"):
        SafetyFilter(gym.make("gpcbf_gym/ArmObstacleTrack-v0", robot=other), "gp", path)


def test_a_users_urdf_is_an_arm() -> None:
    """The UR5's file read by :meth:`RobotSpec.from_urdf` as a user's: limits from the URDF, the
    same dynamics as the shipped spec, and an env that runs on it."""
    path = ROBOTS["ur5"].urdf_path()
    spec = RobotSpec.from_urdf(path, "tool0", name="my_ur5")
    assert spec.n_joints == 6 and spec.tool_frame == "tool0"
    np.testing.assert_array_equal(spec.torque_limit_array, [150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
    q = np.array([0.2, -1.0, 1.2, -0.5, 0.4, 0.1])
    np.testing.assert_allclose(
        RobotModel(spec).mass_matrix(q), RobotModel("ur5").mass_matrix(q), atol=1e-12
    )
    env = gym.make("gpcbf_gym/ArmObstacleTrack-v0", robot=spec, episode_s=0.1)
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample() * 0.0)
    assert np.all(np.isfinite(info["tool_position"]))
    env.close()


def test_a_link_without_inertial_is_massless_in_the_plant_too(sim: PyBulletSim) -> None:
    """xArm7's ``link_eef`` has no ``<inertial>``: PyBullet alone would give it 1 kg and a unit
    inertia (its mass matrix then differed from Pinocchio's by 1.2 against |M| = 0.46); the
    resolved URDF makes it massless in both."""
    path = robot_data_dir() / "robots/xarm_description/urdf/xarm7.urdf"
    spec = RobotSpec.from_urdf(path, "link_eef", name="xarm7")
    model, plant = RobotModel(spec), ArmSim(sim, spec)
    for q, qd in _states(spec, np.random.default_rng(2), 3):
        M = np.array(sim.client.calculateMassMatrix(plant.body, list(q)))
        bias = sim.client.calculateInverseDynamics(plant.body, list(q), list(qd), [0.0] * 7)
        np.testing.assert_allclose(model.mass_matrix(q), M, rtol=0, atol=1e-9)
        np.testing.assert_allclose(model.bias_forces(q, qd), bias, rtol=0, atol=1e-8)


def test_a_continuous_joint_is_one_angle(tmp_path: Path, sim: PyBulletSim) -> None:
    """A ``continuous`` actuated joint (here the UR5's first, rewritten) is one angle in
    ``[-2 pi, 2 pi]`` for the model and the plant alike."""
    text = ROBOTS["ur5"].urdf_path().read_text()
    start = text.index('<joint name="shoulder_pan_joint" type="revolute">')
    path = tmp_path / "ur5_continuous.urdf"
    path.write_text(text[:start] + text[start:].replace('type="revolute"', 'type="continuous"', 1))
    spec = RobotSpec.from_urdf(path, "tool0", name="ur5_continuous")
    assert spec.position_limits[0] == pytest.approx((-2 * np.pi, 2 * np.pi))
    model, plant = RobotModel(spec), ArmSim(sim, spec)
    q = np.array([2.5, -1.0, 1.2, -0.5, 0.4, 0.1])
    M = np.array(sim.client.calculateMassMatrix(plant.body, list(q)))
    np.testing.assert_allclose(model.mass_matrix(q), M, atol=1e-8 * np.abs(M).max())
    np.testing.assert_allclose(model.mass_matrix(q), RobotModel("ur5").mass_matrix(q), atol=1e-12)


_FLOATING = """<robot name="drone">
  <link name="world"/><link name="body"/><link name="tip"/>
  <joint name="free" type="floating"><parent link="world"/><child link="body"/></joint>
  <joint name="tip_joint" type="fixed"><parent link="body"/><child link="tip"/></joint>
</robot>"""


def test_a_urdf_it_cannot_use_gets_a_clear_error(tmp_path: Path) -> None:
    floating = tmp_path / "floating.urdf"
    floating.write_text(_FLOATING)
    with pytest.raises(ValueError, match="'free' is 'floating'"):
        RobotSpec.from_urdf(floating, "tip")
    ur5 = ROBOTS["ur5"].urdf_path()
    with pytest.raises(ValueError, match="no link named 'gripper'"):
        RobotSpec.from_urdf(ur5, "gripper")
    with pytest.raises(ValueError, match="no movable joints named"):
        RobotSpec.from_urdf(ur5, "tool0", joints=("shoulder_pan_joint", "no_such_joint"))
    with pytest.raises(ValueError, match="neither actuated"):
        RobotSpec.from_urdf(ur5, "tool0", joints=("shoulder_pan_joint",))
    with pytest.raises(ValueError, match="robot must be a RobotSpec or one of"):
        gym.make("gpcbf_gym/ArmObstacleTrack-v0", robot="xarm7")
