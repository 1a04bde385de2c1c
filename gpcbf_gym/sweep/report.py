"""The sweep's outputs: per-scenario tables, a summary per task and controller, the failures
with the command that reproduces each, and a figure of the distributions."""

from __future__ import annotations

import csv
import json
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gpcbf_gym.scenarios import FIELDS
from gpcbf_gym.sweep.metrics import METRICS, format_value, run_metrics, summarise_runs

FLAGS = {"rmse_ratio": 1.3, "intervention_ratio": 3.0}
"""A filtered run is flagged when it tracks worse than 1.3x nominal or corrects more than 3x
the oracle (the useful-safety issue's bounds), besides entering or going infeasible."""

UNFILTERED = ("pid", "nominal")
"""Controllers not expected to be safe (the model-only filter never intervenes here)."""


def scenario_rows(
    scenarios: Sequence[Mapping[str, Any]], results: Sequence[Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """One row per scenario: the scenario, and per controller its metrics (or its error)."""
    rows = []
    for scenario, result in zip(scenarios, results, strict=True):
        row: dict[str, Any] = {"scenario": dict(scenario)}
        if "error" in result:
            row["error"] = result["error"]
        else:
            row["controllers"] = run_metrics(result["controllers"], result["steps"])
        rows.append(row)
    return rows


def group(scenario: Mapping[str, Any]) -> str:
    """A scenario's row of the summary: its task, with its arm first for any but the UR3
    (``"panda reach"``)."""
    robot = scenario.get("robot", "ur3")
    return scenario["task"] if robot == "ur3" else f"{robot} {scenario['task']}"


def summaries(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Group (:func:`group`: task, or arm and task) -> controller -> summary row
    (:data:`~gpcbf_gym.sweep.metrics.METRICS`), over the scenarios that ran."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for task in dict.fromkeys(group(r["scenario"]) for r in rows):
        done = [r for r in rows if group(r["scenario"]) == task and "controllers" in r]
        if not done:
            continue
        names = list(done[0]["controllers"])
        out[task] = {n: summarise_runs([r["controllers"][n] for r in done]) for n in names}
    return out


def failures(
    rows: Sequence[Mapping[str, Any]], commands: Mapping[str, Sequence[str]]
) -> list[dict[str, Any]]:
    """Every scenario that errored, and every filtered run that entered, went infeasible, tracked
    worse than :data:`FLAGS` or corrected more, with its ``gpcbf-eval`` command."""
    found = []
    for r in rows:
        name = r["scenario"]["name"]
        command = "gpcbf-eval " + shlex.join([*commands[name], "--out", f"results/{name}"])
        if "error" in r:
            found.append(
                {"scenario": name, "controller": None, "reasons": [r["error"]], "command": command}
            )
            continue
        for controller, v in r["controllers"].items():
            if controller in UNFILTERED:
                continue
            reasons = [
                *(["entered"] if v["violation_steps"] > 0 else []),
                *(["infeasible"] if v["infeasible_steps"] > 0 else []),
                *(["tracking"] if v["rmse_ratio"] > FLAGS["rmse_ratio"] else []),
                *(
                    ["correction"]
                    if controller != "oracle"
                    and v["intervention_ratio"] > FLAGS["intervention_ratio"]
                    else []
                ),
            ]
            if reasons:
                found.append(
                    {
                        "scenario": name,
                        "controller": controller,
                        "reasons": reasons,
                        "command": command,
                    }
                )
    return found


def summary_markdown(tables: Mapping[str, Mapping[str, Mapping[str, float]]]) -> str:
    """One markdown table per task."""
    lines: list[str] = []
    for task, controllers in tables.items():
        lines += [
            f"**{task}**",
            "",
            "| controller | " + " | ".join(m.title for m in METRICS) + " |",
        ]
        lines.append("|---" * (len(METRICS) + 1) + "|")
        for name, values in controllers.items():
            cells = [format_value(m, values[m.key]) for m in METRICS]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


SCENARIO_COLUMNS = (
    "violation_steps",
    "min_distance_m",
    "infeasible_steps",
    "success",
    "tracking_rmse_m",
    "rmse_ratio",
    "mean_intervention_nm",
    "intervention_ratio",
    "filter_ms_median",
    "filter_ms_p99",
    "filter_ms_max",
)


def write_outputs(
    out: Path,
    rows: Sequence[Mapping[str, Any]],
    commands: Mapping[str, Sequence[str]],
    header: Mapping[str, Any],
) -> dict[str, Any]:
    """Write ``scenarios.{json,csv,md}``, ``summary.{json,md}``, ``failures.md`` and
    ``sweep.png`` into ``out``; return the summary JSON."""
    tables = summaries(rows)
    found = failures(rows, commands)
    report = {**header, "summary": tables, "failures": found}
    (out / "summary.json").write_text(json.dumps(report, indent=2, default=_plain) + "\n")
    (out / "summary.md").write_text(summary_markdown(tables))
    (out / "scenarios.json").write_text(json.dumps(list(rows), indent=2, default=_plain) + "\n")
    fields = ["name", "task", "robot", *FIELDS, "seed", "episodes", "obstacle_center"]
    with (out / "scenarios.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow([*fields, "controller", "error", *SCENARIO_COLUMNS])
        for r in rows:
            s = r["scenario"]
            cells = [s.get(k, "ur3" if k == "robot" else "") for k in fields]
            for controller, v in r.get("controllers", {"": {}}).items():
                writer.writerow(
                    [
                        *cells,
                        controller,
                        r.get("error", ""),
                        *(v.get(k, "") for k in SCENARIO_COLUMNS),
                    ]
                )
    lines = ["| scenario | controller | reasons | command |", "|---|---|---|---|"]
    lines += [
        f"| {f['scenario']} | {f['controller'] or '—'} | {', '.join(f['reasons'])} | "
        f"`{f['command']}` |"
        for f in found
    ]
    (out / "failures.md").write_text("\n".join(lines) + "\n")
    _figure(rows).savefig(out / "sweep.png", dpi=110)
    return report


def _figure(rows: Sequence[Mapping[str, Any]]) -> Any:
    """Minimum distance and tracking ratio per controller and task (one dot per scenario)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(group(r["scenario"]) for r in rows if "controllers" in r))
    fig, axes = plt.subplots(
        len(tasks) or 1, 2, figsize=(11, 3.2 * max(len(tasks), 1)), squeeze=False
    )
    for row_axes, task in zip(axes, tasks, strict=False):
        done = [r for r in rows if group(r["scenario"]) == task and "controllers" in r]
        names = list(done[0]["controllers"])
        for ax, key, scale, label in (
            (row_axes[0], "min_distance_m", 1e3, "min distance to the surface (mm)"),
            (row_axes[1], "rmse_ratio", 1.0, "tracking RMSE / nominal's"),
        ):
            data = [[scale * r["controllers"][n][key] for r in done] for n in names]
            ax.boxplot(data, showfliers=False)
            for k, values in enumerate(data, start=1):
                jitter = np.linspace(-0.15, 0.15, len(values)) if len(values) > 1 else [0.0]
                ax.plot(k + np.asarray(jitter), values, ".", alpha=0.6)
            ax.set_xticks(range(1, len(names) + 1), names)
            if key == "min_distance_m":
                ax.axhline(0.0, color="red", lw=0.8)
            ax.set_ylabel(label)
            ax.set_title(f"{task}: {len(done)} scenarios")
    fig.tight_layout()
    return fig


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot write {type(value).__name__} as JSON")
