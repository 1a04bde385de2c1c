"""The exact posterior's ``N^2`` product at one state: the full triangular product against the
query's shortcut.

``AffineGP.features`` forms ``V = L^-1 C^T`` (6, N, 7) by one ``dtrmm`` per output;
``AffineGP.query_features`` (what the exact rows read) uses that a query's six gain columns are
zero at the training points without a torque, which the GP holds first: the drift column by
``dtrmv``, the gain columns by the trailing ``T x T`` block of ``L^-1``. Both timed on the same
states (training states and states off the data), one BLAS thread as ``gpcbf-train`` sets; the
GP is a model file (``--model``, e.g. the one the gated learner runs of
``docs/safe_exploration.md`` used) or fitted as ``gpcbf-train`` fits it (3 baseline Reach
episodes, N = 400). Prints medians and their ratio and the largest difference relative to the
entries' size, and writes JSON.

    python benchmarks/bench_features.py --model \\
        benchmarks/results/safe_exploration/reach_gated_td3.gpu.npz   # seconds
    python benchmarks/bench_features.py --smoke
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from threadpoolctl import threadpool_limits

from gpcbf_gym.learning import AffineGPUncertainty
from gpcbf_gym.learning.gp import STATE_SCALES
from gpcbf_gym.learning.loading import load_uncertainty
from gpcbf_gym.wrappers import make_gp_filter


def _median_ms(call: Callable[[], object], repeats: int) -> float:
    call()  # warm
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=None, help="a gp model file (else fitted)")
    parser.add_argument("--states", type=int, default=20, help="query states")
    parser.add_argument("--repeats", type=int, default=50, help="timed calls per state and way")
    parser.add_argument("--smoke", action="store_true", help="N = 60, 3 states, 5 repeats")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_features.json"))
    args = parser.parse_args()
    states, repeats = (3, 5) if args.smoke else (args.states, args.repeats)
    with threadpool_limits(1):
        if args.model is not None:
            source: Any = load_uncertainty(args.model)
        else:
            fit: dict[str, Any] = {"n_max": 60, "iterations": 10} if args.smoke else {}
            source = make_gp_filter(
                gym.make("gpcbf_gym/UR3ObstacleReach-v0"), episodes=1 if args.smoke else 3, **fit
            ).filter.uncertainty
        if not isinstance(source, AffineGPUncertainty):
            raise SystemExit(f"{args.model}: not an affine-kernel GP model file")
        gp = source.gp
        rng = np.random.default_rng(0)
        picks = rng.choice(gp.n_train, states, replace=True)
        near = gp.training_states[picks] * STATE_SCALES
        queries = near + rng.normal(0.0, 0.05, near.shape) * (np.arange(states) % 2)[:, None]
        full_ms, short_ms, errors = [], [], []
        for x in queries:
            C = gp.query_covariances(x)
            full = gp.features(C.transpose(0, 2, 1))
            errors.append(float(np.abs(gp.query_features(C) - full).max() / np.abs(full).max()))
            full_ms.append(_median_ms(partial(gp.features, C.transpose(0, 2, 1)), repeats))
            short_ms.append(_median_ms(partial(gp.query_features, C), repeats))
    row = {
        "N": gp.n_train,
        "T": len(gp.gain_points),
        "states": states,
        "features_median_ms": float(np.median(full_ms)),
        "query_features_median_ms": float(np.median(short_ms)),
        "ratio": float(np.median(short_ms) / np.median(full_ms)),
        "max_relative_difference": max(errors),
    }
    print(f"\nN = {row['N']}, T = {row['T']} points with a torque, {states} states\n")
    print("| features (dtrmm), ms | query_features, ms | ratio | largest difference / max |V| |")
    print("|---|---|---|---|")
    print(
        f"| {row['features_median_ms']:.3f} | {row['query_features_median_ms']:.3f} | "
        f"{row['ratio']:.2f} | {row['max_relative_difference']:.1e} |"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python benchmarks/bench_features.py", *sys.argv[1:]])
    args.out.write_text(json.dumps({"command": command, **row}, indent=2))


if __name__ == "__main__":
    main()
