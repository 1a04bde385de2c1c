"""Planner, PID tracker and the baseline policy."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from gpcbf_gym import ENV_IDS
from gpcbf_gym.agents import (
    CBFVelocityPlanner,
    PIDGains,
    PIDTracker,
    PlannerConfig,
    PlannerPIDPolicy,
    minimum_jerk,
)
from gpcbf_gym.agents.planner import Plan
from gpcbf_gym.barrier import Sphere, barrier_terms
from gpcbf_gym.envs import HOME_Q, ArmObstacleEnv, TrackTask
from gpcbf_gym.robot import TORQUE_LIMITS, UR3_CONTROL_POINTS, VELOCITY_LIMITS, RobotModel
from gpcbf_gym.rollout import rollout, summarise


@pytest.fixture(scope="module")
def track_plan() -> tuple[TrackTask, Plan]:
    robot = RobotModel()
    task = TrackTask(robot)
    plan = CBFVelocityPlanner(robot, [task.obstacle]).plan(
        task.q0, task.target, task.duration_s, 0.002
    )
    return task, plan


def test_track_plan_is_safe_and_ends_on_the_reference(track_plan: tuple[TrackTask, Plan]) -> None:
    task, plan = track_plan
    assert len(plan) == 1500
    assert plan.b.min() >= -1e-6
    assert not plan.infeasible.any()
    assert np.linalg.norm(plan.tool[-1] - task.target(plan.t[-1])[0]) < 0.01
    # the reference itself goes 8 cm into the obstacle: the plan had to deviate from it
    reference_b = [task.obstacle.barrier(p) for p in plan.reference]
    assert min(reference_b) < -0.002
    assert np.all(np.abs(plan.qd) <= VELOCITY_LIMITS + 1e-9)  # the robot's, by default


def test_plan_without_obstacle_follows_the_reference() -> None:
    robot = RobotModel()
    task = TrackTask(robot)
    plan = CBFVelocityPlanner(robot, []).plan(task.q0, task.target, task.duration_s, 0.002)
    error = np.linalg.norm(plan.tool - plan.reference, axis=1)
    rms = float(np.sqrt(np.mean(error**2)))
    print(f"obstacle-free planned tool path: RMS error to P(t) {1e3 * rms:.3f} mm")
    assert rms < 2e-3


def test_planner_respects_several_obstacles() -> None:
    robot = RobotModel()
    task = TrackTask(robot)
    p0 = robot.tool_position(HOME_Q)
    spheres = [
        Sphere(tuple(p0 + [0.0, 0.0, -0.15]), 0.04),
        Sphere(tuple(p0 + [0.02, 0.0, -0.06]), 0.03),
    ]
    plan = CBFVelocityPlanner(robot, spheres).plan(task.q0, task.target, task.duration_s, 0.002)
    assert plan.b.shape == (1500, 2)
    assert plan.b.min() >= -1e-6
    assert all(min(s.barrier(p) for p in plan.reference) < 0 for s in spheres)


def test_safe_velocity_is_the_projection_onto_the_cbf_half_space(robot: RobotModel) -> None:
    """With a loose box the QP has a closed form: qd_des + max(0, rhs - a qd_des) a / |a|^2."""
    q = HOME_Q + 0.1
    p = robot.tool_position(q)
    sphere = Sphere(tuple(p + [0.0, 0.0, -0.06]), 0.05)
    planner = CBFVelocityPlanner(robot, [sphere], PlannerConfig(velocity_limits=(100.0,) * 6))
    rng = np.random.default_rng(0)
    J = robot.tool_jacobian(q)
    a = 2.0 * (p - sphere.center_array) @ J
    rhs = -planner.config.alpha * sphere.barrier(p)
    active = 0
    for _ in range(20):
        qd_des = rng.normal(0.0, 1.0, 6)
        qd, feasible = planner.safe_velocity(q, qd_des)
        expected = qd_des + max(0.0, rhs - a @ qd_des) / (a @ a) * a
        active += bool(rhs - a @ qd_des > 0)
        assert feasible
        np.testing.assert_allclose(qd, expected, atol=1e-5)
        assert a @ qd >= rhs - 1e-6
    assert 0 < active < 20  # both cases were exercised


def test_safe_velocity_by_daqp_equals_the_cvxpy_reference(robot: RobotModel) -> None:
    """Two rows and the box active together: DAQP's answer is Clarabel's on the same QP."""
    q = HOME_Q + 0.1
    p = robot.tool_position(q)
    spheres = [Sphere(tuple(p + [0.0, 0.0, -0.06]), 0.05), Sphere(tuple(p + [0.05, 0, 0]), 0.04)]
    planner = CBFVelocityPlanner(robot, spheres)
    rng = np.random.default_rng(3)
    solved = 0
    for _ in range(40):
        qd_des = rng.normal(0.0, 2.0, 6)
        A, b = planner._constraint(q)
        rhs = -planner.config.alpha * b
        clipped = np.clip(qd_des, -planner._limits, planner._limits)
        if np.all(A @ clipped >= rhs):
            continue
        qd, feasible = planner.safe_velocity(q, qd_des)
        planner._qd_des.value, planner._A.value, planner._rhs.value = qd_des, A, rhs
        planner._hard.solve(solver="CLARABEL")
        assert feasible and planner._hard.status == "optimal"
        np.testing.assert_allclose(qd, planner._qd.value, atol=1e-6)
        assert np.all(A @ qd >= rhs - 1e-9) and np.all(np.abs(qd) <= planner._limits + 1e-9)
        solved += 1
    assert solved > 10


def test_planning_rows_are_the_barrier_terms_a_and_b(robot: RobotModel) -> None:
    """The shield's lean rows (position and Jacobian only, no other barrier term) are
    ``barrier_terms``' ``a`` and ``b`` at every sphere, for the tool alone and for control
    points (each sphere inflated by the point's radius, point-major), to rounding."""
    rng = np.random.default_rng(5)
    points = tuple(UR3_CONTROL_POINTS.values())[:3]
    zero = np.zeros(6)
    for _ in range(20):
        q = HOME_Q + rng.normal(0.0, 0.4, 6)
        p = robot.tool_position(q)
        spheres = [
            Sphere(tuple(p + rng.normal(0.0, 0.1, 3)), 0.03),
            Sphere(tuple(p + rng.normal(0.0, 0.1, 3)), 0.05),
        ]
        planner = CBFVelocityPlanner(robot, spheres)
        A, b = planner._constraint(q)
        rows = [barrier_terms(s, robot.tool_kinematics(q, zero), zero) for s in spheres]
        assert A.shape == (2, 6) and b.shape == (2,)
        np.testing.assert_allclose(A, np.array([row.a for row in rows]), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(b, np.array([row.b for row in rows]), rtol=1e-12, atol=1e-15)
        with_points = CBFVelocityPlanner(robot, spheres, points=points)
        A, b = with_points._constraint(q)
        rows = [
            barrier_terms(s.inflated(point.radius), kin, zero)
            for point, kin in zip(points, robot.points_kinematics(q, zero, points), strict=True)
            for s in spheres
        ]
        assert A.shape == (6, 6) and b.shape == (6,)
        np.testing.assert_allclose(A, np.array([row.a for row in rows]), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(b, np.array([row.b for row in rows]), rtol=1e-12, atol=1e-15)
        assert with_points._barriers(q, p) == pytest.approx(b.tolist(), rel=1e-12, abs=1e-15)


def test_infeasible_step_is_flagged_and_best_effort(robot: RobotModel) -> None:
    q = HOME_Q.copy()
    p = robot.tool_position(q)
    inside = Sphere(tuple(p + [0.0, 0.0, -0.01]), 0.05)  # tool 1 cm from the centre
    limits = (0.01,) * 6
    planner = CBFVelocityPlanner(robot, [inside], PlannerConfig(velocity_limits=limits))
    qd, feasible = planner.safe_velocity(q, np.zeros(6))
    assert not feasible
    a = 2.0 * (p - inside.center_array) @ robot.tool_jacobian(q)
    best_row = np.abs(a) @ np.asarray(limits)  # max of a qd over the box
    assert np.all(np.abs(qd) <= 0.01 + 1e-7)
    assert a @ qd == pytest.approx(best_row, rel=1e-3)


def test_plan_records_infeasible_steps(robot: RobotModel, monkeypatch: pytest.MonkeyPatch) -> None:
    task = TrackTask(robot)
    planner = CBFVelocityPlanner(robot, [task.obstacle])
    original = planner.safe_velocity
    calls = {"n": 0}

    def flaky(q: np.ndarray, qd_des: np.ndarray) -> tuple[np.ndarray, bool]:
        calls["n"] += 1
        qd, feasible = original(q, qd_des)
        return qd, feasible and calls["n"] != 7

    monkeypatch.setattr(planner, "safe_velocity", flaky)
    plan = planner.plan(task.q0, task.target, 0.02, 0.002)
    assert np.flatnonzero(plan.infeasible).tolist() == [6]


def test_start_inside_the_obstacle_raises(robot: RobotModel) -> None:
    p = robot.tool_position(HOME_Q)
    planner = CBFVelocityPlanner(robot, [Sphere(tuple(p), 0.05)])
    with pytest.raises(ValueError, match="inside the obstacle"):
        planner.plan(HOME_Q, lambda t: (p, np.zeros(3)), 1.0, 0.002)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"gamma": 0.0},
        {"alpha": -1.0},
        {"velocity_limits": (1.0, 0.0)},
        {"alpha": np.nan},
        {"posture_gain": -1.0},
    ],
)
def test_planner_config_rejects_bad_values(kwargs: dict) -> None:
    with pytest.raises(ValueError, match="PlannerConfig"):
        PlannerConfig(**kwargs)


def test_planner_refuses_velocity_limits_of_another_arm() -> None:
    with pytest.raises(ValueError, match="5 numbers for the 6 joints of ur3"):
        CBFVelocityPlanner(RobotModel(), [], PlannerConfig(velocity_limits=(1.0,) * 5))


def test_minimum_jerk_reference() -> None:
    start, goal = np.array([0.1, 0.2, 0.3]), np.array([0.3, 0.0, 0.2])
    reference = minimum_jerk(start, goal, 2.0)
    np.testing.assert_allclose(reference(0.0)[0], start)
    np.testing.assert_allclose(reference(2.0)[0], goal)
    np.testing.assert_allclose(reference(5.0)[0], goal)
    np.testing.assert_allclose(reference(0.0)[1], 0.0)
    np.testing.assert_allclose(reference(2.0)[1], 0.0)
    np.testing.assert_allclose(reference(1.0)[0], (start + goal) / 2)
    h = 1e-6
    numeric = (reference(0.7 + h)[0] - reference(0.7 - h)[0]) / (2 * h)
    np.testing.assert_allclose(reference(0.7)[1], numeric, atol=1e-6)


def test_pid_terms_saturation_and_anti_windup() -> None:
    gains = PIDGains(kp=(10.0,) * 6, kd=(1.0,) * 6, ki=(100.0,) * 6)
    pid = PIDTracker(gains, dt=0.01)
    zero = np.zeros(6)
    np.testing.assert_array_equal(pid.torque(zero, zero, zero, zero), 0.0)
    u = pid.torque(zero, zero, np.full(6, 0.01), np.full(6, 0.5))
    np.testing.assert_allclose(u, 10 * 0.01 + 1 * 0.5 + 100 * 0.01 * 0.01)
    pid.reset()
    for _ in range(50):  # huge error: the output saturates and the integral must not grow
        u = pid.torque(zero, zero, np.full(6, 100.0), zero)
    np.testing.assert_allclose(u, TORQUE_LIMITS)
    np.testing.assert_array_equal(pid.integral, 0.0)
    pid.reset()
    for _ in range(2000):  # moderate error, long time: the integral torque is capped
        pid.torque(zero, zero, np.full(6, 0.1), zero)
    np.testing.assert_allclose(100.0 * pid.integral, 0.5 * TORQUE_LIMITS)


@pytest.mark.parametrize("kwargs", [{"kp": (-1.0,) * 6}, {"kd": (1.0,) * 3}, {"ki": (np.inf,) * 6}])
def test_pid_gains_reject_bad_values(kwargs: dict) -> None:
    with pytest.raises(ValueError, match="PIDGains"):
        PIDGains(**kwargs)


JOINT_RMSE_BOUND_RAD = 0.03
"""Stated bound on the RMS joint tracking error of the PID on the true plant (Track task)."""


@pytest.mark.slow
def test_pid_tracks_the_plan_on_the_true_plant_but_is_not_safe() -> None:
    env = ArmObstacleEnv(task="track")
    policy = PlannerPIDPolicy.from_env(env)
    observation, _ = env.reset(seed=0)
    errors, b_values, cost_steps, start = [], [], 0, np.array([True])
    for k in range(env.max_steps):
        action, _ = policy.predict(observation, episode_start=start)
        start = np.array([False])
        observation, _, _, truncated, info = env.step(action)
        plan = policy._episodes[0].plan  # type: ignore[union-attr]
        errors.append(env.state[:6] - plan.q[min(k + 1, len(plan) - 1)])
        b_values.append(info["b"])
        cost_steps += int(info["cost"])
    assert truncated
    rmse = float(np.sqrt(np.mean(np.square(errors))))
    print(
        f"PID on the true plant: joint RMSE {rmse:.4f} rad, min b {min(b_values):.2e} m^2, "
        f"{cost_steps} steps with cost 1"
    )
    assert rmse < JOINT_RMSE_BOUND_RAD
    assert min(b_values) < 0.0 and cost_steps > 0  # the PID alone enters the obstacle


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_baseline_passes_through_sb3_evaluate_policy(env_id: str) -> None:
    env = Monitor(gym.make(env_id, episode_s=0.3))
    policy = PlannerPIDPolicy.from_env(env)
    rewards, lengths = evaluate_policy(
        policy,
        env,
        n_eval_episodes=2,
        return_episode_rewards=True,  # type: ignore[arg-type]
    )
    assert lengths == [150, 150]
    assert all(np.isfinite(rewards))
    env.close()


def test_baseline_replans_on_reset_and_batches() -> None:
    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.1)
    policy = PlannerPIDPolicy.from_env(env)
    obs0, _ = env.reset(seed=0)
    obs1, _ = env.reset(seed=1)
    actions, _ = policy.predict(np.stack([obs0, obs1]), episode_start=np.array([True, True]))
    assert actions.shape == (2, 6) and actions.dtype == np.float32
    assert np.all(np.abs(actions) <= 1.0)
    plans = [e.plan for e in policy._episodes]  # type: ignore[union-attr]
    for plan, obs in zip(plans, (obs0, obs1), strict=True):
        np.testing.assert_allclose(plan.q[0], obs[:6], atol=1e-6)
        np.testing.assert_allclose(plan.reference[0], obs[12:15], atol=1e-6)
    env.reset(seed=2)  # a new episode in slot 0: re-planned only when episode_start says so
    policy.predict(np.stack([obs1, obs1]), episode_start=np.array([False, False]))
    assert policy._episodes[0].plan is plans[0]  # type: ignore[union-attr]
    policy.predict(np.stack([obs1, obs1]), episode_start=np.array([True, False]))
    assert policy._episodes[0].plan is not plans[0]  # type: ignore[union-attr]
    np.testing.assert_allclose(policy._episodes[0].plan.q[0], obs1[:6], atol=1e-6)  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="observation"):
        policy.predict(np.zeros(21))
    with pytest.raises(ValueError, match="finite"):
        policy.predict(np.full(22, np.nan))
    env.close()


def test_predict_without_episode_start_continues_the_episode() -> None:
    """``action, _ = policy.predict(obs)`` in a plain loop used to re-plan and reset the PID on
    every call (about 1 s per step, and another controller)."""
    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.05)
    plain, marked = PlannerPIDPolicy.from_env(env), PlannerPIDPolicy.from_env(env)
    obs, _ = env.reset(seed=3)
    first = None
    for k in range(10):
        action, _ = plain.predict(obs)
        expected, _ = marked.predict(obs, episode_start=np.array([k == 0]))
        np.testing.assert_array_equal(action, expected)
        first = first or plain._episodes[0]
        assert plain._episodes[0] is first  # the same plan and PID, stepped on
        obs, *_ = env.step(action)
    assert first is not None and first.step == 10
    plain.reset()  # an explicit reset starts a new episode
    plain.predict(obs)
    assert plain._episodes[0] is not first and plain._episodes[0].step == 1  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="episode_start"):
        plain.predict(np.stack([obs, obs]), episode_start=np.array([True]))
    env.close()


@pytest.mark.parametrize(("env_id", "reported"), [("Reach", True), ("Track", False)])
def test_rollout_records_success_where_the_task_reports_it(env_id: str, reported: bool) -> None:
    env = gym.make(f"gpcbf_gym/UR3Obstacle{env_id}-v0", episode_s=0.02)
    trajectory = rollout(env, PlannerPIDPolicy.from_env(env), seed=0)
    summary = summarise(trajectory)
    if reported:
        assert set(np.unique(trajectory.success)) <= {0.0, 1.0} and summary["success"] == 0.0
    else:
        assert np.all(np.isnan(trajectory.success)) and np.isnan(summary["success"])
    env.close()


def test_the_posture_term_moves_in_the_null_space_only() -> None:
    """``posture_gain > 0`` changes the joint velocity but not the tool velocity it makes."""
    panda = RobotModel("panda")
    q = panda.spec.home_array + np.array([0.3, -0.2, 0.1, 0.2, -0.3, 0.1, 0.2])
    P, Pdot = panda.tool_position(q) + np.array([0.02, 0.0, -0.01]), np.array([0.0, 0.1, 0.0])
    plain = CBFVelocityPlanner(panda, []).desired_velocity(q, P, Pdot)
    pulled = CBFVelocityPlanner(panda, [], PlannerConfig(posture_gain=2.0)).desired_velocity(
        q, P, Pdot
    )
    J = panda.tool_jacobian(q)
    np.testing.assert_allclose(J @ pulled, J @ plain, atol=1e-10)
    assert np.linalg.norm(pulled - plain) > 0.05
    home = panda.spec.home_array
    assert np.dot(pulled - plain, home - q) > 0.0  # toward home


def test_every_arm_gets_its_own_pid_gains() -> None:
    assert PIDGains.for_robot("ur3") == PIDGains()  # the first release's
    for name in ("ur5", "panda", "so101"):
        gains = PIDGains.for_robot(name)
        spec = RobotModel(name).spec
        assert gains.n_joints == spec.n_joints
        np.testing.assert_array_equal(gains.torque_limits, spec.torque_limits)
        kp = np.asarray(gains.kp)
        assert kp.min() >= 0.015 * kp.max() - 1e-12  # the light wrists are floored
    with pytest.raises(ValueError, match="one per joint"):
        PIDGains(kp=(1.0,) * 7)  # the other fields are the UR3's 6
