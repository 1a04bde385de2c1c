"""The affine-kernel GP: its cached posterior is GPyTorch's, its bounds are sound and tighter
than the interval bounds, and its file round-trips and is validated."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import UR3ObstacleEnv
from gpcbf_gym.learning import (
    AffineGPFitConfig,
    AffineGPUncertainty,
    GPFitConfig,
    GPUncertainty,
    UncertaintyDataset,
    collect,
    fit_affine_uncertainty,
    fit_uncertainty,
    load_uncertainty,
)
from gpcbf_gym.robot import model_uncertainty


@pytest.fixture(scope="module")
def env() -> UR3ObstacleEnv:
    return UR3ObstacleEnv(task="track", payload_kg=0.5, mass_scale=0.7)


@pytest.fixture(scope="module")
def data(env: UR3ObstacleEnv) -> UncertaintyDataset:
    return collect(env, PlannerPIDPolicy.from_env(env), episodes=1, stride=6, seed=0)


@pytest.fixture(scope="module")
def held_out(env: UR3ObstacleEnv) -> UncertaintyDataset:
    return collect(env, PlannerPIDPolicy.from_env(env), episodes=1, stride=11, seed=100)


@pytest.fixture(scope="module")
def affine(data: UncertaintyDataset) -> AffineGPUncertainty:
    return fit_affine_uncertainty(data, AffineGPFitConfig(n_max=200, iterations=40))


def test_posterior_equals_gpytorch(
    affine: AffineGPUncertainty, held_out: UncertaintyDataset
) -> None:
    X, U = held_out.total_x[:15], held_out.total_u[:15]
    mean_ref, std_ref = affine.gp.predict_gpytorch(X, U)
    _, _, mean, std = affine.predict_error(X, U)
    scale = affine.gp.target_std
    np.testing.assert_allclose(mean / scale, mean_ref / scale, atol=1e-7)
    np.testing.assert_allclose(std / scale, std_ref / scale, atol=1e-7)


def test_bounds_cover_the_truth_and_are_tighter_than_the_interval_bounds(
    env: UR3ObstacleEnv,
    data: UncertaintyDataset,
    affine: AffineGPUncertainty,
    held_out: UncertaintyDataset,
) -> None:
    interval = fit_uncertainty(data, GPFitConfig(n_max=200, iterations=40))
    rng = np.random.default_rng(0)
    slack = {"affine": [], "interval": []}
    for x, u in zip(held_out.total_x, held_out.total_u, strict=True):
        Da, Dm = model_uncertainty(env.true_model, env.nominal_model, x)
        a = rng.normal(size=6)
        truth = a @ (Da + Dm @ u)
        for name, source in (("affine", affine), ("interval", interval)):
            b = source.row_bounds(x, a[None], 2.0)
            slack[name].append(truth - (b.drift_lower[0] + b.m[0] @ u - b.rho[0] @ np.abs(u)))
    covered = {k: float(np.mean(np.array(v) >= 0)) for k, v in slack.items()}
    widths = {k: float(np.median(v)) for k, v in slack.items()}
    print(f"held-out lower-bound coverage {covered}, median slack {widths}")
    assert covered["affine"] >= 0.97
    assert widths["affine"] < 0.5 * widths["interval"]


def test_triangle_bound_is_never_tighter_than_the_exact_cone(
    affine: AffineGPUncertainty, held_out: UncertaintyDataset
) -> None:
    rng = np.random.default_rng(1)
    for x in held_out.total_x[:20]:
        A = rng.normal(size=(3, 6))
        bounds = affine.row_bounds(x, A, 2.0)
        beta, cov = affine.gp.posterior(x).row(A)
        for _ in range(10):
            u = rng.uniform(-1, 1, 6) * 20.0
            y = np.concatenate([[1.0], u])
            exact = beta @ y - 2.0 * np.sqrt(np.einsum("j,kjl,l->k", y, cov, y))
            linear = bounds.drift_lower + bounds.m @ u - bounds.rho @ np.abs(u)
            assert np.all(linear <= exact + 1e-12)


def test_file_round_trip_and_kind_dispatch(
    affine: AffineGPUncertainty, data: UncertaintyDataset, tmp_path: Path
) -> None:
    path = tmp_path / "affine.npz"
    affine.save(path)
    loaded = load_uncertainty(path)
    assert isinstance(loaded, AffineGPUncertainty) and loaded.k_delta == affine.k_delta
    x, A = data.total_x[5], np.eye(6)[:2]
    for got, want in zip(
        loaded.row_bounds(x, A).__dict__.values(),
        affine.row_bounds(x, A).__dict__.values(),
        strict=True,
    ):
        np.testing.assert_array_equal(got, want)
    with pytest.raises(ValueError, match="load_uncertainty"):
        GPUncertainty.load(path)
    with np.load(path) as archive:
        arrays = {k: archive[k] for k in archive.files}
    arrays["gp/target_std"] = -arrays["gp/target_std"]
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="target_std"):
        load_uncertainty(tmp_path / "bad.npz")
    arrays["kind"] = np.array("mystery")
    np.savez(tmp_path / "kind.npz", **arrays)
    with pytest.raises(ValueError, match="kind"):
        load_uncertainty(tmp_path / "kind.npz")
