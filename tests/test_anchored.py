"""The anchored posterior (a Galerkin projection of the affine GP's exact posterior): its mean is
the exact one, its covariance never below the exact one (in the PSD order, on states near and far
from the data, with and without the online window), exact at an anchor, reproducible with a
worker thread, and it is saved and loaded with its kind."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import (
    AffineGPFitConfig,
    AffineGPUncertainty,
    AnchoredConfig,
    AnchoredProjection,
    NominalUncertainty,
    UncertaintyDataset,
    collect,
    fit_affine_uncertainty,
    load_uncertainty,
    with_posterior,
)
from gpcbf_gym.learning.affine_gp import AffinePosterior
from gpcbf_gym.learning.anchored import predicted_state
from gpcbf_gym.learning.conditioning import ConditioningWindow
from gpcbf_gym.learning.gp import STATE_SCALES
from gpcbf_gym.learning.model_file import read_model_file, write_model_file
from gpcbf_gym.rollout import rollout
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter


@pytest.fixture(scope="module")
def env() -> ArmObstacleEnv:
    return ArmObstacleEnv(task="track", payload_kg=0.3, mass_scale=0.7, episode_s=1.0)


@pytest.fixture(scope="module")
def data(env: ArmObstacleEnv) -> UncertaintyDataset:
    return collect(env, PlannerPIDPolicy.from_env(env), episodes=1, stride=2, seed=0)


@pytest.fixture(scope="module")
def affine(data: UncertaintyDataset) -> AffineGPUncertainty:
    return fit_affine_uncertainty(data, AffineGPFitConfig(n_max=300, iterations=20))


@pytest.fixture(scope="module")
def path(env: ArmObstacleEnv) -> np.ndarray:
    """States in the order a filter meets them: a closed-loop episode shifted off the data
    (0.02 rad, 0.1 rad/s), then a smooth walk far from it (poses 1 rad, speeds 3 rad/s off)."""
    env.reset(seed=5)
    states = rollout(env, PlannerPIDPolicy.from_env(env)).x[::2]
    rng = np.random.default_rng(0)
    near = states + rng.normal(0.0, 1.0, 12) * np.r_[[0.02] * 6, [0.1] * 6]
    walk = np.cumsum(rng.normal(0.0, 0.005, (150, 12)), axis=0)
    far = states[-1] + np.r_[[1.0] * 6, [3.0] * 6] + walk
    return np.vstack([near, far])


def _excess(approx: AffinePosterior, exact: AffinePosterior) -> float:
    """The smallest eigenvalue of ``cov_approx - cov_exact`` over the outputs, relative to the
    largest of ``cov_exact`` (>= 0 means never below exact)."""
    scale = np.linalg.eigvalsh(exact.cov).max()
    return float(np.linalg.eigvalsh(approx.cov - exact.cov).min() / scale)


@pytest.mark.parametrize("lag", [0, 3])
def test_covariance_never_below_the_exact_and_the_mean_is_exact(
    affine: AffineGPUncertainty, path: np.ndarray, lag: int
) -> None:
    gp = affine.gp
    projection = AnchoredProjection(gp, AnchoredConfig(anchors=3, refresh_steps=8, lag=lag))
    ratios, worst = [], np.inf
    rng = np.random.default_rng(1)
    for x in path:
        approx, exact = projection.posterior(x), gp.posterior(x)
        np.testing.assert_allclose(approx.mean, exact.mean, rtol=1e-9, atol=1e-9)
        worst = min(worst, _excess(approx, exact))
        y = np.concatenate([[1.0], rng.uniform(-20.0, 20.0, 6)])
        var_approx, var_exact = (np.einsum("j,ijl,l->i", y, p.cov, y) for p in (approx, exact))
        ratios.append(np.sqrt(var_approx / var_exact))
    assert worst >= -1e-9, worst
    ratios = np.concatenate(ratios)
    assert ratios.min() >= 1.0 - 1e-9
    assert projection.refreshes > len(path) / 8  # anchors kept coming
    if lag == 0:  # tight along the path: the anchors span the query's direction mostly
        assert np.median(ratios) < 1.05, np.median(ratios)


@pytest.mark.slow
@pytest.mark.parametrize("lag", [0, 5])
def test_sound_on_ten_thousand_states_near_and_far_for_every_row(
    affine: AffineGPUncertainty, data: UncertaintyDataset, lag: int
) -> None:
    """Issue 47's soundness check: on 10,000 states in walks (5,000 starting at training states
    and staying near them, 5,000 far: poses 1 rad and speeds 3 rad/s off), the anchored
    covariance is never below the exact one in the PSD order of every output (so no row's
    quadratic form ``sum_i a_i^2 y^T S_i y`` is, for any row ``a`` and torque), and it is the
    exact one to rounding somewhere (it is exact at its anchors)."""
    gp = affine.gp
    rng = np.random.default_rng(47 + lag)
    step = np.r_[[0.003] * 6, [0.02] * 6]
    walks = []
    for start in data.total_x[rng.choice(len(data.total_x), 50)]:  # 50 walks of 100 near
        walks.append(start + np.cumsum(rng.normal(0.0, 1.0, (100, 12)) * step, axis=0))
    for start in data.total_x[rng.choice(len(data.total_x), 50)]:  # and 50 far
        far = start + np.r_[[1.0] * 6, [3.0] * 6] * rng.choice([-1.0, 1.0], 12)
        walks.append(far + np.cumsum(rng.normal(0.0, 1.0, (100, 12)) * step, axis=0))
    states = np.concatenate(walks)
    assert states.shape == (10_000, 12)
    projection = AnchoredProjection(gp, AnchoredConfig(lag=lag))
    excess = np.empty(len(states))
    for k, x in enumerate(states):
        if k % 100 == 0:
            projection.reset()  # a new walk: a new trajectory
        approx, exact = projection.posterior(x), gp.posterior(x)
        excess[k] = _excess(approx, exact)
    assert excess.min() >= -1e-9, (excess.min(), int(np.argmin(excess)))
    assert np.sum(excess < 1e-9) > 100  # exact at (and next to) its anchors
    rows = rng.normal(size=(200, 6))  # every row's quadratic form, sampled: never below
    y = np.concatenate([np.ones((200, 1)), rng.uniform(-20.0, 20.0, (200, 6))], axis=1)
    approx, exact = projection.posterior(states[-1]), gp.posterior(states[-1])
    row_var = [np.einsum("ri,rj,ijl,rl->r", rows**2, y, p.cov, y) for p in (approx, exact)]
    assert np.all(row_var[0] >= row_var[1] * (1.0 - 1e-9))


def test_kernel_metric_counts_distance_in_lengthscales(
    affine: AffineGPUncertainty, path: np.ndarray
) -> None:
    """A joint-speed change is measured in lengthscales by the kernel metric (the drift
    kernels see the joint speeds at their lengthscales, the gains' pose kernels not at all):
    with lengthscales above 1 scaled unit it takes fewer anchors than the scaled metric with
    the same threshold, and stays sound."""
    gp = affine.gp
    ls = gp.hyperparameters()["lengthscale"][:, 0, 6:]  # (6, 6): the drift kernels' qd entries
    step = np.r_[[0.0] * 6, [0.15] * 6]  # rad/s a query on every joint speed
    scaled = (step / STATE_SCALES)[6:]
    in_lengthscales = float(np.sqrt(((scaled / ls) ** 2).sum(axis=1)).max())
    assert in_lengthscales < np.linalg.norm(scaled), "fixture: qd lengthscales below 1"
    threshold = 0.5 * (in_lengthscales + float(np.linalg.norm(scaled)))
    walk = path[0] + np.arange(60)[:, None] * step
    counts = {}
    for metric in ("scaled", "kernel"):
        config = AnchoredConfig(
            refresh_steps=1000, refresh_distance=threshold, refresh_metric=metric
        )
        projection = AnchoredProjection(gp, config)
        worst = min(_excess(projection.posterior(x), gp.posterior(x)) for x in walk)
        assert worst >= -1e-9, (metric, worst)
        counts[metric] = projection.refreshes
    assert counts["scaled"] == len(walk)  # every step is past the threshold: every query
    every = int(np.floor(threshold / in_lengthscales)) + 1  # steps until past it in the kernel
    assert counts["kernel"] == int(np.ceil(len(walk) / every)), (counts, every)


def test_exact_at_an_anchor(affine: AffineGPUncertainty, path: np.ndarray) -> None:
    projection = AnchoredProjection(affine.gp, AnchoredConfig(refresh_distance=10.0))
    anchors = 0
    for x in path[:12]:
        first = projection.posterior(x)
        if projection._since == 0:  # this query became an anchor: exact but for the dropped
            anchors += 1  # near-null directions of the basis (rtol)
            np.testing.assert_allclose(first.cov, affine.gp.posterior(x).cov, rtol=1e-6)
    assert projection.refreshes == anchors == 2  # the first query and the tenth


def test_a_worker_thread_changes_no_answer_and_pickles(
    affine: AffineGPUncertainty, path: np.ndarray
) -> None:
    config = AnchoredConfig(refresh_steps=5, lag=2)
    first, second = AnchoredProjection(affine.gp, config), AnchoredProjection(affine.gp, config)
    inline = AnchoredProjection(affine.gp, AnchoredConfig(refresh_steps=5))
    differs = False
    for k, x in enumerate(path[:60]):
        a, b, c = first.posterior(x), second.posterior(x), inline.posterior(x)
        np.testing.assert_array_equal(a.cov, b.cov)
        differs |= not np.array_equal(a.cov, c.cov)
        if k == 31:  # a pending anchor goes along
            second = pickle.loads(pickle.dumps(second))
    assert differs  # the lag does change which basis answers
    second.reset()
    assert second.refreshes == 0 and second.n_features == 0


def test_predicted_state_extrapolates_a_quadratic_exactly() -> None:
    rng = np.random.default_rng(3)
    x0, v, a = rng.normal(size=(3, 12))
    path = [x0 + k * v + 0.5 * k**2 * a for k in range(3)]
    np.testing.assert_allclose(predicted_state(path, 7), x0 + 9 * v + 40.5 * a, rtol=1e-12)
    np.testing.assert_array_equal(predicted_state(path, 0), path[-1])
    np.testing.assert_allclose(predicted_state(path[:2], 4), path[1] + 4 * (path[1] - path[0]))
    np.testing.assert_array_equal(predicted_state(path[:1], 4), path[0])


def test_a_lagged_anchor_sits_where_the_state_is_when_it_arrives(
    affine: AffineGPUncertainty, path: np.ndarray
) -> None:
    """On a path quadratic in the query index the state predicted ``lag`` queries ahead is the
    state at the query that takes the anchor in: the posterior there is exact (but for the
    basis' dropped near-null directions), and never below the exact anywhere."""
    lag, start = 6, path[40]
    step = np.r_[[0.004] * 6, [0.03] * 6]
    curve = np.array([start + k * step + 0.5 * k**2 * 1e-3 * step for k in range(40)])
    config = AnchoredConfig(anchors=2, refresh_steps=8, refresh_distance=100.0, lag=lag)
    projection = AnchoredProjection(affine.gp, config)
    exact_at_arrival = []
    for k, x in enumerate(curve):
        refreshes = projection.refreshes
        approx, exact = projection.posterior(x), affine.gp.posterior(x)
        if projection.refreshes > refreshes and k > 0:  # a predicted anchor arrived
            exact_at_arrival.append(k)
            np.testing.assert_allclose(approx.cov, exact.cov, rtol=1e-6, atol=1e-12)
        assert _excess(approx, exact) >= -1e-9
    assert exact_at_arrival == [8 + lag, 16 + lag, 24 + lag, 32 + lag]  # asked every 8


def test_window_on_top_stays_sound(
    affine: AffineGPUncertainty, data: UncertaintyDataset, path: np.ndarray
) -> None:
    gp = affine.gp
    projection = AnchoredProjection(gp, AnchoredConfig(refresh_steps=4))
    approx_window = ConditioningWindow(gp, 6, source=projection)
    exact_window = ConditioningWindow(gp, 6)
    rng = np.random.default_rng(2)
    worst = np.inf
    for k, x in enumerate(path[:80]):
        approx, exact = projection.posterior(x, approx_window), gp.posterior(x, exact_window)
        worst = min(worst, _excess(approx, exact))
        if k % 3 == 0:  # a sample of the model error at the state just asked about
            u, r = rng.normal(0.0, 5.0, 6), data.total_r[k]
            approx_window.add(x, u, r)
            exact_window.add(x, u, r)
    assert len(approx_window) == 6 and worst >= -1e-9, worst
    with pytest.raises(ValueError, match="another GP"):
        other = fit_affine_uncertainty(data, AffineGPFitConfig(n_max=40, iterations=2))
        ConditioningWindow(other.gp, 3, source=projection)


def test_samples_projected_in_the_worker_change_no_answer(
    affine: AffineGPUncertainty, data: UncertaintyDataset, path: np.ndarray
) -> None:
    """With a lag, the window's samples are projected onto each pending basis in the worker
    (``prefetched``) and taken at the due query instead of computed there: the posterior equals,
    to rounding, that of a window that projects every sample itself, and stays sound."""
    gp = affine.gp
    config = AnchoredConfig(refresh_steps=4, lag=6)
    projection, plain = AnchoredProjection(gp, config), AnchoredProjection(gp, config)
    window, own = ConditioningWindow(gp, 8, source=projection), ConditioningWindow(gp, 8, plain)
    plain._columns = None  # this one projects every sample at the due query itself
    exact_window = ConditioningWindow(gp, 8)
    rng = np.random.default_rng(7)
    taken = 0
    for k, x in enumerate(path[:90]):
        approx, reference = projection.posterior(x, window), plain.posterior(x, own)
        exact = gp.posterior(x, exact_window)
        np.testing.assert_allclose(approx.cov, reference.cov, rtol=1e-7, atol=1e-11)
        np.testing.assert_allclose(approx.mean, reference.mean, rtol=1e-7, atol=1e-9)
        assert _excess(approx, exact) >= -1e-9
        prefetched = projection.prefetched
        if prefetched is not None and prefetched[0] == projection.version:
            taken = max(taken, len(prefetched[1]))
        if k % 2 == 0:
            u, r = rng.normal(0.0, 5.0, 6), data.total_r[k]
            for w in (window, own, exact_window):
                w.add(x, u, r)
    assert plain.prefetched is None and taken >= 5  # most of the window came from the worker
    projection.reset()
    assert projection.prefetched is None


def test_window_reprojection_keeps_the_prior_block(
    affine: AffineGPUncertainty, data: UncertaintyDataset, path: np.ndarray
) -> None:
    """After every basis change the window's posterior block is ``K(w, w') - V_w^T V_w`` with
    ``K(w, w')`` the samples' prior covariance (computed once per sample, not at every basis
    change): equal to the kernel evaluated afresh, in the ring buffer's slot order."""
    gp = affine.gp
    projection = AnchoredProjection(gp, AnchoredConfig(refresh_steps=3))
    window = ConditioningWindow(gp, 5, source=projection)
    rng = np.random.default_rng(4)
    for k, x in enumerate(path[:40]):
        projection.posterior(x, window)
        if k % 2 == 0:
            window.add(x, rng.normal(0.0, 5.0, 6), data.total_r[k])
    assert projection.refreshes > 5 and len(window) == 5  # the ring wrapped, bases changed
    window._sync()
    window._integrate()  # what the next query does first
    n = len(window)
    k = window._kernel(window._Wn[:, :, :n], np.arange(n))  # (6, 7, n, n)
    Y = window._Yw[:, :n]
    fresh = np.einsum("ijab,ja,jb->iab", k, Y, Y)
    V = window._V[:, :, :n]
    np.testing.assert_allclose(window._K[:, :n, :n], fresh, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        window._P[:, :n, :n], fresh - V.transpose(0, 2, 1) @ V, rtol=1e-9, atol=1e-12
    )


def test_filters_get_their_own_anchors_and_forget_them(
    env: ArmObstacleEnv, affine: AffineGPUncertainty, path: np.ndarray
) -> None:
    anchored = AffineGPUncertainty(affine.gp, approximation=AnchoredConfig(refresh_distance=10))
    assert anchored.stateful and anchored.posterior_kind == "anchored"
    config = FilterConfig(online_window=0)
    core = GPHOCBFFilter(env.nominal_model, [env.obstacle], anchored, config, env.control_dt)
    assert core.uncertainty is not anchored  # its own copy, window or not
    for x in path[:15]:
        _, report = core.filter(x, np.zeros(6))
        assert report.feasible or report.solver_status.startswith(("relaxed", "max_margin"))
    model = core.uncertainty.model  # type: ignore[attr-defined]
    assert model.refreshes == 2
    core.reset()
    assert model.refreshes == 0
    windowed = GPHOCBFFilter(env.nominal_model, [env.obstacle], anchored, FilterConfig())
    assert windowed.learns_online
    assert windowed.uncertainty.window.source is windowed.uncertainty.model  # type: ignore[attr-defined]


def test_saved_with_its_kind_and_old_files_load_exact(
    affine: AffineGPUncertainty, path: np.ndarray, tmp_path: Path
) -> None:
    config = AnchoredConfig(
        anchors=2, refresh_steps=7, refresh_distance=0.3, lag=1, refresh_metric="kernel"
    )
    AffineGPUncertainty(affine.gp, 2.5, approximation=config).save(tmp_path / "a.npz")
    loaded = load_uncertainty(tmp_path / "a.npz")
    assert loaded.approximation == config and loaded.k_delta == 2.5
    affine.save(tmp_path / "e.npz")
    assert load_uncertainty(tmp_path / "e.npz").posterior_kind == "exact"
    kind, k_delta, arrays = read_model_file(tmp_path / "a.npz")
    old = {k: v for k, v in arrays.items() if not k.startswith(("posterior/", "format"))}
    old = {k: v for k, v in old.items() if k not in ("version", "kind", "meta")}
    write_model_file(tmp_path / "old.npz", kind, k_delta, old)  # as written before the tag
    assert load_uncertainty(tmp_path / "old.npz").approximation is None
    bad = {**old, "posterior/kind": np.array("sparse")}
    write_model_file(tmp_path / "bad.npz", kind, k_delta, bad)
    with pytest.raises(ValueError, match="posterior: kind 'sparse'"):
        load_uncertainty(tmp_path / "bad.npz")
    bad = {**old, "posterior/kind": np.array("anchored"), "posterior/config": np.array("[1]")}
    write_model_file(tmp_path / "bad.npz", kind, k_delta, bad)
    with pytest.raises(ValueError, match="posterior: config must be a JSON object"):
        load_uncertainty(tmp_path / "bad.npz")
    settings = json.dumps({"anchors": 0})
    bad = {**old, "posterior/kind": np.array("anchored"), "posterior/config": np.array(settings)}
    write_model_file(tmp_path / "bad.npz", kind, k_delta, bad)
    with pytest.raises(ValueError, match="anchors must be an integer >= 1"):
        load_uncertainty(tmp_path / "bad.npz")


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("anchors", 0, "anchors"),
        ("refresh_steps", 1.5, "refresh_steps"),
        ("refresh_distance", 0.0, "refresh_distance"),
        ("refresh_distance", np.nan, "refresh_distance"),
        ("rtol", 1.0, "rtol"),
        ("lag", -1, "lag"),
        ("lag", True, "lag"),
        ("refresh_metric", "euclidean", "refresh_metric"),
    ],
)
def test_config_rejects_bad_values(field: str, value: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        AnchoredConfig(**{field: value})  # type: ignore[arg-type]


def test_bad_input_is_refused(affine: AffineGPUncertainty) -> None:
    projection = AnchoredProjection(affine.gp)
    with pytest.raises(ValueError, match="x"):
        projection.posterior(np.full(12, np.nan))
    with pytest.raises(ValueError, match="x"):
        projection.posterior(np.zeros(11))
    assert projection.refreshes == 0  # nothing half-done
    with pytest.raises(ValueError, match="approximation"):
        AffineGPUncertainty(affine.gp, approximation={"anchors": 3})  # type: ignore[arg-type]


def test_with_posterior_switches_and_shares_the_gp(
    affine: AffineGPUncertainty, path: np.ndarray
) -> None:
    assert with_posterior(affine, None) is affine  # the model's own stands
    assert with_posterior(affine, "exact") is affine  # already exact
    anchored = with_posterior(affine, "anchored")
    assert anchored.posterior_kind == "anchored" and anchored.gp is affine.gp
    assert anchored.approximation == AnchoredConfig()
    assert with_posterior(anchored, "anchored") is anchored
    back = with_posterior(anchored, "exact")
    assert back.posterior_kind == "exact" and back.gp is affine.gp
    x = path[3]
    exact, approx = affine.gp.posterior(x), anchored.model.posterior(x)
    np.testing.assert_allclose(approx.mean, exact.mean, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="posterior must be one of"):
        with_posterior(affine, "sgpr")
    with pytest.raises(ValueError, match="affine GP"):
        with_posterior(NominalUncertainty(), "anchored")
