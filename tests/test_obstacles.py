"""Several obstacles: the observation's named slots, the env's scene and options, and every
reader (baseline planner, velocity shield, safety filter) seeing all spheres."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401
from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.agents.resolved_rate import ResolvedRateCommander
from gpcbf_gym.barrier import Sphere
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.envs.observation import MAX_OBSTACLES, ObservationLayout, layout_of
from gpcbf_gym.wrappers import SafetyFilter

THREE = [((0.30, 0.11, 0.14), 0.05), ((0.20, 0.25, 0.20), 0.04), ((0.40, -0.10, 0.25), 0.03)]


def test_layout_slots_round_trip_and_mask() -> None:
    layout = ObservationLayout(4)
    spheres = [Sphere(c, r) for c, r in THREE]
    obs = layout.build(np.arange(6) * 0.1, -np.ones(6), [0.3, 0.1, 0.3], [0.2, 0.0, 0.1], spheres)
    assert obs.shape == (layout.size,) == (34,) and obs.dtype == np.float32
    assert layout.space().contains(obs)
    np.testing.assert_array_equal(layout.mask(obs), [True, True, True, False])
    decoded = layout.obstacles(obs)
    assert len(decoded) == 3
    for got, want in zip(decoded, spheres, strict=True):
        np.testing.assert_allclose(got.center, want.center, atol=1e-7)
        assert got.radius == pytest.approx(want.radius, abs=1e-7)
    np.testing.assert_allclose(obs[layout.q], np.arange(6) * 0.1, atol=1e-7)
    np.testing.assert_allclose(obs[layout.target], [0.2, 0.0, 0.1], atol=1e-7)
    assert ObservationLayout().size == 22 and layout_of(np.zeros((5, 34))) == layout


@pytest.mark.parametrize("size", [21, 23, 18, 18 + 4 * (MAX_OBSTACLES + 1)])
def test_layout_rejects_a_length_no_layout_has(size: int) -> None:
    with pytest.raises(ValueError, match="18 \\+ 4 k"):
        ObservationLayout.for_size(size)


def test_layout_rejects_bad_slot_counts_and_overfull_scenes() -> None:
    for slots in (0, MAX_OBSTACLES + 1, 1.5):
        with pytest.raises(ValueError, match="obstacle_slots"):
            ObservationLayout(slots)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="do not fit"):
        ObservationLayout(1).build(
            np.zeros(6), np.zeros(6), np.zeros(3), np.zeros(3), [Sphere(c, r) for c, r in THREE]
        )


def test_three_obstacle_env_observes_and_scores_every_sphere() -> None:
    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0", obstacles=THREE, obstacle_slots=4)
    base = env.unwrapped
    assert isinstance(base, ArmObstacleEnv)
    observation, info = env.reset(seed=0)
    assert env.observation_space.shape == (34,) and base.layout.obstacle_slots == 4
    assert [s.radius for s in base.obstacles] == [0.05, 0.04, 0.03]
    np.testing.assert_array_equal(base.layout.mask(observation), [True, True, True, False])
    p = info["tool_position"]
    assert info["b"] == pytest.approx(min(s.barrier(p) for s in base.obstacles))
    assert info["distance_m"] == pytest.approx(min(s.surface_distance(p) for s in base.obstacles))
    # the tool inside the third sphere only: cost 1, b is that sphere's
    base.task.obstacles = (*base.obstacles[:2], Sphere(tuple(p), 0.02))
    _, _, _, _, info = env.step(np.zeros(6, np.float32))
    assert info["cost"] == 1.0 and info["b"] < 0.0
    env.close()


def test_reset_options_replace_the_spheres_for_one_episode() -> None:
    env = ArmObstacleEnv(task="track", obstacles=THREE[:2], obstacle_slots=3)
    observation, _ = env.reset(seed=0, options={"obstacles": THREE})
    assert len(env.obstacles) == 3 and env.layout.mask(observation).all()
    observation, _ = env.reset(seed=1)
    assert len(env.obstacles) == 2 and env.layout.mask(observation).tolist() == [True, True, False]
    with pytest.raises(ValueError, match="do not fit"):
        env.reset(options={"obstacles": THREE * 2})
    with pytest.raises(ValueError, match="one-obstacle"):
        env.reset(options={"obstacle_radius": 0.04})
    with pytest.raises(ValueError, match="not both"):
        env.reset(options={"obstacles": THREE, "obstacle_radius": 0.04})
    env.close()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"obstacles": THREE, "obstacle_radius": 0.05}, "not both"),
        ({"obstacles": []}, "1 to 16"),
        ({"obstacles": THREE * 3}, "at most 8"),
        ({"obstacles": [((0.3, 0.1), 0.05)]}, "obstacles\\[0\\]"),
        ({"obstacles": [((0.3, 0.1, 0.2), -0.05)]}, "obstacles\\[0\\]"),
        ({"obstacles": [{"center": [0.3, 0.1, 0.2]}]}, "obstacles\\[0\\]"),
        ({"obstacles": ((0.3, 0.1, 0.2), 0.05)}, "obstacles\\[0\\]"),
        ({"obstacles": THREE, "obstacle_slots": 2}, "obstacle_slots"),
    ],
)
def test_bad_scenes_are_clear_errors(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ArmObstacleEnv(task="track", **kwargs)  # type: ignore[arg-type]


def test_spheres_come_as_objects_pairs_or_mappings() -> None:
    env = ArmObstacleEnv(
        task="reach",
        obstacles=[
            Sphere((0.30, 0.11, 0.60), 0.03),
            {"center": [0.5, 0.3, 0.6], "radius": 0.02},
            ((0.0, -0.4, 0.7), 0.02),
        ],
    )
    env.reset(seed=3)
    assert len(env.obstacles) == 3  # Reach keeps fixed spheres and draws start and goal
    p = env.true_model.tool_position(env.state[:6])
    assert min(s.surface_distance(p) for s in env.obstacles) > 0.03
    assert min(s.surface_distance(env.task.goal) for s in env.obstacles) > 0.03  # type: ignore[attr-defined]
    env.close()


def test_readers_see_every_sphere() -> None:
    env = ArmObstacleEnv(task="track", obstacles=THREE)
    observation, _ = env.reset(seed=0)
    plan = PlannerPIDPolicy.from_env(env).plan_for(observation)
    assert plan.b.shape[1] == 3 and plan.b.min() >= -1e-6
    filtered = SafetyFilter(env, mode="oracle")
    filtered.reset(seed=0)
    assert filtered.filter.obstacles == env.obstacles
    _, _, _, _, info = filtered.step(np.zeros(6, np.float32))
    assert len(info["safety"]["b"]) == 3
    command, _ = ResolvedRateCommander().predict(observation)
    assert command.shape == (6,)
    env.close()


class _Commander:
    """A stand-in for a saved SB3 agent trained on the one-obstacle observation (22,)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (22,), np.float32)

    def predict(self, observation: object, **kwargs: object) -> tuple[np.ndarray, None]:
        assert np.shape(observation) == (22,)
        return np.zeros(6, np.float32), None


def test_one_obstacle_agents_run_on_one_obstacle_envs_and_refuse_others_clearly() -> None:
    from gpcbf_gym.agents import VelocityCommandConfig, VelocityCommandPolicy

    policy = VelocityCommandPolicy(_Commander(), VelocityCommandConfig(), 0.002, shield=True)
    assert policy.layout == ObservationLayout(1)
    env = ArmObstacleEnv(task="reach")
    observation, _ = env.reset(seed=0)
    action, _ = policy.predict(observation)
    assert action.shape == (6,)
    three = ArmObstacleEnv(task="reach", obstacle_count=3)
    observation, _ = three.reset(seed=0)
    with pytest.raises(ValueError, match="\\(22,\\)"):
        policy.predict(observation)
    env.close()
    three.close()


def test_a_loaded_velocity_agents_shield_guards_the_scenes_control_points() -> None:
    from gpcbf_gym.agents import VelocityCommandConfig, VelocityCommandPolicy
    from gpcbf_gym.robot import UR3_CONTROL_POINTS

    points = [UR3_CONTROL_POINTS["tool"], UR3_CONTROL_POINTS["forearm"]]
    policy = VelocityCommandPolicy(
        _Commander(), VelocityCommandConfig(), 0.002, shield=True, points=points
    )
    env = ArmObstacleEnv(task="reach", control_points=["tool", "forearm"])
    observation, _ = env.reset(seed=0)
    policy.predict(observation)
    slot = policy._slots[0]
    assert slot is not None and slot.tracker.shield is not None
    assert slot.tracker.shield.planner.points == tuple(points)
    env.close()
