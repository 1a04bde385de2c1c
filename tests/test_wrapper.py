"""The SafetyFilter wrapper: on the stub env, then with SB3 and Gymnasium vector envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import gpcbf_gym  # noqa: F401
from gpcbf_gym.wrappers import RecordSafetyStats, SafetyFilter, find_safety_filter
from tests.stubs import PointMassEnv

REPORT_KEYS = {
    "mode",
    "u_nominal",
    "u_safe",
    "intervened",
    "b",
    "psi1",
    "margin",
    "slack",
    "feasible",
    "solver_status",
    "solve_time_s",
}


def test_wrapper_reports_and_keeps_the_stub_safe() -> None:
    raw, filtered = PointMassEnv(), SafetyFilter(PointMassEnv(), mode="nominal")
    for env in (raw, filtered):
        env.reset(seed=0)
    down = np.array([0, 0, -0.2, 0, 0, 0], dtype=np.float32)  # push towards the sphere
    raw_b, infos = [], []
    for _ in range(150):
        raw_b.append(raw.step(down)[4]["b"])
        infos.append(filtered.step(down)[4])
    assert min(raw_b) < 0  # unfiltered, the stub enters
    assert set(infos[-1]["safety"]) >= REPORT_KEYS
    assert any(i["safety"]["intervened"] for i in infos)
    assert not infos[0]["safety"]["intervened"]
    # the nominal model misses the stub's unknown downward force: the filter alone is not safe
    # with a wrong model, but it is on the exact one (gravity 0, mass 1)
    exact = SafetyFilter(PointMassEnv(mass=1.0, gravity=0.0), mode="nominal")
    exact.reset(seed=0)
    assert min(exact.step(down)[4]["b"] for _ in range(150)) >= -1e-9


def test_wrapper_refuses_to_overwrite_its_info_key() -> None:
    env = SafetyFilter(SafetyFilter(PointMassEnv(), mode="nominal"), mode="nominal")
    env.reset(seed=0)
    with pytest.raises(KeyError, match="safety"):
        env.step(np.zeros(6, dtype=np.float32))


@pytest.mark.parametrize(
    "action",
    [
        np.zeros(5),
        np.array([0, 0, np.nan, 0, 0, 0]),
        np.full(6, np.inf),
        [True, False, True, False, True, False],  # bools are not torques
        np.array(["0.1"] * 6),  # numeric strings
        np.full(6, 0.1 + 0.2j),  # complex: NumPy would drop the imaginary part
        np.array([0.1, None, 0.1, 0.1, 0.1, 0.1], dtype=object),
    ],
)
def test_wrapper_rejects_bad_actions(action: np.ndarray) -> None:
    """The wrapper refuses what the bare env refuses, before stepping (the episode goes on)."""
    env = SafetyFilter(PointMassEnv(), mode="nominal")
    env.reset(seed=0)
    before = env.unwrapped.state.copy()
    with pytest.raises(ValueError, match="action"):
        env.step(action)
    with pytest.raises(ValueError, match="action"):
        env.safe_action(action)
    np.testing.assert_array_equal(env.unwrapped.state, before)
    env.step(np.zeros(6))  # still usable


def test_wrapper_mode_checks() -> None:
    with pytest.raises(ValueError, match="needs an uncertainty"):
        SafetyFilter(PointMassEnv(), mode="gp")
    with pytest.raises(ValueError, match="mode"):
        SafetyFilter(PointMassEnv(), mode="magic")
    with pytest.raises(TypeError, match="true model"):
        SafetyFilter(PointMassEnv(), mode="oracle")
    with pytest.raises(TypeError, match="lacks"):
        SafetyFilter(gym.make("CartPole-v1"), mode="nominal")


def _make_filtered_track() -> gym.Env:
    return SafetyFilter(gym.make("gpcbf_gym/UR3ObstacleTrack-v0", episode_s=0.02), mode="oracle")


def test_wrapper_under_gym_make_monitor_and_sb3_vec_envs() -> None:
    monitored = Monitor(_make_filtered_track())
    monitored.reset(seed=0)
    _, _, _, _, info = monitored.step(np.zeros(6, dtype=np.float32))
    assert info["safety"]["mode"] == "oracle"
    for vec_cls in (DummyVecEnv, SubprocVecEnv):
        vec = vec_cls([_make_filtered_track, _make_filtered_track])
        vec.reset()
        for _ in range(3):
            _, _, _, infos = vec.step(np.zeros((2, 6), dtype=np.float32))
        assert len(infos) == 2 and all("safety" in i for i in infos)
        vec.close()


def test_wrapper_in_gymnasium_vector_env() -> None:
    vec = gym.vector.SyncVectorEnv([_make_filtered_track, _make_filtered_track])
    vec.reset(seed=0)
    _, _, _, _, infos = vec.step(np.zeros((2, 6), dtype=np.float32))
    assert infos["safety"]["u_safe"].shape == (2, 6)
    vec.close()


def test_safe_action_previews_what_step_applies() -> None:
    env = SafetyFilter(PointMassEnv(), mode="nominal")
    env.reset(seed=0)
    down = np.array([0, 0, -0.5, 0, 0, 0], dtype=np.float32)
    for _ in range(40):
        preview = env.safe_action(down)
        info = env.step(down)[4]
        np.testing.assert_allclose(preview * env.unwrapped.torque_limits, info["safety"]["u_safe"])
    assert info["safety"]["intervened"]


def test_record_infeasible_writes_each_infeasible_step_and_counts_them(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json

    from gpcbf_gym.safety import FilterConfig
    from gpcbf_gym.wrappers import RecordInfeasible, summarise_infeasible

    path = tmp_path / "logs" / "infeasible.jsonl"
    config = FilterConfig(torque_limits=(0.5,) * 6)
    filtered = SafetyFilter(PointMassEnv(), "nominal", config=config)
    env = RecordInfeasible(filtered, path, max_records=3)
    infeasible = 0
    for _ in range(2):
        env.reset()
        env.unwrapped._x[2], env.unwrapped._x[8] = 0.21, -3.0  # type: ignore[attr-defined]
        for _ in range(3):
            _, _, _, _, info = env.step(np.zeros(6, dtype=np.float32))
            infeasible += not info["safety"]["feasible"]
    assert infeasible >= 4
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert len(lines) == 3 and env.written == 3 and env.dropped == infeasible - 3
    first = lines[0]
    assert first["episode"] == 0 and first["step"] == 0
    np.testing.assert_allclose(first["x"][2], 0.21)
    assert first["cause"] in ("drift_sigma", "input_gain", "uncertainty", "torque_box")
    assert first["status"].startswith("relaxed") and first["margin"][0] < 0
    summary = summarise_infeasible(path)
    assert summary["records"] == 3 and sum(summary["causes"].values()) == 3
    assert summarise_infeasible(tmp_path / "none.jsonl")["records"] == 0
    path.write_text("{broken\n")
    with pytest.raises(ValueError, match="JSON record"):
        summarise_infeasible(path)


def test_find_safety_filter_walks_the_wrapper_chain() -> None:
    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.05)
    assert find_safety_filter(env) is None
    filtered = SafetyFilter(env, "nominal")
    assert find_safety_filter(RecordSafetyStats(filtered)) is filtered
    env.close()
