"""Protocols shared across the package."""

from __future__ import annotations

from typing import Any, Protocol


class PolicyPredictor(Protocol):
    """stable-baselines3's policy protocol: anything with ``predict`` (SB3 models, baselines)."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[Any, Any]: ...
