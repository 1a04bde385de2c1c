"""``RecordSafetyStats``: per-episode cost and filter interventions, for SB3's ``Monitor``.

Accumulates ``info["cost"]`` and, when a :class:`SafetyFilter` is inside, the number of steps it
intervened, the number it found infeasible and the number its screen let through
(``FilterConfig.screen``); on the last step of an episode it adds ``episode_cost``,
``episode_interventions``, ``episode_infeasible`` and ``episode_screened`` to ``info``, so that
``Monitor(env, info_keywords=SAFETY_KEYWORDS)`` writes them to ``monitor.csv``.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

SAFETY_KEYWORDS = (
    "episode_cost",
    "episode_interventions",
    "episode_infeasible",
    "episode_screened",
)


class RecordSafetyStats(gym.Wrapper[Any, Any, Any, Any]):
    """Sum cost, interventions, infeasible and screened steps over each episode."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        self._totals = dict.fromkeys(SAFETY_KEYWORDS, 0.0)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._totals = dict.fromkeys(SAFETY_KEYWORDS, 0.0)
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        safety = info.get("safety", {})
        self._totals["episode_cost"] += float(info.get("cost", 0.0))
        self._totals["episode_interventions"] += float(bool(safety.get("intervened", False)))
        self._totals["episode_infeasible"] += float(not safety.get("feasible", True))
        self._totals["episode_screened"] += float(bool(safety.get("screened", False)))
        if terminated or truncated:
            info.update(self._totals)
        return observation, reward, terminated, truncated, info
