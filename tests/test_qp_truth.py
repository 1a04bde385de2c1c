"""The filter tells the truth: "relaxed" only when a certificate proves the rows infeasible, a
solver's false "infeasible" is recovered, extreme nominal torques are as easy as ordinary ones, and
both backends give the same torques."""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gpcbf_gym.barrier import Sphere
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter
from gpcbf_gym.safety.certificate import certify, dual_bound
from gpcbf_gym.safety.kkt import polish
from gpcbf_gym.safety.qp import CvxpyQP, DaqpQP, QPResult, RobustQP, scale
from tests.stubs import LIMITS, FixedBounds, PointMassModel

SPHERE = Sphere((0.0, 0.0, 0.0), 0.2)
PROPERTY_SETTINGS = settings(
    max_examples=int(os.environ.get("GPCBF_HYPOTHESIS_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
"""Hypothesis settings of the property tests (``GPCBF_HYPOTHESIS_EXAMPLES`` for a longer run)."""
ROBUST = FixedBounds(-0.3, m=np.array([0.0, 0.0, 0.1, 0, 0, 0]), rho=np.full(6, 0.05))


def robust_filter(qp_solver: str = "daqp", limits: np.ndarray = LIMITS) -> GPHOCBFFilter:
    return GPHOCBFFilter(
        PointMassModel(mass=1.0),
        [SPHERE],
        ROBUST,
        FilterConfig(cost="inverse_inertia", torque_limits=tuple(limits), qp_solver=qp_solver),
    )


def state(z: float, vz: float) -> np.ndarray:
    x = np.zeros(12)
    x[2], x[8] = z, vz
    return x


def random_problem(
    rng: np.random.Generator, k: int, rho_scale: float = 0.3, centred: bool = False
) -> RobustQP:
    """Random rows; ``centred``: the robust part centred at a random torque in the box (some
    joints exactly on its edge)."""
    A = rng.normal(size=(6, 6))
    limits = rng.uniform(0.5, 2.0, 6)
    centre = None
    if centred:
        centre = rng.uniform(-1.0, 1.0, 6) * limits
        edge = rng.random(6) < 0.2
        centre[edge] = np.sign(centre[edge]) * limits[edge]
    return RobustQP(
        c=rng.normal(0.0, 1.0, k),
        G=rng.normal(size=(k, 6)),
        rho=rho_scale * rng.uniform(size=(k, 6)),
        W=A @ A.T + 0.1 * np.eye(6),
        u_nom=rng.normal(0.0, 3.0, 6),
        limits=limits,
        centre=centre,
    )


def test_centred_single_row_certificate_is_the_box_maximum_per_joint() -> None:
    rng = np.random.default_rng(7)
    grid = np.linspace(-1.0, 1.0, 4001)
    for _ in range(50):
        scaled = scale(random_problem(rng, 1, rho_scale=1.0, centred=True))
        cert = certify(scaled)
        g, r, v_c = scaled.G[0], scaled.rho[0], scaled.v_c
        per_joint = g[:, None] * grid[None] - r[:, None] * np.abs(grid[None] - v_c[:, None])
        brute = scaled.c[0] + per_joint.max(axis=1).sum()
        assert cert.lower == pytest.approx(cert.upper, abs=1e-12)
        assert brute <= cert.upper + 1e-12
        assert cert.upper - brute < 2e-3 * np.sum(np.abs(g) + r)  # the grid's resolution


def test_single_row_certificate_is_the_closed_form_box_maximum() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        problem = random_problem(rng, 1)
        cert = certify(scale(problem))
        exact = problem.c[0] + np.sum(
            np.maximum(np.abs(problem.G[0]) - problem.rho[0], 0) * problem.limits
        )
        assert cert.lower == pytest.approx(cert.upper, abs=1e-12)
        assert cert.upper * problem.row_scales[0] == pytest.approx(exact, rel=1e-12, abs=1e-12)
        assert cert.infeasible == (exact < 0)


def test_several_rows_jointly_infeasible_are_certified_although_each_is_feasible() -> None:
    # u_3 >= 0.6 and -u_3 >= 0.6 (in units of the box): each row alone is easy, both are not
    limits = np.ones(6)
    G = np.zeros((2, 6))
    G[0, 2], G[1, 2] = 1.0, -1.0
    problem = RobustQP(np.full(2, -0.6), G, np.zeros((2, 6)), np.eye(6), np.zeros(6), limits)
    scaled = scale(problem)
    assert all(dual_bound(scaled, w)[0] > 0 for w in np.eye(2))
    cert = certify(scaled)
    assert cert.method == "lp" and cert.infeasible
    np.testing.assert_allclose(cert.weights, [0.5, 0.5], atol=1e-9)
    assert cert.lower <= cert.upper + 1e-12


@pytest.mark.parametrize("centred", [False, True])
def test_lp_certificate_brackets_every_box_point(centred: bool) -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        scaled = scale(random_problem(rng, 4, centred=centred))
        cert = certify(scaled)
        assert cert.lower <= cert.upper + 1e-9
        assert cert.upper - cert.lower < 1e-7  # LP duality: the two meet
        samples = rng.uniform(-1.0, 1.0, (2000, 6))
        offsets = np.abs(samples - scaled.v_c[None])
        worst = np.min(scaled.c[None] + samples @ scaled.G.T - offsets @ scaled.rho.T, 1)
        assert np.max(worst) <= cert.upper + 1e-12


@pytest.mark.parametrize("centred", [False, True])
def test_polished_backends_give_the_same_torques(centred: bool) -> None:
    rng = np.random.default_rng(2)
    polished = 0
    for trial in range(60):
        problem = random_problem(rng, 1 + trial % 3, centred=centred)
        scaled = scale(problem)
        answers = [DaqpQP(1e6).solve(scaled, False), CvxpyQP(1e6).solve(scaled, False)]
        if any(a.u is None for a in answers):
            assert certify(scaled).upper < 1e-6  # only infeasible (or borderline) problems
            continue
        exact = [polish(scaled, np.clip(a.u / problem.limits, -1, 1)) for a in answers]  # type: ignore[operator]
        assert all(e is not None for e in exact)
        np.testing.assert_allclose(exact[0], exact[1], atol=1e-10)
        polished += 1
    assert polished >= 30


@pytest.mark.parametrize("qp_solver", ["daqp", "cvxpy"])
def test_a_false_infeasible_from_one_backend_is_recovered(
    qp_solver: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    f = robust_filter(qp_solver)
    x, u_nom = state(0.3, -0.8), np.array([0.5, -0.5, -2.0, 1.0, 0.0, 0.0])
    u_true, _ = f.filter(x, u_nom)
    monkeypatch.setattr(f.qp, "solve", lambda *a, **k: QPResult(None, "exitflag_-1"))
    u, report = f.filter(x, u_nom)
    assert report.feasible and report.solver_status == f"optimal:{f.backup_qp.name}"
    assert report.certificate is not None and not report.certificate["infeasible"]
    np.testing.assert_allclose(u, u_true, atol=1e-9)


def test_both_backends_failing_on_a_feasible_problem_still_gives_a_safe_torque(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    f = robust_filter()
    x, u_nom = state(0.3, -0.8), np.array([0.5, -0.5, -2.0, 1.0, 0.0, 0.0])
    for qp in (f.qp, f.backup_qp):
        monkeypatch.setattr(qp, "solve", lambda *a, **k: QPResult(None, "solver_error(test)"))
    u, report = f.filter(x, u_nom)
    assert report.solver_status == "feasible_point" and report.feasible and report.intervened
    assert np.all(report.margin >= -1e-7) and np.all(np.abs(u) <= LIMITS)
    point = report.certificate["point"]  # type: ignore[index]
    assert np.linalg.norm(u - u_nom) < np.linalg.norm(point - u_nom)


@pytest.mark.parametrize("magnitude", [1.0, 1e3, 1e6, 1e9])
def test_extreme_nominal_torques_are_as_easy_as_ordinary_ones(magnitude: float) -> None:
    """Before the scaled form, |u_nom| = 1e6 made the applied torque violate a row that the box
    could meet."""
    rng = np.random.default_rng(3)
    fast, reference = robust_filter("daqp"), robust_filter("cvxpy")
    for _ in range(20):
        x = state(rng.uniform(0.22, 0.4), rng.uniform(-2.0, 0.5))
        x[6:8] = rng.normal(0, 0.5, 2)
        u_nom = magnitude * rng.normal(size=6)
        u_fast, report = fast.filter(x, u_nom)
        u_ref, report_ref = reference.filter(x, u_nom)
        cert = certify(scale(RobustQP(*_rows(fast, x), np.eye(6), u_nom, LIMITS)))
        assert report.feasible == (not cert.infeasible) == report_ref.feasible
        assert np.all(np.abs(u_fast) <= LIMITS)
        if report.feasible:
            np.testing.assert_allclose(u_fast, u_ref, atol=1e-6)


def _rows(f: GPHOCBFFilter, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = f.rows(x)
    return rows.c, rows.G, rows.rho


@PROPERTY_SETTINGS
@given(
    z=st.floats(0.201, 0.8),
    vz=st.floats(-4.0, 2.0),
    vx=st.floats(-2.0, 2.0),
    u_nom=st.lists(st.floats(-1e7, 1e7, allow_nan=False), min_size=6, max_size=6),
    rho=st.floats(0.0, 0.5),
    box=st.floats(0.05, 20.0),
)
def test_property_the_report_never_lies(
    z: float, vz: float, vx: float, u_nom: list[float], rho: float, box: float
) -> None:
    bounds = FixedBounds(-0.2, m=np.full(6, 0.05), rho=np.full(6, rho))
    limits = np.full(6, box)
    filters = [
        GPHOCBFFilter(
            PointMassModel(mass=1.0),
            [SPHERE, Sphere((0.4, 0.0, 0.3), 0.1)],
            bounds,
            FilterConfig(torque_limits=tuple(limits), qp_solver=solver),
        )
        for solver in ("daqp", "cvxpy")
    ]
    x = state(z, vz)
    x[6] = vx
    (u_fast, fast), (u_ref, ref) = (f.filter(x, np.array(u_nom)) for f in filters)
    for u, report in ((u_fast, fast), (u_ref, ref)):
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= limits)
        assert report.feasible == bool(np.all(report.margin >= -1e-7))
        if report.solver_status.startswith(("relaxed", "fallback")):
            assert report.certificate is not None and report.certificate["infeasible"]
        if report.certificate is not None and not report.certificate["infeasible"]:
            assert report.feasible
        if not np.allclose(u, u_nom):
            assert report.intervened
    assert fast.feasible == ref.feasible
    if fast.feasible:
        np.testing.assert_allclose(u_fast, u_ref, atol=1e-6 * box)


class SpreadBounds(FixedBounds):
    """FixedBounds whose drift bound lies ``spread`` below its estimate."""

    def __init__(self, drift_lower: float, rho: float, spread: float) -> None:
        super().__init__(drift_lower, m=np.zeros(6), rho=np.full(6, rho))
        self.spread = spread

    def row_bounds(self, x: np.ndarray, A: np.ndarray, k_delta: float | None = None):  # type: ignore[no-untyped-def]
        bounds = super().row_bounds(x, A, k_delta)
        return replace(bounds, drift_spread=np.full(len(A), self.spread))


@pytest.mark.parametrize(
    ("source", "cause"),
    [
        (FixedBounds(0.0, m=np.zeros(6), rho=np.zeros(6)), "torque_box"),
        (SpreadBounds(-40.0, rho=0.0, spread=40.0), "drift_sigma"),
        (SpreadBounds(-4.0, rho=0.9, spread=0.0), "input_gain"),
    ],
)
def test_infeasible_rows_name_the_bound_that_takes_the_margin(source: object, cause: str) -> None:
    """Falling onto the sphere with a small box: the mean model alone is feasible except in the
    first case, so the drift spread or the input-gain width is what takes the margin."""
    limits = np.full(6, 2.0)
    f = GPHOCBFFilter(
        PointMassModel(mass=1.0), [SPHERE], source, FilterConfig(torque_limits=tuple(limits))
    )
    x = state(0.3, -0.5) if cause != "torque_box" else state(0.21, -3.0)
    _, report = f.filter(x, np.zeros(6))
    assert not report.feasible and report.infeasibility is not None
    assert report.infeasibility["cause"] == cause, report.infeasibility
    assert report.infeasibility["shortfall"] > 0


def test_max_margin_backup_brakes_as_hard_as_the_box_allows() -> None:
    limits = np.full(6, 0.5)
    f = GPHOCBFFilter(
        PointMassModel(mass=1.0),
        [SPHERE],
        ROBUST,
        FilterConfig(torque_limits=tuple(limits), infeasible_action="max_margin"),
    )
    u, report = f.filter(state(0.21, -3.0), np.zeros(6))  # cannot stop in time
    assert report.solver_status == "max_margin" and not report.feasible
    assert report.certificate is not None and report.certificate["infeasible"]
    np.testing.assert_allclose(u, report.certificate["point"])
    assert u[2] == pytest.approx(0.5)  # full upward push on the falling axis
    with pytest.raises(ValueError, match="infeasible_action"):
        FilterConfig(infeasible_action="stop")
    with pytest.raises(ValueError, match="bound_centre"):
        FilterConfig(bound_centre="middle")


@PROPERTY_SETTINGS
@given(
    z=st.floats(0.201, 0.8),
    vz=st.floats(-4.0, 2.0),
    u_nom=st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=6, max_size=6),
    scale_sd=st.floats(0.0, 0.3),
    correlation=st.floats(-0.95, 0.95),
    box=st.floats(0.05, 20.0),
    seed=st.integers(0, 2**16),
)
def test_property_centred_cone_answers_meet_the_exact_cone(
    z: float,
    vz: float,
    u_nom: list[float],
    scale_sd: float,
    correlation: float,
    box: float,
    seed: int,
) -> None:
    from tests.stubs import ConeBounds

    rng = np.random.default_rng(seed)
    beta = np.concatenate([[-0.2], rng.normal(0.0, 0.05, 6)])
    sd = np.concatenate([[0.3], np.full(6, scale_sd)])
    corr = np.full((7, 7), correlation / 6.0) + np.eye(7) * (1.0 - correlation / 6.0)
    corr[0, 1:] = corr[1:, 0] = correlation  # the drift's error against each input gain's
    eigen, vectors = np.linalg.eigh(corr)
    corr = (vectors * np.maximum(eigen, 1e-9)) @ vectors.T
    cov = sd[:, None] * corr * sd[None, :]
    source = ConeBounds(beta, cov)
    limits = np.full(6, box)
    f = GPHOCBFFilter(
        PointMassModel(mass=1.0),
        [SPHERE, Sphere((0.4, 0.0, 0.3), 0.1)],
        source,
        FilterConfig(torque_limits=tuple(limits)),
    )
    x = state(z, vz)
    u, report = f.filter(x, np.array(u_nom))
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= limits)
    assert report.feasible == bool(np.all(report.margin >= -1e-7))
    exact = f.rows(x).cone_margin(u)  # the exact cone, whichever form the filter used
    if report.feasible:
        assert np.all(exact >= -1e-7)
    if report.solver_status.startswith(("relaxed", "fallback")):
        assert report.certificate is not None and report.certificate["infeasible"]


def test_the_cone_tangent_is_an_inner_bound_only_where_it_is_nonnegative() -> None:
    from gpcbf_gym.safety.bounds import cone_bounds

    r = np.array([0.5, 1.0, 0, 0, 0, 0, 0])  # rank one: ||R y|| = |r^T y|
    cov = np.outer(r, r)[None]
    beta = np.zeros((1, 7))
    centre = np.array([1.0, 0, 0, 0, 0, 0])  # r^T y_c = 1.5 > 0
    tangent = cone_bounds(beta, cov, 2.0, centre, gradient=True)
    inside = np.array([0.2, 0, 0, 0, 0, 0])  # r^T y = 0.7: tangent exact (rank one)
    outside = np.array([-3.0, 0, 0, 0, 0, 0])  # r^T y = -2.5: the tangent's value is < 0
    for u in (inside, centre):
        np.testing.assert_allclose(tangent.lower(u), tangent.cone_lower(u), atol=1e-12)
    assert tangent.lower(outside)[0] > tangent.cone_lower(outside)[0] + 1.0  # not a bound
    centred = cone_bounds(beta, cov, 2.0, centre)
    for u in (inside, centre, outside):
        assert centred.lower(u)[0] <= centred.cone_lower(u)[0] + 1e-12  # always a bound
