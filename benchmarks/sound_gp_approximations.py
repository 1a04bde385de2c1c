"""How tight are the sound fast approximations of the affine GP's posterior at more data?

The filter's bound is sound when its standard deviation is never below the exact posterior's
(same hyperparameters). A GP conditioned on a subset of the data is one such approximation; a
Galerkin projection ``k^T W (W^T A W)^-1 W^T k`` with a basis refreshed at an anchor state is
another (exact at the anchor). This script measures, on held-out Track states, the ratio
``sigma_approx / sigma_exact(all N)`` of ``Delta(x, u)`` (>= 1 by construction; 1 is exact) and
the 2-sigma coverage of the true ``Delta``, for

* the exact posterior on all N points (the reference) and on a random subset of 400 (today's
  default: ``AffineGPFitConfig.n_max``);
* subsets of m points chosen by greedy pivoted Cholesky over all N (one global set);
* the m nearest training points to each query (scaled state distance), refitted per query;
* the Galerkin projection on the basis ``A^-1 k(x_anchor)`` (7 vectors per output), lag steps
  after the anchor along a closed-loop trajectory.

    python benchmarks/sound_gp_approximations.py            # 4 episodes (N = 2400)
    python benchmarks/sound_gp_approximations.py --smoke    # 1 episode, few queries
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import AffineGPFitConfig, collect, fit_affine_uncertainty
from gpcbf_gym.learning.affine_gp import TORQUE_SCALES, AffineGP, affine_inputs
from gpcbf_gym.learning.affine_uncertainty import AffineGPUncertainty
from gpcbf_gym.learning.gp import STATE_SCALES
from gpcbf_gym.rollout import rollout


def _stats(
    sd: NDArray[np.float64],
    mean: NDArray[np.float64],
    exact_sd: NDArray[np.float64],
    truth: NDArray[np.float64],
) -> dict[str, float]:
    ratio = sd / exact_sd
    return {
        "ratio_min": float(ratio.min()),
        "ratio_median": float(np.median(ratio)),
        "ratio_p90": float(np.percentile(ratio, 90)),
        "coverage_2sigma": float(np.mean(np.abs(truth - mean) <= 2 * sd)),
    }


def _predict(gp: AffineGP, X: NDArray[np.float64], U: NDArray[np.float64]) -> tuple[Any, Any]:
    _, _, mean, sd = AffineGPUncertainty(gp).predict_error(X, U)
    return mean, sd


def _pivoted(gp: AffineGP, Z: NDArray[np.float64], m: int) -> NDArray[np.int64]:
    """Greedy pivoted Cholesky of the sum over outputs of the (normalised) compound kernels."""
    h = gp.hyperparameters()
    ls, scale, noise = h["lengthscale"], h["outputscale"], h["noise"]
    X, Y = Z[:, :12], Z[:, 12:].T
    weights = scale / scale.sum(axis=1, keepdims=True)
    jitter = float((noise / scale.sum(axis=1)).sum())
    diag = np.einsum("ij,ja->a", weights, Y**2) + jitter
    rows = np.zeros((m, len(Z)))
    picks: list[int] = []
    for k in range(m):
        p = int(np.argmax(diag))
        picks.append(p)
        sq = (((X[None, None] - X[p]) / ls[:, :, None, :]) ** 2).sum(-1)  # (6, 7, N)
        col = np.einsum("ij,ija,ja->a", weights, np.exp(-0.5 * sq), Y * Y[:, p : p + 1])
        col[p] += jitter
        col = col - rows[:k].T @ rows[:k, p]
        rows[k] = col / np.sqrt(col[p])
        diag = diag - rows[k] ** 2
        diag[picks] = -np.inf
    return np.array(picks)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4, help="Track data episodes")
    parser.add_argument("--queries", type=int, default=150, help="held-out states (knn rows)")
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument(
        "--out", type=Path, default=Path("benchmarks/results/sound_gp_approximations.json")
    )
    args = parser.parse_args()
    episodes, queries = (1, 10) if args.smoke else (args.episodes, args.queries)
    sizes = (50,) if args.smoke else (100, 200, 300)
    env = ArmObstacleEnv(task="track")
    policy = PlannerPIDPolicy.from_env(env)
    data = collect(env, policy, episodes=episodes, stride=5, seed=0)
    held = collect(env, policy, episodes=1, stride=5, seed=100)
    fitted = fit_affine_uncertainty(data, AffineGPFitConfig(n_max=400)).gp
    x = np.vstack([data.drift_x, data.total_x])
    u = np.vstack([np.zeros_like(data.drift_r), data.total_u])
    r = np.vstack([data.drift_r, data.total_r])
    Z, R = affine_inputs(x, u), ((r - fitted.target_mean) / fitted.target_std).T
    arrays = fitted.state()

    def on(idx: NDArray[np.int64]) -> AffineGP:
        return AffineGP.from_state({**arrays, "train_x": Z[idx], "train_y": R[:, idx]})

    full = on(np.arange(len(Z)))
    pick = np.random.default_rng(1).choice(len(held.total_x), queries, replace=False)
    HX, HU, HR = held.total_x[pick], held.total_u[pick], held.total_r[pick]
    mean_full, sd_full = _predict(full, HX, HU)
    rows: dict[str, dict[str, float]] = {"exact, all N": _stats(sd_full, mean_full, sd_full, HR)}
    rows["exact, random 400"] = _stats(*_predict(fitted, HX, HU)[::-1], sd_full, HR)
    for m in tqdm(sizes, desc="subset size"):
        mean, sd = _predict(on(_pivoted(fitted, Z, m)), HX, HU)
        rows[f"pivoted subset, m = {m}"] = _stats(sd, mean, sd_full, HR)
        mean, sd = np.zeros_like(HR), np.zeros_like(HR)
        scaled = Z[:, :12]
        for n in range(len(HX)):
            near = np.argsort(((scaled - HX[n] / STATE_SCALES) ** 2).sum(1))[:m]
            mean[n], sd[n] = (v[0] for v in _predict(on(near), HX[n : n + 1], HU[n : n + 1]))
        rows[f"nearest subset per query, m = {m}"] = _stats(sd, mean, sd_full, HR)
    galerkin = _galerkin(full, env, policy, [1, 5, 20, 100] if not args.smoke else [1, 5])
    print(f"\nN = {len(Z)} training points, {queries} held-out states (Track)\n")
    print("| posterior | sigma / exact (min) | (median) | (p90) | Delta in 2 sigma |")
    print("|---|---|---|---|---|")
    for name, v in rows.items():
        print(
            f"| {name} | {v['ratio_min']:.3f} | {v['ratio_median']:.2f} | {v['ratio_p90']:.2f} "
            f"| {v['coverage_2sigma']:.3f} |"
        )
    print("\n| Galerkin basis at an anchor, steps later | sigma / exact (median) | (max) |")
    print("|---|---|---|")
    for lag, v in galerkin.items():
        print(f"| {lag} | {v['median']:.2f} | {v['max']:.2f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"N": len(Z), "rows": rows, "galerkin": galerkin}, indent=2))


def _galerkin(
    gp: AffineGP, env: ArmObstacleEnv, policy: PlannerPIDPolicy, lags: list[int]
) -> dict[int, dict[str, float]]:
    env.reset(seed=100)
    trajectory = rollout(env, policy)
    X, U = trajectory.x, trajectory.u_nominal
    A_inv = gp._L_inv.swapaxes(-1, -2) @ gp._L_inv  # (6, N, N), BLAS
    scale = np.concatenate([[1.0], 1.0 / TORQUE_SCALES])

    def coefficients(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return gp.kernel_rows(x)[1]  # c_ij, with the GP's own state mask

    def sd(S: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        y = np.concatenate([[1.0], u]) * scale
        return np.sqrt(np.maximum(np.einsum("j,ijl,l->i", y, S, y), 1e-300))

    out: dict[int, list[NDArray[np.float64]]] = {lag: [] for lag in lags}
    for anchor in range(200, len(X) - max(lags) - 1, 100):
        C0 = coefficients(X[anchor])
        W = A_inv @ C0.transpose(0, 2, 1)
        G_inv = np.linalg.inv(C0 @ W)
        for lag in lags:
            C = coefficients(X[anchor + lag])
            exact = gp._prior_cov - C @ A_inv @ C.swapaxes(-1, -2)
            V = C @ W
            approx = gp._prior_cov - V @ G_inv @ V.transpose(0, 2, 1)
            u = U[anchor + lag]
            out[lag].append(sd(approx, u) / sd(exact, u))
    return {lag: {"median": float(np.median(v)), "max": float(np.max(v))} for lag, v in out.items()}


if __name__ == "__main__":
    main()
