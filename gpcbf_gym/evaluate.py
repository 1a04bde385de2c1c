"""``gpcbf-eval``: run Algorithm 1 end to end on a scenario and compare controllers.

For the chosen scenario it (1) collects model-error data with the CBF-planner + PID baseline
and fits the two GPs (or loads a saved model), (2) runs every controller for ``--episodes``
episodes (seeds 0..n-1), (3) writes ``results.json``, ``results.csv``, ``results.md`` (the table,
also printed), ``trajectories.npz`` and the paper's figures 4-7 as PNG into ``--out``.

Controllers: ``pid`` (baseline, unfiltered), ``nominal``, ``gp``, ``oracle`` (baseline + filter
in that mode) and ``agent:PATH[:MODE]`` (a saved SB3 agent, optionally filtered).

    gpcbf-eval                                     # the default Track scenario
    gpcbf-eval --smoke --out /tmp/smoke            # a short run for CI
    python -m gpcbf_gym.evaluate --env gpcbf_gym/UR3ObstacleReach-v0 --episodes 5
"""

from __future__ import annotations

import csv
import importlib.metadata
import json
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import gpcbf_gym
from gpcbf_gym.agents.baseline import PlannerPIDPolicy
from gpcbf_gym.agents.sb3 import load_controller
from gpcbf_gym.algorithm import iterate_uncertainty
from gpcbf_gym.cli_errors import USER_ERRORS, report_user_error
from gpcbf_gym.envs.arm_obstacle_env import ArmObstacleEnv
from gpcbf_gym.episode_metrics import aggregate, table_columns
from gpcbf_gym.eval_cli import parse_args
from gpcbf_gym.eval_config import (
    ControllerSpec,
    EvalConfig,
)
from gpcbf_gym.figures import plot_barriers, plot_closest_distance, plot_trajectories
from gpcbf_gym.learning.affine_gp import AffineGPFitConfig
from gpcbf_gym.learning.affine_uncertainty import (
    AffineGPUncertainty,
    fit_affine_uncertainty,
    with_posterior,
)
from gpcbf_gym.learning.calibration import calibrate_affine
from gpcbf_gym.learning.collection import CALIBRATION_EXCITATION, EXCITATION_PRESETS, collect
from gpcbf_gym.learning.dataset import UncertaintyDataset
from gpcbf_gym.learning.gp import GPFitConfig
from gpcbf_gym.learning.loading import load_uncertainty
from gpcbf_gym.learning.plots import plot_estimates
from gpcbf_gym.learning.uncertainty import LearnedUncertainty, fit_uncertainty
from gpcbf_gym.robot.nominal import model_uncertainty_along
from gpcbf_gym.rollout import Trajectory, rollout, summarise
from gpcbf_gym.safety.config import (
    FilterConfig,
)
from gpcbf_gym.safety.hocbf import model_rows
from gpcbf_gym.shapes import Obstacle, shape_dict
from gpcbf_gym.types import PolicyPredictor
from gpcbf_gym.wrappers.safety_filter import SafetyFilter, scene_points

TABLE_COLUMNS = table_columns()
"""``(key, title, format)`` of the comparison table (:mod:`gpcbf_gym.episode_metrics`)."""
PACKAGES = (
    "numpy",
    "torch",
    "gpytorch",
    "cvxpy",
    "gymnasium",
    "pybullet",
    "pin",
    "stable-baselines3",
    "example-robot-data",
)


def _uncertainty(config: EvalConfig, log: dict[str, Any]) -> LearnedUncertainty:
    if config.uncertainty is not None:
        log["uncertainty"] = {"loaded_from": str(config.uncertainty)}
        loaded: LearnedUncertainty = load_uncertainty(config.uncertainty)
        return loaded
    env = config.make_env()
    start = time.perf_counter()
    episodes = config.data_episodes()
    data = collect(
        env,
        PlannerPIDPolicy.from_env(env),
        episodes=episodes,
        excitation=EXCITATION_PRESETS["excited"],
        stride=10 if config.smoke else 5,
        seed=10_000 + config.seed,
        progress=True,
    )
    collect_s = time.perf_counter() - start
    fit, n_max, fit_iterations = _fitter(config)
    start = time.perf_counter()
    model = fit(data)
    log["uncertainty"] = {
        "model": config.gp_model,
        "data": "excited",
        "collect_episodes": episodes,
        "samples": len(data),
        "n_train": min(n_max, len(data)),
        "fit_iterations": fit_iterations,
        "collect_s": collect_s,
        "fit_s": time.perf_counter() - start,
    }
    if config.iterations > 0:
        start = time.perf_counter()
        model, data, history = iterate_uncertainty(
            config.make_env,
            data,
            model,
            fit,
            config.iterations,
            episodes=episodes,
            seed=20_000 + config.seed,
            config=config.filter_config(),
        )
        log["uncertainty"]["rounds"] = history
        log["uncertainty"]["rounds_s"] = time.perf_counter() - start
    if config.calibration_episodes > 0:
        model = _calibrated(model, env, config, log)
    env.close()
    return model


def _calibrated(
    model: LearnedUncertainty, env: gym.Env[Any, Any], config: EvalConfig, log: dict[str, Any]
) -> LearnedUncertainty:
    """``model`` calibrated on ``config.calibration_episodes`` held-out baseline episodes
    (:mod:`gpcbf_gym.learning.calibration`), recorded in ``log["uncertainty"]["calibration"]``."""
    if not isinstance(model, AffineGPUncertainty):
        raise ValueError("calibration needs the affine GP")
    start = time.perf_counter()
    held_out = collect(
        env,
        PlannerPIDPolicy.from_env(env),
        episodes=config.calibration_episodes,
        excitation=CALIBRATION_EXCITATION,
        stride=10 if config.smoke else 5,
        seed=30_000 + config.seed,
        progress=True,
    )
    calibrated, report = calibrate_affine(model, held_out)  # 95 %: k_delta = 2's
    log["uncertainty"]["calibration"] = {
        **report.as_dict(),
        "episodes": config.calibration_episodes,
        "calibration_s": time.perf_counter() - start,
    }
    return calibrated


def _with_posterior(
    model: LearnedUncertainty, config: EvalConfig, log: dict[str, Any]
) -> LearnedUncertainty:
    """``model`` with the posterior ``config.posterior`` asks for (affine GP only), recorded in
    ``log["uncertainty"]["posterior"]``.

    Raises:
        ValueError: a posterior asked for a model that has none (the interval GP).
    """
    model = with_posterior(model, config.posterior)
    if not isinstance(model, AffineGPUncertainty):
        return model
    log["uncertainty"]["posterior"] = model.posterior_kind
    if model.approximation is not None:
        log["uncertainty"]["anchored"] = model.approximation.as_dict()
    return model


def _fitter(
    config: EvalConfig,
) -> tuple[Callable[[UncertaintyDataset], LearnedUncertainty], int, int]:
    """The fit ``gp_model`` asks for, its training-set size and Adam steps."""
    if config.gp_model == "affine":
        defaults: Any = AffineGPFitConfig()
        n_max, steps = (60, 15) if config.smoke else (config.n_train, defaults.iterations)
        affine = AffineGPFitConfig(
            n_max=n_max,
            iterations=steps,
            seed=config.seed,
            gain_kernel=config.gain_kernel,
        )
        return (lambda d: fit_affine_uncertainty(d, affine, k_delta=config.k_delta)), n_max, steps
    n_max, steps = (60, 15) if config.smoke else (config.n_train, GPFitConfig().iterations)
    interval = GPFitConfig(n_max=n_max, iterations=steps, seed=config.seed)
    return (lambda d: fit_uncertainty(d, interval, k_delta=config.k_delta)), n_max, steps


def _policy(spec: ControllerSpec, env: gym.Env[Any, Any]) -> PolicyPredictor:
    if spec.policy == "baseline":
        return PlannerPIDPolicy.from_env(env)
    base: Any = env.unwrapped
    return load_controller(spec.policy, base.control_dt, points=scene_points(base), robot=base.arm)


def _coverage(
    model: LearnedUncertainty, env: ArmObstacleEnv, tr: Trajectory, config: FilterConfig
) -> dict[str, float]:
    """Two-sided 2-sigma coverage of ``Da`` and ``Delta`` per output, and what decides safety:
    how often the obstacle row's lower bound on ``grad_b Delta(x, u)`` holds (the unsafe
    side), with the filter's ``k_delta``."""
    truth_da, truth_delta, mu_a, sd_a, mu_d, sd_d = _estimates(model, env, tr)
    return {
        "Da_in_2std": float(np.mean(np.abs(truth_da - mu_a) <= 2 * sd_a)),
        "Delta_in_2std": float(np.mean(np.abs(truth_delta - mu_d) <= 2 * sd_d)),
        "row_lower_bound_holds": _row_coverage(env, tr, config),
    }


def _row_coverage(env: ArmObstacleEnv, tr: Trajectory, config: FilterConfig) -> float:
    """How often the bound the filter used on the obstacle row's error term (recorded per step,
    so a GP conditioned online is judged by the posterior it had then) held for the true model
    error at the state before the step and the torque applied."""
    if not np.any(np.isfinite(tr.error_lower)):
        return float("nan")  # an unfiltered run: no bound was used
    held = []
    for k in range(1, len(tr.t)):
        x, u = tr.x[k - 1], tr.u_safe[k]
        part = model_rows(
            x,
            env.nominal_model,
            list(env.obstacles),
            config.k1,
            config.k2,
            control_dt=env.control_dt,
            sampled_data=config.sampled_data,
            points=scene_points(env),
        )
        _, delta = model_uncertainty_along(env.true_model, env.nominal_model, x[None], u[None])
        held.append(part.A[0] @ delta[0] >= tr.error_lower[k] - 1e-9)
    return float(np.mean(held))


def _estimates(model: LearnedUncertainty, env: ArmObstacleEnv, tr: Trajectory) -> tuple[Any, ...]:
    truth_da, truth_delta = model_uncertainty_along(
        env.true_model, env.nominal_model, tr.x, tr.u_safe
    )
    return (truth_da, truth_delta, *model.predict_error(tr.x, tr.u_safe))


TIMING_KEYS = (
    "filter_ms_median",
    "filter_ms_p99",
    "filter_ms_max",
    "collect_s",
    "fit_s",
    "rounds_s",
    "wall_time_s",
)
"""Wall-clock values: ``--timings separate`` moves them to ``timings.json``."""


def split_timings(output: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(output without wall-clock values, those values)``, nested alike."""

    def split(value: Any) -> tuple[Any, Any]:
        if isinstance(value, dict):
            kept, moved = {}, {}
            for key, item in value.items():
                if key in TIMING_KEYS:
                    moved[key] = item
                    continue
                kept[key], inner = split(item)
                if inner not in ({}, [], None):
                    moved[key] = inner
            return kept, moved
        if isinstance(value, list):
            pairs = [split(item) for item in value]
            moved_items = [m for _, m in pairs]
            return [k for k, _ in pairs], moved_items if any(moved_items) else None
        return value, None

    kept, moved = split(output)
    return kept, moved


def markdown_table(results: dict[str, dict[str, Any]]) -> str:
    """The comparison table in markdown (the columns present in ``results``)."""
    first: dict[str, Any] = next(iter(results.values()), {})
    columns = [(k, title, fmt) for k, title, fmt in TABLE_COLUMNS if k in first]
    lines = [
        "| controller | " + " | ".join(title for _, title, _ in columns) + " |",
        "|---" * (len(columns) + 1) + "|",
    ]
    for name, row in results.items():
        cells = [
            "—" if isinstance(row[k], float) and np.isnan(row[k]) else fmt.format(row[k])
            for k, _, fmt in columns
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _versions() -> dict[str, str]:
    versions = {"gpcbf-gym": gpcbf_gym.__version__, "python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


@dataclass(frozen=True)
class EvalResult:
    """What an evaluation found (nothing written yet: :func:`write_results` does that).

    Attributes:
        config: the run.
        runs: every controller's trajectories, episode ``k`` seeded ``k``.
        model: the GP the ``gp`` controllers used (fitted or loaded), or None.
        output: the JSON record (``results.json``): scenario, per-controller aggregates
            (``controllers``) and per-episode metrics (``per_episode``), filter, GP fit and
            coverage, versions, machine, wall time, and the command that reproduces the run.
    """

    config: EvalConfig
    runs: dict[str, list[Trajectory]]
    model: LearnedUncertainty | None
    output: dict[str, Any]

    @property
    def controllers(self) -> dict[str, dict[str, Any]]:
        """Per controller, its metrics aggregated over the episodes (the table's rows)."""
        rows: dict[str, dict[str, Any]] = self.output["controllers"]
        return rows

    def table(self) -> str:
        """The comparison table in markdown."""
        return markdown_table(self.controllers)


def evaluate(config: EvalConfig) -> EvalResult:
    """Run the evaluation ``config`` describes (data, GP fit, every controller's episodes) and
    return what it found; writes nothing (see :func:`write_results`)."""
    started = time.perf_counter()
    specs = config.controller_specs
    filter_config = config.filter_config()
    log: dict[str, Any] = {}
    needs_gp = any(s.mode == "gp" for s in specs) or config.uncertainty is not None
    model = _with_posterior(_uncertainty(config, log), config, log) if needs_gp else None
    runs: dict[str, list[Trajectory]] = {}
    with tqdm(total=len(specs) * config.episodes, desc="evaluating") as bar:
        for spec in specs:
            runs[spec.name] = []
            for episode in range(config.episodes):
                env = config.make_env()
                policy = _policy(spec, env)
                if spec.mode is not None:
                    gp = model if spec.mode == "gp" else None
                    env = SafetyFilter(env, spec.mode, gp, filter_config)
                runs[spec.name].append(rollout(env, policy, seed=config.episode_seed + episode))
                env.close()
                bar.update()
    if model is not None:
        name = "gp" if "gp" in runs else next(iter(runs))
        env = config.make_env().unwrapped
        assert isinstance(env, ArmObstacleEnv)
        env.reset(seed=config.episode_seed)  # the first episode's scene (Reach draws it)
        coverage = _coverage(model, env, runs[name][0], filter_config)
        log.setdefault("uncertainty", {})["coverage_on_" + name] = coverage
        env.close()
    output = {
        "scenario": {
            **({"file": str(config.scenario)} if config.scenario is not None else {}),
            "env": config.env,
            **config.env_kwargs(),
            "episodes": config.episodes,
            "seed": config.seed,
            "smoke": config.smoke,
        },
        "controllers": {
            name: aggregate([summarise(tr) for tr in trs]) for name, trs in runs.items()
        },
        "per_episode": {name: [summarise(tr) for tr in trs] for name, trs in runs.items()},
        "filter": {
            "k1": filter_config.k1,
            "k2": filter_config.k2,
            "k_delta": filter_config.k_delta,
            "cost": filter_config.cost,
            "sampled_data": filter_config.sampled_data,
            "infeasible_action": filter_config.infeasible_action,
            "bound_centre": filter_config.bound_centre,
            "online_window": filter_config.online_window,
            "online_stride": filter_config.online_stride,
            "screen": filter_config.screen,
        },
        **log,
        "figures": [],  # the names write_results gives them
        "command": ["gpcbf-eval", *config.to_argv()],
        "versions": _versions(),
        "machine": {"cpus": _cpu_count(), "platform": platform.platform()},
        "wall_time_s": time.perf_counter() - started,
    }
    return EvalResult(config, runs, model, output)


def write_results(
    result: EvalResult, out: Path, timings: str = "inline", figures: bool = True
) -> dict[str, Any]:
    """Write ``result`` into folder ``out``: ``results.json``, ``results.csv``, ``results.md``,
    ``trajectories.npz``, the fitted GP (``uncertainty.npz``) and, with ``figures``, the paper's
    figures 4-7; ``timings="separate"`` moves wall-clock values to ``timings.json``. Returns
    the JSON written.

    Raises:
        ValueError: ``timings`` is neither ``"inline"`` nor ``"separate"``.
    """
    if timings not in ("inline", "separate"):
        raise ValueError(f"timings must be 'inline' or 'separate', got {timings!r}")
    out.mkdir(parents=True, exist_ok=True)
    output = dict(result.output)
    fitted = output.get("uncertainty", {})
    if result.model is not None and "loaded_from" not in fitted:
        result.model.save(out / "uncertainty.npz")
        output["uncertainty"] = {**fitted, "saved_to": str(out / "uncertainty.npz")}
    output["figures"] = _write_figures(result, out) if figures else []
    _write_tables(out, output, result.runs, timings)
    return output


def _cpu_count() -> int:
    import os

    return os.cpu_count() or 1


def _write_figures(result: EvalResult, out: Path) -> list[str]:
    env = result.config.make_env().unwrapped
    assert isinstance(env, ArmObstacleEnv)
    observation, _ = env.reset(seed=result.config.episode_seed)
    first = {name: trs[0] for name, trs in result.runs.items()}
    plan = PlannerPIDPolicy.from_env(env).plan_for(observation)
    written = []
    spheres = env.task.obstacles  # the figures draw the spheres (the tasks' obstacles)
    figure = plot_trajectories(first, spheres, plan.tool, plan.reference)
    figure.savefig(out / "fig4_trajectories.png", dpi=110)
    written.append("fig4_trajectories.png")
    points = scene_points(env)
    k1 = FilterConfig().k1
    figure = plot_barriers(first, env.nominal_model, spheres, k1, points)
    figure.savefig(out / "fig5_barrier.png", dpi=110)
    written.append("fig5_barrier.png")
    pairs = len(env.obstacles) * len(env.control_points)
    if pairs > 1:
        plot_closest_distance(first, pairs).savefig(out / "fig8_closest_distance.png", dpi=110)
        written.append("fig8_closest_distance.png")
    if result.model is not None:
        name = "gp" if "gp" in first else next(iter(first))
        tr = first[name]
        truth_da, truth_delta, mu_a, sd_a, mu_d, sd_d = _estimates(result.model, env, tr)
        joints = env.arm.joints
        plot_estimates(
            tr.t,
            mu_a,
            sd_a,
            truth_da,
            f"GP estimate of $D_a$ along the {name} run",
            "D_a",
            joints,
        ).savefig(out / "fig6_drift_estimates.png", dpi=110)
        plot_estimates(
            tr.t,
            mu_d,
            sd_d,
            truth_delta,
            rf"GP estimate of $\Delta(x, u)$ along the {name} run",
            r"\Delta",
            joints,
        ).savefig(out / "fig7_total_estimates.png", dpi=110)
        written += ["fig6_drift_estimates.png", "fig7_total_estimates.png"]
    env.close()
    return written


def _write_tables(
    out: Path, output: dict[str, Any], runs: dict[str, list[Trajectory]], timings: str
) -> None:
    if timings == "separate":
        output, moved = split_timings(output)
        (out / "timings.json").write_text(json.dumps(moved, indent=2, default=_json_default))
    (out / "results.json").write_text(json.dumps(output, indent=2, default=_json_default))
    first: dict[str, Any] = next(iter(output["controllers"].values()), {})
    keys = [k for k, _, _ in TABLE_COLUMNS if k in first] + ["episodes"]
    with (out / "results.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["controller", *keys])
        for name, row in output["controllers"].items():
            writer.writerow([name, *(row[k] for k in keys)])
    table = markdown_table(output["controllers"])
    (out / "results.md").write_text(table)
    arrays: dict[str, Any] = {
        f"{name}/{episode}/{field}": value
        for name, trs in runs.items()
        for episode, tr in enumerate(trs)
        for field, value in tr.as_arrays().items()
    }
    np.savez_compressed(out / "trajectories.npz", **arrays)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Obstacle):
        return shape_dict(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point."""
    try:
        args = parse_args(argv)
        result = evaluate(EvalConfig.from_namespace(args))
        output = write_results(result, args.out, args.timings)
    except USER_ERRORS as error:
        return report_user_error("gpcbf-eval", error)
    print()
    print(result.table())
    print(
        f"wrote {args.out}/results.json, results.csv, results.md, trajectories.npz, "
        f"{', '.join(output['figures'])} in {output['wall_time_s']:.1f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
