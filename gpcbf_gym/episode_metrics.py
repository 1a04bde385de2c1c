"""The comparison table's metrics, each defined once: per episode, over episodes, as a column.

:data:`EPISODE_METRICS` is the one place a metric of ``gpcbf-eval`` is added: how it is read
from a recorded :class:`~gpcbf_gym.rollout.Trajectory`, how a controller's episodes combine
(``min``, ``sum``, ``mean``, ``nanmean``: the mean of finite values, ``nanmedian``,
``nanmax``), and, if it
is a column of ``results.md`` / ``results.csv``, its title and format.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from gpcbf_gym.constraints import VIOLATION_KINDS
from gpcbf_gym.safety.diagnosis import CAUSES

if TYPE_CHECKING:
    from gpcbf_gym.rollout import Trajectory


def _nanmean(values: Sequence[float]) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _nanmedian(values: Sequence[float]) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.median(finite)) if finite else float("nan")


AGGREGATES: dict[str, Callable[[Sequence[float]], Any]] = {
    "min": lambda v: min(v),
    "nanmax": lambda v: max((x for x in v if np.isfinite(x)), default=float("nan")),
    "sum": lambda v: int(sum(v)),
    "mean": lambda v: float(np.mean(v)),
    "nanmean": _nanmean,
    "nanmedian": _nanmedian,
}


@dataclass(frozen=True)
class EpisodeMetric:
    """One metric: ``of(trajectory)`` per episode, ``aggregate`` over episodes, and its column
    of the comparison table (``column``: its position; None: in the JSON only)."""

    key: str
    of: Callable[[Trajectory], float]
    aggregate: str
    title: str | None = None
    fmt: str = "{}"
    column: int | None = None


def _intervention(tr: Trajectory) -> float:
    return float(np.linalg.norm(tr.u_safe - tr.u_nominal, axis=1).mean())


def _rmse(tr: Trajectory) -> float:
    return float(np.sqrt(np.mean(np.sum((tr.tool - tr.target) ** 2, axis=1))))


def _filter_ms(statistic: Callable[[Any], Any]) -> Callable[[Trajectory], float]:
    """A statistic of the episode's per-step filter times, ms (NaN unfiltered)."""

    def of(tr: Trajectory) -> float:
        times = tr.solve_time_s[np.isfinite(tr.solve_time_s)]
        return float(1e3 * statistic(times)) if len(times) else float("nan")

    return of


def _violations(column: int) -> Callable[[Trajectory], float]:
    return lambda tr: int(np.sum(tr.violations[:, column] > 0.0))


def _cause(cause: str) -> Callable[[Trajectory], float]:
    return lambda tr: int(np.sum(tr.infeasible_cause == cause))


EPISODE_METRICS: tuple[EpisodeMetric, ...] = (
    EpisodeMetric("min_b", lambda tr: float(tr.b.min()), "min", "min b (m²)", "{:.2e}", 0),
    EpisodeMetric(
        "min_distance_m",
        lambda tr: float(tr.distance.min()),
        "min",
        "min distance (m)",
        "{:.4f}",
        2,
    ),
    EpisodeMetric(
        "violation_steps", lambda tr: int(np.sum(tr.cost > 0)), "sum", "steps violating", "{}", 1
    ),
    *(
        EpisodeMetric(f"violation_steps_{kind}", _violations(i), "sum")
        for i, kind in enumerate(VIOLATION_KINDS)
    ),
    EpisodeMetric("tracking_rmse_m", _rmse, "mean", "tracking RMSE (m)", "{:.4f}", 3),
    EpisodeMetric(
        "mean_intervention_nm", _intervention, "mean", "mean ‖u_safe − u_nom‖ (Nm)", "{:.3f}", 4
    ),
    EpisodeMetric(
        "infeasible_steps",
        lambda tr: int(np.sum(~tr.feasible)),
        "sum",
        "infeasible steps",
        "{}",
        5,
    ),
    EpisodeMetric(
        "solver_failure_steps",  # both QP backends failed: the certificate's point (fallback)
        lambda tr: int(np.sum(np.char.startswith(tr.solver_status, "fallback"))),
        "sum",
    ),
    EpisodeMetric("success", lambda tr: float(tr.success[-1]), "nanmean", "success", "{:.2f}", 7),
    *(EpisodeMetric(f"infeasible_{c}", _cause(c), "sum") for c in CAUSES),
    EpisodeMetric(
        "filter_ms_median", _filter_ms(np.median), "nanmedian", "filter ms (median)", "{:.2f}", 8
    ),
    EpisodeMetric(
        "filter_ms_p99",
        _filter_ms(lambda t: np.percentile(t, 99)),
        "nanmax",
        "filter ms (p99)",
        "{:.2f}",
        9,
    ),
    EpisodeMetric("filter_ms_max", _filter_ms(np.max), "nanmax", "filter ms (max)", "{:.2f}", 10),
)
"""Every metric, in the order of the JSON (``tracking_rmse_m``: RMS tool-target distance over
the episode; ``mean_intervention_nm``: mean ``||u_safe - u_nom||``; ``success``: the task's
success at the last step, NaN for tasks without one; ``infeasible_<cause>``: infeasible steps
per :data:`~gpcbf_gym.safety.diagnosis.CAUSES`; ``filter_ms_median``, ``filter_ms_p99``,
``filter_ms_max``: the per-step filter time's median (the median over episodes), 99th
percentile and maximum (the largest over episodes), ms, every step counted, NaN unfiltered)."""

CAUSES_COLUMN = ("infeasible_causes", "infeasible: drift σ / input gain / both / box", "{}")
"""The per-cause counts joined into one column (column 6, after ``infeasible_steps``)."""
CAUSES_POSITION = 6


def table_columns() -> tuple[tuple[str, str, str], ...]:
    """``(key, title, format)`` of the comparison table's columns, in order."""
    placed = [
        (m.column, (m.key, m.title, m.fmt))
        for m in EPISODE_METRICS
        if m.column is not None and m.title is not None
    ]
    placed.append((CAUSES_POSITION, CAUSES_COLUMN))
    return tuple(column for _, column in sorted(placed, key=lambda p: p[0]))


def summarise(trajectory: Trajectory) -> dict[str, float]:
    """Every metric of one episode, and its ``steps``."""
    return {**{m.key: m.of(trajectory) for m in EPISODE_METRICS}, "steps": len(trajectory.t)}


def aggregate(episodes: Sequence[Mapping[str, float]]) -> dict[str, Any]:
    """One controller's row over its episodes (:func:`summarise` outputs), with the per-cause
    column and ``episodes``."""
    row: dict[str, Any] = {}
    for m in EPISODE_METRICS:
        row[m.key] = AGGREGATES[m.aggregate]([e[m.key] for e in episodes])
        if m.key == f"infeasible_{CAUSES[-1]}":  # the joined column after the last cause
            row[CAUSES_COLUMN[0]] = "/".join(str(row[f"infeasible_{c}"]) for c in CAUSES)
    row["episodes"] = len(episodes)
    return row
