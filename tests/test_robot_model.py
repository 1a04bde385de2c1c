"""The Pinocchio model against PyBullet, finite differences and its own identities."""

from __future__ import annotations

import numpy as np
import pytest

from gpcbf_gym.envs.arm_sim import ArmSim
from gpcbf_gym.envs.sim import PyBulletSim
from gpcbf_gym.robot import ModelScales, NominalModel, RobotModel, model_uncertainty
from gpcbf_gym.robot._validate import all_finite
from tests.conftest import random_states


@pytest.fixture(scope="module")
def bullet() -> ArmSim:
    return ArmSim(PyBulletSim(physics_dt=0.002))


def test_mass_matrix_and_bias_match_pybullet(robot: RobotModel, bullet: ArmSim) -> None:
    client = bullet.sim.client
    for q, qd in random_states(np.random.default_rng(0), 20):
        M_bullet = np.array(client.calculateMassMatrix(bullet.body, list(q)))
        bias_bullet = np.array(
            client.calculateInverseDynamics(bullet.body, list(q), list(qd), [0.0] * 6)
        )
        np.testing.assert_allclose(robot.mass_matrix(q), M_bullet, rtol=0, atol=1e-9)
        np.testing.assert_allclose(robot.bias_forces(q, qd), bias_bullet, rtol=0, atol=1e-9)


def test_inverse_mass_matrix_is_the_symmetric_inverse(robot: RobotModel) -> None:
    heavy = RobotModel(payload_kg=0.5)
    for q, _ in random_states(np.random.default_rng(4), 20):
        for model in (robot, heavy):
            M, M_inv = model.mass_matrix(q), model.inverse_mass_matrix(q)
            np.testing.assert_array_equal(M, M.T)
            np.testing.assert_array_equal(M_inv, M_inv.T)
            np.testing.assert_allclose(M_inv @ M, np.eye(6), rtol=0, atol=1e-10)
            np.testing.assert_allclose(M_inv, np.linalg.inv(M), rtol=1e-10, atol=1e-10)
    nominal = NominalModel(robot, ModelScales(mass=0.8))
    x = np.r_[q, np.full(6, 0.3)]
    f0_low, g0_low = nominal.acceleration_terms(x)
    np.testing.assert_allclose(g0_low, np.linalg.inv(nominal.mass_matrix(q)), rtol=1e-10)
    np.testing.assert_allclose(
        f0_low, -np.linalg.solve(nominal.mass_matrix(q), nominal.bias_forces(q, x[6:])), rtol=1e-9
    )


def test_dynamics_terms_equal_the_separate_calls(robot: RobotModel) -> None:
    for q, qd in random_states(np.random.default_rng(5), 10):
        M_inv, bias, gravity = robot.dynamics_terms(q, qd)
        np.testing.assert_array_equal(M_inv, robot.inverse_mass_matrix(q))
        np.testing.assert_array_equal(bias, robot.bias_forces(q, qd))
        np.testing.assert_array_equal(gravity, robot.gravity(q))
    # the nominal model's acceleration terms from them, with and without gravity known
    # (one RNEA of a model copy with its gravity scaled: s_g / s_c, or s_g at rest if s_c = 0)
    shared = NominalModel(robot)
    for scales in (
        ModelScales(0.8, 0.9, 0.0),
        ModelScales(0.7, 0.5, 0.5),
        ModelScales(0.8, 0.0, 0.6),
        ModelScales(0.9, 0.0, 0.0),
    ):
        shared.scales = scales  # the scales replaced: the bias model follows them
        for nominal in (NominalModel(robot, scales), shared):
            x = np.r_[q, qd]
            f0_low, _ = nominal.acceleration_terms(x)
            expected = -np.linalg.solve(nominal.mass_matrix(q), nominal.bias_forces(q, qd))
            np.testing.assert_allclose(f0_low, expected, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="qd must be finite"):
        robot.dynamics_terms(q, np.full(6, np.nan))


def test_control_terms_equal_the_kinematics_and_acceleration_terms(robot: RobotModel) -> None:
    """The filter's one call per state gives what the two separate calls give, and checks."""
    nominal = NominalModel(robot, ModelScales(0.8, 0.9, 0.0))
    for q, qd in random_states(np.random.default_rng(8), 10):
        x = np.r_[q, qd]
        kinematics, f0_low, g0_low = nominal.control_terms(x)
        separate = nominal.tool_kinematics(q, qd)
        for name in ("p", "J", "jdot_qd"):
            np.testing.assert_array_equal(getattr(kinematics, name), getattr(separate, name))
        f0_ref, g0_ref = nominal.acceleration_terms(x)
        np.testing.assert_array_equal(f0_low, f0_ref)
        np.testing.assert_array_equal(g0_low, g0_ref)
    with pytest.raises(ValueError, match="x must be finite"):
        nominal.control_terms(np.r_[q, np.full(6, np.inf)])
    with pytest.raises(ValueError, match="shape"):
        nominal.control_terms(q)


def test_sim_state_is_read_once_per_physics_step_and_after_every_set_state(
    bullet: ArmSim, monkeypatch: pytest.MonkeyPatch
) -> None:
    client = bullet.sim.client
    read = client.getJointStates
    reads: list[int] = []
    monkeypatch.setattr(client, "getJointStates", lambda *a: reads.append(1) or read(*a))
    q0, qd0 = np.full(6, 0.1), np.full(6, 0.2)
    bullet.set_state(q0, qd0)
    q, qd = bullet.state()
    bullet.state()
    assert len(reads) == 1  # the second call reads the cache
    np.testing.assert_allclose(q, q0)
    np.testing.assert_allclose(qd, qd0)
    q[:] = 9.0  # a copy: the next call is not changed
    np.testing.assert_allclose(bullet.state()[0], q0)
    bullet.set_state(q0 + 0.5, qd0)  # teleporting is seen at once
    np.testing.assert_allclose(bullet.state()[0], q0 + 0.5)
    bullet.apply_torque(np.full(6, 1.0))
    bullet.sim.step()  # so is a physics step
    fresh = np.array([s[1] for s in read(bullet.body, bullet.joint_indices)])
    np.testing.assert_array_equal(bullet.state()[1], fresh)
    assert not np.allclose(fresh, qd0)


def test_tool_position_matches_pybullet(robot: RobotModel, bullet: ArmSim) -> None:
    for q, qd in random_states(np.random.default_rng(1), 10):
        bullet.set_state(q, qd)
        # PyBullet stores link frames in single precision internally: 1e-7 m.
        np.testing.assert_allclose(robot.tool_position(q), bullet.tool_position(), atol=1e-7)


def test_payload_model_matches_pybullet_payload() -> None:
    heavy = RobotModel(payload_kg=0.5)
    bullet = ArmSim(PyBulletSim(physics_dt=0.002), payload_kg=0.5)
    q = np.array([0.3, -1.2, 1.4, -1.0, -1.5, 0.2])
    M_bullet = np.array(bullet.sim.client.calculateMassMatrix(bullet.body, list(q)))
    np.testing.assert_allclose(heavy.mass_matrix(q), M_bullet, atol=1e-9)
    assert heavy.mass_matrix(q)[1, 1] > RobotModel().mass_matrix(q)[1, 1] + 0.01
    np.testing.assert_allclose(heavy.tool_position(q), RobotModel().tool_position(q), atol=1e-12)


def test_jacobian_is_derivative_of_position(robot: RobotModel) -> None:
    eps = 1e-6
    for q, _ in random_states(np.random.default_rng(2), 5):
        numeric = np.column_stack(
            [
                (robot.tool_position(q + eps * e) - robot.tool_position(q - eps * e)) / (2 * eps)
                for e in np.eye(6)
            ]
        )
        np.testing.assert_allclose(robot.tool_jacobian(q), numeric, atol=1e-8)


def test_jdot_qd_matches_finite_difference_of_jacobian(robot: RobotModel) -> None:
    eps = 1e-6
    for q, qd in random_states(np.random.default_rng(3), 10):
        kin = robot.tool_kinematics(q, qd)
        J_plus, J_minus = robot.tool_jacobian(q + eps * qd), robot.tool_jacobian(q - eps * qd)
        numeric = (J_plus - J_minus) / (2 * eps) @ qd
        np.testing.assert_allclose(kin.jdot_qd, numeric, atol=1e-6)
        np.testing.assert_allclose(kin.J, robot.tool_jacobian(q), atol=1e-14)
        np.testing.assert_allclose(kin.p, robot.tool_position(q), atol=1e-14)


def test_tool_kinematics_at_rest_is_tool_kinematics_at_zero_speed(robot: RobotModel) -> None:
    """The velocity-level CBF's kinematics: bitwise the full pass's position and Jacobian at
    ``qd = 0``, even after a pass at another state, and ``Jdot qd`` zero."""
    for q, qd in random_states(np.random.default_rng(8), 10):
        robot.tool_kinematics(q + 0.3, qd)  # the data hold another state's placements
        rest, full = robot.tool_kinematics_at_rest(q), robot.tool_kinematics(q, np.zeros(6))
        assert np.array_equal(rest.p, full.p) and np.array_equal(rest.J, full.J)
        assert np.array_equal(rest.jdot_qd, full.jdot_qd) and not np.any(rest.jdot_qd)
    with pytest.raises(ValueError, match="q"):
        robot.tool_kinematics_at_rest(np.full(6, np.nan))


def test_forward_dynamics_inverts_the_equation_of_motion(robot: RobotModel) -> None:
    rng = np.random.default_rng(4)
    for q, qd in random_states(rng, 5):
        u = rng.uniform(-10, 10, 6)
        qdd = robot.forward_dynamics(q, qd, u)
        np.testing.assert_allclose(
            robot.mass_matrix(q) @ qdd + robot.bias_forces(q, qd), u, atol=1e-9
        )
        np.testing.assert_allclose(
            robot.coriolis(q, qd) + robot.gravity(q), robot.bias_forces(q, qd), atol=1e-12
        )


def test_nominal_model_is_paper_eq_43(robot: RobotModel) -> None:
    nominal = NominalModel(robot)
    q, qd = random_states(np.random.default_rng(5), 1)[0]
    x = np.concatenate([q, qd])
    np.testing.assert_allclose(nominal.mass_matrix(q), 0.8 * robot.mass_matrix(q))
    np.testing.assert_allclose(nominal.bias_forces(q, qd), 0.9 * robot.coriolis(q, qd), atol=1e-12)
    f0, g0 = nominal.f0(x), nominal.g0(x)
    assert f0.shape == (12,) and g0.shape == (12, 6)
    np.testing.assert_array_equal(f0[:6], qd)
    np.testing.assert_array_equal(g0[:6], 0.0)
    np.testing.assert_allclose(g0[6:] @ nominal.mass_matrix(q), np.eye(6), atol=1e-9)


@pytest.mark.parametrize("payload_kg", [0.0, 0.7])
def test_true_uncertainty_closes_the_model_gap(payload_kg: float) -> None:
    true_robot = RobotModel(payload_kg=payload_kg)
    nominal = NominalModel(RobotModel(), ModelScales(0.8, 0.9, 0.0))
    rng = np.random.default_rng(6)
    for q, qd in random_states(rng, 10):
        x, u = np.concatenate([q, qd]), rng.uniform(-10, 10, 6)
        f0_low, g0_low = nominal.acceleration_terms(x)
        Da, Dm = model_uncertainty(true_robot, nominal, x)
        np.testing.assert_allclose(
            f0_low + g0_low @ u + Da + Dm @ u, true_robot.forward_dynamics(q, qd, u), atol=1e-8
        )


def test_exact_nominal_model_has_no_uncertainty(robot: RobotModel) -> None:
    nominal = NominalModel(robot, ModelScales(1.0, 1.0, 1.0))
    x = np.concatenate(random_states(np.random.default_rng(7), 1)[0])
    Da, Dm = model_uncertainty(robot, nominal, x)
    np.testing.assert_allclose(Da, 0.0, atol=1e-9)
    np.testing.assert_allclose(Dm, 0.0, atol=1e-9)


@pytest.mark.parametrize(
    "scales", [(0.0, 0.9, 0.0), (-1.0, 0.9, 0.0), (0.8, -0.1, 0.0), (0.8, 0.9, float("nan"))]
)
def test_model_scales_reject_bad_values(scales: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError, match="ModelScales"):
        ModelScales(*scales)


def test_model_rejects_bad_states(robot: RobotModel) -> None:
    with pytest.raises(ValueError, match="shape"):
        robot.mass_matrix(np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        robot.bias_forces(np.zeros(6), np.array([0, 0, np.nan, 0, 0, 0]))
    with pytest.raises(ValueError, match="payload"):
        RobotModel(payload_kg=-1.0)


def test_unreadable_urdf_raises(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="cannot read URDF"):
        RobotModel.from_urdf(tmp_path / "missing.urdf", "tool0")
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'/>")
    with pytest.raises(ValueError):
        RobotModel.from_urdf(broken, "tool0")


@pytest.mark.parametrize("shape", [(1,), (12,), (6, 7), (65,), (2000,)])
def test_all_finite_finds_every_nan_and_infinity(shape: tuple[int, ...]) -> None:
    """The input checks' finiteness test (a Python loop up to 64 entries, numpy above): every
    NaN, +inf and -inf at any position is found, and finite extremes pass."""
    rng = np.random.default_rng(7)
    array = rng.normal(0.0, 1.0, shape)
    assert all_finite(array)
    extremes = array.copy().ravel()
    extremes[0], extremes[-1] = np.finfo(np.float64).max, -np.finfo(np.float64).max
    assert all_finite(extremes.reshape(shape))  # finite, though their sum is not
    for bad in (np.nan, np.inf, -np.inf):
        for index in {0, array.size // 2, array.size - 1}:
            broken = array.copy().ravel()
            broken[index] = bad
            assert not all_finite(broken.reshape(shape)), (bad, index)
