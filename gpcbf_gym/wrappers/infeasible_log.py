"""``RecordInfeasible``: every step at which the filter could not meet its rows, to a file.

Put it directly outside a :class:`~gpcbf_gym.wrappers.SafetyFilter`. At each step whose
``info["safety"]["feasible"]`` is False it appends one JSON line: the episode and step, the state
``x`` (12,) the filter acted at, the nominal and applied torques (Nm), ``b`` and the row margins,
the solver status, the diagnosis (``cause``: ``drift_sigma``, ``input_gain``, ``uncertainty`` or
``torque_box``, with the ``shortfall`` and each bound's cost, box units;
:mod:`gpcbf_gym.safety.diagnosis`) and the largest GP standard deviations at ``x``. The file is
plain JSON lines, so it can be read while training runs; :func:`summarise_infeasible` counts
it. ``gpcbf-train --record-infeasible`` writes ``infeasible.jsonl`` and puts the summary in
``run.json``.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from gpcbf_gym.safety.diagnosis import CAUSES


class RecordInfeasible(gym.Wrapper[Any, Any, Any, Any]):
    """Append each infeasible filter step to ``path`` (JSON lines; module docstring).

    Args:
        env: a :class:`~gpcbf_gym.wrappers.SafetyFilter` (or an env wrapping one).
        path: the file (appended to; its folder is created).
        max_records: stop writing after this many lines (> 0), so a diverging run cannot fill
            the disk; :attr:`dropped` counts the rest.
    """

    def __init__(self, env: gym.Env[Any, Any], path: str | Path, max_records: int = 100_000):
        super().__init__(env)
        if max_records < 1:
            raise ValueError(f"max_records must be >= 1, got {max_records}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.max_records = int(max_records)
        self.written = 0
        self.dropped = 0
        self._episode = -1
        self._step = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._episode += 1
        self._step = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        n = int(np.prod(self.env.unwrapped.action_space.shape or (0,)))
        x = np.array(getattr(self.env.unwrapped, "state", np.full(2 * n, np.nan)), dtype=np.float64)
        observation, reward, terminated, truncated, info = self.env.step(action)
        safety = info.get("safety")
        if isinstance(safety, dict) and not safety.get("feasible", True):
            if self.written < self.max_records:
                self._write(x, safety)
            else:
                self.dropped += 1
        self._step += 1
        return observation, reward, terminated, truncated, info

    def _write(self, x: np.ndarray, safety: dict[str, Any]) -> None:
        why = safety.get("infeasibility") or {}
        record = {
            "episode": self._episode,
            "step": self._step,
            "x": x.tolist(),
            "u_nominal": np.asarray(safety["u_nominal"]).tolist(),
            "u_safe": np.asarray(safety["u_safe"]).tolist(),
            "b": np.asarray(safety["b"]).tolist(),
            "margin": np.asarray(safety["margin"]).tolist(),
            "status": safety.get("solver_status"),
            "cause": why.get("cause", "unproven"),
            **{key: why.get(key) for key in ("shortfall", "drift_sigma", "input_gain")},
            "sig_a_max": _largest(safety.get("sig_a")),
            "sig_dm_max": _largest(safety.get("sig_dm")),
        }
        with self.path.open("a") as handle:
            handle.write(json.dumps(record) + "\n")
        self.written += 1


def _largest(values: Any) -> float | None:
    return None if values is None else float(np.max(np.abs(np.asarray(values))))


def summarise_infeasible(path: str | Path) -> dict[str, Any]:
    """Counts of a :class:`RecordInfeasible` file: records, episodes with any, per cause
    (``unproven``: the certificate did not prove infeasibility), and the median shortfall.

    Raises:
        ValueError: a line that is not a JSON record.
    """
    path = Path(path)
    records: list[dict[str, Any]] = []
    if path.is_file():
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError as error:
                raise ValueError(f"{path}:{number} is not a JSON record: {error}") from error
    causes = Counter(str(r.get("cause")) for r in records)
    shortfalls = [r["shortfall"] for r in records if r.get("shortfall") is not None]
    return {
        "records": len(records),
        "episodes": len({r.get("episode") for r in records}),
        "causes": {cause: causes.get(cause, 0) for cause in (*CAUSES, "unproven")},
        "median_shortfall": float(np.median(shortfalls)) if shortfalls else None,
    }
