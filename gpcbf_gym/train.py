"""``gpcbf-train``: train PPO, SAC or TD3 on the Reach task, with or without the safety filter.

    gpcbf-train --algo sac --filter gp --timesteps 100000 --out runs/sac_gp
    gpcbf-train --algo ppo --filter none --smoke --out /tmp/ppo
    gpcbf-train --algo sac --action torque --filter gp --joint-speed-limits --out runs/torque

``--filter gp`` fits the GP uncertainty model from the baseline's data first (or loads
``--uncertainty PATH``). By default (``--action velocity``) the agent commands joint velocities
every ``--action-repeat`` control steps and the PID turns them into the torques the filter
guards: every training env is ``Monitor(JointVelocityAction(RecordSafetyStats(SafetyFilter(env))))``
(``--action torque`` drops the ``JointVelocityAction``; ``--action tool`` adds a
``ToolVelocityAction`` outside it, the agent commanding the tool's velocity), so
``monitor.csv`` has each episode's cost, interventions and infeasible control steps and its
success. ``--timesteps`` counts agent steps. The run writes ``model.zip``, ``run.json`` (what
was run: algo, filter, action interface, seed, timesteps, hyperparameters, versions, training
cost), with ``--save-every N`` the agent every ``N`` agent steps as ``model_<steps>_steps.zip``
beside them (each loads as ``model.zip`` does, reading the same ``run.json``) and, if
TensorBoard is installed, TensorBoard logs.

A run can go on from where another stopped (rl-zoo's ``--trained-agent``): ``--trained-agent
RUN/model_100000_steps.zip --timesteps 50000 --out RUN2`` trains that agent 50k agent steps more
(checkpoints and ``total_timesteps`` count on from 100k), with the replay buffer the first run
saved beside it (``--save-replay-buffer``) or, without one, an empty buffer, and behind the gp
filter with the first run's GP model file (:func:`uncertainty_file`). The envs restart
from ``--seed``'s first scenario, so a continued run is not the single longer run it extends.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import gpcbf_gym
from gpcbf_gym.agents.hyperparams import HYPERPARAMS, SMOKE_OVERRIDES
from gpcbf_gym.agents.residual import ResidualConfig
from gpcbf_gym.agents.resolved_rate import ResolvedRateCommander
from gpcbf_gym.agents.sb3 import (
    OFF_POLICY,
    algorithm_class,
    run_record,
)
from gpcbf_gym.agents.tool_velocity import ToolVelocityConfig
from gpcbf_gym.agents.velocity_command import VelocityCommandConfig
from gpcbf_gym.cli_errors import USER_ERRORS, report_user_error
from gpcbf_gym.learning.affine_uncertainty import with_posterior
from gpcbf_gym.learning.loading import load_uncertainty
from gpcbf_gym.learning.uncertainty import LearnedUncertainty
from gpcbf_gym.robot.model import RobotModel
from gpcbf_gym.safety.config import FilterConfig
from gpcbf_gym.train_cli import build_parser
from gpcbf_gym.train_config import TrainConfig
from gpcbf_gym.wrappers.cost_penalty import CostPenalty
from gpcbf_gym.wrappers.episode_stats import SAFETY_KEYWORDS, RecordSafetyStats
from gpcbf_gym.wrappers.infeasible_log import RecordInfeasible, summarise_infeasible
from gpcbf_gym.wrappers.joint_velocity import JointVelocityAction
from gpcbf_gym.wrappers.residual_action import ResidualAction
from gpcbf_gym.wrappers.safety_filter import SafetyFilter, make_gp_filter
from gpcbf_gym.wrappers.tool_velocity import ToolVelocityAction


@dataclass(frozen=True)
class TrainResult:
    """Where a training run wrote its outputs, and its training-time safety numbers."""

    model_path: Path
    run: dict[str, Any]


def _uncertainty(args: TrainConfig, path: Path | None) -> LearnedUncertainty | None:
    """The gp filter's model (loaded from ``path``, :func:`uncertainty_file`, or fitted), with
    the posterior ``args.posterior``."""
    model = _fitted_or_loaded(args, path)
    return None if model is None else with_posterior(model, args.posterior)


FITTED_UNCERTAINTY = "uncertainty.npz"
"""Where a run that fits its gp filter's model saves it, in its folder."""


def uncertainty_file(args: TrainConfig) -> Path | None:
    """The GP model file the run's gp filter loads: ``args.uncertainty``, else, continuing a
    run that trained behind the gp filter (``trained_agent``), that run's file (the one it was
    given, or the one it fitted and saved in its folder); None: fit one here.

    Raises:
        FileNotFoundError: the continued run's model file is gone.
    """
    if args.filter != "gp" or args.uncertainty is not None:
        return args.uncertainty
    if args.trained_agent is None:
        return None
    agent = Path(args.trained_agent)
    record = run_record(agent)
    if record.get("filter") != "gp":
        return None
    given = record.get("config", {}).get("uncertainty")
    path = Path(given) if given else agent.parent / FITTED_UNCERTAINTY
    if not path.is_file():
        raise FileNotFoundError(
            f"the GP model file of the run {agent} continues is gone ({path}); pass --uncertainty"
        )
    return path


def _fitted_or_loaded(args: TrainConfig, path: Path | None) -> LearnedUncertainty | None:
    if args.filter != "gp":
        return None
    if path is not None:
        loaded: LearnedUncertainty = load_uncertainty(path)
        return loaded
    fit: dict[str, Any] = {"n_max": 60, "iterations": 10} if args.smoke else {}
    filtered = make_gp_filter(
        gym.make(args.env, **_robot_kwargs(args)),  # the scenario the filter will guard
        save_path=args.out / FITTED_UNCERTAINTY,
        episodes=1 if args.smoke else 3,
        calibration_episodes=args.calibration_episodes,
        **fit,
    )
    model: LearnedUncertainty = filtered.filter.uncertainty  # type: ignore[assignment]
    return model


def make_env_fn(
    env_id: str,
    filter_mode: str,
    uncertainty: LearnedUncertainty | None,
    monitor_path: Path | None,
    env_kwargs: dict[str, Any],
    command: VelocityCommandConfig | None = None,
    filter_config: FilterConfig | None = None,
    velocity_shield: bool | None = None,
    infeasible_path: Path | None = None,
    shield_penalty: float = 0.0,
    tool: ToolVelocityConfig | None = None,
    cost_penalty: float = 0.0,
    residual: ResidualConfig | None = None,
) -> Callable[[], gym.Env[Any, Any]]:
    """A picklable-enough factory for SB3's vec envs: env -> filter -> stats -> [cost
    penalty per control step, if ``cost_penalty > 0``] -> [velocity commands, if ``command`` is
    given] -> [tool commands, if ``tool`` is given; residual commands, if ``residual`` is] ->
    Monitor."""
    if (tool is not None or residual is not None) and command is None:
        raise ValueError("tool or residual commands need the velocity command interface")
    if tool is not None and residual is not None:
        raise ValueError("tool and residual commands do not combine")
    from stable_baselines3.common.monitor import Monitor

    def make() -> gym.Env[Any, Any]:
        env: gym.Env[Any, Any] = gym.make(env_id, **env_kwargs)
        if filter_mode != "none":
            model = uncertainty if filter_mode == "gp" else None
            env = SafetyFilter(env, filter_mode, model, filter_config)
            if infeasible_path is not None:
                env = RecordInfeasible(env, infeasible_path)
        env = RecordSafetyStats(env)
        if cost_penalty > 0.0:
            env = CostPenalty(env, cost_penalty)
        if command is not None:
            env = JointVelocityAction(env, command, velocity_shield, shield_penalty)
        if tool is not None:
            env = ToolVelocityAction(env, tool)
        if residual is not None:
            env = ResidualAction(env, residual)
        filename = str(monitor_path) if monitor_path is not None else None
        return Monitor(env, filename=filename, info_keywords=(*SAFETY_KEYWORDS, "is_success"))

    return make


def _robot_kwargs(args: TrainConfig) -> dict[str, Any]:
    """``args.env_kwargs`` with the arm (``robot``, for any but the UR3)."""
    return {**args.env_kwargs, **({"robot": args.robot} if args.robot != "ur3" else {})}


def _env_kwargs(args: TrainConfig) -> dict[str, Any]:
    """``gym.make`` keywords of the run's envs (0.2 s episodes with ``smoke``)."""
    return {**_robot_kwargs(args), **({"episode_s": 0.2} if args.smoke else {})}


def training_env_fn(
    args: TrainConfig,
    uncertainty: LearnedUncertainty | None,
    monitor_path: Path | None = None,
    infeasible_path: Path | None = None,
) -> Callable[[], gym.Env[Any, Any]]:
    """The factory of one of ``args``'s training envs (:func:`make_env_fn` with the run's
    scenario, filter, velocity commands and double level), e.g. to time or replay what a
    learner meets outside :func:`train`."""
    return make_env_fn(
        args.env,
        args.filter,
        uncertainty,
        monitor_path,
        _env_kwargs(args),
        args.command_config(),
        args.filter_config(),
        args.shielded,
        infeasible_path,
        0.0,  # no penalty on the shield's corrections (gpcbf-train --shield-penalty: removed)
        args.tool_config(),
        args.cost_penalty,
        args.residual_config(),
    )


def _algorithm_kwargs(algo: str, smoke: bool, action_dim: int) -> dict[str, Any]:
    kwargs = {**HYPERPARAMS[algo], **(SMOKE_OVERRIDES[algo] if smoke else {})}
    noise_std = kwargs.pop("action_noise_std", None)
    if noise_std is not None:
        from stable_baselines3.common.noise import NormalActionNoise

        kwargs["action_noise"] = NormalActionNoise(
            np.zeros(action_dim), noise_std * np.ones(action_dim)
        )
    return kwargs


def train(args: TrainConfig) -> TrainResult:
    """Train as ``args`` describes; write ``model.zip`` and ``run.json``.

    Runs with ``args.torch_threads`` torch threads and ``args.blas_threads`` BLAS threads
    (numpy's, which the filter uses); the BLAS limit is also exported to the environment so
    that ``SubprocVecEnv`` workers start with it.
    """
    from threadpoolctl import threadpool_limits

    command = args.command_config()
    # Small SB3 networks gain nothing from more torch threads, and torch's OpenMP threads fight
    # the filter's BLAS threads (1368ca3:benchmarks/torch_threads.py: 2 threads doubled both the SAC
    # update and the filtered step on 2 cores); numpy's default of a BLAS thread per core in
    # each process oversubscribes the cores when two runs share them.
    torch.set_num_threads(args.torch_threads)
    os.environ["OPENBLAS_NUM_THREADS"] = os.environ["OMP_NUM_THREADS"] = str(args.blas_threads)
    with threadpool_limits(limits=args.blas_threads, user_api="blas"):
        return _train(args, command)


def _infeasible_report(args: TrainConfig) -> dict[str, Any]:
    """:func:`~gpcbf_gym.wrappers.summarise_infeasible` over every training env's file."""
    reports = [summarise_infeasible(args.out / f"infeasible_{i}.jsonl") for i in range(args.n_envs)]
    causes: dict[str, int] = {}
    for report in reports:
        for cause, count in report["causes"].items():
            causes[cause] = causes.get(cause, 0) + count
    return {
        "records": sum(r["records"] for r in reports),
        "episodes": sum(r["episodes"] for r in reports),
        "causes": causes,
        "files": [f"infeasible_{i}.jsonl" for i in range(args.n_envs)],
    }


def _infeasible_path(args: TrainConfig, index: int) -> Path | None:
    """``--record-infeasible``: one JSON-lines file per training env (a fresh file per run)."""
    if not args.record_infeasible or args.filter == "none":
        return None
    path = args.out / f"infeasible_{index}.jsonl"
    path.unlink(missing_ok=True)
    return path


def _train(args: TrainConfig, command: VelocityCommandConfig | None) -> TrainResult:
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    _refuse_own_folder(args)
    args.out.mkdir(parents=True, exist_ok=True)
    # a run folder is written afresh: every checkpoint in it belongs to this run's run.json
    for stale in _saved_files(args.out):
        stale.unlink()
    started = time.perf_counter()
    model_file = uncertainty_file(args)
    uncertainty = _uncertainty(args, model_file)
    fns = [
        training_env_fn(args, uncertainty, args.out / f"monitor_{i}", _infeasible_path(args, i))
        for i in range(args.n_envs)
    ]
    if args.vec_env == "subproc" or (args.vec_env == "auto" and args.n_envs > 1):
        vec_env: Any = SubprocVecEnv(fns)
    else:
        vec_env = DummyVecEnv(fns)
        if args.filter == "gp" and args.n_envs > 1:
            from gpcbf_gym.wrappers.vec_prefetch import VecPrefetchPosterior

            vec_env = VecPrefetchPosterior(vec_env)
    vec_env.seed(args.seed)
    tensorboard = str(args.out / "tb") if importlib.util.find_spec("tensorboard") else None
    if args.trained_agent is None:
        model = algorithm_class(args.algo, args.buffer_action, guided=args.guide_steps > 0)(
            "MlpPolicy",
            vec_env,
            seed=args.seed,
            verbose=0,
            device="cpu",
            tensorboard_log=tensorboard,
            **_algorithm_kwargs(args.algo, args.smoke, int(np.prod(vec_env.action_space.shape))),
        )
        if args.guide_steps > 0:
            guide = ResolvedRateCommander(robot=RobotModel(args.robot))
            model.set_guide(guide, args.guide_steps, args.guide_horizon)
        continued = None
    else:
        model, continued = _continued_agent(args, vec_env, tensorboard)
    model.learn(
        total_timesteps=args.timesteps,
        progress_bar=not args.smoke,
        callback=_checkpoint_callback(args),
        reset_num_timesteps=continued is None,
    )
    model_path = args.out / "model.zip"
    model.save(model_path)
    if args.save_replay_buffer:
        model.save_replay_buffer(args.out / REPLAY_BUFFER)
    episodes = _monitor_rows(args.out)
    vec_env.close()
    run = {
        "config": args.as_dict(),
        "algo": args.algo,
        "filter": args.filter,
        "env": args.env,
        "env_kwargs": _env_kwargs(args),
        "action": args.action,
        "joint_speed_limits": args.joint_speed_limits,
        "online_window": args.online_window if args.filter == "gp" else None,
        "posterior": getattr(uncertainty, "posterior_kind", None),
        "uncertainty_file": None if model_file is None else str(model_file),
        "screen": (args.screen and bool(getattr(uncertainty, "screens", False)))
        if args.filter == "gp"
        else None,  # whether the filter's screen ran (the exact posterior's only)
        "screen_after_qp": args.screen_after_qp if args.filter == "gp" else None,
        "command": command.as_dict() if command is not None else None,
        "tool_command": None if (tool := args.tool_config()) is None else tool.as_dict(),
        "residual": None if (residual := args.residual_config()) is None else residual.as_dict(),
        "velocity_shield": args.shielded if command is not None else False,
        "buffer_action": args.buffer_action,
        "cost_penalty": args.cost_penalty,
        "guide": _guide_record(model),
        "seed": args.seed,
        "timesteps": args.timesteps,
        "total_timesteps": int(model.num_timesteps),
        "continued_from": continued,
        "checkpoints": _checkpoints(args.out),
        "replay_buffers": _replay_buffers(args.out),
        "n_envs": args.n_envs,
        "torch_threads": args.torch_threads,
        "blas_threads": args.blas_threads,
        "smoke": args.smoke,
        "hyperparameters": _algorithm_kwargs_for_json(args),
        "training": {
            "episodes": len(episodes),
            "cost_steps": float(sum(e.get("episode_cost", 0.0) for e in episodes)),
            "interventions": float(sum(e.get("episode_interventions", 0.0) for e in episodes)),
            "infeasible_steps": float(sum(e.get("episode_infeasible", 0.0) for e in episodes)),
            "screened_steps": float(sum(e.get("episode_screened", 0.0) for e in episodes)),
            "success_rate_last_50": _last_success_rate(episodes, 50),
            **(
                {"infeasible_report": _infeasible_report(args)}
                if args.record_infeasible and args.filter != "none"
                else {}
            ),
        },
        "wall_time_s": time.perf_counter() - started,
        "versions": _versions(),
    }
    (args.out / "run.json").write_text(json.dumps(run, indent=2))
    return TrainResult(model_path, run)


CHECKPOINT_PREFIX = "model"
"""Checkpoints are ``<prefix>_<steps>_steps.zip`` (SB3's ``CheckpointCallback`` naming)."""


def _guide_record(model: Any) -> dict[str, Any] | None:
    """run.json's ``guide``: the guided warm-up's guide and its agent steps (None: none)."""
    guide = getattr(model, "guide", None)
    if guide is None:
        return None
    return {
        "policy": type(guide).__name__,
        "gain": getattr(guide, "gain", None),
        "steps": model.guide_steps,
        "horizon": model.guide_horizon,
    }


def checkpoint_path(out: Path, timesteps: int) -> Path:
    """Where a run in ``out`` saved its agent after ``timesteps`` agent steps."""
    return out / f"{CHECKPOINT_PREFIX}_{timesteps}_steps.zip"


_CHECKPOINT_NAME = re.compile(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip")
"""A checkpoint's file name; group 1 is its agent steps."""


def _checkpoints(out: Path) -> list[dict[str, Any]]:
    """The run's checkpoints by agent steps: ``[{"timesteps": n, "path": file name}]``."""
    names = (_CHECKPOINT_NAME.fullmatch(p.name) for p in out.iterdir())
    found = [{"timesteps": int(m[1]), "path": m[0]} for m in names if m]
    return sorted(found, key=lambda c: c["timesteps"])


REPLAY_BUFFER = "replay_buffer.pkl"
"""The final replay buffer's file in a run folder (``--save-replay-buffer``)."""


def replay_buffer_path(agent: Path) -> Path:
    """Where ``--save-replay-buffer`` put the replay buffer of the saved agent ``agent``:
    ``replay_buffer.pkl`` for ``model.zip``, ``model_replay_buffer_<steps>_steps.pkl`` for a
    checkpoint (SB3's ``CheckpointCallback`` naming)."""
    match = _CHECKPOINT_NAME.fullmatch(agent.name)
    if match is None:
        return agent.parent / REPLAY_BUFFER
    return agent.parent / f"{CHECKPOINT_PREFIX}_replay_buffer_{match[1]}_steps.pkl"


def _replay_buffers(out: Path) -> list[str]:
    """The replay buffer files a run saved in ``out``, by name."""
    pattern = rf"({CHECKPOINT_PREFIX}_replay_buffer_\d+_steps|replay_buffer)\.pkl"
    return sorted(p.name for p in out.iterdir() if re.fullmatch(pattern, p.name))


def _saved_files(out: Path) -> list[Path]:
    """The checkpoints and replay buffers an earlier run left in ``out`` (a folder)."""
    return [out / c["path"] for c in _checkpoints(out)] + [out / n for n in _replay_buffers(out)]


def _refuse_own_folder(args: TrainConfig) -> None:
    """A continued run writes a new folder: its own would delete the agent it starts from and
    overwrite the first run's logs."""
    if args.trained_agent is None:
        return
    agent = Path(args.trained_agent)
    if not agent.is_file():
        raise FileNotFoundError(f"no saved agent at {agent} (--trained-agent)")
    if agent.resolve().parent == args.out.resolve():
        raise ValueError(
            f"--out {args.out} holds the agent it continues ({agent.name}); give another folder"
        )


def _continued_agent(
    args: TrainConfig, vec_env: Any, tensorboard: str | None
) -> tuple[Any, dict[str, Any]]:
    """``--trained-agent``: the saved agent on the run's envs, with its replay buffer if one was
    saved beside it, and what ``run.json`` records of where it started.

    Raises:
        ValueError: the saved agent is of another algorithm or action interface (its
            ``run.json`` says so, residual or not included, or SB3 refuses the envs' spaces).
    """
    agent = Path(args.trained_agent)  # type: ignore[arg-type]
    record = run_record(agent)
    for key, value in (("algo", args.algo), ("action", args.action)):
        if key in record and record[key] != value:
            raise ValueError(
                f"--trained-agent {agent} was trained with {key} {record[key]!r}, not {value!r}"
            )
    residual = None if (config := args.residual_config()) is None else config.as_dict()
    if record and record.get("residual") != residual:
        raise ValueError(
            f"--trained-agent {agent} was trained with residual {record.get('residual')!r}, "
            f"not {residual!r} (--residual-scale, --residual-gate)"
        )
    try:
        model = algorithm_class(args.algo, args.buffer_action).load(
            agent, env=vec_env, device="cpu", tensorboard_log=tensorboard
        )
    except (KeyError, ValueError, TypeError, RuntimeError) as error:
        raise ValueError(f"--trained-agent {agent} cannot continue here: {error}") from error
    model.set_random_seed(args.seed)
    buffer = replay_buffer_path(agent)
    loaded = args.algo in OFF_POLICY and buffer.is_file()
    if loaded:
        model.load_replay_buffer(buffer)
    continued = {
        "agent": str(agent),
        "timesteps": int(model.num_timesteps),
        "replay_buffer": str(buffer) if loaded else None,
        "replay_buffer_transitions": int(model.replay_buffer.size()) if loaded else 0,
    }
    return model, continued


def _checkpoint_callback(args: TrainConfig) -> Any:
    """``--save-every``: SB3's ``CheckpointCallback`` into the run folder (None without it).

    The callback counts vector-env steps, so with ``n_envs`` envs it saves every
    ``save_every // n_envs`` of them (at most ``n_envs - 1`` agent steps early).
    """
    if args.save_every == 0:
        return None
    from stable_baselines3.common.callbacks import CheckpointCallback

    return CheckpointCallback(
        save_freq=max(args.save_every // args.n_envs, 1),
        save_path=str(args.out),
        name_prefix=CHECKPOINT_PREFIX,
        save_replay_buffer=args.save_replay_buffer,
    )


def _algorithm_kwargs_for_json(args: TrainConfig) -> dict[str, Any]:
    return {**HYPERPARAMS[args.algo], **(SMOKE_OVERRIDES[args.algo] if args.smoke else {})}


def _last_success_rate(episodes: list[dict[str, float]], count: int) -> float | None:
    """Success rate of the last ``count`` training episodes (by end time), None if none ran."""
    last = sorted(episodes, key=lambda e: e["t"])[-count:]
    return float(np.mean([e.get("is_success", 0.0) for e in last])) if last else None


def _number(text: str) -> float:
    booleans = {"True": 1.0, "False": 0.0}
    return booleans[text] if text in booleans else float(text)


def _monitor_rows(out: Path) -> list[dict[str, float]]:
    import csv

    rows = []
    for path in sorted(out.glob("monitor_*.monitor.csv")):
        with path.open() as handle:
            next(handle)  # the JSON header line
            rows += [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(handle)]
    return rows


def _versions() -> dict[str, str]:
    import importlib.metadata

    names = ("stable-baselines3", "torch", "gymnasium", "numpy")
    return {"gpcbf-gym": gpcbf_gym.__version__, **{n: importlib.metadata.version(n) for n in names}}


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point."""
    args = build_parser().parse_args(argv)
    try:
        result = train(TrainConfig.from_namespace(args))
    except USER_ERRORS as error:
        return report_user_error("gpcbf-train", error)
    training = result.run["training"]
    print(
        f"wrote {result.model_path}; training: {training['episodes']} episodes, "
        f"{training['cost_steps']:.0f} steps with cost 1, "
        f"{training['interventions']:.0f} interventions"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
