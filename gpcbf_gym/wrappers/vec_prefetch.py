"""One GP product for many envs: the filters of a vector env that share a GP get their posterior
rows for all their states at once.

Every filter step of the affine GP reads the cached ``L^-1`` of its ``N`` training points
(``6 N^2`` doubles, memory-bound at the default ``N = 400``). Envs stepped in one process (SB3's
``DummyVecEnv``) whose :class:`~gpcbf_gym.wrappers.SafetyFilter` wrappers share one fitted GP
(the usual case: one model for all training envs) can read it once per step for all of them:
:func:`prefetch_posteriors` asks the GP for the rows of every env's current state in one matrix
product (:meth:`~gpcbf_gym.learning.affine_gp.AffineGP.prefetch_rows`), and each filter then
finds its state's rows cached. :class:`VecPrefetchPosterior` does that before every step of a
``DummyVecEnv``. The answers equal the one-env path to rounding.

Where it helps: torque-level agents, whose every env step is one filter step. A velocity-level
agent (:class:`~gpcbf_gym.wrappers.JointVelocityAction`) runs ``action_repeat`` control steps
inside one env step, of which only the first is prefetched; for those, and whenever there are
cores to spare, ``SubprocVecEnv`` (one process per env) is the better use of the machine.
Filters that screen (``FilterConfig.screen``, as ``gpcbf-train``'s do) are not prefetched:
their screen lets most steps through without the rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from gpcbf_gym.wrappers.safety_filter import find_safety_filter


def prefetch_posteriors(envs: Sequence[gym.Env[Any, Any]]) -> int:
    """Prefetch the posterior rows of every env's current state, one product per shared GP.

    Envs without a :class:`~gpcbf_gym.wrappers.SafetyFilter`, or whose filter's source has
    no prefetch (the interval model, the nominal and oracle modes) or does not use the exact
    rows (the anchored posterior), or whose filter screens (``FilterConfig.screen``: most of
    its steps need no rows, so a prefetch would compute them for nothing), are left alone.

    Returns:
        How many states were prefetched (0 when no GP is shared by two or more envs).
    """
    groups: dict[int, tuple[Any, list[np.ndarray]]] = {}
    for env in envs:
        wrapper = find_safety_filter(env)
        source = getattr(getattr(wrapper, "filter", None), "uncertainty", None)
        gp = getattr(source, "gp", None)
        if wrapper is None or not hasattr(gp, "prefetch_rows"):
            continue
        if getattr(source, "approximation", None) is not None:
            continue  # the anchored posterior does not read the exact rows
        if wrapper.filter.screens:
            continue  # its screen lets most steps through without the rows
        groups.setdefault(id(gp), (gp, []))[1].append(wrapper.plant_state)
    prefetched = 0
    for gp, states in groups.values():
        if len(states) > 1:
            gp.prefetch_rows(np.array(states))
            prefetched += len(states)
    return prefetched


class VecPrefetchPosterior(VecEnvWrapper):
    """An SB3 ``DummyVecEnv`` whose every ``step`` first prefetches the shared GP's posterior
    rows for all its envs (module docstring).

    Args:
        venv: a vector env stepping its envs in this process (``DummyVecEnv``).

    Raises:
        TypeError: ``venv`` does not hold its envs here (``SubprocVecEnv``).
    """

    def __init__(self, venv: Any) -> None:
        if not hasattr(venv, "envs"):
            raise TypeError(
                "VecPrefetchPosterior needs a vector env stepping its envs in this process "
                f"(DummyVecEnv), got {type(venv).__name__}"
            )
        super().__init__(venv)

    def step_async(self, actions: np.ndarray) -> None:
        prefetch_posteriors(self.venv.envs)  # type: ignore[attr-defined]
        self.venv.step_async(actions)

    def step_wait(self) -> Any:
        return self.venv.step_wait()

    def reset(self) -> Any:
        return self.venv.reset()
