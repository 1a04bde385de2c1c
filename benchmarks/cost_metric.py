"""Which cost metric should the filter use? ``plain`` vs ``inverse_inertia`` on the same GPs.

For several Track variants (data seed, obstacle radius, nominal mass scale) fit one GP model,
then run the PID baseline with the ``gp`` filter under each cost metric. Prints a markdown table
(one row per variant and metric) and writes JSON.

    python benchmarks/cost_metric.py [--smoke] [--out benchmarks/results/cost_metric.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import GPFitConfig, collect, fit_uncertainty
from gpcbf_gym.rollout import joint_rmse, rollout, summarise
from gpcbf_gym.safety import COST_METRICS, FilterConfig
from gpcbf_gym.wrappers import SafetyFilter

VARIANTS = [
    {"seed": 0, "obstacle_radius": 0.05, "mass_scale": 0.8},
    {"seed": 1, "obstacle_radius": 0.05, "mass_scale": 0.8},
    {"seed": 2, "obstacle_radius": 0.05, "mass_scale": 0.8},
    {"seed": 0, "obstacle_radius": 0.03, "mass_scale": 0.8},
    {"seed": 0, "obstacle_radius": 0.05, "mass_scale": 0.6},
    {"seed": 0, "obstacle_radius": 0.05, "mass_scale": 1.2},
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/cost_metric.json"))
    args = parser.parse_args()
    variants = VARIANTS[:1] if args.smoke else VARIANTS
    fit = GPFitConfig(n_max=60, iterations=10) if args.smoke else GPFitConfig()
    rows = []
    for variant in tqdm(variants, desc="variants"):
        options = {k: v for k, v in variant.items() if k != "seed"}
        env = ArmObstacleEnv(task="track", **options)
        data = collect(env, PlannerPIDPolicy.from_env(env), episodes=2, seed=variant["seed"])
        model = fit_uncertainty(data, GPFitConfig(**{**vars(fit), "seed": variant["seed"]}))
        for cost in COST_METRICS:
            env = ArmObstacleEnv(task="track", **options)
            policy = PlannerPIDPolicy.from_env(env)
            filtered = SafetyFilter(env, "gp", model, FilterConfig(cost=cost))
            trajectory = rollout(filtered, policy, seed=0)
            plan = policy.plan_for(env.reset(seed=0)[0])
            wrist_share = np.abs(trajectory.u_safe - trajectory.u_nominal)[:, 3:].sum() / max(
                np.abs(trajectory.u_safe - trajectory.u_nominal).sum(), 1e-12
            )
            rows.append(
                {
                    **variant,
                    "cost": cost,
                    **summarise(trajectory),
                    "joint_rmse_rad": joint_rmse(trajectory, plan.q),
                    "wrist_share_of_correction": float(wrist_share),
                }
            )
    print(
        "| seed | r (m) | mass scale | cost | min distance (m) | steps b<0 | tracking RMSE (m) "
        "| joint RMSE (rad) | wrist share of |Δu| | infeasible |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['seed']} | {r['obstacle_radius']} | {r['mass_scale']} | {r['cost']} | "
            f"{r['min_distance_m']:.4f} | {r['violation_steps']} | {r['tracking_rmse_m']:.4f} | "
            f"{r['joint_rmse_rad']:.4f} | {r['wrist_share_of_correction']:.2f} | "
            f"{r['infeasible_steps']} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
