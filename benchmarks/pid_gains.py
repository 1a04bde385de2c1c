"""How the PID's default natural frequency was chosen: joint tracking error and obstacle entry
for omega_n = 10, 15, 20, 30 rad/s on the Track task (no filter). Prints a table, writes JSON.

    python benchmarks/pid_gains.py [--out benchmarks/results/pid_gains.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gpcbf_gym.agents import PIDGains, PlannerPIDPolicy
from gpcbf_gym.agents.pid import _UNIT_INERTIA
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.rollout import joint_rmse, rollout, summarise


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/pid_gains.json"))
    args = parser.parse_args()
    rows = []
    for omega in (10.0, 15.0, 20.0, 30.0):
        gains = PIDGains(
            kp=tuple(_UNIT_INERTIA * omega**2),
            kd=tuple(_UNIT_INERTIA * 2 * omega),
            ki=tuple(_UNIT_INERTIA * omega**3 / 8),
        )
        env = ArmObstacleEnv(task="track")
        policy = PlannerPIDPolicy.from_env(env, gains=gains)
        trajectory = rollout(env, policy, seed=0)
        plan = policy.plan_for(env.reset(seed=0)[0])
        rows.append(
            {
                "omega_n": omega,
                "joint_rmse_rad": joint_rmse(trajectory, plan.q),
                **summarise(trajectory),
            }
        )
    print("| ω_n (rad/s) | joint RMSE q − q_safe (rad) | min b (m²) | steps with b < 0 |")
    print("|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['omega_n']:.0f} | {r['joint_rmse_rad']:.4f} | {r['min_b']:.2e} | "
            f"{r['violation_steps']} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
