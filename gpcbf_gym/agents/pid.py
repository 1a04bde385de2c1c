"""Joint-space PID tracker, the paper's nominal low-level controller (Remark 5).

    u_nom = sat( Kp (q_safe - q) + Kd (qd_safe - qd) + Ki int (q_safe - q) dt )

per joint, with conditional anti-windup: the integral is clamped so that ``|Ki int|`` never
exceeds ``integral_limit``, and it does not grow while the output is saturated in the direction
of the error. The controller has no gravity term: gravity is unknown to the nominal model.

Default gains: each joint is tuned as a unit inertia ``m_i`` at ``omega_n = 20 rad/s``,
``zeta = 1``: ``Kp = m_i omega_n^2``, ``Kd = 2 zeta m_i omega_n``, ``Ki = Kp omega_n / 8``, with
``m_i`` the diagonal of the nominal inertia ``Mh = 0.8 M`` at the home pose rounded up (floored
at 0.005 kg m^2 for the light wrists, so that the coupling from the heavier joints, neglected in
a diagonal design, stays small). Another arm's gains (:meth:`PIDGains.for_robot`) follow the same
rule: its spec's ``pid_inertia`` when given, else ``0.8 diag M(home)`` of its model floored at 1.5 %
of the largest (the UR3's floor, 0.005 of 0.32), so a light wrist is neither ignored nor driven past
the stability of the 2 ms discrete derivative. How they were checked: tracking the Track plan on the
true plant (with gravity) from the home pose, see the README's baseline table and
``tests/test_agents.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.robot._validate import as_vector, positive
from gpcbf_gym.robot.arms import robot_spec
from gpcbf_gym.robot.limits import TORQUE_LIMITS
from gpcbf_gym.robot.spec import RobotSpec

_OMEGA_N = 20.0
_UNIT_INERTIA = np.array([0.17, 0.32, 0.11, 0.006, 0.005, 0.005])
_NOMINAL_INERTIA_SCALE = 0.8
_INERTIA_FLOOR = 0.015


def _tuple(values: NDArray[np.float64]) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


@dataclass(frozen=True)
class PIDGains:
    """Per-joint PID gains and limits.

    The defaults are the UR3's; :meth:`for_robot` gives any arm's.

    Attributes:
        kp: (n,) proportional gains, Nm/rad.
        kd: (n,) derivative gains, Nm s/rad.
        ki: (n,) integral gains, Nm/(rad s).
        integral_limit: (n,) bound on the integral torque ``|Ki int e|``, Nm.
        torque_limits: (n,) output saturation, Nm.
    """

    kp: tuple[float, ...] = field(default=_tuple(_UNIT_INERTIA * _OMEGA_N**2))
    kd: tuple[float, ...] = field(default=_tuple(_UNIT_INERTIA * 2.0 * _OMEGA_N))
    ki: tuple[float, ...] = field(default=_tuple(_UNIT_INERTIA * _OMEGA_N**3 / 8.0))
    integral_limit: tuple[float, ...] = field(default=_tuple(0.5 * TORQUE_LIMITS))
    torque_limits: tuple[float, ...] = field(default=_tuple(TORQUE_LIMITS))

    def __post_init__(self) -> None:
        n = np.asarray(self.kp, dtype=np.float64).size
        for name in ("kp", "kd", "ki", "integral_limit", "torque_limits"):
            values = np.asarray(getattr(self, name), dtype=np.float64)
            if values.shape != (n,) or not n or not np.all(np.isfinite(values)):
                raise ValueError(
                    f"PIDGains.{name} must be {n or 'n > 0'} finite numbers (one per joint, "
                    f"as kp), got {values}"
                )
            if np.any(values < 0.0):
                raise ValueError(f"PIDGains.{name} must be >= 0, got {values}")
            object.__setattr__(self, name, _tuple(values))
        if np.any(np.asarray(self.torque_limits) <= 0.0):
            raise ValueError(f"PIDGains.torque_limits must be > 0, got {self.torque_limits}")

    @property
    def n_joints(self) -> int:
        """The number of joints ``n``."""
        return len(self.kp)

    @classmethod
    def for_robot(cls, robot: RobotSpec | str = "ur3") -> PIDGains:
        """The default gains of ``robot`` (a spec or a shipped arm's name), by the module's rule.

        The UR3's equal ``PIDGains()``.
        """
        spec = robot_spec(robot)
        if spec.pid_inertia is not None:
            inertia = np.asarray(spec.pid_inertia)
        else:
            from gpcbf_gym.robot.model import RobotModel

            model = RobotModel(spec)
            diagonal = _NOMINAL_INERTIA_SCALE * np.diag(model.mass_matrix(spec.home_array))
            inertia = np.maximum(diagonal, _INERTIA_FLOOR * diagonal.max())
        limits = spec.torque_limit_array
        return cls(
            kp=_tuple(inertia * _OMEGA_N**2),
            kd=_tuple(inertia * 2.0 * _OMEGA_N),
            ki=_tuple(inertia * _OMEGA_N**3 / 8.0),
            integral_limit=_tuple(0.5 * limits),
            torque_limits=_tuple(limits),
        )


class PIDTracker:
    """Stateful PID on joint errors; call :meth:`reset` at the start of every episode.

    Args:
        gains: gains and limits.
        dt: control period, s.
    """

    def __init__(self, gains: PIDGains | None = None, dt: float = 0.002) -> None:
        self.dt = positive("dt", dt)
        self.gains = gains if gains is not None else PIDGains()
        self._kp = np.asarray(self.gains.kp)
        self._kd = np.asarray(self.gains.kd)
        self._ki = np.asarray(self.gains.ki)
        self._limits = np.asarray(self.gains.torque_limits)
        self._integral_cap = np.divide(
            np.asarray(self.gains.integral_limit),
            self._ki,
            out=np.zeros(self.gains.n_joints),
            where=self._ki > 0,
        )
        self.integral = np.zeros(self.gains.n_joints)

    def reset(self) -> None:
        """Clear the integral state."""
        self.integral = np.zeros(self.gains.n_joints)

    def torque(
        self, q: ArrayLike, qd: ArrayLike, q_ref: ArrayLike, qd_ref: ArrayLike
    ) -> NDArray[np.float64]:
        """Saturated PID torque (n,) Nm for state ``(q, qd)`` and reference ``(q_ref, qd_ref)``."""
        n = self.gains.n_joints
        error = as_vector("q_ref", q_ref, n) - as_vector("q", q, n)
        error_rate = as_vector("qd_ref", qd_ref, n) - as_vector("qd", qd, n)
        integral = np.clip(self.integral + error * self.dt, -self._integral_cap, self._integral_cap)
        u = self._kp * error + self._kd * error_rate + self._ki * integral
        saturated = np.abs(u) > self._limits
        winding_up = saturated & (np.sign(u) == np.sign(error))
        self.integral = np.where(winding_up, self.integral, integral)
        return np.asarray(np.clip(u, -self._limits, self._limits))
