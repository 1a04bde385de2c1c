"""The affine-kernel GP: its cached posterior is GPyTorch's, its bounds are sound and tighter
than the interval bounds, and its file round-trips and is validated."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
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
from gpcbf_gym.learning.affine_gp import fit_affine_gp
from gpcbf_gym.learning.gp import LOG_TINY, STATE_SCALES
from gpcbf_gym.robot import model_uncertainty

STATE_SCALES_FAR = 40.0
"""A state this many times a held-out one: far enough for exponents below -600."""


@pytest.fixture(scope="module")
def env() -> ArmObstacleEnv:
    return ArmObstacleEnv(task="track", payload_kg=0.5, mass_scale=0.7)


@pytest.fixture(scope="module")
def data(env: ArmObstacleEnv) -> UncertaintyDataset:
    return collect(env, PlannerPIDPolicy.from_env(env), episodes=1, stride=6, seed=0)


@pytest.fixture(scope="module")
def held_out(env: ArmObstacleEnv) -> UncertaintyDataset:
    return collect(env, PlannerPIDPolicy.from_env(env), episodes=1, stride=11, seed=100)


@pytest.fixture(scope="module")
def affine(data: UncertaintyDataset) -> AffineGPUncertainty:
    return fit_affine_uncertainty(data, AffineGPFitConfig(n_max=200, iterations=40))


def test_posterior_equals_gpytorch(
    affine: AffineGPUncertainty, held_out: UncertaintyDataset
) -> None:
    _assert_posterior_is_gpytorchs(affine, held_out)


def _assert_posterior_is_gpytorchs(
    model: AffineGPUncertainty, held_out: UncertaintyDataset
) -> None:
    """The cached posterior's mean and std of ``Delta`` equal GPyTorch's on 15 held-out states."""
    X, U = held_out.total_x[:15], held_out.total_u[:15]
    mean_ref, std_ref = model.gp.predict_gpytorch(X, U)
    _, _, mean, std = model.predict_error(X, U)
    scale = model.gp.target_std
    np.testing.assert_allclose(mean / scale, mean_ref / scale, atol=1e-7)
    np.testing.assert_allclose(std / scale, std_ref / scale, atol=1e-7)


def test_bounds_cover_the_truth_and_are_tighter_than_the_interval_bounds(
    env: ArmObstacleEnv,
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
        for g, w in zip(*((v if isinstance(v, tuple) else (v,)) for v in (got, want)), strict=True):
            np.testing.assert_array_equal(g, w)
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


@pytest.mark.parametrize(
    "suffix, value, match",
    [
        ("raw_noise_constraint.lower_bound", -1e-4, "finite and > 0"),  # noise may go < 0
        ("raw_noise_constraint.lower_bound", np.inf, "finite and > 0"),
        ("raw_noise_constraint.upper_bound", 1.0, "upper_bound was edited"),
        ("raw_outputscale_constraint.upper_bound", 1e3, "upper_bound was edited"),
        ("raw_outputscale_constraint.lower_bound", -np.inf, "lower_bound was edited"),
        ("raw_lengthscale_constraint.upper_bound", np.inf, "upper_bound was edited"),
        ("raw_lengthscale_constraint.lower_bound", 0.0, "lower_bound was edited"),
    ],
)
def test_edited_hyperparameter_bounds_are_refused(
    affine: AffineGPUncertainty, tmp_path: Path, suffix: str, value: float, match: str
) -> None:
    """A model file whose constraint bounds were edited does not load (only the noise floor the
    fit used is the file's, and it must stay positive); the untouched file loads."""
    path = tmp_path / "affine.npz"
    affine.save(path)
    with np.load(path) as archive:
        arrays = {k: archive[k] for k in archive.files}
    keys = [k for k in arrays if k.endswith(suffix)]
    assert keys, suffix
    for key in keys:
        arrays[key] = np.full_like(arrays[key], value)
    np.savez(tmp_path / "edited.npz", **arrays)
    with pytest.raises(ValueError, match=match):
        load_uncertainty(tmp_path / "edited.npz")
    load_uncertainty(path)


def test_centred_bounds_are_exact_at_their_centre_and_inner_elsewhere(
    affine: AffineGPUncertainty, held_out: UncertaintyDataset
) -> None:
    rng = np.random.default_rng(2)
    for x, u_c in zip(held_out.total_x[:15], held_out.total_u[:15], strict=True):
        A = rng.normal(size=(2, 6))
        centred = affine.row_bounds(x, A, 2.0, centre=u_c)
        tangent = affine.row_bounds(x, A, 2.0, centre=u_c, gradient=True)
        exact_at_centre = centred.cone_lower(u_c)
        assert exact_at_centre is not None
        np.testing.assert_allclose(centred.lower(u_c), exact_at_centre, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(tangent.lower(u_c), exact_at_centre, rtol=1e-10, atol=1e-10)
        for _ in range(10):
            u = u_c + rng.normal(0.0, 5.0, 6)
            exact = centred.cone_lower(u)
            assert exact is not None
            assert np.all(centred.lower(u) <= exact + 1e-10)
            # the tangent is an inner bound wherever its own value stays >= 0
            assert tangent.cone is not None
            cov = tangent.cone[1]
            y, y_c = np.concatenate([[1.0], u]), np.concatenate([[1.0], u_c])
            phi_c = np.sqrt(np.einsum("j,kjl,l->k", y_c, cov, y_c))
            slope = np.einsum("kjl,l->kj", cov, y_c) / phi_c[:, None]
            holds = phi_c + slope @ (y - y_c) >= 0
            assert np.all((tangent.lower(u) <= exact + 1e-10) | ~holds)


def test_filter_meets_the_exact_cone_near_the_cone_programs_optimum(
    env: ArmObstacleEnv, affine: AffineGPUncertainty
) -> None:
    from gpcbf_gym.rollout import rollout
    from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter, solve_cone_qp

    trajectory = rollout(env, PlannerPIDPolicy.from_env(env))
    filters = {
        centre: GPHOCBFFilter(
            env.nominal_model,
            [env.obstacle],
            affine,
            FilterConfig(bound_centre=centre),
            control_dt=env.control_dt,
        )
        for centre in ("nominal", "origin")
    }
    costs: dict[str, list[float]] = {"nominal": [], "origin": [], "cone": []}
    for x, u_nom in zip(trajectory.x[::5], trajectory.u_nominal[::5], strict=True):
        answers = {name: f.filter(x, u_nom) for name, f in filters.items()}
        if all(report.solver_status == "inactive" for _, report in answers.values()):
            continue
        f = filters["nominal"]
        rows = f.rows(x, np.clip(u_nom, -f.limits, f.limits))
        W = f._cost_weight(rows)
        u_cone = solve_cone_qp(rows, u_nom, W, f.limits)
        u, report = answers["nominal"]
        if not report.solver_status.startswith("optimal") or u_cone is None:
            continue
        assert np.all(rows.cone_margin(u) >= -1e-7)  # the applied torque meets the exact cone
        for name, v in (("nominal", u), ("origin", answers["origin"][0]), ("cone", u_cone)):
            costs[name].append(float((v - u_nom) @ W @ (v - u_nom)))
    cost = {name: np.array(v) for name, v in costs.items()}
    assert len(cost["cone"]) >= 10
    scale = 1e-9 * max(1.0, float(cost["origin"].max()))
    assert np.all(cost["nominal"] <= cost["origin"] + scale)  # the origin form is one candidate
    # inner approximations are never cheaper than the cone, up to the cone solver's and the
    # margin's tolerances (the filter's answer may sit 1e-7 outside a row: on steps whose cost
    # is ~1e-6, i.e. barely active, that alone moves the cost by ~1e-7)
    assert np.all(cost["cone"] <= cost["nominal"] * (1 + 1e-4) + max(scale, 1e-6))
    print({name: float(np.median(v)) for name, v in cost.items()})


@pytest.fixture(scope="module")
def state_gain(data: UncertaintyDataset) -> AffineGPUncertainty:
    config = AffineGPFitConfig(n_max=200, iterations=20, gain_kernel="state")
    return fit_affine_uncertainty(data, config)


def test_pose_gain_kernel_is_gpytorchs_and_ignores_joint_speeds(
    affine: AffineGPUncertainty,
    state_gain: AffineGPUncertainty,
    held_out: UncertaintyDataset,
    tmp_path: Path,
) -> None:
    pose_gain = affine  # the default
    assert AffineGPFitConfig().gain_kernel == "pose"
    _assert_posterior_is_gpytorchs(state_gain, held_out)  # the pose default is checked above
    x = held_out.total_x[0]
    faster = x.copy()
    faster[6:] += 0.7
    for gp, ignores in ((pose_gain.gp, True), (state_gain.gp, False)):
        a, b = gp.posterior(x), gp.posterior(faster)
        same_gain = np.allclose(a.mean[:, 1:], b.mean[:, 1:], rtol=0, atol=1e-12) and np.allclose(
            a.cov[:, 1:, 1:], b.cov[:, 1:, 1:], rtol=0, atol=1e-12
        )
        assert same_gain is ignores
        assert not np.allclose(a.mean[:, 0], b.mean[:, 0])  # the drift sees the speeds
    path = tmp_path / "pose.npz"
    pose_gain.save(path)
    loaded = load_uncertainty(path)
    assert loaded.gp.pose_gain and not state_gain.gp.pose_gain
    np.testing.assert_array_equal(loaded.gp.posterior(x).cov, pose_gain.gp.posterior(x).cov)
    with pytest.raises(ValueError, match="gain_kernel"):
        AffineGPFitConfig(gain_kernel="speed")
    # a file written before the option has no pose_gain: it is the state kernels it was fitted with
    state_path = tmp_path / "state.npz"
    state_gain.save(state_path)
    with np.load(state_path) as archive:
        arrays = {k: archive[k] for k in archive.files if k != "gp/pose_gain"}
    np.savez(tmp_path / "old.npz", **arrays)
    old = load_uncertainty(tmp_path / "old.npz")
    assert not old.gp.pose_gain
    np.testing.assert_array_equal(old.gp.posterior(x).cov, state_gain.gp.posterior(x).cov)


def test_kernel_values_are_the_kernels_near_and_far_without_subnormal_numbers(
    affine: AffineGPUncertainty, held_out: UncertaintyDataset
) -> None:
    """``query_kernels`` (one product, per-point terms cached) equals the ARD kernel written out,
    near the data (no clip needed there) and far from it, where exponents below -600 are
    clipped so that no subnormal number (100x slower arithmetic) comes out."""
    gp = affine.gp
    h = gp.hyperparameters()
    inverse = gp.state_mask[None] / h["lengthscale"] ** 2  # (6, 7, 12)
    far = held_out.total_x[0] * STATE_SCALES_FAR
    for x in (*held_out.total_x[:3], far):
        d = x / STATE_SCALES - gp.training_states  # (N, 12)
        exponent = np.log(h["outputscale"])[:, :, None] - 0.5 * np.einsum(
            "ijd,nd->ijn", inverse, d * d
        )
        reference = np.exp(np.maximum(exponent, LOG_TINY))
        ours = gp.query_kernels(x)
        np.testing.assert_allclose(ours, reference, rtol=1e-9, atol=0)
        assert np.all(ours >= np.finfo(np.float64).tiny)
    assert np.exp(exponent).min() < np.exp(LOG_TINY)  # the far state needed the clip
    near = held_out.total_x[1]
    C = gp.query_covariances(near)
    K = gp.query_kernels(near)
    np.testing.assert_allclose(C, K * gp.training_coordinates[None], rtol=1e-12, atol=0)
    # the step's kernel values: the drifts' at every point, the gains' where there is a torque
    gains = gp.gain_points
    Y = gp.training_coordinates
    assert 0 < len(gains) < gp.n_train  # the data have both kinds of samples
    np.testing.assert_array_equal(np.flatnonzero(np.any(Y[1:] != 0.0, axis=0)), gains)
    assert np.all(C[:, 1:, np.setdiff1d(np.arange(gp.n_train), gains)] == 0.0)
    for x in (near, far):
        step = gp.kernels_at(x)
        full = gp.query_kernels(x)
        np.testing.assert_allclose(step.drift, full[:, 0], rtol=1e-12, atol=0)
        np.testing.assert_allclose(
            step.gain.reshape(6, 6, -1), full[:, 1:, gains], rtol=1e-12, atol=0
        )
    y = gp.kernel_coordinates(held_out.total_u[2])
    fresh = held_out.total_x[2] + 0.01  # only its kernel values are cached: no C formed
    want = np.einsum("ijn,j->in", gp.query_covariances(fresh), y)
    np.testing.assert_allclose(gp.compound_row(fresh, y), want, rtol=1e-12)
    gp.kernel_rows(fresh)  # now C is cached too
    np.testing.assert_allclose(gp.compound_row(fresh, y), want, rtol=1e-12)


def test_query_features_are_the_full_triangular_products(
    affine: AffineGPUncertainty, held_out: UncertaintyDataset
) -> None:
    """``V = L^-1 C^T`` of a query from the drift column's matrix-vector product and the gain
    columns' product with ``L^-1`` at the points with a torque equals the full triangular
    product (:meth:`AffineGP.features`) to rounding, on states near the data and far from it;
    the data hold points without a torque, so the shortcut is taken."""
    gp = affine.gp
    assert 0 < len(gp.gain_points) < gp.n_train
    rng = np.random.default_rng(4)
    for x in [*held_out.total_x[:5], *(held_out.total_x[:3] + rng.normal(0.0, 0.5, (3, 12)))]:
        C = gp.query_covariances(x)
        full = gp.features(C.transpose(0, 2, 1))
        scale = np.abs(full).max()
        np.testing.assert_allclose(gp.query_features(C), full, rtol=0.0, atol=1e-12 * scale)
        _, _, V = gp.training_rows(x)  # the exact rows read the shortcut
        np.testing.assert_allclose(V, full, rtol=0.0, atol=1e-12 * scale)


def test_a_gp_of_drift_samples_alone_has_no_gain_points_and_still_answers() -> None:
    """With no torque in the data (``u = 0`` everywhere) the gain kernels meet no training
    point: the step's kernel values, the mean, the screen's levels and the exact rows still
    agree with the full kernel values (the gains' covariances with the data are zero)."""
    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 0.5, (40, 12))
    r = np.sin(x[:, :6]) + 0.01 * rng.normal(size=(40, 6))
    gp = fit_affine_gp(x, np.zeros((40, 6)), r, AffineGPFitConfig(iterations=2))
    assert len(gp.gain_points) == 0
    query = x[3] + 0.05
    step = gp.kernels_at(query)
    assert step.gain.shape == (36, 0)
    np.testing.assert_allclose(step.drift, gp.query_kernels(query)[:, 0], rtol=1e-12)
    _, C, V = gp.training_rows(query)
    assert np.all(C[:, 1:] == 0.0)
    assert np.all(V[:, :, 1:] == 0.0)
    np.testing.assert_allclose(V, gp.features(C.transpose(0, 2, 1)), rtol=1e-12, atol=1e-15)
    u = np.full(6, 3.0)
    for level in range(gp.screening_levels):
        mean, variance, _ = gp.screening_moments(query + 0.01, u, level)
        np.testing.assert_allclose(mean, gp.screening_posterior(query + 0.01, level).mean)
        assert np.all(variance > 0.0)
    exact = gp.posterior(query)
    np.testing.assert_allclose(exact.mean[:, 1:], 0.0, atol=1e-12)  # no data on the gains
