"""The second plant (MuJoCo), the plant effects and the sensed state (gpcbf_gym/envs/plant.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gpcbf_gym  # noqa: F401
from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.envs.arm_sim import ArmSim
from gpcbf_gym.envs.mujoco_sim import MuJoCoSim
from gpcbf_gym.envs.plant import PlantConfig, SensingConfig, StateSensor
from gpcbf_gym.envs.sim import PyBulletSim
from gpcbf_gym.eval_cli import config_from_argv
from gpcbf_gym.robot import ROBOTS, RobotModel
from gpcbf_gym.scenarios import env_kwargs, read_scenario

DT = 0.002


def _pd_sequence_on_both(name: str, steps: int) -> tuple[float, float]:
    """A PD loop on PyBullet's state; its torques replayed open loop on MuJoCo: the largest
    position and velocity gaps between the two plants."""
    spec = ROBOTS[name]
    n, model = spec.n_joints, RobotModel(spec)
    mujoco_sim, bullet_sim = MuJoCoSim(DT, name), PyBulletSim(DT)
    bullet = ArmSim(bullet_sim, name)
    q0 = spec.home_array
    mujoco_sim.arm.set_state(q0, np.zeros(n))
    bullet.set_state(q0, np.zeros(n))
    gap_q = gap_qd = 0.0
    for k in range(steps):
        q, qd = bullet.state()
        target = q0 + 0.3 * np.sin(np.pi * k * DT + np.arange(n))
        u = model.gravity(q) + model.mass_matrix(q) @ (100.0 * (target - q) - 20.0 * qd)
        u = np.clip(u, -spec.torque_limit_array, spec.torque_limit_array)
        for sim, arm in ((mujoco_sim, mujoco_sim.arm), (bullet_sim, bullet)):
            arm.apply_torque(u)
            sim.step()
        (qm, qdm), (qb, qdb) = mujoco_sim.arm.state(), bullet.state()
        gap_q = max(gap_q, float(np.abs(qm - qb).max()))
        gap_qd = max(gap_qd, float(np.abs(qdm - qdb).max()))
    assert np.allclose(mujoco_sim.arm.tool_position(), bullet.tool_position(), atol=1e-6)
    bullet_sim.close()
    return gap_q, gap_qd


@pytest.mark.parametrize("name", ["ur3", "panda", "so101"])
def test_the_two_backends_agree_on_a_torque_sequence(name: str) -> None:
    gap_q, gap_qd = _pd_sequence_on_both(name, 500)  # 1 s, the arm moving about 0.3 rad
    assert gap_q < 1e-5 and gap_qd < 1e-4


def test_a_mujoco_episode_equals_a_pybullet_one_and_passes_the_env_checker() -> None:
    env = ArmObstacleEnv(task="track", backend="mujoco", episode_s=0.4)
    check_env(env, skip_render_check=True)
    states = {}
    for backend in ("pybullet", "mujoco"):
        env = ArmObstacleEnv(task="track", backend=backend, episode_s=0.4)
        policy = PlannerPIDPolicy.from_env(env)
        observation, info = env.reset(seed=3)
        rows = []
        for _ in range(env.max_steps):
            action, _ = policy.predict(observation)
            observation, _, _, truncated, info = env.step(action)
            rows.append(env.true_state)
        assert truncated and set(info) >= {"cost", "b", "measured_acceleration"}
        states[backend] = np.array(rows)
        env.close()
    np.testing.assert_allclose(states["mujoco"], states["pybullet"], atol=1e-6)


def test_mujoco_renders_the_arm_and_the_obstacles() -> None:
    env = ArmObstacleEnv(task="track", backend="mujoco", render_mode="rgb_array")
    env.reset(seed=0)
    try:
        frame = env.render()
    except RuntimeError as error:  # no OpenGL on this machine: the error says so
        assert "MUJOCO_GL" in str(error)
        pytest.skip(f"no OpenGL context: {error}")
    assert frame is not None and frame.shape == (360, 480, 3) and frame.dtype == np.uint8
    red = (frame[..., 0] > 100) & (frame[..., 1] < 80)  # the sphere is drawn (red)
    assert red.sum() > 100
    with pytest.raises(ValueError, match="GUI"):
        ArmObstacleEnv(backend="mujoco", render_mode="human")


@pytest.mark.parametrize("backend", ["pybullet", "mujoco"])
def test_joint_damping_and_friction_act_on_both_backends(backend: str) -> None:
    rigid = ArmObstacleEnv(task="track", backend=backend)
    plant = ArmObstacleEnv(
        task="track", backend=backend, plant={"joint_damping": 0.3, "coulomb_friction": 0.2}
    )
    x = np.concatenate([ROBOTS["ur3"].home_array, np.full(6, 0.5)])
    gravity = rigid.true_model.gravity(x[:6])
    for env in (rigid, plant):
        env.reset(seed=0)
    qdd_rigid = rigid.measure_acceleration(gravity, state=x)
    qdd_plant = plant.measure_acceleration(gravity, state=x)
    # the joint torques the effects added: they take energy out, and on the heavy base joint
    # they are -(d qd + f) (on the light wrists the friction stops the joint within the step)
    effect = rigid.true_model.mass_matrix(x[:6]) @ (qdd_plant - qdd_rigid)
    assert x[6:] @ effect < 0.0
    assert effect[0] == pytest.approx(-(0.3 * 0.5 + 0.2), rel=0.15)
    # at rest, below the friction, the base joint does not move
    still = np.concatenate([x[:6], np.zeros(6)])
    push = gravity + np.array([0.1, 0, 0, 0, 0, 0])
    assert abs(plant.measure_acceleration(push, state=still)[0]) < 0.2 * abs(
        rigid.measure_acceleration(push, state=still)[0]
    )


def test_what_pybullet_cannot_express_is_refused() -> None:
    with pytest.raises(ValueError, match="armature needs backend='mujoco'"):
        ArmObstacleEnv(plant={"armature": 0.01})
    with pytest.raises(ValueError, match="too large for PyBullet's explicit step"):
        ArmObstacleEnv(robot="so101", plant={"joint_damping": 0.2})
    ArmObstacleEnv(robot="so101", backend="mujoco", plant={"joint_damping": 0.2, "armature": 0.01})


def test_armature_adds_to_the_mass_matrix_on_mujoco() -> None:
    env = ArmObstacleEnv(backend="mujoco", plant={"armature": 0.01})
    env.reset(seed=0)
    x = np.concatenate([ROBOTS["ur3"].home_array, np.zeros(6)])
    u = env.true_model.gravity(x[:6]) + np.array([0, 0, 0, 0, 0, 0.05])
    M = env.true_model.mass_matrix(x[:6]) + 0.01 * np.eye(6)
    qdd = env.measure_acceleration(u, state=x)
    np.testing.assert_allclose(
        qdd, np.linalg.solve(M, u - env.true_model.gravity(x[:6])), atol=1e-6
    )


def test_the_actuator_lag_delays_the_torque() -> None:
    lag = 0.01
    env = ArmObstacleEnv(backend="mujoco", plant={"actuator_lag_s": lag})
    rigid = ArmObstacleEnv(backend="mujoco")
    for e in (env, rigid):
        e.reset(seed=0)
        e.step(np.full(6, 0.2))
    # after one 2 ms step the lagged plant has seen 1 - exp(-dt / T) of the step in torque
    factor = -np.expm1(-DT / lag)
    moved, full = env.true_state[6:], rigid.true_state[6:]
    at_rest = ArmObstacleEnv(backend="mujoco")
    at_rest.reset(seed=0)
    at_rest.step(np.zeros(6))
    gravity_only = at_rest.true_state[6:]
    np.testing.assert_allclose(
        moved - gravity_only, factor * (full - gravity_only), rtol=0.02, atol=1e-9
    )


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"joint_damping": -0.1}, ">= 0"),
        ({"coulomb_friction": [0.1, np.nan]}, "one per joint"),
        ({"actuator_lag_s": np.inf}, "finite"),
        ({"friction": 0.1}, "unknown plant keys"),
        ({"joint_damping": [0.1, 0.2]}, "2 values for 6 joints"),
        ({"coulomb_friction": [True] * 6}, "real numbers"),
        ({"armature": "0.01"}, "real numbers"),
    ],
)
def test_bad_plant_values_are_refused(bad: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ArmObstacleEnv(plant=bad)


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"encoder_counts_per_rev": 8}, ">= 16"),
        ({"encoder_counts_per_rev": 1000.5}, "integer"),
        ({"velocity": "observer"}, "one of"),
        ({"velocity_filter": 0.0}, r"\(0, 1\]"),
        ({"latency_steps": -1}, ">= 0"),
        ({"delay": 1}, "unknown sensing keys"),
    ],
)
def test_bad_sensing_values_are_refused(bad: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ArmObstacleEnv(sensing=bad)


def test_the_sensor_quantises_differentiates_and_delays() -> None:
    config = SensingConfig(encoder_counts_per_rev=65536, velocity="difference", latency_steps=2)
    sensor = StateSensor(config, 2, DT)
    step = 2 * np.pi / 65536
    sensor.reset(np.array([0.3, -0.2]), np.zeros(2))
    start = sensor.state
    assert np.all(np.abs(start[:2] - np.array([0.3, -0.2])) <= step / 2 + 1e-15)
    assert np.allclose(start[:2] / step, np.round(start[:2] / step))
    q = np.array([0.3, -0.2])
    for k in range(1, 4):
        q = q + np.array([1.0, -0.5]) * DT  # 1 and -0.5 rad/s
        sensor.sample(q, np.array([1.0, -0.5]))
        if k < 3:  # two steps of latency: still the start
            np.testing.assert_array_equal(sensor.state, start)
    # the state of two samples ago: the first sample's, its velocity the filtered difference
    seen = sensor.state
    assert np.all(np.abs(seen[:2] - (np.array([0.3, -0.2]) + np.array([1.0, -0.5]) * DT)) <= step)
    # alpha = 0.3 of the first difference of quantised positions (1 rad/s to a count per step)
    assert seen[2:] == pytest.approx(0.3 * np.array([1.0, -0.5]), abs=0.3 * step / DT)


def test_the_env_shows_the_sensed_state_and_judges_the_true_one() -> None:
    sensing = {"encoder_counts_per_rev": 4096, "velocity": "difference", "latency_steps": 1}
    env = ArmObstacleEnv(task="track", sensing=sensing)
    observation, _ = env.reset(seed=0)
    policy = PlannerPIDPolicy.from_env(env)
    for _ in range(50):
        before = env.true_state
        action, _ = policy.predict(observation)
        observation, _, _, _, info = env.step(action)
    n = env.n_joints
    sensed, true = env.state, env.true_state
    assert not np.allclose(sensed, true)  # a step old, quantised, velocity estimated
    assert np.allclose(sensed[:n] / (2 * np.pi / 4096), np.round(sensed[:n] / (2 * np.pi / 4096)))
    assert np.abs(sensed[:n] - before[:n]).max() <= np.pi / 4096 + 1e-12  # one step late
    np.testing.assert_allclose(observation[:n], sensed[:n], atol=1e-6)  # float32
    assert info["tool_position"] == pytest.approx(env.true_model.tool_position(true[:n]))


def test_plant_and_sensing_pass_through_scenarios_and_the_eval_command_line(tmp_path) -> None:
    fields = {
        "task": "track",
        "backend": "mujoco",
        "plant": {"joint_damping": 0.2, "coulomb_friction": [0.3] * 6, "armature": 0.01},
        "sensing": {"encoder_counts_per_rev": 16384, "velocity": "difference"},
    }
    scenario = read_scenario(fields)
    kwargs = env_kwargs(scenario)
    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0", **kwargs).unwrapped
    assert env.backend == "mujoco" and env.plant.armature == 0.01
    assert env.sensing.velocity == "difference"
    path = tmp_path / "plant.json"
    path.write_text(__import__("json").dumps(fields))
    config = config_from_argv(["--scenario", str(path)])
    assert config.backend == "mujoco" and config.plant == PlantConfig.of(fields["plant"])
    assert config_from_argv(config.to_argv()) == config.__class__(
        **{**config.__dict__, "scenario": None}
    )
    with pytest.raises(ValueError, match="backend must be one of"):
        read_scenario({"task": "track", "backend": "gazebo"})


@pytest.mark.slow
def test_the_gp_filter_keeps_a_sensed_mujoco_plant_with_friction_out(tmp_path) -> None:
    from gpcbf_gym.evaluate import main

    plant = '{"joint_damping": 0.2, "coulomb_friction": 0.3, "armature": 0.01}'
    sensing = '{"encoder_counts_per_rev": 16384, "velocity": "difference", "latency_steps": 1}'
    argv = ["--backend", "mujoco", "--plant", plant, "--sensing", sensing]
    assert main([*argv, "--smoke", "--controllers", "gp", "--out", str(tmp_path)]) == 0
    results = __import__("json").loads((tmp_path / "results.json").read_text())
    gp = results["controllers"]["gp"]
    assert gp["violation_steps"] == 0 and gp["infeasible_steps"] == 0
    assert gp["solver_failure_steps"] == 0
    assert results["scenario"]["backend"] == "mujoco"
    assert results["scenario"]["plant"]["armature"] == 0.01


def test_random_plant_draws_stay_in_their_ranges_and_build_envs() -> None:
    from gpcbf_gym.scenarios import PLANT_RANGES, scenarios_from

    scenarios = scenarios_from(
        "random:4:track:mujoco,random:4:reach:sensed,random:2:track:so101:sensed"
    )
    assert [s["backend"] for s in scenarios] == ["mujoco"] * 4 + ["pybullet"] * 6
    for s in scenarios:
        plant, sensing = s["plant"], s["sensing"]
        assert 0.0 <= plant["joint_damping"] <= PLANT_RANGES["joint_damping"][1]
        assert 2**12 <= sensing["encoder_counts_per_rev"] <= 2**16
        assert 0 <= sensing["latency_steps"] <= 2 and sensing["velocity"] == "difference"
        assert (plant["armature"] > 0.0) == (s["backend"] == "mujoco")
    # every PyBullet draw is one PyBullet can run: its damping below the stability bound
    for s in scenarios[4:]:
        ArmObstacleEnv(**env_kwargs(s)).close()
    # the other fields are those of the sphere draw with the same index
    spheres = scenarios_from("random:4:track")
    assert [s["mass_scale"] for s in scenarios[:4]] == [s["mass_scale"] for s in spheres]


def test_seeded_runs_repeat_on_mujoco_with_a_sensed_lagged_plant() -> None:
    kwargs = {
        "task": "reach",
        "backend": "mujoco",
        "plant": {"coulomb_friction": 0.2, "actuator_lag_s": 0.004},
        "sensing": {"encoder_counts_per_rev": 4096, "velocity": "difference", "latency_steps": 2},
        "noise_std": 0.01,
        "episode_s": 0.2,
    }
    runs = []
    for _ in range(2):
        env = ArmObstacleEnv(**kwargs)
        observation, _ = env.reset(seed=7)
        rows = [observation]
        for k in range(env.max_steps):
            observation, _, _, _, info = env.step(np.full(6, 0.05 * np.sin(k)))
            rows += [observation, info["measured_acceleration"]]
        runs.append(np.concatenate([np.ravel(r) for r in rows]))
    np.testing.assert_array_equal(runs[0], runs[1])
    check_env(ArmObstacleEnv(**kwargs), skip_render_check=True)


@pytest.mark.parametrize("backend", ["pybullet", "mujoco"])
def test_the_oracle_knows_the_plant_s_damping_friction_and_armature(backend: str) -> None:
    from gpcbf_gym.wrappers.safety_filter import uncertainty_for

    plant = {"joint_damping": 0.2, "coulomb_friction": 0.3}
    if backend == "mujoco":
        plant["armature"] = 0.01
    env = ArmObstacleEnv(backend=backend, plant=plant)
    env.reset(seed=0)
    x = np.concatenate([ROBOTS["ur3"].home_array, np.array([0.5, -0.4, 0.3, 0.6, -0.5, 0.4])])
    u = np.array([5.0, 3.0, 1.0, 0.5, -0.3, 0.2])
    measured = env.measure_acceleration(u, state=x)  # every joint sliding
    f0, g0 = env.nominal_model.acceleration_terms(x)

    def predicted(source: object) -> np.ndarray:
        bounds = source.row_bounds(x, np.eye(6))  # type: ignore[attr-defined]
        return f0 + g0 @ u + bounds.drift_lower + bounds.m @ u

    aware = uncertainty_for("oracle", env)
    rigid = uncertainty_for("oracle", ArmObstacleEnv(backend=backend))
    assert aware.knows_plant and not rigid.knows_plant  # type: ignore[attr-defined]
    error_aware = np.abs(predicted(aware) - measured)
    error_rigid = np.abs(predicted(rigid) - measured)
    # PyBullet's plant is the oracle's exactly while sliding; MuJoCo's soft friction nearly
    assert np.all(error_aware < 0.05 * error_rigid)
    if backend == "pybullet":
        np.testing.assert_allclose(predicted(aware), measured, atol=1e-6)
