"""The evaluation script: a smoke run end to end, and its argument handling."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from gpcbf_gym.eval_config import parse_controllers
from gpcbf_gym.evaluate import main
from gpcbf_gym.learning import AffineGPUncertainty, AnchoredConfig

FIGURES = (
    "fig4_trajectories.png",
    "fig5_barrier.png",
    "fig6_drift_estimates.png",
    "fig7_total_estimates.png",
)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("smoke")
    assert main(["--smoke", "--out", str(out)]) == 0
    return out


def test_smoke_run_writes_every_output(smoke_run: Path) -> None:
    for name in (
        "results.json",
        "results.csv",
        "results.md",
        "trajectories.npz",
        "uncertainty.npz",
        *FIGURES,
    ):
        assert (smoke_run / name).stat().st_size > 0, name
    for name in FIGURES:
        image = imread(smoke_run / name)
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 200
        assert image.std() > 0.01  # not blank


def test_json_agrees_with_the_saved_trajectories(smoke_run: Path) -> None:
    results = json.loads((smoke_run / "results.json").read_text())
    assert set(results["controllers"]) == {"pid", "nominal", "gp", "oracle"}
    assert results["scenario"]["smoke"] is True and "torch" in results["versions"]
    with np.load(smoke_run / "trajectories.npz") as trajectories:
        for name, row in results["controllers"].items():
            b = trajectories[f"{name}/0/b"]
            assert row["violation_steps"] == int(np.sum(b < 0))
            assert row["min_b"] == pytest.approx(float(b.min()))
            distance = trajectories[f"{name}/0/distance"]
            assert row["min_distance_m"] == pytest.approx(float(distance.min()))
            feasible = trajectories[f"{name}/0/feasible"]
            assert row["infeasible_steps"] == int(np.sum(~feasible))
            du = trajectories[f"{name}/0/u_safe"] - trajectories[f"{name}/0/u_nominal"]
            assert row["mean_intervention_nm"] == pytest.approx(
                float(np.linalg.norm(du, axis=1).mean())
            )
            ms = 1e3 * trajectories[f"{name}/0/solve_time_s"]
            if name == "pid":  # unfiltered: no filter time
                assert all(np.isnan(row[f"filter_ms_{s}"]) for s in ("median", "p99", "max"))
                continue
            assert row["filter_ms_p99"] == pytest.approx(float(np.percentile(ms, 99)))
            assert row["filter_ms_max"] == pytest.approx(float(ms.max()))
            assert row["filter_ms_median"] <= row["filter_ms_p99"] <= row["filter_ms_max"]
    csv_lines = (smoke_run / "results.csv").read_text().splitlines()
    assert csv_lines[0].startswith("controller,min_b") and len(csv_lines) == 5
    assert (smoke_run / "results.md").read_text().count("\n") == 6


def test_parse_controllers() -> None:
    specs = parse_controllers("pid, gp,agent:runs/ppo/model.zip:oracle,agent:x.zip")
    assert [s.name for s in specs] == ["pid", "gp", "agent:model+oracle", "agent:x"]
    assert specs[2].policy == "runs/ppo/model.zip" and specs[2].mode == "oracle"
    assert specs[3].mode is None
    with pytest.raises(ValueError, match="unknown controller"):
        parse_controllers("pid,mpc")
    with pytest.raises(ValueError, match="no controller"):
        parse_controllers(" , ")


def test_bad_arguments_exit_with_a_message(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["--controllers", "pid,mpc", "--out", str(tmp_path)]) == 2
    assert "unknown controller" in capsys.readouterr().err
    assert (
        main(
            [
                "--controllers",
                "gp",
                "--uncertainty",
                str(tmp_path / "none.npz"),
                "--out",
                str(tmp_path),
            ]
        )
        == 2
    )
    assert "no uncertainty model" in capsys.readouterr().err
    assert main(["--controllers", "agent:missing.zip", "--out", str(tmp_path)]) == 2
    with pytest.raises(SystemExit):
        main(["--obstacle-center", "1,2"])


def test_an_invalid_model_file_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """A version tag stored as an array used to end gpcbf-eval with a TypeError traceback."""
    bad = tmp_path / "bad.npz"
    np.savez(bad, format=np.array("gpcbf-gym-uncertainty"), version=np.array([1, 1]))
    code = main(["--controllers", "gp", "--uncertainty", str(bad), "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "version" in err, err


def test_the_anchored_posterior_is_an_option_and_recorded(smoke_run: Path, tmp_path: Path) -> None:
    saved = smoke_run / "uncertainty.npz"
    argv = ["--smoke", "--controllers", "gp", "--uncertainty", str(saved), "--out"]
    assert main([*argv, str(tmp_path), "--posterior", "anchored"]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["uncertainty"]["posterior"] == "anchored"
    assert results["uncertainty"]["anchored"]["refresh_steps"] >= 1
    assert "--posterior anchored" in " ".join(results["command"])
    assert results["controllers"]["gp"]["violation_steps"] == 0
    # a model file's kind is used when the option is not given
    anchored = AffineGPUncertainty.load(saved)
    anchored = AffineGPUncertainty(anchored.gp, approximation=AnchoredConfig(refresh_steps=4))
    anchored.save(tmp_path / "anchored.npz")
    again = tmp_path / "again"
    assert main([*argv[:-2], str(tmp_path / "anchored.npz"), "--out", str(again)]) == 0
    assert json.loads((again / "results.json").read_text())["uncertainty"]["posterior"] == (
        "anchored"
    )
    assert main(["--smoke", "--gp-model", "interval", "--posterior", "anchored"]) == 2


def test_calibration_is_an_option_recorded_and_saved(tmp_path: Path) -> None:
    argv = ["--smoke", "--controllers", "gp", "--calibration-episodes", "1", "--out"]
    assert main([*argv, str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    record = results["uncertainty"]["calibration"]
    assert record["episodes"] == 1 and record["coverage"] == 0.95
    assert len(record["scale"]) == 6 and min(record["scale"]) >= 1.0
    saved = AffineGPUncertainty.load(tmp_path / "uncertainty.npz")
    np.testing.assert_allclose(saved.gp.calibration, record["scale"])
    assert main(["--smoke", "--gp-model", "interval", "--calibration-episodes", "1"]) == 2


def test_algorithm_1_rounds_run_with_the_evaluation_filter(monkeypatch: pytest.MonkeyPatch) -> None:
    """The collection rounds of ``--iterations`` filter as the evaluated controllers do: every
    filter option (here the screen and the infeasible fallback) reaches them."""
    from gpcbf_gym import evaluate
    from gpcbf_gym.eval_cli import config_from_argv

    seen = []

    def rounds(make_env, data, model, fit, iterations, episodes, seed, config):  # type: ignore[no-untyped-def]
        seen.append(config)
        return model, data, []

    monkeypatch.setattr(evaluate, "iterate_uncertainty", rounds)
    config = config_from_argv(
        ["--smoke", "--iterations", "1", "--screen", "--infeasible-action", "max_margin"]
    )
    evaluate._uncertainty(config, {})
    assert seen == [config.filter_config()]
    assert seen[0].screen and seen[0].infeasible_action == "max_margin"
