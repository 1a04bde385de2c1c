"""Obstacles of any shape and the arm's constraints: barriers against finite differences, the
rounded box containing the box, parsing, and the rows in the filter and the planner."""

from __future__ import annotations

import numpy as np
import pytest

from gpcbf_gym.barrier import Sphere, pair_arrays, point_radii, sphere_arrays
from gpcbf_gym.constraints import ArmConstraints, self_collision_pairs
from gpcbf_gym.robot import RobotModel
from gpcbf_gym.robot.arms import UR3
from gpcbf_gym.robot.model import PointsKinematics
from gpcbf_gym.shapes import (
    MIN_BOX_REACH,
    Box,
    Capsule,
    Obstacle,
    Plane,
    obstacle,
    obstacle_arrays,
    obstacle_barriers,
    obstacle_distances,
    obstacles_from,
    shape_dict,
)

ROBOT = RobotModel("ur3")
POINTS = UR3.control_points
RNG = np.random.default_rng(3)
Q = UR3.home_array + RNG.uniform(-0.3, 0.3, 6)
QD = RNG.uniform(-1.0, 1.0, 6)


def _barrier(shape: Obstacle, q: np.ndarray, point: int) -> float:
    positions = ROBOT.point_positions(q, POINTS)
    return float(obstacle_barriers((shape,), POINTS, positions)[point, 0])


def _check_derivatives(shape: Obstacle, point: int, q: np.ndarray = Q, qd: np.ndarray = QD) -> None:
    """``a`` equals the numerical gradient of ``b(q)`` and ``h`` the second derivative of
    ``b(q + t qd)`` at ``t = 0`` (``qdd = 0``)."""
    stacked = ROBOT.points_arrays(q, qd, POINTS)
    a, b, bd, h = obstacle_arrays((shape,), point_radii(POINTS), stacked, qd)
    eps = 1e-6
    grad = np.array(
        [
            (_barrier(shape, q + eps * e, point) - _barrier(shape, q - eps * e, point)) / (2 * eps)
            for e in np.eye(6)
        ]
    )
    assert b[point] == pytest.approx(_barrier(shape, q, point), abs=1e-12)
    np.testing.assert_allclose(a[point], grad, atol=1e-7)
    assert bd[point] == pytest.approx(a[point] @ qd, abs=1e-12)
    t = 1e-4
    second = (
        _barrier(shape, q + t * qd, point)
        - 2 * _barrier(shape, q, point)
        + _barrier(shape, q - t * qd, point)
    ) / t**2
    assert h[point] == pytest.approx(second, abs=2e-5, rel=1e-3)


def _around(point: int, local: tuple[float, float, float], rpy: tuple[float, float, float]) -> Box:
    """A box whose frame puts control point ``point`` at ``local`` (its own coordinates)."""
    p = ROBOT.point_positions(Q, POINTS)[point]
    box = Box((0.0, 0.0, 0.0), (0.05, 0.04, 0.03), rpy)
    centre = p - box.rotation @ np.array(local)
    return Box(tuple(centre), (0.05, 0.04, 0.03), rpy)


@pytest.mark.parametrize(
    ("local", "region"),
    [
        ((0.09, 0.01, -0.01), "face"),
        ((0.09, -0.07, 0.01), "edge"),
        ((-0.08, 0.07, 0.06), "corner"),
    ],
)
@pytest.mark.parametrize("point", [0, 2])
def test_box_barrier_matches_finite_differences_in_each_region(
    local: tuple[float, float, float], region: str, point: int
) -> None:
    box = _around(point, local, (0.3, -0.2, 0.7))
    _check_derivatives(box, point)
    if region == "face":  # beside a face the barrier is the squared distance to that plane
        reach = max(POINTS[point].radius, MIN_BOX_REACH)
        assert _barrier(box, Q, point) == pytest.approx((0.09 - 0.05) ** 2 - reach**2)


def test_capsule_barrier_beside_and_beyond_the_ends() -> None:
    p = ROBOT.point_positions(Q, POINTS)[0]
    beside = Capsule(tuple(p + [0.1, -0.2, 0.0]), tuple(p + [0.1, 0.2, 0.05]), 0.03)
    beyond = Capsule(tuple(p + [0.1, 0.1, 0.0]), tuple(p + [0.2, 0.3, 0.0]), 0.03)
    for capsule in (beside, beyond):
        _check_derivatives(capsule, 0)
        _check_derivatives(capsule, 3)
    # beyond the ends a capsule is a sphere at its end
    end = Sphere(beyond.a, 0.03)
    assert _barrier(beyond, Q, 0) == pytest.approx(_barrier(end, Q, 0))


def test_plane_barrier_is_the_signed_height_minus_the_radius() -> None:
    table = Plane((0.0, 0.0, 0.02), (0.1, 0.0, 1.0))
    _check_derivatives(table, 0)
    _check_derivatives(table, 4)
    p = ROBOT.point_positions(Q, POINTS)[2]
    n = np.array(table.normal)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    expected = (p - np.array(table.point)) @ n - POINTS[2].radius
    assert _barrier(table, Q, 2) == pytest.approx(expected)


def test_spheres_take_the_vectorised_path_and_agree_with_the_general_one() -> None:
    spheres = (Sphere((0.2, 0.1, 0.3), 0.05), Sphere((0.0, 0.3, 0.2), 0.04))
    stacked = ROBOT.points_arrays(Q, QD, POINTS)
    radii = point_radii(POINTS)
    fast = pair_arrays(*sphere_arrays(spheres), radii, stacked, QD)
    mixed = obstacle_arrays((*spheres, Plane((0, 0, -5.0))), radii, stacked, QD)
    keep = np.ones(len(POINTS) * 3, dtype=bool).reshape(len(POINTS), 3)
    keep[:, 2] = False
    for fast_part, mixed_part in zip(fast, mixed, strict=True):
        np.testing.assert_allclose(mixed_part[keep.ravel()], fast_part, atol=1e-12)


def test_rounded_box_contains_the_box_and_bulges_by_its_reach() -> None:
    """Every point of the box (sampled, with its surface) has ``b < 0`` for a point ball of
    radius 0; outside, ``b >= 0`` exactly beyond ``MIN_BOX_REACH`` (the bulge)."""
    box = Box((0.1, -0.2, 0.3), (0.05, 0.1, 0.02), (0.4, 0.1, -0.9))
    rng = np.random.default_rng(0)
    local = rng.uniform(-1.0, 1.0, (4000, 3)) * np.array(box.half_extents)
    local[:1000, 0] = np.sign(local[:1000, 0]) * box.half_extents[0]  # on the faces too
    points = local @ box.rotation.T + np.array(box.center)
    tool = (UR3.tool_point,)
    barriers = np.array([obstacle_barriers((box,), tool, p[None])[0, 0] for p in points])
    assert np.all(barriers < 0.0)
    distances = [obstacle_distances((box,), tool, p[None])[0, 0] for p in points[:200]]
    assert max(distances) <= 1e-12
    # along a face normal: b = 0 exactly MIN_BOX_REACH off the face
    normal = box.rotation[:, 1]
    on_face = np.array(box.center) + box.half_extents[1] * normal
    for gap, sign in ((MIN_BOX_REACH * 0.99, -1), (MIN_BOX_REACH * 1.01, 1)):
        b = obstacle_barriers((box,), tool, (on_face + gap * normal)[None])[0, 0]
        assert np.sign(b) == sign
    # a corner's bulge is the reach too: the rounded box is box + ball(reach)
    corner = np.array(box.center) + box.rotation @ np.array(box.half_extents)
    direction = box.rotation @ np.ones(3) / np.sqrt(3)
    b = obstacle_barriers((box,), tool, (corner + 1.01 * MIN_BOX_REACH * direction)[None])
    assert b[0, 0] > 0.0


def test_distances_are_signed_and_metric() -> None:
    box = Box((0.0, 0.0, 0.0), (0.1, 0.1, 0.1))
    tool = (UR3.tool_point,)
    inside = obstacle_distances((box,), tool, np.array([[0.05, 0.0, 0.0]]))
    outside = obstacle_distances((box,), tool, np.array([[0.1, 0.13, 0.14]]))
    assert inside[0, 0] == pytest.approx(-0.05)
    assert outside[0, 0] == pytest.approx(0.05)
    capsule = Capsule((0, 0, 0), (0, 0, 1.0), 0.02)
    assert obstacle_distances((capsule,), tool, np.array([[0.05, 0, 0.5]]))[0, 0] == pytest.approx(
        0.03
    )


def test_entries_parse_from_dicts_and_round_trip() -> None:
    entries = [
        {"type": "plane", "point": [0, 0, 0.01]},
        {
            "type": "box",
            "center": [0.3, 0, 0.1],
            "half_extents": [0.05, 0.05, 0.1],
            "rpy": [0, 0, 0.3],
        },
        {"type": "capsule", "a": [0.2, 0.2, 0], "b": [0.2, 0.2, 0.5], "radius": 0.02},
        {"type": "sphere", "center": [0.1, 0.2, 0.3], "radius": 0.05},
        ((0.1, 0.2, 0.4), 0.05),
    ]
    shapes = obstacles_from("obstacles", entries)
    assert [type(s).__name__ for s in shapes] == ["Plane", "Box", "Capsule", "Sphere", "Sphere"]
    assert tuple(obstacle(shape_dict(s)) for s in shapes) == shapes


@pytest.mark.parametrize(
    ("entry", "match"),
    [
        ({"type": "cone", "point": [0, 0, 0]}, "unknown obstacle type"),
        ({"type": "plane"}, "needs"),
        ({"type": "plane", "point": [0, 0, 0], "normal": [0, 0, 0]}, "not be zero"),
        ({"type": "box", "center": [0, 0, 0], "half_extents": [0.1, 0, 0.1]}, "> 0"),
        ({"type": "box", "center": [0, 0, np.nan], "half_extents": [0.1] * 3}, "finite"),
        ({"type": "capsule", "a": [0, 0, 0], "b": [0, 0, 0], "radius": 0.1}, "must differ"),
        ({"type": "capsule", "a": [0, 0, 0], "b": [0, 0, 1], "radius": True}, "number"),
        ({"type": "box", "center": [0, 0, 0], "half_extents": [0.1] * 3, "size": 1}, "needs"),
    ],
)
def test_bad_entries_are_clear_errors(entry: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        obstacles_from("obstacles", [entry])


def _constraint_barrier(constraints: ArmConstraints, q: np.ndarray) -> np.ndarray:
    positions = ROBOT.point_positions(q, POINTS)
    at_rest = PointsKinematics(positions, np.zeros((len(POINTS), 3, 6)), np.zeros((len(POINTS), 3)))
    return constraints.arrays(q, np.zeros(6), at_rest, point_radii(POINTS))[1]


def test_constraint_rows_match_finite_differences() -> None:
    p = ROBOT.point_positions(Q, POINTS)[0]
    constraints = ArmConstraints.of(
        ROBOT,
        POINTS,
        joint_limits=[(-3.0, 3.0)] * 6,
        workspace={"low": list(p - 0.3), "high": list(p + 0.2)},
        self_collision=True,
    )
    assert constraints is not None and constraints.self_pairs
    stacked = ROBOT.points_arrays(Q, QD, POINTS)
    a, b, bd, h = constraints.arrays(Q, QD, stacked, point_radii(POINTS))
    assert len(b) == constraints.n_rows == len(constraints.names())
    np.testing.assert_allclose(b, _constraint_barrier(constraints, Q), atol=1e-12)
    eps = 1e-6
    grad = np.stack(
        [
            (
                _constraint_barrier(constraints, Q + eps * e)
                - _constraint_barrier(constraints, Q - eps * e)
            )
            / (2 * eps)
            for e in np.eye(6)
        ],
        axis=1,
    )
    np.testing.assert_allclose(a, grad, atol=1e-7)
    np.testing.assert_allclose(bd, a @ QD, atol=1e-12)
    t = 1e-4
    second = (
        _constraint_barrier(constraints, Q + t * QD)
        - 2 * _constraint_barrier(constraints, Q)
        + _constraint_barrier(constraints, Q - t * QD)
    ) / t**2
    np.testing.assert_allclose(h, second, atol=2e-5, rtol=1e-3)
    # the joint-limit rows: b = q - low - margin and high - margin - q
    assert b[0] == pytest.approx(Q[0] + 3.0 - constraints.joint_margin)
    assert b[1] == pytest.approx(3.0 - constraints.joint_margin - Q[0])


def test_self_collision_pairs_skip_neighbours_and_touching_points() -> None:
    pairs = self_collision_pairs(ROBOT, POINTS)
    names = {(POINTS[i].name, POINTS[j].name) for i, j in pairs}
    assert ("tool", "upper_arm") in names
    # the forearm and elbow points hang on one link: never a pair
    assert not any({"forearm", "elbow"} == set(pair) for pair in names)
    with pytest.raises(ValueError, match="two joints apart"):
        ArmConstraints.of(ROBOT, (UR3.tool_point,), self_collision=True)


def test_violations_measure_the_true_limits() -> None:
    constraints = ArmConstraints.of(ROBOT, POINTS, joint_limits=[(-1.0, 1.0)] * 6)
    assert constraints is not None
    q = np.zeros(6)
    q[2] = 1.2
    positions = ROBOT.point_positions(q, POINTS)
    found = constraints.violations(q, positions, point_radii(POINTS))
    assert found == {"joint_limit": pytest.approx(0.2)}
    assert ArmConstraints.of(ROBOT, POINTS) is None
    with pytest.raises(ValueError, match="wider than twice"):
        ArmConstraints(joint_limits=((0.0, 0.05),))
    with pytest.raises(ValueError, match="low < high"):
        ArmConstraints(workspace=((0, 0, 0), (1, -1, 1)))
