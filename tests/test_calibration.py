"""Split-conformal calibration of the affine GP: the scaling is exact, the quantile is the
conformal one, an overconfident GP is restored to its coverage on fresh queries, and the record
survives the model file."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.eval_config import EvalConfig
from gpcbf_gym.learning import (
    CALIBRATION_EXCITATION,
    AffineGPFitConfig,
    AffineGPUncertainty,
    UncertaintyDataset,
    calibrate_affine,
    collect,
    fit_affine_uncertainty,
    load_uncertainty,
)
from gpcbf_gym.learning.calibration import conformal_scale, normalised_errors
from gpcbf_gym.robot import model_uncertainty_along


@pytest.fixture(scope="module")
def env() -> ArmObstacleEnv:
    return ArmObstacleEnv(task="track")


@pytest.fixture(scope="module")
def affine(env: ArmObstacleEnv) -> AffineGPUncertainty:
    data = collect(env, PlannerPIDPolicy.from_env(env), episodes=1, stride=8, seed=0)
    return fit_affine_uncertainty(data, AffineGPFitConfig(n_max=150, n_hyper=150, iterations=30))


def _queries(env: ArmObstacleEnv, stride: int, seed: int) -> UncertaintyDataset:
    return collect(
        env,
        PlannerPIDPolicy.from_env(env),
        episodes=1,
        excitation=CALIBRATION_EXCITATION,
        stride=stride,
        seed=seed,
    )


def test_scaling_keeps_the_mean_and_scales_the_covariance_exactly(
    affine: AffineGPUncertainty, env: ArmObstacleEnv
) -> None:
    c = np.array([1.0, 2.0, 4.0, 1.5, 9.0, 1.2])
    scaled = affine.gp.scaled(c)
    np.testing.assert_array_equal(scaled.calibration, c)
    x = env.task.q0.tolist() + [0.1] * 6
    for point in (np.array(x), np.array(x) + 0.4):
        before, after = affine.gp.posterior(point), scaled.posterior(point)
        np.testing.assert_allclose(after.mean, before.mean, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(after.cov, c[:, None, None] * before.cov, rtol=1e-7, atol=1e-12)
    with pytest.raises(ValueError, match="scale"):
        affine.gp.scaled(np.array([1.0, 1.0, 0.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="scale"):
        affine.gp.scaled(np.ones(5))


def test_conformal_quantile_is_the_rank_ceil_m_plus_one_p() -> None:
    scores = np.tile(np.arange(1.0, 20.0)[:, None], (1, 6))  # m = 19 for every output
    scores[:, 1] *= 0.1  # all below k: no inflation
    scale, quantile = conformal_scale(scores, coverage=0.9, k=2.0)
    rank = math.ceil(20 * 0.9)  # 18
    assert quantile[0] == rank and quantile[1] == pytest.approx(0.1 * rank)
    assert scale[0] == pytest.approx((rank / 2.0) ** 2) and scale[1] == 1.0
    with pytest.raises(ValueError, match="cannot certify"):
        conformal_scale(scores[:10], coverage=0.95)
    for coverage in (0.0, 1.0, float("nan")):
        with pytest.raises(ValueError, match="coverage"):
            conformal_scale(scores, coverage=coverage)
    with pytest.raises(ValueError, match="shape"):
        conformal_scale(scores[:, 0])  # one joint's scores without the joint axis


def test_an_overconfident_gp_is_restored_to_its_coverage_on_fresh_queries(
    affine: AffineGPUncertainty, env: ArmObstacleEnv
) -> None:
    """A GP made overconfident (every variance / 25: 2 sigma is 0.4 of the fitted one) is
    calibrated on one held-out episode: there it then covers at least 95 % of ``Da`` and of
    ``Delta`` for every output (by construction), and on the queries of another episode far
    more than before (>= 90 %: a finite, time-correlated sample of the guarantee's
    expectation)."""
    shrunk = AffineGPUncertainty(affine.gp.scaled(np.full(6, 1 / 25)), affine.k_delta)
    held_out = _queries(env, 7, seed=1)
    calibrated, report = calibrate_affine(shrunk, held_out)
    assert np.all(report.scale >= 1.0) and np.any(report.scale > 1.0)
    assert report.samples == (len(held_out.drift_x), len(held_out.total_x))
    for data, min_coverage in ((held_out, 0.95), (_queries(env, 9, seed=2), 0.90)):
        da, delta = model_uncertainty_along(
            env.true_model, env.nominal_model, data.total_x, data.total_u
        )
        mu_a, sd_a, mu, sd = shrunk.predict_error(data.total_x, data.total_u)
        mu_a2, sd_a2, mu2, sd2 = calibrated.predict_error(data.total_x, data.total_u)
        np.testing.assert_allclose(mu2, mu, atol=1e-8 * np.abs(mu).max())
        np.testing.assert_allclose(mu_a2, mu_a, atol=1e-8 * np.abs(mu_a).max())
        before = np.abs(delta - mu) <= 2 * sd
        after = np.abs(delta - mu2) <= 2 * sd2
        assert np.all(after.mean(axis=0) >= min_coverage) and after.mean() > before.mean() + 0.2
        assert np.all(np.mean(np.abs(da - mu_a2) <= 2 * sd_a2, axis=0) >= min_coverage)
        assert np.all(sd2 >= sd) and np.all(sd_a2 >= sd_a)
    again, second = calibrate_affine(calibrated, held_out)  # the same samples: nothing new
    np.testing.assert_allclose(second.scale, 1.0)
    np.testing.assert_allclose(again.gp.calibration, calibrated.gp.calibration)


def test_normalised_errors_check_their_input(affine: AffineGPUncertainty) -> None:
    x, u, r = np.zeros((3, 12)), np.zeros((3, 6)), np.zeros((3, 6))
    assert normalised_errors(affine.gp, x, u, r).shape == (3, 6)
    with pytest.raises(ValueError, match="x \\(m, 2 n\\)"):
        normalised_errors(affine.gp, x[:, :6], u, r)
    with pytest.raises(ValueError, match="6-joint arm, the samples of 5"):
        normalised_errors(affine.gp, x[:, :10], u[:, :5], r[:, :5])
    r[1, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        normalised_errors(affine.gp, x, u, r)


def test_the_calibration_record_survives_the_model_file(
    affine: AffineGPUncertainty, tmp_path: Path
) -> None:
    c = np.array([1.0, 2.0, 1.0, 1.0, 3.0, 1.0])
    model = AffineGPUncertainty(affine.gp.scaled(c), affine.k_delta)
    model.save(tmp_path / "calibrated.npz")
    loaded = load_uncertainty(tmp_path / "calibrated.npz")
    np.testing.assert_array_equal(loaded.gp.calibration, c)
    x = np.r_[np.zeros(6), np.full(6, 0.2)]
    np.testing.assert_allclose(loaded.gp.posterior(x).cov, model.gp.posterior(x).cov, rtol=1e-9)
    with np.load(tmp_path / "calibrated.npz") as archive:  # a file from before calibration
        arrays = {k: archive[k] for k in archive.files if k != "gp/calibration"}
    np.savez(tmp_path / "old.npz", **arrays)
    np.testing.assert_array_equal(load_uncertainty(tmp_path / "old.npz").gp.calibration, 1.0)


def test_eval_config_rejects_bad_calibration_options() -> None:
    with pytest.raises(ValueError, match="calibration_episodes"):
        EvalConfig(calibration_episodes=-1)
    with pytest.raises(ValueError, match="affine"):
        EvalConfig(calibration_episodes=1, gp_model="interval")
