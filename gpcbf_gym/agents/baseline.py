"""The paper's baseline nominal controller as a policy: CBF velocity planner + PID tracker.

:class:`PlannerPIDPolicy` speaks stable-baselines3's ``PolicyPredictor`` protocol,
``predict(observation, state, episode_start, deterministic) -> (action, state)``, and returns the
environment's normalised action, so ``stable_baselines3.common.evaluation.evaluate_policy`` and
this project's evaluation loop treat it exactly like a trained agent.

On every new episode (the first call, ``episode_start=True``, or after :meth:`reset`; see
:mod:`~gpcbf_gym.agents.episodes`) it plans from the observed start configuration and obstacle:
on the Track task it follows the task's reference ``P(t)``; on the Reach task it plans a
minimum-jerk tool path from the observed tool position to the observed goal. Otherwise, also
when ``episode_start`` is not given, it steps through the current plan one control period per
call.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.agents.episodes import EpisodeSlots
from gpcbf_gym.agents.pid import PIDGains, PIDTracker
from gpcbf_gym.agents.planner import CBFVelocityPlanner, Plan, PlannerConfig, Reference
from gpcbf_gym.agents.references import minimum_jerk
from gpcbf_gym.constraints import ArmConstraints
from gpcbf_gym.envs.arm_obstacle_env import ArmObstacleEnv
from gpcbf_gym.envs.observation import ObservationLayout
from gpcbf_gym.envs.tasks import TrackTask
from gpcbf_gym.robot.model import RobotModel
from gpcbf_gym.robot.points import ControlPoint, beyond_tool
from gpcbf_gym.robot.scaling import TorqueScaling
from gpcbf_gym.shapes import Obstacle


@dataclass
class _Episode:
    plan: Plan
    tracker: PIDTracker
    step: int = 0


class PlannerPIDPolicy:
    """CBF-planner + PID baseline for the arm obstacle environments (any arm).

    Args:
        robot: kinematics used by the planner (the nominal model's, which are exact); its
            spec sets the defaults of ``layout``, ``gains`` and the torque scaling.
        control_dt: control period of the environment, s.
        horizon_s: how far ahead to plan, s (the episode length).
        reference: the tool reference for the Track task; ``None`` plans a minimum-jerk path to
            the observed goal (Reach task).
        reach_move_s: duration of the minimum-jerk move when ``reference`` is ``None``, s.
        planner_config: planner gains; ``gains``: PID gains (default
            :meth:`PIDGains.for_robot` of the arm).
        layout: the observation's slots (default: one obstacle slot of the arm; ``from_env``:
            the env's).
        points: control points the plan keeps out of every obstacle (default: the tool point;
            ``from_env``: the env's).
        static_obstacles: obstacles the observation does not hold (planes, boxes, capsules),
            planned around as the observed spheres (``from_env``: the env's).
        constraints: joint limits, workspace and self-collision rows for the plan
            (``from_env``: the env's; indices into ``points``).
    """

    def __init__(
        self,
        robot: RobotModel,
        control_dt: float,
        horizon_s: float,
        reference: Reference | None = None,
        reach_move_s: float = 1.5,
        planner_config: PlannerConfig | None = None,
        gains: PIDGains | None = None,
        layout: ObservationLayout | None = None,
        points: Sequence[ControlPoint] | None = None,
        static_obstacles: Sequence[Obstacle] = (),
        constraints: ArmConstraints | None = None,
    ) -> None:
        self.robot = robot
        self.static_obstacles = tuple(static_obstacles)
        self.constraints = constraints
        arm = robot.spec
        self.layout = layout if layout is not None else ObservationLayout(robot=arm)
        """The observation's slots (the env's ``layout``; default: one obstacle slot)."""
        if self.layout.robot.n_joints != arm.n_joints:
            raise ValueError(
                f"layout is for {self.layout.robot.name} ({self.layout.robot.n_joints} joints), "
                f"the model for {arm.name} ({arm.n_joints})"
            )
        self.points = beyond_tool(points, arm)
        """Control points the plan keeps out of the obstacles (None: the tool point)."""
        self.control_dt = float(control_dt)
        self.horizon_s = float(horizon_s)
        self.reference = reference
        self.reach_move_s = float(reach_move_s)
        self.planner_config = planner_config if planner_config is not None else PlannerConfig()
        self.gains = gains if gains is not None else PIDGains.for_robot(arm)
        if self.gains.n_joints != arm.n_joints:
            raise ValueError(f"gains have {self.gains.n_joints} joints, {arm.name} {arm.n_joints}")
        self.torque_scaling = TorqueScaling.of(arm)
        """Normalises the PID torque (the arm's torque limits)."""
        self._episodes = EpisodeSlots(self._start_episode, self.layout.size)

    def reset(self) -> None:
        """Forget the current episodes: the next call plans anew."""
        self._episodes.reset()

    def _start_episode(self, observation: NDArray[np.float64]) -> _Episode:
        return _Episode(self.plan_for(observation), PIDTracker(self.gains, self.control_dt))

    @classmethod
    def from_env(cls, env: gym.Env[Any, Any], **kwargs: Any) -> PlannerPIDPolicy:
        """Build for a (possibly wrapped) arm obstacle environment."""
        base = env.unwrapped
        if not isinstance(base, ArmObstacleEnv):
            raise TypeError(f"expected an ArmObstacleEnv underneath, got {type(base).__name__}")
        reference = base.task.target if isinstance(base.task, TrackTask) else None
        return cls(
            base.nominal_model.robot,
            control_dt=base.control_dt,
            horizon_s=base.max_steps * base.control_dt,
            reference=reference,
            **{
                "layout": base.layout,
                "points": base.control_points,
                "static_obstacles": base.static_obstacles,
                "constraints": base.constraints,
                **kwargs,
            },
        )

    def plan_for(self, observation: NDArray[np.floating[Any]]) -> Plan:
        """Plan from an observation (start configuration, obstacle, goal)."""
        layout = self.layout
        obs = layout.checked(observation)
        reference = self.reference or minimum_jerk(
            obs[layout.tool], obs[layout.target], self.reach_move_s
        )
        planner = CBFVelocityPlanner(
            self.robot,
            (*layout.obstacles(obs), *self.static_obstacles),
            self.planner_config,
            self.points,
            self.constraints,
        )
        return planner.plan(obs[layout.q], reference, self.horizon_s, self.control_dt)

    def predict(
        self,
        observation: NDArray[np.floating[Any]],
        state: tuple[NDArray[np.float64], ...] | None = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], tuple[NDArray[np.float64], ...] | None]:
        """Normalised torque action(s) for one observation (size,) or a batch (n, size)."""
        batch, batched = self._episodes.batch(observation)
        episodes = self._episodes.slots(batch, episode_start)
        actions = np.array([self._act(e, row) for e, row in zip(episodes, batch, strict=True)])
        return (actions if batched else actions[0]), state

    def _act(self, episode: _Episode, obs: NDArray[np.float64]) -> NDArray[np.float32]:
        k = min(episode.step, len(episode.plan) - 1)
        layout = self.layout
        u = episode.tracker.torque(
            obs[layout.q], obs[layout.qd], episode.plan.q[k], episode.plan.qd[k]
        )
        episode.step += 1
        return self.torque_scaling.action(u)
