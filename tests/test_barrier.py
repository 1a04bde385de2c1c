"""Barrier values against hand-derived numbers and numerical derivatives."""

from __future__ import annotations

import numpy as np
import pytest

from gpcbf_gym.barrier import Sphere, barrier_terms, sphere_terms
from gpcbf_gym.robot import RobotModel
from tests.conftest import random_states


def test_barrier_value_by_hand() -> None:
    sphere = Sphere((1.0, 2.0, 3.0), 0.5)
    assert sphere.barrier([1.0, 2.0, 4.0]) == pytest.approx(1.0 - 0.25)
    assert sphere.barrier([1.0, 2.0, 3.0]) == pytest.approx(-0.25)
    assert sphere.surface_distance([1.0, 2.0, 4.0]) == pytest.approx(0.5)
    assert sphere.surface_distance([1.0, 2.3, 3.0]) == pytest.approx(-0.2)


@pytest.mark.parametrize(
    "center, radius", [((0, 0), 0.1), ((0, 0, np.inf), 0.1), ((0, 0, 0), 0.0), ((0, 0, 0), -1)]
)
def test_sphere_rejects_bad_values(center: tuple[float, ...], radius: float) -> None:
    with pytest.raises(ValueError, match="Sphere"):
        Sphere(center, radius)  # type: ignore[arg-type]


def test_barrier_derivatives_along_a_trajectory(robot: RobotModel) -> None:
    """bd and bdd = h + a qdd equal numerical derivatives of b along q0 + qd t + qdd t^2 / 2."""
    sphere = Sphere((0.25, 0.1, 0.2), 0.05)
    rng = np.random.default_rng(0)
    dt = 1e-5
    for q0, qd0 in random_states(rng, 5):
        qdd = rng.uniform(-3, 3, 6)

        def b_at(
            t: float, q0: np.ndarray = q0, qd0: np.ndarray = qd0, qdd: np.ndarray = qdd
        ) -> float:
            q = q0 + qd0 * t + 0.5 * qdd * t**2
            return sphere.barrier(robot.tool_position(q))

        terms = barrier_terms(sphere, robot.tool_kinematics(q0, qd0), qd0)
        assert terms.b == pytest.approx(b_at(0.0), abs=1e-14)
        assert terms.bd == pytest.approx((b_at(dt) - b_at(-dt)) / (2 * dt), abs=1e-7)
        bdd_numeric = (b_at(dt) - 2 * b_at(0.0) + b_at(-dt)) / dt**2
        assert terms.h + terms.a @ qdd == pytest.approx(bdd_numeric, abs=1e-4)
        assert terms.psi1(10.0) == pytest.approx(terms.bd + 10.0 * terms.b)


def test_sphere_terms_equal_barrier_terms_of_each_sphere(robot: RobotModel) -> None:
    """The filter's batched terms (all spheres in one product each) are each sphere's own,
    for no sphere, one and several."""
    rng = np.random.default_rng(3)
    spheres = [Sphere(tuple(rng.uniform(-0.4, 0.4, 3)), rng.uniform(0.02, 0.2)) for _ in range(4)]
    for q0, qd0 in random_states(rng, 5):
        kinematics = robot.tool_kinematics(q0, qd0)
        for count in (0, 1, 4):
            chosen = spheres[:count]
            centres = np.array([s.center for s in chosen]).reshape(-1, 3)
            radii = np.array([s.radius for s in chosen])
            a, b, bd, h = sphere_terms(centres, radii, kinematics, qd0)
            assert a.shape == (count, 6) and b.shape == bd.shape == h.shape == (count,)
            for i, sphere in enumerate(chosen):
                terms = barrier_terms(sphere, kinematics, qd0)
                np.testing.assert_allclose(a[i], terms.a, rtol=1e-12, atol=1e-15)
                np.testing.assert_allclose(
                    [b[i], bd[i], h[i]], [terms.b, terms.bd, terms.h], rtol=1e-12, atol=1e-15
                )
