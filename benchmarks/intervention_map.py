"""Where the gp filter changes a learner's torques: the share of control steps it intervened at,
binned by the tool's distance to the sphere's surface.

Runs a trained agent (``model.zip`` of a ``gpcbf-train`` or ``safe_exploration.py`` run) with
stochastic actions, as it acts late in training, in the training env of ``gpcbf-train``
(double level, online window, screen) with a GP model file, and reports per distance bin the
control steps, the share the torque filter changed, the median change (Nm) and which row was
binding at the answer (obstacle or joint-speed rows). Prints a markdown table and writes JSON.

    python benchmarks/intervention_map.py \\
        --run benchmarks/results/safe_exploration/sac_gp_seed3_fast \\
        --uncertainty benchmarks/results/safe_exploration/reach_fast.gpu.npz
    python benchmarks/intervention_map.py --smoke   # a fresh tiny GP and an untrained agent
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from gpcbf_gym.learning import load_uncertainty
from gpcbf_gym.train import training_env_fn
from gpcbf_gym.train_config import TrainConfig
from gpcbf_gym.wrappers import find_safety_filter, make_gp_filter

BINS_M = (0.0, 0.02, 0.05, 0.10, 0.20, np.inf)
"""Edges of the surface-distance bins, m."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, help="a run directory holding model.zip")
    parser.add_argument("--uncertainty", type=Path, help="the GP model file the run used")
    parser.add_argument("--algo", default="sac")
    parser.add_argument("--agent-steps", type=int, default=2000, help="10 control steps each")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument(
        "--out", type=Path, default=Path("benchmarks/results/intervention_map.json")
    )
    args = parser.parse_args()
    from gpcbf_gym.agents.sb3 import algorithm_class

    config = TrainConfig(filter="gp", algo=args.algo, smoke=args.smoke)
    if args.smoke:
        model: Any = make_gp_filter(
            gym.make(config.env, episode_s=0.2), episodes=1, n_max=60, iterations=10
        ).filter.uncertainty
    else:
        if args.run is None or args.uncertainty is None:
            parser.error("--run and --uncertainty are needed (or --smoke)")
        model = load_uncertainty(args.uncertainty)
    env = training_env_fn(config, model)()
    agent: Any = (
        None
        if args.smoke
        else algorithm_class(args.algo, "agent").load(args.run / "model.zip", device="cpu")
    )
    core = find_safety_filter(env)
    assert core is not None
    flt = core.filter
    radius = float(getattr(flt.obstacles[0], "radius", 0.0))
    call = flt.filter
    log: list[tuple[float, bool, float, int]] = []

    def recorded(x: Any, u_nom: Any) -> Any:
        u, report = call(x, u_nom)
        log.append(
            (
                float(np.min(report.b)),
                report.intervened,
                float(np.max(np.abs(u - u_nom))),
                int(np.argmin(report.margin)),
            )
        )
        return u, report

    flt.filter = recorded  # type: ignore[method-assign]
    rng = np.random.default_rng(args.seed)
    observation, _ = env.reset(seed=args.seed)
    steps = 50 if args.smoke else args.agent_steps
    for _ in tqdm(range(steps), desc="agent steps"):
        if agent is None:
            action = rng.uniform(-1.0, 1.0, 6)
        else:
            action, _ = agent.predict(observation, deterministic=False)
        observation, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            observation, _ = env.reset()
    b, intervened, change, binding = (np.array(v) for v in zip(*log, strict=True))
    distance = np.sqrt(np.maximum(b + radius**2, 0.0)) - radius  # b = |p - c|^2 - r^2
    rows = []
    for low, high in itertools.pairwise(BINS_M):
        inside = (distance >= low) & (distance < high) if low > 0 else distance < high
        changed = inside & intervened
        rows.append(
            {
                "from_m": low,
                "to_m": None if np.isinf(high) else high,
                "control_steps": int(inside.sum()),
                "intervened_share": float(changed.sum() / max(inside.sum(), 1)),
                "median_change_nm": float(np.median(change[changed])) if changed.any() else 0.0,
                "obstacle_row_binding": float(np.mean(binding[changed] < flt.n_pairs))
                if changed.any()
                else None,
            }
        )
    print(f"\n{len(log)} control steps, sphere radius {radius} m\n")
    print(
        "| surface distance (m) | control steps | torque changed | median change (Nm) | "
        "binding row: obstacle |"
    )
    print("|---|---|---|---|---|")
    for r in rows:
        to = "inf" if r["to_m"] is None else f"{r['to_m']:.2f}"
        binding_share = (
            "-" if r["obstacle_row_binding"] is None else f"{r['obstacle_row_binding']:.2f}"
        )
        print(
            f"| {r['from_m']:.2f}-{to} | {r['control_steps']} | {r['intervened_share']:.3f} | "
            f"{r['median_change_nm']:.3f} | {binding_share} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "run": None if args.run is None else str(args.run),
                "uncertainty": None if args.uncertainty is None else str(args.uncertainty),
                "agent_steps": steps,
                "seed": args.seed,
                "rows": rows,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
