"""The screen's bounds from nearby states (``AffineGP.mean_bound``, ``AffineGP.std_bound``):
the exact posterior mean always inside the interval and the exact standard deviation never
above the bound, near the kept state and far from it; tight near it; and the walk that uses
them computes no kernel value at the training points, while the filter's torques stay the
exact filter's."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import (
    AffineGPUncertainty,
    UncertaintyDataset,
)
from gpcbf_gym.learning.affine_gp import KEPT_STATES, TORQUE_SCALES, AffineGP
from gpcbf_gym.learning.gp import STATE_SCALES
from gpcbf_gym.robot import TORQUE_LIMITS
from gpcbf_gym.rollout import Trajectory, rollout
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter
from gpcbf_gym.safety.filter import TIMING_PARTS, SafetyReport

OFFSETS = (1e-4, 1e-3, 1e-2, 0.1, 1.0)
"""Scales of the query's offset from the kept state, rad and rad/s."""


def _fresh(gp: AffineGP) -> AffineGP:
    """The same GP with nothing kept (the kept states are a cache of the instance)."""
    return AffineGP.from_state(gp.state())


def _ys(u: np.ndarray) -> np.ndarray:
    return np.concatenate([[1.0], u / TORQUE_SCALES])


def _pairs(data: UncertaintyDataset, seed: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(kept state, query, offset scale): queries at every scale of :data:`OFFSETS` from
    training states and from states off the data."""
    rng = np.random.default_rng(seed)
    kept = [*data.total_x[::15], *(data.total_x[::40] + rng.normal(0.0, 0.5, (1, 12)))]
    return [(x, x + rng.normal(0.0, scale, 12), scale) for x in kept for scale in OFFSETS]


def test_mean_bound_holds_the_exact_mean_near_and_far(
    payload_affine: AffineGPUncertainty, payload_data: UncertaintyDataset
) -> None:
    rng = np.random.default_rng(1)
    errors: dict[float, list[float]] = {scale: [] for scale in OFFSETS}
    prior_std = float(np.median(payload_affine.gp.prior_std[:, 0]))
    for kept, query, scale in _pairs(payload_data, seed=2):
        gp = _fresh(payload_affine.gp)
        assert gp.mean_bound(query / STATE_SCALES, _ys(np.zeros(6))) is None  # nothing kept
        u = rng.normal(0.0, 0.3, 6) * TORQUE_LIMITS
        next(gp.screening_walk(kept, u))  # its exact mean is kept
        bound = gp.mean_bound(query / STATE_SCALES, _ys(u))
        assert bound is not None
        centre, error = bound  # physical units
        assert np.all(error >= 0.0)
        exact = gp.posterior(query).mean @ np.concatenate([[1.0], u])  # (6,)
        tol = 1e-9 * (1.0 + np.abs(exact))
        assert np.all(np.abs(exact - centre) <= error + tol), (scale, exact - centre, error)
        # at the kept state itself the interval is the exact mean
        at_kept = gp.mean_bound(kept / STATE_SCALES, _ys(u))
        assert at_kept is not None
        np.testing.assert_allclose(at_kept[1], 0.0, atol=1e-12)
        errors[scale].append(float(np.max(error)))
    medians = [np.median(errors[scale]) for scale in OFFSETS]
    assert all(a <= b for a, b in itertools.pairwise(medians)), medians
    # a control period's motion (about 1e-3 per entry) widens the interval by a small part of
    # the drift's prior spread; a radian away it is far wider (loose there, never wrong)
    assert medians[1] < 0.25 * prior_std and medians[-1] > 10.0 * prior_std, (medians, prior_std)


def test_std_bound_is_never_below_the_exact_posteriors(
    payload_affine: AffineGPUncertainty, payload_data: UncertaintyDataset
) -> None:
    rng = np.random.default_rng(3)
    ratios: dict[float, list[float]] = {scale: [] for scale in OFFSETS}
    for kept, query, scale in _pairs(payload_data, seed=4):
        gp = _fresh(payload_affine.gp)
        u = rng.normal(0.0, 0.3, 6) * TORQUE_LIMITS
        list(gp.screening_walk(kept, u))  # the exact levels: level 1's covariance is kept
        bound = gp.std_bound(query / STATE_SCALES, _ys(u), coefficients=True)
        assert bound is not None
        std, per = bound
        assert per is not None
        exact = gp.posterior(query)
        y = np.concatenate([[1.0], u])
        exact_std = np.sqrt(np.einsum("ijk,j,k->i", exact.cov, y, y))
        ours = std  # physical units
        assert np.all(ours >= exact_std * (1.0 - 1e-9)), (scale, ours, exact_std)
        assert np.all(per >= np.sqrt(np.einsum("ijj->ij", exact.cov)) * (1 - 1e-9))
        # at the kept state: level 1's own standard deviation there
        level_one = gp.screening_posterior(kept, 1)
        at_kept = gp.std_bound(kept / STATE_SCALES, _ys(u))
        assert at_kept is not None
        np.testing.assert_allclose(
            at_kept[0], np.sqrt(np.einsum("ijk,j,k->i", level_one.cov, y, y)), rtol=1e-9
        )
        ratios[scale].append(float(np.median(ours / exact_std)))
    # near the kept state the bound is level 1's (within a few per cent of it at 1e-3)
    assert np.median(ratios[1e-3]) < 1.1 * np.median(ratios[1e-4]), ratios


def test_bounded_walk_computes_no_kernel_values_at_the_training_points(
    payload_affine: AffineGPUncertainty,
    payload_data: UncertaintyDataset,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    gp = _fresh(payload_affine.gp)
    uncertainty = AffineGPUncertainty(gp)
    x, A = payload_data.total_x[5], np.array([[0.5, -1.0, 0.2, 0.1, 0.0, 0.3]])
    u = np.array([2.0, -5.0, 1.0, 0.5, -0.3, 0.2])
    first = [(s.level, s.bounded) for s in gp.screening_walk(x, u)]
    assert first == [(0, False), (1, False)]  # nothing kept yet: the exact levels alone
    calls: list[int] = []
    kernels_at = type(gp).kernels_at

    def counted(self: AffineGP, state: np.ndarray) -> object:
        calls.append(1)
        return kernels_at(self, state)

    monkeypatch.setattr(type(gp), "kernels_at", counted)
    near = x + 1e-3
    walk = uncertainty.screen_levels(near, A, u)
    bounded = [next(walk) for _ in range(2)]
    assert [(t.level, t.bounded_mean) for t in bounded] == [(0, True), (2, True)]
    assert not calls  # none of the N kernel values
    exact = list(walk)
    assert [(t.level, t.bounded_mean) for t in exact] == [(0, False), (1, False)]
    assert len(calls) == 1
    by_level = {t.level: t for t in exact}
    for t in bounded:  # each bounded step is below the exact-mean step of its covariance
        reference = by_level[1 if t.level == 2 else t.level]
        assert np.all(t.cone <= reference.cone + 1e-9)
        assert np.all(t.lower <= reference.lower + 1e-9)
    # the kept states are a ring: the oldest goes (its own mean is then only bounded)
    states = [x + 0.01 * k for k in range(KEPT_STATES + 3)]
    for state in states:
        list(gp.screening_walk(state, u))
    newest, oldest = (gp.mean_bound(s / STATE_SCALES, _ys(u)) for s in (states[-1], states[0]))
    assert newest is not None and oldest is not None
    np.testing.assert_allclose(newest[1], 0.0, atol=1e-12)  # kept: its exact mean
    assert np.all(oldest[1] > 0.0)  # pushed out: bounded from the nearest kept one


def _noisy_closed_loop(env: ArmObstacleEnv, seed: int) -> tuple[Trajectory, np.ndarray]:
    """The planner's closed loop on the scenario of seed 3, and its nominal torques with noise
    of 5 % of the limits (``seed``), clipped to the box."""
    env.reset(seed=3)
    trajectory = rollout(env, PlannerPIDPolicy.from_env(env))
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, 0.05, trajectory.u_nominal.shape) * TORQUE_LIMITS
    return trajectory, np.clip(trajectory.u_nominal + noise, -TORQUE_LIMITS, TORQUE_LIMITS)


def _window_free_filter(
    env: ArmObstacleEnv, affine: AffineGPUncertainty, **config: Any
) -> GPHOCBFFilter:
    """A filter on a fresh copy of ``affine``'s GP without an online window."""
    return GPHOCBFFilter(
        env.nominal_model,
        [env.obstacle],
        AffineGPUncertainty(_fresh(affine.gp)),
        FilterConfig(online_window=0, **config),
        env.control_dt,
    )


def _assert_timings_add_up(report: SafetyReport, screens: bool) -> None:
    """The report's parts are each measured (none counted twice) and add up to its time."""
    t = report.timings
    assert set(t) == {*TIMING_PARTS, "other_s"} and min(t.values()) >= 0.0, t
    assert sum(t.values()) == pytest.approx(report.solve_time_s, rel=1e-9, abs=1e-12), t
    assert (t["screen_s"] > 0.0) == screens, t  # the screen ran before the posterior
    if report.screened:
        assert t["uncertainty_s"] == 0.0 and t["qp_s"] == 0.0, t
    else:
        assert t["uncertainty_s"] > 0.0 and t["model_s"] > 0.0, t
    if report.solver_status.startswith("optimal"):
        assert t["qp_s"] > 0.0, t


@pytest.mark.parametrize("centre", ["nominal", "origin"])
def test_screened_filter_on_a_closed_loop_returns_the_exact_filters_torques(
    payload_env: ArmObstacleEnv, payload_affine: AffineGPUncertainty, centre: str
) -> None:
    """Along a closed loop in order (what the kept states are for), the screen passes most
    steps with the mean bounded, and every torque is the unscreened exact filter's, with the
    bound centred at the nominal torque (the default) or at zero (the per-coefficient
    bounds)."""
    trajectory, clipped = _noisy_closed_loop(payload_env, seed=5)
    exact, screened = (
        _window_free_filter(payload_env, payload_affine, screen=screen, bound_centre=centre)
        for screen in (False, True)
    )
    counts: dict[tuple[int | None, bool | None], int] = {}
    for x, u_nom in zip(trajectory.x, clipped, strict=True):
        u_exact, r_exact = exact.filter(x, u_nom)
        u_screen, r_screen = screened.filter(x, u_nom)
        np.testing.assert_allclose(u_screen, u_exact, atol=1e-9)
        _assert_timings_add_up(r_exact, screens=False)
        _assert_timings_add_up(r_screen, screens=bool(np.all(np.abs(u_nom) <= screened.limits)))
        key = (r_screen.screen_level, r_screen.screen_bounded_mean)
        counts[key] = counts.get(key, 0) + 1
        if r_screen.screened:
            assert r_exact.solver_status == "inactive"
            assert np.all(r_screen.margin <= r_exact.margin + 1e-9)
    bounded = sum(n for (_, b), n in counts.items() if b)
    assert bounded > (0.5 if centre == "nominal" else 0.2) * len(trajectory.x), counts
    assert counts.get((2, True), 0) > 0, counts  # the nearby covariance passes some


def test_no_screen_after_a_qp_step_gives_the_same_torques_without_a_window(
    payload_env: ArmObstacleEnv, payload_affine: AffineGPUncertainty
) -> None:
    """``screen_after_qp=False``: on the call after one whose QP changed the torque the screen
    does not run (the report says unscreened), on the call after an unchanged one it does
    again, and without an online window every torque is the screening filter's."""
    trajectory, torques = _noisy_closed_loop(payload_env, seed=6)
    screening, skipping = (
        _window_free_filter(payload_env, payload_affine, screen=True, screen_after_qp=after)
        for after in (True, False)
    )
    previous = False
    skipped = screened = 0
    for x, u_nom in zip(trajectory.x, torques, strict=True):
        u_screen, r_screen = screening.filter(x, u_nom)
        u_skip, r_skip = skipping.filter(x, u_nom)
        np.testing.assert_allclose(u_skip, u_screen, atol=1e-9)
        if previous:  # the last call intervened: straight to the exact posterior
            assert not r_skip.screened and r_skip.screen_level is None
            skipped += 1
        else:  # after an unchanged torque the screen runs as before
            assert r_skip.screened == r_screen.screened  # (the level may differ: other kept
            screened += r_skip.screened  # states; any level passes iff the tightest does)
        previous = r_skip.intervened
    assert skipped > 5 and screened > 5, (skipped, screened)
    hit = next(
        k for k, x in enumerate(trajectory.x) if skipping.filter(x, torques[k])[1].intervened
    )
    free = next(
        k for k, x in enumerate(trajectory.x) if screening.filter(x, torques[k])[1].screened
    )
    for reset, screens in ((False, False), (True, True)):
        assert skipping.filter(trajectory.x[hit], torques[hit])[1].intervened
        if reset:  # a new episode: its first call screens
            skipping.reset()
        assert skipping.filter(trajectory.x[free], torques[free])[1].screened is screens


def test_kept_rings_share_their_states_through_a_copy_and_a_pickle(
    payload_affine: AffineGPUncertainty, payload_data: UncertaintyDataset
) -> None:
    """The walk computes the kernel distances to both rings' states in one product: after a
    deep copy or a pickle (a SubprocVecEnv worker's filter) the rings must still be rows of
    the one array it reads, or the bounds would use another state's distances."""
    import copy
    import pickle

    gp = _fresh(payload_affine.gp)
    u = np.array([2.0, -5.0, 1.0, 0.5, -0.3, 0.2])
    for k in range(3):
        list(gp.screening_walk(payload_data.total_x[10 * k], u))  # means and covariances kept
    for twin in (copy.deepcopy(gp), pickle.loads(pickle.dumps(gp))):
        for k in range(3, 6):  # new states kept by the twin alone
            list(twin.screening_walk(payload_data.total_x[10 * k], u))
        query = payload_data.total_x[31] + 1e-3
        scaled, ys = query / STATE_SCALES, _ys(u)
        alone = twin.mean_bound(scaled, ys)  # its own ring's states, its own distances
        std = twin.std_bound(scaled, ys)
        walk = twin.screening_walk(query, u, coefficients=False)
        walked, nearby = next(walk), next(walk)  # the bounded steps: nothing new kept yet
        assert alone is not None and std is not None
        assert (walked.level, walked.bounded, nearby.level, nearby.bounded) == (0, True, 2, True)
        np.testing.assert_allclose(walked.mean, alone[0])
        np.testing.assert_allclose(walked.mean_error, alone[1])
        # the nearest kept state is the twin's newest (1e-3 away): a tight interval
        exact = twin.posterior(query).mean @ np.concatenate([[1.0], u])
        assert np.all(np.abs(exact - walked.mean) <= walked.mean_error + 1e-9)
        np.testing.assert_allclose(nearby.variance, std[0] ** 2)


def test_a_spent_time_budget_takes_the_shorter_sound_path(
    payload_env: ArmObstacleEnv, payload_affine: AffineGPUncertainty
) -> None:
    """With a budget spent before the QP (1 ns) the centred filter skips the refinement (or
    the forms after a failed one) on every step it changes the torque: each answer still meets
    the exact cone, the report names the cut, and the mean correction stays close to the full
    path's; without a budget nothing is cut."""
    trajectory, clipped = _noisy_closed_loop(payload_env, seed=5)
    full = _window_free_filter(payload_env, payload_affine)
    rushed = _window_free_filter(payload_env, payload_affine, time_budget_s=1e-9)
    corrections, cuts = [], []
    for x, u_nom in zip(trajectory.x, clipped, strict=True):
        u_full, r_full = full.filter(x, u_nom)
        u_rushed, r_rushed = rushed.filter(x, u_nom)
        assert r_full.budget_cut is None
        assert r_rushed.feasible and np.all(r_rushed.margin >= -1e-7)  # the exact cone
        if r_full.intervened:
            cuts.append(r_rushed.budget_cut)
            corrections.append((np.linalg.norm(u_rushed - u_nom), np.linalg.norm(u_full - u_nom)))
        else:
            np.testing.assert_array_equal(u_rushed, u_full)  # nothing to cut
    assert len(cuts) >= 5 and set(cuts) <= {"refinement", "forms"} and "refinement" in cuts
    rushed_mean, full_mean = np.mean(corrections, axis=0)
    assert full_mean <= rushed_mean * (1 + 1e-9) and rushed_mean <= 1.2 * full_mean


@pytest.mark.parametrize("budget", [0.0, -1e-3, float("nan"), True, "fast"])
def test_time_budget_must_be_positive(budget: object) -> None:
    with pytest.raises(ValueError, match="time_budget_s"):
        FilterConfig(time_budget_s=budget)  # type: ignore[arg-type]
    assert FilterConfig.from_dict({"time_budget_s": "none"}).time_budget_s is None
    assert FilterConfig.from_dict({"time_budget_s": "2e-3"}).time_budget_s == 2e-3
