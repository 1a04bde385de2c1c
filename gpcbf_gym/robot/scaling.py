"""Normalised torque actions and joint torques: the one conversion every part uses.

An action ``a`` in ``[-1, 1]^n`` is the torque ``u = a * u_max`` (Nm); actions outside the box
are clipped, and a torque is normalised as ``clip(u / u_max, -1, 1)`` (float32, Gymnasium's
action dtype). :data:`UR3_TORQUE_SCALING` is the UR3's (``TORQUE_LIMITS``),
:meth:`TorqueScaling.of` any arm's; the env owns its arm's (``env.torque_scaling``) and the
packaged controllers, the data collection and the safety filter wrapper convert through it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.robot.arms import robot_spec
from gpcbf_gym.robot.limits import TORQUE_LIMITS
from gpcbf_gym.robot.spec import RobotSpec


@dataclass(frozen=True)
class TorqueScaling:
    """``u = clip(a, -1, 1) * limits``.

    Attributes:
        limits: (n,) torque limits ``u_max``, Nm (finite, > 0; default the UR3's).

    Raises:
        ValueError: if ``limits`` are not a vector of finite numbers > 0.
    """

    limits: NDArray[np.float64] = field(default_factory=lambda: TORQUE_LIMITS.copy())

    def __post_init__(self) -> None:
        limits = np.array(self.limits, dtype=np.float64)
        if limits.ndim != 1 or not limits.size or not np.all(np.isfinite(limits)):
            raise ValueError(f"torque limits must be finite numbers > 0 Nm, got {self.limits}")
        if np.any(limits <= 0):
            raise ValueError(f"torque limits must be finite numbers > 0 Nm, got {self.limits}")
        limits.setflags(write=False)
        object.__setattr__(self, "limits", limits)

    @staticmethod
    def of(robot: RobotSpec | str) -> TorqueScaling:
        """The scaling of ``robot``'s torque limits (a spec or a shipped arm's name): one object
        per arm (the UR3's is :data:`UR3_TORQUE_SCALING`)."""
        spec = robot_spec(robot)
        known = _OF.get(spec)
        if known is None:
            known = _OF[spec] = TorqueScaling(spec.torque_limit_array)
        return known

    @property
    def n_joints(self) -> int:
        """The number of joints ``n``."""
        return len(self.limits)

    def torque(self, action: ArrayLike) -> NDArray[np.float64]:
        """(n,) Nm of a normalised action (n,), clipped to the box first."""
        return np.asarray(np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * self.limits)

    def action(self, torque: ArrayLike) -> NDArray[np.float32]:
        """(n,) normalised action (float32) of a torque (n,) Nm, clipped to ``[-1, 1]``."""
        return np.clip(np.asarray(torque) / self.limits, -1.0, 1.0).astype(np.float32)


UR3_TORQUE_SCALING = TorqueScaling(TORQUE_LIMITS)
"""The UR3's: ``TORQUE_LIMITS`` = [56, 56, 28, 12, 12, 12] Nm for an action of 1."""

_OF: dict[RobotSpec, TorqueScaling] = {robot_spec("ur3"): UR3_TORQUE_SCALING}
