"""Spherical obstacles and the barrier ``b(q)`` with the derivatives a HOCBF needs.

For a sphere with centre ``p_o`` and radius ``r`` and the tool point ``p(q)``:

    b(q)   = ||p(q) - p_o||^2 - r^2                      (safe set: b >= 0)
    a      = grad_b = 2 (p - p_o)^T J(q)                 (1 x 6)
    bd     = a qd
    h      = 2 ||J qd||^2 + 2 (p - p_o)^T (Jdot qd)      (the part of bdd that does not need qdd)
    bdd    = h + a qdd
    psi1   = bd + k1 b                                   (first HOCBF function, a1(s) = k1 s)

``J`` is the world-aligned 3x6 position Jacobian and ``Jdot qd`` the tool acceleration at
``qdd = 0`` (see :class:`gpcbf_gym.robot.ToolKinematics`).

A control point of radius ``rho`` on the arm (:class:`gpcbf_gym.robot.ControlPoint`) has the
same barrier with the sphere inflated by ``rho`` and its own ``p``, ``J``, ``Jdot qd``:
:func:`pair_arrays` gives the terms of every (point, obstacle) pair, point-major, as arrays in
one vectorised pass (:func:`pair_terms`: the same as objects).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.robot._validate import positive
from gpcbf_gym.robot.model import PointsKinematics, ToolKinematics
from gpcbf_gym.robot.points import ControlPoint

MAX_OBSTACLES = 8
"""At most this many obstacles per scene (the environments' observation slots)."""


@dataclass(frozen=True)
class Sphere:
    """A spherical obstacle the tool point must stay out of.

    Attributes:
        center: (3,) centre, world frame, m.
        radius: radius, m (> 0).
    """

    center: tuple[float, float, float]
    radius: float

    def __post_init__(self) -> None:
        center = np.asarray(self.center, dtype=np.float64)
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise ValueError(f"Sphere.center must be 3 finite numbers, got {self.center}")
        radius = positive("Sphere.radius", self.radius)
        object.__setattr__(self, "center", tuple(float(c) for c in center))
        object.__setattr__(self, "radius", radius)

    @property
    def center_array(self) -> NDArray[np.float64]:
        """(3,) centre as a new array, m."""
        return np.array(self.center)

    def barrier(self, p: ArrayLike) -> float:
        """``b = ||p - p_o||^2 - r^2`` for a tool position ``p`` (3,) m; units m^2."""
        offset = np.asarray(p, dtype=np.float64) - self.center_array
        return float(offset @ offset - self.radius**2)

    def surface_distance(self, p: ArrayLike) -> float:
        """Signed distance from ``p`` (3,) to the sphere surface, m (negative inside)."""
        offset = np.asarray(p, dtype=np.float64) - self.center_array
        return float(np.linalg.norm(offset) - self.radius)

    def inflated(self, margin: float) -> Sphere:
        """The sphere with its radius grown by ``margin`` m (>= 0): what a ball of that radius
        must keep its centre out of."""
        return self if margin == 0.0 else Sphere(self.center, self.radius + float(margin))


@dataclass(frozen=True)
class BarrierTerms:
    """Barrier value and derivatives at one state.

    Attributes:
        b: barrier value, m^2.
        a: (6,) ``grad_b = db/dq``, m^2/rad.
        bd: time derivative ``a qd``, m^2/s.
        h: ``bdd - a qdd``, m^2/s^2.
    """

    b: float
    a: NDArray[np.float64]
    bd: float
    h: float

    def psi1(self, k1: float) -> float:
        """First HOCBF function ``bd + k1 b``, m^2/s."""
        return self.bd + k1 * self.b


def barrier_terms(sphere: Sphere, kinematics: ToolKinematics, qd: ArrayLike) -> BarrierTerms:
    """Evaluate ``b``, ``grad_b``, ``bd`` and ``h`` for ``sphere`` at a state.

    Args:
        sphere: the obstacle.
        kinematics: tool position, Jacobian and ``Jdot qd`` at ``(q, qd)``.
        qd: (6,) joint velocity, rad/s.
    """
    qd = np.asarray(qd, dtype=np.float64)
    offset = kinematics.p - sphere.center_array
    a = 2.0 * offset @ kinematics.J
    tool_velocity = kinematics.J @ qd
    h = 2.0 * tool_velocity @ tool_velocity + 2.0 * offset @ kinematics.jdot_qd
    return BarrierTerms(
        b=float(offset @ offset - sphere.radius**2), a=a, bd=float(a @ qd), h=float(h)
    )


@functools.lru_cache(maxsize=64)
def sphere_arrays(spheres: tuple[Sphere, ...]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The centres (k, 3) m and radii (k,) m of ``spheres`` as read-only arrays, made once per
    tuple of spheres (the filter asks at every step)."""
    centres = np.array([sphere.center for sphere in spheres], dtype=np.float64).reshape(-1, 3)
    radii = np.array([sphere.radius for sphere in spheres], dtype=np.float64)
    centres.flags.writeable = radii.flags.writeable = False
    return centres, radii


def sphere_terms(
    centres: NDArray[np.float64],
    radii: NDArray[np.float64],
    kinematics: ToolKinematics,
    qd: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`barrier_terms` of ``k`` spheres at once, as arrays: for centres (k, 3) m, radii
    (k,) m, one point's kinematics and ``qd`` (6,) rad/s (finite float64), ``(a (k, 6), b (k,),
    bd (k,), h (k,))``: :func:`pair_arrays` for that one point with a ball of radius 0."""
    one = PointsKinematics(
        p=kinematics.p[None], J=kinematics.J[None], jdot_qd=kinematics.jdot_qd[None]
    )
    return pair_arrays(centres, radii, _NO_BALL, one, qd)


_NO_BALL = np.zeros(1)
_NO_BALL.flags.writeable = False


@functools.lru_cache(maxsize=64)
def point_radii(points: tuple[ControlPoint, ...]) -> NDArray[np.float64]:
    """The radii (n,) m of ``points`` as a read-only array, made once per tuple of points."""
    radii = np.array([point.radius for point in points], dtype=np.float64)
    radii.flags.writeable = False
    return radii


def pair_arrays(
    centres: NDArray[np.float64],
    radii: NDArray[np.float64],
    ball_radii: NDArray[np.float64],
    kinematics: PointsKinematics,
    qd: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`barrier_terms` of every (point, sphere) pair in one vectorised pass, point-major
    (the first point with every sphere first), each sphere inflated by the point's ball radius:
    for centres (k, 3) m, radii (k,) m, ball radii (n,) m, the points' stacked kinematics and
    ``qd`` (6,) rad/s, ``(a (n k, 6), b, bd, h (n k,))``."""
    n, k = len(ball_radii), len(radii)
    offsets = kinematics.p[:, None, :] - centres[None, :, :]  # (n, k, 3)
    a = 2.0 * np.matmul(offsets, kinematics.J).reshape(n * k, kinematics.J.shape[2])  # (n k, 6)
    velocity = kinematics.J @ qd  # (n, 3)
    speed2 = np.add.reduce(velocity * velocity, axis=1)  # (n,)
    curvature = np.matmul(offsets, kinematics.jdot_qd[:, :, None])[:, :, 0]  # (n, k)
    h = 2.0 * (speed2[:, None] + curvature)
    reach = radii[None, :] + ball_radii[:, None]
    b = np.add.reduce(offsets * offsets, axis=2) - reach * reach
    return a, b.reshape(n * k), a @ qd, h.reshape(n * k)


def pair_terms(
    obstacles: Sequence[Sphere],
    points: Sequence[ControlPoint],
    kinematics: Sequence[ToolKinematics] | PointsKinematics,
    qd: ArrayLike,
) -> tuple[BarrierTerms, ...]:
    """The barrier terms of every (point, obstacle) pair, point-major (``points[0]`` with every
    obstacle first), each obstacle inflated by the point's radius; ``kinematics[i]`` is
    ``points[i]``'s (or the points' stacked kinematics). :func:`pair_arrays` as objects."""
    if not isinstance(kinematics, PointsKinematics):
        kinematics = PointsKinematics.stack(kinematics)
    if len(kinematics) != len(points):
        raise ValueError(f"{len(points)} points but kinematics of {len(kinematics)}")
    a, b, bd, h = pair_arrays(
        *sphere_arrays(tuple(obstacles)),
        point_radii(tuple(points)),
        kinematics,
        np.asarray(qd, dtype=np.float64),
    )
    return tuple(
        BarrierTerms(b=float(b[i]), a=a[i], bd=float(bd[i]), h=float(h[i])) for i in range(len(b))
    )


def _pair_offsets(
    obstacles: Sequence[Sphere], points: Sequence[ControlPoint], positions: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each point's offset from each sphere's centre (n_points, n_obstacles, 3) m and the sum
    of the two radii (n_points, n_obstacles) m, for point positions (n_points, 3) m."""
    centres, radii = sphere_arrays(tuple(obstacles))
    positions = np.asarray(positions, dtype=np.float64).reshape(len(points), 3)
    reach = radii[None, :] + point_radii(tuple(points))[:, None]
    return positions[:, None, :] - centres[None, :, :], reach


def pair_barriers(
    obstacles: Sequence[Sphere], points: Sequence[ControlPoint], positions: ArrayLike
) -> NDArray[np.float64]:
    """(n_points, n_obstacles) barrier ``b`` of each point's ball against each sphere, m^2
    (negative: inside), for point positions (n_points, 3) m, in one vectorised pass."""
    offsets, reach = _pair_offsets(obstacles, points, positions)
    return np.add.reduce(offsets * offsets, axis=2) - reach * reach


def pair_distances(
    obstacles: Sequence[Sphere], points: Sequence[ControlPoint], positions: ArrayLike
) -> NDArray[np.float64]:
    """(n_points, n_obstacles) signed distance from each point's ball to each sphere, m
    (negative: inside), for point positions (n_points, 3) m."""
    offsets, reach = _pair_offsets(obstacles, points, positions)
    return np.linalg.norm(offsets, axis=2) - reach


def _sphere(item: Any) -> Sphere:
    """A sphere from a ``Sphere``, a ``(centre, radius)`` pair, ``[x, y, z, r]`` or a
    ``{"center", "radius"}`` mapping (m); ``ValueError`` for anything else."""
    if isinstance(item, Sphere):
        return item
    if isinstance(item, Mapping):
        if set(item) != {"center", "radius"}:
            raise ValueError(f"needs the keys center and radius, got {sorted(item)}")
        center, radius = item["center"], item["radius"]
    elif isinstance(item, Sequence) and not isinstance(item, str) and len(item) == 4:
        center, radius = item[:3], item[3]
    else:
        center, radius = item
    c, r = np.asarray(center), np.asarray(radius)
    if c.dtype.kind not in "iuf" or r.dtype.kind not in "iuf" or c.shape != (3,) or r.shape:
        raise ValueError(f"center must be 3 numbers and radius one, got {center!r}, {radius!r}")
    return Sphere((float(c[0]), float(c[1]), float(c[2])), float(r))
