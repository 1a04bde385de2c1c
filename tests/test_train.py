"""gpcbf-train with tiny budgets: every algorithm trains behind the gp filter, saves, loads and
predicts the same actions; the filter's interventions reach SB3's Monitor."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.agents.sb3 import algorithm_class, load_agent, load_controller
from gpcbf_gym.agents.velocity_command import VelocityCommandPolicy
from gpcbf_gym.learning import CALIBRATION_EXCITATION, calibrate_affine, collect, load_uncertainty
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


def test_make_gp_filter_calibrates_when_asked(tmp_path: Path) -> None:
    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0", episode_s=0.6)
    path = tmp_path / "calibrated.npz"
    fit = {"n_max": 80, "iterations": 40}  # a fit this small is overconfident on Reach
    wrapped = make_gp_filter(env, save_path=path, episodes=1, calibration_episodes=1, **fit)
    calibration = wrapped.filter.uncertainty.gp.calibration  # type: ignore[attr-defined]
    assert calibration.shape == (6,) and np.all(calibration >= 1.0)
    np.testing.assert_array_equal(load_uncertainty(path).gp.calibration, calibration)
    # the factors are those of the uncalibrated fit on the documented held-out episode
    plain = make_gp_filter(env, episodes=1, **fit).filter.uncertainty
    held_out = collect(env, PlannerPIDPolicy.from_env(env), 1, CALIBRATION_EXCITATION, seed=30_000)
    _, expected = calibrate_affine(plain, held_out)  # type: ignore[arg-type]
    assert np.any(expected.scale > 1.0)  # this fit is overconfident: calibration changes it
    np.testing.assert_allclose(calibration, expected.scale, rtol=1e-9)
    with pytest.raises(ValueError, match="affine"):
        make_gp_filter(env, episodes=1, gp_model="interval", calibration_episodes=1)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("algo", "action"),
    [("ppo", "velocity"), ("sac", "velocity"), ("td3", "velocity"), ("sac", "torque")],
)
def test_train_with_gp_filter_save_load_predict(
    algo: str, action: str, reach_model: Path, tmp_path: Path
) -> None:
    out = tmp_path / algo
    timesteps = 64 if action == "velocity" else 256
    code = main(
        [
            "--algo",
            algo,
            "--filter",
            "gp",
            "--uncertainty",
            str(reach_model),
            "--action",
            action,
            "--timesteps",
            str(timesteps),
            "--smoke",
            "--out",
            str(out),
            *(["--joint-speed-limits"] if action == "torque" else []),
            "--record-infeasible",
        ]
    )
    assert code == 0
    run = json.loads((out / "run.json").read_text())
    assert run["algo"] == algo and run["filter"] == "gp" and run["timesteps"] == timesteps
    assert run["action"] == action
    assert run["velocity_shield"] == (action == "velocity")  # auto: on behind a filter
    report = run["training"]["infeasible_report"]
    assert report["files"] == ["infeasible_0.jsonl"]
    assert report["records"] == sum(report["causes"].values())
    assert report["records"] == run["training"]["infeasible_steps"]
    assert run["joint_speed_limits"] == (action == "torque")
    assert run["online_window"] == 25  # the learner's own data, the filter's default
    assert run["screen"] is True  # gpcbf-train screens by default
    # 0.2 s episodes = 100 control steps = 10 velocity commands held for 10 steps each
    assert run["training"]["episodes"] == timesteps // (10 if action == "velocity" else 100)
    monitor = (out / "monitor_0.monitor.csv").read_text().splitlines()
    assert "episode_interventions" in monitor[1] and "episode_cost" in monitor[1]
    assert "is_success" in monitor[1]
    column = monitor[1].split(",").index("episode_interventions")
    counted = sum(float(line.split(",")[column]) for line in monitor[2:])
    assert run["training"]["interventions"] == counted  # run.json sums the monitor's episodes
    column = monitor[1].split(",").index("episode_screened")
    screened = sum(float(line.split(",")[column]) for line in monitor[2:])
    assert run["training"]["screened_steps"] == screened
    steps = run["training"]["episodes"] * 100  # 0.2 s episodes of 100 control steps
    if action == "velocity":  # the screen ran, and not on every step (an untrained torque
        assert 0 < screened < steps  # agent's torques break the joint-speed rows at once)
    assert screened <= steps
    if action == "torque":  # an untrained torque agent runs into the joint-speed rows at once;
        assert counted > 0  # behind the velocity shield the torque filter may have nothing to do
    controller = load_controller(out / "model.zip", 0.002)
    expected = VelocityCommandPolicy if action == "velocity" else algorithm_class(algo)
    assert isinstance(controller, expected)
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
    with pytest.raises(SystemExit):
        main(["--action", "joint_position"])
    assert main(["--max-speed", "10", "--out", str(tmp_path)]) == 2
    assert main(["--action-repeat", "0", "--out", str(tmp_path)]) == 2
    assert main(["--blas-threads", "0", "--out", str(tmp_path)]) == 2
    assert main(["--action", "tool", "--tool-speed", "-1", "--out", str(tmp_path)]) == 2
    assert main(["--cost-penalty", "-1", "--out", str(tmp_path)]) == 2
    assert main(["--save-every", "-1", "--out", str(tmp_path)]) == 2
    assert not (tmp_path / "run.json").exists()


def test_train_a_tool_velocity_agent_behind_the_filter(tmp_path: Path) -> None:
    """``--action tool``: the agent's action space is the tool's (3,), run.json records the
    tool interface and the double level (and a cost penalty), and the saved agent loads as a
    torque-level policy."""
    out = tmp_path / "tool"
    argv = ["--smoke", "--action", "tool", "--tool-speed", "0.3", "--filter", "nominal"]
    assert main([*argv, "--timesteps", "40", "--cost-penalty", "0.5", "--out", str(out)]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["action"] == "tool" and run["velocity_shield"] is True
    assert run["cost_penalty"] == run["config"]["cost_penalty"] == 0.5
    assert run["tool_command"]["max_tool_speed"] == 0.3
    assert load_agent(out / "model.zip").action_space.shape == (3,)
    policy = load_controller(out / "model.zip", 0.002)
    assert isinstance(policy, VelocityCommandPolicy)
    env = gym.make("gpcbf_gym/UR3ObstacleReach-v0")
    action, _ = policy.predict(env.reset(seed=0)[0])
    assert action.shape == (6,) and np.all(np.abs(action) <= 1.0)
    # the shield's executed command is a joint command: not an action of this space
    assert main([*argv, "--buffer-action", "executed", "--out", str(tmp_path / "x")]) == 2


def test_save_every_writes_loadable_checkpoints(tmp_path: Path) -> None:
    """``--save-every N``: the agent after every N agent steps (summed over the envs) beside
    ``model.zip``, listed in run.json, each loading as a controller with the same interface; a
    checkpoint an earlier run left in the folder is removed."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "model_999_steps.zip").write_bytes(b"an earlier run's")
    argv = ["--smoke", "--timesteps", "64", "--save-every", "20", "--out", str(out)]
    assert main([*argv, "--n-envs", "2", "--vec-env", "dummy"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["save_every"] == 20
    assert run["checkpoints"] == [
        {"timesteps": n, "path": f"model_{n}_steps.zip"} for n in (20, 40, 60)
    ]
    assert not (out / "model_999_steps.zip").exists()
    for checkpoint in run["checkpoints"]:
        agent = load_agent(out / checkpoint["path"])
        assert agent.num_timesteps == checkpoint["timesteps"]  # saved then, not at the end
        assert isinstance(load_controller(out / checkpoint["path"], 0.002), VelocityCommandPolicy)
    assert load_agent(out / "model.zip").num_timesteps == 64
    assert main([*argv[:-2], "--out", str(tmp_path / "plain"), "--save-every", "0"]) == 0
    assert json.loads((tmp_path / "plain" / "run.json").read_text())["checkpoints"] == []


def test_trained_agent_continues_with_its_replay_buffer(tmp_path: Path) -> None:
    """``--save-replay-buffer`` saves the buffer beside ``model.zip`` and each checkpoint;
    ``--trained-agent`` continues a checkpoint for ``--timesteps`` more agent steps with the
    buffer saved beside it (checkpoints and steps count on from it), and refuses the folder it
    starts from, a missing file, another algorithm and a buffer for an on-policy algorithm."""
    from stable_baselines3.common.buffers import ReplayBuffer

    def buffer_size(path: Path) -> int:
        import pickle

        with path.open("rb") as handle:
            buffer = pickle.load(handle)
        assert isinstance(buffer, ReplayBuffer)
        return int(buffer.size())

    first, second = tmp_path / "first", tmp_path / "second"
    smoke = ["--smoke", "--algo", "sac", "--save-replay-buffer"]
    assert main([*smoke, "--timesteps", "64", "--save-every", "32", "--out", str(first)]) == 0
    run = json.loads((first / "run.json").read_text())
    assert run["replay_buffers"] == [
        "model_replay_buffer_32_steps.pkl",
        "model_replay_buffer_64_steps.pkl",
        "replay_buffer.pkl",
    ]
    assert run["continued_from"] is None and run["total_timesteps"] == 64
    # SB3 saves a checkpoint before it stores the step's transition: 31 of the first 32
    assert buffer_size(first / "model_replay_buffer_32_steps.pkl") == 31
    assert buffer_size(first / "replay_buffer.pkl") == 64

    checkpoint = first / "model_32_steps.zip"
    more = [*smoke, "--timesteps", "32", "--save-every", "16", "--trained-agent", str(checkpoint)]
    assert main([*more, "--out", str(second)]) == 0
    run = json.loads((second / "run.json").read_text())
    assert run["continued_from"] == {
        "agent": str(checkpoint),
        "timesteps": 32,
        "replay_buffer": str(first / "model_replay_buffer_32_steps.pkl"),
        "replay_buffer_transitions": 31,
    }
    assert run["total_timesteps"] == 64 and run["timesteps"] == 32
    assert [c["timesteps"] for c in run["checkpoints"]] == [48, 64]
    assert load_agent(second / "model.zip").num_timesteps == 64
    assert buffer_size(second / "replay_buffer.pkl") == 63  # the checkpoint's 31 and 32 more

    # the folder it starts from, nothing there, another algorithm, a buffer PPO has not
    assert main([*more, "--out", str(first)]) == 2
    assert checkpoint.is_file() and (first / "model_replay_buffer_32_steps.pkl").is_file()
    assert main([*more[:-1], str(tmp_path / "none.zip"), "--out", str(tmp_path / "x")]) == 2
    assert main([*more[:-1], str(first / "run.json"), "--out", str(tmp_path / "x")]) == 2
    other = ["--smoke", "--algo", "td3", "--timesteps", "8", "--trained-agent", str(checkpoint)]
    assert main([*other, "--out", str(tmp_path / "td3")]) == 2
    assert main(["--smoke", "--algo", "ppo", "--save-replay-buffer", "--out", str(first)]) == 2


def test_a_continued_run_keeps_its_gp_filter_model(tmp_path: Path) -> None:
    """Continuing a run trained behind the gp filter loads the GP model file that run fitted
    (not a new fit), says so in run.json, and refuses when that file is gone."""
    first, second = tmp_path / "first", tmp_path / "second"
    smoke = ["--smoke", "--filter", "gp", "--timesteps", "16"]
    assert main([*smoke, "--out", str(first)]) == 0
    assert json.loads((first / "run.json").read_text())["uncertainty_file"] is None  # fitted
    more = [*smoke, "--trained-agent", str(first / "model.zip")]
    assert main([*more, "--out", str(second)]) == 0
    run = json.loads((second / "run.json").read_text())
    assert run["uncertainty_file"] == str(first / "uncertainty.npz")
    assert run["continued_from"]["timesteps"] == 16 and run["total_timesteps"] == 32
    assert not (second / "uncertainty.npz").exists()  # nothing fitted here
    (first / "uncertainty.npz").unlink()
    assert main([*more, "--out", str(tmp_path / "third")]) == 2


def test_train_with_the_anchored_posterior(reach_model: Path, tmp_path: Path) -> None:
    """--posterior anchored reaches every training env's filter and run.json."""
    import gpcbf_gym.train as train_module

    seen: list[str] = []
    original = train_module.make_env_fn

    def recording(*args: object, **kwargs: object) -> object:
        seen.append(args[2].posterior_kind)  # type: ignore[attr-defined]
        return original(*args, **kwargs)  # type: ignore[arg-type]

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(train_module, "make_env_fn", recording)
        code = main(
            [
                *("--filter", "gp", "--uncertainty", str(reach_model)),
                *("--posterior", "anchored", "--timesteps", "32", "--smoke"),
                *("--out", str(tmp_path)),
            ]
        )
    assert code == 0
    assert seen == ["anchored"]
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["posterior"] == "anchored" and run["config"]["posterior"] == "anchored"
    assert run["screen"] is True  # the screen is the exact mean's: the anchored one screens too
    assert main(["--posterior", "anchored", "--out", str(tmp_path / "none")]) == 2  # no gp
    assert not (tmp_path / "none" / "run.json").exists()


def test_load_agent_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_agent(tmp_path / "none.zip")
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a loadable SB3 agent"):
        load_agent(bad)


class _Collected(Exception):
    pass


def test_gp_data_come_from_the_env_kwargs_scenario(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With --env-kwargs the GP used to learn the error of the default nominal model."""
    seen = {}

    def capture(env: gym.Env, **kwargs: object) -> None:
        seen["mass_scale"] = env.unwrapped.nominal_model.scales.mass  # type: ignore[attr-defined]
        raise _Collected

    monkeypatch.setattr("gpcbf_gym.train.make_gp_filter", capture)
    with pytest.raises(_Collected):
        main(
            [
                "--filter",
                "gp",
                "--env-kwargs",
                '{"mass_scale": 0.6}',
                "--smoke",
                "--out",
                str(tmp_path),
            ]
        )
    assert seen["mass_scale"] == 0.6


def test_dummy_vec_env_with_the_gp_filter_prefetches_its_shared_rows(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from gpcbf_gym.wrappers import vec_prefetch

    calls = []
    original = vec_prefetch.prefetch_posteriors

    def counting(envs):  # type: ignore[no-untyped-def]
        calls.append(original(envs))
        return calls[-1]

    monkeypatch.setattr(vec_prefetch, "prefetch_posteriors", counting)
    argv = ["--algo", "ppo", "--filter", "gp", "--action", "torque", "--n-envs", "2"]
    argv += ["--vec-env", "dummy", "--smoke", "--timesteps", "64", "--out", str(tmp_path)]
    assert main([*argv, "--no-screen"]) == 0
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["config"]["vec_env"] == "dummy" and run["n_envs"] == 2
    assert calls and max(calls) == 2  # both envs' states in one product
    calls.clear()
    assert main(argv) == 0  # gpcbf-train's default screen: its steps mostly need no rows
    assert calls and max(calls) == 0
