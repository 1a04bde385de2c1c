"""What one ``gpcbf-train`` run is: a validated, immutable :class:`TrainConfig`.

Built from the command line (:func:`gpcbf_gym.train_cli.config_from_argv`) or directly in
Python; the fields are the options' destinations (``--n-envs`` is ``n_envs``).
:func:`gpcbf_gym.train.train` takes it and nothing else, and ``run.json`` records it
(:meth:`TrainConfig.as_dict`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gpcbf_gym
from gpcbf_gym.agents.residual import ResidualConfig
from gpcbf_gym.agents.sb3 import ACTIONS, ALGORITHMS, BUFFER_ACTIONS, OFF_POLICY
from gpcbf_gym.agents.tool_velocity import ToolVelocityConfig
from gpcbf_gym.agents.velocity_command import VelocityCommandConfig
from gpcbf_gym.learning.anchored import POSTERIORS
from gpcbf_gym.robot._validate import nonnegative
from gpcbf_gym.robot.arms import ROBOTS
from gpcbf_gym.safety.config import FilterConfig
from gpcbf_gym.wrappers.safety_filter import MODES

FILTERS = ("none", *MODES)
"""``filter``: no filter, or the safety filter's mode."""
DEFAULT_ENV = "gpcbf_gym/UR3ObstacleReach-v0"
VEC_ENVS = ("auto", "dummy", "subproc")
"""``vec_env``: SB3's vector env; ``auto`` is ``SubprocVecEnv`` for several envs."""
VELOCITY_SHIELDS = ("auto", "on", "off")
"""``velocity_shield``: ``auto`` is on when a filter guards the learner."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run (``gpcbf-train``'s options).

    Attributes:
        algo: stable-baselines3 algorithm (``ppo``, ``sac``, ``td3``).
        filter: ``none`` or the safety filter's mode around the learner (:data:`FILTERS`).
        env: environment id.
        action: ``velocity`` (joint velocities tracked by the PID), ``tool`` (tool velocities,
            mapped to joint velocities by resolved rate, then as ``velocity``) or ``torque``.
        action_repeat: control steps per agent command (velocity and tool interfaces), >= 1.
        joint_speed_limits: add the filter's joint-speed rows at the UR3's limits.
        online_window: the filter's online conditioning window, samples, >= 0.
        screen: the filter's screen (``FilterConfig.screen``: the nominal torque checked first
            against rows from the prior's covariance, the same torques without the exact
            posterior's ``N^2`` product on most of a learner's steps); on by default.
        screen_after_qp: ``FilterConfig.screen_after_qp``: the screen also on the control step
            after one the filter's QP changed (default True; False: the exact posterior there,
            where the screen fails on nearly every step).
        max_speed: joint speed of a velocity command of 1, rad/s.
        tool_speed: tool speed of a tool command of 1, m/s (``action = "tool"``).
        velocity_shield: the upper-level velocity CBF before the PID (:data:`VELOCITY_SHIELDS`).
        buffer_action: what SAC or TD3 stores as a transition's action (:data:`~gpcbf_gym.
            agents.sb3.BUFFER_ACTIONS`): the agent's own (``agent``) or the command the
            velocity shield let through (``executed``; velocity interface, shield on).
        shield_escape: the velocity shield's escape gain (``VelocityCommandConfig.
            shield_escape``, :mod:`~gpcbf_gym.agents.velocity_command`: near a sphere, a command
            heading into it is turned along its surface before the shield's QP), >= 0; 0: none
            (velocity or tool action, shield on).
        cost_penalty: reward cost per control step inside an obstacle, >= 0
            (:class:`~gpcbf_gym.wrappers.CostPenalty`, the reward-shaping baseline; any filter).
        guide_steps: SAC and TD3, velocity interface: the first this many agent steps (of
            ``timesteps``) are taken by the scripted
            :class:`~gpcbf_gym.agents.resolved_rate.ResolvedRateCommander` instead of the
            learner (:mod:`gpcbf_gym.agents.guided_warmup`: a guided warm-up in place of uniform
            random actions; its transitions stay in the replay buffer), >= 0; 0: none. Not with
            ``trained_agent``.
        guide_horizon: with ``guide_steps``: 0, the guide takes every one of those steps; ``H >
            0``, jump-start: at agent step ``t`` only the first ``ceil(H (1 - t /
            guide_steps))`` agent steps of each episode, the learner the rest, >= 0.
        residual_scale: velocity interface: > 0, the agent's action is a residual on the
            scripted :class:`~gpcbf_gym.agents.resolved_rate.ResolvedRateCommander`'s joint
            command, this many command units per action unit
            (:class:`~gpcbf_gym.wrappers.residual_action.ResidualAction`; residual policy
            learning), >= 0; 0: the agent commands the joint velocities itself. Not with
            ``guide_steps`` or ``buffer_action = "executed"``.
        residual_gate: with ``residual_scale``: the residual's goal-gate radius, m (within it
            the residual is scaled by the tool's distance to the goal over it,
            :func:`~gpcbf_gym.agents.residual.residual_weight`), >= 0; 0: no gate.
        timesteps: agent steps to train, >= 1.
        save_every: save the agent every this many agent steps (summed over the envs) as
            ``model_<steps>_steps.zip`` beside ``model.zip`` (SB3's ``CheckpointCallback``;
            rl-zoo's ``--save-freq``), >= 0; 0: the final agent only.
        save_replay_buffer: SAC and TD3: also save the replay buffer, as
            ``replay_buffer.pkl`` beside ``model.zip`` and ``model_replay_buffer_<steps>_steps.pkl``
            beside each checkpoint (rl-zoo's ``--save-replay-buffer``), so a run can be continued
            from either with what it had learned from (:attr:`trained_agent`). A checkpoint's
            buffer lacks the checkpoint step's own transition (SB3 saves before storing it).
        trained_agent: continue training this saved agent (a ``model.zip`` or a checkpoint of
            the same algorithm and action interface; rl-zoo's ``--trained-agent``) for
            ``timesteps`` more agent steps, with its replay buffer if one was saved beside it
            and, behind the gp filter, its run's GP model file unless ``uncertainty`` is given;
            ``out`` must be another folder. None: a new agent.
        seed: seeds the agent, the envs and the GP data.
        n_envs: parallel environments, >= 1.
        vec_env: ``auto`` (``SubprocVecEnv`` for ``n_envs > 1``), ``dummy`` (one process; with
            the gp filter the envs' shared GP rows are prefetched per step,
            :class:`~gpcbf_gym.wrappers.vec_prefetch.VecPrefetchPosterior`) or ``subproc``.
        out: folder for the model and logs.
        uncertainty: a saved GP model file (``filter = "gp"``) instead of fitting one.
        posterior: the affine GP's posterior in the filter (:data:`~gpcbf_gym.learning.
            anchored.POSTERIORS`: ``exact``, or ``anchored``, never below it and cheaper at
            large ``N``); None: the model's own (exact for a fit, a file's tag).
        calibration_episodes: gp filter fitted here: held-out baseline episodes its affine
            GP's variances are calibrated on (:mod:`gpcbf_gym.learning.calibration`), >= 0;
            0: none.
        env_kwargs: ``gym.make`` keywords (a JSON object's values).
        robot: the arm (:data:`gpcbf_gym.robot.ROBOTS`), passed to every env as ``robot``
            (default ``"ur3"``; ``env_kwargs`` may not name another).
        record_infeasible: write every infeasible filter step to ``infeasible_<env>.jsonl``.
        torch_threads: ``torch.set_num_threads``, >= 1.
        blas_threads: numpy BLAS threads, >= 1.
        smoke: tiny settings and 0.2 s episodes.

    Raises:
        ValueError: naming the field, for a value out of its range (at construction).
    """

    algo: str = "sac"
    filter: str = "none"
    env: str = DEFAULT_ENV
    action: str = "velocity"
    action_repeat: int = 10
    joint_speed_limits: bool = False
    online_window: int = FilterConfig().online_window
    screen: bool = True
    screen_after_qp: bool = True
    max_speed: float = 1.0
    tool_speed: float = ToolVelocityConfig().max_tool_speed
    velocity_shield: str = "auto"
    buffer_action: str = "agent"
    shield_escape: float = 0.0
    cost_penalty: float = 0.0
    guide_steps: int = 0
    guide_horizon: int = 0
    residual_scale: float = 0.0
    residual_gate: float = 0.0
    timesteps: int = 100_000
    save_every: int = 0
    save_replay_buffer: bool = False
    trained_agent: Path | None = None
    seed: int = 0
    n_envs: int = 1
    vec_env: str = "auto"
    out: Path = Path("runs/latest")
    uncertainty: Path | None = None
    posterior: str | None = None
    calibration_episodes: int = 0
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    robot: str = "ur3"
    record_infeasible: bool = False
    torch_threads: int = 1
    blas_threads: int = 1
    smoke: bool = False

    def __post_init__(self) -> None:
        for name, choices in (
            ("algo", ALGORITHMS),
            ("filter", FILTERS),
            ("action", ACTIONS),
            ("velocity_shield", VELOCITY_SHIELDS),
            ("vec_env", VEC_ENVS),
            ("buffer_action", BUFFER_ACTIONS),
            ("env", tuple(sorted(gpcbf_gym.ENV_IDS))),
        ):
            if getattr(self, name) not in choices:
                raise ValueError(f"{name} must be one of {choices}, got {getattr(self, name)!r}")
        if self.posterior is not None:
            if self.posterior not in POSTERIORS:
                raise ValueError(f"posterior must be one of {POSTERIORS}, got {self.posterior!r}")
            if self.filter != "gp":
                raise ValueError(f"posterior needs filter 'gp', got {self.filter!r}")
        for name in ("calibration_episodes", "save_every", "guide_steps", "guide_horizon"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
        if self.calibration_episodes > 0 and (self.filter != "gp" or self.uncertainty is not None):
            raise ValueError("calibration_episodes calibrates the gp filter's fitted model")
        for name in ("timesteps", "n_envs", "torch_threads", "blas_threads"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.buffer_action == "executed" and not (
            self.algo in OFF_POLICY and self.action == "velocity" and self.shielded
        ):
            raise ValueError(
                f"buffer_action 'executed' needs an off-policy algo {OFF_POLICY}, the velocity "
                "action and the velocity shield"
            )
        for name in (
            "shield_escape",
            "cost_penalty",
            "residual_scale",
            "residual_gate",
        ):
            nonnegative(name, getattr(self, name))
        if self.residual_gate > 0.0 and self.residual_scale == 0.0:
            raise ValueError("residual_gate > 0 needs residual_scale > 0 (the residual it gates)")
        if self.residual_scale > 0.0:
            if self.action != "velocity":
                raise ValueError(
                    f"residual_scale > 0 needs the velocity action, got {self.action!r}"
                )
            if self.guide_steps > 0 or self.buffer_action != "agent":
                raise ValueError(
                    "residual_scale > 0 does not combine with guide_steps or buffer_action "
                    "'executed' (their actions are joint commands, not residuals)"
                )
        if self.guide_horizon > 0 and self.guide_steps == 0:
            raise ValueError("guide_horizon > 0 needs guide_steps > 0 (the steps it shrinks over)")
        if self.guide_steps > 0:
            if self.algo not in OFF_POLICY or self.action != "velocity":
                raise ValueError(
                    f"guide_steps > 0 needs an off-policy algo {OFF_POLICY} and the velocity "
                    f"action, got {self.algo!r} and {self.action!r}"
                )
            if self.trained_agent is not None:
                raise ValueError("guide_steps > 0 guides a new agent, not a trained_agent")
        if self.save_replay_buffer and self.algo not in OFF_POLICY:
            raise ValueError(
                f"save_replay_buffer needs an off-policy algo {OFF_POLICY}, got {self.algo!r}"
            )
        if self.trained_agent is not None and Path(self.trained_agent).suffix != ".zip":
            raise ValueError(
                f"trained_agent must be a saved agent (.zip), got {self.trained_agent}"
            )
        if self.shield_escape > 0.0 and not (self.action != "torque" and self.shielded):
            raise ValueError(
                "shield_escape > 0 needs a velocity or tool action and the velocity shield"
            )
        if not isinstance(self.env_kwargs, Mapping):
            raise ValueError(f"env_kwargs must be a mapping, got {type(self.env_kwargs).__name__}")
        try:
            json.dumps(dict(self.env_kwargs))
        except TypeError as error:
            raise ValueError(f"env_kwargs must hold plain values: {error}") from error
        if self.robot not in ROBOTS:
            raise ValueError(f"robot must be one of {sorted(ROBOTS)}, got {self.robot!r}")
        if self.env_kwargs.get("robot", self.robot) != self.robot:
            raise ValueError(
                f"env_kwargs names robot {self.env_kwargs['robot']!r} and robot is "
                f"{self.robot!r}: give one"
            )
        self.filter_config()
        self.command_config()
        slowest = float(min(ROBOTS[self.robot].velocity_limits))
        if self.action != "torque" and self.max_speed > slowest:
            raise ValueError(
                f"max_speed must be at most {slowest:.3f} rad/s (the {self.robot}'s slowest "
                f"joint), got {self.max_speed}"
            )
        ToolVelocityConfig(max_tool_speed=self.tool_speed)  # checked for every action

    @property
    def shielded(self) -> bool:
        """Whether velocity commands pass the upper-level velocity CBF (``auto``: with a
        filter)."""
        if self.velocity_shield == "auto":
            return self.filter != "none"
        return self.velocity_shield == "on"

    def filter_config(self) -> FilterConfig:
        """The filter around the learner (joint-speed rows if asked)."""
        limits = ROBOTS[self.robot].velocity_limits
        speeds = tuple(float(v) for v in limits) if self.joint_speed_limits else None
        return FilterConfig(
            joint_speed_limits=speeds,
            online_window=self.online_window,
            screen=self.screen,
            screen_after_qp=self.screen_after_qp,
        )

    def command_config(self) -> VelocityCommandConfig | None:
        """How velocity commands become references (None for the torque interface)."""
        if self.action == "torque":
            return None
        return VelocityCommandConfig(
            max_speed=self.max_speed,
            action_repeat=self.action_repeat,
            shield_escape=self.shield_escape,
        )

    def residual_config(self) -> ResidualConfig | None:
        """The residual interface (None unless ``residual_scale > 0``)."""
        if self.residual_scale == 0.0:
            return None
        return ResidualConfig(scale=self.residual_scale, gate=self.residual_gate)

    def tool_config(self) -> ToolVelocityConfig | None:
        """How tool commands become joint commands (None unless ``action = "tool"``)."""
        if self.action != "tool":
            return None
        return ToolVelocityConfig(max_tool_speed=self.tool_speed)

    @classmethod
    def from_namespace(cls, args: argparse.Namespace) -> TrainConfig:
        """From parsed ``gpcbf-train`` options.

        Raises:
            ValueError: a value out of range, or an option the config does not know.
        """
        values = vars(args)
        unknown = set(values) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"TrainConfig has no field for options {sorted(unknown)}")
        return cls(**values)

    def as_dict(self) -> dict[str, Any]:
        """Plain values (JSON): every field."""
        out = dataclasses.asdict(self)
        out["out"] = str(self.out)
        out["uncertainty"] = None if self.uncertainty is None else str(self.uncertainty)
        out["trained_agent"] = None if self.trained_agent is None else str(self.trained_agent)
        out["env_kwargs"] = dict(self.env_kwargs)
        return out
