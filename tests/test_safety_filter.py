"""The filter core on a point-mass stub: no Pinocchio, no PyBullet."""

from __future__ import annotations

import numpy as np
import pytest

from gpcbf_gym.barrier import Sphere
from gpcbf_gym.learning.uncertainty import NominalUncertainty
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter
from gpcbf_gym.safety.qp import QPResult
from tests.stubs import LIMITS, FixedBounds, PointMassModel

SPHERE = Sphere((0.0, 0.0, 0.0), 0.2)


def make_filter(uncertainty=None, cost: str = "plain", limits=LIMITS) -> GPHOCBFFilter:  # type: ignore[no-untyped-def]
    return GPHOCBFFilter(
        PointMassModel(mass=1.0),
        [SPHERE],
        uncertainty or NominalUncertainty(),
        FilterConfig(cost=cost, torque_limits=tuple(limits)),
    )


def state(z: float, vz: float) -> np.ndarray:
    x = np.zeros(12)
    x[2], x[8] = z, vz
    return x


def test_slack_row_passes_u_nom_through_unchanged() -> None:
    f = make_filter()
    u_nom = np.array([1.0, -2.0, 0.5, 0.0, 3.0, -1.0])
    u, report = f.filter(state(0.6, 0.0), u_nom)
    np.testing.assert_array_equal(u, u_nom)
    assert not report.intervened and report.feasible
    assert report.solver_status == "inactive" and report.margin[0] > 0


@pytest.mark.parametrize("cost", ["plain", "inverse_inertia"])
def test_active_row_holds_and_is_the_projection(cost: str) -> None:
    f = make_filter(cost=cost, limits=np.full(6, 1e3))
    x = state(0.25, -1.0)  # falling onto the sphere
    u_nom = np.zeros(6)
    u, report = f.filter(x, u_nom)
    rows = f.rows(x)
    assert report.intervened and report.feasible
    assert rows.margin(u)[0] == pytest.approx(0.0, abs=1e-6)  # active: the row holds tightly
    g, c = rows.G[0], rows.c[0]  # closed form with W = I (Mh = I here): project onto the row
    np.testing.assert_allclose(u, u_nom + max(0.0, -(c + g @ u_nom)) / (g @ g) * g, atol=1e-5)
    np.testing.assert_allclose(report.b, [0.25**2 - 0.2**2])
    assert report.psi1[0] == pytest.approx(2 * 0.25 * -1.0 + 10.0 * report.b[0])


def test_box_is_respected_when_the_row_wants_more() -> None:
    f = make_filter()
    u, report = f.filter(state(0.22, -1.5), np.zeros(6))
    assert np.all(np.abs(u) <= LIMITS + 1e-9)
    assert report.solver_status.startswith(("optimal", "relaxed"))


def test_robust_row_with_abs_term_is_optimal_among_feasible_points() -> None:
    rng = np.random.default_rng(0)
    bounds = FixedBounds(-0.3, m=np.array([0.0, 0.0, 0.1, 0, 0, 0]), rho=np.full(6, 0.05))
    f = make_filter(bounds)
    x = state(0.3, -0.8)
    u_nom = np.array([0.5, -0.5, -2.0, 1.0, 0.0, 0.0])
    u, report = f.filter(x, u_nom)
    rows = f.rows(x)
    assert report.feasible and report.intervened
    assert rows.margin(u)[0] >= -1e-6
    candidates = u + rng.normal(0.0, 0.3, (20000, 6))
    candidates = candidates[np.all(np.abs(candidates) <= LIMITS, axis=1)]
    feasible = candidates[np.array([rows.margin(v)[0] >= 0 for v in candidates])]
    assert len(feasible) > 100
    assert np.min(np.sum((feasible - u_nom) ** 2, axis=1)) >= np.sum((u - u_nom) ** 2) - 1e-6


def test_infeasible_rows_use_the_relaxed_qp_and_say_so() -> None:
    f = make_filter(limits=np.full(6, 0.5))
    u, report = f.filter(state(0.21, -3.0), np.zeros(6))  # cannot stop in time
    assert not report.feasible
    assert report.solver_status.startswith("relaxed")
    assert report.slack[0] > 0 and report.margin[0] < 0
    assert u[2] == pytest.approx(0.5, abs=1e-4)  # pushes up as hard as the box allows


def test_solver_failure_falls_back_to_the_row_maximiser(monkeypatch: pytest.MonkeyPatch) -> None:
    f = make_filter(FixedBounds(0.0, m=np.zeros(6), rho=np.array([0, 0, 0.01, 5.0, 0, 0])))
    failed = QPResult(None, "solver_error(test)")
    monkeypatch.setattr(f.qp, "solve", lambda *args, **kwargs: failed)
    monkeypatch.setattr(f.backup_qp, "solve", lambda *args, **kwargs: failed)
    x = state(0.25, -1.0)
    u, report = f.filter(x, np.zeros(6))
    assert report.solver_status.startswith("fallback")
    rows = f.rows(x)
    np.testing.assert_allclose(
        u, np.where(np.abs(rows.G[0]) > rows.rho[0], np.sign(rows.G[0]) * LIMITS, 0.0)
    )
    assert u[2] == LIMITS[2]
    assert report.feasible == bool(rows.margin(u)[0] >= -1e-7)
    assert report.intervened


def test_bad_inputs_raise() -> None:
    f = make_filter()
    with pytest.raises(ValueError, match="x"):
        f.filter(np.full(12, np.nan), np.zeros(6))
    with pytest.raises(ValueError, match="u_nom"):
        f.filter(state(0.5, 0), np.array([0, 0, np.inf, 0, 0, 0]))
    with pytest.raises(ValueError, match="shape"):
        f.filter(np.zeros(11), np.zeros(6))
    with pytest.raises(ValueError, match="shape"):
        f.filter(state(0.5, 0), np.zeros(7))
    with pytest.raises(ValueError, match="obstacles"):
        f.obstacles = []
    with pytest.raises(ValueError, match="x must be real numbers"):
        f.filter(np.full(12, True), np.zeros(6))
    with pytest.raises(ValueError, match="u_nom must be real numbers"):
        f.filter(state(0.5, 0), np.full(6, 1.0 + 0.0j))
    with pytest.raises(ValueError, match="qdd must be real numbers"):
        f.observe(state(0.5, 0), np.zeros(6), ["0"] * 6)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"k1": 0.0},
        {"k2": -1.0},
        {"k_delta": -0.5},
        {"cost": "l1"},
        {"torque_limits": (1.0, 0.0)},
        {"torque_limits": ((1.0, 2.0),)},
        {"speed_decay": 0.0},
    ],
)
def test_config_rejects_bad_values(kwargs: dict) -> None:
    with pytest.raises(ValueError, match="FilterConfig"):
        FilterConfig(**kwargs)


def test_property_random_states_stay_in_box_and_satisfy_feasible_rows() -> None:
    rng = np.random.default_rng(42)
    bounds = FixedBounds(-0.1, m=np.full(6, 0.02), rho=np.full(6, 0.02))
    f = GPHOCBFFilter(
        PointMassModel(mass=1.0),
        [SPHERE, Sphere((0.5, 0.0, 0.0), 0.1)],
        bounds,
        FilterConfig(torque_limits=tuple(LIMITS)),
    )
    statuses = set()
    for _ in range(300):
        x = np.concatenate([rng.uniform(-0.8, 0.8, 6), rng.uniform(-2, 2, 6)])
        if any(s.barrier(x[:3]) < 0 for s in f.obstacles):
            continue
        u_nom = rng.uniform(-1.5, 1.5, 6) * LIMITS
        u, report = f.filter(x, u_nom)
        statuses.add(report.solver_status.split(":")[0])
        assert np.all(np.abs(u) <= LIMITS + 1e-9)
        if report.solver_status.split(":")[0] in ("inactive", "optimal"):
            assert np.all(report.margin >= -1e-6)
            assert report.feasible
        assert report.b.shape == (2,) and report.margin.shape == (2,)
    assert {"inactive", "optimal"} <= statuses


def test_joint_speed_rows_bound_the_speed_after_one_step() -> None:
    limits = np.array([1.0, 2.0, 3.0, 1.0, 1.0, 1.0])
    drift = np.array([0.5, 0.0, 0.0, 0.0, -1.0, 0.0])
    f = GPHOCBFFilter(
        PointMassModel(mass=2.0, drift=drift),
        [SPHERE],
        NominalUncertainty(),
        FilterConfig(
            torque_limits=tuple(LIMITS), joint_speed_limits=tuple(limits), speed_decay=0.5
        ),
        control_dt=0.01,
    )
    x = state(0.6, 0.0)
    x[6:] = [0.9, -1.5, 0.0, 0.2, 0.3, -1.1]
    qd = x[6:]
    rows = f.rows(x)
    assert rows.n_obstacle_rows == 1 and len(rows.c) == 13
    rng = np.random.default_rng(0)
    for _ in range(5):
        u = rng.uniform(-1, 1, 6) * LIMITS
        step = 0.01 * (drift + u / 2.0)  # qd_next - qd
        np.testing.assert_allclose(rows.margin(u)[1:7], 0.5 * (limits - qd) - step, atol=1e-12)
        np.testing.assert_allclose(rows.margin(u)[7:], 0.5 * (limits + qd) + step, atol=1e-12)
    # joint 5 is over its limit and speeding up: the filter must brake it
    u, report = f.filter(x, np.array([0.0, 0.0, 0.0, 0.0, 0.0, -10.0]))
    assert report.intervened and report.margin.shape == (13,)
    assert u[5] > 0.0
    # from rest, the next speed stays within half the headroom whatever u_nom asks
    x[6:] = 0.0
    u, report = f.filter(x, LIMITS.copy())
    assert report.feasible and np.all(0.01 * (drift + u / 2.0) <= 0.5 * limits + 1e-9)
    with pytest.raises(ValueError, match="control_dt"):
        GPHOCBFFilter(
            PointMassModel(),
            [SPHERE],
            NominalUncertainty(),
            FilterConfig(torque_limits=tuple(LIMITS), joint_speed_limits=tuple(limits)),
        )


@pytest.mark.parametrize("speeds", [((1.0,),) * 6, (1.0, 1.0, 1.0, 1.0, 1.0, 0.0), (np.nan,) * 6])
def test_joint_speed_limits_are_validated(speeds: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="joint_speed_limits"):
        FilterConfig(joint_speed_limits=speeds)
    for decay in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="speed_decay"):
            FilterConfig(speed_decay=decay)


def test_the_filter_takes_its_limits_from_the_arm_and_refuses_another_arms() -> None:
    from gpcbf_gym.robot import NominalModel, RobotModel

    ur3 = NominalModel(RobotModel())
    f = GPHOCBFFilter(ur3, [SPHERE], NominalUncertainty())
    np.testing.assert_array_equal(f.limits, [56.0, 56.0, 28.0, 12.0, 12.0, 12.0])
    with pytest.raises(ValueError, match="5 numbers for the 6 joints of ur3"):
        GPHOCBFFilter(ur3, [SPHERE], NominalUncertainty(), FilterConfig(torque_limits=(1.0,) * 5))
    with pytest.raises(ValueError, match="joint_speed_limits has 5 numbers for 6 joints"):
        GPHOCBFFilter(
            ur3,
            [SPHERE],
            NominalUncertainty(),
            FilterConfig(joint_speed_limits=(1.0,) * 5),
            control_dt=0.002,
        )
    with pytest.raises(ValueError, match="no robot spec"):
        GPHOCBFFilter(PointMassModel(), [SPHERE], NominalUncertainty())


def test_the_filter_core_loads_no_learning_code_env_or_simulator() -> None:
    import subprocess
    import sys

    probe = (
        "import sys, gpcbf_gym.safety; "
        "print(sorted(m for m in ('pybullet', 'gpcbf_gym.learning', 'gpcbf_gym.envs', 'torch', "
        "'gpytorch') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout


def test_sampled_data_row_takes_b_and_bd_at_the_end_of_the_hold() -> None:
    """``psi2+ = bdd + (k1 + k2) bd+ + k1 k2 b+`` with the semi-implicit step's ``bd+``, ``b+``
    (hocbf.py), on the point mass: ``a = 2 p``, ``h = 2 ||v||^2``, ``qdd = u``."""
    dt, k1, k2 = 0.01, 10.0, 30.0
    continuous, sampled = (
        GPHOCBFFilter(
            PointMassModel(mass=1.0),
            [SPHERE],
            NominalUncertainty(),
            FilterConfig(cost="plain", torque_limits=tuple(LIMITS), sampled_data=flag),
            control_dt=dt,
        )
        for flag in (False, True)
    )
    x = state(0.3, -0.5)
    x[6] = 0.4  # sliding sideways too
    p, v = x[:3], x[6:9]
    rng = np.random.default_rng(0)
    for _ in range(5):
        u = rng.uniform(-1, 1, 6) * LIMITS
        a_qdd, h = 2 * p @ u[:3], 2 * v @ v
        b, bd = p @ p - 0.2**2, 2 * p @ v
        bd_plus = bd + dt * a_qdd
        b_plus = b + dt * bd + dt**2 * (a_qdd + h / 2)
        expected = h + a_qdd + (k1 + k2) * bd_plus + k1 * k2 * b_plus
        assert sampled.rows(x).margin(u)[0] == pytest.approx(expected, rel=1e-12)
        plain = h + a_qdd + (k1 + k2) * bd + k1 * k2 * b
        assert continuous.rows(x).margin(u)[0] == pytest.approx(plain, rel=1e-12)
    with pytest.raises(ValueError, match="sampled_data"):
        FilterConfig(sampled_data="yes")  # type: ignore[arg-type]


@pytest.mark.parametrize("key", ["slack_weight", "tolerance"])
def test_a_removed_config_key_is_refused_with_what_replaced_it(key: str) -> None:
    with pytest.raises(ValueError, match=f"no longer has '{key}'.*constant"):
        FilterConfig.from_dict({key: 1.0})
