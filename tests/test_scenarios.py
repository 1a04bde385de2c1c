"""Scenarios as data: one file configures ``gym.make`` and ``gpcbf-eval`` alike, explicit
keywords and options override it, and bad files are clear errors."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import pytest

import gpcbf_gym  # noqa: F401
from gpcbf_gym.eval_cli import config_from_argv, parse_args
from gpcbf_gym.eval_config import EvalConfig
from gpcbf_gym.evaluate import main
from gpcbf_gym.robot import ROBOTS
from gpcbf_gym.scenarios import arm_scales, read_scenario, read_scenarios, scenarios_from

EXAMPLES = Path(__file__).resolve().parents[1] / "scenarios"


def test_examples_in_the_repository_are_valid() -> None:
    names = sorted(p.name for p in EXAMPLES.glob("*.json"))
    assert names == [
        "arms_default_grid.json",
        "forearm_track.json",
        "heavy_payload_reach.json",
        "payload_grid.json",
        "small_low_obstacle_track.json",
        "tabletop.json",
        "three_obstacle_reach.json",
        "three_obstacle_reach_grid.json",
    ]
    assert read_scenario(EXAMPLES / "heavy_payload_reach.json")["payload"] == 0.6
    forearm = read_scenario(EXAMPLES / "forearm_track.json")
    assert forearm["obstacles"] == [[0.205, 0.025, 0.24, 0.04]]
    assert "forearm" in forearm["control_points"]
    assert read_scenario(EXAMPLES / "three_obstacle_reach.json")["obstacle_count"] == 3
    tabletop = read_scenario(EXAMPLES / "tabletop.json")
    kinds = [e["type"] if isinstance(e, dict) else "sphere" for e in tabletop["obstacles"]]
    assert kinds == ["sphere", "plane", "box", "box"] and tabletop["joint_limits"] is True
    grid3 = read_scenarios(EXAMPLES / "three_obstacle_reach_grid.json")
    assert len(grid3) == 12 and {s["episode_seed"] for s in grid3} == {0, 5, 10}
    grid = read_scenarios(EXAMPLES / "payload_grid.json")
    assert len(grid) == 9 and {s["mass_scale"] for s in grid} == {0.6, 0.8, 0.95}


def test_gym_make_reads_a_scenario_and_keywords_override_it(tmp_path: Path) -> None:
    path = EXAMPLES / "small_low_obstacle_track.json"
    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0", scenario=str(path), coriolis_scale=0.7)
    base = env.unwrapped
    assert base.nominal_model.scales.mass == 0.8  # from the file
    assert base.nominal_model.scales.coriolis == 0.7  # the keyword wins
    assert base.obstacle.radius == 0.04 and base.obstacle.center == (0.2987, 0.1124, 0.1236)
    assert base.true_model.payload_kg == pytest.approx(0.3)
    env.close()
    with pytest.raises(ValueError, match="'track' scenario; this environment runs 'reach'"):
        gym.make("gpcbf_gym/UR3ObstacleReach-v0", scenario=str(path))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"task": "track", "payload": -0.1}))
    with pytest.raises(ValueError, match=r"bad\.json: scenario 0: payload must be >= 0"):
        gym.make("gpcbf_gym/UR3ObstacleTrack-v0", scenario=str(bad))
    bad.write_text(json.dumps([{"task": "track"}]))
    with pytest.raises(ValueError, match="expected one scenario"):
        gym.make("gpcbf_gym/UR3ObstacleTrack-v0", scenario=str(bad))
    with pytest.raises(FileNotFoundError):
        gym.make("gpcbf_gym/UR3ObstacleTrack-v0", scenario=str(tmp_path / "none.json"))
    mapping = {"task": "reach", "noise": 0.01}
    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0", scenario=mapping)
    assert env.unwrapped.noise_std == 0.01
    env.close()


def test_gpcbf_eval_reads_a_scenario_and_options_override_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = EXAMPLES / "heavy_payload_reach.json"
    args = parse_args(["--scenario", str(path), "--payload", "0.1"])
    assert args.env == "gpcbf_gym/UR3ObstacleReach-v0" and args.mass_scale == 0.65
    assert args.payload == 0.1 and args.seed == 3 and args.episodes == 2
    out = tmp_path / "eval"
    code = main(
        ["--scenario", str(path), "--controllers", "nominal", "--episodes", "1", "--smoke"]
        + ["--out", str(out)]
    )
    assert code == 0
    scenario = json.loads((out / "results.json").read_text())["scenario"]
    assert scenario["file"] == str(path) and scenario["payload_kg"] == 0.6
    assert scenario["mass_scale"] == 0.65 and scenario["episodes"] == 1
    bad = tmp_path / "bad.json"
    bad.write_text('{"task": "track", "mass": 0.8}')
    capsys.readouterr()
    assert main(["--scenario", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "unknown fields ['mass']" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"obstacles": [[0.3, 0.1, 0.2]]}, "obstacles\\[0\\]"),
        ({"obstacles": [[0.3, 0.1, 0.2, 0.05]], "obstacle_radius": 0.04}, "obstacle_center"),
        ({"control_points": ["tool", "knee"]}, "unknown point"),
        ({"control_points": "tool"}, "list of names"),
        ({"obstacle_count": 3}, "reach scenarios"),
        ({"task": "reach", "obstacle_count": 9}, "obstacle_count"),
        ({"robot": "xarm7"}, "robot must be one of"),
        ({"robot": "panda", "control_points": ["tool", "forearm"]}, "unknown point"),
    ],
)
def test_scene_fields_are_validated(fields: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        read_scenario({"task": "track", **fields})


def test_scene_fields_reach_the_env_and_the_command_line(tmp_path: Path) -> None:
    scenario = {
        "task": "track",
        "obstacles": [{"center": [0.3, 0.1, 0.15], "radius": 0.05}, [0.2, 0.2, 0.3, 0.03]],
        "control_points": ["tool", "forearm"],
    }
    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0", scenario=scenario)
    base = env.unwrapped
    assert [s.radius for s in base.obstacles] == [0.05, 0.03]  # type: ignore[attr-defined]
    assert [p.name for p in base.control_points] == ["tool", "forearm"]  # type: ignore[attr-defined]
    env.close()
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scenario))
    config = config_from_argv(["--scenario", str(path)])
    assert config.obstacles == ((0.3, 0.1, 0.15, 0.05), (0.2, 0.2, 0.3, 0.03))
    assert config.control_points == ("tool", "forearm")
    assert config_from_argv(config.to_argv()) == replace(config, scenario=None)


def test_the_arm_is_a_scenario_field_a_grid_axis_and_a_random_draw(tmp_path: Path) -> None:
    grid = read_scenarios(EXAMPLES / "arms_default_grid.json")
    assert len(grid) == 12 and {s.get("robot", "ur3") for s in grid} == {
        "ur3",
        "ur5",
        "ur10",
        "panda",
        "z1",
        "so101",
    }
    assert grid[6]["name"] == "panda-track006"
    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0", scenario=grid[6])
    assert env.unwrapped.arm.name == "panda" and env.action_space.shape == (7,)
    env.close()
    path = tmp_path / "panda.json"
    path.write_text(json.dumps({"task": "reach", "robot": "panda"}))
    config = config_from_argv(["--scenario", str(path)])
    assert config.robot == "panda" and config.env_kwargs()["robot"] == "panda"
    assert config_from_argv(config.to_argv()).robot == "panda"
    assert "robot" not in EvalConfig().env_kwargs()  # the UR3's runs are the first release's
    ur3 = scenarios_from("random:2:track", 0)
    every = scenarios_from("random:2:track", 0, "all")
    assert every[:2] == ur3  # the UR3's draws do not change
    assert [s.get("robot", "ur3") for s in every[::2]] == list(ROBOTS)
    assert every[2]["mass_scale"] == ur3[0]["mass_scale"]  # the same errors on every arm
    assert every[2]["obstacle_center"] != ur3[0]["obstacle_center"]  # on its own track
    for scenario in every:  # the payload scaled to the arm: at most 45 g on the SO-101
        mass, _ = arm_scales(scenario.get("robot", "ur3"))
        assert scenario["payload"] <= 0.8 * mass + 1e-9
    assert arm_scales("ur3") == (1.0, 1.0) and arm_scales("so101")[0] < 0.06
    drawn = scenarios_from("random:6:reach:any", 0)
    assert len({s.get("robot", "ur3") for s in drawn}) > 1
    assert drawn == scenarios_from("random:6:reach:any", 0)
