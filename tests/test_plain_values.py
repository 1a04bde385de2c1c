"""What YAML-driven tools and shell users meet: the filter built from plain values (as a YAML
file gives them), every CLI option documented with its default, and a clean stdout."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401
from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.eval_cli import build_parser as eval_parser
from gpcbf_gym.learning import AffineGPFitConfig, collect, fit_affine_uncertainty
from gpcbf_gym.safety import FilterConfig
from gpcbf_gym.train_cli import build_parser as train_parser
from gpcbf_gym.wrappers import SafetyFilter

REACH = "gpcbf_gym/UR3ObstacleReach-v0"


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    env = ArmObstacleEnv(task="track", episode_s=0.3)
    data = collect(env, PlannerPIDPolicy.from_env(env), episodes=1, stride=3, seed=0)
    fit = AffineGPFitConfig(n_max=60, n_hyper=60, iterations=3)
    path = tmp_path_factory.mktemp("model") / "uncertainty.npz"
    fit_affine_uncertainty(data, fit).save(path)
    return path


def _wrapper_from_zoo_entry(env: gym.Env[Any, Any], entry: dict[str, Any]) -> gym.Env[Any, Any]:
    """What RL Baselines3 Zoo does with one ``env_wrapper`` list item: import the class named
    by the key and call it with the env and the mapping."""
    ((name, kwargs),) = entry.items()
    module, _, cls = name.rpartition(".")
    wrapper = getattr(importlib.import_module(module), cls)
    return wrapper(env, **kwargs)  # type: ignore[no-any-return]


def test_gp_filter_from_what_a_yaml_file_gives(model_file: Path) -> None:
    # yaml.safe_load of the README's env_wrapper entry: strings, numbers (1e-7 as a string, as
    # PyYAML reads it), a list, a bool
    entry = {
        "gpcbf_gym.wrappers.SafetyFilter": {
            "mode": "gp",
            "uncertainty": str(model_file),
            "config": {
                "k_delta": 2.5,
                "k2": "3e1",
                "joint_speed_limits": [3.14, 3.14, 3.14, 6.28, 6.28, 6.28],
                "sampled_data": True,
                "infeasible_action": "max_margin",
            },
        }
    }
    env = _wrapper_from_zoo_entry(gym.make(REACH), entry)
    assert isinstance(env, SafetyFilter)
    config = env.filter.config
    assert config.k_delta == 2.5 and config.k2 == 30.0
    assert config.joint_speed_limits == (3.14, 3.14, 3.14, 6.28, 6.28, 6.28)
    assert config.infeasible_action == "max_margin"
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(6, dtype=np.float32))
    assert info["safety"]["mode"] == "gp"
    assert len(info["safety"]["margin"]) == 1 + 12  # the obstacle row and the speed rows
    env.close()


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"mode": "gp", "config": {"kdelta": 2.0}}, ValueError, "unknown FilterConfig keys"),
        ({"mode": "gp", "config": {"k_delta": "two"}}, ValueError, "FilterConfig.k_delta"),
        ({"mode": "gp", "config": {"sampled_data": "yes"}}, ValueError, "true or false"),
        ({"mode": "gp", "config": {"torque_limits": "50"}}, ValueError, "list of numbers"),
        ({"mode": "gp", "config": {"k_delta": -1}}, ValueError, "k_delta"),
        ({"mode": "gp", "config": ["k_delta", 2.0]}, ValueError, "FilterConfig or a mapping"),
        ({"mode": "gp", "uncertainty": "missing.npz"}, FileNotFoundError, "missing.npz"),
        ({"mode": "nominal", "uncertainty": "model.npz"}, ValueError, "takes no uncertainty"),
        ({"mode": "gp", "uncertainty": 3.0}, ValueError, "uncertainty source"),
    ],
)
def test_plain_values_are_validated(
    kwargs: dict[str, Any], error: type[Exception], match: str, model_file: Path
) -> None:
    if kwargs.get("uncertainty") is None and kwargs["mode"] == "gp":
        kwargs = {**kwargs, "uncertainty": str(model_file)}
    with pytest.raises(error, match=match):
        SafetyFilter(gym.make(REACH), **kwargs)


def test_an_unreadable_model_file_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "broken.npz"
    path.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a readable"):
        SafetyFilter(gym.make(REACH), mode="gp", uncertainty=path)


def test_config_from_dict_round_trips_the_defaults() -> None:
    default = FilterConfig()
    plain = {k: list(v) if isinstance(v, tuple) else v for k, v in default.__dict__.items()}
    assert FilterConfig.from_dict(plain) == default


@pytest.mark.parametrize("parser", [eval_parser(), train_parser()], ids=["eval", "train"])
def test_every_cli_option_is_documented_with_its_default(parser: argparse.ArgumentParser) -> None:
    text = parser.format_help()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        assert action.help, f"{action.option_strings} has no help text"
        assert action.option_strings[0] in text
        shown = parser._get_formatter()._expand_help(action)
        assert "(default:" in shown, f"{action.option_strings} does not show its default"


def test_physical_options_name_their_units() -> None:
    helps = {a.option_strings[0]: a.help or "" for a in eval_parser()._actions}
    helps.update({a.option_strings[0]: a.help or "" for a in train_parser()._actions})
    units = {
        "--obstacle-center": ", m",
        "--obstacle-radius": ", m",
        "--payload": "kg",
        "--noise": "rad/s^2",
        "--max-speed": "rad/s",
        "--plant": "Nm s/rad",
        "--tool-speed": "m/s",
    }
    for option, unit in units.items():
        assert unit in helps[option], f"{option}: {helps[option]!r} lacks {unit!r}"


def test_stdout_carries_only_what_the_user_prints() -> None:
    code = f"import gymnasium as gym, gpcbf_gym; gym.make({REACH!r}).reset(seed=0); print('ok')"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert done.stdout == "ok\n"
    assert "pybullet build time" in done.stderr  # routed, not lost


def test_make_demo_writes_only_ignored_files() -> None:
    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")
    makefile = (root / "Makefile").read_text()
    demo_out = next(
        line.split("?=")[1].strip() for line in makefile.splitlines() if line.startswith("DEMO_OUT")
    )
    assert "$(DEMO_OUT)" in makefile.split("\ndemo:")[1].split("\n\n")[0]
    written = [f"{demo_out}/{name}" for name in ("results.json", "fig4_trajectories.png")]
    written.append("docs/results/timings.json")  # make figures: the wall-clock values
    for path in written:
        ignored = subprocess.run(["git", "check-ignore", "-q", path], cwd=root, check=False)
        assert ignored.returncode == 0, f"{path} is not ignored by git"
