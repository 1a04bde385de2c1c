"""Does the screen change the learner's torques? The screened filter against its exact twin.

The training env of ``gpcbf-train`` (the double level behind the gp filter, the online window
of 25, the screen on) stepped with uniform random velocity commands, as an exploring agent
early in training, on several seeded Reach scenarios. Every filter call is repeated on a twin
filter without the screen (same model, obstacles and window samples: it is told every
``observe`` and ``reset``), and the two torques are compared. With a window the screen
certifies against the training data's posterior only (``FilterConfig.screen``), so a step it
lets through may be one the window-conditioned rows would have corrected: this counts them.
Prints a table per seed and writes JSON.

    python benchmarks/screen_agreement.py              # 5 seeds x 400 agent steps, ~4 min
    python benchmarks/screen_agreement.py --smoke      # seconds
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from gpcbf_gym.learning import AffineGPUncertainty
from gpcbf_gym.safety import GPHOCBFFilter
from gpcbf_gym.train import training_env_fn
from gpcbf_gym.train_config import TrainConfig
from gpcbf_gym.wrappers import find_safety_filter, make_gp_filter


def _twinned(core: GPHOCBFFilter, counts: dict[str, Any]) -> None:
    """Make ``core`` (screened) run an unscreened twin beside every call and count."""
    twin = copy.deepcopy(core)
    twin.config = dataclasses.replace(core.config, screen=False)
    call, observe, reset = core.filter, core.observe, core.reset

    def filtered(x: Any, u_nom: Any) -> Any:
        twin.obstacles, twin.points = core.obstacles, core.points  # set by the env's reset
        u, report = call(x, u_nom)
        u_twin, twin_report = twin.filter(x, u_nom)
        difference = float(np.max(np.abs(u - u_twin)))
        counts["steps"] += 1
        counts["screened"] += int(report.screened)
        counts["max_difference_nm"] = max(counts["max_difference_nm"], difference)
        if report.screened and twin_report.intervened:
            counts["screened_but_twin_intervened"] += 1
            counts["examples"].append(
                {"x": np.asarray(x).tolist(), "u_nom": np.asarray(u_nom).tolist()}
            )
        return u, report

    def observed(*args: Any) -> None:
        observe(*args)
        twin.observe(*args)

    def reset_both() -> None:
        reset()
        twin.reset()

    for name, method in (("filter", filtered), ("observe", observed), ("reset", reset_both)):
        setattr(core, name, method)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="scenarios (seeds 0..n-1)")
    parser.add_argument("--steps", type=int, default=400, help="agent steps per seed")
    parser.add_argument("--smoke", action="store_true", help="N = 60, 1 seed, 20 steps")
    parser.add_argument(
        "--out", type=Path, default=Path("benchmarks/results/screen_agreement.json")
    )
    args = parser.parse_args()
    seeds, steps = (1, 20) if args.smoke else (args.seeds, args.steps)
    config = TrainConfig(filter="gp")
    fit: dict[str, Any] = {"n_max": 60, "iterations": 10} if args.smoke else {}
    rows = []
    with threadpool_limits(1):
        model = make_gp_filter(
            gym.make(config.env), episodes=1 if args.smoke else 3, **fit
        ).filter.uncertainty
        assert isinstance(model, AffineGPUncertainty)
        for seed in tqdm(range(seeds), desc="seeds"):
            counts: dict[str, Any] = {
                "seed": seed,
                "steps": 0,
                "screened": 0,
                "screened_but_twin_intervened": 0,
                "max_difference_nm": 0.0,
                "examples": [],
            }
            env = training_env_fn(config, model)()
            wrapper = find_safety_filter(env)
            assert wrapper is not None
            _twinned(wrapper.filter, counts)
            rng = np.random.default_rng(seed)
            env.reset(seed=seed)
            for _ in range(steps):
                _, _, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, 6))
                if terminated or truncated:
                    env.reset()
            env.close()
            counts["examples"] = counts["examples"][:5]
            rows.append(counts)
    print(f"\n{steps} agent steps per seed (x{config.action_repeat} control steps)\n")
    print(
        "| seed | control steps | screened | screened, twin intervened | max torque change (Nm) |"
    )
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['seed']} | {r['steps']} | {r['screened']} "
            f"({100 * r['screened'] / max(r['steps'], 1):.0f} %) | "
            f"{r['screened_but_twin_intervened']} | {r['max_difference_nm']:.2e} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/screen_agreement.py" + (" --smoke" if args.smoke else "")
    args.out.write_text(json.dumps({"command": command, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
