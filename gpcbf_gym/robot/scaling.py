"""Normalised torque actions and joint torques: the one conversion every part uses.

An action ``a`` in ``[-1, 1]^6`` is the torque ``u = a * u_max`` (Nm); actions outside the box
are clipped, and a torque is normalised as ``clip(u / u_max, -1, 1)`` (float32, Gymnasium's
action dtype). :data:`UR3_TORQUE_SCALING` is the UR3's (``TORQUE_LIMITS``); the env owns it
(``UR3ObstacleEnv.torque_scaling``) and the packaged controllers, the data collection and the
safety filter wrapper convert through it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.robot.limits import N_JOINTS, TORQUE_LIMITS


@dataclass(frozen=True)
class TorqueScaling:
    """``u = clip(a, -1, 1) * limits``.

    Attributes:
        limits: (6,) torque limits ``u_max``, Nm (finite, > 0).

    Raises:
        ValueError: if ``limits`` are not 6 finite numbers > 0.
    """

    limits: NDArray[np.float64] = field(default_factory=lambda: TORQUE_LIMITS.copy())

    def __post_init__(self) -> None:
        limits = np.array(self.limits, dtype=np.float64)
        if limits.shape != (N_JOINTS,) or not np.all(np.isfinite(limits)) or np.any(limits <= 0):
            raise ValueError(f"torque limits must be 6 finite numbers > 0 Nm, got {self.limits}")
        limits.setflags(write=False)
        object.__setattr__(self, "limits", limits)

    def torque(self, action: ArrayLike) -> NDArray[np.float64]:
        """(6,) Nm of a normalised action (6,), clipped to the box first."""
        return np.asarray(np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * self.limits)

    def action(self, torque: ArrayLike) -> NDArray[np.float32]:
        """(6,) normalised action (float32) of a torque (6,) Nm, clipped to ``[-1, 1]``."""
        return np.clip(np.asarray(torque) / self.limits, -1.0, 1.0).astype(np.float32)


UR3_TORQUE_SCALING = TorqueScaling(TORQUE_LIMITS)
"""The UR3's: ``TORQUE_LIMITS`` = [56, 56, 28, 12, 12, 12] Nm for an action of 1."""
