"""Data collection (Algorithm 1) with optional excitation.

Run any policy that speaks ``predict`` in the environment; every ``stride`` control steps, at the
visited state ``x`` and with the policy's torque ``u``, measure (without disturbing the episode)

* the drift sample ``Da ~ qdd(x', 0) - f0_low(x')`` and
* the total sample ``Delta ~ qdd(x'', u'') - f0_low(x'') - g0_low(x'') u''``,

where ``x'``, ``x''`` are the visited state perturbed by Gaussian noise (std ``q_noise`` rad,
``qd_noise`` rad/s) and ``u'' = u + N(0, (torque_noise * limits)^2)`` clipped to the limits.

The paper's literal recipe (``EXCITATION_PRESETS["paper"]``: no perturbation) samples one 1-D
curve in state space, on which ``u`` is a function of ``x``; the GP is then blind a short way off
the curve and cannot tell ``Dm u`` from ``Da``. The default, ``"excited"`` (0.1 rad, 0.3 rad/s,
15 % of the torque limits), was measured to fix both (README, GP section).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from gpcbf_gym.envs.arm_obstacle_env import ArmObstacleEnv
from gpcbf_gym.learning.dataset import UncertaintyDataset
from gpcbf_gym.robot._validate import nonnegative
from gpcbf_gym.types import PolicyPredictor


@dataclass(frozen=True)
class Excitation:
    """Perturbations applied when sampling the model error.

    Attributes:
        q_noise: std of the joint position perturbation, rad.
        qd_noise: std of the joint velocity perturbation, rad/s.
        torque_noise: std of the torque perturbation as a fraction of the torque limits.
    """

    q_noise: float = 0.1
    qd_noise: float = 0.3
    torque_noise: float = 0.15

    def __post_init__(self) -> None:
        for name in ("q_noise", "qd_noise", "torque_noise"):
            value = getattr(self, name)
            nonnegative(f"Excitation.{name}", value)


EXCITATION_PRESETS: dict[str, Excitation] = {
    "paper": Excitation(0.0, 0.0, 0.0),
    "excited": Excitation(),
}
"""``paper``: the literal recipe (visited states, policy torque); ``excited``: the default."""

CALIBRATION_EXCITATION = Excitation(0.0, 0.0, Excitation().torque_noise)
"""Held-out samples like the filter's queries (:mod:`gpcbf_gym.learning.calibration`): the
states the policy visits, unperturbed, under the default excitation's torques."""


def residual(
    env: ArmObstacleEnv, x: NDArray[np.float64], u: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Measured ``qdd(x, u) - f0_low(x) - g0_low(x) u`` (6,) rad/s^2, episode undisturbed."""
    f0_low, g0_low = env.nominal_model.acceleration_terms(x)
    return env.measure_acceleration(u, state=x) - f0_low - g0_low @ u


def collect(
    env: gym.Env[Any, Any],
    policy: PolicyPredictor,
    episodes: int = 1,
    excitation: Excitation | None = None,
    stride: int = 5,
    seed: int = 0,
    progress: bool = False,
) -> UncertaintyDataset:
    """Run ``episodes`` episodes of ``policy`` in ``env`` and sample the model error.

    Args:
        env: a (possibly wrapped) :class:`ArmObstacleEnv`; the policy acts through the wrappers.
        policy: anything with SB3's ``predict``.
        episodes: number of episodes; episode ``i`` is reset with seed ``seed + i``.
        excitation: perturbations (default: ``EXCITATION_PRESETS["excited"]``).
        stride: sample every ``stride`` control steps.
        seed: seeds the episodes and the perturbations.
        progress: show a tqdm bar over episodes.
    """
    base = env.unwrapped
    if not isinstance(base, ArmObstacleEnv):
        raise TypeError(f"expected an ArmObstacleEnv underneath, got {type(base).__name__}")
    if episodes < 1 or stride < 1:
        raise ValueError(f"episodes and stride must be >= 1, got {episodes}, {stride}")
    excitation = excitation if excitation is not None else EXCITATION_PRESETS["excited"]
    rng = np.random.default_rng(seed)
    limits = base.torque_scaling.limits
    n = len(limits)
    x_noise = np.concatenate([np.full(n, excitation.q_noise), np.full(n, excitation.qd_noise)])
    rows: dict[str, list[NDArray[np.float64]]] = {k: [] for k in ("dx", "dr", "tx", "tu", "tr")}
    for episode in tqdm(range(episodes), desc="collecting", disable=not progress):
        observation, _ = env.reset(seed=seed + episode)
        start, done, step = np.array([True]), False, 0
        while not done:
            action, _ = policy.predict(observation, episode_start=start, deterministic=True)
            start = np.array([False])
            if step % stride == 0:
                x = base.state
                u = base.torque_scaling.torque(action)
                x_drift = x + rng.normal(0.0, 1.0, x.shape) * x_noise
                x_total = x + rng.normal(0.0, 1.0, x.shape) * x_noise
                u_total = u + rng.normal(0.0, excitation.torque_noise, n) * limits
                u_total = np.clip(u_total, -limits, limits)
                rows["dx"].append(x_drift)
                rows["dr"].append(residual(base, x_drift, np.zeros(n)))
                rows["tx"].append(x_total)
                rows["tu"].append(u_total)
                rows["tr"].append(residual(base, x_total, u_total))
            observation, _, terminated, truncated, _ = env.step(action)
            done, step = bool(terminated or truncated), step + 1
    keys = {"drift_x": "dx", "drift_r": "dr", "total_x": "tx", "total_u": "tu", "total_r": "tr"}
    arrays = {
        key: np.array(rows[short]).reshape(-1, 2 * n if key.endswith("_x") else n)
        for key, short in keys.items()
    }
    return UncertaintyDataset.of_arrays(arrays, base.arm.name, np.array(limits))
