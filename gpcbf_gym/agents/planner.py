"""High-level CBF velocity planner (paper eqs. 36-38): a safe joint path for a tool reference.

At every planning step, with tool error ``e = p(q) - P(t)``:

    qd_des  = J^+ (Pdot(t) - gamma e)                      J^+: damped pseudo-inverse
              + k_posture (I - J^+ J) (q_home - q)         optional, off by default
    qd_safe = argmin_qd ||qd - qd_des||^2
              s.t.  grad_b_i(q) qd + alpha b_i(q) >= 0      one row per obstacle i (any shape)
                                                           [and per arm constraint]
                    -qd_max <= qd <= qd_max
    q      <- q + qd_safe dt                               (the paper omits the dt)

The planner is kinematic and uses only the (exact) kinematics of the nominal model. When the
box-clipped ``qd_des`` already satisfies every row it is the QP's exact solution (the box is
separable, so clipping is its projection, and a projection that meets the other constraints is
the optimum); then no solver is called. Otherwise DAQP solves the QP (dense, dual active set:
tens of microseconds) and its answer is kept if it meets every row and the box to 1e-9; if not,
or if DAQP reports no solution, the QP formulated once in cvxpy with Parameters (DPP) is solved
by Clarabel (the reference; the two agree to the solvers' tolerances, tested).

If the QP is infeasible (e.g. velocity limits too tight for the barrier rows), the planner solves
a relaxed QP with a heavily penalised slack on the rows, returns that best-effort velocity and
records the step as infeasible in the :class:`Plan`.

Redundancy: the tool position is 3 numbers and every shipped arm has 5 to 7 joints, so ``qd_des``
is the minimum-norm joint velocity of the task; ``posture_gain > 0`` adds a pull toward the arm's
home pose in the Jacobian's null space (it does not change the tool velocity), which keeps a
long track on a 7-joint arm (Panda) away from its joint limits. Off by default: the UR3's figures
are those of the paper's planner.

Damping: ``J^+ = J^T (J J^T + lambda^2 I)^-1`` with ``lambda^2 = lambda_max^2 (1 - (s/eps)^2)``
when the smallest singular value ``s`` of ``J`` is below ``eps``, else 0 (Nakamura-Hanafusa).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import cvxpy as cp
import daqp
import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.barrier import Sphere, pair_arrays, pair_barriers, point_radii, sphere_arrays
from gpcbf_gym.constraints import ArmConstraints
from gpcbf_gym.robot._validate import as_vector, positive
from gpcbf_gym.robot.model import RobotModel, ToolKinematics
from gpcbf_gym.robot.points import ControlPoint
from gpcbf_gym.shapes import Obstacle, all_spheres, obstacle_arrays, obstacle_barriers

Reference = Callable[[float], tuple[NDArray[np.float64], NDArray[np.float64]]]
"""A tool reference: time (s) -> ``P(t)`` (3,) m and ``Pdot(t)`` (3,) m/s."""

_SLACK_WEIGHT = 1e6
_DAQP_OPTIMAL = (1, 2)  # optimal, optimal with soft-constraint violations (none here)
_DAQP_TOLERANCE = 1e-9  # rad/s (rows: in their own units) a DAQP answer may miss by


@dataclass(frozen=True)
class PlannerConfig:
    """Gains and limits of the velocity planner.

    Attributes:
        gamma: task-space error gain in ``qd_des``, 1/s (paper: 10).
        alpha: linear class-K gain of the velocity CBF, 1/s (paper: 10).
        velocity_limits: (n,) joint speed limits, rad/s (None: the robot's,
            :attr:`~gpcbf_gym.robot.RobotSpec.velocity_limits`; the planner checks the length).
        damping_max: ``lambda_max`` of the damped pseudo-inverse, m.
        singular_threshold: ``eps``: damping starts when the smallest singular value is below, m.
        posture_gain: ``k_posture``, 1/s, of the null-space pull toward home (0: none).
    """

    gamma: float = 10.0
    alpha: float = 10.0
    velocity_limits: tuple[float, ...] | None = None
    damping_max: float = 0.02
    singular_threshold: float = 0.02
    posture_gain: float = 0.0

    def __post_init__(self) -> None:
        for name in ("gamma", "alpha", "damping_max", "singular_threshold"):
            value = getattr(self, name)
            positive(f"PlannerConfig.{name}", value)
        gain = self.posture_gain
        if not (isinstance(gain, int | float) and np.isfinite(gain) and gain >= 0.0):
            raise ValueError(f"PlannerConfig.posture_gain must be a finite number >= 0, got {gain}")
        if self.velocity_limits is None:
            return
        limits = np.asarray(self.velocity_limits, dtype=np.float64)
        if (
            limits.ndim != 1
            or not limits.size
            or not np.all(np.isfinite(limits))
            or np.any(limits <= 0)
        ):
            raise ValueError(
                f"PlannerConfig.velocity_limits must be finite numbers > 0 (one per joint), got "
                f"{self.velocity_limits}"
            )
        object.__setattr__(self, "velocity_limits", tuple(float(v) for v in limits))


@dataclass(frozen=True)
class Plan:
    """A planned safe joint path sampled at the control period.

    Attributes:
        t: (N,) time, s.
        q: (N, n) planned joint positions ``q_safe``, rad.
        qd: (N, n) planned joint velocities ``qd_safe``, rad/s (``qd[k]`` moves ``q[k]`` to
            ``q[k+1]``).
        qdd: (N, n) finite-difference accelerations of ``qd``, rad/s^2.
        tool: (N, 3) planned tool positions, m.
        reference: (N, 3) the reference ``P(t)``, m.
        b: (N, n_pairs) barrier values along the plan, m^2: one per obstacle, or with control
            points one per (point, obstacle) pair, point-major.
        infeasible: (N,) True where the hard QP had no solution and the relaxed one was used.
    """

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    qdd: NDArray[np.float64]
    tool: NDArray[np.float64]
    reference: NDArray[np.float64]
    b: NDArray[np.float64]
    infeasible: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.t)


class CBFVelocityPlanner:
    """Plans ``q_safe(t)``, ``qd_safe(t)`` for a tool reference past obstacles of any shape.

    Args:
        robot: kinematics provider (tool position, Jacobian); only kinematics are used.
        obstacles: the obstacles to avoid (one CBF row each; may be empty).
        config: gains and limits.
        points: control points kept out of every obstacle (one row per (point, obstacle) pair,
            :mod:`gpcbf_gym.robot.points`); None: the tool point alone.
        constraints: joint limits, a workspace and self-collision pairs
            (:class:`~gpcbf_gym.constraints.ArmConstraints`; their indices into ``points``), one
            row each after the obstacles'.

    Raises:
        ValueError: if ``config.velocity_limits`` is not one number per joint of ``robot``.
    """

    def __init__(
        self,
        robot: RobotModel,
        obstacles: Sequence[Obstacle],
        config: PlannerConfig | None = None,
        points: Sequence[ControlPoint] | None = None,
        constraints: ArmConstraints | None = None,
    ) -> None:
        self.robot = robot
        self.points = None if points is None else tuple(points)
        self.constraints = constraints
        self.config = config if config is not None else PlannerConfig()
        self.n_joints = robot.n_joints
        limits = self.config.velocity_limits
        self._limits = robot.spec.velocity_limit_array if limits is None else np.asarray(limits)
        if self._limits.shape != (self.n_joints,):
            raise ValueError(
                f"PlannerConfig.velocity_limits has {self._limits.size} numbers for the "
                f"{self.n_joints} joints of {robot.spec.name}"
            )
        self._home = robot.spec.home_array
        self._n_rows = 0
        self.obstacles = tuple(obstacles)

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The obstacles avoided; may be replaced between plans (the QP is rebuilt if the
        number of rows changes)."""
        return self._obstacles

    @obstacles.setter
    def obstacles(self, shapes: Sequence[Obstacle]) -> None:
        self._obstacles = tuple(shapes)
        pairs = len(self._obstacles) * (1 if self.points is None else len(self.points))
        extra = 0 if self.constraints is None else self.constraints.n_rows
        rows = max(1, pairs + extra)
        if rows != self._n_rows:
            self._n_rows = rows
            self._build_problems()

    def _constraint(
        self, q: NDArray[np.float64], kinematics: ToolKinematics | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The planning QP's rows at ``q``: ``grad_b`` (k, n) m^2/rad and ``b`` (k,) m^2 of
        every row, point-major, from the filter's vectorised barrier terms with the joint speeds
        zero (:func:`~gpcbf_gym.barrier.pair_arrays`; for the tool point alone only its
        position and Jacobian are read, ``kinematics`` if the caller has them at ``q``: the
        velocity shield asks at every control step)."""
        if self.constraints is not None or not all_spheres(self._obstacles):
            return self._general_rows(q)
        spheres = cast(tuple[Sphere, ...], self._obstacles)
        centres, radii = sphere_arrays(spheres)
        if self.points is not None:
            at_rest = np.zeros_like(q)  # the planner's rows are position-level
            stacked = self.robot.points_arrays(q, at_rest, self.points)
            A, b, _, _ = pair_arrays(centres, radii, point_radii(self.points), stacked, at_rest)
            return A, b
        if kinematics is None:
            kinematics = self.robot.tool_kinematics_at_rest(q)
        offsets = kinematics.p - centres  # (k, 3)
        return 2.0 * offsets @ kinematics.J, np.add.reduce(offsets * offsets, axis=1) - radii**2

    def _general_rows(
        self, q: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`_constraint` for obstacles of any shape and the arm's constraints."""
        at_rest = np.zeros_like(q)
        points = (self.robot.spec.tool_point,) if self.points is None else self.points
        stacked = self.robot.points_arrays(q, at_rest, points)
        radii = point_radii(points)
        A, b, _, _ = obstacle_arrays(self._obstacles, radii, stacked, at_rest)
        if self.constraints is not None:
            extra_A, extra_b, _, _ = self.constraints.arrays(q, at_rest, stacked, radii)
            A, b = np.vstack([A, extra_A]), np.concatenate([b, extra_b])
        return A, b

    def _barriers(self, q: NDArray[np.float64], tool: NDArray[np.float64]) -> list[float]:
        """Every row's ``b`` at ``q`` (``tool``: the tool position there), m^2, point-major
        (:func:`~gpcbf_gym.barrier.pair_barriers`)."""
        if self.constraints is not None or not all_spheres(self._obstacles):
            return self._general_rows(q)[1].tolist()
        spheres = cast(tuple[Sphere, ...], self._obstacles)
        if self.points is None:
            point = self.robot.spec.tool_point
            return pair_barriers(spheres, (point,), tool[None]).ravel().tolist()
        positions = self.robot.point_positions(q, self.points)
        return pair_barriers(spheres, self.points, positions).ravel().tolist()

    def _build_problems(self) -> None:
        n_rows = self._n_rows
        n = self.n_joints
        self._qd = cp.Variable(n)
        self._slack = cp.Variable(n_rows, nonneg=True)
        self._qd_des = cp.Parameter(n)
        self._A = cp.Parameter((n_rows, n))
        self._rhs = cp.Parameter(n_rows)
        box = [cp.abs(self._qd) <= self._limits]
        objective = cp.sum_squares(self._qd - self._qd_des)
        self._hard = cp.Problem(cp.Minimize(objective), [self._A @ self._qd >= self._rhs, *box])
        self._relaxed = cp.Problem(
            cp.Minimize(objective + _SLACK_WEIGHT * cp.sum_squares(self._slack)),
            [self._A @ self._qd + self._slack >= self._rhs, *box],
        )

    def desired_velocity(
        self, q: NDArray[np.float64], P: NDArray[np.float64], Pdot: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``qd_des = J^+ (Pdot - gamma (p(q) - P))`` (n,) rad/s, damped near singularities,
        plus the posture term if ``posture_gain > 0``."""
        J = self.robot.tool_jacobian(q)
        error = self.robot.tool_position(q) - P
        s_min = np.linalg.svd(J, compute_uv=False)[-1]
        eps, lam_max = self.config.singular_threshold, self.config.damping_max
        damping = lam_max**2 * (1.0 - (s_min / eps) ** 2) if s_min < eps else 0.0
        task_velocity = Pdot - self.config.gamma * error
        gram = J @ J.T + damping * np.eye(3)
        qd_des = J.T @ np.linalg.solve(gram, task_velocity)
        if self.config.posture_gain > 0.0:
            pull = self.config.posture_gain * (self._home - q)
            qd_des = qd_des + pull - J.T @ np.linalg.solve(gram, J @ pull)
        return np.asarray(qd_des)

    def safe_velocity(
        self,
        q: NDArray[np.float64],
        qd_des: NDArray[np.float64],
        kinematics: ToolKinematics | None = None,
    ) -> tuple[NDArray[np.float64], bool]:
        """The planning QP at ``q``: ``qd_safe`` (n,) rad/s and whether the hard QP was feasible
        (``kinematics``: the tool's at ``q`` with zero joint speeds, if the caller has computed
        them; read without control points).

        Raises:
            RuntimeError: if the solver fails on the relaxed problem too.
        """
        clipped = np.clip(qd_des, -self._limits, self._limits)
        if not self.obstacles and self.constraints is None:
            return clipped, True
        A, b = self._constraint(q, kinematics)
        rhs = -self.config.alpha * b
        if np.all(A @ clipped >= rhs):
            return clipped, True
        fast = self._solve_daqp(qd_des, A, rhs)
        if fast is not None:
            return fast, True
        self._qd_des.value, self._A.value, self._rhs.value = qd_des, A, rhs
        self._hard.solve(solver=cp.CLARABEL)
        if self._hard.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and self._qd.value is not None:
            return np.asarray(self._qd.value, dtype=np.float64), True
        self._relaxed.solve(solver=cp.CLARABEL)
        if self._qd.value is None or not np.all(np.isfinite(self._qd.value)):
            raise RuntimeError(f"planner QP failed: status {self._relaxed.status}")
        return np.asarray(self._qd.value, dtype=np.float64), False

    def _solve_daqp(
        self, qd_des: NDArray[np.float64], A: NDArray[np.float64], rhs: NDArray[np.float64]
    ) -> NDArray[np.float64] | None:
        """The hard QP by DAQP (``H = 2 I``, ``f = -2 qd_des``): its answer (6,) rad/s if it
        meets every row and the box to :data:`_DAQP_TOLERANCE`, else None."""
        n = self.n_joints
        upper = np.concatenate([self._limits, np.full(len(rhs), 1e30)])
        lower = np.concatenate([-self._limits, rhs])
        sense = np.zeros(n + len(rhs), dtype=np.int32)
        x, _, exitflag, _ = daqp.solve(
            2.0 * np.eye(n), -2.0 * qd_des, np.ascontiguousarray(A), upper, lower, sense
        )
        if exitflag not in _DAQP_OPTIMAL:
            return None
        qd = np.asarray(x, dtype=np.float64)
        tol = _DAQP_TOLERANCE
        met = np.all(A @ qd >= rhs - tol) and np.all(np.abs(qd) <= self._limits + tol)
        return qd if met and np.all(np.isfinite(qd)) else None

    def plan(
        self, q0: NDArray[np.float64], reference: Reference, duration_s: float, dt: float
    ) -> Plan:
        """Integrate the safe velocity from ``q0`` over ``duration_s`` at step ``dt`` (s).

        Raises:
            ValueError: if ``q0`` puts the tool (or a control point) inside an obstacle, or on
                bad arguments.
        """
        q = as_vector("q0", q0, self.n_joints).copy()
        positive("dt", dt)
        positive("duration_s", duration_s)
        p0 = self.robot.tool_position(q)
        tool = (self.robot.spec.tool_point,)
        for shape in self.obstacles:
            if obstacle_barriers((shape,), tool, p0[None])[0, 0] < 0.0:
                raise ValueError(
                    f"start configuration puts the tool inside the obstacle {shape} (tool at {p0})"
                )
        if (self.points is not None or self.constraints is not None) and min(
            self._barriers(q, p0), default=0.0
        ) < 0.0:
            names = [p.name for p in self.points or (self.robot.spec.tool_point,)]
            raise ValueError(
                f"start configuration puts a control point {names} in an obstacle or outside "
                "an arm constraint"
            )
        n = max(1, round(duration_s / dt))
        t = np.arange(n, dtype=np.float64) * dt
        qs, qds, tools, refs, bs = [], [], [], [], []
        infeasible = np.zeros(n, dtype=bool)
        for k in range(n):
            P, Pdot = reference(float(t[k]))
            qd, feasible = self.safe_velocity(q, self.desired_velocity(q, P, Pdot))
            p = self.robot.tool_position(q)
            qs.append(q.copy())
            qds.append(qd)
            tools.append(p)
            refs.append(np.asarray(P, dtype=np.float64))
            bs.append(self._barriers(q, p))
            infeasible[k] = not feasible
            q = q + qd * dt
        qd_array = np.array(qds)
        qdd = np.gradient(qd_array, dt, axis=0) if n > 1 else np.zeros_like(qd_array)
        return Plan(
            t=t,
            q=np.array(qs),
            qd=qd_array,
            qdd=qdd,
            tool=np.array(tools),
            reference=np.array(refs),
            b=np.array(bs).reshape(n, -1 if bs and bs[0] else 0),
            infeasible=infeasible,
        )
