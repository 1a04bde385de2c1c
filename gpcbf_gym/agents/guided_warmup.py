"""Guided warm-up: an off-policy learner's first agent steps taken by a scripted guide.

SAC and TD3 begin with ``learning_starts`` steps of uniformly random actions to fill their
replay buffer. Behind a shield those random commands mostly push the tool about near its start,
and the learner must then discover on its own that going *around* the sphere reaches the goal.
A guided warm-up takes the first ``guide_steps`` agent steps with a scripted controller instead
(the guide-policy idea of jump-start RL, and the demonstrations of DDPGfD, collected online in
the learner's own env): its transitions go into the replay buffer as the learner's own would
(through SB3's ``_store_transition``, so terminal observations and time limits are handled as
usual) and stay there, the critic and actor learn from them from ``learning_starts`` on, and
from step ``guide_steps`` the learner acts alone. The guide's steps are training steps like any
other: they run in the same (filtered, shielded) env, count towards ``total_timesteps``, the
Monitor's episodes and the training cost.

The default guide for the velocity interface is the
:class:`~gpcbf_gym.agents.resolved_rate.ResolvedRateCommander` (straight at the goal, no
knowledge of the sphere): behind the double level its commands go around the sphere, so the
learner's buffer starts with safe episodes that reach the goal; without a filter they go
through it. The guide acts deterministically (no exploration noise).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gpcbf_gym.types import PolicyPredictor


class GuidedWarmup:
    """Mixin for an SB3 off-policy algorithm: its first ``guide_steps`` actions from ``guide``.

    Compose before the algorithm class (``class GuidedSAC(GuidedWarmup, SAC)``, or
    :func:`gpcbf_gym.agents.sb3.algorithm_class` with ``guided=True``) and call
    :meth:`set_guide`; with no guide it acts as the algorithm does. The guide is not saved with
    the model (a saved guided agent loads with the plain class).
    """

    guide: PolicyPredictor | None = None
    guide_steps: int = 0
    """Agent steps (summed over the envs, SB3's ``num_timesteps``) the guide takes."""

    def set_guide(self, guide: PolicyPredictor, steps: int) -> None:
        """Take the first ``steps`` agent steps (>= 0) with ``guide.predict`` (its actions in
        the env's action space, one row per env).

        Raises:
            ValueError: ``steps`` not an integer >= 0.
        """
        if not isinstance(steps, int | np.integer) or isinstance(steps, bool) or steps < 0:
            raise ValueError(f"guide steps must be an integer >= 0, got {steps!r}")
        self.guide = guide
        self.guide_steps = int(steps)

    @property
    def guiding(self) -> bool:
        """Whether the next action comes from the guide."""
        return self.guide is not None and self.num_timesteps < self.guide_steps  # type: ignore[attr-defined]

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        if not self.guiding:
            return super()._sample_action(learning_starts, action_noise, n_envs)  # type: ignore[misc]
        assert self.guide is not None
        me: Any = self
        command, _ = self.guide.predict(me._last_obs, deterministic=True)
        command = np.asarray(command, dtype=np.float32).reshape(n_envs, -1)
        if command.shape[1:] != me.action_space.shape or not np.all(np.isfinite(command)):
            raise ValueError(
                f"the guide must return {n_envs} finite actions of shape "
                f"{me.action_space.shape}, got {command!r}"
            )
        # stored as SB3 stores its own actions: scaled to [-1, 1] (the identity for the
        # velocity interface's [-1, 1] box)
        scaled = np.clip(me.policy.scale_action(command), -1.0, 1.0)
        return me.policy.unscale_action(scaled), scaled

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "guide"]  # type: ignore[misc]
