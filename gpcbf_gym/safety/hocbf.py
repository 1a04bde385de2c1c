"""The GP-HOCBF constraint row (paper eqs. 39-41, NOTES section 3), as numbers.

For a sphere barrier with ``a = grad_b``, ``h = 2||J qd||^2 + 2 (p - p_o)^T Jdot qd`` and the
nominal acceleration terms ``f0_low``, ``g0_low = Mh^-1``, the second HOCBF condition
``psi2 = bdd + (k1 + k2) bd + k1 k2 b >= 0`` with the error terms bounded by
:class:`~gpcbf_gym.safety.bounds.RowBounds` becomes, for each row ``i``,

    c_i + g_i^T u - rho_i^T |u - u_c| >= 0
    c_i = h + a f0_low + drift_lower + (k1 + k2) a qd + k1 k2 b
    g_i = g0_low^T a + m

which is concave in ``u`` (``rho >= 0``), so the filter's QP is convex. ``u_c`` is the torque at
which the uncertainty source centred its input-gain bound (zero unless it was asked to and can:
:class:`~gpcbf_gym.safety.bounds.RowBounds`).

**Sampled-data rows** (``sampled_data``, the filter's default when it knows the control period
``dt``). The torque is held for ``dt`` and the plant integrates semi-implicitly (PyBullet:
``qd+ = qd + dt qdd``, ``q+ = q + dt qd+``), so over one period

    b+  = b + dt grad_b qd+ + dt^2 h / 2  =  b + dt bd + dt^2 (a qdd + h / 2)
    bd+ = grad_b qd+ = bd + dt a qdd                      (the velocity that moves the tool)

to second order, where the continuous model has ``b + dt bd + dt^2 (a qdd + h) / 2``: when the
tool slides along the sphere, ``a qdd ~ -h`` (the centripetal acceleration), and the step
loses ``dt^2 h / 2`` more than the row assumed, every step. With the row taken at the sample
alone, the exact-model (oracle) filter entered by 0.02-0.04 mm in 2 of 30 random Track scenarios
(24 steps) at 500 Hz. The sampled-data row uses the end-of-hold values in the HOCBF's lower
terms, ``psi2+ = h + a qdd + (k1 + k2) bd+ + k1 k2 b+ >= 0``, i.e.

    (1 + k1 k2 dt^2 / 2) h + (1 + (k1 + k2) dt + k1 k2 dt^2) a qdd + (k1 + k2 + k1 k2 dt) bd
        + k1 k2 b  >=  0,

the same row form with ``a`` scaled (the uncertainty bounds scale with it). It kept the oracle out
of both scenarios (+0.15 and +0.22 mm) at a 3-4 % larger correction; ``dt = 0`` gives the
paper's row. With ``physics_substeps > 1`` the plant's own step is shorter and the row is
slightly conservative.

Optional joint-speed rows (``speed_limits``), sampled-data by design: the continuous-time
condition on ``v_j^2 - qd_j^2`` says nothing at ``qd_j = 0``, and the UR3's wrists (no rotor
inertia in the URDF) reach several times their speed limit within one 2 ms step. Instead, the
speed after one control period ``dt``, ``qd_j + dt qdd_j``, must not use more than a fraction
``gamma`` of the remaining headroom, from both sides:

    gamma (v_j - qd_j) - dt qdd_j >= 0,    gamma (v_j + qd_j) + dt qdd_j >= 0

rows of the same form with directions ``a = -dt e_j`` and ``a = +dt e_j`` in joint-acceleration
space, bounded by the same uncertainty source (units: rad/s).

Rows are ordered: one per obstacle, then the arm's constraints (joint limits, workspace,
self-collision: :mod:`gpcbf_gym.constraints`), then two per joint for the speeds. With control
points (``points``, see :mod:`gpcbf_gym.robot.points`) the obstacle rows are one per (point,
obstacle) pair, point-major, each point's ball kept out of every obstacle of any shape
(:func:`~gpcbf_gym.shapes.obstacle_arrays`; planes' and joint limits' rows are in m and rad,
the others in m^2: each row is homogeneous in its own units).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import cast

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.barrier import BarrierTerms, Sphere, point_radii, sphere_arrays, sphere_terms
from gpcbf_gym.constraints import ArmConstraints
from gpcbf_gym.robot.model import PointsKinematics
from gpcbf_gym.robot.points import ControlPoint
from gpcbf_gym.safety.bounds import RowBounds, UncertaintySource
from gpcbf_gym.shapes import Obstacle, all_spheres, obstacle_arrays
from gpcbf_gym.types import ControlModel


@dataclass(frozen=True)
class HOCBFRows:
    """``k`` constraint rows ``c + G u - rho |u - u_c| >= 0`` at one state.

    Attributes:
        c: (k,) constant part, m^2/s^2.
        G: (k, 6) linear part, m^2/s^2 per Nm.
        rho: (k, 6) robust part (>= 0), m^2/s^2 per Nm.
        part: the nominal-model part they were bounded from (barrier terms as arrays,
            ``g0_low``).
        bounds: the error bounds used.
        timings: wall time of each part, s: ``model_s`` (kinematics and nominal dynamics),
            ``uncertainty_s`` (GP posterior or truth), ``assembly_s`` (the rows).
    """

    c: NDArray[np.float64]
    G: NDArray[np.float64]
    rho: NDArray[np.float64]
    part: ModelRows
    bounds: RowBounds
    timings: dict[str, float]

    @property
    def barriers(self) -> tuple[BarrierTerms, ...]:
        """The barrier terms of each obstacle row (``b``, ``a``, ``bd``, ``h``) as objects."""
        return self.part.barriers

    @property
    def g0_low(self) -> NDArray[np.float64]:
        """(6, 6) ``Mh^-1`` at the state (reused by the inverse-inertia cost)."""
        return self.part.g0_low

    @property
    def n_obstacle_rows(self) -> int:
        """How many of the ``k`` rows are obstacle rows (the first ones); the rest are
        joint-speed rows."""
        return len(self.part.b)

    @property
    def centre(self) -> NDArray[np.float64] | None:
        """(6,) ``u_c``, Nm (None: zero): the bounds' centre."""
        return self.bounds.centre

    def margin(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """(k,) row values ``c + G u - rho |u - u_c|`` at torque ``u`` (6,) Nm."""
        centre = self.bounds.centre
        return self.c + self.G @ u - self.rho @ np.abs(u if centre is None else u - centre)

    def error_lower(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """(k,) the lower bound on each row's model-error term ``A_i Delta(x, u)`` at ``u`` (6,)
        Nm: the exact cone if the source has one, else this bound."""
        exact = self.bounds.cone_lower(u)
        return self.bounds.lower(u) if exact is None else exact

    def cone_margin(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """(k,) row values at ``u`` (6,) Nm with the exact cone bound in place of this one (the
        same as :meth:`margin` if the source has no cone)."""
        return self.cone_terms(u)[0]

    def cone_terms(self, u: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`cone_margin` and :meth:`error_lower` at ``u`` (6,) Nm, the cone evaluated
        once."""
        exact = self.bounds.cone_lower(u)
        margin = self.margin(u)
        if exact is None:
            return margin, self.bounds.lower(u)
        return margin - self.bounds.lower(u) + exact, exact


@dataclass(frozen=True)
class ModelRows:
    """The nominal-model part of the rows at one state, before any error bound: ``A`` (k, 6)
    (the rows' ``grad_b``, scaled for sampled-data rows), ``c_model`` (k,), the barrier terms,
    ``g0_low`` (6, 6) and ``f0_low`` (6,). One per state: the filter bounds it at several
    centres, and learns from the state's measured acceleration with the same ``f0_low`` and
    ``g0_low``."""

    A: NDArray[np.float64]
    c_model: NDArray[np.float64]
    terms: tuple[NDArray[np.float64], ...]
    """The obstacle rows' barrier terms as arrays ``(a (n, 6), b, bd, h (n,))``."""
    g0_low: NDArray[np.float64]
    model_s: float
    assembly_s: float
    f0_low: NDArray[np.float64]
    psi1: NDArray[np.float64]
    """(k,) ``bd + k1 b``, m^2/s."""

    @property
    def b(self) -> NDArray[np.float64]:
        """(k,) the barrier values, m^2."""
        return self.terms[1]

    @cached_property
    def barriers(self) -> tuple[BarrierTerms, ...]:
        """The barrier terms of each obstacle row (made when first asked for: a screened step
        needs only the arrays)."""
        a, b, bd, h = self.terms
        return tuple(
            BarrierTerms(b=float(b[i]), a=a[i].copy(), bd=float(bd[i]), h=float(h[i]))
            for i in range(len(b))
        )


def model_rows(
    x: NDArray[np.float64],
    model: ControlModel,
    obstacles: Sequence[Obstacle],
    k1: float,
    k2: float,
    speed_limits: NDArray[np.float64] | None = None,
    control_dt: float = 0.002,
    speed_decay: float = 0.5,
    sampled_data: bool = False,
    points: Sequence[ControlPoint] | None = None,
    constraints: ArmConstraints | None = None,
) -> ModelRows:
    """The nominal-model part of :func:`hocbf_rows` (same arguments).

    Raises:
        TypeError: ``points`` with a model that has no ``points_kinematics``.
    """
    start = time.perf_counter()
    n = len(x) // 2
    q, qd = x[:n], x[n:]
    combined = getattr(model, "control_terms", None)  # one call, the state checked once
    if points is None and combined is not None:
        kinematics, f0_low, g0_low = combined(x)
    else:
        if points is None:
            kinematics = model.tool_kinematics(q, qd)
        else:
            stacked = _points_arrays(model, q, qd, points)
        f0_low, g0_low = model.acceleration_terms(x)
    modelled = time.perf_counter()
    obstacles = tuple(obstacles)
    if points is None and constraints is None and all_spheres(obstacles):
        spheres = cast(tuple[Sphere, ...], obstacles)
        A, b, bd, h = sphere_terms(*sphere_arrays(spheres), kinematics, qd)
    else:
        if points is None:
            stacked = PointsKinematics(
                p=kinematics.p[None], J=kinematics.J[None], jdot_qd=kinematics.jdot_qd[None]
            )
            radii = _NO_BALL
        else:
            radii = point_radii(tuple(points))
        A, b, bd, h = obstacle_arrays(obstacles, radii, stacked, qd)
        if constraints is not None:
            extra = constraints.arrays(q, qd, stacked, radii)
            A, b, bd, h = (
                np.concatenate([x, y]) for x, y in zip((A, b, bd, h), extra, strict=True)
            )
    terms = (A, b, bd, h)
    if sampled_data:  # b and bd at the end of the hold (module docstring)
        dt = control_dt
        A = (1.0 + (k1 + k2) * dt + k1 * k2 * dt**2) * A
        c_model = (
            (1.0 + 0.5 * k1 * k2 * dt**2) * h
            + A @ f0_low
            + (k1 + k2 + k1 * k2 * dt) * bd
            + k1 * k2 * b
        )
    else:
        c_model = h + A @ f0_low + (k1 + k2) * bd + k1 * k2 * b
    if speed_limits is not None:
        step = control_dt * np.eye(len(qd))
        A_speed = np.vstack([-step, step])
        headroom = np.concatenate([speed_limits - qd, speed_limits + qd])
        c_speed = speed_decay * headroom + A_speed @ f0_low
        A = np.vstack([A, A_speed])
        c_model = np.concatenate([c_model, c_speed])
    psi1 = bd + k1 * b
    return ModelRows(
        A,
        c_model,
        terms,
        g0_low,
        modelled - start,
        time.perf_counter() - modelled,
        f0_low,
        psi1,
    )


_NO_BALL = np.zeros(1)
_NO_BALL.flags.writeable = False


def _points_arrays(
    model: ControlModel,
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    points: Sequence[ControlPoint],
) -> PointsKinematics:
    """The points' stacked kinematics from ``model`` (its ``points_arrays``, else its
    ``points_kinematics`` stacked).

    Raises:
        TypeError: a model with neither.
    """
    arrays = getattr(model, "points_arrays", None)
    if arrays is not None:
        return arrays(q, qd, points)
    points_kinematics = getattr(model, "points_kinematics", None)
    if points_kinematics is None:
        raise TypeError(
            f"control points need a model with points_kinematics; {type(model).__name__} has none"
        )
    return PointsKinematics.stack(points_kinematics(q, qd, points))


def bounded_rows(
    x: NDArray[np.float64],
    part: ModelRows,
    uncertainty: UncertaintySource,
    k_delta: float,
    centre: NDArray[np.float64] | None = None,
    gradient: bool = False,
) -> HOCBFRows:
    """``part`` with the error bounds of ``uncertainty`` at ``x`` (centred at ``centre``, on the
    cone's tangent with ``gradient``; see :func:`hocbf_rows`)."""
    before_bounds = time.perf_counter()
    bounds = (
        uncertainty.row_bounds(x, part.A, k_delta)
        if centre is None
        else uncertainty.row_bounds(x, part.A, k_delta, centre=centre, gradient=gradient)  # type: ignore[call-arg]
    )
    bounded = time.perf_counter()
    c = part.c_model + bounds.drift_lower
    G = part.A @ part.g0_low + bounds.m
    timings = {
        "model_s": part.model_s,
        "uncertainty_s": bounded - before_bounds,
        "assembly_s": part.assembly_s + (time.perf_counter() - bounded),
    }
    return HOCBFRows(c, G, np.asarray(bounds.rho), part, bounds, timings)


def hocbf_rows(
    x: NDArray[np.float64],
    model: ControlModel,
    obstacles: Sequence[Obstacle],
    uncertainty: UncertaintySource,
    k1: float,
    k2: float,
    k_delta: float,
    speed_limits: NDArray[np.float64] | None = None,
    control_dt: float = 0.002,
    speed_decay: float = 0.5,
    sampled_data: bool = False,
    centre: NDArray[np.float64] | None = None,
    gradient: bool = False,
    points: Sequence[ControlPoint] | None = None,
    constraints: ArmConstraints | None = None,
) -> HOCBFRows:
    """Assemble the rows for ``obstacles`` (for every control point of ``points``, None: the
    tool point) at state ``x`` (12,) from the nominal model, and two
    joint-speed rows per joint if ``speed_limits`` (6,) rad/s are given (control period
    ``control_dt`` s, headroom fraction ``speed_decay``); ``sampled_data`` takes the obstacle
    rows at the end of the hold (see the module docstring); ``centre`` (6,) Nm asks the
    uncertainty source to centre its input-gain bound there (``gradient``: on the exact cone's
    tangent, see :class:`~gpcbf_gym.learning.AffineGPUncertainty`); ``constraints`` add the
    joint-limit, workspace and self-collision rows after the obstacle rows
    (:mod:`gpcbf_gym.constraints`)."""
    part = model_rows(
        x,
        model,
        obstacles,
        k1,
        k2,
        speed_limits,
        control_dt,
        speed_decay,
        sampled_data,
        points,
        constraints,
    )
    return bounded_rows(x, part, uncertainty, k_delta, centre, gradient)
