"""Saved stable-baselines3 agents as upstream controllers.

An SB3 model already speaks the ``PolicyPredictor`` protocol; :func:`load_agent` reads a saved
``.zip`` (written by ``gpcbf-train`` or by ``model.save``) and returns it ready to ``predict``
actions in the space it was trained in. :func:`load_controller` returns a torque-level policy for
the unwrapped env whatever the agent commands: an agent trained on joint-velocity commands
(``gpcbf-train --action velocity``, the default) is wrapped in a
:class:`~gpcbf_gym.agents.velocity_command.VelocityCommandPolicy` with the command settings its
``run.json`` recorded; one trained on tool velocities (``--action tool``) first in a
:class:`~gpcbf_gym.agents.tool_velocity.ToolVelocityCommander`.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gpcbf_gym.agents.guided_warmup import GuidedWarmup
from gpcbf_gym.agents.residual import BASE as RESIDUAL_BASE
from gpcbf_gym.agents.residual import ResidualCommander, ResidualConfig
from gpcbf_gym.agents.tool_velocity import ToolVelocityCommander, ToolVelocityConfig
from gpcbf_gym.agents.velocity_command import VelocityCommandConfig, VelocityCommandPolicy
from gpcbf_gym.robot.model import RobotModel
from gpcbf_gym.robot.points import ControlPoint
from gpcbf_gym.robot.spec import RobotSpec
from gpcbf_gym.types import PolicyPredictor

ALGORITHMS = ("ppo", "sac", "td3")
ACTIONS = ("velocity", "tool", "torque")
"""What a trained agent commands: joint velocities (tracked by the PID), tool velocities (mapped
to joint velocities, :mod:`gpcbf_gym.agents.tool_velocity`) or normalised torques."""


BUFFER_ACTIONS = ("agent", "executed")
"""What an off-policy learner stores as a transition's action: its own, or the command the
velocity shield let through (``info["executed_command"]`` of
:class:`~gpcbf_gym.wrappers.JointVelocityAction`)."""
OFF_POLICY = ("sac", "td3")


def algorithm_class(name: str, buffer_action: str = "agent", guided: bool = False) -> Any:
    """The SB3 class for ``"ppo"``, ``"sac"`` or ``"td3"``.

    ``buffer_action="executed"`` (SAC and TD3 only) returns a subclass that stores in its
    replay buffer the action the env reports it executed (``info["executed_command"]``, in the
    env's action space) instead of the one the policy chose: the shielded-RL relabelling, so
    the critic learns the value of what was done. ``guided=True`` (SAC and TD3 only) returns a
    subclass with a guided warm-up (:class:`~gpcbf_gym.agents.guided_warmup.GuidedWarmup`:
    its first agent steps taken by a scripted guide, ``model.set_guide(guide, steps)``). The
    two combine; the subclasses' saved models load with the plain class.
    """
    import stable_baselines3 as sb3

    classes = {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}
    if name.lower() not in classes:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {name!r}")
    if buffer_action not in BUFFER_ACTIONS:
        raise ValueError(f"buffer_action must be one of {BUFFER_ACTIONS}, got {buffer_action!r}")
    if buffer_action == "agent" and not guided:
        return classes[name.lower()]
    if name.lower() not in OFF_POLICY:
        what = "a guided warm-up" if guided else "buffer_action 'executed'"
        raise ValueError(f"{what} needs an off-policy algorithm {OFF_POLICY}")
    return _off_policy_class(name.lower(), buffer_action == "executed", bool(guided))


class ExecutedActions:
    """Mixin for SAC or TD3: store ``info["executed_command"]`` as each transition's action."""

    def _store_transition(
        self,
        replay_buffer: Any,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        try:
            executed = np.stack([np.asarray(info["executed_command"]) for info in infos])
        except KeyError as error:
            raise KeyError(
                "buffer_action 'executed' needs envs that report info['executed_command'] "
                "(JointVelocityAction, the velocity interface)"
            ) from error
        me: Any = self
        stored = me.policy.scale_action(executed).astype(buffer_action.dtype)
        super()._store_transition(  # type: ignore[misc]
            replay_buffer, stored, new_obs, reward, dones, infos
        )


@functools.cache
def _off_policy_class(name: str, executed: bool, guided: bool) -> Any:
    """SAC or TD3 with the :class:`ExecutedActions` and :class:`GuidedWarmup` mixins asked."""
    import stable_baselines3 as sb3

    base: Any = {"sac": sb3.SAC, "td3": sb3.TD3}[name]
    mixins = [*([GuidedWarmup] if guided else []), *([ExecutedActions] if executed else [])]
    suffix = "".join(m.__name__ for m in mixins)
    return type(f"{base.__name__}{suffix}", (*mixins, base), {"__module__": __name__})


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


def run_record(path: Path) -> dict[str, Any]:
    """The ``run.json`` that ``gpcbf-train`` wrote beside the saved agent ``path`` ({} if none).

    Raises:
        ValueError: the file is not a JSON object.
    """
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
    robot: RobotSpec | str = "ur3",
) -> PolicyPredictor:
    """Load a saved agent as a torque-level policy for an env of ``robot`` (default the UR3)
    with control period ``control_dt``.

    What the agent commands is read from the ``run.json`` beside it (``"action"``, default
    ``"torque"`` when there is none, as for a model saved by hand; ``"residual"``, a residual on
    a base controller's joint command), and whether its commands
    passed the upper-level velocity CBF in training (``"velocity_shield"``, default False);
    ``points`` are the control points that shield keeps out of the obstacles (None: the tool).

    Raises:
        FileNotFoundError, ValueError: as :func:`load_agent`, or a bad ``run.json``.
    """
    path = Path(path)
    record = run_record(path) if path.is_file() else {}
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
    commander: PolicyPredictor = agent
    if action == "tool":
        tool = ToolVelocityConfig(**(record.get("tool_command") or {}))
        commander = ToolVelocityCommander(agent, tool, command.max_speed, RobotModel(robot))
    residual = record.get("residual")
    if residual is not None:
        if not isinstance(residual, dict) or residual.get("base") != RESIDUAL_BASE:
            raise ValueError(f"run.json residual must name its base, got {residual!r}")
        values: dict[str, Any] = {k: v for k, v in residual.items() if k != "base"}
        try:
            config = ResidualConfig(**values)
        except TypeError as error:
            raise ValueError(f"run.json residual: {error}") from error
        commander = ResidualCommander(commander, config, config.base(robot))
    return VelocityCommandPolicy(
        commander, command, control_dt, shield=shield, points=points, robot=robot
    )
