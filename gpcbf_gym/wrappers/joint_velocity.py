"""``JointVelocityAction``: the agent commands joint velocities, the PID makes the torques.

The wrapped env keeps its torque action, so a :class:`~gpcbf_gym.wrappers.SafetyFilter` inside
this wrapper guards every control step's torque::

    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0")
    env = JointVelocityAction(RecordSafetyStats(SafetyFilter(env, "gp", model)))

One step of this wrapper holds the command for ``action_repeat`` control steps (fewer if the
episode ends): the reward is their sum, the observation and ``info`` are the last step's, with
``info["cost"]`` the largest cost of the held steps (1 if the tool was inside at any of them),
``info["cost_steps"]`` how many had cost 1 and ``info["control_steps"]`` how many ran.

**The double level** (``velocity_shield``; default: on when a
:class:`~gpcbf_gym.wrappers.SafetyFilter` is inside this wrapper): each control step's reference
velocity comes from the upper-level velocity CBF QP at the reference configuration
(:class:`~gpcbf_gym.agents.velocity_command.VelocityShield`), so the PID tracks a safe path and
the torque filter only absorbs the tracking error. Both levels report: the filter's
``info["safety"]`` of the last control step gains ``"velocity_level"`` (that step's correction,
rad/s, and whether its QP was feasible), and ``info["velocity_shield"]`` counts the held steps
the upper level changed the command at (``interventions``), its infeasible steps, the held steps
its escape turned the command along a sphere at (``escapes``; ``VelocityCommandConfig.
shield_escape``, :mod:`~gpcbf_gym.agents.velocity_command`) and its largest correction,
rad/s. ``velocity_shield=False`` keeps the single level (the command straight to the PID) for
comparison.

**What the learner sees of the shield** (for the shielded-RL remedies of an off-policy learner):
``info["executed_command"]`` is the normalised command the held steps' references actually
followed, ``mean(qd_ref) / max_speed`` in ``[-1, 1]^6`` (the clipped command itself without the
shield); ``gpcbf-train --buffer-action executed`` stores it in the replay buffer instead of the
agent's own action. ``shield_penalty = k > 0`` subtracts ``k ||qd_ref - c max_speed||_2 /
max_speed`` from every held control step's reward (a cost on asking for what the shield must
change; the Reach reward is ``-distance`` in m per control step).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from gpcbf_gym.agents.velocity_command import (
    VelocityCommandConfig,
    VelocityCommandTracker,
    VelocityShield,
)
from gpcbf_gym.robot._validate import nonnegative
from gpcbf_gym.robot.arms import UR3
from gpcbf_gym.wrappers.safety_filter import (
    find_safety_filter,
    scene_obstacles,
    scene_points,
)


def has_safety_filter(env: gym.Env[Any, Any]) -> bool:
    """Whether a :class:`SafetyFilter` is among ``env``'s wrappers."""
    return find_safety_filter(env) is not None


class JointVelocityAction(gym.Wrapper[Any, NDArray[np.float32], Any, Any]):
    """Normalised joint-velocity commands in ``[-1, 1]^6`` instead of normalised torques.

    Args:
        env: a UR3 obstacle env (possibly wrapped) whose observation starts ``[q, qd]``.
        config: command scaling, hold and lag bound.
        velocity_shield: the upper-level velocity CBF (module docstring); None: on when a
            safety filter is inside.
        shield_penalty: reward cost per unit of normalised shield correction per control
            step, >= 0 (module docstring; needs the shield when > 0).

    Raises:
        ValueError: a negative or non-finite ``shield_penalty``, or one > 0 (or a config's
            ``shield_escape`` > 0) without the shield.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        config: VelocityCommandConfig | None = None,
        velocity_shield: bool | None = None,
        shield_penalty: float = 0.0,
    ) -> None:
        super().__init__(env)
        penalty = float(shield_penalty)
        nonnegative("shield_penalty", penalty)
        self.shield_penalty = penalty
        self.config = config if config is not None else VelocityCommandConfig()
        base = env.unwrapped
        control_dt = getattr(base, "control_dt", None)
        if control_dt is None:
            raise TypeError(
                "JointVelocityAction needs an env with a control_dt (an arm obstacle env)"
            )
        self.velocity_shield = (
            has_safety_filter(env) if velocity_shield is None else velocity_shield
        )
        shield = None
        if self.velocity_shield:
            if not (hasattr(base, "nominal_model") and hasattr(base, "obstacle")):
                raise TypeError(
                    "velocity_shield needs an arm obstacle env (nominal_model, obstacle)"
                )
            robot = base.nominal_model.robot
            shield = VelocityShield(
                robot,
                scene_obstacles(base),
                self.config.max_speed,
                points=scene_points(base),
                escape=self.config.shield_escape,
                escape_distance=self.config.escape_distance,
                constraints=getattr(base, "constraints", None),
            )
        if penalty > 0.0 and not self.velocity_shield:
            raise ValueError("shield_penalty > 0 needs the velocity shield")
        if self.config.shield_escape > 0.0 and not self.velocity_shield:
            raise ValueError(
                "shield_escape > 0 needs the velocity shield (the escape is the shield's)"
            )
        arm = getattr(base, "arm", UR3)
        self.tracker = VelocityCommandTracker(self.config, float(control_dt), shield, arm)
        self.n_joints = arm.n_joints
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.n_joints,), dtype=np.float32)
        self._observation: NDArray[np.float64] | None = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(**kwargs)
        self._observation = np.asarray(observation, dtype=np.float64)
        self.tracker.reset(self._observation[self.tracker.layout.q])
        if self.tracker.shield is not None:  # Reach draws its obstacle per episode
            self.tracker.shield.obstacles = scene_obstacles(self.env.unwrapped)
        return observation, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._observation is None:
            raise RuntimeError("call reset() before step()")
        command = np.asarray(action, dtype=np.float64)
        if command.shape != (self.n_joints,) or not np.all(np.isfinite(command)):
            raise ValueError(f"action must be {self.n_joints} finite numbers, got {action!r}")
        total = 0.0
        cost = 0.0
        cost_steps = 0
        count = 0
        shielded, infeasible, escapes, largest = 0, 0, 0, 0.0
        executed = np.zeros(self.n_joints)
        while count < self.config.action_repeat:
            count += 1
            torque = self.tracker.action(self._observation, command)
            observation, reward, terminated, truncated, info = self.env.step(torque)
            executed += self.tracker.last_reference
            if self.tracker.shield is not None:
                correction = self.tracker.last_correction
                shielded += int(correction > 1e-9)
                infeasible += int(not self.tracker.last_feasible)
                escapes += int(self.tracker.shield.last_escaped)
                largest = max(largest, correction)
                if isinstance(info.get("safety"), dict):
                    info["safety"]["velocity_level"] = {
                        "correction_rad_s": correction,
                        "feasible": self.tracker.last_feasible,
                    }
            self._observation = np.asarray(observation, dtype=np.float64)
            total += float(reward)
            if self.shield_penalty > 0.0:
                total -= (
                    self.shield_penalty * self.tracker.last_correction_norm / self.config.max_speed
                )
            step_cost = float(info.get("cost", 0.0))
            cost = max(cost, step_cost)
            cost_steps += int(step_cost > 0.0)
            if terminated or truncated:
                break
        executed_command = np.clip(executed / (count * self.config.max_speed), -1.0, 1.0)
        info = {
            **info,
            "cost": cost,
            "cost_steps": cost_steps,
            "control_steps": count,
            "executed_command": executed_command.astype(np.float32),
        }
        if self.tracker.shield is not None:
            info["velocity_shield"] = {
                "interventions": shielded,
                "infeasible": infeasible,
                "escapes": escapes,
                "max_correction_rad_s": largest,
            }
        return observation, total, terminated, truncated, info
