"""What a real arm adds to the rigid-body plant, and what its sensors give the controller.

:class:`PlantConfig` holds effects of the true plant that the controller's model does not know:
viscous joint damping ``tau = -d qd`` (Nm s/rad), Coulomb (dry) friction of magnitude ``f``
(Nm) opposing the motion and holding a joint at rest below it, rotor inertia (armature) ``a``
added to each joint's diagonal of ``M(q)`` (kg m^2), and a first-order actuator lag of time
constant ``T``: the torque applied follows the command as ``u_a += (1 - exp(-dt / T)) (u - u_a)``
at every physics step. The simulator applies the first three (MuJoCo: its own
``dof_damping``, ``dof_frictionloss``, ``dof_armature``; PyBullet: its joint damping and a
zero-velocity motor of maximum force ``f``; it has no armature, so asking for one there is an
error), the env the lag, on either backend.

:class:`SensingConfig` is what the controller sees of the state, ``x_hat = [q_hat, qd_hat]``:

- ``encoder_counts_per_rev = n``: positions quantised to ``2 pi / n`` rad (rounding: the error
  is at most ``pi / n``);
- ``velocity``: ``"true"`` (the simulator's joint velocity) or ``"difference"``: the backward
  difference of the quantised positions over a control period, low-passed,
  ``v += alpha (dq / dt - v)`` (``velocity_filter = alpha`` in ``(0, 1]``; 1: the raw
  difference), started at zero at reset, where the arm rests;
- ``latency_steps = k``: the controller sees the sensed state of ``k`` control steps ago.

The env's :attr:`~gpcbf_gym.envs.ArmObstacleEnv.state` and observation are the sensed state;
everything that judges safety (``info["cost"]``, ``info["b"]``, the violations) is computed on
the true one (:attr:`~gpcbf_gym.envs.ArmObstacleEnv.true_state`). NOTES section 11 bounds the
state error each setting causes.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.robot._validate import real_array

BACKENDS = ("pybullet", "mujoco")
"""The simulators an env can run on: PyBullet (the default) or MuJoCo."""

VELOCITY_SOURCES = ("true", "difference")
"""``SensingConfig.velocity``: the simulator's joint velocity, or filtered differences."""


def _per_joint(name: str, value: Any) -> float | tuple[float, ...]:
    """One finite real value >= 0, or a tuple of them (one per joint); bools, strings and the
    like are refused (:func:`~gpcbf_gym.robot._validate.real_array`)."""
    where = f"PlantConfig.{name}"
    array = real_array(where, value)
    if array.ndim > 1 or array.size == 0 or not np.all(np.isfinite(array)):
        raise ValueError(f"{where} must be a number >= 0 or one per joint, got {value!r}")
    if np.any(array < 0.0):
        raise ValueError(f"{where} must be >= 0, got {value!r}")
    return float(array) if array.ndim == 0 else tuple(float(v) for v in array)


@dataclass(frozen=True)
class PlantConfig:
    """Effects of the true plant that the controller's model does not know (module docstring).

    Attributes:
        joint_damping: viscous damping ``d``, Nm s/rad: one value or one per joint, >= 0.
        coulomb_friction: dry friction ``f``, Nm: one value or one per joint, >= 0.
        armature: rotor inertia ``a``, kg m^2: one value or one per joint, >= 0 (MuJoCo only).
        actuator_lag_s: time constant ``T`` of the first-order torque lag, s, >= 0 (0: none).
    """

    joint_damping: float | tuple[float, ...] = 0.0
    coulomb_friction: float | tuple[float, ...] = 0.0
    armature: float | tuple[float, ...] = 0.0
    actuator_lag_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("joint_damping", "coulomb_friction", "armature"):
            object.__setattr__(self, name, _per_joint(name, getattr(self, name)))
        lag = self.actuator_lag_s
        if isinstance(lag, bool) or not isinstance(lag, int | float | np.number):
            raise ValueError(f"PlantConfig.actuator_lag_s must be a number, got {lag!r}")
        if not (math.isfinite(lag) and lag >= 0.0):
            raise ValueError(f"PlantConfig.actuator_lag_s must be finite and >= 0, got {lag}")
        object.__setattr__(self, "actuator_lag_s", float(lag))

    @classmethod
    def of(cls, value: PlantConfig | Mapping[str, Any] | None) -> PlantConfig:
        """``value`` itself, a mapping of its fields (a scenario file's, ``gym.make``'s), or
        the rigid plant for None.

        Raises:
            ValueError: naming the key, for an unknown key or a bad value.
        """
        return _config_of(cls, value, "plant")

    def joint_values(self, name: str, n_joints: int) -> NDArray[np.float64]:
        """(n,) the field ``name`` per joint.

        Raises:
            ValueError: if a per-joint tuple does not have ``n_joints`` entries.
        """
        value = getattr(self, name)
        array = np.full(n_joints, value) if isinstance(value, float) else np.array(value)
        if array.shape != (n_joints,):
            raise ValueError(f"plant {name} has {array.size} values for {n_joints} joints")
        return array

    @property
    def rigid(self) -> bool:
        """Whether this adds nothing to the rigid-body plant."""
        return self == PlantConfig()

    def as_dict(self) -> dict[str, Any]:
        """Plain values (JSON)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class SensingConfig:
    """What the controller sees of the state (module docstring).

    Attributes:
        encoder_counts_per_rev: quantise positions to ``2 pi / n`` rad (an integer >= 16);
            None: exact positions.
        velocity: ``"true"`` or ``"difference"`` (:data:`VELOCITY_SOURCES`).
        velocity_filter: ``alpha`` of the difference's low-pass filter, in ``(0, 1]``.
        latency_steps: the controller sees the state this many control steps old (>= 0).
    """

    encoder_counts_per_rev: int | None = None
    velocity: str = "true"
    velocity_filter: float = 0.3
    latency_steps: int = 0

    def __post_init__(self) -> None:
        counts = self.encoder_counts_per_rev
        if counts is not None:
            if isinstance(counts, bool) or not _integral(counts) or counts < 16:
                raise ValueError(
                    f"SensingConfig.encoder_counts_per_rev must be None or an integer >= 16, "
                    f"got {counts!r}"
                )
            object.__setattr__(self, "encoder_counts_per_rev", int(counts))
        if self.velocity not in VELOCITY_SOURCES:
            raise ValueError(
                f"SensingConfig.velocity must be one of {VELOCITY_SOURCES}, got {self.velocity!r}"
            )
        alpha = self.velocity_filter
        if isinstance(alpha, bool) or not isinstance(alpha, int | float | np.number):
            raise ValueError(f"SensingConfig.velocity_filter must be a number, got {alpha!r}")
        if not (math.isfinite(alpha) and 0.0 < alpha <= 1.0):
            raise ValueError(f"SensingConfig.velocity_filter must be in (0, 1], got {alpha}")
        object.__setattr__(self, "velocity_filter", float(alpha))
        steps = self.latency_steps
        if isinstance(steps, bool) or not _integral(steps) or steps < 0:
            raise ValueError(f"SensingConfig.latency_steps must be an integer >= 0, got {steps!r}")
        object.__setattr__(self, "latency_steps", int(steps))

    @classmethod
    def of(cls, value: SensingConfig | Mapping[str, Any] | None) -> SensingConfig:
        """``value`` itself, a mapping of its fields, or exact sensing for None.

        Raises:
            ValueError: naming the key, for an unknown key or a bad value.
        """
        return _config_of(cls, value, "sensing")

    @property
    def exact(self) -> bool:
        """Whether the controller sees the true state."""
        return self == SensingConfig()

    @property
    def resolution(self) -> float:
        """One encoder count, rad (0 without quantisation)."""
        counts = self.encoder_counts_per_rev
        return 0.0 if counts is None else 2.0 * math.pi / counts

    def as_dict(self) -> dict[str, Any]:
        """Plain values (JSON)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _integral(value: Any) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and (
        math.isfinite(float(value)) and int(value) == value
    )


def _config_of(cls: Any, value: Any, what: str) -> Any:
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if not isinstance(value, Mapping):
        raise ValueError(f"{what} must be a {cls.__name__}, a mapping or None, got {value!r}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(value) - known)
    if unknown:
        raise ValueError(f"unknown {what} keys {unknown}; known: {sorted(known)}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
    return cls(**values)


class StateSensor:
    """The sensing pipeline of :class:`SensingConfig` for an arm of ``n_joints`` joints sampled
    every ``control_dt`` s: :meth:`reset` at the episode's start, :meth:`sample` after every
    control step, :attr:`state` the sensed ``[q_hat, qd_hat]`` (2n,) the controller sees."""

    def __init__(self, config: SensingConfig, n_joints: int, control_dt: float) -> None:
        self.config = config
        self.n_joints = n_joints
        self.control_dt = control_dt
        self._history: deque[NDArray[np.float64]] = deque(maxlen=config.latency_steps + 1)
        self._q_last = np.zeros(n_joints)
        self._velocity = np.zeros(n_joints)

    def _positions(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        step = self.config.resolution
        return q.copy() if step == 0.0 else np.round(q / step) * step

    def reset(self, q: NDArray[np.float64], qd: NDArray[np.float64]) -> None:
        """Start an episode at the true state ``(q, qd)`` (the arm at rest for ``difference``:
        its estimate starts at zero)."""
        self._history.clear()
        self._q_last = self._positions(q)
        self._velocity = np.zeros(self.n_joints)
        self._history.append(self._sensed(self._q_last, qd))

    def sample(self, q: NDArray[np.float64], qd: NDArray[np.float64]) -> None:
        """Sense the true state ``(q, qd)`` one control step after the last sample."""
        q_hat = self._positions(q)
        if self.config.velocity == "difference":
            raw = (q_hat - self._q_last) / self.control_dt
            self._velocity = self._velocity + self.config.velocity_filter * (raw - self._velocity)
        self._q_last = q_hat
        self._history.append(self._sensed(q_hat, qd))

    def _sensed(self, q_hat: NDArray[np.float64], qd: NDArray[np.float64]) -> NDArray[np.float64]:
        velocity = self._velocity if self.config.velocity == "difference" else qd
        return np.concatenate([q_hat, velocity])

    @property
    def state(self) -> NDArray[np.float64]:
        """(2n,) the sensed state of ``latency_steps`` control steps ago (the oldest kept; at
        an episode's start, the start's), a copy."""
        return self._history[0].copy()


def explicit_damping_bound(robot: Any, physics_dt: float) -> float:
    """The joint damping, Nm s/rad, from which an explicit step of ``physics_dt`` s (PyBullet's)
    is unstable on the arm ``robot`` (a spec or a shipped arm's name): its smallest inertia at
    home over the step (``dt d / I`` must stay below 1)."""
    from gpcbf_gym.robot.arms import robot_spec
    from gpcbf_gym.robot.model import RobotModel

    spec = robot_spec(robot)
    inertia = float(np.linalg.eigvalsh(RobotModel(spec).mass_matrix(spec.home_array))[0])
    return inertia / physics_dt


def first_order_lag(lag_s: float, dt: float) -> float:
    """The factor ``1 - exp(-dt / T)`` by which the applied torque moves toward the command in
    one physics step of ``dt`` s (1 without a lag)."""
    return 1.0 if lag_s == 0.0 else float(-math.expm1(-dt / lag_s))


def check_joint_count(config: PlantConfig, n_joints: int) -> None:
    """Refuse per-joint plant values of the wrong length (ValueError)."""
    for name in ("joint_damping", "coulomb_friction", "armature"):
        config.joint_values(name, n_joints)
