"""End-to-end claims of the GP-HOCBF filter on the simulated UR3 (slow)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401
from gpcbf_gym.agents import (
    PlannerPIDPolicy,
    ResolvedRateCommander,
    VelocityCommandConfig,
    VelocityCommandPolicy,
)
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import (
    GPFitConfig,
    GPUncertainty,
    collect,
    fit_uncertainty,
    load_uncertainty,
)
from gpcbf_gym.learning.uncertainty import LearnedUncertainty
from gpcbf_gym.robot import VELOCITY_LIMITS, model_uncertainty_along
from gpcbf_gym.rollout import Trajectory, rollout, summarise
from gpcbf_gym.safety import FilterConfig
from gpcbf_gym.wrappers import SafetyFilter, make_gp_filter

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def track_model() -> GPUncertainty:
    env = ArmObstacleEnv(task="track")
    return fit_uncertainty(collect(env, PlannerPIDPolicy.from_env(env), episodes=2), GPFitConfig())


@pytest.fixture(scope="module")
def track_runs(track_model: GPUncertainty) -> dict[str, Trajectory]:
    runs = {}
    for mode in ("pid", "nominal", "gp", "oracle"):
        env: gym.Env = ArmObstacleEnv(task="track")
        policy = PlannerPIDPolicy.from_env(env)
        if mode != "pid":
            env = SafetyFilter(env, mode=mode, uncertainty=track_model if mode == "gp" else None)
        runs[mode] = rollout(env, policy, seed=0)
    return runs


def test_track_pid_and_nominal_enter_gp_and_oracle_do_not(track_runs: dict) -> None:
    rows = {mode: summarise(tr) for mode, tr in track_runs.items()}
    print(
        "\n| mode | min b (m^2) | cost steps | min distance (m) | tracking RMSE (m) "
        "| mean ||u_safe - u_nom|| (Nm) | infeasible |"
    )
    for mode, r in rows.items():
        print(
            f"| {mode} | {r['min_b']:.2e} | {r['violation_steps']} | {r['min_distance_m']:.4f} "
            f"| {r['tracking_rmse_m']:.4f} | {r['mean_intervention_nm']:.3f} "
            f"| {r['infeasible_steps']} |"
        )
    assert rows["pid"]["min_b"] < 0 and rows["nominal"]["min_b"] < 0
    assert rows["gp"]["min_b"] >= 0 and rows["oracle"]["min_b"] >= 0
    assert rows["gp"]["infeasible_steps"] == 0


def test_gp_still_tracks_away_from_the_obstacle(track_runs: dict) -> None:
    pid, gp = track_runs["pid"], track_runs["gp"]
    env = ArmObstacleEnv(task="track")
    centre, radius = env.obstacle.center_array, env.obstacle.radius
    far = np.linalg.norm(gp.target - centre, axis=1) > radius + 0.08  # 8 cm from the surface
    err_gp = np.linalg.norm(gp.tool - gp.target, axis=1)[far]
    err_pid = np.linalg.norm(pid.tool - pid.target, axis=1)[far]
    print(
        f"away from the obstacle ({far.sum()} steps): RMSE gp {np.sqrt(np.mean(err_gp**2)):.4f} "
        f"m, pid {np.sqrt(np.mean(err_pid**2)):.4f} m"
    )
    assert far.sum() > 500
    assert np.sqrt(np.mean(err_gp**2)) < np.sqrt(np.mean(err_pid**2)) + 0.005


def test_gp_bounds_cover_the_filtered_closed_loop(
    track_runs: dict, track_model: GPUncertainty
) -> None:
    env = ArmObstacleEnv(task="track")
    tr = track_runs["gp"]
    X, U = tr.x[::10], tr.u_safe[::10]
    Da, Delta = model_uncertainty_along(env.true_model, env.nominal_model, X, U)
    mean, std = track_model.drift_gp.predict(X)
    inside_da = np.abs(Da - mean) <= 2 * std
    mean, std = track_model.total_gp.predict(np.hstack([X, U]))
    inside_delta = np.abs(Delta - mean) <= 2 * std
    print(f"closed-loop coverage: Da {np.mean(inside_da):.3f}, Delta {np.mean(inside_delta):.3f}")
    assert np.mean(inside_da) >= 0.9 and np.mean(inside_delta) >= 0.9


REACH_EPISODES = 3


@pytest.fixture(scope="module")
def reach_model(tmp_path_factory: pytest.TempPathFactory) -> LearnedUncertainty:
    path = tmp_path_factory.mktemp("reach") / "reach.gpu.npz"
    make_gp_filter(gym.make("gpcbf_gym/UR3ObstacleReach-v0"), save_path=path, episodes=3)
    return load_uncertainty(path)


def test_gp_filter_keeps_random_actions_out_of_the_obstacle_on_reach(
    reach_model: LearnedUncertainty,
) -> None:
    filtered = SafetyFilter(gym.make("gpcbf_gym/UR3ObstacleReach-v0"), "gp", reach_model)
    filtered.action_space.seed(0)
    total_cost, infeasible = 0.0, 0
    for episode in range(REACH_EPISODES):
        filtered.reset(seed=1000 + episode)
        done = False
        while not done:
            _, _, terminated, truncated, info = filtered.step(filtered.action_space.sample())
            done = terminated or truncated
            total_cost += info["cost"]
            infeasible += not info["safety"]["feasible"]
    print(
        f"random actions, gp filter, {REACH_EPISODES} Reach episodes: cost {total_cost}, "
        f"infeasible steps {infeasible}"
    )
    assert total_cost == 0.0


def _max_joint_speed_ratio(config: FilterConfig | None, steps: int = 400) -> float:
    env = SafetyFilter(gym.make("gpcbf_gym/UR3ObstacleReach-v0"), "oracle", config=config)
    env.action_space.seed(0)
    env.reset(seed=7)
    ratio = 0.0
    for _ in range(steps):
        env.step(env.action_space.sample())
        qd = env.unwrapped.state[6:]  # type: ignore[attr-defined]
        ratio = max(ratio, float(np.max(np.abs(qd) / VELOCITY_LIMITS)))
    env.close()
    return ratio


def test_joint_speed_rows_keep_random_torques_within_the_speed_limits() -> None:
    """Random torques spin the wrists far past the UR3's limits; the speed rows stop that."""
    unguarded = _max_joint_speed_ratio(None)
    guarded = _max_joint_speed_ratio(FilterConfig(joint_speed_limits=tuple(VELOCITY_LIMITS)))
    print(f"max |qd| / limit under random torques: {unguarded:.2f} without, {guarded:.3f} with")
    assert unguarded > 2.0
    assert guarded <= 1.01


def _commanded_reach(
    mode: str, model: LearnedUncertainty | None, seeds: range
) -> tuple[float, int]:
    """Total cost steps and successes of the straight-at-the-goal velocity commander."""
    policy = VelocityCommandPolicy(ResolvedRateCommander(), VelocityCommandConfig(), 0.002)
    cost, successes = 0.0, 0
    for seed in seeds:
        env: gym.Env = gym.make("gpcbf_gym/UR3ObstacleReach-v0")
        if mode != "none":
            env = SafetyFilter(env, mode, model)
        trajectory = rollout(env, policy, seed=seed)
        cost += float(trajectory.cost.sum())
        successes += int(np.linalg.norm(trajectory.tool[-1] - trajectory.target[-1]) < 0.02)
        env.close()
    return cost, successes


def test_gp_filter_steers_a_velocity_commander_around_the_obstacle(
    reach_model: LearnedUncertainty,
) -> None:
    """Velocity commands straight at the goal: unfiltered they cut through the sphere; behind
    the gp filter (guarding the PID's torques) the tool goes around it and still arrives."""
    seeds = range(5)
    cost_none, reached_none = _commanded_reach("none", None, seeds)
    cost_gp, reached_gp = _commanded_reach("gp", reach_model, seeds)
    print(
        f"straight-line commander, 5 Reach episodes: cost steps {cost_none:.0f} unfiltered "
        f"({reached_none} reached), {cost_gp:.0f} with the gp filter ({reached_gp} reached)"
    )
    assert cost_none > 0 and reached_none == 5
    assert cost_gp == 0.0 and reached_gp >= 4


@pytest.mark.slow
def test_sampled_data_row_keeps_the_oracle_out_where_the_continuous_row_touched() -> None:
    """Random Track scenario 0 of benchmarks/random_scenarios.py: sliding along the sphere, the
    continuous-time row let the exact-model filter in by 0.02 mm (semi-implicit steps)."""
    kwargs = {
        "mass_scale": 0.823,
        "coriolis_scale": 0.781,
        "noise_std": 0.0008,
        "obstacle_center": (0.3113, 0.1289, 0.1378),
        "obstacle_radius": 0.0592,
    }
    inside = {}
    for flag in (False, True):
        env = SafetyFilter(
            gym.make("gpcbf_gym/UR3ObstacleTrack-v0", **kwargs),
            "oracle",
            config=FilterConfig(sampled_data=flag),
        )
        inside[flag] = summarise(rollout(env, PlannerPIDPolicy.from_env(env)))["violation_steps"]
    print(f"oracle steps inside: continuous row {inside[False]}, sampled-data row {inside[True]}")
    assert inside[False] > 0 and inside[True] == 0
