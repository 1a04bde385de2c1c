"""Residual policies: a learner's command added to a scripted base controller's.

Residual policy learning (Silver et al., "Residual Policy Learning", 2018; Johannink et al.,
"Residual Reinforcement Learning for Robot Control", 2019) gives the learner a working
controller to correct instead of a task to find from nothing. For the joint-velocity interface
the base is the :class:`~gpcbf_gym.agents.resolved_rate.ResolvedRateCommander` (straight at the
goal, no knowledge of the sphere) and the joint command is

    c = clip(base(o) + scale * clip(a, -1, 1), -1, 1)          (6,), units of max_speed rad/s

for the learner's action ``a`` (6,) in ``[-1, 1]^6`` and the observation ``o`` it acted on. The
base is a deterministic function of the observation, so the learner's problem stays a Markov
decision process on the same observations; with ``a = 0`` it is the base. The command then takes
the path of every joint command (the upper-level velocity CBF, the PID, the torque filter):
behind the double level the base's commands go around the sphere, so the learner starts from
safe episodes that reach the goal; without a filter they go through it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.robot._validate import all_finite, positive
from gpcbf_gym.robot.limits import N_JOINTS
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
    """

    scale: float = 0.5
    base_gain: float = 8.0

    def __post_init__(self) -> None:
        positive("scale", self.scale)
        positive("base_gain", self.base_gain, "1/s")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (run.json's ``residual``)."""
        return {
            "base": BASE,
            "scale": float(self.scale),
            "base_gain": float(self.base_gain),
        }

    def base(self) -> PolicyPredictor:
        """A new base controller."""
        from gpcbf_gym.agents.resolved_rate import ResolvedRateCommander

        return ResolvedRateCommander(self.base_gain)


def residual_command(
    base_command: ArrayLike, residual: ArrayLike, scale: float
) -> NDArray[np.float32]:
    """Joint commands (..., 6) from the base's (..., 6) and the learner's residuals of the same
    shape (module docstring); the residual is clipped to ``[-1, 1]`` and the sum to ``[-1, 1]``.

    Raises:
        ValueError: misshapen or non-finite commands or residuals.
    """
    base = np.asarray(base_command, dtype=np.float64)
    extra = np.asarray(residual, dtype=np.float64)
    if base.shape[-1:] != (N_JOINTS,) or extra.shape != base.shape:
        raise ValueError(
            f"base_command and residual must both have shape (..., {N_JOINTS}), got "
            f"{base.shape} and {extra.shape}"
        )
    if not (all_finite(base) and all_finite(extra)):
        raise ValueError("base_command and residual must be finite")
    return np.clip(base + float(scale) * np.clip(extra, -1.0, 1.0), -1.0, 1.0).astype(np.float32)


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
        commands = residual_command(
            np.reshape(base, (-1, N_JOINTS)),
            np.reshape(residual, (-1, N_JOINTS)),
            self.config.scale,
        )
        batched = np.asarray(observation).ndim == 2
        return (commands if batched else commands[0]), state
