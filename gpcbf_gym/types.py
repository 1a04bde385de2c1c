"""Protocols shared across the package."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from gpcbf_gym.barrier import Sphere
    from gpcbf_gym.robot.model import ToolKinematics

OBSERVATION_SIZE = 22
"""Length of a one-obstacle environment's observation (other counts:
:class:`gpcbf_gym.envs.observation.ObservationLayout`)."""


class PolicyPredictor(Protocol):
    """stable-baselines3's policy protocol: anything with ``predict`` (SB3 models, baselines)."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[Any, Any]: ...


class ControlModel(Protocol):
    """What the safety filter needs of a model (e.g. :class:`gpcbf_gym.robot.NominalModel`)."""

    def tool_kinematics(self, q: NDArray[np.float64], qd: NDArray[np.float64]) -> ToolKinematics:
        """Tool position, Jacobian and ``Jdot qd`` at ``(q, qd)``."""
        ...

    def acceleration_terms(
        self, x: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``f0_low`` (6,) and ``g0_low`` (6, 6) of the control-affine acceleration model."""
        ...


class FilterableEnv(Protocol):
    """What :class:`gpcbf_gym.wrappers.SafetyFilter` reads from the unwrapped environment."""

    nominal_model: ControlModel

    @property
    def state(self) -> NDArray[np.float64]:
        """(12,) ``[q, qd]``."""
        ...

    @property
    def obstacle(self) -> Sphere:
        """The current obstacle (the first, if the env also has ``obstacles``: the filter
        guards all of those)."""
        ...

    @property
    def torque_limits(self) -> NDArray[np.float64]:
        """(6,) torque of a unit action, Nm."""
        ...
