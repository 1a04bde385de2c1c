"""Saved stable-baselines3 agents as upstream controllers.

An SB3 model already speaks the ``PolicyPredictor`` protocol; :func:`load_agent` reads a saved
``.zip`` (written by ``gpcbf-train`` or by ``model.save``) and returns it ready to ``predict``
actions in the space it was trained in. :func:`load_controller` returns a torque-level policy for
the unwrapped env whatever the agent commands: an agent trained on joint-velocity commands
(``gpcbf-train --action velocity``, the default) is wrapped in a
:class:`~gpcbf_gym.agents.velocity_command.VelocityCommandPolicy` with the command settings its
``run.json`` recorded.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gpcbf_gym.agents.velocity_command import VelocityCommandConfig, VelocityCommandPolicy
from gpcbf_gym.robot.points import ControlPoint
from gpcbf_gym.types import PolicyPredictor

ALGORITHMS = ("ppo", "sac", "td3")
ACTIONS = ("velocity", "torque")
"""What a trained agent commands: joint velocities (tracked by the PID) or normalised torques."""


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


def _run_record(path: Path) -> dict[str, Any]:
    sidecar = path.parent / "run.json"
    if not sidecar.is_file():
        return {}
    try:
        record = json.loads(sidecar.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{sidecar} is not valid JSON: {error}") from error
    if not isinstance(record, dict):
        raise ValueError(f"{sidecar} must hold a JSON object")
    return record


def load_controller(
    path: str | Path,
    control_dt: float,
    algo: str | None = None,
    points: Sequence[ControlPoint] | None = None,
) -> PolicyPredictor:
    """Load a saved agent as a torque-level policy for an env with control period ``control_dt``.

    What the agent commands is read from the ``run.json`` beside it (``"action"``, default
    ``"torque"`` when there is none, as for a model saved by hand), and whether its commands
    passed the upper-level velocity CBF in training (``"velocity_shield"``, default False);
    ``points`` are the control points that shield keeps out of the obstacles (None: the tool).

    Raises:
        FileNotFoundError, ValueError: as :func:`load_agent`, or a bad ``run.json``.
    """
    path = Path(path)
    record = _run_record(path) if path.is_file() else {}
    agent = load_agent(path, algo or record.get("algo"))
    action = record.get("action", "torque")
    if action not in ACTIONS:
        raise ValueError(f"run.json action must be one of {ACTIONS}, got {action!r}")
    if action == "torque":
        return agent
    command = VelocityCommandConfig(**(record.get("command") or {}))
    shield = record.get("velocity_shield", False)
    if not isinstance(shield, bool):
        raise ValueError(f"run.json velocity_shield must be true or false, got {shield!r}")
    return VelocityCommandPolicy(agent, command, control_dt, shield=shield, points=points)
