"""The ``gpcbf-train`` command line: its options in groups (scene, agent, action interface,
filter, GP, output) and :func:`config_from_argv`, which parses them into a
:class:`~gpcbf_gym.train_config.TrainConfig`. No work here: :func:`gpcbf_gym.train.train` runs a
config."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import gpcbf_gym
from gpcbf_gym.agents.sb3 import ACTIONS, ALGORITHMS, BUFFER_ACTIONS
from gpcbf_gym.agents.tool_velocity import ToolVelocityConfig
from gpcbf_gym.cli_errors import json_object
from gpcbf_gym.learning.anchored import POSTERIORS
from gpcbf_gym.robot.arms import ROBOTS
from gpcbf_gym.safety.config import FilterConfig
from gpcbf_gym.train_config import DEFAULT_ENV, FILTERS, VEC_ENVS, TrainConfig

DESCRIPTION = "Train PPO, SAC or TD3 on the Reach task, with or without the safety filter."


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface (every option with its unit and default)."""
    p = argparse.ArgumentParser(
        prog="gpcbf-train",
        description=DESCRIPTION,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    scene = p.add_argument_group("scene", "the environment and the arm")
    agent = p.add_argument_group("agent", "the stable-baselines3 learner and its budget")
    action = p.add_argument_group(
        "action interface", "what the agent commands, and the helpers around it"
    )
    safety = p.add_argument_group(
        "filter", "the safety filter around the learner (FilterConfig) and the shield"
    )
    gp = p.add_argument_group("GP", "the learned model behind --filter gp")
    output = p.add_argument_group("output", "where the agent and its logs go")
    agent.add_argument(
        "--algo", choices=ALGORITHMS, default="sac", help="stable-baselines3 algorithm"
    )
    safety.add_argument(
        "--filter",
        choices=FILTERS,
        default="none",
        help="safety filter around the learner (gp: fits a GP on baseline data first)",
    )
    scene.add_argument(
        "--env", default=DEFAULT_ENV, choices=sorted(gpcbf_gym.ENV_IDS), help="the environment"
    )
    scene.add_argument(
        "--robot",
        default="ur3",
        choices=sorted(ROBOTS),
        help="the arm (gpcbf_gym.robot.ROBOTS), passed to every env",
    )
    action.add_argument(
        "--action",
        choices=ACTIONS,
        default="velocity",
        help="what the agent commands: joint velocities tracked by the PID, tool velocities "
        "(resolved rate to joint velocities, then as velocity), or raw torques",
    )
    action.add_argument(
        "--action-repeat",
        type=int,
        default=10,
        help="control steps per agent command (velocity and tool interfaces)",
    )
    safety.add_argument(
        "--joint-speed-limits",
        action="store_true",
        help="add the filter's joint-speed rows at the UR3's limits (useful with --action torque)",
    )
    safety.add_argument(
        "--online-window",
        type=int,
        default=FilterConfig().online_window,
        help="affine GP: condition the filter's posterior on the last this many closed-loop "
        "samples, every other step (the learner's own data); 0: the fitted posterior alone",
    )
    action.add_argument(
        "--max-speed", type=float, default=1.0, help="joint speed of a velocity command 1, rad/s"
    )
    action.add_argument(
        "--tool-speed",
        type=float,
        default=ToolVelocityConfig().max_tool_speed,
        help="--action tool: tool speed of a tool command 1, m/s",
    )
    safety.add_argument(
        "--velocity-shield",
        choices=("auto", "on", "off"),
        default="auto",
        help="velocity interface: pass each command through the upper-level velocity CBF QP "
        "before the PID (the double level); auto: on when --filter is not none",
    )
    action.add_argument(
        "--buffer-action",
        choices=BUFFER_ACTIONS,
        default="agent",
        help="sac/td3: store the agent's own command in the replay buffer, or the command the "
        "velocity shield let through (info['executed_command'], the shielded-RL relabelling)",
    )
    safety.add_argument(
        "--shield-escape",
        type=float,
        default=0.0,
        help="the velocity shield's escape gain: within 3 cm of a sphere a command heading into "
        "it is turned along its surface before the shield's QP (no standstill on the near side "
        "of a goal behind it); 0: none",
    )
    safety.add_argument(
        "--cost-penalty",
        type=float,
        default=0.0,
        help="reward cost per control step inside an obstacle (info['cost']; the reward-shaping "
        "baseline of safe RL, for an unfiltered learner of the constrained task)",
    )
    action.add_argument(
        "--guide-steps",
        type=int,
        default=0,
        metavar="N",
        help="sac/td3, velocity action: a guided warm-up, the first N agent steps taken by the "
        "scripted straight-at-the-goal commander (through the same shield and filter) instead "
        "of the learner; its transitions stay in the replay buffer (0: none)",
    )
    action.add_argument(
        "--guide-horizon",
        type=int,
        default=0,
        metavar="H",
        help="with --guide-steps N: jump-start, the guide takes only the first ceil(H (1 - t/N)) "
        "agent steps of each episode at agent step t, the learner the rest (0: every step)",
    )
    action.add_argument(
        "--residual-scale",
        type=float,
        default=0.0,
        metavar="S",
        help="velocity action: the agent's action is a residual added to the scripted "
        "straight-at-the-goal commander's joint command, S command units per action unit "
        "(residual policy learning; 0.5 is a choice, not tuned; 0: the agent's own commands)",
    )
    action.add_argument(
        "--residual-gate",
        type=float,
        default=0.0,
        metavar="R",
        help="with --residual-scale: within R m of the goal the residual is scaled by the "
        "tool's distance to the goal over R, so the commander settles on the goal (0: no gate)",
    )
    agent.add_argument("--timesteps", type=int, default=100_000, help="agent steps to train")
    output.add_argument(
        "--save-every",
        type=int,
        default=0,
        metavar="N",
        help="also save the agent every N agent steps as model_<steps>_steps.zip in --out "
        "(loads like model.zip; 0: the final agent only)",
    )
    output.add_argument(
        "--save-replay-buffer",
        action="store_true",
        help="sac/td3: also save the replay buffer beside model.zip (replay_buffer.pkl) and each "
        "checkpoint (model_replay_buffer_<steps>_steps.pkl), to continue from them",
    )
    agent.add_argument(
        "--trained-agent",
        type=Path,
        default=None,
        metavar="ZIP",
        help="continue training this saved agent (model.zip or a checkpoint; same algo and "
        "action) for --timesteps more agent steps, with its saved replay buffer if any; "
        "--out must be another folder",
    )
    agent.add_argument(
        "--seed", type=int, default=0, help="seeds the agent, the envs and the GP data"
    )
    agent.add_argument("--n-envs", type=int, default=1, help="parallel environments")
    agent.add_argument(
        "--vec-env",
        choices=VEC_ENVS,
        default="auto",
        help="SB3 vector env: auto (SubprocVecEnv for several envs), dummy (one process; the gp "
        "filters' shared GP rows prefetched per step), subproc",
    )
    output.add_argument(
        "--out", type=Path, default=Path("runs/latest"), help="folder for the model and logs"
    )
    gp.add_argument(
        "--uncertainty", type=Path, default=None, help="reuse a saved GP model file (--filter gp)"
    )
    gp.add_argument(
        "--posterior",
        choices=POSTERIORS,
        default=None,
        help="affine GP: the exact posterior or the anchored one (never below it; "
        "gpcbf_gym.learning.anchored); default: the model's own (exact for a fit)",
    )
    gp.add_argument(
        "--calibration-episodes",
        type=int,
        default=0,
        help="gp filter fitted here: held-out baseline episodes on which its affine GP's "
        "variances are calibrated (split conformal, 95 %% for k_delta; 0: none)",
    )
    scene.add_argument(
        "--env-kwargs",
        type=json_object,
        default={},
        help='gym.make options as JSON, e.g. \'{"control_hz": 100, "physics_substeps": 5}\'',
    )
    safety.add_argument(
        "--screen",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the filter's screen: check the nominal torque first against rows from the GP "
        "prior's covariance (the exact posterior only where it does not pass; same torques, "
        "about half the filter's time for an exploring learner)",
    )
    safety.add_argument(
        "--screen-after-qp",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="with --screen: screen the control step after one the filter's QP changed too; "
        "--no-screen-after-qp goes to the exact posterior there, where the screen fails on "
        "nearly every step (interventions come in runs; FilterConfig.screen_after_qp)",
    )
    safety.add_argument(
        "--record-infeasible",
        action="store_true",
        help="write every infeasible filter step (state, torques, margins, diagnosed cause, GP "
        "stds) to infeasible_<env>.jsonl and its summary to run.json",
    )
    agent.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads")
    agent.add_argument(
        "--blas-threads", type=int, default=1, help="numpy BLAS threads (threadpoolctl)"
    )
    agent.add_argument("--smoke", action="store_true", help="tiny settings and 0.2 s episodes")
    return p


def config_from_argv(argv: Sequence[str]) -> TrainConfig:
    """The :class:`~gpcbf_gym.train_config.TrainConfig` of a ``gpcbf-train`` command line.

    Raises:
        ValueError: a value out of range.
    """
    return TrainConfig.from_namespace(build_parser().parse_args(list(argv)))
