"""The validated run configs: one field per option, the command line round trip, clear errors,
and ``evaluate(config)`` that computes without writing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gpcbf_gym.eval_cli import build_parser, config_from_argv
from gpcbf_gym.eval_config import OUTPUT_OPTIONS, EvalConfig
from gpcbf_gym.evaluate import EvalResult, evaluate, write_results
from gpcbf_gym.robot._validate import nonnegative, positive
from gpcbf_gym.safety import FilterConfig
from gpcbf_gym.train_cli import build_parser as train_parser
from gpcbf_gym.train_cli import config_from_argv as train_config_from_argv
from gpcbf_gym.train_config import TrainConfig


def test_every_eval_option_is_a_config_field_with_the_same_default() -> None:
    destinations = {a.dest for a in build_parser()._actions if a.dest != "help"}
    fields = set(EvalConfig.__dataclass_fields__)
    assert destinations - set(OUTPUT_OPTIONS) - {"no_sampled_data"} == fields - {"sampled_data"}
    assert config_from_argv([]) == EvalConfig()


def test_every_train_option_is_a_config_field_with_the_same_default() -> None:
    destinations = {a.dest for a in train_parser()._actions if a.dest != "help"}
    assert destinations == set(TrainConfig.__dataclass_fields__)
    assert train_config_from_argv([]) == TrainConfig()


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"env": "gpcbf_gym/UR3ObstacleReach-v0", "episodes": 3, "seed": 7},
        {"obstacle_center": (0.31, -0.1, 0.275), "obstacle_radius": 0.045},
        {"mass_scale": 0.61, "payload": 0.3, "noise": 0.02, "gravity_scale": 0.5},
        {"controllers": "nominal,gp,agent:runs/a b/model.zip:gp", "smoke": True},
        {"sampled_data": False, "gp_model": "interval", "n_train": 200, "k_delta": 2.5},
        {"online_window": 0, "collect_episodes": 4, "iterations": 1},
        {"uncertainty": Path("/tmp/u.npz"), "cost": "plain", "infeasible_action": "max_margin"},
        {
            "obstacles": ((0.3, 0.1, 0.2, 0.05), (0.2, 0.25, 0.3, 0.03)),
            "control_points": ("elbow",),
        },
        {"env": "gpcbf_gym/UR3ObstacleReach-v0", "obstacle_count": 3},
        {"episode_seed": 7, "episodes": 2},
        {"screen": True, "online_window": 0},
    ],
)
def test_to_argv_rebuilds_the_config(changes: dict[str, object]) -> None:
    config = EvalConfig(**changes)  # type: ignore[arg-type]
    assert config_from_argv(config.to_argv()) == config
    json.dumps(config.as_dict())  # plain values


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"episodes": 0}, "episodes"),
        ({"mass_scale": 0.0}, "mass_scale"),
        ({"noise": float("nan")}, "noise"),
        ({"payload": -0.1}, "payload"),
        ({"obstacle_radius": -0.02}, "obstacle_radius"),
        ({"obstacle_center": (0.3, float("inf"), 0.2)}, "obstacle_center"),
        ({"env": "CartPole-v1"}, "env"),
        ({"controllers": "pid,mpc"}, "controller"),
        ({"controllers": "gp,gp"}, "distinct"),
        ({"gp_model": "sparse"}, "gp_model"),
        ({"online_window": -1}, "online_window"),
        ({"n_train": 1}, "n_train"),
        ({"collect_episodes": 0}, "collect_episodes"),
        ({"obstacles": ((0.3, 0.1, 0.2, -0.05),)}, "obstacles"),
        ({"obstacles": ((0.3, 0.1, 0.2, 0.05),), "obstacle_radius": 0.04}, "not both"),
        ({"control_points": ("knee",)}, "unknown point"),
        ({"obstacle_count": 3}, "obstacle_count"),
        ({"episode_seed": -1}, "episode_seed"),
    ],
)
def test_eval_config_names_the_bad_field(changes: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        EvalConfig(**changes)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"timesteps": 0}, "timesteps"),
        ({"algo": "dqn"}, "algo"),
        ({"filter": "cbf"}, "filter"),
        ({"n_envs": 1.5}, "n_envs"),
        ({"env_kwargs": [1, 2]}, "env_kwargs"),
        ({"env_kwargs": {"a": object()}}, "env_kwargs"),
        ({"max_speed": 10.0}, "max_speed"),
        ({"action_repeat": 0}, "action_repeat"),
        ({"online_window": -1}, "online_window"),
        ({"calibration_episodes": -1}, "calibration_episodes"),
        ({"calibration_episodes": 1}, "calibration_episodes"),  # without the gp filter
        ({"save_every": -1}, "save_every"),
        ({"save_every": True}, "save_every"),
        ({"cost_penalty": float("nan")}, "cost_penalty"),
    ],
)
def test_train_config_names_the_bad_field(changes: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        TrainConfig(**changes)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "value", [float("nan"), float("inf"), -float("inf"), -1e-9, "x", None, True, np.bool_(True)]
)
def test_range_checks_refuse_every_bad_value_by_name(value: object) -> None:
    for check in (positive, nonnegative):
        with pytest.raises(ValueError, match=r"^the_gain must be"):
            check("the_gain", value)
    with pytest.raises(ValueError, match=r"> 0 m/s, got 0"):
        positive("the_gain", 0, "m/s")


def test_range_checks_return_the_value_as_a_float() -> None:
    assert nonnegative("k", 0) == 0.0 and isinstance(nonnegative("k", np.int64(0)), float)
    assert positive("k", "2.5") == 2.5 and isinstance(positive("k", np.float32(1)), float)


def test_eval_config_screens_only_when_told_to() -> None:
    assert EvalConfig().filter_config().screen is False
    assert config_from_argv(["--screen"]).filter_config().screen is True
    with pytest.raises(ValueError, match="screen must be a bool"):
        EvalConfig(screen="on")  # type: ignore[arg-type]


def test_train_config_screens_unless_told_not_to() -> None:
    assert TrainConfig(filter="gp").filter_config().screen is True
    assert train_config_from_argv(["--no-screen"]).filter_config().screen is False
    with pytest.raises(ValueError, match="screen must be a bool"):
        TrainConfig(screen="off")  # type: ignore[arg-type]


def test_screen_after_qp_is_on_unless_told_off() -> None:
    assert FilterConfig().screen_after_qp is True
    assert TrainConfig(filter="gp").filter_config().screen_after_qp is True
    config = train_config_from_argv(["--filter", "gp", "--no-screen-after-qp"])
    assert config.filter_config().screen_after_qp is False
    assert FilterConfig.from_dict({"screen_after_qp": False}).screen_after_qp is False
    with pytest.raises(ValueError, match="screen_after_qp must be a bool"):
        FilterConfig(screen_after_qp=1)  # type: ignore[arg-type]


def test_train_config_shield_follows_the_filter() -> None:
    assert not TrainConfig().shielded and TrainConfig(filter="gp").shielded
    assert not TrainConfig(filter="gp", velocity_shield="off").shielded
    assert TrainConfig(action="torque").command_config() is None
    assert json.loads(json.dumps(TrainConfig(env_kwargs={"mass_scale": 0.6}).as_dict()))[
        "env_kwargs"
    ] == {"mass_scale": 0.6}


def test_evaluate_computes_without_writing_and_write_results_records_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    config = EvalConfig(controllers="pid,nominal", smoke=True, mass_scale=0.7)
    result = evaluate(config)
    assert isinstance(result, EvalResult) and list(tmp_path.iterdir()) == []
    assert set(result.controllers) == {"pid", "nominal"} and result.model is None
    tr = result.runs["nominal"][0]
    assert result.controllers["nominal"]["min_b"] == pytest.approx(float(tr.b.min()))
    command = result.output["command"]
    assert command[0] == "gpcbf-eval" and config_from_argv(command[1:]) == config

    out = tmp_path / "out"
    written = write_results(result, out, figures=False)
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["controllers"] == json.loads(json.dumps(result.controllers))
    assert on_disk["figures"] == [] == written["figures"]
    with np.load(out / "trajectories.npz") as arrays:
        np.testing.assert_array_equal(arrays["nominal/0/b"], tr.b)
    with pytest.raises(ValueError, match="timings"):
        write_results(result, out, timings="later")


def test_episode_seed_shifts_the_evaluation_episodes() -> None:
    from gpcbf_gym.envs import ArmObstacleEnv

    config = EvalConfig(
        env="gpcbf_gym/UR3ObstacleReach-v0", controllers="pid", smoke=True, episode_seed=3
    )
    after_one_step = evaluate(config).runs["pid"][0].x[0, :6]
    env = ArmObstacleEnv(task="reach", episode_s=1.6)
    env.reset(seed=3)
    assert np.abs(after_one_step - env.state[:6]).max() < 1e-3  # one 2 ms step from seed 3's
    env.reset(seed=0)
    assert np.abs(after_one_step - env.state[:6]).max() > 0.05
    env.close()


def test_each_cli_option_sits_in_a_named_group() -> None:
    for parser, groups in (
        (build_parser(), ["scene", "model error", "run", "filter", "GP", "output"]),
        (train_parser(), ["scene", "agent", "action interface", "filter", "GP", "output"]),
    ):
        named = {g.title: g for g in parser._action_groups if g.title in groups}
        assert list(named) == groups
        ungrouped = [
            a.dest
            for g in parser._action_groups
            if g.title not in groups
            for a in g._group_actions
            if a.dest != "help"
        ]
        assert ungrouped == []
        assert all(named[title]._group_actions for title in groups)
        text = parser.format_help()
        assert all(f"\n{title}:\n" in text for title in groups)
