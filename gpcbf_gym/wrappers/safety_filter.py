"""``SafetyFilter``: a Gymnasium wrapper that minimally modifies any upstream torque action.

The wrapper reads the true state ``x = [q, qd]`` from the environment (not from the
observation), converts the normalised action to torque, filters it with a
:class:`~gpcbf_gym.safety.GPHOCBFFilter`, and steps the environment with the safe torque. Its
report is added to ``info["safety"]`` (a key it refuses to overwrite).

After each step it passes what it applied and the joint acceleration it caused (the env's
``info["measured_acceleration"]``) to :meth:`GPHOCBFFilter.observe
<gpcbf_gym.safety.GPHOCBFFilter.observe>`, so that a GP that can (the affine-kernel GP, with
``FilterConfig.online_window > 0``, the default) is conditioned on the closed loop's latest
samples; :meth:`reset` forgets them.

Modes: ``"nominal"`` (the model-only filter), ``"gp"`` (needs an ``uncertainty`` model, see
:func:`make_gp_filter`), ``"oracle"`` (the true model error, read from the simulated plant's
model: a reference no real robot has).

Every argument can also be a plain value, so that YAML-driven tools can build every mode: the
``uncertainty`` a path to a model file (``gpcbf-eval`` saves ``uncertainty.npz``), the
``config`` a mapping (:meth:`~gpcbf_gym.safety.FilterConfig.from_dict`). RL Baselines3 Zoo::

    env_wrapper:
      - gpcbf_gym.wrappers.SafetyFilter:
          mode: gp
          uncertainty: results/demo/uncertainty.npz
          config: {k_delta: 2.0, joint_speed_limits: [3.14, 3.14, 3.14, 6.28, 6.28, 6.28]}
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, SupportsFloat, TypeVar

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.envs.arm_obstacle_env import ArmObstacleEnv
from gpcbf_gym.learning.loading import load_uncertainty
from gpcbf_gym.learning.uncertainty import (
    NominalUncertainty,
    OracleUncertainty,
    UncertaintySource,
)
from gpcbf_gym.robot._validate import as_vector
from gpcbf_gym.robot.points import ControlPoint, beyond_tool
from gpcbf_gym.robot.scaling import TorqueScaling
from gpcbf_gym.safety.config import FilterConfig
from gpcbf_gym.safety.filter import GPHOCBFFilter
from gpcbf_gym.shapes import Obstacle
from gpcbf_gym.types import FilterableEnv

MODES = ("nominal", "gp", "oracle")
INFO_KEY = "safety"


_NEEDED = ("state", "nominal_model", "obstacle", "torque_limits")


def scene_points(base: Any) -> tuple[ControlPoint, ...] | None:
    """The control points of an unwrapped env (None: it has none, or the tool point alone, which
    the filter guards through the model's ``tool_kinematics``)."""
    return beyond_tool(getattr(base, "control_points", None), getattr(base, "arm", None))


def scene_obstacles(base: Any) -> list[Obstacle]:
    """The current obstacles of an unwrapped env (any shape): its ``obstacles``, or
    ``[obstacle]`` for an env that has one sphere only."""
    spheres = getattr(base, "obstacles", None)
    return list(spheres) if spheres is not None else [base.obstacle]


def _base(env: gym.Env[Any, Any]) -> FilterableEnv:
    """The unwrapped env, checked to expose what the filter reads (:class:`FilterableEnv`)."""
    base = env.unwrapped
    missing = [name for name in _NEEDED if not hasattr(base, name)]
    if missing:
        raise TypeError(
            f"SafetyFilter needs an env exposing {_NEEDED} (e.g. ArmObstacleEnv); "
            f"{type(base).__name__} lacks {missing}"
        )
    return base  # type: ignore[return-value]


def uncertainty_for(
    mode: str,
    env: gym.Env[Any, Any],
    uncertainty: UncertaintySource | str | os.PathLike[str] | None = None,
) -> UncertaintySource:
    """The uncertainty source of ``mode`` for ``env``; a path is read as a model file.

    Raises:
        ValueError: an unknown mode, a missing or superfluous model, or an unreadable file.
        FileNotFoundError: no model file at the path.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    base = _base(env)
    if isinstance(uncertainty, str | os.PathLike):
        if mode != "gp":
            raise ValueError(f"mode={mode!r} takes no uncertainty model, got {uncertainty!r}")
        loaded: UncertaintySource = load_uncertainty(Path(uncertainty))
        return _same_arm(loaded, base, f"the model in {uncertainty}")
    if mode == "gp":
        if uncertainty is None:
            raise ValueError("mode='gp' needs an uncertainty model (see make_gp_filter)")
        if not hasattr(uncertainty, "row_bounds"):
            raise ValueError(
                "uncertainty must be an uncertainty source, or a path to a model file, got "
                f"{type(uncertainty).__name__}"
            )
        return _same_arm(uncertainty, base, "the uncertainty model")
    if uncertainty is not None:
        raise ValueError(f"mode={mode!r} takes no uncertainty model")
    if mode == "oracle":
        if not isinstance(base, ArmObstacleEnv):
            raise TypeError("mode='oracle' reads the true model of an ArmObstacleEnv")
        return OracleUncertainty(base.true_model, base.nominal_model, getattr(base, "plant", None))
    return NominalUncertainty()


def _same_arm(source: UncertaintySource, base: Any, what: str) -> UncertaintySource:
    """``source`` if it was fitted on the env's arm (its ``robot`` name), else a ValueError: a
    GP of one arm's model error says nothing about another's."""
    fitted = getattr(source, "robot", None)
    arm = getattr(base, "arm", None)
    if fitted is not None and arm is not None and fitted != arm.name:
        raise ValueError(
            f"{what} was fitted on the {fitted!r} arm; this env is the {arm.name!r}: fit one "
            f"on it (gpcbf-train --robot {arm.name})"
        )
    return source


class SafetyFilter(gym.Wrapper[Any, Any, Any, Any]):
    """Filter the upstream action of an arm obstacle environment (any arm) through the GP-HOCBF QP.

    Args:
        env: a (possibly wrapped) :class:`ArmObstacleEnv`.
        mode: ``"nominal"``, ``"gp"`` or ``"oracle"``.
        uncertainty: the GP model for ``mode="gp"``, or the path of its file.
        config: filter gains and options, or a mapping of them (module docstring).

    Raises:
        ValueError: an unknown mode or config key, a value of the wrong kind, an unreadable
            model file (FileNotFoundError when there is none).
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        mode: str = "gp",
        uncertainty: UncertaintySource | str | os.PathLike[str] | None = None,
        config: FilterConfig | Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(env)
        if isinstance(config, Mapping):
            config = FilterConfig.from_dict(config)
        elif config is not None and not isinstance(config, FilterConfig):
            raise ValueError(
                f"config must be a FilterConfig or a mapping, got {type(config).__name__}"
            )
        base = _base(env)
        self._plant = base  # what the filter reads; the unwrapped env does not change
        self.mode = mode
        scaling = getattr(base, "torque_scaling", None)
        self._scaling = scaling if scaling is not None else TorqueScaling(base.torque_limits)
        config = config if config is not None else FilterConfig()
        if config.torque_limits is None:  # the env's box: the one its actions are scaled by
            config = replace(config, torque_limits=tuple(float(v) for v in self._scaling.limits))
        self.filter = GPHOCBFFilter(
            base.nominal_model,
            scene_obstacles(base),
            uncertainty_for(mode, env, uncertainty),
            config,
            control_dt=getattr(base, "control_dt", None),
            points=scene_points(base),
            constraints=getattr(base, "constraints", None),
        )
        self._row_names: tuple[str, ...] | None = None
        dt = getattr(base, "control_dt", None)
        self._dt = None if dt is None else float(dt)

    @property
    def plant_state(self) -> NDArray[np.float64]:
        """(2n,) the state ``[q, qd]`` the filter will read at the next step."""
        return self._plant.state

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(seed=seed, options=options)
        self.filter.obstacles = scene_obstacles(self._plant)
        self._row_names = None
        self.filter.reset()  # the arm jumped: forget the last episode's samples
        return observation, info

    def step(self, action: ArrayLike) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        normalised = as_vector("action", action, len(self._scaling.limits))  # real, (n,), finite
        u_nom = self._scaling.torque(normalised)
        x = self._plant.state
        u_safe, report = self.filter.filter(x, u_nom)
        observation, reward, terminated, truncated, info = self.env.step(
            u_safe / self._scaling.limits
        )
        if INFO_KEY in info:
            raise KeyError(f"info already has a {INFO_KEY!r} entry: is the filter applied twice?")
        qdd = self._acceleration(x, info) if self.filter.learns_online else None
        if qdd is not None:
            self.filter.observe(x, u_safe, qdd)
        info[INFO_KEY] = report.as_dict()
        if self._row_names is None:
            self._row_names = self.filter.row_names()
        info[INFO_KEY]["rows"] = self._row_names
        return observation, reward, terminated, truncated, info

    def _acceleration(
        self, x: NDArray[np.float64], info: dict[str, Any]
    ) -> NDArray[np.float64] | None:
        """The joint acceleration (n,) rad/s^2 over the step just taken: the env's measurement
        (``info["measured_acceleration"]``, with its sensor noise) or, for an env that reports
        none, the change of the joint speeds over its ``control_dt`` (None without one)."""
        measured = info.get("measured_acceleration")
        if measured is not None:
            return np.asarray(measured, dtype=np.float64)
        if self._dt is None:
            return None
        n = self._scaling.n_joints
        return np.asarray((self._plant.state[n:] - x[n:]) / self._dt)

    def safe_action(self, action: ArrayLike) -> NDArray[np.float64]:
        """The normalised action (n,) the filter would apply now, without stepping.

        Raises:
            ValueError: for an action that is not n finite real numbers (n: the arm's joints).
        """
        u_nom = self._scaling.torque(as_vector("action", action, len(self._scaling.limits)))
        u_safe, _ = self.filter.filter(self._plant.state, u_nom)
        return u_safe / self._scaling.limits


W = TypeVar("W", bound=gym.Wrapper[Any, Any, Any, Any])


def find_wrapper(env: gym.Env[Any, Any], kind: type[W]) -> W | None:
    """The outermost wrapper of type ``kind`` among ``env``'s wrappers (``env`` itself too), or
    None."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, kind):
            return env
        env = env.env
    return None


def find_safety_filter(env: gym.Env[Any, Any]) -> SafetyFilter | None:
    """The outermost :class:`SafetyFilter` among ``env``'s wrappers (``env`` itself too), or
    None."""
    return find_wrapper(env, SafetyFilter)


def make_gp_filter(
    env: gym.Env[Any, Any],
    save_path: str | Path | None = None,
    episodes: int = 2,
    config: FilterConfig | None = None,
    gp_model: str = "affine",
    calibration_episodes: int = 0,
    **fit: Any,
) -> SafetyFilter:
    """Build a ``gp``-mode filter end to end: collect data with the baseline, fit, wrap.

    Runs the :class:`~gpcbf_gym.agents.PlannerPIDPolicy` baseline in ``env`` for ``episodes``
    episodes with the default excitation, fits ``gp_model`` (``"affine"``: one affine-kernel GP,
    the exact input-gain posterior, ``fit`` going to
    :class:`~gpcbf_gym.learning.AffineGPFitConfig`; ``"interval"``: the paper's drift and total
    GPs, ``fit`` going to :class:`~gpcbf_gym.learning.GPFitConfig`), with
    ``calibration_episodes > 0`` calibrates the affine GP's variances on that many more
    baseline episodes (``CALIBRATION_EXCITATION``, seed 30000; 95 % for ``k_delta``,
    :mod:`gpcbf_gym.learning.calibration`), saves the model to ``save_path`` if given, and
    returns ``SafetyFilter(env, mode="gp", ...)``.

    Raises:
        ValueError: an unknown ``gp_model``, or calibration asked of the interval model.
    """
    from gpcbf_gym.agents.baseline import PlannerPIDPolicy
    from gpcbf_gym.learning.affine_gp import AffineGPFitConfig
    from gpcbf_gym.learning.affine_uncertainty import fit_affine_uncertainty
    from gpcbf_gym.learning.calibration import calibrate_affine
    from gpcbf_gym.learning.collection import CALIBRATION_EXCITATION, collect
    from gpcbf_gym.learning.gp import GPFitConfig
    from gpcbf_gym.learning.uncertainty import LearnedUncertainty, fit_uncertainty

    if gp_model not in ("affine", "interval"):
        raise ValueError(f"gp_model must be 'affine' or 'interval', got {gp_model!r}")
    if calibration_episodes > 0 and gp_model != "affine":
        raise ValueError("calibration_episodes calibrates the affine GP (gp_model='affine')")
    data = collect(env, PlannerPIDPolicy.from_env(env), episodes=episodes)
    k_delta = config.k_delta if config is not None else FilterConfig().k_delta
    model: LearnedUncertainty
    if gp_model == "affine":
        model = fit_affine_uncertainty(data, AffineGPFitConfig(**fit), k_delta=k_delta)
        if calibration_episodes > 0:
            policy = PlannerPIDPolicy.from_env(env)
            held_out = collect(
                env, policy, calibration_episodes, CALIBRATION_EXCITATION, seed=30_000
            )
            model, _ = calibrate_affine(model, held_out)
    else:
        model = fit_uncertainty(data, GPFitConfig(**fit), k_delta=k_delta)
    if save_path is not None:
        model.save(save_path)
    return SafetyFilter(env, mode="gp", uncertainty=model, config=config)


__all__ = ["INFO_KEY", "MODES", "SafetyFilter", "make_gp_filter", "uncertainty_for"]
