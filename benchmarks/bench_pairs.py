"""Filter step time with many (control point, obstacle) pairs against one pair, same N.

The affine GP (the default model, online window on) is fitted once on Track data; the filter
step (GPHOCBFFilter.filter + observe) is timed on the same seeded states near the obstacles with

* 1 row: the tool point and the Track sphere (the paper's filter);
* 12 rows: 4 control points (tool, wrist, forearm, elbow) x 3 spheres (the Track sphere and two
  near the forearm's and the wrist's paths), the issue's goal being <= 1.5x the 1-row time.

The two filters alternate step by step, and which goes first swaps every step (both share the
GP's cached factors; the second reads them from cache), so that both see the same machine load;
medians and the ratio of medians come from one run. Prints a markdown table and writes JSON.

    python benchmarks/bench_pairs.py            # 1000 timed steps per configuration
    python benchmarks/bench_pairs.py --smoke    # seconds
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.barrier import Sphere
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import AffineGPFitConfig, collect, fit_affine_uncertainty
from gpcbf_gym.robot import TORQUE_LIMITS, UR3_CONTROL_POINTS
from gpcbf_gym.rollout import rollout
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter

EXTRA_SPHERES = (Sphere((0.205, 0.025, 0.24), 0.04), Sphere((0.27, 0.11, 0.18), 0.03))
"""Near the forearm's path (``scenarios/forearm_track.json``) and below the wrist's."""
POINTS = tuple(UR3_CONTROL_POINTS[n] for n in ("tool", "wrist", "forearm", "elbow"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-train", type=int, default=400, help="GP training points")
    parser.add_argument("--steps", type=int, default=1000, help="timed steps per configuration")
    parser.add_argument("--smoke", action="store_true", help="N = 60, 40 steps")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_pairs.json"))
    args = parser.parse_args()
    n_train, steps = (60, 40) if args.smoke else (args.n_train, args.steps)

    env = ArmObstacleEnv(task="track")
    data = collect(env, PlannerPIDPolicy.from_env(env), episodes=2, stride=2, seed=0)
    fit = AffineGPFitConfig(n_max=n_train, iterations=10 if args.smoke else 30)
    model = fit_affine_uncertainty(data, fit)
    trajectory = rollout(env, PlannerPIDPolicy.from_env(env))
    rng = np.random.default_rng(0)
    picks = rng.choice(np.arange(500, 1500), steps + 20)
    states = trajectory.x[picks] + rng.normal(0, 1, (len(picks), 12)) * np.r_[[0.02] * 6, [0.2] * 6]
    torques = trajectory.u_nominal[picks] + rng.normal(0, 0.2, (len(picks), 6)) * TORQUE_LIMITS
    torques = np.clip(torques, -TORQUE_LIMITS, TORQUE_LIMITS)
    qdd = (trajectory.x[picks, 6:] - trajectory.x[picks - 1, 6:]) / env.control_dt

    config = FilterConfig()
    filters = {
        "1 row (tool x 1 sphere)": GPHOCBFFilter(
            env.nominal_model, [env.obstacle], model, config, env.control_dt
        ),
        "12 rows (4 points x 3 spheres)": GPHOCBFFilter(
            env.nominal_model,
            [env.obstacle, *EXTRA_SPHERES],
            model,
            config,
            env.control_dt,
            points=POINTS,
        ),
    }
    times: dict[str, list[float]] = {name: [] for name in filters}
    active: dict[str, int] = {name: 0 for name in filters}
    names = list(filters)
    for k in tqdm(range(len(picks)), desc="steps"):
        # alternate, and swap who goes first each step: the same load for both, and the one that
        # goes second (the GP's factors still in cache) is not always the same
        for name in names if k % 2 == 0 else names[::-1]:
            flt = filters[name]
            start = time.perf_counter()
            u_safe, report = flt.filter(states[k], torques[k])
            flt.observe(states[k], u_safe, qdd[k])
            elapsed = time.perf_counter() - start
            if k >= 20:
                times[name].append(elapsed)
                active[name] += report.solver_status != "inactive"
    rows: list[dict[str, Any]] = [
        {
            "configuration": name,
            "rows": filters[name].n_pairs,
            "steps": len(times[name]),
            "active_fraction": active[name] / len(times[name]),
            "step_ms_median": float(1e3 * np.median(times[name])),
            "step_ms_p90": float(1e3 * np.percentile(times[name], 90)),
        }
        for name in filters
    ]
    ratio = rows[1]["step_ms_median"] / rows[0]["step_ms_median"]
    lines = [
        f"N = {model.gp.n_train} (affine GP, online window {config.online_window}), "
        f"{rows[0]['steps']} timed steps each",
        "",
        "| configuration | rows | active | step ms (median) | step ms (p90) |",
        "|---|---|---|---|---|",
        *(
            f"| {r['configuration']} | {r['rows']} | {r['active_fraction']:.2f} | "
            f"{r['step_ms_median']:.2f} | {r['step_ms_p90']:.2f} |"
            for r in rows
        ),
        "",
        f"12 rows / 1 row (medians): {ratio:.2f}x (goal <= 1.5x)",
    ]
    print("\n".join(lines))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    record: dict[str, Any] = {
        "rows": rows,
        "ratio_12_to_1": ratio,
        "n_train": model.gp.n_train,
        "smoke": args.smoke,
        "machine": {"platform": platform.platform()},
    }
    args.out.write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
