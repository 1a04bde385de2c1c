"""Obstacles of any shape: spheres, planes (a table, a wall), oriented boxes and capsules.

Every obstacle gives, for a control point ``p(q)`` (a ball of radius ``rho``, Jacobian ``J``
(3, n), ``Jdot qd``) the barrier ``b(q) >= 0`` outside it and the terms a high-order CBF needs
(NOTES section 12):

    a = grad_b = g^T J               g = db/dp (3,)
    bd = a qd
    h = bdd - a qdd = v^T H v + g^T (Jdot qd)      v = J qd, H = d^2 b / dp^2 (3, 3)

**Distance-squared shapes** (sphere, capsule, box): ``b = d(p)^2 - R^2`` with ``d`` the distance
from ``p`` to the shape's core and ``R`` the shape's radius plus ``rho``; ``g = 2 w`` with ``w``
the offset from the core's closest point, ``H = 2 P`` with ``P`` a projection:

* sphere (centre ``c``, radius ``r``): core the centre, ``w = p - c``, ``P = I``: C-infinity;
* capsule (segment ``a``-``b``, radius ``r``): ``t* = clamp((p - a)^T e_ab / |b - a|, 0, 1)``,
  ``w = p - a - t* (b - a)``; ``P = I - e e^T`` beside the segment (``e`` the unit axis), ``I``
  beyond its ends: C1, the Hessian piecewise constant;
* box (centre ``c``, half-extents ``h``, orientation ``R_b`` from ``rpy``, optional rounding
  ``radius``): in the box frame ``p_l = R_b^T (p - c)``, ``w_l = sign(p_l) max(|p_l| - h, 0)``,
  ``P = R_b diag(|p_l| > h) R_b^T``: the active axes (a face: one, an edge: two, a corner: three).
  C1 with a bounded, piecewise-constant Hessian (``0 <= P <= I``).

Why the piecewise Hessian is enough (the box and the capsule are not C2). The filter's rows are
evaluated at each sample and hold the torque for one period; the sampled-data row (``hocbf.py``)
uses ``h`` to second order over the hold. Where the point crosses from a face region into an edge
region during a hold, the true ``h`` grows by ``2 |v_perp|^2`` (the newly active axis' speed);
the barrier itself is C1, so ``b`` and ``bd`` stay continuous and the change of ``bdd`` over the
hold is bounded by ``2 |v|^2``, a term of order ``dt^2 |v|^2`` in ``b+``: at 2 ms and 1 m/s,
4e-6 m^2, below the rows' slack at the sampled-data margin. The finite-difference tests
(``tests/test_shapes.py``) check ``g`` and ``h`` inside each region; the random tabletop sweep
checks the closed loop. A smooth superquadric ``sum (p_i / a_i)^(2k) <= 1`` would need
``a_i >= h_i 3^(1/2k)`` to contain the box (k = 4: 15 % larger, k = 8: 7 %) and is stiff near its
edges: the exact box with its piecewise Hessian is both tighter and better conditioned.

A box's reach ``R`` is at least :data:`MIN_BOX_REACH`: with ``R = 0`` (the tool point, a sharp
box) the gradient ``2 w`` vanishes on the surface and the row loses its relative degree; the
rounded box ``box + ball(R)`` contains the box, so keeping out of it is conservative by ``R``.

**Planes** (``point`` ``p0`` on it, unit ``normal`` ``n`` pointing to the free side):
``b = n^T (p - p0) - rho``, linear in ``p`` (units m, not m^2): ``g = n``, ``H = 0``.

In every function the rows are point-major: the first point with every obstacle first, as the
spheres' :func:`~gpcbf_gym.barrier.pair_arrays`, which the all-sphere case still uses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeAlias, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.barrier import (
    MAX_OBSTACLES,
    Sphere,
    _sphere,
    pair_arrays,
    point_radii,
    sphere_arrays,
)
from gpcbf_gym.robot._validate import nonnegative, positive
from gpcbf_gym.robot.model import PointsKinematics
from gpcbf_gym.robot.points import ControlPoint

MIN_BOX_REACH = 0.005
"""m: the smallest reach (box rounding plus the point's radius) a box's barrier uses (module
docstring): a tool point keeps at least this far from a sharp box."""

MAX_SHAPES = 16
"""At most this many obstacles of any shape per scene (spheres: :data:`MAX_OBSTACLES`)."""

Arrays: TypeAlias = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
"""``(a (n, d), b (n,), h (n,))`` of one obstacle for ``n`` points."""


def _vector3(name: str, value: Any) -> tuple[float, float, float]:
    array = np.asarray(value)
    if array.dtype.kind not in "iuf" or array.shape != (3,):
        raise ValueError(f"{name} must be 3 numbers, got {value!r}")
    array = array.astype(np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return (float(array[0]), float(array[1]), float(array[2]))


@dataclass(frozen=True)
class Plane:
    """A half-space obstacle: everything behind the plane through ``point`` with ``normal``.

    Attributes:
        point: (3,) a point on the plane, world frame, m.
        normal: (3,) the normal toward the free side (normalised on construction).

    Raises:
        ValueError: a non-finite point or a zero, non-finite normal.
    """

    point: tuple[float, float, float]
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        point = _vector3("Plane.point", self.point)
        normal = np.array(_vector3("Plane.normal", self.normal))
        length = float(np.linalg.norm(normal))
        if length < 1e-9:
            raise ValueError(f"Plane.normal must not be zero, got {self.normal}")
        object.__setattr__(self, "point", point)
        object.__setattr__(self, "normal", tuple(float(v) for v in normal / length))

    def arrays(
        self,
        p: NDArray[np.float64],
        J: NDArray[np.float64],
        jdot_qd: NDArray[np.float64],
        v: NDArray[np.float64],
        rho: NDArray[np.float64],
    ) -> Arrays:
        """``(a, b, h)`` for points ``p`` (n, 3) m with Jacobians ``J`` (n, 3, d), ``Jdot qd`` (n,
        3), velocities ``v`` (n, 3) m/s and radii ``rho`` (n,) m; ``b`` in m."""
        n = np.array(self.normal)
        a = np.einsum("k,nkd->nd", n, J)
        return a, (p - np.array(self.point)) @ n - rho, jdot_qd @ n

    def distances(self, p: NDArray[np.float64], rho: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n,) signed distance from each ball (centre ``p`` (n, 3), radius ``rho``) to the
        half-space, m (negative: inside)."""
        return (p - np.array(self.point)) @ np.array(self.normal) - rho

    def as_dict(self) -> dict[str, Any]:
        """The scenario-file entry (``{"type": "plane", ...}``)."""
        return {"type": "plane", "point": list(self.point), "normal": list(self.normal)}


def _rotation(rpy: tuple[float, float, float]) -> NDArray[np.float64]:
    """World-from-body rotation of roll-pitch-yaw (URDF and PyBullet: ``Rz(y) Ry(p) Rx(r)``)."""
    r, p, y = rpy
    cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@dataclass(frozen=True)
class Box:
    """An oriented box obstacle, optionally rounded (the box grown by a ball of ``radius``).

    Attributes:
        center: (3,) centre, world frame, m.
        half_extents: (3,) half side lengths along the box's axes, m (> 0).
        rpy: (3,) roll, pitch, yaw of the box's axes, rad.
        radius: rounding radius, m (>= 0): the obstacle is every point within it of the box.

    Raises:
        ValueError: non-finite values, a half-extent <= 0 or a negative radius.
    """

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vector3("Box.center", self.center))
        half = _vector3("Box.half_extents", self.half_extents)
        if min(half) <= 0.0:
            raise ValueError(f"Box.half_extents must be > 0, got {self.half_extents}")
        object.__setattr__(self, "half_extents", half)
        object.__setattr__(self, "rpy", _vector3("Box.rpy", self.rpy))
        object.__setattr__(self, "radius", nonnegative("Box.radius", self.radius))

    @property
    def rotation(self) -> NDArray[np.float64]:
        """(3, 3) world-from-box rotation."""
        return _rotation(self.rpy)

    def _local(
        self, p: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The points in the box frame (n, 3), their offset from the box in it (n, 3) and the
        rotation."""
        R = self.rotation
        local = (p - np.array(self.center)) @ R
        excess = np.abs(local) - np.array(self.half_extents)
        return local, np.sign(local) * np.maximum(excess, 0.0), R

    def arrays(
        self,
        p: NDArray[np.float64],
        J: NDArray[np.float64],
        jdot_qd: NDArray[np.float64],
        v: NDArray[np.float64],
        rho: NDArray[np.float64],
    ) -> Arrays:
        """``(a, b, h)`` (as :meth:`Plane.arrays`; ``b`` in m^2, the reach at least
        :data:`MIN_BOX_REACH`)."""
        _, w_local, R = self._local(p)
        w = w_local @ R.T
        reach = np.maximum(self.radius + rho, MIN_BOX_REACH)
        a = 2.0 * np.einsum("nk,nkd->nd", w, J)
        active = w_local != 0.0
        v_local = v @ R
        h = 2.0 * np.add.reduce(active * v_local * v_local, axis=1) + 2.0 * np.add.reduce(
            w * jdot_qd, axis=1
        )
        return a, np.add.reduce(w_local * w_local, axis=1) - reach * reach, h

    def distances(self, p: NDArray[np.float64], rho: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n,) signed distance from each ball to the (rounded) box, m (negative: inside)."""
        local, w_local, _ = self._local(p)
        outside = np.linalg.norm(w_local, axis=1)
        inside = np.max(np.abs(local) - np.array(self.half_extents), axis=1)
        return np.where(outside > 0.0, outside, np.minimum(inside, 0.0)) - self.radius - rho

    def as_dict(self) -> dict[str, Any]:
        """The scenario-file entry (``{"type": "box", ...}``)."""
        out: dict[str, Any] = {
            "type": "box",
            "center": list(self.center),
            "half_extents": list(self.half_extents),
        }
        if any(self.rpy):
            out["rpy"] = list(self.rpy)
        if self.radius:
            out["radius"] = self.radius
        return out


@dataclass(frozen=True)
class Capsule:
    """A capsule obstacle: every point within ``radius`` of the segment ``a``-``b`` (a pole, a
    cable, a pipe).

    Attributes:
        a, b: (3,) the segment's ends, world frame, m (distinct).
        radius: m (> 0).

    Raises:
        ValueError: non-finite ends, ends closer than 1e-6 m (a sphere) or a radius <= 0.
    """

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float

    def __post_init__(self) -> None:
        a, b = _vector3("Capsule.a", self.a), _vector3("Capsule.b", self.b)
        if math.dist(a, b) < 1e-6:
            raise ValueError(f"Capsule ends must differ (use a sphere), got {a} and {b}")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "radius", positive("Capsule.radius", self.radius))

    def _offsets(
        self, p: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Each point's offset from its closest point of the segment (n, 3), whether that
        closest point is inside the segment (n,) and the unit axis (3,)."""
        start, axis = np.array(self.a), np.array(self.b) - np.array(self.a)
        length2 = float(axis @ axis)
        t = (p - start) @ axis / length2
        beside = (t > 0.0) & (t < 1.0)
        t = np.clip(t, 0.0, 1.0)
        return p - start - t[:, None] * axis, beside, axis / math.sqrt(length2)

    def arrays(
        self,
        p: NDArray[np.float64],
        J: NDArray[np.float64],
        jdot_qd: NDArray[np.float64],
        v: NDArray[np.float64],
        rho: NDArray[np.float64],
    ) -> Arrays:
        """``(a, b, h)`` (as :meth:`Plane.arrays`; ``b`` in m^2)."""
        w, beside, e = self._offsets(p)
        reach = self.radius + rho
        a = 2.0 * np.einsum("nk,nkd->nd", w, J)
        along = v @ e
        speed2 = np.add.reduce(v * v, axis=1) - np.where(beside, along * along, 0.0)
        h = 2.0 * speed2 + 2.0 * np.add.reduce(w * jdot_qd, axis=1)
        return a, np.add.reduce(w * w, axis=1) - reach * reach, h

    def distances(self, p: NDArray[np.float64], rho: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n,) signed distance from each ball to the capsule, m (negative: inside)."""
        w, _, _ = self._offsets(p)
        return np.linalg.norm(w, axis=1) - self.radius - rho

    def as_dict(self) -> dict[str, Any]:
        """The scenario-file entry (``{"type": "capsule", ...}``)."""
        return {"type": "capsule", "a": list(self.a), "b": list(self.b), "radius": self.radius}


Obstacle: TypeAlias = Sphere | Plane | Box | Capsule
"""Any obstacle the filter, the planner and the environment know."""

SHAPE_TYPES: dict[str, type] = {"sphere": Sphere, "plane": Plane, "box": Box, "capsule": Capsule}
"""The ``type`` of a scenario entry and its class."""


def _sphere_arrays(
    sphere: Sphere,
    p: NDArray[np.float64],
    J: NDArray[np.float64],
    jdot_qd: NDArray[np.float64],
    v: NDArray[np.float64],
    rho: NDArray[np.float64],
) -> Arrays:
    """``(a, b, h)`` of one sphere (as :meth:`Plane.arrays`; ``b`` in m^2)."""
    w = p - np.array(sphere.center)
    reach = sphere.radius + rho
    a = 2.0 * np.einsum("nk,nkd->nd", w, J)
    h = 2.0 * (np.add.reduce(v * v, axis=1) + np.add.reduce(w * jdot_qd, axis=1))
    return a, np.add.reduce(w * w, axis=1) - reach * reach, h


def _arrays(
    shape: Obstacle,
    p: NDArray[np.float64],
    J: NDArray[np.float64],
    jdot_qd: NDArray[np.float64],
    v: NDArray[np.float64],
    rho: NDArray[np.float64],
) -> Arrays:
    if isinstance(shape, Sphere):
        return _sphere_arrays(shape, p, J, jdot_qd, v, rho)
    return shape.arrays(p, J, jdot_qd, v, rho)


def all_spheres(obstacles: Sequence[Obstacle]) -> bool:
    """Whether every obstacle is a sphere (the vectorised sphere path applies)."""
    return all(type(shape) is Sphere for shape in obstacles)


def obstacle_arrays(
    obstacles: tuple[Obstacle, ...],
    ball_radii: NDArray[np.float64],
    kinematics: PointsKinematics,
    qd: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The barrier terms of every (point, obstacle) pair, point-major, for any shapes: for ball
    radii (n,) m, the points' stacked kinematics and ``qd`` (d,) rad/s, ``(a (n k, d), b, bd, h
    (n k,))`` (the spheres' :func:`~gpcbf_gym.barrier.pair_arrays` when all are spheres)."""
    if all_spheres(obstacles):
        spheres = cast(tuple[Sphere, ...], obstacles)
        return pair_arrays(*sphere_arrays(spheres), ball_radii, kinematics, qd)
    p, J, jdot = kinematics.p, kinematics.J, kinematics.jdot_qd
    n, k, d = len(p), len(obstacles), J.shape[2]
    v = J @ qd
    a = np.empty((n, k, d))
    b = np.empty((n, k))
    h = np.empty((n, k))
    for j, shape in enumerate(obstacles):
        a[:, j], b[:, j], h[:, j] = _arrays(shape, p, J, jdot, v, ball_radii)
    rows = a.reshape(n * k, d)
    return rows, b.reshape(n * k), rows @ qd, h.reshape(n * k)


def obstacle_barriers(
    obstacles: Sequence[Obstacle], points: Sequence[ControlPoint], positions: ArrayLike
) -> NDArray[np.float64]:
    """(n_points, n_obstacles) barrier ``b`` of each point's ball against each obstacle (in each
    obstacle's units; negative: inside), for point positions (n_points, 3) m."""
    p = np.asarray(positions, dtype=np.float64).reshape(len(points), 3)
    rho = point_radii(tuple(points))
    zeros_J = np.zeros((len(p), 3, 1))
    zeros = np.zeros_like(p)
    return np.stack(
        [_arrays(shape, p, zeros_J, zeros, zeros, rho)[1] for shape in obstacles], axis=1
    ).reshape(len(p), len(obstacles))


def obstacle_distances(
    obstacles: Sequence[Obstacle], points: Sequence[ControlPoint], positions: ArrayLike
) -> NDArray[np.float64]:
    """(n_points, n_obstacles) signed distance from each point's ball to each obstacle, m
    (negative: inside; a box's true surface, not its barrier's :data:`MIN_BOX_REACH`)."""
    p = np.asarray(positions, dtype=np.float64).reshape(len(points), 3)
    rho = point_radii(tuple(points))
    columns = [
        np.linalg.norm(p - np.array(s.center), axis=1) - s.radius - rho
        if isinstance(s, Sphere)
        else s.distances(p, rho)
        for s in obstacles
    ]
    return np.stack(columns, axis=1).reshape(len(p), len(obstacles))


def shape_dict(shape: Obstacle) -> dict[str, Any]:
    """The scenario-file entry of ``shape`` (a sphere's: ``type``, ``center``, ``radius``)."""
    if isinstance(shape, Sphere):
        return {"type": "sphere", "center": list(shape.center), "radius": shape.radius}
    return shape.as_dict()


def shape_name(shape: Obstacle) -> str:
    """``"sphere"``, ``"plane"``, ``"box"`` or ``"capsule"``."""
    return next(name for name, cls in SHAPE_TYPES.items() if isinstance(shape, cls))


_FIELDS = {
    "plane": ({"point"}, {"normal"}),
    "box": ({"center", "half_extents"}, {"rpy", "radius"}),
    "capsule": ({"a", "b", "radius"}, set()),
    "sphere": ({"center", "radius"}, set()),
}


def obstacle(item: Any) -> Obstacle:
    """One obstacle from a shape object, a ``{"type": ..., ...}`` mapping (the fields of the
    type's class) or a sphere's ``(centre, radius)`` / ``[x, y, z, r]`` / ``{"center",
    "radius"}``.

    Raises:
        ValueError: an unknown type, missing or unknown fields, or invalid values.
    """
    if isinstance(item, Plane | Box | Capsule | Sphere):
        return item
    if isinstance(item, Mapping) and "type" in item:
        kind = item["type"]
        if kind not in _FIELDS:
            raise ValueError(f"unknown obstacle type {kind!r}; known: {sorted(_FIELDS)}")
        required, optional = _FIELDS[kind]
        given = set(item) - {"type"}
        if not required <= given or not given <= required | optional:
            raise ValueError(
                f"a {kind} needs {sorted(required)}"
                + (f" (optional {sorted(optional)})" if optional else "")
                + f", got {sorted(given)}"
            )
        fields = {key: item[key] for key in given}
        if kind == "sphere":
            return _sphere(fields)
        if isinstance(fields.get("radius"), bool | str):  # float("0.1") would take a string
            raise ValueError(f"{kind}.radius must be a number, got {fields['radius']!r}")
        shape: Obstacle = SHAPE_TYPES[kind](**fields)
        return shape
    return _sphere(item)


def obstacles_from(name: str, value: Any, limit: int = MAX_SHAPES) -> tuple[Obstacle, ...]:
    """1 to ``limit`` obstacles from a list of entries (:func:`obstacle`), at most
    :data:`MAX_OBSTACLES` of them spheres.

    Raises:
        ValueError: naming ``name`` and the entry, for anything else or a count out of range.
    """
    if isinstance(value, Sphere | Plane | Box | Capsule | Mapping | str) or not isinstance(
        value, Sequence
    ):
        raise ValueError(f"{name} must be a list of obstacles, got {value!r}")
    shapes = []
    for i, item in enumerate(value):
        try:
            shapes.append(obstacle(item))
        except (TypeError, ValueError) as error:
            raise ValueError(f"{name}[{i}] is not an obstacle: {error}") from error
    if not 1 <= len(shapes) <= limit:
        raise ValueError(f"{name} must hold 1 to {limit} obstacles, got {len(shapes)}")
    spheres = sum(isinstance(shape, Sphere) for shape in shapes)
    if spheres > MAX_OBSTACLES:
        raise ValueError(f"{name} holds {spheres} spheres; at most {MAX_OBSTACLES}")
    return tuple(shapes)
