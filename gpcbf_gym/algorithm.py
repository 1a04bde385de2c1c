"""Algorithm 1 iterated: collect data where the filtered controller goes, refit, repeat.

The GP bounds are as good as the data, and data from the unfiltered baseline miss the states the
filter itself steers to (on Reach, also the goals of other episodes). Each iteration runs the
baseline **behind the current gp filter** for ``episodes`` episodes, samples the model error
along the way (the same excitation as :func:`~gpcbf_gym.learning.collect`), merges the samples
into the data and refits. Before refitting, the current model is checked on the new samples,
which it has not seen: the two-sided 2-sigma coverage of ``Delta`` per output, reported per
iteration.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from gpcbf_gym.agents.baseline import PlannerPIDPolicy
from gpcbf_gym.learning.collection import collect
from gpcbf_gym.learning.dataset import UncertaintyDataset
from gpcbf_gym.learning.uncertainty import LearnedUncertainty
from gpcbf_gym.safety.config import FilterConfig
from gpcbf_gym.wrappers.safety_filter import SafetyFilter


def iterate_uncertainty(
    make_env: Callable[[], gym.Env[Any, Any]],
    data: UncertaintyDataset,
    model: LearnedUncertainty,
    fit: Callable[[UncertaintyDataset], LearnedUncertainty],
    iterations: int,
    episodes: int = 2,
    seed: int = 0,
    config: FilterConfig | None = None,
) -> tuple[LearnedUncertainty, UncertaintyDataset, list[dict[str, float]]]:
    """``iterations`` rounds of filtered collection and refitting (module docstring).

    Args:
        make_env: builds the (unwrapped) scenario env.
        data: the samples ``model`` was fitted on.
        model: the current learned uncertainty.
        fit: refits a model on a dataset.
        iterations: rounds (>= 0).
        episodes: filtered episodes per round; round ``k`` resets with seeds
            ``seed + 1000 k + i``.
        seed: base seed.
        config: the filter's settings.

    Returns:
        The last model, the merged data, and per round: ``samples``, ``new_samples``,
        ``Delta_in_2std_new`` (the previous model's coverage on the new samples).
    """
    if iterations < 0 or episodes < 1:
        raise ValueError(f"iterations must be >= 0 and episodes >= 1, got {iterations}, {episodes}")
    history = []
    for k in range(1, iterations + 1):
        env = SafetyFilter(make_env(), "gp", model, config)
        new = collect(env, PlannerPIDPolicy.from_env(env), episodes, seed=seed + 1000 * k)
        env.close()
        _, _, mu, sd = model.predict_error(new.total_x, new.total_u)
        coverage = float(np.mean(np.abs(new.total_r - mu) <= 2.0 * sd))
        data = data.merge(new)
        model = fit(data)
        history.append(
            {"samples": len(data), "new_samples": len(new), "Delta_in_2std_new": coverage}
        )
    return model, data, history
