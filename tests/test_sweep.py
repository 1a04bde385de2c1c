"""gpcbf-sweep: scenarios as data are validated, a smoke sweep runs through Ray, its summary
agrees with its per-scenario rows, and a second run resumes instead of recomputing."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.rollout import rollout, summarise
from gpcbf_gym.scenarios import eval_argv
from gpcbf_gym.sweep import draw, read_scenarios, scenarios_from
from gpcbf_gym.sweep.cli import main
from gpcbf_gym.sweep.metrics import run_metrics, summarise_runs
from gpcbf_gym.sweep.runner import run_sweep
from gpcbf_gym.wrappers import SafetyFilter


def test_random_draws_are_seeded_and_valid() -> None:
    source = "random:3:track,random:2:reach"
    first, again = scenarios_from(source, seed=7), scenarios_from(source, seed=7)
    assert first == again and len(first) == 5
    names = ["track000", "track001", "track002", "reach000", "reach001"]
    assert [s["name"] for s in first] == names
    assert first != scenarios_from(source, seed=8)
    assert all("obstacle_center" in s for s in first[:3]) and "obstacle_center" not in first[3]
    assert {**draw(1, "reach", 7), "episode_seed": 2} == first[4]  # its own Reach layouts
    assert "episode_seed" not in first[1] and first[3]["episode_seed"] == 0
    argv = eval_argv(first[0], "nominal,gp")
    assert argv[:4] == ["--env", "gpcbf_gym/UR3ObstacleTrack-v0", "--controllers", "nominal,gp"]
    assert "--obstacle-center" in argv and argv[argv.index("--seed") + 1] == "0"


def test_scenario_files_and_grids(tmp_path: Path) -> None:
    listed = tmp_path / "list.json"
    listed.write_text(json.dumps([{"task": "track", "payload": 0.3}, {"task": "reach"}]))
    scenarios = read_scenarios(listed)
    assert [(s["name"], s["seed"], s["episodes"]) for s in scenarios] == [
        ("track000", 0, 1),
        ("reach001", 1, 1),
    ]
    grid = tmp_path / "grid.json"
    grid.write_text(
        json.dumps(
            {"base": {"task": "track"}, "grid": {"mass_scale": [0.6, 0.8], "payload": [0, 0.5]}}
        )
    )
    expanded = read_scenarios(grid)
    assert [(s["mass_scale"], s["payload"]) for s in expanded] == [
        (0.6, 0.0),
        (0.6, 0.5),
        (0.8, 0.0),
        (0.8, 0.5),
    ]
    bad = {
        '[{"task": "track", "mas_scale": 0.8}]': "unknown fields",
        '[{"task": "walk"}]': "task must be one of",
        '[{"task": "track", "mass_scale": 0}]': "mass_scale must be > 0",
        '[{"task": "track", "payload": -1}]': "payload must be >= 0",
        '[{"task": "track", "episodes": 0}]': "episodes must be an integer >= 1",
        '[{"task": "track", "obstacle_center": [0.3, 0.1]}]': "obstacle_center",
        '[{"task": "track", "noise": "high"}]': "noise must be a number",
        '[{"task": "track", "name": "a/b"}]': "name must be",
        '{"grid": {"payload": []}}': "non-empty list",
        '{"task": "track"}': "expected a list of scenarios",
        "[{": "not valid JSON",
    }
    for text, message in bad.items():
        path = tmp_path / "bad.json"
        path.write_text(text)
        with pytest.raises(ValueError, match=message):
            read_scenarios(path)
    with pytest.raises(ValueError, match="unique"):
        scenarios_from(f"{listed},{listed}")
    with pytest.raises(ValueError, match="random:N:TASK"):
        scenarios_from("random:3")
    with pytest.raises(FileNotFoundError):
        scenarios_from(str(tmp_path / "missing.json"))


def test_cli_reports_a_bad_source_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--scenarios", "random:x:track", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gpcbf-sweep: error: expected random:N:TASK")
    assert main(["--scenarios", "random:1:track", "--eval-args=--out=x --k-delta 3"]) == 2
    assert "may not set ['--out']" in capsys.readouterr().err
    assert main(["--scenarios", "random:1:track", "--robot", "xarm7", "--no-progress"]) == 2
    assert "robot must be 'any' or one of" in capsys.readouterr().err
    assert main(["--scenarios", "random:1:track", "--eval-args=--robot panda"]) == 2
    assert "may not set ['--robot']" in capsys.readouterr().err


def test_the_summary_has_a_row_per_arm_and_task() -> None:
    from gpcbf_gym.sweep.report import group

    assert group({"task": "track"}) == "track"  # the UR3's rows keep their names
    assert group({"task": "reach", "robot": "panda"}) == "panda reach"


_RESULT = {
    "violation_steps": 0,
    "min_distance_m": 0.01,
    "infeasible_steps": 0,
    "tracking_rmse_m": 0.02,
    "mean_intervention_nm": 0.3,
    "success": float("nan"),
    "filter_ms_median": 1.0,
}
"""One controller's row of a scenario's results.json, as written before the tail columns."""


def test_metrics_read_ratios_against_the_same_scenario() -> None:
    base = dict(_RESULT)
    runs = run_metrics(
        {
            "nominal": {**base, "violation_steps": 10, "mean_intervention_nm": 0.0},
            "gp": {**base, "tracking_rmse_m": 0.03, "mean_intervention_nm": 0.6},
            "oracle": base,
        },
        {"nominal": 100, "gp": 100, "oracle": 100},
    )
    assert runs["gp"]["rmse_ratio"] == pytest.approx(1.5)
    assert runs["gp"]["intervention_ratio"] == pytest.approx(2.0)
    summary = summarise_runs([runs["nominal"], runs["gp"]])
    assert summary["violation_rate_scenarios"] == 0.5
    assert summary["violation_rate_steps"] == pytest.approx(10 / 200)
    assert summary["solver_failure_rate_steps"] == 0.0  # results without the key: none
    assert np.isnan(summary["success"])
    assert np.isnan(summary["filter_ms_p99"])  # results written before the tail columns


def test_summary_reads_the_filter_steps_tail() -> None:
    """The sweep's summary: the median over scenarios of each one's p99, the worst max."""
    rows = []
    for p99, worst in ((3.0, 5.0), (4.0, 9.0), (8.0, 12.0)):
        row = {**_RESULT, "filter_ms_p99": p99, "filter_ms_max": worst}
        rows.append(run_metrics({"gp": row}, {"gp": 100})["gp"])
    summary = summarise_runs(rows)
    assert summary["filter_ms_p99"] == 4.0 and summary["filter_ms_max"] == 12.0


def test_solver_failures_are_counted_from_the_filter_status() -> None:
    env = gym.make("gpcbf_gym/UR3ObstacleTrack-v0", episode_s=0.02)
    trajectory = rollout(SafetyFilter(env, "nominal"), PlannerPIDPolicy.from_env(env))
    statuses = trajectory.solver_status.copy()
    assert len(statuses) == 10 and all(statuses != "")
    statuses[[2, 5]] = ["fallback:daqp:x:cvxpy:y", "relaxed:daqp"]
    counted = summarise(replace(trajectory, solver_status=statuses))
    assert counted["solver_failure_steps"] == 1


@pytest.mark.slow
def test_smoke_sweep_through_ray_and_resume(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    assert main(["--smoke", "--out", str(out), "--no-progress"]) == 0
    report = json.loads((out / "summary.json").read_text())
    rows = json.loads((out / "scenarios.json").read_text())
    assert [r["scenario"]["name"] for r in rows] == ["track000", "reach000"]
    assert report["errors"] == 0 and report["resumed"] == 0
    for row in rows:  # the summary is its rows: recompute two metrics from them
        task = row["scenario"]["task"]
        for controller, values in row["controllers"].items():
            summary = report["summary"][task][controller]
            assert summary["violation_rate_scenarios"] == float(values["violation_steps"] > 0)
            assert summary["worst_min_distance_mm"] == pytest.approx(1e3 * values["min_distance_m"])
        assert row["controllers"]["oracle"]["intervention_ratio"] == pytest.approx(1.0)
    for name in ("summary.md", "scenarios.csv", "failures.md", "sweep.png"):
        assert (out / name).stat().st_size > 0
    listed = {(f["scenario"], f["controller"]) for f in report["failures"]}
    for row in rows:
        for controller, values in row["controllers"].items():
            if controller != "nominal" and values["violation_steps"] > 0:
                assert (row["scenario"]["name"], controller) in listed
    assert all(f["command"].startswith("gpcbf-eval --env ") for f in report["failures"])
    # resumable: the finished scenarios are read, not run (no Ray at all)
    again = run_sweep(
        scenarios_from("random:1:track,random:1:reach"),
        "nominal,gp,oracle",
        out,
        smoke=True,
        progress=False,
    )
    assert all(r["resumed"] for r in again)
    with pytest.raises(ValueError, match="another command"):
        run_sweep(scenarios_from("random:1:track"), "nominal,oracle", out, smoke=True)
