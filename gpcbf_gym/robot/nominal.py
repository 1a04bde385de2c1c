"""The controller's (wrong) model of the arm and the true model error it implies.

Paper eq. 43: the nominal model scales the true terms,

    Mh = s_m M,    Ch qd = s_c C qd,    Gh = s_g G        (defaults 0.8, 0.9, 0.0)

and gives the control-affine form of the state equation, ``x = [q, qd]`` (2n,):

    f0(x) = [qd; -Mh^-1 (Ch qd + Gh)]        g0(x) = [0; Mh^-1]

The true acceleration is ``qdd = f0_low(x) + g0_low(x) u + Da(x) + Dm(x) u`` with (lower n rows)

    Da(x) = -M^-1 (C qd + G) + Mh^-1 (Ch qd + Gh)        Dm(x) = M^-1 - Mh^-1

Only the acceleration rows are uncertain; the kinematics of the nominal model are exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.robot._validate import as_vector
from gpcbf_gym.robot.model import (
    PointsKinematics,
    RobotModel,
    ToolKinematics,
    _symmetric_from_upper,
)
from gpcbf_gym.robot.points import ControlPoint


@dataclass(frozen=True)
class ModelScales:
    """Scale factors of the nominal model relative to the true one (paper eq. 43).

    Attributes:
        mass: ``s_m`` in ``Mh = s_m M``; must be > 0 so that ``Mh`` is invertible.
        coriolis: ``s_c`` in ``Ch qd = s_c C qd``; >= 0.
        gravity: ``s_g`` in ``Gh = s_g G``; >= 0 (0: gravity unknown to the controller).
    """

    mass: float = 0.8
    coriolis: float = 0.9
    gravity: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mass", "coriolis", "gravity"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"ModelScales.{name} must be finite, got {value}")
        if self.mass <= 0.0:
            raise ValueError(f"ModelScales.mass must be > 0, got {self.mass}")
        if self.coriolis < 0.0 or self.gravity < 0.0:
            raise ValueError(
                f"ModelScales.coriolis and .gravity must be >= 0, got {self.coriolis}, "
                f"{self.gravity}"
            )


def split_state(x: ArrayLike, n_joints: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Split a state ``x = [q, qd]`` (2n,) into ``q`` (n,) rad and ``qd`` (n,) rad/s.

    Raises:
        ValueError: if ``x`` is not ``2 n_joints`` finite real numbers.
    """
    x = as_vector("x", x, 2 * n_joints)
    return x[:n_joints], x[n_joints:]


class NominalModel:
    """What the controller believes: the scaled model of paper eq. 43.

    Args:
        robot: the rigid-body model the scales apply to (the arm without any unknown payload).
        scales: the scale factors.
    """

    def __init__(self, robot: RobotModel, scales: ModelScales | None = None) -> None:
        self.robot = robot
        self.scales = scales if scales is not None else ModelScales()
        self._bias: _BiasModel | None = None
        self._zero = np.zeros(robot.n_joints)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_bias"] = None  # a cache of Pinocchio objects, made again when first needed
        return state

    def mass_matrix(self, q: ArrayLike) -> NDArray[np.float64]:
        """(n, n) nominal inertia ``Mh(q)``, kg m^2."""
        return self.scales.mass * self.robot.mass_matrix(q)

    def bias_forces(self, q: ArrayLike, qd: ArrayLike) -> NDArray[np.float64]:
        """(n,) nominal ``Ch(q, qd) qd + Gh(q)``, Nm."""
        return self._scaled_bias(self.robot.bias_forces(q, qd), self.robot.gravity(q))

    def _scaled_bias(
        self, bias: NDArray[np.float64], gravity: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``s_c C qd + s_g G`` (n,) Nm from the true ``C qd + G`` and ``G``."""
        return self.scales.coriolis * (bias - gravity) + self.scales.gravity * gravity

    def control_terms(
        self, x: ArrayLike
    ) -> tuple[ToolKinematics, NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`tool_kinematics` and :meth:`acceleration_terms` at state ``x`` (2n,), the
        state checked once: what the safety filter reads of the model at every step.

        Raises:
            ValueError: if ``x`` is not 2n finite numbers.
        """
        q, qd = split_state(x, self.robot.n_joints)
        return self.robot.checked_tool_kinematics(q, qd), *self._acceleration_terms(q, qd)

    def acceleration_terms(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Lower (acceleration) rows of ``f0`` and ``g0``.

        Returns:
            f0_low: (n,) ``-Mh^-1 (Ch qd + Gh)``, rad/s^2.
            g0_low: (n, n) ``Mh^-1``, rad/s^2 per Nm.
        """
        return self._acceleration_terms(*split_state(x, self.robot.n_joints))

    def _acceleration_terms(
        self, q: NDArray[np.float64], qd: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`acceleration_terms` of a checked state: ``M^-1`` and one inverse-dynamics
        pass of :class:`_BiasModel` (the nominal bias over ``s_c``)."""
        bias = self._bias_model()
        model, data = bias.model, bias.data
        g0_low = _symmetric_from_upper(pin.computeMinverse(model, data, q)) / self.scales.mass
        tau = pin.rnea(model, data, q, qd if bias.moving else self._zero, self._zero)
        return (g0_low @ tau) * bias.factor, g0_low  # -Mh^-1 (Ch qd + Gh)

    def _bias_model(self) -> _BiasModel:
        """The :class:`_BiasModel` of the current ``scales`` (made again if they changed)."""
        bias = self._bias
        if bias is None or bias.scales is not self.scales:
            bias = self._bias = _BiasModel.of(self.robot, self.scales)
        return bias

    def f0(self, x: ArrayLike) -> NDArray[np.float64]:
        """(2n,) nominal drift ``[qd; -Mh^-1 (Ch qd + Gh)]``."""
        _, qd = split_state(x, self.robot.n_joints)
        f0_low, _ = self.acceleration_terms(x)
        return np.concatenate([qd, f0_low])

    def g0(self, x: ArrayLike) -> NDArray[np.float64]:
        """(2n, n) nominal input gain ``[0; Mh^-1]``."""
        _, g0_low = self.acceleration_terms(x)
        return np.vstack([np.zeros((self.robot.n_joints, self.robot.n_joints)), g0_low])

    def tool_kinematics(self, q: ArrayLike, qd: ArrayLike) -> ToolKinematics:
        """Exact tool kinematics (the scales touch only the dynamics)."""
        return self.robot.tool_kinematics(q, qd)

    def points_kinematics(
        self, q: ArrayLike, qd: ArrayLike, points: Sequence[ControlPoint]
    ) -> tuple[ToolKinematics, ...]:
        """Exact kinematics of every control point (:meth:`RobotModel.points_kinematics`)."""
        return self.robot.points_kinematics(q, qd, points)

    def points_arrays(
        self, q: ArrayLike, qd: ArrayLike, points: Sequence[ControlPoint]
    ) -> PointsKinematics:
        """Exact kinematics of every control point, stacked (:meth:`RobotModel.points_arrays`)."""
        return self.robot.points_arrays(q, qd, points)


@dataclass(frozen=True)
class _BiasModel:
    """A copy of the robot's Pinocchio model whose gravity is scaled so that one RNEA at
    ``(q, qd)`` (``qd`` zero if not ``moving``) gives the nominal bias over ``s_c``: ``Ch qd + Gh
    = s_c (C qd + (s_g / s_c) G)`` (with ``s_c = 0``: ``s_g G`` at rest), and ``factor`` the
    scale that makes ``Mh^-1`` times it ``-Mh^-1 (Ch qd + Gh)``. The inertias are the robot's,
    so its ``computeMinverse`` is the robot's ``M^-1``."""

    scales: ModelScales
    model: Any
    data: Any
    factor: float
    moving: bool

    @classmethod
    def of(cls, robot: RobotModel, scales: ModelScales) -> _BiasModel:
        moving = scales.coriolis > 0.0
        model = pin.Model(robot.model)
        ratio = scales.gravity / scales.coriolis if moving else scales.gravity
        model.gravity.linear = robot.model.gravity.linear * ratio
        factor = -(scales.coriolis if moving else 1.0)
        return cls(scales, model, model.createData(), factor, moving)


def model_uncertainty(
    true_robot: RobotModel, nominal: NominalModel, x: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Ground-truth model error at ``x``, for tests, plots and the oracle filter.

    Returns:
        Da: (n,) drift uncertainty ``-M^-1 (C qd + G) + Mh^-1 (Ch qd + Gh)``, rad/s^2.
        Dm: (n, n) input-gain uncertainty ``M^-1 - Mh^-1``, rad/s^2 per Nm.
    """
    q, qd = split_state(x, true_robot.n_joints)
    M_inv = true_robot.inverse_mass_matrix(q)
    f0_low, g0_low = nominal.acceleration_terms(x)
    Da = -M_inv @ true_robot.bias_forces(q, qd) - f0_low
    return Da, M_inv - g0_low


def model_uncertainty_along(
    true_robot: RobotModel, nominal: NominalModel, X: ArrayLike, U: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """True ``Da`` (k, n) and ``Delta = Da + Dm u`` (k, n) at states ``X`` (k, 2n) and torques
    ``U`` (k, n) Nm: the ground truth that GP estimates are compared with."""
    X, U = np.asarray(X, dtype=np.float64), np.asarray(U, dtype=np.float64)
    n = true_robot.n_joints
    if X.ndim != 2 or X.shape[1] != 2 * n or U.shape != (len(X), n):
        raise ValueError(f"X must be (k, {2 * n}) and U (k, {n}), got {X.shape}, {U.shape}")
    pairs = [model_uncertainty(true_robot, nominal, x) for x in X]
    Da = np.array([da for da, _ in pairs]).reshape(len(X), n)
    Delta = Da + np.einsum("kij,kj->ki", np.array([dm for _, dm in pairs]).reshape(-1, n, n), U)
    return Da, Delta
