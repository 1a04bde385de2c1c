"""Saved stable-baselines3 agents as upstream controllers.

An SB3 model already speaks the ``PolicyPredictor`` protocol; :func:`load_agent` reads a saved
``.zip`` (written by ``gpcbf-train`` or by ``model.save``) and returns it ready to ``predict``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

ALGORITHMS = ("ppo", "sac", "td3")


def algorithm_class(name: str) -> Any:
    """The SB3 class for ``"ppo"``, ``"sac"`` or ``"td3"``."""
    import stable_baselines3 as sb3

    classes = {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}
    if name.lower() not in classes:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {name!r}")
    return classes[name.lower()]


def load_agent(path: str | Path, algo: str | None = None) -> Any:
    """Load a saved SB3 agent (CPU) for ``predict``.

    The algorithm is ``algo``, else the ``"algo"`` of a ``run.json`` beside the file (written by
    ``gpcbf-train``), else the first of PPO, SAC, TD3 that loads.

    Raises:
        FileNotFoundError: no such file. ValueError: not a loadable SB3 agent.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no saved agent at {path}")
    sidecar = path.parent / "run.json"
    if algo is None and sidecar.is_file():
        algo = json.loads(sidecar.read_text()).get("algo")
    candidates = [algo] if algo else list(ALGORITHMS)
    errors = []
    for name in candidates:
        try:
            return algorithm_class(name).load(path, device="cpu")
        except Exception as error:  # SB3 raises many kinds on a mismatching zip
            errors.append(f"{name}: {type(error).__name__}: {error}")
    raise ValueError(f"{path} is not a loadable SB3 agent ({'; '.join(errors)})")
