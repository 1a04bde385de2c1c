"""How tight is the anchored posterior along a closed loop, for how many anchors and refreshes?

Two regimes. ``track``: fits the affine GP on all the demo's Track data (2 episodes, stride 5,
N = 1200 by default), then asks the anchored posterior (``gpcbf_gym.learning.anchored``) about
the states of a held-out Track episode in order (steps 300-1300, where the tool passes the
obstacle). ``explore``: the Reach GP a learner is trained behind (3 baseline episodes, N = 400)
and 3000 control steps of an exploring agent (uniform random velocity commands, each held for
10 control steps, through the double level and the exact gp filter, as in ``gpcbf-train``): the
state moves much faster. For several ``AnchoredConfig`` settings it compares
``sigma(Delta(x, u))`` at the torque the filter was given with the exact posterior's: the
ratio's min (>= 1: sound), median, p90 and max, the anchors taken per query, the time per query,
and the smallest eigenvalue of ``cov_anchored - cov_exact`` relative to the largest of
``cov_exact`` (>= 0 up to rounding: never below exact in the PSD order). Prints markdown tables
and writes JSON.

    python benchmarks/anchored_refresh.py            # about 6 min
    python benchmarks/anchored_refresh.py --smoke    # short sequences, 2 settings
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import (
    AffineGP,
    AffineGPFitConfig,
    AnchoredConfig,
    AnchoredProjection,
    collect,
    fit_affine_uncertainty,
)
from gpcbf_gym.learning.affine_gp import AffinePosterior
from gpcbf_gym.rollout import rollout
from gpcbf_gym.train import training_env_fn
from gpcbf_gym.train_config import TrainConfig
from gpcbf_gym.wrappers import find_safety_filter, make_gp_filter

SETTINGS = (
    (3, 10, 0.1, "scaled"),
    (3, 20, 0.2, "scaled"),
    (3, 25, 1e9, "scaled"),
    (4, 20, 0.2, "scaled"),
    (5, 30, 0.3, "scaled"),
    (2, 10, 0.1, "scaled"),
    (3, 10, 0.2, "kernel"),
    (3, 10, 0.3, "kernel"),
    (3, 20, 0.5, "kernel"),
)
"""(anchors, refresh_steps, refresh_distance, refresh_metric); the first is the default."""
REGIMES = ("track", "explore")


def _sd(posterior: AffinePosterior, u: NDArray[np.float64]) -> NDArray[np.float64]:
    y = np.concatenate([[1.0], u])
    return np.sqrt(np.maximum(np.einsum("j,ijl,l->i", y, posterior.cov, y), 1e-300))


def _track(episodes: int, span: tuple[int, int]) -> tuple[AffineGP, NDArray[Any], NDArray[Any]]:
    """The Track GP (all the data) and a held-out episode's states and nominal torques."""
    env = ArmObstacleEnv(task="track")
    policy = PlannerPIDPolicy.from_env(env)
    data = collect(env, policy, episodes=episodes, stride=5, seed=10_000)
    gp = fit_affine_uncertainty(data, AffineGPFitConfig(n_max=len(data) * 2)).gp
    env.reset(seed=100)
    trajectory = rollout(env, policy)
    return gp, trajectory.x[span[0] : span[1]], trajectory.u_nominal[span[0] : span[1]]


def _explore(steps: int) -> tuple[AffineGP, NDArray[Any], NDArray[Any]]:
    """The Reach GP a learner trains behind, and the states and torques its filter is asked
    about under random velocity commands (after 300 agent steps to leave the start)."""
    filtered = make_gp_filter(gym.make("gpcbf_gym/UR3ObstacleReach-v0"), episodes=3)
    model = filtered.filter.uncertainty
    config = TrainConfig(filter="gp")
    env = training_env_fn(config, model)()  # type: ignore[arg-type]
    inner = find_safety_filter(env)
    assert inner is not None
    core = inner.filter
    asked: list[tuple[NDArray[Any], NDArray[Any]]] = []
    plain = core.filter

    def recording(x: NDArray[Any], u: NDArray[Any]) -> Any:
        asked.append((np.array(x, dtype=float), np.array(u, dtype=float)))
        return plain(x, u)

    rng = np.random.default_rng(0)
    env.reset(seed=0)
    repeat = config.action_repeat
    for k in range(300 + steps // repeat):
        if k == 300:
            setattr(core, "filter", recording)  # noqa: B010 (a method replaced on the instance)
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, 6))
        if terminated or truncated:
            env.reset()
    env.close()
    X, U = (np.array(v) for v in zip(*asked, strict=True))
    return model.gp, X, U  # type: ignore[attr-defined]


def _rows(
    gp: AffineGP, X: NDArray[Any], U: NDArray[Any], settings: tuple[Any, ...], regime: str
) -> list[dict[str, Any]]:
    start = time.perf_counter()
    exact = [gp.posterior(x) for x in tqdm(X, desc=f"{regime}: exact")]
    exact_ms = 1e3 * (time.perf_counter() - start) / len(X)
    sd_exact = np.array([_sd(p, u) for p, u in zip(exact, U, strict=True)])
    rows = []
    for anchors, steps, distance, metric in tqdm(settings, desc=f"{regime}: settings"):
        config = AnchoredConfig(anchors, steps, distance, refresh_metric=metric)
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
                "regime": regime,
                "N": gp.n_train,
                "states": len(X),
                **config.as_dict(),
                "refreshes": projection.refreshes,
                "refresh_fraction": projection.refreshes / len(X),
                "ratio_min": float(ratio.min()),
                "ratio_median": float(np.median(ratio)),
                "ratio_p90": float(np.percentile(ratio, 90)),
                "ratio_max": float(ratio.max()),
                "psd_excess_min": float(excess),
                "ms_per_query": 1e3 * per_query,
                "exact_ms_per_query": exact_ms,
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2, help="Track data episodes")
    parser.add_argument("--regimes", default=",".join(REGIMES), help="track, explore or both")
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument(
        "--out", type=Path, default=Path("benchmarks/results/anchored_refresh.json")
    )
    args = parser.parse_args()
    regimes = args.regimes.split(",")
    unknown = set(regimes) - set(REGIMES)
    if unknown:
        parser.error(f"unknown regimes {sorted(unknown)}, expected some of {REGIMES}")
    settings = (SETTINGS[0], SETTINGS[6]) if args.smoke else SETTINGS
    rows: list[dict[str, Any]] = []
    with threadpool_limits(1):  # one BLAS thread, as the filter has in gpcbf-train
        if "track" in regimes:
            span = (300, 500) if args.smoke else (300, 1300)
            gp, X, U = _track(1 if args.smoke else args.episodes, span)
            rows += _rows(gp, X, U, settings, "track")
        if "explore" in regimes:
            gp, X, U = _explore(200 if args.smoke else 3000)
            rows += _rows(gp, X, U, settings, "explore")
    for regime in regimes:
        part = [r for r in rows if r["regime"] == regime]
        print(
            f"\n{regime}: N = {part[0]['N']}, {part[0]['states']} closed-loop states; the exact "
            f"posterior {part[0]['exact_ms_per_query']:.2f} ms per query\n"
        )
        print(
            "| anchors | refresh_steps | refresh_distance | metric | anchors per query | "
            "ratio min | median | p90 | max | PSD excess (min) | ms per query |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for r in part:
            print(
                f"| {r['anchors']} | {r['refresh_steps']} | {r['refresh_distance']:g} | "
                f"{r['refresh_metric']} | {r['refresh_fraction']:.3f} | {r['ratio_min']:.6f} | "
                f"{r['ratio_median']:.4f} | {r['ratio_p90']:.3f} | {r['ratio_max']:.2f} | "
                f"{r['psd_excess_min']:.1e} | {r['ms_per_query']:.2f} |"
            )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/anchored_refresh.py" + (" --smoke" if args.smoke else "")
    args.out.write_text(json.dumps({"command": command, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
