"""Data collection, exact GPs and the uncertainty bounds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gpcbf_gym.agents import PIDGains, PlannerPIDPolicy
from gpcbf_gym.barrier import barrier_terms
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import (
    EXCITATION_PRESETS,
    GPFitConfig,
    GPUncertainty,
    UncertaintyDataset,
    collect,
    fit_gp,
    fit_uncertainty,
)
from gpcbf_gym.learning.gp import STATE_SCALES
from gpcbf_gym.learning.plots import coverage, plot_estimates
from gpcbf_gym.robot import model_uncertainty, model_uncertainty_along

FIT = GPFitConfig(n_max=250, iterations=50, seed=0)


@pytest.fixture(scope="module")
def env() -> ArmObstacleEnv:
    return ArmObstacleEnv(task="track")


@pytest.fixture(scope="module")
def data(env: ArmObstacleEnv) -> UncertaintyDataset:
    return collect(env, PlannerPIDPolicy.from_env(env), episodes=2, stride=5, seed=0)


@pytest.fixture(scope="module")
def uncertainty(data: UncertaintyDataset) -> GPUncertainty:
    return fit_uncertainty(data, FIT)


@pytest.fixture(scope="module")
def held_out(env: ArmObstacleEnv) -> UncertaintyDataset:
    """States not used for fitting: another seed, and a softer PID that tracks differently."""
    soft = PlannerPIDPolicy.from_env(
        env,
        gains=PIDGains(
            kp=tuple(np.array([0.17, 0.32, 0.11, 0.006, 0.005, 0.005]) * 15.0**2),
            kd=tuple(np.array([0.17, 0.32, 0.11, 0.006, 0.005, 0.005]) * 30.0),
            ki=tuple(np.array([0.17, 0.32, 0.11, 0.006, 0.005, 0.005]) * 15.0**3 / 8),
        ),
    )
    same = collect(env, PlannerPIDPolicy.from_env(env), episodes=1, stride=9, seed=100)
    return same.merge(collect(env, soft, episodes=1, stride=9, seed=200))


def true_total(env: ArmObstacleEnv, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    return model_uncertainty_along(env.true_model, env.nominal_model, X, U)[1]


def test_collected_residuals_are_the_true_model_error(
    env: ArmObstacleEnv, data: UncertaintyDataset
) -> None:
    assert len(data) == 2 * 300
    truth = true_total(env, data.drift_x[:50], np.zeros((50, 6)))
    np.testing.assert_allclose(data.drift_r[:50], truth, atol=1e-6)
    truth = true_total(env, data.total_x[:50], data.total_u[:50])
    np.testing.assert_allclose(data.total_r[:50], truth, atol=1e-6)
    assert np.std(data.total_u[:, 0]) > 5.0  # torque excitation is on


def test_paper_preset_samples_only_the_visited_curve(env: ArmObstacleEnv) -> None:
    policy = PlannerPIDPolicy.from_env(env)
    paper = collect(env, policy, excitation=EXCITATION_PRESETS["paper"], stride=50, seed=0)
    visited = collect(env, policy, excitation=EXCITATION_PRESETS["paper"], stride=50, seed=9)
    np.testing.assert_array_equal(paper.drift_x, visited.drift_x)  # no perturbation at all
    np.testing.assert_array_equal(paper.drift_x, paper.total_x)


def _reference_posterior(gp, X_query):  # type: ignore[no-untyped-def]
    """Plain numpy Cholesky GP with the fitted hyperparameters (independent of the module)."""
    h = gp.hyperparameters()
    X = gp.model.train_inputs[0][0].detach().numpy()
    Y = gp.model.train_targets.detach().numpy()
    Xq = X_query / gp.input_scales
    means, stds = [], []
    for i in range(6):
        ell, s2, noise, c = h["lengthscale"][i], h["outputscale"][i], h["noise"][i], h["mean"][i]

        def k(A, B, ell=ell, s2=s2):  # type: ignore[no-untyped-def]
            d = (A[:, None, :] - B[None, :, :]) / ell
            return s2 * np.exp(-0.5 * (d**2).sum(-1))

        L = np.linalg.cholesky(k(X, X) + noise * np.eye(len(X)))
        alpha = np.linalg.solve(L.T, np.linalg.solve(L, Y[i] - c))
        Ks = k(Xq, X)
        V = np.linalg.solve(L, Ks.T)
        means.append(c + Ks @ alpha)
        stds.append(np.sqrt(np.maximum(s2 - (V**2).sum(0), 0.0)))
    mean = gp.target_mean + gp.target_std * np.array(means).T
    return mean, gp.target_std * np.array(stds).T


def test_gp_matches_a_plain_cholesky_computation(
    uncertainty: GPUncertainty, held_out: UncertaintyDataset
) -> None:
    for gp, inputs in (
        (uncertainty.drift_gp, held_out.drift_x[:40]),
        (uncertainty.total_gp, held_out.total_z[:40]),
    ):
        ref_mean, ref_std = _reference_posterior(gp, inputs)
        scale = gp.target_std
        for mean, std in (gp.predict(inputs), gp.predict_gpytorch(inputs)):
            np.testing.assert_allclose(mean / scale, ref_mean / scale, atol=1e-8)
            np.testing.assert_allclose(std / scale, ref_std / scale, atol=1e-8)


def test_gp_fits_a_known_function() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, (150, 2))
    y = np.column_stack([np.sin(x[:, 0]) * (i + 1) + 0.1 * x[:, 1] for i in range(6)])
    gp = fit_gp(x, y, np.ones(2), GPFitConfig(n_max=150, iterations=80))
    xq = rng.uniform(-1.5, 1.5, (50, 2))
    truth = np.column_stack([np.sin(xq[:, 0]) * (i + 1) + 0.1 * xq[:, 1] for i in range(6)])
    mean, std = gp.predict(xq)
    assert np.max(np.abs(mean - truth)) < 0.05
    assert np.all(std < 0.1)
    _, far_std = gp.predict(np.array([[40.0, 40.0]]))
    assert np.all(far_std > 0.5 * gp.target_std)  # back at the prior away from the data


def test_coverage_on_held_out_states(
    env: ArmObstacleEnv, uncertainty: GPUncertainty, held_out: UncertaintyDataset
) -> None:
    n = len(held_out)
    drift_cov = coverage(
        uncertainty.drift_gp, held_out.drift_x, true_total(env, held_out.drift_x, np.zeros((n, 6)))
    )
    total_cov = coverage(
        uncertainty.total_gp,
        held_out.total_z,
        true_total(env, held_out.total_x, held_out.total_u),
    )
    inside = []
    for x in held_out.total_x:
        kin = env.nominal_model.tool_kinematics(x[:6], x[6:])
        a = barrier_terms(env.obstacle, kin, x[6:]).a
        _, Dm = model_uncertainty(env.true_model, env.nominal_model, x)
        Q, R = uncertainty.gain_interval(x, a)
        inside.append((Q <= a @ Dm) & (a @ Dm <= R))
    gain_cov = float(np.mean(inside))
    print(
        f"held-out coverage (n={n}): Da {drift_cov:.3f}, Delta {total_cov:.3f}, "
        f"Q <= grad_b Dm <= R {gain_cov:.3f}"
    )
    assert drift_cov >= 0.9 and total_cov >= 0.9 and gain_cov >= 0.9


def test_save_load_round_trip(
    uncertainty: GPUncertainty, held_out: UncertaintyDataset, tmp_path: Path
) -> None:
    path = tmp_path / "model.gpu"
    uncertainty.save(path)
    loaded = GPUncertainty.load(path)
    assert loaded.k_delta == uncertainty.k_delta
    np.testing.assert_array_equal(loaded.query_torques, uncertainty.query_torques)
    x = held_out.total_x[3]
    a = np.arange(1.0, 7.0)
    for got, want in zip(
        loaded.row_bounds(x, a[None]).__dict__.values(),
        uncertainty.row_bounds(x, a[None]).__dict__.values(),
        strict=True,
    ):
        np.testing.assert_array_equal(got, want)


def test_save_replaces_atomically(
    uncertainty: GPUncertainty, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "model.npz"
    path.write_bytes(b"an older file")
    uncertainty.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["model.npz"]  # no partial file left
    saved = path.read_bytes()

    def disk_full(*args: object, **kwargs: object) -> None:
        raise OSError("No space left on device")

    monkeypatch.setattr(np, "savez", disk_full)
    with pytest.raises(OSError, match="No space"):
        uncertainty.save(path)
    assert path.read_bytes() == saved  # the failed write lost nothing
    assert [p.name for p in tmp_path.iterdir()] == ["model.npz"]


def test_bad_files_raise(uncertainty: GPUncertainty, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        GPUncertainty.load(tmp_path / "missing.npz")
    good = tmp_path / "good.npz"
    uncertainty.save(good)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(ValueError, match="not a readable"):
        GPUncertainty.load(truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"\x00not a zip at all" * 10)
    with pytest.raises(ValueError):
        GPUncertainty.load(garbage)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros(3))
    with pytest.raises(ValueError, match="not a gpcbf-gym-uncertainty file"):
        GPUncertainty.load(foreign)
    with np.load(good) as archive:
        arrays = {k: archive[k] for k in archive.files}
    arrays["version"] = np.array(99)
    future = tmp_path / "future.npz"
    np.savez(future, **arrays)
    with pytest.raises(ValueError, match="version"):
        GPUncertainty.load(future)
    del arrays["total/train_x"]
    arrays["version"] = np.array(1)
    broken = tmp_path / "broken.npz"
    np.savez(broken, **arrays)
    with pytest.raises(ValueError, match="incomplete"):
        GPUncertainty.load(broken)


def test_query_torques_must_lie_in_the_data(uncertainty: GPUncertainty) -> None:
    with pytest.raises(ValueError, match="inside the sampled torque range"):
        GPUncertainty(uncertainty.drift_gp, uncertainty.total_gp, 2.0, np.full(6, 500.0))
    with pytest.raises(ValueError, match="non-zero"):
        GPUncertainty(uncertainty.drift_gp, uncertainty.total_gp, 2.0, np.zeros(6))
    with pytest.raises(ValueError, match="k_delta"):
        GPUncertainty(uncertainty.drift_gp, uncertainty.total_gp, -1.0)


def test_gp_rejects_bad_input(uncertainty: GPUncertainty) -> None:
    with pytest.raises(ValueError, match="shape"):
        uncertainty.drift_gp.predict(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="finite"):
        uncertainty.drift_gp.predict(np.full((1, 12), np.nan))
    with pytest.raises(ValueError, match="fit_gp"):
        fit_gp(np.zeros((5, 12)), np.zeros((4, 3)), STATE_SCALES)  # 4 targets for 5 inputs
    with pytest.raises(ValueError, match="fit_gp"):
        fit_gp(np.zeros((5, 12)), np.zeros((5, 6)), STATE_SCALES[:10])


def test_dataset_save_merge_and_validation(data: UncertaintyDataset, tmp_path: Path) -> None:
    path = tmp_path / "data.npz"
    data.save(path)
    loaded = UncertaintyDataset.load(path)
    np.testing.assert_array_equal(loaded.total_z, data.total_z)
    merged = loaded.merge(UncertaintyDataset.empty()).merge(data)
    assert len(merged) == 2 * len(data)
    with pytest.raises(ValueError, match="shape"):
        UncertaintyDataset(
            np.zeros((3, 11)),
            np.zeros((3, 6)),
            np.zeros((3, 12)),
            np.zeros((3, 6)),
            np.zeros((3, 6)),
        )
    with pytest.raises(ValueError, match="length"):
        UncertaintyDataset(
            np.zeros((3, 12)),
            np.zeros((2, 6)),
            np.zeros((3, 12)),
            np.zeros((3, 6)),
            np.zeros((3, 6)),
        )
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="not a gpcbf-gym dataset"):
        UncertaintyDataset.load(bad)


def test_plot_has_six_panels_and_saves(tmp_path: Path) -> None:
    t = np.linspace(0, 1, 20)
    figure = plot_estimates(
        t, np.zeros((20, 6)), np.ones((20, 6)), np.zeros((20, 6)), "Estimates of D_a", "D_a"
    )
    assert len(figure.axes) == 6
    figure.savefig(tmp_path / "fig.png")
    assert (tmp_path / "fig.png").stat().st_size > 10_000


def _corrupt(arrays: dict, key: str, value: object) -> dict:
    return {**arrays, key: np.asarray(value)}


@pytest.mark.parametrize(
    ("key", "make", "field"),
    [
        ("drift/target_std", lambda a: np.full(6, np.nan), "target_std"),
        ("drift/target_std", lambda a: -a, "target_std"),
        ("total/target_mean", lambda a: np.full(6, np.nan), "target_mean"),
        ("total/input_scales", lambda a: np.zeros_like(a), "input_scales"),
        ("total/input_scales", lambda a: a[:5], "input_scales"),
        ("drift/train_x", lambda a: np.where(a == a.flat[0], np.inf, a), "train_x"),
        ("drift/train_y", lambda a: a.astype(str), "train_y"),
        ("query_torques", lambda a: a.astype(complex), "query_torques"),
        ("query_torques", lambda a: np.ones(6, bool), "query_torques"),
        (
            "total/param/covar_module.base_kernel.raw_lengthscale",
            lambda a: a * np.nan,
            "lengthscale",
        ),
        ("drift/param/likelihood.noise_covar.raw_noise", lambda a: a[:3], "hyperparameters"),
        ("version", lambda a: np.array([1, 1]), "version"),
        ("version", lambda a: np.array("1"), "version"),
        ("meta", lambda a: np.array('{"k_delta": "two"}'), "k_delta"),
    ],
)
def test_invalid_model_fields_are_rejected_by_name(
    uncertainty: GPUncertainty, tmp_path: Path, key: str, make: object, field: str
) -> None:
    """Before validation a negative std was accepted (and inverted the robust bound), a version
    tag stored as an array raised TypeError."""
    good = tmp_path / "good.npz"
    uncertainty.save(good)
    with np.load(good) as archive:
        arrays = {k: archive[k] for k in archive.files}
    bad = tmp_path / "bad.npz"
    np.savez(bad, **_corrupt(arrays, key, make(arrays[key])))  # type: ignore[operator]
    with pytest.raises(ValueError, match=field):
        GPUncertainty.load(bad)


def test_a_dataset_knows_its_arm(tmp_path: Path) -> None:
    """Samples of a 7-joint arm need its torque limits, keep its name through a file, and do
    not merge with another arm's."""
    limits = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
    x, a = np.zeros((3, 14)), np.ones((3, 7))
    with pytest.raises(ValueError, match="7-joint arm needs its torque_limits"):
        UncertaintyDataset(x, a, x, a, a, robot="panda")
    panda = UncertaintyDataset(x, a, x, a, a, robot="panda", torque_limits=limits)
    assert panda.n_joints == 7 and panda.total_z.shape == (3, 21)
    path = tmp_path / "panda.npz"
    panda.save(path)
    loaded = UncertaintyDataset.load(path)
    assert loaded.robot == "panda"
    np.testing.assert_array_equal(loaded.limits, limits)
    with pytest.raises(ValueError, match="cannot merge samples of 'ur3' into 'panda'"):
        loaded.merge(UncertaintyDataset.empty())
    with pytest.raises(ValueError, match="torque_limits must be 7"):
        UncertaintyDataset(x, a, x, a, a, robot="panda", torque_limits=limits[:6])


def test_both_gp_models_fit_any_number_of_joints(tmp_path: Path) -> None:
    """A 5-joint arm's samples (synthetic: Da = 0.1 q, Dm = 0.01 I) fit the interval and the
    affine model; rows have 5 torque columns; the files keep the arm's name."""
    from gpcbf_gym.learning import AffineGPFitConfig, fit_affine_uncertainty, load_uncertainty

    rng = np.random.default_rng(0)
    limits = np.full(5, 10.0)
    x = rng.uniform(-1.0, 1.0, (60, 10))
    u = rng.uniform(-2.0, 2.0, (60, 5))
    data = UncertaintyDataset(
        x, 0.1 * x[:, :5], x, u, 0.1 * x[:, :5] + 0.01 * u, robot="so101", torque_limits=limits
    )
    A = rng.normal(size=(3, 5))
    interval = fit_uncertainty(data, GPFitConfig(n_max=40, iterations=3))
    assert interval.query_torques.shape == (5,) and np.all(np.abs(interval.query_torques) <= 1.0)
    affine = fit_affine_uncertainty(data, AffineGPFitConfig(n_max=60, iterations=3))
    assert affine.n_joints == 5
    np.testing.assert_allclose(affine.gp.torque_scales, 0.25 * limits)
    for model in (interval, affine):
        bounds = model.row_bounds(x[0], A)
        assert bounds.m.shape == (3, 5) and bounds.rho.shape == (3, 5)
        path = tmp_path / f"{type(model).__name__}.npz"
        model.save(path)
        assert load_uncertainty(path).robot == "so101"
