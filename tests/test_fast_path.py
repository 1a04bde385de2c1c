"""The fast path (cached exact GP posterior + DAQP) gives the reference path's numbers
(GPyTorch prediction + the cvxpy formulation)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import GPFitConfig, GPUncertainty, collect, fit_uncertainty
from gpcbf_gym.robot import TORQUE_LIMITS
from gpcbf_gym.rollout import rollout
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter


@pytest.fixture(scope="module")
def setup() -> tuple[ArmObstacleEnv, GPUncertainty, np.ndarray, np.ndarray]:
    env = ArmObstacleEnv(task="track")
    policy = PlannerPIDPolicy.from_env(env)
    model = fit_uncertainty(collect(env, policy, stride=10), GPFitConfig(n_max=150, iterations=30))
    trajectory = rollout(env, policy)
    rng = np.random.default_rng(7)
    picks = rng.choice(np.arange(1000, 1500), 300)  # where the tool is near the obstacle
    states = trajectory.x[picks] + rng.normal(0, 1, (300, 12)) * np.r_[[0.03] * 6, [0.3] * 6]
    torques = trajectory.u_nominal[picks] + rng.normal(0, 0.2, (300, 6)) * TORQUE_LIMITS
    return env, model, states, np.clip(torques, -TORQUE_LIMITS, TORQUE_LIMITS)


def test_gp_fast_path_equals_gpytorch(setup: tuple) -> None:
    _, model, states, _ = setup
    reference = replace(model, reference=True)
    scale = model.total_gp.target_std
    for x in states[:100]:
        for fast, ref in zip(model.predictions(x), reference.predictions(x), strict=True):
            np.testing.assert_allclose(fast / scale, ref / scale, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("torque_scale", [1.0, 0.05])
def test_filter_fast_path_equals_reference(setup: tuple, torque_scale: float) -> None:
    """Full torque box (inactive and active rows), and a tight box where the hard QP is often
    infeasible and the relaxed QP decides."""
    env, model, states, torques = setup
    limits = tuple(torque_scale * TORQUE_LIMITS)
    torques = np.clip(torques, -np.asarray(limits), np.asarray(limits))
    fast = GPHOCBFFilter(
        env.nominal_model, [env.obstacle], model, FilterConfig(torque_limits=limits)
    )
    reference = GPHOCBFFilter(
        env.nominal_model,
        [env.obstacle],
        replace(model, reference=True),
        FilterConfig(qp_solver="cvxpy", torque_limits=limits),
    )
    statuses = []
    for x, u_nom in zip(states, torques, strict=True):
        u_fast, report_fast = fast.filter(x, u_nom)
        u_ref, report_ref = reference.filter(x, u_nom)
        kind = report_fast.solver_status.split(":")[0]
        statuses.append(kind)
        # what is promised: the same torques, the same feasibility, and "infeasible" only when
        # a certificate proves it (not a solver's status string)
        np.testing.assert_allclose(u_fast, u_ref, atol=1e-6, err_msg=kind)
        assert report_fast.feasible == report_ref.feasible, (kind, report_ref.solver_status)
        if not report_fast.feasible:
            assert report_fast.certificate is not None and report_fast.certificate["infeasible"]
        np.testing.assert_allclose(report_fast.sig_a, report_ref.sig_a, rtol=1e-6, atol=1e-9)
    counts = {k: statuses.count(k) for k in set(statuses)}
    print(f"fast vs reference on {len(states)} states, box x{torque_scale}: {counts}")
    if torque_scale == 1.0:
        assert counts.get("optimal", 0) >= 20 and counts.get("inactive", 0) >= 20
    else:
        assert counts.get("relaxed", 0) >= 5
