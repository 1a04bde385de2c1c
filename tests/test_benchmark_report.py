"""``benchmarks/safe_exploration.py``'s report keeps recorded rows whose run folder is gone."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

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


def test_recorded_rows_kept_only_where_the_run_folder_is_gone(tmp_path: Path) -> None:
    report = _report_module()
    results = tmp_path / "results_t.json"
    results.write_text(json.dumps([_row("gp", 0), _row("none", 0), _row("gp", 1)]))
    present = tmp_path / "sac_gp_seed0_t" / "row.json"
    present.parent.mkdir()
    present.write_text(json.dumps(_row("gp", 0)))
    (tmp_path / "sac_gp_seed1_t").mkdir()  # a rerun in progress: its folder, no row.json yet
    kept = report._recorded_rows(results, "_t")
    assert [path.parent.name for path, _ in kept] == ["sac_none_seed0_t"]
    assert kept[0][1]["filter"] == "none"
    assert report._recorded_rows(tmp_path / "absent.json", "_t") == []


def test_a_kept_row_reports_its_recorded_training_at_its_budget_only(tmp_path: Path) -> None:
    report = _report_module()
    path = tmp_path / "sac_none_seed0_t" / "row.json"  # no folder, no Monitor logs
    assert report._training_until(path, 1000, _row("none", 0)) == (10, 3.0, 0.5)
    assert report._training_until(path, 500, _row("none", 0)) is None
