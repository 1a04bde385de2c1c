"""One evaluation loop for every controller: roll out a policy, record, summarise.

Any ``predict``-policy (the baseline, an SB3 agent) acts in any of the environments, filtered
(a :class:`~gpcbf_gym.wrappers.SafetyFilter` around the env) or not; :func:`rollout` records the
trajectory and :func:`summarise` turns it into the numbers of the comparison table.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.constraints import VIOLATION_KINDS
from gpcbf_gym.types import PolicyPredictor


@dataclass(frozen=True)
class Trajectory:
    """A recorded episode (``n`` control steps, values after each step).

    Attributes:
        t: (n,) time, s. x: (n, 12) state. tool: (n, 3) tool position, m.
        target: (n, 3) reference or goal, m. b: (n,) barrier, m^2. distance: (n,) to the
        obstacle surface, m. cost: (n,) 1 inside the obstacle. u_nominal, u_safe: (n, 6) Nm.
        psi1: (n,) ``bd + k1 b`` before the step (filtered runs; NaN otherwise).
        feasible: (n,) filter QP feasible (True for unfiltered runs). solve_time_s: (n,) filter
        time per step (NaN for unfiltered runs). reward: (n,). success: (n,) 1.0 where the
        task reports success (Reach: the tool within the success radius of the goal), 0.0
        where not, NaN for tasks that report none (Track). infeasible_cause: (n,) what made
        the rows infeasible at that step (``info["safety"]["infeasibility"]["cause"]``, see
        :mod:`gpcbf_gym.safety.diagnosis`), ``""`` where they were not. error_lower: (n,) the
        filter's lower bound on the first obstacle row's model-error term at the state before
        the step and the torque applied (``info["safety"]["error_lower"][0]``; NaN unfiltered).
        solver_status: (n,) the filter's ``solver_status`` (``""`` unfiltered).
        violations: (n, 4) the worst violation of each kind of
        :data:`~gpcbf_gym.constraints.VIOLATION_KINDS` after the step (``info["violations"]``:
        m, or rad for joint limits; 0 when satisfied or not on).
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    tool: NDArray[np.float64]
    target: NDArray[np.float64]
    b: NDArray[np.float64]
    distance: NDArray[np.float64]
    cost: NDArray[np.float64]
    u_nominal: NDArray[np.float64]
    u_safe: NDArray[np.float64]
    psi1: NDArray[np.float64]
    feasible: NDArray[np.bool_]
    solve_time_s: NDArray[np.float64]
    reward: NDArray[np.float64]
    success: NDArray[np.float64]
    infeasible_cause: NDArray[np.str_]
    error_lower: NDArray[np.float64]
    solver_status: NDArray[np.str_]
    violations: NDArray[np.float64]

    def as_arrays(self) -> dict[str, NDArray[Any]]:
        """Field name -> array (for ``np.savez``)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def rollout(env: gym.Env[Any, Any], policy: PolicyPredictor, seed: int = 0) -> Trajectory:
    """Run one episode of ``policy`` in ``env`` from ``reset(seed=seed)`` and record it."""
    base: Any = env.unwrapped
    observation, _ = env.reset(seed=seed)
    start = np.array([True])
    rec: dict[str, list[Any]] = {f.name: [] for f in fields(Trajectory)}
    reports_success = bool(getattr(getattr(base, "task", None), "reports_success", False))
    done = False
    while not done:
        action, _ = policy.predict(observation, episode_start=start, deterministic=True)
        start = np.array([False])
        observation, reward, terminated, truncated, info = env.step(action)
        done = bool(terminated or truncated)
        safety = info.get("safety")
        rec["t"].append(info["time"])
        rec["x"].append(base.state)
        rec["tool"].append(info["tool_position"])
        rec["target"].append(info["target"])
        rec["b"].append(info["b"])
        rec["distance"].append(info["distance_m"])
        rec["cost"].append(info["cost"])
        rec["u_safe"].append(info["torque"])
        rec["u_nominal"].append(safety["u_nominal"] if safety else info["torque"])
        rec["psi1"].append(float(np.min(safety["psi1"])) if safety else np.nan)
        rec["feasible"].append(bool(safety["feasible"]) if safety else True)
        rec["solve_time_s"].append(safety["solve_time_s"] if safety else np.nan)
        rec["reward"].append(float(reward))
        rec["success"].append(float(info.get("is_success", False)) if reports_success else np.nan)
        rec["solver_status"].append(str(safety["solver_status"]) if safety else "")
        lower = safety.get("error_lower") if safety else None
        rec["error_lower"].append(np.nan if lower is None else float(np.asarray(lower)[0]))
        why = safety.get("infeasibility") if safety else None
        rec["infeasible_cause"].append(str(why["cause"]) if why else "")
        found = info.get("violations", {})
        rec["violations"].append([float(found.get(kind, 0.0)) for kind in VIOLATION_KINDS])
    return Trajectory(**{k: np.asarray(v) for k, v in rec.items()})


def summarise(trajectory: Trajectory) -> dict[str, float]:
    """The comparison table's numbers for one trajectory, and its ``steps``: every metric of
    :data:`~gpcbf_gym.episode_metrics.EPISODE_METRICS` (where each is defined)."""
    from gpcbf_gym.episode_metrics import summarise as episode_summary

    return episode_summary(trajectory)


def joint_rmse(trajectory: Trajectory, planned_q: NDArray[np.float64]) -> float:
    """RMS joint error ``q - q_safe`` (rad) of a trajectory against a plan ``q_safe`` (N, n).

    ``trajectory.x[k]`` is the state after step ``k``, so it is compared with ``q_safe[k + 1]``
    (the last planned point once the plan ends).
    """
    index = np.minimum(np.arange(1, len(trajectory.t) + 1), len(planned_q) - 1)
    n = planned_q.shape[1]
    return float(np.sqrt(np.mean((trajectory.x[:, :n] - planned_q[index]) ** 2)))
