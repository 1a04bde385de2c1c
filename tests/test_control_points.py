"""Control points on the arm: their kinematics, one barrier per (point, obstacle) pair in the
filter and the planner, the env's scoring, and the forearm scenario end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.barrier import (
    Sphere,
    barrier_terms,
    pair_arrays,
    pair_distances,
    pair_terms,
    point_radii,
    sphere_arrays,
)
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.eval_cli import config_from_argv
from gpcbf_gym.evaluate import evaluate
from gpcbf_gym.robot import (
    TOOL_POINT,
    UR3_CONTROL_POINTS,
    ControlPoint,
    NominalModel,
    RobotModel,
    control_points_from,
)
from gpcbf_gym.safety.hocbf import model_rows
from gpcbf_gym.scenarios import read_scenario
from gpcbf_gym.wrappers import SafetyFilter

POINTS = tuple(UR3_CONTROL_POINTS.values())
Q = np.array([0.1, -1.4, 1.5, -1.6, -1.5, 0.2])
QD = np.array([0.3, -0.2, 0.5, 0.1, -0.4, 0.2])
FOREARM = Path(__file__).parents[1] / "scenarios" / "forearm_track.json"
THREE_REACH = Path(__file__).parents[1] / "scenarios" / "three_obstacle_reach.json"


def test_tool_point_is_the_tool_kinematics_bit_for_bit() -> None:
    robot = RobotModel()
    tool = robot.tool_kinematics(Q, QD)
    (point,) = robot.points_kinematics(Q, QD, [TOOL_POINT])
    for name in ("p", "J", "jdot_qd"):
        np.testing.assert_array_equal(getattr(point, name), getattr(tool, name))


@pytest.mark.parametrize("point", POINTS, ids=lambda p: p.name)
def test_point_jacobian_and_jdot_qd_match_finite_differences(point: ControlPoint) -> None:
    robot, eps = RobotModel(), 1e-6
    (k,) = robot.points_kinematics(Q, QD, [point])
    ahead, behind = (robot.point_positions(Q + s * eps * QD, [point])[0] for s in (1, -1))
    np.testing.assert_allclose((ahead - behind) / (2 * eps), k.J @ QD, atol=1e-8)
    (k1,) = robot.points_kinematics(Q + eps * QD, QD, [point])
    (k0,) = robot.points_kinematics(Q - eps * QD, QD, [point])
    np.testing.assert_allclose((k1.J @ QD - k0.J @ QD) / (2 * eps), k.jdot_qd, atol=1e-7)
    assert np.linalg.norm(k.p - robot.tool_position(Q)) > 0.0 or point == TOOL_POINT


def test_control_points_from_names_objects_and_mappings() -> None:
    custom = {"name": "flange_edge", "frame": "tool0", "offset": [0.0, 0.0, 0.03], "radius": 0.01}
    points = control_points_from(["tool", ControlPoint("w", "wrist_1_link"), custom])
    assert [p.name for p in points] == ["tool", "w", "flange_edge"]
    assert control_points_from(None) == (TOOL_POINT,)
    for bad, match in (
        (["tool", "tool"], "distinct"),
        ([], "non-empty"),
        (["knee"], "unknown point"),
        ("tool", "a list"),
        ([{"name": "x"}], "control_points\\[0\\]"),
    ):
        with pytest.raises(ValueError, match=match):
            control_points_from(bad)
    with pytest.raises(ValueError, match="radius"):
        ControlPoint("x", "tool0", radius=-0.01)
    with pytest.raises(ValueError, match="no frame"):
        RobotModel().point_positions(Q, [ControlPoint("x", "no_such_link")])


def test_pairs_are_point_major_with_inflated_spheres() -> None:
    robot = RobotModel()
    spheres = [Sphere((0.2, 0.1, 0.2), 0.05), Sphere((0.0, 0.3, 0.4), 0.03)]
    points = [UR3_CONTROL_POINTS["tool"], UR3_CONTROL_POINTS["forearm"]]
    kinematics = robot.points_kinematics(Q, QD, points)
    terms = pair_terms(spheres, points, kinematics, QD)
    assert len(terms) == 4
    for i, point in enumerate(points):
        for j, sphere in enumerate(spheres):
            offset = kinematics[i].p - sphere.center_array
            want = offset @ offset - (sphere.radius + point.radius) ** 2
            assert terms[2 * i + j].b == pytest.approx(want)
    distances = pair_distances(spheres, points, [k.p for k in kinematics])
    assert distances.shape == (2, 2)
    assert distances[1, 0] == pytest.approx(spheres[0].surface_distance(kinematics[1].p) - 0.035)


def test_vectorised_pairs_equal_the_terms_pair_by_pair() -> None:
    """``pair_arrays`` (one pass for all pairs) gives every pair's ``a``, ``b``, ``bd``, ``h``
    of ``barrier_terms`` on the inflated sphere, point-major, at moving states; the stacked
    kinematics' tool row is ``tool_kinematics``' (Jacobians taken after the velocity pass)."""
    robot = RobotModel()
    points = list(UR3_CONTROL_POINTS.values())
    rng = np.random.default_rng(11)
    centres = rng.uniform(-0.3, 0.4, (3, 3))
    spheres = [Sphere(tuple(c), r) for c, r in zip(centres, (0.03, 0.05, 0.08), strict=True)]
    for _ in range(10):
        q, qd = Q + rng.normal(0.0, 0.5, 6), rng.normal(0.0, 1.0, 6)
        stacked = robot.points_arrays(q, qd, points)
        each = robot.points_kinematics(q, qd, points)
        a, b, bd, h = pair_arrays(
            *sphere_arrays(tuple(spheres)), point_radii(tuple(points)), stacked, qd
        )
        assert a.shape == (15, 6) and b.shape == bd.shape == h.shape == (15,)
        tool = robot.tool_kinematics(q, qd)
        np.testing.assert_allclose(stacked.p[0], tool.p, rtol=0, atol=1e-15)
        np.testing.assert_allclose(stacked.J[0], tool.J, rtol=0, atol=1e-15)
        np.testing.assert_allclose(stacked.jdot_qd[0], tool.jdot_qd, rtol=0, atol=1e-14)
        for i, (point, kin) in enumerate(zip(points, each, strict=True)):
            for j, sphere in enumerate(spheres):
                want = barrier_terms(sphere.inflated(point.radius), kin, qd)
                row = 3 * i + j
                np.testing.assert_allclose(a[row], want.a, rtol=1e-12, atol=1e-14)
                for got, value in ((b, want.b), (bd, want.bd), (h, want.h)):
                    assert got[row] == pytest.approx(value, rel=1e-12, abs=1e-14)


def test_tool_only_rows_equal_the_rows_without_points() -> None:
    model = NominalModel(RobotModel())
    x = np.concatenate([Q, QD])
    spheres = [Sphere((0.3, 0.1, 0.2), 0.05)]
    plain = model_rows(x, model, spheres, 10.0, 30.0, sampled_data=True)
    tool = model_rows(x, model, spheres, 10.0, 30.0, sampled_data=True, points=[TOOL_POINT])
    # the same rows to rounding (all spheres in one product each, against one pair at a time)
    np.testing.assert_allclose(plain.A, tool.A, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(plain.c_model, tool.c_model, rtol=1e-13, atol=1e-16)
    for ours, theirs in zip(plain.barriers, tool.barriers, strict=True):  # made when asked for
        np.testing.assert_allclose(ours.a, theirs.a, rtol=1e-13, atol=1e-16)
        np.testing.assert_allclose(
            [ours.b, ours.bd, ours.h], [theirs.b, theirs.bd, theirs.h], rtol=1e-13, atol=1e-16
        )
    four = model_rows(x, model, spheres * 3, 10.0, 30.0, points=POINTS[:4])
    assert four.A.shape == (12, 6)


def test_env_scores_the_closest_pair_and_the_filter_guards_every_pair() -> None:
    env = ArmObstacleEnv(task="track", control_points=["tool", "forearm", "elbow"])
    env.reset(seed=0)
    forearm = env.true_model.point_positions(env.state[:6], [UR3_CONTROL_POINTS["forearm"]])[0]
    # a sphere touching the forearm's ball but far from the tool
    env.task.obstacles = (Sphere(tuple(forearm + [0.0, 0.0, -0.05]), 0.02),)
    _, _, _, _, info = env.step(np.zeros(6, np.float32))
    assert info["closest_pair"] == ("forearm", 0) and info["cost"] == 1.0
    assert info["distance_m"] < 0.0
    filtered = SafetyFilter(env, mode="oracle")
    filtered.reset(seed=0)
    assert filtered.filter.n_pairs == 3
    _, _, _, _, info = filtered.step(np.zeros(6, np.float32))
    assert len(info["safety"]["b"]) == 3
    env.close()


def test_planner_keeps_every_pair_out() -> None:
    env = ArmObstacleEnv(task="track", **_forearm_kwargs())
    observation, _ = env.reset(seed=0)
    plan = PlannerPIDPolicy.from_env(env).plan_for(observation)
    assert plan.b.shape[1] == 4 and plan.b.min() >= -1e-6
    tool_only = ArmObstacleEnv(task="track", obstacles=env.obstacles)
    observation, _ = tool_only.reset(seed=0)
    blind = PlannerPIDPolicy.from_env(tool_only).plan_for(observation)
    forearm = UR3_CONTROL_POINTS["forearm"]
    depth = min(
        pair_distances(env.obstacles, [forearm], env.true_model.point_positions(q, [forearm]))[0, 0]
        for q in blind.q
    )
    assert depth < 0.0  # a tool-only plan takes the forearm through the sphere
    env.close()
    tool_only.close()


def _forearm_kwargs() -> dict[str, object]:
    fields = read_scenario(FOREARM)
    return {"obstacles": fields["obstacles"], "control_points": fields["control_points"]}


@pytest.mark.slow
def test_forearm_scenario_pid_and_nominal_enter_gp_and_oracle_stay_out() -> None:
    config = config_from_argv(["--scenario", str(FOREARM)])
    result = evaluate(config)
    rows = result.controllers
    assert rows["pid"]["min_distance_m"] < 0.0 and rows["nominal"]["min_distance_m"] < 0.0
    assert rows["gp"]["violation_steps"] == 0 and rows["oracle"]["violation_steps"] == 0
    assert rows["gp"]["min_distance_m"] >= 0.0 and rows["oracle"]["min_distance_m"] >= 0.0
    tool_distance = min(
        float(s.surface_distance(p))
        for tr in result.runs["pid"]
        for p in tr.tool
        for s in [Sphere(tuple(config.obstacles[0][:3]), config.obstacles[0][3])]  # type: ignore[index]
    )
    assert tool_distance > 0.05  # the tool alone is far from the sphere: the forearm is what hits


@pytest.mark.slow
def test_three_obstacle_reach_pid_enters_gp_and_oracle_keep_tool_and_wrist_out() -> None:
    config = config_from_argv(["--scenario", str(THREE_REACH), "--controllers", "pid,gp,oracle"])
    rows = evaluate(config).controllers
    assert config.episodes == 5 and config.obstacle_count == 3
    assert rows["pid"]["violation_steps"] > 0
    for name in ("gp", "oracle"):
        assert rows[name]["violation_steps"] == 0 and rows[name]["min_distance_m"] >= 0.0
        assert rows[name]["infeasible_steps"] == 0
    assert rows["gp"]["success"] >= rows["pid"]["success"] - 0.2
