"""Scenario sweeps on Ray (``gpcbf-sweep``): many seeded scenarios, every controller, a summary a
reviewer can check, and every failure with the command that reproduces it.

Scenarios are data (:mod:`gpcbf_gym.scenarios`). Modules: :mod:`~gpcbf_gym.sweep.runner` (one
Ray task per scenario, resumable), :mod:`~gpcbf_gym.sweep.metrics` (each metric defined once),
:mod:`~gpcbf_gym.sweep.report` (tables, summary, failures, figure), :mod:`~gpcbf_gym.sweep.cli`
(the command).
"""

from gpcbf_gym.scenarios import RANDOM_RANGES, draw, read_scenarios, scenarios_from
from gpcbf_gym.sweep.metrics import METRICS, Metric, summarise_runs
from gpcbf_gym.sweep.runner import run_sweep

__all__ = [
    "METRICS",
    "RANDOM_RANGES",
    "Metric",
    "draw",
    "read_scenarios",
    "run_sweep",
    "scenarios_from",
    "summarise_runs",
]
