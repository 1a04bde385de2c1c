"""``benchmarks/safe_exploration.py``'s report keeps recorded rows that no run's ``row.json``
replaces (their folder gone, or a rerun of theirs in progress)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _report_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "safe_exploration", BENCHMARKS / "safe_exploration.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _row(filter_mode: str, seed: int) -> dict[str, object]:
    return {
        "algo": "sac",
        "filter": filter_mode,
        "seed": seed,
        "timesteps": 1000,
        "training": {"episodes": 10, "cost_steps": 3.0, "success_rate_last_50": 0.5},
    }


def test_recorded_rows_kept_until_a_row_json_replaces_them(tmp_path: Path) -> None:
    report = _report_module()
    results = tmp_path / "results_t.json"
    results.write_text(json.dumps([_row("gp", 0), _row("none", 0), _row("gp", 1)]))
    present = tmp_path / "sac_gp_seed0_t" / "row.json"
    present.parent.mkdir()
    present.write_text(json.dumps(_row("gp", 0)))
    (tmp_path / "sac_gp_seed1_t").mkdir()  # a rerun in progress: its folder, no row.json yet
    kept = report._recorded_rows(results, "_t")
    assert [path.parent.name for path, _ in kept] == ["sac_none_seed0_t", "sac_gp_seed1_t"]
    assert [row["filter"] for _, row in kept] == ["none", "gp"]
    assert report._recorded_rows(tmp_path / "absent.json", "_t") == []


def test_a_rerun_in_progress_lends_no_logs_to_the_kept_row(tmp_path: Path) -> None:
    report = _report_module()
    folder = tmp_path / "sac_gp_seed1_t"
    folder.mkdir()
    (folder / "monitor_0.monitor.csv").write_text(
        '#{"t_start": 0.0}\nr,l,t,episode_cost,is_success\n-1.0,100,2.0,0.0,True\n'
    )
    path = folder / "row.json"
    assert report._monitor_episodes(path) == []  # the rerun's one episode is not the row's
    assert report._training_until(path, 1000, _row("gp", 1)) == (10, 3.0, 0.5)
    path.write_text(json.dumps(_row("gp", 1)))  # the rerun finished: its own logs count
    assert len(report._monitor_episodes(path)) == 1
    assert report._training_until(path, 1000, _row("gp", 1)) == (1, 0.0, 1.0)


def test_a_kept_row_reports_its_recorded_training_at_its_budget_only(tmp_path: Path) -> None:
    report = _report_module()
    path = tmp_path / "sac_none_seed0_t" / "row.json"  # no folder, no Monitor logs
    assert report._training_until(path, 1000, _row("none", 0)) == (10, 3.0, 0.5)
    assert report._training_until(path, 500, _row("none", 0)) is None


def test_a_results_file_of_another_shape_is_refused_with_its_name(tmp_path: Path) -> None:
    report = _report_module()
    results = tmp_path / "results_t.json"
    results.write_text(json.dumps([_row("gp", 0), {"algo": "sac", "filter": "gp"}]))
    with pytest.raises(SystemExit, match=r"results_t.json.*row 1 lacks seed, timesteps"):
        report._recorded_rows(results, "_t")
    results.write_text(json.dumps(_row("gp", 0)))
    with pytest.raises(SystemExit, match="not a list"):
        report._recorded_rows(results, "_t")


def test_the_training_curve_comes_from_the_logs_or_else_from_the_recorded_row(
    tmp_path: Path,
) -> None:
    report = _report_module()
    block = report.CURVE_BLOCK
    folder = tmp_path / "sac_gp_seed0_t"
    folder.mkdir()
    lines = [f"-1.0,100,{k + 1}.0,0.0,{k % 2 == 0}" for k in range(block + 1)]
    (folder / "monitor_0.monitor.csv").write_text(
        '#{"t_start": 0.0}\nr,l,t,episode_cost,is_success\n' + "\n".join(lines) + "\n"
    )
    path = folder / "row.json"
    path.write_text(json.dumps(_row("gp", 0)))
    curve = report._curve(path)
    assert curve == {"block": block, "success": [0.5, 1.0], "wall_s": [float(block), block + 1.0]}
    kept = tmp_path / "sac_none_seed0_t" / "row.json"  # no folder: the recorded curve only
    recorded = {**_row("none", 0), "curve": {"block": block, "success": [0.25], "wall_s": [7.0]}}
    table = report._curves(
        [path, kept, tmp_path / "sac_gp_seed1_t" / "row.json"],
        [{**_row("gp", 0), "curve": curve}, recorded, _row("gp", 1)],
    )
    assert "| sac_gp_seed0_t | 0.50 | 1.00 |" in table
    assert "| sac_none_seed0_t | 0.25 | - |" in table
    assert "| sac_none_seed0_t | 7 | - |" in table
    assert "sac_gp_seed1_t" not in table  # neither logs nor a recorded curve


def _evaluated(filter_mode: str, seed: int, late: float, wall: float, **extra: object) -> dict:
    """A finished run's row: training, wall time and its two 10-episode evaluations."""
    row = _row(filter_mode, seed)
    row["training"] = {**row["training"], "success_rate_last_50": late, "infeasible_steps": 0}
    if filter_mode == "none":
        row["training"]["cost_steps"] = 40.0
    else:
        row["training"]["cost_steps"] = 0.0
    evaluation = {"success_rate": 0.9, "mean_return": -1.0, "cost_steps": 0}
    return {
        **row,
        "train_wall_s": wall,
        "eval_unfiltered": evaluation,
        "eval_gp_filtered": evaluation,
        **extra,
    }


def test_the_bars_pair_each_filtered_run_with_its_unfiltered_run() -> None:
    report = _report_module()
    rows = [
        _evaluated("gp", 0, 0.95, 140.0),
        _evaluated("none", 0, 1.0, 100.0),
        # seed 1: trained 0.15 lower, 1.6x the wall, one evaluation success fewer in 50
        _evaluated(
            "gp",
            1,
            0.85,
            160.0,
            eval_gp_filtered_50={"success_rate": 0.96, "mean_return": -1.0, "cost_steps": 0},
        ),
        _evaluated(
            "none",
            1,
            1.0,
            100.0,
            eval_unfiltered_50={"success_rate": 0.98, "mean_return": -1.0, "cost_steps": 0},
        ),
        _evaluated("gp", 2, 1.0, 100.0),  # no unfiltered run of seed 2: no line
        _evaluated("gp", 0, 1.0, 100.0, residual={"scale": 0.5}),  # another task: no pair
    ]
    lines = [line for line in report._bars(rows).splitlines() if line.startswith("| sac")]
    assert len(lines) == 2
    seed0, seed1 = lines
    assert "| 0 / 0: met | 0.95 / 1.00: met | 9 of 10 / 9 of 10: met |" in seed0
    assert "140 / 100 s = 1.40x: met | 4 of 4 |" in seed0
    assert "0.85 / 1.00: **missed**" in seed1
    assert "48 of 50 / 49 of 50: **missed**" in seed1
    assert "1.60x: **missed** | 1 of 4 |" in seed1
    rows[0]["training"]["cost_steps"] = 1.0  # one step inside fails the first bar
    assert "1 / 0: **missed**" in report._bars(rows[:2])
    assert report._bars([_evaluated("gp", 0, 1.0, 1.0)]) == ""
