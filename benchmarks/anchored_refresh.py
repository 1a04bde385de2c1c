"""How tight is the anchored posterior along a closed loop, for how many anchors and refreshes?

Fits the affine GP on all the demo's Track data (2 episodes, stride 5, N = 1200 by default), then
asks the anchored posterior (``gpcbf_gym.learning.anchored``) about the states of a held-out
Track episode in order (steps 300-1300, where the tool passes the obstacle), for several
``AnchoredConfig`` settings, and compares ``sigma(Delta(x, u))`` at the baseline's torque with the
exact posterior's: the ratio's min (>= 1: sound), median, p90 and max, the number of anchors
taken, and the smallest eigenvalue of ``cov_anchored - cov_exact`` relative to the largest of
``cov_exact`` (>= 0 up to rounding: never below exact in the PSD order). Prints a markdown
table and writes JSON.

    python benchmarks/anchored_refresh.py            # about 3 min
    python benchmarks/anchored_refresh.py --smoke    # 1 episode, 200 states, 2 settings
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import UR3ObstacleEnv
from gpcbf_gym.learning import (
    AffineGPFitConfig,
    AnchoredConfig,
    AnchoredProjection,
    collect,
    fit_affine_uncertainty,
)
from gpcbf_gym.learning.affine_gp import AffinePosterior
from gpcbf_gym.rollout import rollout

SETTINGS = ((3, 10, 0.1), (3, 20, 0.2), (3, 25, 1e9), (4, 20, 0.2), (5, 30, 0.3), (2, 10, 0.1))
"""(anchors, refresh_steps, refresh_distance); the first is the default."""


def _sd(posterior: AffinePosterior, u: np.ndarray) -> np.ndarray:
    y = np.concatenate([[1.0], u])
    return np.sqrt(np.maximum(np.einsum("j,ijl,l->i", y, posterior.cov, y), 1e-300))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2, help="Track data episodes")
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument(
        "--out", type=Path, default=Path("benchmarks/results/anchored_refresh.json")
    )
    args = parser.parse_args()
    episodes, span, settings = (
        (1, (300, 500), SETTINGS[:2])
        if args.smoke
        else (
            args.episodes,
            (300, 1300),
            SETTINGS,
        )
    )
    env = UR3ObstacleEnv(task="track")
    policy = PlannerPIDPolicy.from_env(env)
    data = collect(env, policy, episodes=episodes, stride=5, seed=10_000)
    gp = fit_affine_uncertainty(data, AffineGPFitConfig(n_max=len(data) * 2)).gp
    env.reset(seed=100)
    trajectory = rollout(env, policy)
    X, U = trajectory.x[span[0] : span[1]], trajectory.u_nominal[span[0] : span[1]]
    exact = [gp.posterior(x) for x in tqdm(X, desc="exact")]
    sd_exact = np.array([_sd(p, u) for p, u in zip(exact, U, strict=True)])
    rows = []
    for anchors, steps, distance in tqdm(settings, desc="settings"):
        config = AnchoredConfig(anchors, steps, distance)
        projection = AnchoredProjection(gp, config)
        start = time.perf_counter()
        approx = [projection.posterior(x) for x in X]
        per_query = (time.perf_counter() - start) / len(X)
        ratio = np.array([_sd(p, u) for p, u in zip(approx, U, strict=True)]) / sd_exact
        excess = min(
            np.linalg.eigvalsh(a.cov - e.cov).min() / np.linalg.eigvalsh(e.cov).max()
            for a, e in zip(approx[::10], exact[::10], strict=True)
        )
        rows.append(
            {
                **config.as_dict(),
                "refreshes": projection.refreshes,
                "ratio_min": float(ratio.min()),
                "ratio_median": float(np.median(ratio)),
                "ratio_p90": float(np.percentile(ratio, 90)),
                "ratio_max": float(ratio.max()),
                "psd_excess_min": float(excess),
                "ms_per_query": 1e3 * per_query,
            }
        )
    print(f"\nN = {gp.n_train}, {len(X)} closed-loop states (Track, held-out episode)\n")
    print(
        "| anchors | refresh_steps | refresh_distance | anchors taken | ratio min | median | "
        "p90 | max | PSD excess (min) | ms per query |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['anchors']} | {r['refresh_steps']} | {r['refresh_distance']:g} | "
            f"{r['refreshes']} | {r['ratio_min']:.6f} | {r['ratio_median']:.4f} | "
            f"{r['ratio_p90']:.3f} | {r['ratio_max']:.2f} | {r['psd_excess_min']:.1e} | "
            f"{r['ms_per_query']:.2f} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"N": gp.n_train, "states": len(X), "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
