"""Why a trained agent misses the goal behind the gp filter: its evaluation episodes without
and with the filter, side by side.

For each ``--run NAME:K1,K2,...``: the run folder ``NAME`` of ``benchmarks/safe_exploration.py``
(its ``model.zip``, loaded as the evaluation loads it) and its evaluation episodes ``K`` (reset
seed ``100000 + K``: ``safe_exploration.evaluation_rollout``), one rollout without a filter and
one behind the gp filter (its screen unless ``--no-screen``; the tag's GP model file), as
``safe_exploration.py`` evaluates: the final distance to the goal, the smallest gap to the
sphere (negative: inside), the gap at the end, and the control steps at which the filter
changed the agent's torque, in the whole episode and in its last second. A filter that held the
tool off the goal would change torques at the end; one whose detour around the sphere left the
agent settling elsewhere changes them only on the way. Prints a table and writes JSON
(``benchmarks/results/evaluation_misses.json``).

    python benchmarks/evaluation_misses.py --run sac_none_seed1_residual:4,13,29,41,47 \
        --run sac_gp_seed1_residual:2,22,28,30,44 --run sac_gp_seed0_residual:9,20,22,35
    python benchmarks/evaluation_misses.py --smoke
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from safe_exploration import SUCCESS_M, _gp_model, evaluation_rollout
from tqdm.auto import tqdm

from gpcbf_gym.agents import ResolvedRateCommander
from gpcbf_gym.agents.sb3 import load_controller
from gpcbf_gym.agents.velocity_command import VelocityCommandConfig, VelocityCommandPolicy
from gpcbf_gym.types import PolicyPredictor

RESULTS = Path(__file__).parent / "results"
LAST_S = 1.0
"""The end of the episode in which the filter's changes are counted apart, s."""
CHANGED_NM = 1e-6
"""A torque changed by more than this (2-norm, N m) counts as changed."""


def _episode(
    agent: PolicyPredictor,
    model: Any,
    filtered: bool,
    episode: int,
    env_kwargs: dict[str, Any],
    screen: bool,
) -> dict[str, Any]:
    trajectory = evaluation_rollout(agent, model, filtered, episode, env_kwargs, screen)
    to_goal = np.linalg.norm(trajectory.tool - trajectory.target, axis=1)
    change = np.linalg.norm(
        np.asarray(trajectory.u_safe) - np.asarray(trajectory.u_nominal), axis=1
    )
    changed = change > CHANGED_NM
    late = np.asarray(trajectory.t) > trajectory.t[-1] - LAST_S
    return {
        "final_distance_m": float(to_goal[-1]),
        "success": bool(to_goal[-1] < SUCCESS_M),
        "min_gap_m": float(np.min(trajectory.distance)),
        "final_gap_m": float(trajectory.distance[-1]),
        "changed_steps": int(changed.sum()),
        "changed_steps_last_s": int((changed & late).sum()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--run",
        action="append",
        default=[],
        metavar="NAME:K1,K2",
        help="a run folder and its evaluation episodes (repeat for more runs)",
    )
    parser.add_argument("--tag", default="_residual", help="safe_exploration.py tag (GP file)")
    parser.add_argument("--results", type=Path, default=RESULTS / "safe_exploration")
    parser.add_argument("--algo", default="sac")
    parser.add_argument(
        "--screen",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the gp filter's screen (safe_exploration.py --screen, as it evaluates)",
    )
    parser.add_argument("--smoke", action="store_true", help="the commander, 0.2 s, no JSON")
    args = parser.parse_args()
    env_kwargs: dict[str, Any] = {"episode_s": 0.2} if args.smoke else {}
    gp_file = "reach_smoke.gpu.npz" if args.smoke else f"reach{args.tag}.gpu.npz"
    model = _gp_model(args.results / gp_file, env_kwargs, args.smoke)
    runs = args.run or ["sac_none_seed1_residual:4,13,29,41,47"]
    rows = []
    for entry in runs:
        run, _, listed = entry.partition(":")
        if not listed:
            parser.error(f"--run {entry!r}: give NAME:K1,K2,... (the episodes to replay)")
        episodes = [int(e) for e in listed.split(",")]
        agent: PolicyPredictor
        if args.smoke:  # no trained model needed: the scripted commander as the agent
            agent = VelocityCommandPolicy(ResolvedRateCommander(), VelocityCommandConfig(), 0.002)
        else:
            agent = load_controller(args.results / run / "model.zip", 0.002, algo=args.algo)
        for episode in tqdm(episodes, desc=run):
            rows.append(
                {
                    "run": run,
                    "episode": episode,
                    "no_filter": _episode(agent, model, False, episode, env_kwargs, args.screen),
                    "gp_filter": _episode(agent, model, True, episode, env_kwargs, args.screen),
                }
            )
    print(
        "| run | episode | final distance, cm (no filter / gp filter) | smallest gap, cm "
        "(no filter / gp filter) | gap at the end, cm (gp filter) | torque changed: steps "
        f"(in the last {LAST_S:g} s) |"
    )
    print("|---|---|---|---|---|---|")
    for row in rows:
        u, f = row["no_filter"], row["gp_filter"]
        print(
            f"| {row['run']} | {row['episode']} | {100 * u['final_distance_m']:.2f} / "
            f"{100 * f['final_distance_m']:.2f} | {100 * u['min_gap_m']:.1f} / "
            f"{100 * f['min_gap_m']:.1f} | {100 * f['final_gap_m']:.1f} | "
            f"{f['changed_steps']} ({f['changed_steps_last_s']}) |"
        )
    if args.smoke:
        return
    out = RESULTS / "evaluation_misses.json"
    out.write_text(json.dumps(rows, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
