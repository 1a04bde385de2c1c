"""Gymnasium environments: the torque-controlled UR3 with a spherical obstacle."""

from gpcbf_gym.envs.arm_obstacle_env import ArmObstacleEnv
from gpcbf_gym.envs.tasks import HOME_Q, ReachTask, Task, TrackTask

__all__ = ["HOME_Q", "ArmObstacleEnv", "ReachTask", "Task", "TrackTask"]
