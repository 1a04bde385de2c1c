"""Online conditioning of the affine-kernel GP on the closed loop's samples: the window's
posterior is the exact GP's on the training data plus the window, the filter feeds it from
measured accelerations, and the wrapper forgets it at a reset."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import (
    AffineGPFitConfig,
    AffineGPUncertainty,
    UncertaintyDataset,
    fit_affine_uncertainty,
    with_posterior,
)
from gpcbf_gym.learning.affine_gp import AffineGP, affine_inputs
from gpcbf_gym.learning.conditioning import ConditioningWindow
from gpcbf_gym.learning.gp import triangular_inverse
from gpcbf_gym.robot import model_uncertainty
from gpcbf_gym.rollout import rollout
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter
from gpcbf_gym.safety.bounds import cone_bounds
from gpcbf_gym.wrappers import SafetyFilter


@pytest.fixture(scope="module")
def env(payload_env: ArmObstacleEnv) -> ArmObstacleEnv:
    return payload_env


@pytest.fixture(scope="module")
def data(payload_data: UncertaintyDataset) -> UncertaintyDataset:
    return payload_data


@pytest.fixture(scope="module")
def affine(payload_affine: AffineGPUncertainty) -> AffineGPUncertainty:
    return payload_affine


def _samples(data: UncertaintyDataset, n: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    picks = rng.integers(len(data.total_x), size=n)
    return [
        (
            data.total_x[i] + rng.normal(0.0, 0.02, 12),
            data.total_u[i] + rng.normal(0.0, 1.0, 6),
            data.total_r[i] + rng.normal(0.0, 0.1, 6),
        )
        for i in picks
    ]


def _refit_with(gp: AffineGP, samples: list[tuple[np.ndarray, ...]]) -> AffineGP:
    """The same hyperparameters, the training data plus ``samples``: rebuilt from scratch."""
    arrays = dict(gp.state())
    X, U, R = (np.array([s[k] for s in samples]) for k in range(3))
    arrays["train_x"] = np.vstack([arrays["train_x"], affine_inputs(X, U)])
    arrays["train_y"] = np.hstack([arrays["train_y"], ((R - gp.target_mean) / gp.target_std).T])
    return AffineGP.from_state(arrays)


def test_window_posterior_is_the_exact_gp_on_training_plus_window_data(
    affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    gp = affine.gp
    window = ConditioningWindow(gp, size=5)
    samples = _samples(data, 9, seed=1)  # the ring wraps: the last 5 stay
    for sample in samples:
        window.add(*sample)
    assert len(window) == 5
    reference = _refit_with(gp, samples[-5:])
    for x in (samples[-1][0] + 0.01, data.drift_x[3], data.total_x[-1] + 0.3):
        online, exact = gp.posterior(x, window), reference.posterior(x)
        scale = np.abs(exact.cov).max()
        np.testing.assert_allclose(online.mean, exact.mean, atol=1e-7 * np.abs(exact.mean).max())
        np.testing.assert_allclose(online.cov, exact.cov, atol=1e-8 * scale)
    # more data never widens the posterior: the window's variance of every coefficient is
    # at most the training-data posterior's
    x = samples[-2][0]
    before = np.einsum("ijj->ij", gp.posterior(x).cov)
    after = np.einsum("ijj->ij", gp.posterior(x, window).cov)
    assert np.all(after <= before + 1e-12)
    # and near the window's samples it shrinks (by 10 % with the state gain kernels; the pose
    # kernels, the default, start tighter there)
    assert np.sum(after) < 0.95 * np.sum(before)
    window.clear()
    np.testing.assert_array_equal(gp.posterior(x, window).cov, gp.posterior(x).cov)


def test_window_is_checked(affine: AffineGPUncertainty, data: UncertaintyDataset) -> None:
    with pytest.raises(ValueError, match="size >= 1"):
        ConditioningWindow(affine.gp, 0)
    window = ConditioningWindow(affine.gp, 3)
    with pytest.raises(ValueError, match="r"):
        window.add(data.total_x[0], data.total_u[0], np.full(6, np.nan))
    with pytest.raises(ValueError, match="x"):
        window.add(np.zeros(11), data.total_u[0], data.total_r[0])
    assert len(window) == 0  # nothing half-added
    other = fit_affine_uncertainty(data, AffineGPFitConfig(n_max=40, iterations=2))
    with pytest.raises(ValueError, match="another GP"):
        other.gp.posterior(data.total_x[0], window)
    with pytest.raises(ValueError, match="another GP"):
        AffineGPUncertainty(other.gp, 2.0, window)


def test_window_that_rounding_made_indefinite_is_cleared(
    affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    gp = affine.gp
    window = ConditioningWindow(gp, 3)
    for k in range(3):
        window.add(data.total_x[k], data.total_u[k], data.total_r[k])
    x = data.total_x[5]
    assert not np.allclose(gp.posterior(x, window).cov, gp.posterior(x).cov)
    window._P[:, 0, 0] = -1e6  # as if rounding had made the window's covariance indefinite
    window._factor = None
    posterior = gp.posterior(x, window)  # the training-data posterior stands
    np.testing.assert_array_equal(posterior.cov, gp.posterior(x).cov)
    assert window.failures == 1 and len(window) == 0
    # the window's factor inverse is the triangular one, and refuses a singular factor
    L = np.linalg.cholesky(np.eye(4) + 0.1 * np.ones((4, 4)))[None].repeat(2, axis=0)
    np.testing.assert_allclose(triangular_inverse(L), np.linalg.inv(L), atol=1e-14)
    L[1, 2, 2] = 0.0
    with pytest.raises(np.linalg.LinAlgError, match="singular"):
        triangular_inverse(L)


def test_filter_learns_from_observed_steps_on_its_own_copy(
    env: ArmObstacleEnv, affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    config = FilterConfig(online_window=4, online_stride=2)
    core = GPHOCBFFilter(env.nominal_model, [env.obstacle], affine, config, env.control_dt)
    assert core.learns_online and core.uncertainty is not affine and affine.window is None
    x, u = data.total_x[0], data.total_u[0]
    truth_da, truth_dm = model_uncertainty(env.true_model, env.nominal_model, x)
    f0, g0 = env.nominal_model.acceleration_terms(x)
    qdd = f0 + g0 @ u + truth_da + truth_dm @ u  # what the plant did
    for step in range(7):
        core.observe(x, u, qdd)
        assert core.uncertainty.online_samples == min(step // 2 + 1, 4)  # type: ignore[attr-defined]
    window = core.uncertainty.window  # type: ignore[attr-defined]
    window._integrate()  # completes the samples the window defers to its next query
    residual = window._e[:, 0] * affine.gp.target_std  # what it conditioned on
    mean_before = affine.gp.posterior(x).mean @ np.concatenate([[1.0], u])
    np.testing.assert_allclose(
        residual, truth_da + truth_dm @ u - mean_before, atol=1e-9 * np.abs(qdd).max()
    )
    _, report = core.filter(x, u)
    assert report.online_samples == 4
    with pytest.raises(ValueError, match="qdd"):
        core.observe(x, u, np.full(6, np.inf))
    core.reset()
    assert core.uncertainty.online_samples == 0  # type: ignore[attr-defined]
    off = GPHOCBFFilter(
        env.nominal_model, [env.obstacle], affine, FilterConfig(online_window=0), env.control_dt
    )
    assert not off.learns_online and off.uncertainty is affine
    off.observe(x, u, qdd)  # a no-op
    assert off.filter(x, u)[1].online_samples is None


def test_wrapper_feeds_measured_accelerations_and_forgets_at_reset(
    affine: AffineGPUncertainty,
) -> None:
    base = gym.make("gpcbf_gym/UR3ObstacleTrack-v0", payload_kg=0.3, mass_scale=0.7, episode_s=0.1)
    wrapped = SafetyFilter(base, "gp", affine, {"online_window": 8, "online_stride": 1})
    wrapped.reset(seed=0)
    plant = base.unwrapped
    qd = plant.state[6:]
    _, _, _, _, info = wrapped.step(np.zeros(6))
    np.testing.assert_allclose(  # no sensor noise: the speed change over the period
        info["measured_acceleration"], (plant.state[6:] - qd) / plant.control_dt, atol=1e-9
    )
    counts = [info["safety"]["online_samples"]]
    for _ in range(9):
        counts.append(wrapped.step(np.zeros(6))[4]["safety"]["online_samples"])
    assert counts == [0, 1, 2, 3, 4, 5, 6, 7, 8, 8]  # reported before the step's own sample
    wrapped.reset(seed=1)
    assert wrapped.step(np.zeros(6))[4]["safety"]["online_samples"] == 0


def test_sensor_noise_leaves_the_episode_unchanged() -> None:
    """The measured acceleration draws its noise from a stream of its own: a noisy sensor does
    not change the episode (the Reach goals, the plant)."""
    runs = []
    for noise in (0.0, 0.05):
        env = gym.make("gpcbf_gym/UR3ObstacleReach-v0", noise_std=noise, episode_s=0.05)
        tr = rollout(env, PlannerPIDPolicy.from_env(env), seed=3)
        runs.append(tr.x)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_online_window_config_is_validated() -> None:
    for bad in (-1, 2.5, True, float("nan")):
        with pytest.raises(ValueError, match="online_window"):
            FilterConfig(online_window=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="online_stride"):
        FilterConfig(online_stride=0)
    assert FilterConfig.from_dict({"online_window": "30", "online_stride": 3.0}).online_window == 30
    with pytest.raises(ValueError, match="online_window"):
        FilterConfig.from_dict({"online_window": 1.5})


def test_window_samples_added_without_features_integrate_to_the_same_posterior(
    affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    """A sample whose state the filter screened arrives without ``V``; the window computes it
    later, for all such samples at once: the posterior is the one of samples with features."""
    gp = affine.gp
    samples = _samples(data, 7, seed=4)
    eager, lazy = ConditioningWindow(gp, size=5), ConditioningWindow(gp, size=5)
    for k, sample in enumerate(samples):
        gp.training_rows(sample[0])  # the filter's exact path caches V for the state
        eager.add(*sample)
        assert gp.cached_features(sample[0]) is not None
        gp.kernel_rows(samples[0][0] + 1.0)  # another state: the cache forgets V
        assert gp.cached_features(sample[0]) is None
        lazy.add(*sample)
        assert lazy._pending.any()  # its features wait for the next query
        if k in (2, 6):  # asked in between: the pending ones are integrated, then more come
            x = sample[0] + 0.01
            np.testing.assert_allclose(
                gp.posterior(x, lazy).cov, gp.posterior(x, eager).cov, atol=1e-12
            )
    for x in (samples[-1][0] + 0.02, data.drift_x[5]):
        a, b = gp.posterior(x, lazy), gp.posterior(x, eager)
        np.testing.assert_allclose(a.mean, b.mean, atol=1e-9 * np.abs(b.mean).max())
        np.testing.assert_allclose(a.cov, b.cov, atol=1e-10 * np.abs(b.cov).max())


def test_window_defers_a_screened_samples_kernel_row_and_skips_replaced_ones(
    affine: AffineGPUncertainty, data: UncertaintyDataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A sample whose state's kernel values are not cached (the filter screened it) is stored
    without its ``O(N)`` row; the next query computes the rows of the samples still in the
    ring, never those replaced before it, and gets the posterior of eagerly added ones."""
    gp = affine.gp
    samples = _samples(data, 5, seed=7)
    eager = ConditioningWindow(gp, size=2)
    for sample in samples[-2:]:
        gp.kernel_rows(sample[0])  # the filter's exact mean caches the state's kernel values
        eager.add(*sample)
    calls: list[int] = []
    kernels_at = gp.kernels_at

    def counted(x: np.ndarray) -> object:
        calls.append(1)
        return kernels_at(x)

    monkeypatch.setattr(gp, "kernels_at", counted)
    lazy = ConditioningWindow(gp, size=2)
    for sample in samples:
        gp.kernel_rows(sample[0] + 1.0)  # another state is cached, not the sample's
        lazy.add(*sample)
    assert lazy._unrowed[:2].all()
    calls.clear()
    x = samples[0][0] + 0.03
    a = gp.posterior(x, lazy)
    assert len(calls) == 3  # the query's own kernel values and the two samples kept, not five
    assert not lazy._unrowed.any()
    b = gp.posterior(x, eager)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-10 * np.abs(b.mean).max())
    np.testing.assert_allclose(a.cov, b.cov, atol=1e-10 * np.abs(b.cov).max())


def test_screening_posteriors_have_the_exact_mean_and_never_a_smaller_covariance(
    affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    """Level 0 (the prior's covariance) >= level 1 (given the subset) >= the exact posterior,
    in the PSD order, all with the exact mean."""
    gp = affine.gp
    assert gp.screening_levels == affine.screening_levels == 2
    rng = np.random.default_rng(5)
    traces = np.zeros(3)
    for x in [*data.total_x[::7], *(data.total_x[:5] + rng.normal(0, 0.5, (5, 12)))]:
        exact = gp.posterior(x)
        prior, subset = (gp.screening_posterior(x, level) for level in (0, 1))
        for looser, tighter in ((prior, subset), (subset, exact)):
            gap = np.linalg.eigvalsh(looser.cov - tighter.cov)  # (6, 7): PSD up to rounding
            assert gap.min() >= -1e-9 * np.abs(looser.cov).max()
        for screen in (prior, subset):
            atol = 1e-10 * np.abs(exact.mean).max()
            np.testing.assert_allclose(screen.mean, exact.mean, atol=atol)
        traces += [np.einsum("ijj->", p.cov) for p in (prior, subset, exact)]
    # near the data the subset's is far tighter than the prior's and near the exact one
    assert traces[1] < 0.5 * traces[0] and traces[1] < 2.0 * traces[2], traces
    with pytest.raises(ValueError, match="level must be in range"):
        gp.screening_posterior(data.total_x[0], 2)
    # the anchored posterior screens from the same exact mean: the same bounds as the exact one
    anchored = with_posterior(affine, "anchored")
    assert anchored.screens and anchored.screening_levels == gp.screening_levels
    A = np.array([[1.0, -0.5, 0.2, 0.0, 0.3, 0.1]])
    u = np.array([3.0, -8.0, 2.0, 0.5, -0.2, 0.1])
    for level in range(gp.screening_levels):
        ours = anchored.screen_terms(data.total_x[0], A, u, level=level)
        theirs = affine.screen_terms(data.total_x[0], A, u, level=level)
        np.testing.assert_array_equal(ours.lower, theirs.lower)
        np.testing.assert_array_equal(ours.cone, theirs.cone)


def test_screen_terms_are_the_screening_posteriors_row_bounds(
    affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    """The screen's short path (no (6, 7, 7) covariance, no row object) gives what the
    screening posterior's rows give at the torque: centred there, the cone itself; centred at
    zero, the triangle inequality; the report's sigmas are the posterior's at zero, the
    prior's (never below them) when centred."""
    gp = affine.gp
    rng = np.random.default_rng(11)
    states = [*data.total_x[::11], *(data.total_x[:4] + rng.normal(0, 0.5, (4, 12)))]
    for n, x in enumerate(states):
        A = rng.normal(0.0, 1.0, (3, 6))
        u = rng.normal(0.0, 10.0, 6)
        for level in range(gp.screening_levels):
            post = gp.screening_posterior(x, level)
            beta, cov = post.row(A)
            centred = cone_bounds(beta, cov, affine.k_delta, centre=u)
            at_zero = cone_bounds(beta, cov, affine.k_delta)
            scale = 1e-9 * (np.abs(beta).max() + np.sqrt(np.abs(cov).max())) * (1 + np.abs(u).max())
            terms = affine.screen_terms(x, A, u, level=level)
            cone = centred.cone_lower(u)
            assert cone is not None
            np.testing.assert_allclose(terms.cone, cone, atol=scale)
            np.testing.assert_allclose(terms.lower, centred.lower(u), atol=scale)
            loose = affine.screen_terms(x, A, u, centred=False, level=level)
            np.testing.assert_allclose(loose.lower, at_zero.lower(u), atol=scale)
            np.testing.assert_allclose(loose.cone, cone, atol=scale)
            assert np.all(loose.lower <= terms.lower + scale)  # the cone is the tightest
            # the sigmas: the level's at zero (the bound needs them), the prior's when centred
            std = np.sqrt(np.einsum("ijj->ij", post.cov))
            np.testing.assert_allclose(loose.sig_a, std[:, 0], rtol=1e-9)
            np.testing.assert_allclose(loose.sig_dm, std[:, 1:], rtol=1e-9)
            prior = np.sqrt(np.einsum("ijj->ij", gp.screening_posterior(x, 0).cov))
            np.testing.assert_allclose(terms.sig_a, prior[:, 0], rtol=1e-12)
            np.testing.assert_allclose(terms.sig_dm, prior[:, 1:], rtol=1e-12)
            assert np.all(terms.sig_dm >= loose.sig_dm * (1 - 1e-12))
        if n == 0:
            with pytest.raises(ValueError, match="level must be in range"):
                affine.screen_terms(x, A, u, level=gp.screening_levels)
            with pytest.raises(ValueError, match="u"):
                affine.screen_terms(x, A, np.full(6, np.nan))


def test_screen_levels_are_computed_only_when_asked_for(
    affine: AffineGPUncertainty, data: UncertaintyDataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The filter's screen walks the levels and stops at the first that holds: with the exact
    mean (``bounded=False``, or no state kept yet) each level's terms are
    :meth:`screen_terms`', and level 1's subset work is done only when the walk reaches it."""
    gp = affine.gp
    x, A = data.total_x[5], np.array([[0.5, -1.0, 0.2, 0.1, 0.0, 0.3]])
    u = np.array([2.0, -5.0, 1.0, 0.5, -0.3, 0.2])
    for centred in (True, False):
        walked = list(affine.screen_levels(x, A, u, centred=centred, bounded=False))
        assert len(walked) == gp.screening_levels == 2
        for level, terms in enumerate(walked):
            assert terms.level == level and not terms.bounded_mean
            one = affine.screen_terms(x, A, u, centred=centred, level=level)
            for name in ("lower", "cone", "sig_a", "sig_dm"):
                np.testing.assert_allclose(
                    getattr(terms, name), getattr(one, name), rtol=1e-12, atol=1e-12
                )
    calls: list[int] = []
    subset = type(gp)._subset_covariances

    def counted(self: object, entry: object) -> object:
        calls.append(1)
        return subset(self, entry)  # type: ignore[arg-type]

    monkeypatch.setattr(type(gp), "_subset_covariances", counted)
    levels = affine.screen_levels(x + 0.01, A, u, bounded=False)
    next(levels)
    assert not calls  # level 0 alone: no subset work
    next(levels)
    assert len(calls) == 1
    with pytest.raises(ValueError, match="u"):
        next(affine.screen_levels(x, A, np.full(6, np.nan)))


def test_screening_subset_level_is_the_posterior_given_those_points(
    affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    """Level 1's covariance of output ``i`` is the exact posterior's of a GP rebuilt from the
    subset's points alone (same hyperparameters); the subset is ``min(100, N // 2)`` distinct
    points per output, chosen greedily (the first the point of largest prior variance)."""
    gp = affine.gp
    subset = gp.screening_subset
    assert subset.shape == (6, gp.n_train // 2)
    assert all(len(set(row.tolist())) == subset.shape[1] for row in subset)
    arrays = dict(gp.state())
    for i in (0, 4):
        picked = dict(arrays, train_x=arrays["train_x"][subset[i]])
        picked["train_y"] = arrays["train_y"][:, subset[i]]
        reference = AffineGP.from_state(picked)
        for x in (data.total_x[3], data.total_x[-2] + 0.05):
            level, exact = gp.screening_posterior(x, 1), reference.posterior(x)
            scale = np.abs(exact.cov[i]).max()
            np.testing.assert_allclose(level.cov[i], exact.cov[i], atol=1e-8 * scale)


def _screen_twins(
    env: ArmObstacleEnv, affine: AffineGPUncertainty, window: int
) -> tuple[GPHOCBFFilter, GPHOCBFFilter]:
    make = lambda screen: GPHOCBFFilter(  # noqa: E731
        env.nominal_model,
        [env.obstacle],
        affine,
        FilterConfig(online_window=window, screen=screen),
        env.control_dt,
    )
    return make(False), make(True)


def test_screened_filter_returns_the_exact_filters_torques(
    env: ArmObstacleEnv, affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    exact, screened = _screen_twins(env, affine, window=0)
    assert screened.screens and not exact.screens
    rng = np.random.default_rng(6)
    counts = {True: 0, False: 0}
    levels: dict[int | None, int] = {}
    for x in data.total_x[::3]:
        for scale in (1.0, 10.0, 40.0):  # from nominal-like torques to ones the rows stop
            u_nom = np.clip(rng.normal(0.0, scale, 6), -50, 50)
            u_exact, r_exact = exact.filter(x, u_nom)
            u_screen, r_screen = screened.filter(x, u_nom)
            np.testing.assert_allclose(u_screen, u_exact, atol=1e-9)
            counts[r_screen.screened] += 1
            levels[r_screen.screen_level] = levels.get(r_screen.screen_level, 0) + 1
            assert (r_screen.screen_level is None) == (not r_screen.screened)
            assert r_exact.screen_level is None
            if r_screen.screened:  # let through where the exact filter lets it through, and
                # the reported bound is on the safe side of the exact one
                assert r_exact.solver_status == "inactive" and not r_screen.intervened
                assert np.all(r_screen.margin <= r_exact.margin + 1e-9)
                assert np.all(r_screen.margin >= 0.0)
                np.testing.assert_allclose(r_screen.b, r_exact.b, rtol=1e-12)
                np.testing.assert_allclose(r_screen.psi1, r_exact.psi1, rtol=1e-12)
                assert r_exact.sig_dm is not None and r_screen.sig_dm is not None
                assert np.all(r_screen.sig_dm >= r_exact.sig_dm)  # the prior's: never below
            else:
                assert r_screen.solver_status == r_exact.solver_status
    assert counts[True] > 5 and counts[False] > 5, counts  # both paths ran
    assert set(levels) <= {None, 0, 1, 2} and levels.get(0, 0) > 0, levels


class _TermsOnly:
    """An uncertainty source that screens with ``screen_terms`` alone (no ``screen_levels``)."""

    def __init__(self, source: AffineGPUncertainty) -> None:
        self._source = source

    def __getattr__(self, name: str) -> object:
        if name == "screen_levels":
            raise AttributeError(name)
        return getattr(self._source, name)


def test_a_source_with_screen_terms_alone_is_screened_level_by_level(
    env: ArmObstacleEnv, affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    config = FilterConfig(online_window=0, screen=True)
    make = lambda source: GPHOCBFFilter(  # noqa: E731
        env.nominal_model, [env.obstacle], source, config, control_dt=env.control_dt
    )
    walked, stepped = make(affine), make(_TermsOnly(affine))
    assert stepped.screens and not hasattr(stepped.uncertainty, "screen_levels")
    rng = np.random.default_rng(9)
    screened = 0
    for x in data.total_x[::5]:
        u_nom = np.clip(rng.normal(0.0, 10.0, 6), -50, 50)
        (u_a, r_a), (u_b, r_b) = walked.filter(x, u_nom), stepped.filter(x, u_nom)
        np.testing.assert_array_equal(u_a, u_b)
        assert r_a.screened == r_b.screened
        if r_a.screened and r_a.screen_bounded_mean:  # the walk's bounded mean: never above
            assert np.all(r_a.margin <= r_b.margin + 1e-9)
        else:
            np.testing.assert_allclose(r_a.margin, r_b.margin, rtol=1e-9, atol=1e-9)
        screened += r_a.screened
    assert screened > 3


def test_screened_anchored_filter_lets_through_what_the_exact_filter_does(
    env: ArmObstacleEnv, affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    """The anchored posterior screens from the exact mean: a torque its screen lets through,
    the exact filter lets through; the others are filtered on the anchored rows (never above
    the exact ones), so every answer meets them."""
    exact, _ = _screen_twins(env, affine, window=0)
    anchored = with_posterior(affine, "anchored")
    screened = GPHOCBFFilter(
        env.nominal_model, [env.obstacle], anchored, FilterConfig(online_window=0, screen=True)
    )
    assert screened.screens
    rng = np.random.default_rng(8)
    counts = {True: 0, False: 0}
    for x in data.total_x[::3]:
        for scale in (1.0, 40.0):
            u_nom = np.clip(rng.normal(0.0, scale, 6), -50, 50)
            u, report = screened.filter(x, u_nom)
            counts[report.screened] += 1
            if report.screened:
                assert exact.filter(x, u_nom)[1].solver_status == "inactive"
                np.testing.assert_array_equal(u, u_nom)
            else:
                assert report.feasible and np.all(report.margin >= -1e-7)
    assert counts[True] > 0 and counts[False] > 0, counts


def test_screen_with_a_window_certifies_against_the_training_data_posterior(
    env: ArmObstacleEnv, affine: AffineGPUncertainty, data: UncertaintyDataset
) -> None:
    """With a window the screen reads the training data's posterior (a proper posterior given
    part of the data): every torque it lets through the window-free exact filter lets through;
    the window still learns from screened steps."""
    training_only, _ = _screen_twins(env, affine, window=0)
    _, screened = _screen_twins(env, affine, window=4)
    rng = np.random.default_rng(7)
    let_through = 0
    for x, u in zip(data.total_x[::5], data.total_u[::5], strict=True):
        u_nom = u + rng.normal(0.0, 5.0, 6)
        _, report = screened.filter(x, u_nom)
        screened.observe(x, u_nom, rng.normal(0.0, 1.0, 6))
        if report.screened:
            let_through += 1
            assert training_only.filter(x, u_nom)[1].solver_status == "inactive"
    assert let_through > 3
    assert screened.uncertainty.online_samples == 4  # type: ignore[attr-defined]


def test_screen_is_configured_and_reported() -> None:
    with pytest.raises(ValueError, match="screen must be a bool"):
        FilterConfig(screen="yes")  # type: ignore[arg-type]
    assert FilterConfig.from_dict({"screen": True}).screen is True
    assert FilterConfig().screen is False  # reports stay the exact posterior's by default
