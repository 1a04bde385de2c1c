"""The filter behind a joint-velocity agent, without training: straight-at-the-goal commands.

A :class:`~gpcbf_gym.agents.ResolvedRateCommander` (joint-velocity commands at 50 Hz that drive
the tool straight at the goal, through the sphere when it is in the way) runs through the
velocity-command interface (PID at 500 Hz) on Reach episodes, unfiltered and behind each filter
mode; the gp model is fitted from 3 baseline Reach episodes, as ``gpcbf-train --filter gp`` does.
Prints a markdown table and writes JSON.

    python benchmarks/commanded_reach.py [--episodes 20] [--smoke]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from gpcbf_gym.agents import ResolvedRateCommander, VelocityCommandConfig, VelocityCommandPolicy
from gpcbf_gym.learning.uncertainty import LearnedUncertainty
from gpcbf_gym.rollout import rollout, summarise
from gpcbf_gym.wrappers import SafetyFilter, make_gp_filter

ENV_ID = "gpcbf_gym/UR3ObstacleReach-v0"
MODES = ("none", "nominal", "gp", "oracle")


def _run(
    mode: str, model: LearnedUncertainty, episodes: int, env_kwargs: dict[str, Any]
) -> dict[str, Any]:
    policy = VelocityCommandPolicy(ResolvedRateCommander(), VelocityCommandConfig(), 0.002)
    summaries, successes = [], []
    for seed in tqdm(range(episodes), desc=mode, leave=False):
        env: gym.Env[Any, Any] = gym.make(ENV_ID, **env_kwargs)
        if mode != "none":
            env = SafetyFilter(env, mode, model if mode == "gp" else None)
        trajectory = rollout(env, policy, seed=seed)
        summaries.append(summarise(trajectory))
        successes.append(bool(np.linalg.norm(trajectory.tool[-1] - trajectory.target[-1]) < 0.02))
        env.close()
    ms = [s["filter_ms_median"] for s in summaries if np.isfinite(s["filter_ms_median"])]
    return {
        "mode": mode,
        "episodes": episodes,
        "cost_steps": int(sum(s["violation_steps"] for s in summaries)),
        "episodes_entered": int(sum(s["violation_steps"] > 0 for s in summaries)),
        "min_distance_mm": 1e3 * min(s["min_distance_m"] for s in summaries),
        "success_rate": float(np.mean(successes)),
        "infeasible_steps": int(sum(s["infeasible_steps"] for s in summaries)),
        "filter_ms_median": float(np.median(ms)) if ms else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/commanded_reach.json"))
    args = parser.parse_args()
    episodes = 2 if args.smoke else args.episodes
    env_kwargs = {"episode_s": 0.4} if args.smoke else {}
    fit: dict[str, Any] = {"n_max": 60, "iterations": 10} if args.smoke else {}
    filtered = make_gp_filter(gym.make(ENV_ID), episodes=1 if args.smoke else 3, **fit)
    model = cast(LearnedUncertainty, filtered.filter.uncertainty)  # the gp mode's model
    rows = [_run(mode, model, episodes, env_kwargs) for mode in tqdm(MODES, desc="modes")]
    lines = [
        "| filter | episodes | steps with cost 1 | episodes entered | min distance (mm) "
        "| success | infeasible steps | filter ms (median) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ms = "-" if r["filter_ms_median"] is None else f"{r['filter_ms_median']:.2f}"
        lines.append(
            f"| {r['mode']} | {r['episodes']} | {r['cost_steps']} | {r['episodes_entered']} | "
            f"{r['min_distance_mm']:.1f} | {r['success_rate']:.2f} | {r['infeasible_steps']} | "
            f"{ms} |"
        )
    print("\n".join(lines))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
