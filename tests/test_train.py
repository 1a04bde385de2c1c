"""gpcbf-train with tiny budgets: every algorithm trains behind the gp filter, saves, loads and
predicts the same actions; the filter's interventions reach SB3's Monitor."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym.agents.sb3 import load_agent
from gpcbf_gym.train import main
from gpcbf_gym.wrappers import make_gp_filter


@pytest.fixture(scope="module")
def reach_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("gp") / "reach.gpu.npz"
    make_gp_filter(
        gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.6),
        save_path=path,
        episodes=1,
        n_max=80,
        iterations=10,
    )
    return path


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_train_with_gp_filter_save_load_predict(
    algo: str, reach_model: Path, tmp_path: Path
) -> None:
    out = tmp_path / algo
    code = main(
        [
            "--algo",
            algo,
            "--filter",
            "gp",
            "--uncertainty",
            str(reach_model),
            "--timesteps",
            "256",
            "--smoke",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    run = json.loads((out / "run.json").read_text())
    assert run["algo"] == algo and run["filter"] == "gp" and run["timesteps"] == 256
    assert run["training"]["episodes"] >= 2  # 0.2 s episodes = 100 steps
    monitor = (out / "monitor_0.monitor.csv").read_text().splitlines()
    assert "episode_interventions" in monitor[1] and "episode_cost" in monitor[1]
    agent = load_agent(out / "model.zip")
    rng = np.random.default_rng(0)
    observations = rng.uniform(-1, 1, (5, 22)).astype(np.float32)
    first, _ = agent.predict(observations, deterministic=True)
    again, _ = load_agent(out / "model.zip", algo=algo).predict(observations, deterministic=True)
    np.testing.assert_array_equal(first, again)
    assert first.shape == (5, 6) and np.all(np.abs(first) <= 1.0)


def test_train_rejects_bad_arguments(tmp_path: Path) -> None:
    assert main(["--timesteps", "0", "--out", str(tmp_path)]) == 2
    with pytest.raises(SystemExit):
        main(["--algo", "dqn"])
    with pytest.raises(SystemExit):
        main(["--env-kwargs", "[1, 2]"])


def test_load_agent_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_agent(tmp_path / "none.zip")
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a loadable SB3 agent"):
        load_agent(bad)
