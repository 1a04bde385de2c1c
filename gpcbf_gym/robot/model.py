"""Rigid-body model of an arm, computed with Pinocchio from its URDF (a :class:`RobotSpec`).

The model is a value: it is built once from a URDF and answers questions about a state
``(q, qd)``; it knows nothing of any simulator, so the same code can run next to a real arm.

Conventions: ``n`` joints in the order of the spec's ``joints``; ``q`` in rad, ``qd`` in
rad/s, torques in Nm; positions in m in the world frame (the URDF's ``world`` link, z up);
Jacobians are world-aligned (Pinocchio's ``LOCAL_WORLD_ALIGNED``) and map ``qd`` to the tool point's
linear velocity in m/s. Gravity is ``(0, 0, -9.81)`` m/s^2.

The equation of motion is ``M(q) qdd + C(q, qd) qd + G(q) = u``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.robot._validate import as_vector
from gpcbf_gym.robot.arms import robot_spec
from gpcbf_gym.robot.points import ControlPoint
from gpcbf_gym.robot.spec import RobotSpec
from gpcbf_gym.robot.urdf import pinocchio_model

GRAVITY = np.array([0.0, 0.0, -9.81])
"""(3,) gravitational acceleration in the world frame, m/s^2."""


@dataclass(frozen=True)
class ToolKinematics:
    """Position-level kinematics of the tool point at one state.

    Attributes:
        p: (3,) tool position, world frame, m.
        J: (3, n) world-aligned position Jacobian, m/rad.
        jdot_qd: (3,) ``Jdot(q, qd) qd``, the tool acceleration at ``qdd = 0``, m/s^2.
    """

    p: NDArray[np.float64]
    J: NDArray[np.float64]
    jdot_qd: NDArray[np.float64]


@dataclass(frozen=True)
class PointsKinematics:
    """Position-level kinematics of ``n`` control points at one state, stacked.

    Attributes:
        p: (n, 3) point positions, world frame, m.
        J: (n, 3, nv) world-aligned position Jacobians, m/rad (nv: the model's joints).
        jdot_qd: (n, 3) ``Jdot(q, qd) qd`` of each point, m/s^2.
    """

    p: NDArray[np.float64]
    J: NDArray[np.float64]
    jdot_qd: NDArray[np.float64]

    @classmethod
    def stack(cls, kinematics: Sequence[ToolKinematics]) -> PointsKinematics:
        """The points' kinematics ``kinematics[i]`` stacked (copies)."""
        return cls(
            p=np.stack([kin.p for kin in kinematics]).astype(np.float64),
            J=np.stack([kin.J for kin in kinematics]).astype(np.float64),
            jdot_qd=np.stack([kin.jdot_qd for kin in kinematics]).astype(np.float64),
        )

    def __len__(self) -> int:
        return len(self.p)

    def point(self, i: int) -> ToolKinematics:
        """Point ``i``'s kinematics as a :class:`ToolKinematics` (copies)."""
        return ToolKinematics(
            p=self.p[i].copy(), J=self.J[i].copy(), jdot_qd=self.jdot_qd[i].copy()
        )


class RobotModel:
    """Pinocchio model of an arm (optionally carrying a payload at the tool).

    Args:
        robot: the arm, a :class:`RobotSpec` or the name of one (:data:`~gpcbf_gym.robot.ROBOTS`;
            default the UR3).
        payload_kg: mass rigidly attached at the tool frame, kg. It changes the dynamics, not
            the kinematics of the tool frame.

    Raises:
        ValueError: an unknown arm name, a URDF that cannot be read or parsed, or one whose
            movable joints are not the spec's ``joints`` (in that order) or that has no tool
            frame.
    """

    def __init__(self, robot: RobotSpec | str = "ur3", payload_kg: float = 0.0) -> None:
        spec = robot_spec(robot)
        self.model = pinocchio_model(spec, payload_kg)
        self.model.gravity.linear = GRAVITY.copy()
        self.data = self.model.createData()
        self.spec = spec
        """The arm this models."""
        self.n_joints = spec.n_joints
        """``n``, the actuated joints (the length of ``q``, ``qd`` and ``u``)."""
        self.payload_kg = float(payload_kg)
        self.tool_frame = spec.tool_frame
        self._tool_id = self.model.getFrameId(spec.tool_frame)
        self._zero = np.zeros(self.n_joints)
        self._point_ids: dict[ControlPoint, int] = {}

    @classmethod
    def from_urdf(cls, path: str | Path, tool_frame: str, **spec: Any) -> RobotModel:
        """Build from a URDF file (:meth:`RobotSpec.from_urdf`, whose keywords ``spec`` takes);
        raise ``ValueError`` if it cannot be read, parsed or used."""
        return cls(RobotSpec.from_urdf(path, tool_frame, **spec))

    def joint_origin(self, index: int) -> NDArray[np.float64]:
        """(3,) world position of joint ``index``'s origin at the zero pose, m."""
        q = np.zeros(self.n_joints)
        pin.forwardKinematics(self.model, self.data, q)
        return np.array(self.data.oMi[index + 1].translation)

    # -- dynamics ---------------------------------------------------------------------------
    def mass_matrix(self, q: ArrayLike) -> NDArray[np.float64]:
        """(n, n) joint-space inertia matrix ``M(q)``, kg m^2."""
        q = as_vector("q", q, self.n_joints)
        return _symmetric_from_upper(pin.crba(self.model, self.data, q))

    def inverse_mass_matrix(self, q: ArrayLike) -> NDArray[np.float64]:
        """(n, n) ``M(q)^-1``, 1/(kg m^2), by Pinocchio's ``computeMinverse`` (the articulated-
        body recursion: no factorisation of ``M``; equal to ``inv(M)`` to rounding)."""
        return self._inverse_mass(as_vector("q", q, self.n_joints))

    def dynamics_terms(
        self, q: ArrayLike, qd: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``M(q)^-1`` (n, n), the bias forces ``C(q, qd) qd + G(q)`` (n,) Nm and ``G(q)`` (n,)
        Nm with the inputs checked once: what a controller's model needs at every control step
        (the numbers of :meth:`inverse_mass_matrix`, :meth:`bias_forces` and
        :meth:`gravity`)."""
        return self.checked_dynamics_terms(
            as_vector("q", q, self.n_joints), as_vector("qd", qd, self.n_joints)
        )

    def checked_dynamics_terms(
        self, q: NDArray[np.float64], qd: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`dynamics_terms` of ``q``, ``qd`` already checked (n finite float64 each: the
        caller's promise; a controller that has checked its state once per step)."""
        model, data = self.model, self.data
        bias = np.array(pin.rnea(model, data, q, qd, self._zero))
        gravity = np.array(pin.computeGeneralizedGravity(model, data, q))
        return self._inverse_mass(q), bias, gravity

    def _inverse_mass(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`inverse_mass_matrix` of a checked ``q``."""
        return _symmetric_from_upper(pin.computeMinverse(self.model, self.data, q))

    def bias_forces(self, q: ArrayLike, qd: ArrayLike) -> NDArray[np.float64]:
        """(n,) ``C(q, qd) qd + G(q)``, Nm (inverse dynamics at ``qdd = 0``)."""
        q = as_vector("q", q, self.n_joints)
        qd = as_vector("qd", qd, self.n_joints)
        return np.array(pin.rnea(self.model, self.data, q, qd, self._zero))

    def gravity(self, q: ArrayLike) -> NDArray[np.float64]:
        """(n,) generalized gravity torque ``G(q)``, Nm."""
        q = as_vector("q", q, self.n_joints)
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, q))

    def coriolis(self, q: ArrayLike, qd: ArrayLike) -> NDArray[np.float64]:
        """(n,) Coriolis and centrifugal torque ``C(q, qd) qd``, Nm."""
        return self.bias_forces(q, qd) - self.gravity(q)

    def forward_dynamics(self, q: ArrayLike, qd: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """(n,) joint acceleration ``M^-1 (u - C qd - G)``, rad/s^2 (Pinocchio's ABA)."""
        q = as_vector("q", q, self.n_joints)
        qd = as_vector("qd", qd, self.n_joints)
        u = as_vector("u", u, self.n_joints)
        return np.array(pin.aba(self.model, self.data, q, qd, u))

    # -- kinematics -------------------------------------------------------------------------
    def tool_position(self, q: ArrayLike) -> NDArray[np.float64]:
        """(3,) tool position ``p(q)``, world frame, m."""
        q = as_vector("q", q, self.n_joints)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self._tool_id].translation.copy()

    def tool_jacobian(self, q: ArrayLike) -> NDArray[np.float64]:
        """(3, n) world-aligned position Jacobian of the tool point, m/rad."""
        q = as_vector("q", q, self.n_joints)
        J = pin.computeFrameJacobian(
            self.model, self.data, q, self._tool_id, pin.LOCAL_WORLD_ALIGNED
        )
        return np.array(J[:3])

    def tool_kinematics(self, q: ArrayLike, qd: ArrayLike) -> ToolKinematics:
        """Tool position, Jacobian and ``Jdot qd`` at ``(q, qd)`` in one pass."""
        return self.checked_tool_kinematics(
            as_vector("q", q, self.n_joints), as_vector("qd", qd, self.n_joints)
        )

    def checked_tool_kinematics(
        self, q: NDArray[np.float64], qd: NDArray[np.float64]
    ) -> ToolKinematics:
        """:meth:`tool_kinematics` of ``q``, ``qd`` already checked (n finite float64 each)."""
        model, data, tool = self.model, self.data, self._tool_id
        pin.forwardKinematics(model, data, q, qd, self._zero)
        p = pin.updateFramePlacement(model, data, tool).translation.copy()
        jdot_qd = pin.getFrameClassicalAcceleration(
            model, data, tool, pin.LOCAL_WORLD_ALIGNED
        ).linear.copy()
        pin.computeJointJacobians(model, data)  # at the placements forwardKinematics left
        J = pin.getFrameJacobian(model, data, tool, pin.LOCAL_WORLD_ALIGNED)[:3].copy()
        return ToolKinematics(p=p, J=J, jdot_qd=jdot_qd)

    def tool_kinematics_at_rest(self, q: ArrayLike) -> ToolKinematics:
        """:meth:`tool_kinematics` at ``(q, 0)``: the same position and Jacobian (bitwise:
        the same placements), ``jdot_qd`` zero, without the velocity pass (what a
        velocity-level CBF reads at every control step)."""
        q = as_vector("q", q, self.n_joints)
        model, data, tool = self.model, self.data, self._tool_id
        pin.forwardKinematics(model, data, q)
        p = pin.updateFramePlacement(model, data, tool).translation.copy()
        pin.computeJointJacobians(model, data)  # at the placements forwardKinematics left
        J = pin.getFrameJacobian(model, data, tool, pin.LOCAL_WORLD_ALIGNED)[:3].copy()
        return ToolKinematics(p=p, J=J, jdot_qd=np.zeros(3))

    # -- control points ---------------------------------------------------------------------
    def point_frame_id(self, point: ControlPoint) -> int:
        """The frame whose origin is ``point``: its own frame if the offset is zero, else an
        operational frame added to the model on first use (named ``control_point_<name>``).

        Raises:
            ValueError: the model has no frame named ``point.frame``.
        """
        known = self._point_ids.get(point)
        if known is not None:
            return known
        if not self.model.existFrame(point.frame):
            raise ValueError(f"control point {point.name!r}: the URDF has no frame {point.frame!r}")
        parent = self.model.getFrameId(point.frame)
        if point.at_frame_origin:
            frame_id = parent
        else:
            placement = self.model.frames[parent].placement * pin.SE3(
                np.eye(3), np.asarray(point.offset)
            )
            frame = pin.Frame(
                f"control_point_{point.name}_{len(self._point_ids)}",
                self.model.frames[parent].parentJoint,
                parent,
                placement,
                pin.FrameType.OP_FRAME,
            )
            frame_id = self.model.addFrame(frame)
            self.data = self.model.createData()
        self._point_ids[point] = frame_id
        return frame_id

    def point_positions(self, q: ArrayLike, points: Sequence[ControlPoint]) -> NDArray[np.float64]:
        """(n, 3) world positions of ``points`` at ``q``, m."""
        q = as_vector("q", q, self.n_joints)
        ids = [self.point_frame_id(point) for point in points]
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMf[i].translation for i in ids]).reshape(len(ids), 3)

    def points_kinematics(
        self, q: ArrayLike, qd: ArrayLike, points: Sequence[ControlPoint]
    ) -> tuple[ToolKinematics, ...]:
        """Position, world-aligned Jacobian and ``Jdot qd`` of every point at ``(q, qd)``, from
        one kinematics pass (the tool point's values equal :meth:`tool_kinematics`')."""
        stacked = self.points_arrays(q, qd, points)
        return tuple(stacked.point(i) for i in range(len(stacked)))

    def points_arrays(
        self, q: ArrayLike, qd: ArrayLike, points: Sequence[ControlPoint]
    ) -> PointsKinematics:
        """:meth:`points_kinematics` as stacked arrays (one kinematics pass, one Jacobian pass,
        no per-point objects): what the filter's and the planner's rows read."""
        q = as_vector("q", q, self.n_joints)
        qd = as_vector("qd", qd, self.n_joints)
        ids = [self.point_frame_id(point) for point in points]
        model, data = self.model, self.data
        n = len(ids)
        positions = np.empty((n, 3))
        accelerations = np.empty((n, 3))
        jacobians = np.empty((n, 3, model.nv))
        pin.forwardKinematics(model, data, q, qd, self._zero)
        pin.computeJointJacobians(model, data, q)
        world = pin.LOCAL_WORLD_ALIGNED
        for i, frame_id in enumerate(ids):
            pin.updateFramePlacement(model, data, frame_id)
            positions[i] = data.oMf[frame_id].translation
            acceleration = pin.getFrameClassicalAcceleration(model, data, frame_id, world)
            accelerations[i] = acceleration.linear
            jacobians[i] = pin.getFrameJacobian(model, data, frame_id, world)[:3]
        return PointsKinematics(p=positions, J=jacobians, jdot_qd=accelerations)


def _symmetric_from_upper(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """A copy of the (n, n) ``matrix`` with its strict lower triangle mirrored from the upper
    one (Pinocchio's ``crba`` and ``computeMinverse`` fill the upper triangle), by one
    ``np.where`` on an upper-triangle mask."""
    matrix = np.asarray(matrix, dtype=np.float64)
    return np.where(_upper_mask(len(matrix)), matrix, matrix.T)


@functools.cache
def _upper_mask(n: int) -> NDArray[np.bool_]:
    return np.triu(np.ones((n, n), dtype=bool))
