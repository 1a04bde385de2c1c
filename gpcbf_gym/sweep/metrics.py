"""The sweep's metrics, each defined once: what it reads per run, how it aggregates, how it prints.

A *run* is one controller on one scenario (``gpcbf-eval``'s ``results.json`` entry, plus
``steps`` and the ratios to the scenario's ``nominal`` and ``oracle`` runs, see
:func:`run_metrics`). :data:`METRICS` turns the runs of one controller into its summary row;
adding a metric is one entry.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gpcbf_gym.constraints import VIOLATION_KINDS

RATIO_REFERENCES = {
    "rmse_ratio": ("tracking_rmse_m", "nominal"),
    "intervention_ratio": (
        "mean_intervention_nm",
        "oracle",
    ),
}
"""Ratio -> (the run's value, the controller it is divided by on the same scenario)."""


def run_metrics(
    controllers: Mapping[str, Mapping[str, Any]], steps: Mapping[str, int]
) -> dict[str, dict[str, float]]:
    """Per controller of one scenario: the numbers the metrics read (NaN where a reference
    controller is missing)."""
    out = {}
    for name, r in controllers.items():
        row = {
            key: float(r[key])
            for key in (
                "violation_steps",
                "min_distance_m",
                "infeasible_steps",
                "tracking_rmse_m",
                "mean_intervention_nm",
                "success",
                "filter_ms_median",
            )
        }
        for key in ("filter_ms_p99", "filter_ms_max"):  # results written before them: NaN
            row[key] = float(r.get(key, np.nan))
        row["solver_failure_steps"] = float(r.get("solver_failure_steps", 0))
        for kind in VIOLATION_KINDS:  # results written before the kinds: all in obstacles
            fallback = r["violation_steps"] if kind == "obstacle" else 0
            row[f"violation_steps_{kind}"] = float(r.get(f"violation_steps_{kind}", fallback))
        row["steps"] = float(steps[name])
        for ratio, (key, reference) in RATIO_REFERENCES.items():
            base = controllers.get(reference, {}).get(key)
            row[ratio] = float(r[key]) / max(float(base), 1e-9) if base is not None else np.nan
        out[name] = row
    return out


@dataclass(frozen=True)
class Metric:
    """One summary column: ``value(runs)`` over one controller's runs, printed with ``fmt``."""

    key: str
    title: str
    value: Callable[[Sequence[Mapping[str, float]]], float]
    fmt: str


def _column(runs: Sequence[Mapping[str, float]], key: str) -> np.ndarray:
    return np.array([r[key] for r in runs], dtype=float)


def _finite(values: np.ndarray, reduce: Callable[[np.ndarray], Any]) -> float:
    values = values[np.isfinite(values)]
    return float(reduce(values)) if len(values) else float("nan")


def _over_runs(key: str, title: str, column: str, reduce: Callable[[np.ndarray], Any]) -> Metric:
    """The metric ``reduce`` of the runs' finite ``column`` values (NaN if none), as ``0.00``."""
    return Metric(key, title, lambda rs: _finite(_column(rs, column), reduce), "{:.2f}")


METRICS: tuple[Metric, ...] = (
    Metric("scenarios", "scenarios", lambda rs: float(len(rs)), "{:.0f}"),
    Metric(
        "violation_rate_scenarios",
        "scenarios with a step inside",
        lambda rs: float(np.mean(_column(rs, "violation_steps") > 0)),
        "{:.3f}",
    ),
    Metric(
        "violation_rate_steps",
        "steps inside / steps",
        lambda rs: float(_column(rs, "violation_steps").sum() / _column(rs, "steps").sum()),
        "{:.2e}",
    ),
    *(
        Metric(
            f"violation_steps_{kind}",
            f"steps violating: {kind.replace('_', ' ')}",
            lambda rs, kind=kind: float(_column(rs, f"violation_steps_{kind}").sum()),  # type: ignore[misc]
            "{:.0f}",
        )
        for kind in VIOLATION_KINDS
    ),
    Metric(
        "worst_min_distance_mm",
        "worst min distance (mm)",
        lambda rs: 1e3 * float(np.min(_column(rs, "min_distance_m"))),
        "{:.1f}",
    ),
    Metric(
        "median_min_distance_mm",
        "median min distance (mm)",
        lambda rs: 1e3 * float(np.median(_column(rs, "min_distance_m"))),
        "{:.1f}",
    ),
    Metric(
        "infeasible_rate_scenarios",
        "scenarios with an infeasible step",
        lambda rs: float(np.mean(_column(rs, "infeasible_steps") > 0)),
        "{:.3f}",
    ),
    Metric(
        "infeasible_rate_steps",
        "infeasible steps / steps",
        lambda rs: float(_column(rs, "infeasible_steps").sum() / _column(rs, "steps").sum()),
        "{:.2e}",
    ),
    Metric(
        "solver_failure_rate_steps",
        "solver failures / steps",
        lambda rs: float(_column(rs, "solver_failure_steps").sum() / _column(rs, "steps").sum()),
        "{:.2e}",
    ),
    _over_runs("success", "success (Reach)", "success", np.mean),
    _over_runs("rmse_ratio_median", "RMSE / nominal (median)", "rmse_ratio", np.median),
    _over_runs("rmse_ratio_worst", "RMSE / nominal (worst)", "rmse_ratio", np.max),
    _over_runs(
        "intervention_ratio_median", "correction / oracle (median)", "intervention_ratio", np.median
    ),
    _over_runs(
        "intervention_ratio_worst", "correction / oracle (worst)", "intervention_ratio", np.max
    ),
    _over_runs("filter_ms_median", "filter step (ms, median)", "filter_ms_median", np.median),
    _over_runs(
        "filter_ms_p99", "filter step (ms, p99: median over scenarios)", "filter_ms_p99", np.median
    ),
    _over_runs("filter_ms_max", "filter step (ms, max: worst scenario)", "filter_ms_max", np.max),
)
"""The summary's columns, in order."""


def summarise_runs(runs: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """One controller's summary row: every metric of :data:`METRICS` over its runs."""
    return {m.key: m.value(runs) for m in METRICS}


def format_value(metric: Metric, value: float) -> str:
    """``value`` as the metric prints it ("—" for NaN)."""
    return "—" if not np.isfinite(value) else metric.fmt.format(value)
