"""Gains and options of the GP-HOCBF safety filter, validated at construction."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from gpcbf_gym.robot._validate import nonnegative, positive

QP_SOLVERS = ("daqp", "cvxpy")
"""QP backends: DAQP on the epigraph form (fast), cvxpy (the reference formulation)."""

INFEASIBLE_ACTIONS = ("relaxed", "max_margin")
"""What the filter applies when the rows are proven infeasible: the relaxed QP's answer (the
least-penalised violation near ``u_nom``) or the certificate's point (the torque in the box that
maximises the worst row: brakes as hard as the box allows)."""

BOUND_CENTRES = ("nominal", "origin")
"""Where a source that can (the affine-kernel GP) centres its input-gain bound: at the clipped
nominal torque (the bound is then exact there and loses only ``k_delta sum_j s_j |u_j - u_c,j|``
over the exact second-order cone as the torque moves away), or at zero (the triangle inequality
on every coefficient: up to ``sqrt(7)`` times wider, measured 2.4x on the demo's active steps)."""

SLACK_WEIGHT = 1e6
"""Weight ``w_s`` of the slack penalty ``w_s (sum(s) + ||s||^2)`` in the relaxed QP: an exact
penalty (no slack while the hard QP is feasible)."""

ROW_TOLERANCE = 1e-7
"""A row's margin accepted as satisfied, in the row's units (m^2/s^2 for a sphere): the
solvers' accuracy after the KKT polish."""

REMOVED_KEYS = {
    "slack_weight": f"the slack weight is the constant SLACK_WEIGHT ({SLACK_WEIGHT:g})",
    "tolerance": f"the accepted row margin is the constant ROW_TOLERANCE ({ROW_TOLERANCE:g})",
}
"""Keys that ``FilterConfig`` had and no longer has, with what replaced them (CHANGELOG.md)."""

COST_METRICS = ("plain", "inverse_inertia")
"""``plain``: ``||u - u_nom||^2`` (paper eq. 41); ``inverse_inertia``:
``(u - u_nom)^T Mh^-1 (u - u_nom)``: a torque change is measured by the acceleration it causes."""


@dataclass(frozen=True)
class FilterConfig:
    """GP-HOCBF filter settings.

    Attributes:
        k1: gain of ``a1(s) = k1 s`` in ``psi1 = bd + k1 b``, 1/s (paper: 10).
        k2: gain of ``a2(s) = k2 s`` in ``psi2 = psi1_dot + k2 psi1``, 1/s (paper: 30).
        k_delta: confidence multiplier of the GP bounds (paper: ``k_delta``; default 2).
        cost: ``"plain"`` or ``"inverse_inertia"`` (see :data:`COST_METRICS`).
        torque_limits: (n,) box ``|u| <= torque_limits``, Nm; None (default): the arm's (the
            model's :class:`~gpcbf_gym.robot.RobotSpec`, or the env's under the wrapper).
        qp_solver: ``"daqp"`` (fast, default) or ``"cvxpy"`` (the reference formulation).
        joint_speed_limits: (n,) rad/s: add two sampled-data rows per joint keeping
            ``|qd_j| <= joint_speed_limits[j]`` (see ``hocbf.py``; the filter then needs the
            control period); ``None`` (default, the paper's filter): no speed rows.
            :data:`~gpcbf_gym.robot.VELOCITY_LIMITS` are the UR3's.
        speed_decay: fraction of the remaining speed headroom one control step may use, in
            ``(0, 1]``.
        sampled_data: take the obstacle rows at the end of the torque hold (the plant's
            semi-implicit step; ``hocbf.py``). Needs the control period (the
            :class:`~gpcbf_gym.wrappers.SafetyFilter` passes the env's); without one the row is
            the paper's continuous-time row. Default True.
        infeasible_action: ``"relaxed"`` or ``"max_margin"`` (see :data:`INFEASIBLE_ACTIONS`).
        bound_centre: ``"nominal"`` (default) or ``"origin"`` (see :data:`BOUND_CENTRES`).
        online_window: condition the GP on the closed loop's last this many samples of the
            model error (:meth:`GPHOCBFFilter.observe`; exact, see
            ``gpcbf_gym/learning/conditioning.py``), for sources that can (the affine-kernel
            GP); 0: the fitted posterior alone. Default 25.
        online_stride: take a sample every this many control steps (>= 1; default 2, so the
            default window spans the last 50 steps, 0.1 s at 500 Hz).
        screen: check the nominal torque first against rows from the training data's exact
            mean and the GP prior's covariance, then the covariance given a subset of the
            training points (the filter's step 0; the affine-kernel GP, exact or anchored
            posterior), skipping the posterior's ``N^2`` product on the steps it lets
            through (most of a learner's, away from the obstacles): the same torques
            without an online window; with one, the screen certifies against the
            training-data posterior. Off by
            default so that the reports (``sig_*``, ``margin``, ``error_lower``) are always
            the exact posterior's; ``gpcbf-train`` turns it on.
        screen_after_qp: with ``screen``, run the screen on the control step after one whose
            torque the QP changed too (default True). False goes straight to the exact
            posterior there: interventions come in runs (behind random residuals on the gated
            commander the screen let none of the steps after one through:
            ``1368ca3:benchmarks/bench_learner_step.py``), so its cost on them buys nothing. The
            same torques without an online window; with one, the posterior that reads the window
            decides those steps instead of the screen, which does not (the step after the
            run's end screens again).
        time_budget_s: wall time a call may spend before it takes the shorter sound path,
            s (> 0): with the bound centred at the nominal torque, past it the filter keeps
            the first inner approximation's answer without the refinement on the tangent at
            it, and after a form that accepts no answer goes straight to the rows centred at
            zero (the filter's steps 3-5) instead of trying the next form; every answer
            still meets the exact rows (``SafetyReport.budget_cut`` names what was skipped).
            None (default): no budget, so that seeded runs repeat exactly (a budget makes the
            torques depend on the machine's speed); ``1.6e-3`` is 80 % of a 500 Hz period.
    """

    k1: float = 10.0
    k2: float = 30.0
    k_delta: float = 2.0
    cost: str = "inverse_inertia"
    torque_limits: tuple[float, ...] | None = None
    qp_solver: str = "daqp"
    joint_speed_limits: tuple[float, ...] | None = None
    speed_decay: float = 0.5
    sampled_data: bool = True
    infeasible_action: str = "relaxed"
    bound_centre: str = "nominal"
    online_window: int = 25
    online_stride: int = 2
    screen: bool = False
    screen_after_qp: bool = True
    time_budget_s: float | None = None

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> FilterConfig:
        """A config from plain values, as a YAML or JSON file gives them (RL Zoo's
        ``env_wrapper``, Hydra, a Ray Tune search space): numbers may be numeric strings
        (PyYAML reads ``1e-7`` as one), sequences lists, ``joint_speed_limits`` None or
        ``"none"``. Validated like the constructor.

        Raises:
            ValueError: naming the key, for an unknown key or a value of the wrong kind.
        """
        if not isinstance(values, Mapping):
            raise ValueError(f"a filter config must be a mapping, got {type(values).__name__}")
        known = {f.name: f for f in fields(cls)}
        removed = sorted(set(values) & set(REMOVED_KEYS))
        if removed:
            raise ValueError(
                "FilterConfig no longer has "
                + "; ".join(f"{k!r}: {REMOVED_KEYS[k]}" for k in removed)
            )
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(f"unknown FilterConfig keys {unknown}; known: {sorted(known)}")
        converted: dict[str, Any] = {}
        for key, value in values.items():
            default = getattr(cls(), key)
            try:
                converted[key] = _plain(key, value, default)
            except (TypeError, ValueError) as error:
                raise ValueError(f"FilterConfig.{key}: {error}") from error
        return cls(**converted)

    def __post_init__(self) -> None:
        for name in ("k1", "k2"):
            value = getattr(self, name)
            positive(f"FilterConfig.{name}", value)
        nonnegative("FilterConfig.k_delta", self.k_delta)
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(
                f"FilterConfig.qp_solver must be one of {QP_SOLVERS}, got {self.qp_solver!r}"
            )
        if self.infeasible_action not in INFEASIBLE_ACTIONS:
            raise ValueError(
                f"FilterConfig.infeasible_action must be one of {INFEASIBLE_ACTIONS}, "
                f"got {self.infeasible_action!r}"
            )
        if self.bound_centre not in BOUND_CENTRES:
            raise ValueError(
                f"FilterConfig.bound_centre must be one of {BOUND_CENTRES}, "
                f"got {self.bound_centre!r}"
            )
        for name, least in (("online_window", 0), ("online_stride", 1)):
            value = getattr(self, name)
            integral = isinstance(value, int | float | np.integer | np.floating) and not (
                isinstance(value, bool) or not np.isfinite(value) or int(value) != value
            )
            if not integral or value < least:
                raise ValueError(f"FilterConfig.{name} must be an integer >= {least}, got {value}")
            object.__setattr__(self, name, int(value))
        if self.time_budget_s is not None:
            budget = self.time_budget_s
            if isinstance(budget, bool) or not isinstance(budget, int | float | np.number):
                raise ValueError(
                    f"FilterConfig.time_budget_s must be a number or None, got {budget!r}"
                )
            if not budget > 0.0:  # NaN too
                raise ValueError(f"FilterConfig.time_budget_s must be > 0, got {budget}")
            object.__setattr__(self, "time_budget_s", float(budget))
        for name in ("screen", "screen_after_qp"):
            value = getattr(self, name)
            if not isinstance(value, bool | np.bool_):
                raise ValueError(f"FilterConfig.{name} must be a bool, got {value!r}")
            object.__setattr__(self, name, bool(value))
        if self.cost not in COST_METRICS:
            raise ValueError(f"FilterConfig.cost must be one of {COST_METRICS}, got {self.cost!r}")
        for name in ("torque_limits", "joint_speed_limits"):
            object.__setattr__(self, name, _per_joint(name, getattr(self, name)))
        if not isinstance(self.sampled_data, bool | np.bool_):
            raise ValueError(f"FilterConfig.sampled_data must be a bool, got {self.sampled_data!r}")
        if not (np.isfinite(self.speed_decay) and 0.0 < self.speed_decay <= 1.0):
            raise ValueError(f"FilterConfig.speed_decay must be in (0, 1], got {self.speed_decay}")


def _per_joint(name: str, values: Any) -> tuple[float, ...] | None:
    """``values`` (one number per joint, each finite and > 0) as a tuple; None stays None.

    Raises:
        ValueError: naming ``FilterConfig.<name>``, for anything else.
    """
    if values is None:
        return None
    array = np.asarray(values, dtype=np.float64)
    if not (array.ndim == 1 and array.size and np.all(np.isfinite(array)) and np.all(array > 0)):
        raise ValueError(
            f"FilterConfig.{name} must be None or finite numbers > 0 (one per joint), got {values}"
        )
    return tuple(float(v) for v in array)


def _plain(key: str, value: Any, default: Any) -> Any:
    """``value`` converted to the kind of the field's default (:meth:`FilterConfig.from_dict`)."""
    nullable = key in ("joint_speed_limits", "time_budget_s", "torque_limits")
    if nullable and (value is None or str(value).lower() in ("none", "null")):
        return None
    if isinstance(default, bool):
        if isinstance(value, bool | np.bool_):
            return bool(value)
        raise ValueError(f"expected true or false, got {value!r}")
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"expected a string, got {value!r}")
        return value
    if isinstance(default, int):
        number = _number(value)
        if number != int(number):
            raise ValueError(f"expected an integer, got {value!r}")
        return int(number)
    if isinstance(default, tuple) or key in ("joint_speed_limits", "torque_limits"):
        if isinstance(value, str | bytes) or not isinstance(value, list | tuple | np.ndarray):
            raise ValueError(f"expected a list of numbers, got {value!r}")
        return tuple(_number(v) for v in value)
    return _number(value)


def _number(value: Any) -> float:
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | str | np.number):
        raise ValueError(f"expected a number, got {value!r}")
    return float(value)
