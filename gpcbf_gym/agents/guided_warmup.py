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

**Jump-start** (``horizon = H > 0``; Uchendu et al., "Jump-Start Reinforcement Learning",
2023, with its time-based curriculum): at agent step ``t < guide_steps`` the guide takes only
the first ``ceil(H (1 - t / guide_steps))`` agent steps of each episode and the learner the rest,
so it first learns to finish from where the guide brought the tool and then from ever earlier
states, instead of taking over a whole episode at once when the warm-up ends.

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
    """Agent steps (summed over the envs, SB3's ``num_timesteps``) the guide acts in."""
    guide_horizon: int = 0
    """0: the guide takes every step until ``guide_steps``; ``H > 0``: jump-start (module
    docstring), the first ``ceil(H (1 - t / guide_steps))`` agent steps of each episode."""
    _episode_steps: np.ndarray | None = None

    def set_guide(self, guide: PolicyPredictor, steps: int, horizon: int = 0) -> None:
        """Let ``guide.predict`` (its actions in the env's action space, one row per env) act
        in the first ``steps`` agent steps (>= 0): in all of them, or with ``horizon > 0`` in
        the first ``ceil(horizon (1 - t / steps))`` steps of each episode (jump-start).

        Raises:
            ValueError: ``steps`` or ``horizon`` not an integer >= 0.
        """
        for name, value in (("steps", steps), ("horizon", horizon)):
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 0:
                raise ValueError(f"guide {name} must be an integer >= 0, got {value!r}")
        self.guide = guide
        self.guide_steps = int(steps)
        self.guide_horizon = int(horizon)
        self._episode_steps = None

    @property
    def guiding(self) -> bool:
        """Whether the guide acts at the current step (in some env, for jump-start)."""
        return self.guide is not None and self.num_timesteps < self.guide_steps  # type: ignore[attr-defined]

    def _guided_envs(self, n_envs: int) -> np.ndarray:
        """(n_envs,) bool: the envs whose next action is the guide's."""
        if self.guide_horizon == 0:
            return np.ones(n_envs, dtype=bool)
        if self._episode_steps is None or len(self._episode_steps) != n_envs:
            self._episode_steps = np.zeros(n_envs, dtype=np.int64)
        me: Any = self
        left = 1.0 - me.num_timesteps / self.guide_steps
        return self._episode_steps < np.ceil(self.guide_horizon * left - 1e-9)

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        if not self.guiding:
            return super()._sample_action(learning_starts, action_noise, n_envs)  # type: ignore[misc]
        guided = self._guided_envs(n_envs)
        if not guided.any():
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
        if not guided.all():  # jump-start: the learner acts in the other envs
            own = super()._sample_action(learning_starts, action_noise, n_envs)[1]  # type: ignore[misc]
            scaled = np.where(guided[:, None], scaled, own)
        return me.policy.unscale_action(scaled), scaled

    def _store_transition(
        self,
        replay_buffer: Any,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if self._episode_steps is not None:  # jump-start counts each env's episode steps
            self._episode_steps += 1
            self._episode_steps[np.asarray(dones, dtype=bool)] = 0
        super()._store_transition(  # type: ignore[misc]
            replay_buffer, buffer_action, new_obs, reward, dones, infos
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "guide", "_episode_steps"]  # type: ignore[misc]
