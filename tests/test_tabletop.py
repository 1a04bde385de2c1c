"""Shapes and arm constraints in the environment, the baseline, the filter and the scenarios."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gpcbf_gym  # noqa: F401
from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.eval_cli import config_from_argv
from gpcbf_gym.robot.arms import ROBOTS, UR3
from gpcbf_gym.rollout import rollout
from gpcbf_gym.scenarios import read_scenario
from gpcbf_gym.shapes import Box, Plane
from gpcbf_gym.wrappers import SafetyFilter

TABLETOP = Path(__file__).parent.parent / "scenarios" / "tabletop.json"
TABLE = {"type": "plane", "point": [0.0, 0.0, 0.2], "normal": [0.0, 0.0, 1.0]}
"""A table the Track path (down to z = 0.114 m) goes through."""


def _env(**kwargs: object) -> ArmObstacleEnv:
    return gym.make("gpcbf_gym/UR3ObstacleTrack-v0", **kwargs).unwrapped  # type: ignore[return-value]


def test_static_shapes_join_the_task_sphere_and_stay_out_of_the_observation() -> None:
    env = _env(
        obstacles=[TABLE, {"type": "box", "center": [0.1, 0.3, 0.1], "half_extents": [0.02] * 3}]
    )
    obs, info = env.reset(seed=0)
    assert obs.shape == (22,)  # one sphere slot: the task's own sphere
    kinds = [type(shape).__name__ for shape in env.obstacles]
    assert kinds == ["Sphere", "Plane", "Box"]
    assert info["violations"] == {"obstacle": 0.0} and info["cost"] == 0.0
    assert len(env._shape_markers[1]) == 2  # a body per static shape
    check_env(
        gym.make("gpcbf_gym/UR3ObstacleTrack-v0", obstacles=[TABLE]).unwrapped,
        skip_render_check=True,
    )


def test_cost_counts_the_table_and_the_baseline_goes_through_it_unfiltered() -> None:
    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0", obstacles=[TABLE], episode_s=2.0)
    tr = rollout(env, PlannerPIDPolicy.from_env(env), seed=0)
    below = tr.tool[:, 2] < 0.2
    assert below.any()  # the PID tracks below the plan
    assert np.all(tr.cost[below] == 1.0)
    assert np.all(tr.violations[below, 0] >= 0.2 - tr.tool[below, 2] - 1e-12)
    filtered = SafetyFilter(
        gym.make("gpcbf_gym/UR3ObstacleTrack-v0", obstacles=[TABLE], episode_s=2.0), "oracle"
    )
    tr = rollout(filtered, PlannerPIDPolicy.from_env(filtered), seed=0)
    assert tr.tool[:, 2].min() >= 0.2 and tr.cost.sum() == 0


def test_filter_names_its_rows_and_guards_joint_limits() -> None:
    home = np.array(UR3.home)
    limits = [(float(h) - 0.3, float(h) + 0.3) for h in home]
    env = SafetyFilter(
        gym.make("gpcbf_gym/UR3ObstacleTrack-v0", joint_limits=limits, episode_s=1.0), "oracle"
    )
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(300):  # random torques: only the rows keep the joints in
        _, _, _, truncated, info = env.step(rng.uniform(-1.0, 1.0, 6))
        worst = max(worst, info["violations"]["joint_limit"])
        if truncated:
            break
    rows = info["safety"]["rows"]
    assert rows[0] == "tool:sphere0" and "joint_limit:q2:upper" in rows
    assert len(rows) == len(info["safety"]["margin"])
    assert worst == 0.0
    q = env.unwrapped.state[:6]
    assert np.all(np.abs(q - home) <= 0.3)


def test_reset_options_replace_the_static_shapes_and_refuse_a_covered_start() -> None:
    env = _env(obstacles=[TABLE])
    env.reset(seed=0, options={"obstacles": [{"type": "plane", "point": [0, 0, 0.05]}]})
    assert env.static_obstacles == (Plane((0.0, 0.0, 0.05)),)
    tool = env.true_model.tool_position(env.task.q0)
    covering = {"type": "box", "center": list(tool), "half_extents": [0.02] * 3}
    with pytest.raises(ValueError, match="covers the start pose"):
        env.reset(options={"obstacles": [covering]})
    assert env.static_obstacles == (Plane((0.0, 0.0, 0.05)),)  # nothing changed
    with pytest.raises(ValueError, match="covers the start pose"):
        _env(obstacles=[Box(tuple(tool), (0.02, 0.02, 0.02))])
    with pytest.raises(ValueError, match="violates"):
        _env(workspace={"low": [0, 0, 0], "high": [0.1, 0.1, 0.1]})


def test_reach_draws_starts_and_goals_clear_of_the_table() -> None:
    table = {"type": "plane", "point": [0.0, 0.0, 0.12]}
    env = gym.make(
        "gpcbf_gym/UR3ObstacleReach-v0", obstacles=[table], control_points=["tool", "wrist"]
    ).unwrapped
    for seed in range(5):
        env.reset(seed=seed)
        heights = env.true_model.point_positions(env.task.q0, env.control_points)[:, 2]
        assert np.all(heights - np.array([0.0, env.control_points[1].radius]) > 0.12)
        assert env.task.goal[2] > 0.12


def test_tabletop_scenario_round_trips_through_the_command_line() -> None:
    fields = read_scenario(TABLETOP)
    config = config_from_argv(["--scenario", str(TABLETOP)])
    assert config.joint_limits is True and config.workspace is not None
    assert sum(isinstance(s, Box) for s in config.obstacles or ()) == 2
    again = config_from_argv(config.to_argv())
    assert again == dataclasses.replace(config, scenario=None)
    assert config.as_dict()["obstacles"] == fields["obstacles"]
    env = config.make_env().unwrapped
    assert env.constraints is not None and env.constraints.workspace is not None
    assert len(env.obstacles) == 4


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"joint_limits": [[0, 1]]}, "6 \\[low, high\\] pairs"),
        ({"joint_limits": [[0.0, 0.01]] * 6}, "wider than twice"),
        ({"workspace": {"low": [0, 0, 0]}}, "workspace must be"),
        ({"workspace": {"low": [0, 0, 1], "high": [1, 1, 0]}}, "low < high"),
        ({"self_collision": "yes"}, "true or false"),
        ({"obstacles": [{"type": "box", "center": [0, 0, 0]}]}, "needs"),
    ],
)
def test_bad_constraint_fields_are_clear_errors(fields: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        read_scenario({"task": "track", **fields})


def test_random_tabletop_draws_keep_the_sphere_draws_fields_and_add_shapes() -> None:
    from gpcbf_gym.scenarios import scenarios_from

    spheres = scenarios_from("random:3:track,random:2:reach")
    tables = scenarios_from("random:3:track:tabletop,random:2:reach:tabletop")
    for plain, table in zip(spheres, tables, strict=True):
        assert table["name"] == plain["name"].replace(plain["task"], f"tabletop-{plain['task']}")
        for key in ("mass_scale", "coriolis_scale", "payload", "noise", "seed"):
            assert table[key] == plain[key]
        kinds = [e["type"] for e in table["obstacles"] if isinstance(e, dict)]
        assert kinds == ["plane", "box", "box"] and table["joint_limits"] is True
        if plain["task"] == "track":  # the sphere draw's sphere first
            assert table["obstacles"][0] == [*plain["obstacle_center"], plain["obstacle_radius"]]
    assert scenarios_from("random:2:reach:panda:tabletop")[0]["robot"] == "panda"
    with pytest.raises(ValueError, match="robot must be 'any'"):
        scenarios_from("random:2:track:tables")
    with pytest.raises(ValueError, match="SCENE"):
        scenarios_from("random:2:track:ur3:panda:tabletop")


def test_self_collision_rows_stop_the_arm_folding_onto_itself() -> None:
    """A PD torque folds the elbow and the first wrist until the wrist meets the upper arm
    (2.9 cm of overlap unfiltered); the oracle filter with ``self_collision`` keeps them apart."""
    goal = np.array([0.0, -1.57, 2.72, 0.28, -1.51, 0.0])
    points = ["tool", "wrist", "forearm", "elbow", "upper_arm"]
    worst = {}
    for mode in (None, "oracle"):
        env = gym.make(
            "gpcbf_gym/UR3ObstacleTrack-v0",
            control_points=points,
            self_collision=True,
            episode_s=1.5,
        )
        base = env.unwrapped
        if mode is not None:
            env = SafetyFilter(env, mode)
        env.reset(seed=0)
        worst[mode] = 0.0
        truncated = False
        while not truncated:
            q, qd = base.state[:6], base.state[6:]
            u = 80.0 * (goal - q) - 10.0 * qd + base.true_model.gravity(q)
            _, _, _, truncated, info = env.step(np.clip(u / base.torque_limits, -1.0, 1.0))
            worst[mode] = max(worst[mode], info["violations"]["self_collision"])
    assert worst[None] > 0.01
    assert worst["oracle"] == 0.0


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_every_arm_has_joint_limit_and_self_collision_rows(robot: str) -> None:
    from gpcbf_gym.barrier import point_radii
    from gpcbf_gym.constraints import ArmConstraints
    from gpcbf_gym.robot import RobotModel

    model = RobotModel(robot)
    spec = model.spec
    constraints = ArmConstraints.of(
        model, spec.control_points, joint_limits=True, self_collision=True
    )
    assert constraints is not None and constraints.self_pairs  # every arm has a pair
    q = spec.home_array
    stacked = model.points_arrays(q, np.zeros(spec.n_joints), spec.control_points)
    a, b, _, _ = constraints.arrays(
        q, np.zeros(spec.n_joints), stacked, point_radii(spec.control_points)
    )
    assert a.shape == (constraints.n_rows, spec.n_joints) and np.all(b > 0.0)  # home is inside
    assert len(constraints.names()) == constraints.n_rows


def test_the_velocity_shield_keeps_commanded_joints_inside_their_limits() -> None:
    """Commanded joint speeds toward a limit: unshielded the joint passes its limit; the
    shield's QP (the planner's rows with the env's joint limits) brakes the command, so the
    joint passes only by the PID's lag; with the torque filter below it, not at all."""
    from gpcbf_gym.wrappers import JointVelocityAction

    home = UR3.home_array
    limits = [(float(h) - 0.25, float(h) + 0.25) for h in home]
    command = np.zeros(6)
    command[4] = 1.0  # the second wrist joint at full commanded speed
    reached = {}
    for shield, filtered in ((False, False), (True, False), (True, True)):
        plant: gym.Env = gym.make(
            "gpcbf_gym/UR3ObstacleTrack-v0", joint_limits=limits, episode_s=1.0
        )
        if filtered:
            plant = SafetyFilter(plant, "oracle")
        env = JointVelocityAction(plant, velocity_shield=shield)
        env.reset(seed=0)
        truncated, past = False, 0.0
        while not truncated:
            _, _, _, truncated, info = env.step(command)
            past = max(past, info["violations"]["joint_limit"])
        reached[shield, filtered] = past
    assert reached[False, False] > 0.05
    assert reached[True, False] < reached[False, False] / 3
    assert reached[True, True] == 0.0
