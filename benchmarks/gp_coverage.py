"""GP coverage and fitting time on the Track scenario, for each data-collection preset.

Collects data with the PID baseline (``--episodes`` episodes, every ``--stride`` steps), fits the
drift and total GPs with the default :class:`GPFitConfig`, and measures on held-out states (a new
seed, and a softer PID that visits other states) how often the truth lies inside mean +- 2 std,
and how often ``Q_j <= (grad_b Dm)_j <= R_j``. Prints a markdown table, writes JSON.

    python benchmarks/gp_coverage.py [--smoke] [--out benchmarks/results/gp_coverage.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from gpcbf_gym.agents import PIDGains, PlannerPIDPolicy
from gpcbf_gym.barrier import barrier_terms
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import EXCITATION_PRESETS, GPFitConfig, collect, fit_uncertainty
from gpcbf_gym.learning.plots import coverage
from gpcbf_gym.robot import model_uncertainty, model_uncertainty_along

_UNIT_INERTIA = np.array([0.17, 0.32, 0.11, 0.006, 0.005, 0.005])


def _truth(env: ArmObstacleEnv, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    return model_uncertainty_along(env.true_model, env.nominal_model, X, U)[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--stride", type=int, default=5)
    parser.add_argument("--smoke", action="store_true", help="tiny run for CI")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/gp_coverage.json"))
    args = parser.parse_args()
    config = GPFitConfig(n_max=60, iterations=10) if args.smoke else GPFitConfig()
    stride = 25 if args.smoke else args.stride

    env = ArmObstacleEnv(task="track")
    policy = PlannerPIDPolicy.from_env(env)
    soft = PlannerPIDPolicy.from_env(
        env,
        gains=PIDGains(
            kp=tuple(_UNIT_INERTIA * 15.0**2),
            kd=tuple(_UNIT_INERTIA * 30.0),
            ki=tuple(_UNIT_INERTIA * 15.0**3 / 8),
        ),
    )
    held = collect(env, policy, stride=9, seed=100).merge(collect(env, soft, stride=9, seed=200))
    zeros = np.zeros_like(held.total_u)
    rows = []
    for preset, excitation in EXCITATION_PRESETS.items():
        data = collect(env, policy, args.episodes, excitation, stride, seed=0, progress=True)
        start = time.perf_counter()
        model = fit_uncertainty(data, config)
        fit_s = time.perf_counter() - start
        gain_inside, widths = [], []
        for x in held.total_x:
            a = barrier_terms(
                env.obstacle, env.nominal_model.tool_kinematics(x[:6], x[6:]), x[6:]
            ).a
            Q, R = model.gain_interval(x, a)
            aDm = a @ model_uncertainty(env.true_model, env.nominal_model, x)[1]
            gain_inside.append((Q <= aDm) & (aDm <= R))
            widths.append((R - Q) / np.maximum(np.abs(aDm), 1e-12))
        rows.append(
            {
                "preset": preset,
                "n_samples": len(data),
                "n_train": min(config.n_max, len(data)),
                "fit_s": fit_s,
                "coverage_Da": coverage(
                    model.drift_gp, held.drift_x, _truth(env, held.drift_x, zeros)
                ),
                "coverage_Delta": coverage(
                    model.total_gp, held.total_z, _truth(env, held.total_x, held.total_u)
                ),
                "coverage_gain": float(np.mean(gain_inside)),
                "gain_width_ratio_median": float(np.median(widths)),
            }
        )
    print(f"\nheld-out states: {len(held)}; machine: {platform.processor() or platform.machine()}")
    print(
        "| preset | samples | N_train | fit time (s) | Da in ±2σ | Δ in ±2σ | Q ≤ ∇b Dm ≤ R "
        "| median (R−Q)/\\|∇b Dm\\| |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['preset']} | {r['n_samples']} | {r['n_train']} | {r['fit_s']:.1f} | "
            f"{r['coverage_Da']:.3f} | {r['coverage_Delta']:.3f} | {r['coverage_gain']:.3f} | "
            f"{r['gain_width_ratio_median']:.2g} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {"config": vars(config), "rows": rows, "held_out": len(held)}, indent=2, default=str
        )
    )


if __name__ == "__main__":
    main()
