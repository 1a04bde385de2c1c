"""The residual interface's base on its own: what a residual learner starts from.

Two measurements (``docs/safe_exploration.md``, "A residual on the scripted commander"):

1. **Exploration noise**: the ``ResolvedRateCommander`` under uniform random residuals at each
   ``--scales`` entry (the residual env, no filter; a scale of 0 is the commander alone),
   success and control steps inside over ``--noise-episodes`` episodes (reset seeds 0, 1, ...).
2. **The commander as an evaluated agent**: on the evaluation episodes of
   ``benchmarks/safe_exploration.py`` (reset seeds 100000, ...) through its ``_evaluate``,
   without a filter (no velocity shield, as an unfiltered agent runs) and behind the gp filter
   with the tag's GP model file (with the shield; the filter's screen unless ``--no-screen``,
   as the learners trained and are evaluated), over ``--episodes`` episodes (each episode's
   final distance to the goal kept in the JSON, to compare misses with an agent's).

With ``--shield-escape K`` the shield behind the filter turns commands heading into the sphere
along its surface (``VelocityCommandConfig.shield_escape``; the JSON then goes to
``residual_base_escape.json``).

    python benchmarks/residual_base.py --tag _residual
    python benchmarks/residual_base.py --tag _gated --shield-escape 1
    python benchmarks/residual_base.py --smoke
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from safe_exploration import ENV_ID, _evaluate, _gp_model
from tqdm.auto import tqdm

from gpcbf_gym.agents import ResidualConfig, ResolvedRateCommander
from gpcbf_gym.agents.velocity_command import VelocityCommandConfig, VelocityCommandPolicy
from gpcbf_gym.wrappers import JointVelocityAction, RecordSafetyStats, ResidualAction

RESULTS = Path(__file__).parent / "results"


def _noisy(scale: float, episodes: int, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The commander under uniform random residuals of ``scale`` (0: none), no filter."""
    env = ResidualAction(
        JointVelocityAction(RecordSafetyStats(gym.make(ENV_ID, **env_kwargs))),
        ResidualConfig(scale=scale if scale > 0.0 else 1.0),  # scale 0: zero residuals
    )
    rng = np.random.default_rng(0)
    successes, inside = 0, 0
    for episode in tqdm(range(episodes), desc=f"scale {scale:g}", leave=False):
        env.reset(seed=episode)
        done = False
        while not done:
            residual = rng.uniform(-1.0, 1.0, 6) if scale > 0.0 else np.zeros(6)
            _, _, terminated, truncated, info = env.step(residual)
            inside += info["cost_steps"]
            done = terminated or truncated
        successes += bool(info["is_success"])
    env.close()
    return {
        "scale": scale,
        "episodes": episodes,
        "success_rate": successes / episodes,
        "cost_steps": inside,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", default="0,0.25,0.5,1", help="residual scales, comma-separated")
    parser.add_argument("--noise-episodes", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=50, help="evaluation episodes")
    parser.add_argument("--tag", default="_residual", help="safe_exploration.py tag (GP file)")
    parser.add_argument("--results", type=Path, default=RESULTS / "safe_exploration")
    parser.add_argument(
        "--screen",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the gp filter's screen in the evaluation behind it (safe_exploration.py --screen)",
    )
    parser.add_argument(
        "--shield-escape",
        type=float,
        default=0.0,
        help="the shield's escape gain behind the filter (VelocityCommandConfig.shield_escape)",
    )
    parser.add_argument("--smoke", action="store_true", help="2 episodes of 0.2 s, no JSON")
    args = parser.parse_args()
    env_kwargs: dict[str, Any] = {"episode_s": 0.2} if args.smoke else {}
    noise_episodes, episodes = (2, 2) if args.smoke else (args.noise_episodes, args.episodes)
    scales = [float(s) for s in args.scales.split(",")]
    noise = [_noisy(s, noise_episodes, env_kwargs) for s in tqdm(scales, desc="noise")]
    # a smoke run fits (or reuses) a tiny model of its own, never the tag's file
    gp_file = "reach_smoke.gpu.npz" if args.smoke else f"reach{args.tag}.gpu.npz"
    model = _gp_model(args.results / gp_file, env_kwargs, args.smoke)
    evaluation = {}
    for filtered in tqdm((False, True), desc="evaluation"):
        # the escape is the shield's: behind the filter only, as a gp-trained agent runs
        command = VelocityCommandConfig(shield_escape=args.shield_escape if filtered else 0.0)
        policy = VelocityCommandPolicy(ResolvedRateCommander(), command, 0.002, shield=filtered)
        result = _evaluate(policy, model, filtered, episodes, env_kwargs, screen=args.screen)
        keys = (
            "success_rate",
            "filter_screen",
            "mean_return",
            "cost_steps",
            "final_distance_median_m",
            "final_distance_m",
            "min_gap_to_obstacle_m",
        )
        evaluation["gp filter" if filtered else "no filter"] = {k: result[k] for k in keys}
    print("| residual scale | episodes | success (no filter) | control steps inside |")
    print("|---|---|---|---|")
    for row in noise:
        print(
            f"| {row['scale']:g} | {row['episodes']} | {row['success_rate']:.2f} | "
            f"{row['cost_steps']} |"
        )
    print(
        f"\n| commander alone, {episodes} evaluation episodes | success | mean return | "
        "steps inside | median final distance, cm |"
    )
    print("|---|---|---|---|---|")
    for name, row in evaluation.items():
        print(
            f"| {name} | {row['success_rate']:.2f} | {row['mean_return']:.1f} | "
            f"{row['cost_steps']:.0f} | {100 * row['final_distance_median_m']:.2f} |"
        )
    if args.smoke:
        return
    out = RESULTS / ("residual_base_escape.json" if args.shield_escape else "residual_base.json")
    record = {"noise": noise, "evaluation": evaluation}
    if args.shield_escape:
        record["shield_escape"] = args.shield_escape
        record["tag"] = args.tag
    out.write_text(json.dumps(record, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
