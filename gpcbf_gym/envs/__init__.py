"""Gymnasium environments: the torque-controlled UR3 with a spherical obstacle."""

from gpcbf_gym.envs.tasks import HOME_Q, ReachTask, Task, TrackTask
from gpcbf_gym.envs.ur3_obstacle_env import UR3ObstacleEnv

__all__ = ["HOME_Q", "ReachTask", "Task", "TrackTask", "UR3ObstacleEnv"]
