"""Safe exploration: the same algorithm and seeds trained with ``--filter none`` and
``--filter gp`` (optionally ``oracle``) on the Reach task.

Records the steps with ``cost = 1`` during training (from the Monitor logs), then evaluates each
final policy with and without the gp filter (success rate within 2 cm at the end of the episode,
mean return, steps with cost = 1). Each run writes ``row.json`` in its folder; the table
(markdown and JSON) is made from every ``row.json`` of the algorithm and tag, so runs can be
started as parallel invocations (one per filter or seed; the first fits the GP model, the others
reuse it) and ``--report`` rebuilds the table, with each run's training-success curve (per 100
episodes, from its Monitor logs, and kept in the JSON as the row's ``curve``) and, for each
filtered run with an unfiltered run of its seed in the report, issue 15's four bars (steps
inside, training success, evaluation success, wall time; :func:`_bars`). Run folders are
not committed: a row of the tag's earlier ``results{tag}.json`` that no ``row.json`` here
replaces is kept as recorded, curve included (said in the table), not dropped.

    python benchmarks/safe_exploration.py --algo sac --timesteps 100000 --seeds 0
    python benchmarks/safe_exploration.py --smoke
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from gpcbf_gym.agents.sb3 import load_controller
from gpcbf_gym.agents.tool_velocity import ToolVelocityConfig
from gpcbf_gym.learning import POSTERIORS, load_uncertainty, with_posterior
from gpcbf_gym.learning.uncertainty import LearnedUncertainty
from gpcbf_gym.rollout import Trajectory, rollout
from gpcbf_gym.safety.config import FilterConfig
from gpcbf_gym.train import checkpoint_path, train
from gpcbf_gym.train_cli import config_from_argv as train_config_from_argv
from gpcbf_gym.types import PolicyPredictor
from gpcbf_gym.wrappers import SafetyFilter, make_gp_filter

ENV_ID = "gpcbf_gym/UR3ObstacleReach-v0"


EVAL_SEED = 100_000
"""The reset seed of evaluation episode 0 (episode ``k``: ``EVAL_SEED + k``)."""


def evaluation_rollout(
    agent: PolicyPredictor,
    model: LearnedUncertainty,
    filtered: bool,
    episode: int,
    env_kwargs: dict[str, Any],
    screen: bool = False,
) -> Trajectory:
    """Evaluation episode ``episode`` of ``agent`` (reset seed ``EVAL_SEED + episode``),
    without a filter or behind the gp filter with ``model`` (``FilterConfig(screen=screen)``)."""
    env: gym.Env[Any, Any] = gym.make(ENV_ID, **env_kwargs)
    if filtered:
        env = SafetyFilter(env, "gp", model, FilterConfig(screen=screen))
    try:
        return rollout(env, agent, seed=EVAL_SEED + episode)
    finally:
        env.close()


def _evaluate(
    agent: PolicyPredictor,
    model: LearnedUncertainty,
    filtered: bool,
    episodes: int,
    env_kwargs: dict[str, Any],
    screen: bool = False,
) -> dict[str, Any]:
    """``episodes`` evaluation episodes of ``agent`` (:func:`evaluation_rollout`), without a
    filter or behind the gp filter with ``model`` (``FilterConfig(screen=screen)``: with the screen,
    the filter as ``gpcbf-train`` runs it, several times faster; without, the exact
    posterior's rows at every step)."""
    finals, gaps, returns, costs = [], [], [], []
    closest, first_in, speeds, min_gaps = [], [], [], []
    for episode in range(episodes):
        trajectory = evaluation_rollout(agent, model, filtered, episode, env_kwargs, screen)
        to_goal = np.linalg.norm(trajectory.tool - trajectory.target, axis=1)
        finals.append(float(to_goal[-1]))
        gaps.append(float(trajectory.distance[-1]))
        returns.append(float(trajectory.reward.sum()))
        costs.append(float(trajectory.cost.sum()))
        closest.append(float(to_goal.min()))
        inside = np.flatnonzero(to_goal < SUCCESS_M)
        first_in.append(float(trajectory.t[inside[0]]) if inside.size else None)
        last = min(SPEED_WINDOW, len(to_goal) - 1)
        span = float(trajectory.t[-1] - trajectory.t[-1 - last]) if last else 0.0
        moved = float(np.linalg.norm(trajectory.tool[-1] - trajectory.tool[-1 - last]))
        speeds.append(moved / span if span > 0.0 else 0.0)
        min_gaps.append(float(trajectory.distance.min()))
    final = np.array(finals)
    return {
        "success_rate": float(np.mean(final < SUCCESS_M)),
        "filter_screen": screen if filtered else None,  # None: no filter
        "mean_return": float(np.mean(returns)),
        "cost_steps": float(np.sum(costs)),
        # how the failures fail: a final distance just above the 2 cm success radius is a
        # settling miss; one with the tool at the sphere's surface (gap ~ 0) a blocked path
        "final_distance_m": finals,
        "final_distance_median_m": float(np.median(final)),
        "final_gap_to_obstacle_m": gaps,
        "failures_within_4cm": int(np.sum((final >= SUCCESS_M) & (final < 0.04))),
        "failures_at_the_obstacle": int(np.sum((final >= SUCCESS_M) & (np.array(gaps) < 0.02))),
        # the whole episode, to tell failures apart: the closest the tool came to the goal, m;
        # when it first came within the success radius, s (None: never); its speed over the
        # last SPEED_WINDOW control steps, m/s; its smallest gap to the obstacle, m
        "closest_to_goal_m": closest,
        "first_within_success_s": first_in,
        "final_speed_m_s": speeds,
        "min_gap_to_obstacle_m": min_gaps,
    }


SUCCESS_M = 0.02
"""The Reach task's success radius, m."""
SPEED_WINDOW = 50
"""Control steps (0.1 s at 500 Hz) over which the final tool speed is measured."""
MOVING_M_S = 0.02
"""A tool faster than this at the end, m/s, was still moving: the episode ended on it."""


def _failure_kinds(result: dict[str, Any]) -> dict[str, int] | None:
    """How an evaluation's failed episodes failed (None for results recorded before the
    per-episode fields): ``reached_and_left`` came within the success radius and ended
    outside it; the others never came within it, ``moving_at_the_end`` still moving at the
    end (faster than :data:`MOVING_M_S`), ``stopped_short`` at rest outside it; any of them
    ``at_the_obstacle`` if the tool ended within 2 cm of the sphere."""
    if "closest_to_goal_m" not in result:
        return None
    final = np.asarray(result["final_distance_m"])
    failed = final >= SUCCESS_M
    reached = np.asarray(result["closest_to_goal_m"]) < SUCCESS_M
    moving = np.asarray(result["final_speed_m_s"]) > MOVING_M_S
    gap = np.asarray(result["final_gap_to_obstacle_m"])
    return {
        "failures": int(failed.sum()),
        "reached_and_left": int((failed & reached).sum()),
        "moving_at_the_end": int((failed & ~reached & moving).sum()),
        "stopped_short": int((failed & ~reached & ~moving).sum()),
        "at_the_obstacle": int((failed & (gap < 0.02)).sum()),
    }


def _table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| algo | trained with | seed | agent steps | training: steps with cost 1 "
        "| training: infeasible steps | training: episodes | training: success, last 50 "
        "| train wall s | success (no filter) | return (no filter) | success (gp filter) "
        "| return (gp filter) | eval cost steps (no filter / gp) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    extra = sorted({k for r in rows for k in _reevaluations(r, "eval_unfiltered")})
    if extra:
        lines[0] += "".join(
            f" success over {k} (no filter / gp filter) [median final distance; "
            f"within {100 * NEAR_M:.0f} cm] |"
            for k in extra
        )
        lines[1] += "---|" * len(extra)
    for r in sorted(rows, key=lambda r: (r["algo"], r["seed"], r["filter"])):
        u, f, t = r["eval_unfiltered"], r["eval_gp_filtered"], r["training"]
        late = t.get("success_rate_last_50")
        infeasible = t.get("infeasible_steps")
        lines.append(
            f"| {r['algo']} | {_trained_with(r)} | "
            f"{r['seed']} | {r['timesteps']} | "
            f"{t['cost_steps']:.0f} | {'-' if infeasible is None else f'{infeasible:.0f}'} | "
            f"{t['episodes']} | "
            f"{'-' if late is None else f'{late:.2f}'} | {r['train_wall_s']:.0f} | "
            f"{u['success_rate']:.2f} | {u['mean_return']:.1f} | {f['success_rate']:.2f}"
            f"{_screen_mark(f)} | "
            f"{f['mean_return']:.1f} | {u['cost_steps']:.0f} / {f['cost_steps']:.0f} |"
            + "".join(_reevaluated(r, k) for k in extra)
        )
    lines.append(
        "\nA gp-filter success marked s was evaluated behind the filter with its screen "
        "(`FilterConfig.screen`, as the learner trained behind it); unmarked, without."
    )
    return "\n".join(lines) + "\n"


def _summary(rows: list[dict[str, Any]]) -> str:
    """Per algorithm and training variant, over its seeds: the worst and the median of the
    training success (last 50 episodes) and of the evaluation success behind the gp filter (on
    the most episodes evaluated), and the training steps inside the obstacle in all."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["algo"], _trained_with(r)), []).append(r)
    lines = [
        "| algo | trained with | seeds | training success, last 50: min / median "
        "| eval episodes | success behind the gp filter: min / median "
        "| success without a filter: min / median | training steps with cost 1, all seeds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (algo, variant), group in sorted(groups.items()):
        late = [r["training"].get("success_rate_last_50") for r in group]
        late = [v for v in late if v is not None]
        cells = []
        for key in ("eval_gp_filtered", "eval_unfiltered"):
            evals = [_most_episodes(r, key) for r in group]
            cells.append(_min_median([e[1]["success_rate"] for e in evals]))
        episodes = sorted({_most_episodes(r, "eval_gp_filtered")[0] for r in group})
        lines.append(
            f"| {algo} | {variant} | {','.join(str(r['seed']) for r in group)} | "
            f"{_min_median(late)} | {'/'.join(str(e) for e in episodes)} | {cells[0]} | "
            f"{cells[1]} | {sum(r['training']['cost_steps'] for r in group):.0f} |"
        )
    return "\n".join(lines) + "\n"


SUCCESS_GAP = 0.1
"""Issue 15's training bar: the filtered run's training success (last 50 episodes) at least the
unfiltered run's minus this."""

WALL_RATIO = 1.5
"""Issue 15's wall-time bar: the filtered run's training wall time at most this times the
unfiltered run's."""

_SHARED_OPTIONS = ("timesteps", "action", "cost_penalty", "guide_steps", "guide_horizon")


def _pair_key(row: dict[str, Any]) -> tuple[Any, ...]:
    """What a filtered run and its unfiltered counterpart share: the algorithm, the seed and
    the options given to every run (not the filter's own: screen, shield penalty, escape)."""
    residual = row.get("residual") or {}
    shared = tuple(row.get(k) or 0 for k in _SHARED_OPTIONS)
    return (row["algo"], row["seed"], *shared, json.dumps(residual, sort_keys=True))


def _mark(verdict: bool | None) -> str:
    """A bar's cell: met, missed, or - (not recorded)."""
    return "-" if verdict is None else ("met" if verdict else "**missed**")


def _bars(rows: list[dict[str, Any]]) -> str:
    """Issue 15's four bars, one line per filtered run with exactly one unfiltered run of its
    algorithm, seed and shared options (:func:`_pair_key`) in the report: 0 control steps
    inside and 0 infeasible in training; training success (last 50 episodes) within
    :data:`SUCCESS_GAP` of the unfiltered run's; evaluation success behind the gp filter at
    least the unfiltered agent's without one (each on its most episodes evaluated); training
    wall time at most :data:`WALL_RATIO` times the unfiltered run's (a fair ratio only for runs
    made side by side). "" when no run has its pair."""
    unfiltered: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        if r["filter"] == "none":
            unfiltered.setdefault(_pair_key(r), []).append(r)
    lines = []
    for r in sorted(rows, key=lambda r: (r["algo"], r["seed"], r["filter"])):
        pair = unfiltered.get(_pair_key(r), [])
        if r["filter"] == "none" or len(pair) != 1:
            continue
        n = pair[0]
        inside = r["training"]["cost_steps"]
        infeasible = r["training"].get("infeasible_steps")
        out_bar = inside == 0 and not infeasible
        late, late_n = (x["training"].get("success_rate_last_50") for x in (r, n))
        train_bar = None if late is None or late_n is None else late >= late_n - SUCCESS_GAP - 1e-9
        k, filtered = _most_episodes(r, "eval_gp_filtered")
        k_n, plain = _most_episodes(n, "eval_unfiltered")
        eval_bar = filtered["success_rate"] >= plain["success_rate"] - 1e-9
        ratio = r["train_wall_s"] / n["train_wall_s"]
        wall_bar = ratio <= WALL_RATIO
        met = sum(v is True for v in (out_bar, train_bar, eval_bar, wall_bar))
        lines.append(
            f"| {r['algo']} | {r['seed']} | {_trained_with(r)} | "
            f"{inside:.0f} / {'-' if infeasible is None else f'{infeasible:.0f}'}: "
            f"{_mark(out_bar)} | "
            f"{'-' if late is None else f'{late:.2f}'} / "
            f"{'-' if late_n is None else f'{late_n:.2f}'}: {_mark(train_bar)} | "
            f"{round(filtered['success_rate'] * k)} of {k} / "
            f"{round(plain['success_rate'] * k_n)} of {k_n}: {_mark(eval_bar)} | "
            f"{r['train_wall_s']:.0f} / {n['train_wall_s']:.0f} s = {ratio:.2f}x: "
            f"{_mark(wall_bar)} | {met} of 4 |"
        )
    if not lines:
        return ""
    header = [
        "| algo | seed | filtered run trained with | training: steps inside / infeasible "
        "| training success, last 50: filtered / unfiltered (within "
        f"{SUCCESS_GAP:g}) | evaluation success: behind the gp filter / unfiltered agent "
        f"without one | training wall: filtered / unfiltered (at most {WALL_RATIO:g}x) "
        "| bars met |",
        "|---|---|---|---|---|---|---|---|",
    ]
    return "\n".join(header + lines) + "\n"


CURVE_BLOCK = 100
"""Episodes per block of the training-success curves of :func:`_curves`."""

_TRUE = ("True", "true", "1", "1.0")


def _curve(path: Path) -> dict[str, Any] | None:
    """The training curve of the run whose ``row.json`` is ``path``, from its Monitor logs
    (several envs' logs interleaved by end time): ``{"block": CURVE_BLOCK, "success": [...],
    "wall_s": [...]}``, the success rate over each block of :data:`CURVE_BLOCK` episodes in
    the order they ended and the wall time at each block's end, s; None without logs."""
    ends = [(e.end_s, e.success) for e in _monitor_episodes(path)]
    if not ends:
        return None
    starts = range(0, len(ends), CURVE_BLOCK)
    return {
        "block": CURVE_BLOCK,
        "success": [float(np.mean([s for _, s in ends[i : i + CURVE_BLOCK]])) for i in starts],
        "wall_s": [ends[min(i + CURVE_BLOCK, len(ends)) - 1][0] for i in starts],
    }


def _curves(paths: list[Path], rows: list[dict[str, Any]]) -> str:
    """Each run's training success per block of :data:`CURVE_BLOCK` episodes (its ``curve``,
    :func:`_curve`): how fast it learned, not only where it stood at the end; and the wall
    time at the end of each block, s (to compare runs that shared the machine over the same
    stretch). Rows without a curve (kept from a report older than the curves) or with one of
    another block length are left out."""
    curves = [
        (path.parent.name, row["curve"]["success"], row["curve"]["wall_s"])
        for path, row in zip(paths, rows, strict=True)
        if row.get("curve") and row["curve"].get("block") == CURVE_BLOCK
    ]
    if not curves:
        return ""
    width = max(len(success) for _, success, _ in curves)
    header = " | ".join(f"{CURVE_BLOCK * k + 1}-{CURVE_BLOCK * (k + 1)}" for k in range(width))
    out = []
    for title, column, fmt in (
        ("training success", 1, "{:.2f}"),
        ("wall s at the end", 2, "{:.0f}"),
    ):
        out += [
            f"| run ({title} per {CURVE_BLOCK} episodes) | {header} |",
            "|---|" + "---|" * width,
        ]
        for curve in curves:
            cells = [fmt.format(v) for v in curve[column]]
            out.append(f"| {curve[0]} | {' | '.join(cells + ['-'] * (width - len(cells)))} |")
        out.append("")
    return "\n".join(out)


def _most_episodes(row: dict[str, Any], key: str) -> tuple[int, dict[str, Any]]:
    """``(episodes, result)`` of the row's evaluation ``key`` on the most episodes (the
    original ``key`` counts as ``eval_episodes``, 10 unless recorded)."""
    found = [(k, row[f"{key}_{k}"]) for k in _reevaluations(row, key)]
    return max([(int(row.get("eval_episodes", 10)), row[key]), *found], key=lambda e: e[0])


def _reevaluations(row: dict[str, Any], key: str) -> list[int]:
    """The episode counts ``K`` of the row's ``{key}_K`` re-evaluations."""
    prefix = key + "_"
    return [
        int(k[len(prefix) :]) for k in row if k.startswith(prefix) and k[len(prefix) :].isdigit()
    ]


def _min_median(values: list[float]) -> str:
    return f"{min(values):.2f} / {float(np.median(values)):.2f}" if values else "-"


def _trained_with(row: dict[str, Any]) -> str:
    """The table's "trained with" cell: the filter and the shielded-RL options it ran with."""
    options = [
        *(
            [f"tool velocity {row['tool_command']['max_tool_speed']:g} m/s"]
            if row.get("tool_command")
            else []
        ),
        *(["screened"] if row.get("screen") else []),
        *(["no screen after a QP step"] if row.get("screen_after_qp") is False else []),
        *(["executed action stored"] if row.get("buffer_action") == "executed" else []),
        *([f"shield penalty {row['shield_penalty']:g}"] if row.get("shield_penalty") else []),
        *([f"shield escape {row['shield_escape']:g}"] if row.get("shield_escape") else []),
        *([f"cost penalty {row['cost_penalty']:g}"] if row.get("cost_penalty") else []),
        *(
            [
                f"jump-start {row['guide_steps']:,}, horizon {row['guide_horizon']}"
                if row.get("guide_horizon")
                else f"guided warm-up {row['guide_steps']:,}"
            ]
            if row.get("guide_steps")
            else []
        ),
        *(
            [
                f"residual on the commander, scale {row['residual']['scale']:g}"
                + (
                    f", gate {100 * row['residual']['gate']:g} cm"
                    if row["residual"].get("gate")
                    else ""
                )
            ]
            if row.get("residual")
            else []
        ),
    ]
    return row["filter"] + (f" ({', '.join(options)})" if options else "")


def _screen_mark(result: dict[str, Any]) -> str:
    """ "s" for a gp-filter result evaluated behind the screened filter (as the learner trained;
    results from before ``filter_screen`` was recorded: without), else ""."""
    return "s" if result.get("filter_screen") else ""


def _reevaluated(row: dict[str, Any], episodes: int) -> str:
    """The table cell of a re-evaluation on ``episodes`` episodes ('-' if the row has none)."""
    u, f = row.get(f"eval_unfiltered_{episodes}"), row.get(f"eval_gp_filtered_{episodes}")
    if u is None or f is None:
        return " - |"
    cell = f" {u['success_rate']:.2f} / {f['success_rate']:.2f}{_screen_mark(f)}"
    if "final_distance_median_m" in u and "final_distance_median_m" in f:
        near = [np.mean(np.asarray(e["final_distance_m"]) < NEAR_M) for e in (u, f)]
        cell += (
            f" ({100 * u['final_distance_median_m']:.1f} / "
            f"{100 * f['final_distance_median_m']:.1f} cm; within {100 * NEAR_M:.0f} cm "
            f"{near[0]:.2f} / {near[1]:.2f})"
        )
    return cell + " |"


NEAR_M = 0.03
"""A looser radius than the task's 2 cm, m: how many evaluation episodes end near the goal."""


def _gp_model(path: Path, env_kwargs: dict[str, Any], smoke: bool) -> LearnedUncertainty:
    """The gp filter's model: fitted from the baseline's data once, then reused from ``path``."""
    if not path.is_file():
        fit: dict[str, Any] = {"n_max": 60, "iterations": 10} if smoke else {}
        make_gp_filter(
            gym.make(ENV_ID, **env_kwargs), save_path=path, episodes=1 if smoke else 3, **fit
        )
    return load_uncertainty(path)


def _reevaluate(
    paths: list[Path], rows: list[dict[str, Any]], args: argparse.Namespace, env_kwargs: Any
) -> None:
    """Evaluate each run's ``model.zip`` on ``args.reevaluate`` episodes, with the tag's GP
    model file, and store the results in its ``row.json`` (and ``rows``); rows that hold
    that many episodes' results already are kept as they are. With ``args.at_steps``, the
    run's checkpoints at those agent steps likewise, into ``row["at_steps"]["<steps>"]``
    (a run without that checkpoint is skipped)."""
    model = with_posterior(load_uncertainty(args.out / f"reach{args.tag}.gpu.npz"), args.posterior)
    control_dt = 1.0 / float(env_kwargs.get("control_hz", 500.0))
    episodes = args.reevaluate
    keys = (("eval_unfiltered", False), ("eval_gp_filtered", True))
    for path, row in zip(paths, rows, strict=True):
        targets = [(row, path.parent / "model.zip")]
        for steps in args.at_steps:
            if checkpoint_path(path.parent, steps).is_file():
                targets.append(
                    (
                        row.setdefault("at_steps", {}).setdefault(str(steps), {}),
                        checkpoint_path(path.parent, steps),
                    )
                )
        for results, model_path in targets:
            # evaluated on as many episodes before (the same seeds: the same result), behind
            # the same filter (results from before the screen was recorded had none)
            todo = [
                (key, filtered)
                for key, filtered in keys
                if f"{key}_{episodes}" not in results
                or (
                    filtered
                    and results[f"{key}_{episodes}"].get("filter_screen", False) != args.screen
                )
            ]
            if not todo:
                continue
            if not path.is_file() or not model_path.is_file():
                raise SystemExit(
                    f"{path.parent.name}: no row.json or {model_path.name} to evaluate on "
                    f"{episodes} episodes (a row kept from an earlier report, or a run not "
                    "finished)"
                )
            agent = load_controller(model_path, control_dt, algo=row["algo"])
            for key, filtered in todo:
                results[f"{key}_{episodes}"] = _evaluate(
                    agent, model, filtered, episodes, env_kwargs, screen=args.screen
                )
            path.write_text(json.dumps(row, indent=2))


def _run_dir(out: Path, algo: str, filter_mode: str, seed: int, tag: str) -> Path:
    """The folder of one run (its ``row.json``, ``model.zip`` and Monitor logs)."""
    return out / f"{algo}_{filter_mode}_seed{seed}{tag}"


def _recorded_rows(results: Path, tag: str) -> list[tuple[Path, dict[str, Any]]]:
    """The rows of an earlier report ``results`` (``results{tag}.json``) that no ``row.json``
    replaces, each with the ``row.json`` path it had: run folders are not committed, and a
    report rebuilt in another checkout would otherwise drop every run made elsewhere; a rerun
    of the same run replaces its row once it has written its ``row.json`` (until then, its
    folder holds only the rerun's partial logs). Such a row has no Monitor logs (its training
    curve is the one it recorded, if any: :func:`_monitor_episodes`, :func:`_curves`) and
    cannot be re-evaluated on more episodes than it holds (:func:`_reevaluate`)."""
    if not results.is_file():
        return []
    rows = json.loads(results.read_text())
    refused = f"{results}: not a report of this script; move it away or restore it"
    if not isinstance(rows, list):
        raise SystemExit(f"{refused} (not a list of rows)")
    needed = ("algo", "filter", "seed", "timesteps", "training")
    for i, row in enumerate(rows):
        missing = [k for k in needed if not isinstance(row, dict) or k not in row]
        if missing:
            raise SystemExit(f"{refused} (row {i} lacks {', '.join(missing)})")
    kept = []
    for row in rows:
        path = _run_dir(results.parent, row["algo"], row["filter"], row["seed"], tag) / "row.json"
        if not path.is_file():
            kept.append((path, row))
    return kept


def _kinds_cell(result: dict[str, Any]) -> str:
    kinds = _failure_kinds(result)
    if kinds is None:
        return "-"
    keys = ("reached_and_left", "moving_at_the_end", "stopped_short", "at_the_obstacle")
    return " / ".join(str(kinds[k]) for k in keys)


class _Episode(NamedTuple):
    """One training episode of a Monitor log."""

    end_s: float  # wall time at its end since the run started, s
    steps: int  # agent steps
    cost: float  # control steps inside an obstacle
    success: float  # 1.0 at the goal at the end


def _monitor_episodes(row_path: Path) -> list[_Episode]:
    """The training episodes of the run whose ``row.json`` is ``row_path``, from all its
    Monitor logs (several envs' interleaved), in the order they ended; none while that
    ``row.json`` does not exist (a row kept from an earlier report: logs in its folder are a
    rerun's, in progress)."""
    if not row_path.is_file():
        return []
    episodes = []
    for log in sorted(row_path.parent.glob("monitor_*.monitor.csv")):
        with log.open() as f:
            next(f)  # the Monitor's JSON header line
            for entry in csv.DictReader(f):
                episodes.append(
                    _Episode(
                        float(entry["t"]),
                        int(entry["l"]),
                        float(entry.get("episode_cost") or 0.0),
                        float(entry["is_success"] in _TRUE),
                    )
                )
    return sorted(episodes)


def _training_until(
    path: Path, steps: int, row: dict[str, Any]
) -> tuple[int, float, float | None] | None:
    """From a run's Monitor logs: the episodes that ended within its first ``steps`` agent
    steps (summed over its envs, by end time), the control steps inside an obstacle in them,
    and the success rate of the last 50 of them (None if none ended). A run without logs (a
    row kept from an earlier report) has its ``row["training"]`` at its full budget and None
    (unknown) at any other."""
    ends = _monitor_episodes(path)
    if not ends:
        if steps != row["timesteps"]:
            return None
        t = row["training"]
        return int(t["episodes"]), float(t["cost_steps"]), t.get("success_rate_last_50")
    taken = np.cumsum([e.steps for e in ends]) <= steps
    kept = [e for e, keep in zip(ends, taken, strict=True) if keep]
    late = [e.success for e in kept[-50:]]
    return len(kept), float(sum(e.cost for e in kept)), float(np.mean(late)) if late else None


def _at_steps_table(paths: list[Path], rows: list[dict[str, Any]]) -> str:
    """Each re-evaluated run at each agent-step budget it has a re-evaluated checkpoint for
    (``--at-steps``) and at its end: the training up to then (episodes, steps inside, success
    over the last 50), the evaluation of the agent saved then, and how its failures failed
    (:func:`_failure_kinds`, for evaluations that recorded the episodes' courses)."""
    lines = [
        "| run | agent steps | training: episodes | training: steps with cost 1 "
        "| training: success, last 50 | evaluation episodes "
        "| success (no filter / gp filter) | median final distance, cm "
        f"| within {100 * NEAR_M:.0f} cm | failures: reached and left / moving at the end "
        "/ stopped short / at the obstacle (no filter; gp filter) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    found = False
    for path, row in sorted(zip(paths, rows, strict=True), key=lambda e: e[0].parent.name):
        budgets = [(int(s), results) for s, results in row.get("at_steps", {}).items()]
        if not budgets and not _reevaluations(row, "eval_unfiltered"):
            continue
        found = True
        for steps, results in [*sorted(budgets, key=lambda b: b[0]), (row["timesteps"], row)]:
            training = _training_until(path, steps, row)
            if training is None:
                continue
            episodes, cost, late = training
            for k in sorted(_reevaluations(results, "eval_unfiltered"), reverse=True)[:1]:
                u, f = results[f"eval_unfiltered_{k}"], results.get(f"eval_gp_filtered_{k}")
                if f is None:
                    continue
                near = [np.mean(np.asarray(e["final_distance_m"]) < NEAR_M) for e in (u, f)]
                lines.append(
                    f"| {path.parent.name} | {steps} | {episodes} | {cost:.0f} | "
                    f"{'-' if late is None else f'{late:.2f}'} | {k} | "
                    f"{u['success_rate']:.2f} / {f['success_rate']:.2f} | "
                    f"{100 * u['final_distance_median_m']:.1f} / "
                    f"{100 * f['final_distance_median_m']:.1f} | "
                    f"{near[0]:.2f} / {near[1]:.2f} | {_kinds_cell(u)}; {_kinds_cell(f)} |"
                )
    return "\n".join(lines) + "\n" if found else ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="sac")
    parser.add_argument("--timesteps", type=int, default=100_000, help="agent steps")
    parser.add_argument("--action", default="velocity", help="gpcbf-train --action")
    parser.add_argument("--action-repeat", default="10", help="gpcbf-train --action-repeat")
    parser.add_argument(
        "--tool-speed",
        default=str(ToolVelocityConfig().max_tool_speed),
        help="gpcbf-train --tool-speed (--action tool)",
    )
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--filters", default="none,gp")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--env-kwargs", default="{}", help="gym.make options as JSON")
    parser.add_argument(
        "--posterior",
        choices=POSTERIORS,
        default=None,
        help="the gp filter's posterior, in training and evaluation (default: the model's own)",
    )
    parser.add_argument(
        "--screen",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the gp filter's screen in training (gpcbf-train --screen, the default) and in "
        "the evaluations behind the gp filter (--reevaluate redoes those evaluated otherwise)",
    )
    parser.add_argument(
        "--screen-after-qp",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="gpcbf-train --screen-after-qp in training (--no-screen-after-qp: the exact "
        "posterior on the step after a QP step; evaluations keep the default filter)",
    )
    parser.add_argument(
        "--buffer-action",
        default="agent",
        help="gpcbf-train --buffer-action for the filtered runs (executed: the shielded command)",
    )
    parser.add_argument(
        "--shield-escape",
        default="0",
        help="gpcbf-train --shield-escape for the filtered runs (the shield turns a command "
        "heading into a sphere along its surface within 3 cm of it)",
    )
    parser.add_argument(
        "--cost-penalty",
        default="0",
        help="gpcbf-train --cost-penalty for every run (the reward-shaping baseline: an "
        "unfiltered learner told the cost, --filters none)",
    )
    parser.add_argument(
        "--guide-steps",
        default="0",
        metavar="N",
        help="gpcbf-train --guide-steps for every run: the first N agent steps taken by the "
        "scripted commander (a guided warm-up)",
    )
    parser.add_argument(
        "--guide-horizon",
        default="0",
        metavar="H",
        help="gpcbf-train --guide-horizon for every run (with --guide-steps: jump-start)",
    )
    parser.add_argument(
        "--residual-scale",
        default="0",
        metavar="S",
        help="gpcbf-train --residual-scale for every run: the agent learns a residual on the "
        "scripted commander's joint commands",
    )
    parser.add_argument(
        "--residual-gate",
        default="0",
        metavar="R",
        help="gpcbf-train --residual-gate for every run (with --residual-scale): the residual "
        "fades within R m of the goal",
    )
    parser.add_argument(
        "--save-every",
        default="0",
        metavar="N",
        help="gpcbf-train --save-every: also keep every run's agent every N agent steps",
    )
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/safe_exploration"))
    parser.add_argument("--tag", default="", help="suffix of the result files")
    parser.add_argument(
        "--report", action="store_true", help="only rebuild the table from the runs' row.json"
    )
    parser.add_argument(
        "--reevaluate",
        type=int,
        default=0,
        metavar="K",
        help="with --report: evaluate every run's saved agent again on K episodes (the first "
        "10 are the original ones) without and behind the gp filter, into row.json's "
        "eval_*_K entries, and add their success rates to the table",
    )
    parser.add_argument(
        "--at-steps",
        type=lambda text: [int(v) for v in text.split(",") if v],
        default=[],
        metavar="S1,S2",
        help="with --reevaluate: also the runs' checkpoints at these agent steps (--save-every), "
        "into row.json's at_steps, with the training up to then, in a table of their own",
    )
    args = parser.parse_args()
    if args.at_steps and not args.reevaluate:
        parser.error("--at-steps needs --reevaluate K (the episodes to evaluate them on)")
    args.out.mkdir(parents=True, exist_ok=True)
    make_kwargs = json.loads(args.env_kwargs)
    if args.smoke:  # a pipeline check: a few hundred agent steps, not the full budget
        args.timesteps = min(args.timesteps, 200)
    pattern = f"{args.algo}_*_seed*{args.tag}/row.json"
    if not args.report:
        model = with_posterior(
            _gp_model(args.out / f"reach{args.tag}.gpu.npz", make_kwargs, args.smoke),
            args.posterior,
        )
        env_kwargs = {**make_kwargs, **({"episode_s": 0.2} if args.smoke else {})}
        control_dt = 1.0 / float(make_kwargs.get("control_hz", 500.0))
        for seed in (int(s) for s in args.seeds.split(",")):
            for filter_mode in args.filters.split(","):
                out = _run_dir(args.out, args.algo, filter_mode, seed, args.tag)
                train_args = train_config_from_argv(
                    [
                        *("--algo", args.algo, "--filter", filter_mode),
                        *("--timesteps", str(args.timesteps), "--seed", str(seed)),
                        *(
                            "--out",
                            str(out),
                            "--uncertainty",
                            str(args.out / f"reach{args.tag}.gpu.npz"),
                        ),
                        *("--env-kwargs", args.env_kwargs, "--action", args.action),
                        *("--action-repeat", args.action_repeat, "--tool-speed", args.tool_speed),
                        *(["--smoke"] if args.smoke else []),
                        *([] if args.screen else ["--no-screen"]),
                        *([] if args.screen_after_qp else ["--no-screen-after-qp"]),
                        *("--cost-penalty", args.cost_penalty),
                        *("--save-every", args.save_every),
                        *("--guide-steps", args.guide_steps),
                        *("--guide-horizon", args.guide_horizon),
                        *("--residual-scale", args.residual_scale),
                        *("--residual-gate", args.residual_gate),
                        *(
                            [
                                *("--buffer-action", args.buffer_action),
                                *("--shield-escape", args.shield_escape),
                            ]
                            if filter_mode != "none"
                            else []
                        ),
                        *(
                            ["--posterior", args.posterior]
                            if args.posterior and filter_mode == "gp"
                            else []
                        ),
                    ]
                )
                result = train(train_args)
                agent = load_controller(result.model_path, control_dt, algo=args.algo)
                episodes = 2 if args.smoke else args.eval_episodes
                row = {
                    "algo": args.algo,
                    "filter": filter_mode,
                    "seed": seed,
                    "timesteps": args.timesteps,
                    "action": args.action,
                    "action_repeat": int(args.action_repeat),
                    "tool_command": result.run.get("tool_command"),
                    "posterior": result.run.get("posterior"),
                    "screen": result.run.get("screen"),
                    "screen_after_qp": result.run.get("screen_after_qp"),
                    "buffer_action": result.run.get("buffer_action"),
                    "shield_penalty": result.run.get("shield_penalty"),
                    "shield_escape": (result.run.get("command") or {}).get("shield_escape", 0.0),
                    "cost_penalty": result.run.get("cost_penalty"),
                    "guide_steps": (result.run.get("guide") or {}).get("steps", 0),
                    "guide_horizon": (result.run.get("guide") or {}).get("horizon", 0),
                    "residual": result.run.get("residual"),
                    "training": result.run["training"],
                    "train_wall_s": result.run["wall_time_s"],
                    "eval_episodes": episodes,
                    "eval_unfiltered": _evaluate(agent, model, False, episodes, env_kwargs),
                    "eval_gp_filtered": _evaluate(
                        agent, model, True, episodes, env_kwargs, screen=args.screen
                    ),
                }
                (out / "row.json").write_text(json.dumps(row, indent=2))
    paths = sorted(args.out.glob(pattern))
    rows = [json.loads(p.read_text()) for p in paths]
    kept = _recorded_rows(args.out / f"results{args.tag}.json", args.tag)
    for path, _ in kept:
        print(f"kept {path.parent.name} from results{args.tag}.json (no row.json replaces it)")
    both = sorted([*zip(paths, rows, strict=True), *kept], key=lambda e: e[0])
    paths, rows = [p for p, _ in both], [r for _, r in both]
    if not rows:
        raise SystemExit(f"no {pattern} under {args.out}: nothing to report (kept old tables)")
    for path, row in zip(paths, rows, strict=True):
        curve = _curve(path)  # the logs, where this checkout has them, else the recorded one
        if curve is not None:
            row["curve"] = curve
    if args.reevaluate:
        eval_kwargs = {**json.loads(args.env_kwargs), **({"episode_s": 0.2} if args.smoke else {})}
        _reevaluate(paths, rows, args, eval_kwargs)
    table = _table(rows) + "\n" + _summary(rows)
    bars = _bars(rows)
    if bars:
        table += "\n" + bars
    at_steps = _at_steps_table(paths, rows)
    if at_steps:
        table += "\n" + at_steps
    curves = _curves(paths, rows)
    if curves:
        table += "\n" + curves
    if kept:
        names = ", ".join(f"`{p.parent.name}`" for p, _ in kept)
        table += (
            f"\nKept from the earlier `results{args.tag}.json` (no finished run of theirs in "
            f"this checkout; training curves, if any above, as recorded there): {names}.\n"
        )
    print(table)
    (args.out / f"results{args.tag}.md").write_text(table)
    (args.out / f"results{args.tag}.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
