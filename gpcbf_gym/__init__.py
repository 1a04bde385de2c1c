"""gpcbf-gym: arm obstacle environments and a GP-HOCBF safety filter for wrong dynamics models.

Importing the package registers the environments with Gymnasium::

    import gymnasium as gym
    import gpcbf_gym  # noqa: F401

    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0")
    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0", scenario="my_cell.json")  # gpcbf_gym.scenarios
    env = gym.make("gpcbf_gym/ArmObstacleTrack-v0", robot="panda")  # gpcbf_gym.robot.ROBOTS

Every id takes ``robot=`` (default ``"ur3"``); the ``Arm`` ids are the same environments under a
name that does not suggest one arm.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

ENV_IDS: dict[str, str] = {
    "gpcbf_gym/UR3ObstacleReach-v0": "reach",
    "gpcbf_gym/UR3ObstacleTrack-v0": "track",
    "gpcbf_gym/ArmObstacleReach-v0": "reach",
    "gpcbf_gym/ArmObstacleTrack-v0": "track",
}
"""Registered environment ids and the task each one runs."""

for _env_id, _task in ENV_IDS.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point="gpcbf_gym.envs.arm_obstacle_env:make_env",
            kwargs={"task": _task},
        )

__all__ = ["ENV_IDS", "__version__"]
