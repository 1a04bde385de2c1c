"""Why did a filtered agent enter the obstacle? Per evaluation episode with a violation: steps
inside, depth, how many of the 30 steps before the entry had an infeasible QP, and the fastest
joint at the entry.

Run after ``safe_exploration.py``, on one of its agents and its GP model (``--joint-speed-limits``
adds the filter's joint-speed rows):

    python benchmarks/diagnose_entry.py \\
        --agent benchmarks/results/safe_exploration/sac_none_seed0_sac_500hz/model.zip \\
        --uncertainty benchmarks/results/safe_exploration/reach_sac_500hz.gpu.npz
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import gpcbf_gym  # noqa: F401
from gpcbf_gym.agents.sb3 import load_controller
from gpcbf_gym.learning import load_uncertainty
from gpcbf_gym.robot import VELOCITY_LIMITS
from gpcbf_gym.rollout import rollout
from gpcbf_gym.safety import FilterConfig
from gpcbf_gym.wrappers import SafetyFilter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", type=Path, required=True)
    parser.add_argument("--uncertainty", type=Path, required=True)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--env-kwargs", default="{}", help="gym.make options as JSON")
    parser.add_argument(
        "--joint-speed-limits", action="store_true", help="filter with the joint-speed rows"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_uncertainty(args.uncertainty)
    env_kwargs = json.loads(args.env_kwargs)
    agent = load_controller(args.agent, 1.0 / float(env_kwargs.get("control_hz", 500.0)))
    speeds = tuple(float(v) for v in VELOCITY_LIMITS) if args.joint_speed_limits else None
    config = FilterConfig(joint_speed_limits=speeds)
    entered, inside_total, fastest = 0, 0, 0.0
    print(
        "| episode | steps inside | min distance (m) | infeasible of 30 before entry | "
        "max joint speed at entry (rad/s) | intervened steps |"
    )
    print("|---|---|---|---|---|---|")
    for episode in range(args.episodes):  # the evaluation seeds of safe_exploration.py
        env = gym.make("gpcbf_gym/UR3ObstacleReach-v0", **env_kwargs)
        trajectory = rollout(SafetyFilter(env, "gp", model, config), agent, seed=100_000 + episode)
        fastest = max(fastest, float(np.max(np.abs(trajectory.x[:, 6:]) / VELOCITY_LIMITS)))
        inside = np.flatnonzero(trajectory.b < 0)
        if len(inside) == 0:
            continue
        entered += 1
        inside_total += len(inside)
        first = int(inside[0])
        before = ~trajectory.feasible[max(first - 30, 0) : first]
        intervened = np.linalg.norm(trajectory.u_safe - trajectory.u_nominal, axis=1) > 1e-9
        print(
            f"| {episode} | {len(inside)} | {trajectory.distance.min():.4f} | "
            f"{int(before.sum())} | {np.abs(trajectory.x[first, 6:]).max():.1f} | "
            f"{int(intervened.sum())} of {len(trajectory.t)} |"
        )

    print(
        f"\n{entered} of {args.episodes} episodes entered, {inside_total} steps inside; "
        f"fastest joint {fastest:.2f} x its UR3 speed limit"
    )


if __name__ == "__main__":
    main()
