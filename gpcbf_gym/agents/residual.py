"""Residual policies: a learner's command added to a scripted base controller's.

Residual policy learning (Silver et al., "Residual Policy Learning", 2018; Johannink et al.,
"Residual Reinforcement Learning for Robot Control", 2019) gives the learner a working
controller to correct instead of a task to find from nothing. For the joint-velocity interface
the base is the :class:`~gpcbf_gym.agents.resolved_rate.ResolvedRateCommander` (straight at the
goal, no knowledge of the sphere) and the joint command is

    c = clip(base(o) + scale * w(o) * clip(a, -1, 1), -1, 1)    (6,), units of max_speed rad/s

for the learner's action ``a`` (6,) in ``[-1, 1]^6`` and the observation ``o`` it acted on. The
base is a deterministic function of the observation, so the learner's problem stays a Markov
decision process on the same observations; with ``a = 0`` it is the base.

``w(o)`` is the **goal gate** (:func:`residual_weight`): 1 without one (``gate = 0``), else
``min(1, d / gate)`` for the tool's distance ``d`` to the goal, so the residual's authority
fades to 0 at the goal and the base, which settles on the goal to a fraction of a millimetre,
holds it there. Why a radius of about 0.1 m suffices: the tool moves at ``J(q) c``; the base's
part is ``gain * (goal - p)`` (``gain * d`` m/s towards the goal) and the gated residual's at
most ``sigma_max(J) * scale * (d / gate) * sqrt(6)``, about ``0.61 d / gate`` m/s for the UR3
(``sigma_max(J)`` about 0.5 m/rad) at scale 0.5, less than ``8 d`` for any ``gate`` above
0.08 m: no residual can then hold the tool off the goal (the clip on the sum aside).

The command then takes the path of every joint command (the upper-level velocity CBF, the PID,
the torque filter): behind the double level the base's commands go around the sphere, so the
learner starts from safe episodes that reach the goal; without a filter they go through it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.envs.observation import observation_batch
from gpcbf_gym.robot._validate import all_finite, nonnegative, positive
from gpcbf_gym.robot.arms import UR3
from gpcbf_gym.robot.spec import RobotSpec
from gpcbf_gym.types import PolicyPredictor

BASE = "ResolvedRateCommander"
"""The base controller's name in ``run.json``'s ``residual`` (the only base ``gpcbf-train``
builds)."""


@dataclass(frozen=True)
class ResidualConfig:
    """The residual interface.

    Attributes:
        scale: joint command of a residual action entry of 1, units of ``max_speed`` (> 0; 1
            lets the learner cancel the base's largest command; at 0.5 the base under uniform
            random residuals still reaches the goal, unfiltered, in 10 of 10 episodes).
        base_gain: the base :class:`~gpcbf_gym.agents.ResolvedRateCommander`'s tool-error gain,
            1/s (> 0).
        gate: goal-gate radius, m (>= 0): within it the residual is scaled by ``d / gate``
            for the tool's distance ``d`` to the goal (module docstring); 0: no gate.
    """

    scale: float = 0.5
    base_gain: float = 8.0
    gate: float = 0.0

    def __post_init__(self) -> None:
        positive("scale", self.scale)
        positive("base_gain", self.base_gain, "1/s")
        nonnegative("gate", self.gate, "m")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (run.json's ``residual``); ``gate`` only when there is one, so a
        record made before the gate existed reads as the same interface."""
        record: dict[str, Any] = {
            "base": BASE,
            "scale": float(self.scale),
            "base_gain": float(self.base_gain),
        }
        if self.gate > 0.0:
            record["gate"] = float(self.gate)
        return record

    def command(
        self,
        observation: ArrayLike,
        base_command: ArrayLike,
        residual: ArrayLike,
        robot: RobotSpec = UR3,
    ) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
        """Joint commands (..., 6) for the base's commands and the learner's residuals (..., 6)
        at ``observation`` (size,) or (n, size), and the goal gate's weights (...,) they were
        made with (:func:`residual_command` with ``scale * residual_weight(observation)``; the
        observation, of ``robot``, is not read without a gate).

        Raises:
            ValueError: as :func:`residual_command` and :func:`residual_weight`.
        """
        base = np.asarray(base_command, dtype=np.float64)
        if self.gate == 0.0:
            weight = np.ones(base.shape[:-1])
        else:
            weight = np.reshape(residual_weight(observation, self.gate, robot), base.shape[:-1])
        return residual_command(base, residual, self.scale * weight), weight

    def base(self, robot: RobotSpec | str = "ur3") -> PolicyPredictor:
        """A new base controller for ``robot`` (default the UR3)."""
        from gpcbf_gym.agents.resolved_rate import ResolvedRateCommander
        from gpcbf_gym.robot.model import RobotModel

        return ResolvedRateCommander(self.base_gain, RobotModel(robot))


def residual_weight(
    observation: ArrayLike, gate: float, robot: RobotSpec = UR3
) -> NDArray[np.float64]:
    """The goal gate ``w(o) = min(1, d / gate)`` (module docstring), (n,) for observations
    (n, size) or () for one (size,); all ones for ``gate = 0``.

    Raises:
        ValueError: as :func:`~gpcbf_gym.envs.observation.observation_batch`, or ``gate < 0``.
    """
    nonnegative("gate", gate, "m")
    batch, layout, batched = observation_batch(observation, robot)
    if gate == 0.0:
        weight = np.ones(len(batch))
    else:
        distance = np.linalg.norm(batch[:, layout.target] - batch[:, layout.tool], axis=1)
        weight = np.minimum(1.0, distance / gate)
    return weight if batched else weight[0]


def residual_command(
    base_command: ArrayLike, residual: ArrayLike, scale: float | ArrayLike
) -> NDArray[np.float32]:
    """Joint commands (..., 6) from the base's (..., 6) and the learner's residuals of the same
    shape (module docstring); the residual is clipped to ``[-1, 1]`` and the sum to ``[-1, 1]``.
    ``scale`` is a number or, for a gated residual, one per command (...,): ``scale * w(o)``.

    Raises:
        ValueError: misshapen or non-finite commands or residuals, a non-finite scale.
    """
    base = np.asarray(base_command, dtype=np.float64)
    extra = np.asarray(residual, dtype=np.float64)
    if base.ndim < 1 or not base.shape[-1] or extra.shape != base.shape:
        raise ValueError(
            "base_command and residual must both have shape (..., n), n the arm's joints, got "
            f"{base.shape} and {extra.shape}"
        )
    factor = np.asarray(scale, dtype=np.float64)[..., None]
    if not (all_finite(base) and all_finite(extra) and all_finite(factor)):
        raise ValueError("base_command, residual and scale must be finite")
    return np.clip(base + factor * np.clip(extra, -1.0, 1.0), -1.0, 1.0).astype(np.float32)


class ResidualCommander:
    """A joint-velocity ``predict`` policy from a residual learner (as it was trained).

    Args:
        policy: ``predict(observation) -> (residual (6,) or (n, 6), state)``.
        config: the residual interface it was trained with.
        base: the base controller (default: ``config.base()``).
    """

    def __init__(
        self,
        policy: PolicyPredictor,
        config: ResidualConfig,
        base: PolicyPredictor | None = None,
    ) -> None:
        self.policy = policy
        self.config = config
        self.base = base if base is not None else config.base()
        self.observation_space = getattr(policy, "observation_space", None)

    def predict(
        self,
        observation: NDArray[np.floating[Any]],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Joint command (6,) for one observation, or (n, 6) for a batch (n, size)."""
        residual, state = self.policy.predict(observation, state, episode_start, deterministic)
        base, _ = self.base.predict(observation)
        n = np.shape(base)[-1]
        commands, _ = self.config.command(
            observation, np.reshape(base, (-1, n)), np.reshape(residual, (-1, n))
        )
        batched = np.asarray(observation).ndim == 2
        return (commands if batched else commands[0]), state
