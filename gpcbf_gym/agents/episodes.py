"""Per-environment episode state of a stateful ``predict`` policy, with SB3's semantics.

stable-baselines3's ``PolicyPredictor.predict(observation, state, episode_start,
deterministic)`` takes one observation or a batch of ``n`` (one per env of a ``VecEnv``). A
controller with memory (a plan, a PID integral, a held command) keeps one slot per env. A slot
starts a new episode

* on the first call (or when the batch size changes),
* where ``episode_start[i]`` is True,
* after an explicit :meth:`EpisodeSlots.reset`;

otherwise, and in particular when ``episode_start`` is not given (``action, _ =
policy.predict(obs)`` in a plain loop), the current episode continues.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

Slot = TypeVar("Slot")


class EpisodeSlots(Generic[Slot]):
    """One ``Slot`` per env, made by ``start(observation_row)`` when an episode starts.

    Args:
        start: builds a slot from the first observation (``(observation_size,)``) of an episode.
        observation_size: length of one observation.
    """

    def __init__(self, start: Callable[[NDArray[np.float64]], Slot], observation_size: int) -> None:
        self._start = start
        self.observation_size = observation_size
        self._slots: list[Slot | None] = []

    def reset(self) -> None:
        """Forget every episode: the next call starts new ones."""
        self._slots = []

    def __len__(self) -> int:
        return len(self._slots)

    def __getitem__(self, index: int) -> Slot | None:
        """Env ``index``'s current slot (None before its first episode)."""
        return self._slots[index]

    def __iter__(self) -> Iterator[Slot | None]:
        return iter(self._slots)

    def batch(self, observation: Any) -> tuple[NDArray[np.float64], bool]:
        """``(batch (n, size), batched)`` for one observation (size,) or a batch (n, size).

        Raises:
            ValueError: for another shape, a non-numeric or a non-finite observation.
        """
        obs = np.asarray(observation)
        if obs.dtype.kind not in "iuf":
            raise ValueError(f"observation must be real numbers, got dtype {obs.dtype}")
        obs = obs.astype(np.float64)
        batched = obs.ndim == 2
        batch = obs if batched else obs[None]
        if batch.ndim != 2 or batch.shape[1] != self.observation_size:
            size = self.observation_size
            raise ValueError(f"observation must be ({size},) or (n, {size}), got {obs.shape}")
        if not np.all(np.isfinite(batch)):
            raise ValueError("observation must be finite")
        return batch, batched

    def slots(self, batch: NDArray[np.float64], episode_start: Any = None) -> list[Slot]:
        """The slot of each row of ``batch`` (n, size), new where an episode starts."""
        n = len(batch)
        if episode_start is None:
            starts = np.zeros(n, bool)
        else:
            starts = np.atleast_1d(np.asarray(episode_start, dtype=bool))
            if starts.shape != (n,):
                raise ValueError(f"episode_start must have {n} entries, got {starts.shape}")
        if len(self._slots) != n:
            self._slots = [None] * n
        out = []
        for i, row in enumerate(batch):
            slot = self._slots[i]
            if slot is None or starts[i]:
                slot = self._slots[i] = self._start(row)
            out.append(slot)
        return out
