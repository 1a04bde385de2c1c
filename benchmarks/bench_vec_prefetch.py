"""A DummyVecEnv of filtered envs, with and without the shared GP's rows prefetched per step.

Four (``--envs``) Reach envs behind the default gp filter (affine GP, N = 400 fitted on Reach
baseline data, online window on) in one ``DummyVecEnv``, stepped with the same random torque
actions; the two vector envs alternate step by step (which goes first swaps each step). Prints
the median vector-step time of each and their ratio, and writes JSON.

    python benchmarks/bench_vec_prefetch.py           # 4 envs, 600 vector steps
    python benchmarks/bench_vec_prefetch.py --smoke   # seconds
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv
from tqdm.auto import tqdm

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import AffineGPFitConfig, collect, fit_affine_uncertainty
from gpcbf_gym.wrappers import SafetyFilter
from gpcbf_gym.wrappers.vec_prefetch import VecPrefetchPosterior


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=600, help="timed vector steps")
    parser.add_argument("--n-train", type=int, default=400)
    parser.add_argument("--smoke", action="store_true", help="N = 60, 40 steps")
    parser.add_argument(
        "--out", type=Path, default=Path("benchmarks/results/bench_vec_prefetch.json")
    )
    args = parser.parse_args()
    n_train, steps = (60, 40) if args.smoke else (args.n_train, args.steps)
    env = ArmObstacleEnv(task="reach")
    data = collect(env, PlannerPIDPolicy.from_env(env), episodes=3, stride=3, seed=0)
    model = fit_affine_uncertainty(data, AffineGPFitConfig(n_max=n_train, iterations=20))

    def make() -> Any:
        return SafetyFilter(ArmObstacleEnv(task="reach"), "gp", model)

    venvs = {
        "DummyVecEnv": DummyVecEnv([make] * args.envs),
        "DummyVecEnv + VecPrefetchPosterior": VecPrefetchPosterior(DummyVecEnv([make] * args.envs)),
    }
    for venv in venvs.values():
        venv.seed(0)
        venv.reset()
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {name: [] for name in venvs}
    names = list(venvs)
    for k in tqdm(range(steps + 20), desc="vector steps"):
        actions = rng.uniform(-0.2, 0.2, (args.envs, 6)).astype(np.float32)
        for name in names if k % 2 == 0 else names[::-1]:
            start = time.perf_counter()
            venvs[name].step(actions)
            if k >= 20:
                times[name].append(time.perf_counter() - start)
    rows: list[dict[str, Any]] = [
        {"vector env": name, "step_ms_median": float(1e3 * np.median(t))}
        for name, t in times.items()
    ]
    ratio = rows[0]["step_ms_median"] / rows[1]["step_ms_median"]
    print(f"{args.envs} envs, N = {model.gp.n_train}, {steps} timed vector steps\n")
    print("| vector env | step ms (median) |\n|---|---|")
    for r in rows:
        print(f"| {r['vector env']} | {r['step_ms_median']:.2f} |")
    print(f"\nspeed-up of the vector step: {ratio:.2f}x")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    record = {"envs": args.envs, "n_train": model.gp.n_train, "rows": rows, "speedup": ratio}
    args.out.write_text(json.dumps({**record, "smoke": args.smoke}, indent=2))


if __name__ == "__main__":
    main()
