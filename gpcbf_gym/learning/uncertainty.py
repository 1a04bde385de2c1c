"""Bounds on the model-error terms of a HOCBF row, from GPs, from the truth, or none.

For a barrier gradient row ``a = grad_b`` (1x6) the second-order condition contains ``a Da(x)`` and
``a Dm(x) u``. Every uncertainty source returns, per row, bounds of the form

    a Da  >=  drift_lower                  a Dm u  >=  m^T u - rho^T |u|      (rho >= 0)

* :class:`NominalUncertainty`: no error terms (``0, 0, 0``), the model-only filter;
* :class:`OracleUncertainty`: the true ``a Da`` and ``a Dm`` (``rho = 0``), a reference no real
  robot has;
* :class:`GPUncertainty`: paper eqs. 27-31 with ``k_delta`` standard deviations. With the drift GP
  ``mu_a, sig_a`` at ``x`` and the total GP ``mu_d, sig_d`` at ``z_j = [x, c_j e_j]``, ``c_j > 0``
  (for ``c_j < 0`` the ``k_delta`` terms swap sign, which gives the same ``m`` and ``rho`` with
  ``|c_j|`` in ``rho``):

      drift_lower = a mu_a - k_delta |a| sig_a
      Q_j = (a (mu_d(z_j) - mu_a) - k_delta |a| (sig_d(z_j) + sig_a)) / c_j
      R_j = (a (mu_d(z_j) - mu_a) + k_delta |a| (sig_d(z_j) + sig_a)) / c_j
      m = (Q + R) / 2,   rho = (R - Q) / 2

  so that ``sum_j min(Q_j u_j, R_j u_j) = m^T u - rho^T |u|`` (the sound, element-wise reading
  of the paper's ``min(Qu, Ru)``; NOTES section 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.learning.dataset import UncertaintyDataset
from gpcbf_gym.learning.gp import (
    STATE_SCALE,
    GPFitConfig,
    IndependentGP,
    checked_array,
    fit_gp,
    total_scales,
)
from gpcbf_gym.learning.model_file import (
    prefixed,
    read_model_file,
    stored_robot,
    write_model_file,
)
from gpcbf_gym.robot._validate import nonnegative
from gpcbf_gym.robot.model import RobotModel
from gpcbf_gym.robot.nominal import NominalModel, model_uncertainty
from gpcbf_gym.safety.bounds import RowBounds, UncertaintySource

QUERY_TORQUE_FRACTION = 0.1
"""Default query torques: ``c_j = 0.1 x torque limit`` when the data reach it (the excited preset
samples about 0.15 x limit around the policy's torque), else the sampled torque of largest
magnitude below that (see :func:`default_query_torques`)."""


class LearnedUncertainty(UncertaintySource, Protocol):
    """A learned source that can be saved and asked for its estimate of the model error."""

    k_delta: float

    def save(self, path: str | Path) -> None: ...

    def predict_error(
        self, X: NDArray[np.float64], U: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], ...]:
        """``mu_a, sd_a, mu_d, sd_d`` (n, 6): posterior mean and std of ``Da(x)`` and of
        ``Delta(x, u)`` at states ``X`` (n, 12) under torques ``U`` (n, 6) Nm."""
        ...


class NominalUncertainty:
    """The model-only filter: the nominal model is taken as exact."""

    mode = "nominal"

    def row_bounds(
        self, x: NDArray[np.float64], A: NDArray[np.float64], k_delta: float | None = None
    ) -> RowBounds:
        return RowBounds(np.zeros(len(A)), np.zeros_like(A), np.zeros_like(A))


class OracleUncertainty:
    """The true model error, from the true and nominal models (for reference only).

    Args:
        true_robot: the true rigid-body model (its inertias and payload).
        nominal: the controller's model.
        plant: the plant's joint damping ``d``, Coulomb friction ``f`` and armature ``a``
            (:class:`~gpcbf_gym.envs.plant.PlantConfig`; None: the rigid body alone). With one,
            the oracle's plant is ``(M + diag(a)) qdd = u - C qd - G - d qd - f sign(qd)``:
            the friction as its sliding value (zero at rest, where the real one holds up to
            ``f``); the actuator lag and the sensing it does not know.
    """

    mode = "oracle"

    def __init__(self, true_robot: RobotModel, nominal: NominalModel, plant: Any = None) -> None:
        self.true_robot = true_robot
        self.nominal = nominal
        n = true_robot.n_joints
        values = {
            name: np.zeros(n) if plant is None else plant.joint_values(name, n)
            for name in ("joint_damping", "coulomb_friction", "armature")
        }
        self._damping = values["joint_damping"]
        self._friction = values["coulomb_friction"]
        self._armature = values["armature"]
        self.knows_plant = bool(any(np.any(v > 0.0) for v in values.values()))
        """Whether the plant adds damping, friction or armature that the oracle accounts for."""

    def row_bounds(
        self, x: NDArray[np.float64], A: NDArray[np.float64], k_delta: float | None = None
    ) -> RowBounds:
        if not self.knows_plant:
            Da, Dm = model_uncertainty(self.true_robot, self.nominal, x)
            return RowBounds(A @ Da, A @ Dm, np.zeros_like(A))
        n = self.true_robot.n_joints
        q, qd = x[:n], x[n:]
        M_inv = np.linalg.inv(self.true_robot.mass_matrix(q) + np.diag(self._armature))
        torque = -self.true_robot.bias_forces(q, qd) - self._damping * qd
        torque = torque - self._friction * np.sign(qd)
        f0_low, g0_low = self.nominal.acceleration_terms(x)
        return RowBounds(A @ (M_inv @ torque - f0_low), A @ (M_inv - g0_low), np.zeros_like(A))


@dataclass
class GPUncertainty:
    """GP bounds on the drift and input-gain error (paper sections 4.2-4.3).

    Attributes:
        drift_gp: GP on ``x`` (12,) for ``Da`` (6,).
        total_gp: GP on ``z = [x, u]`` (18,) for ``Delta = Da + Dm u`` (6,).
        k_delta: number of standard deviations in the bounds (paper: ``k_delta``; default 2).
        query_torques: (n,) ``c_j != 0``, Nm; must lie inside the total GP's training torques.
        reference: predict through GPyTorch (the reference path, slow) instead of the cached
            exact posterior (the same numbers to 1e-8).
        robot: the name of the arm the GPs were fitted on (recorded in the model file).
    """

    drift_gp: IndependentGP
    total_gp: IndependentGP
    k_delta: float = 2.0
    query_torques: NDArray[np.float64] | None = None
    reference: bool = False
    robot: str = "ur3"
    mode: str = field(default="gp", init=False)

    def __post_init__(self) -> None:
        nonnegative("k_delta", self.k_delta)
        n = self.drift_gp.n_outputs
        self.n_joints = n
        if self.drift_gp.n_inputs != 2 * n or self.total_gp.n_inputs != 3 * n:
            raise ValueError(
                f"drift_gp must take {2 * n} inputs and total_gp {3 * n} (n = {n} joints), got "
                f"{self.drift_gp.n_inputs} and {self.total_gp.n_inputs}"
            )
        if self.query_torques is None:
            self.query_torques = QUERY_TORQUE_FRACTION * torque_limits_of(self.total_gp)
        c = np.asarray(self.query_torques, dtype=np.float64)
        if c.shape != (n,) or not np.all(np.isfinite(c)) or np.any(c == 0.0):
            raise ValueError(f"query_torques must be {n} finite, non-zero numbers, got {c}")
        low, high = self.training_torque_range()
        if np.any(c < low) or np.any(c > high):
            raise ValueError(
                f"query torques {c} Nm must lie inside the sampled torque range [{low}, {high}] Nm"
            )
        self.query_torques = c
        self._c = c
        self._queries = np.diag(c)

    def training_torque_range(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Smallest and largest training torque (6,) per joint of the total GP, Nm."""
        return torque_range(self.total_gp)

    def predictions(
        self, x: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """GP outputs at ``x``: ``mu_a, sig_a`` (6,) and ``mu_d, sig_d`` (6, 6), row j at z_j."""
        z = np.hstack([np.repeat(x[None, :], self.n_joints, axis=0), self._queries])
        if self.reference:
            mu_a, sig_a = self.drift_gp.predict_gpytorch(x[None, :])
            mu_d, sig_d = self.total_gp.predict_gpytorch(z)
        else:
            mu_a, sig_a = self.drift_gp.predict(x[None, :])
            mu_d, sig_d = self.total_gp.predict(z)
        return mu_a[0], sig_a[0], mu_d, sig_d

    def row_bounds(
        self, x: NDArray[np.float64], A: NDArray[np.float64], k_delta: float | None = None
    ) -> RowBounds:
        """Bounds for rows ``A`` (k, 6) at ``x`` (12,); ``k_delta`` overrides :attr:`k_delta`."""
        k = self.k_delta if k_delta is None else k_delta
        mu_a, sig_a, mu_d, sig_d = self.predictions(x)
        abs_A = np.abs(A)
        spread = k * abs_A @ sig_a
        drift_lower = A @ mu_a - spread
        c = self._c
        m = A @ (mu_d - mu_a).T / c  # (k, n): column j from z_j
        rho = k * abs_A @ (sig_d + sig_a).T / np.abs(c)
        return RowBounds(drift_lower, m, rho, sig_a=sig_a, sig_d=sig_d, drift_spread=spread)

    def predict_error(
        self, X: NDArray[np.float64], U: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], ...]:
        """See :class:`LearnedUncertainty`: the drift GP at ``x``, the total GP at ``[x, u]``."""
        mu_a, sd_a = self.drift_gp.predict(X)
        mu_d, sd_d = self.total_gp.predict(np.hstack([X, U]))
        return mu_a, sd_a, mu_d, sd_d

    def gain_interval(
        self, x: NDArray[np.float64], a: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``Q, R`` (6,) with ``Q_j <= (a Dm)_j <= R_j`` for one row ``a`` (6,)."""
        bounds = self.row_bounds(x, a[None, :])
        return bounds.m[0] - bounds.rho[0], bounds.m[0] + bounds.rho[0]

    # -- persistence ------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write weights, standardisation, hyperparameters and training subsets to one file
        (kind ``"interval"``, atomically; see :mod:`~gpcbf_gym.learning.model_file`)."""
        arrays: dict[str, Any] = {
            "query_torques": self.query_torques,
            "robot": np.array(self.robot),
        }
        for name, gp in (("drift", self.drift_gp), ("total", self.total_gp)):
            arrays.update({f"{name}/{key}": value for key, value in gp.state().items()})
        write_model_file(path, "interval", self.k_delta, arrays)

    @classmethod
    def load(cls, path: str | Path) -> GPUncertainty:
        """Read a file written by :meth:`save`.

        Raises:
            FileNotFoundError: no such file.
            ValueError: the file is truncated, corrupted, of another format, version or kind,
                or an array is invalid (the message names it).
        """
        kind, k_delta, arrays = read_model_file(path)
        if kind != "interval":
            raise ValueError(f"{path} holds an {kind!r} model: use load_uncertainty")
        try:
            gps = {}
            for name in ("drift", "total"):
                try:
                    gps[name] = IndependentGP.from_state(prefixed(arrays, name))
                except ValueError as error:
                    raise ValueError(f"{name} GP: {error}") from error
            n = gps["drift"].n_outputs
            query = checked_array("query_torques", arrays["query_torques"], (n,))
            robot = stored_robot(arrays.get("robot"))
            return cls(gps["drift"], gps["total"], k_delta, query, robot=robot)
        except (KeyError, RuntimeError, ValueError) as error:
            raise ValueError(f"{path} is incomplete or invalid: {error}") from error


def fit_uncertainty(
    dataset: UncertaintyDataset,
    config: GPFitConfig | None = None,
    k_delta: float = 2.0,
    query_torques: ArrayLike | None = None,
) -> GPUncertainty:
    """Fit the drift GP and the total GP on ``dataset`` and combine them."""
    if len(dataset) < 2 or len(dataset.total_x) < 2:
        raise ValueError(f"need at least 2 samples to fit, got {len(dataset)}")
    n = dataset.n_joints
    drift = fit_gp(dataset.drift_x, dataset.drift_r, np.full(2 * n, STATE_SCALE), config)
    total = fit_gp(dataset.total_z, dataset.total_r, total_scales(dataset.limits), config)
    c = default_query_torques(total) if query_torques is None else query_torques
    return GPUncertainty(
        drift, total, k_delta, np.asarray(c, dtype=np.float64), robot=dataset.robot
    )


def torque_range(total_gp: IndependentGP) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Smallest and largest training torque (6,) per joint of a total GP, Nm."""
    n = total_gp.n_outputs
    u = total_gp.model.train_inputs[0][0].detach().numpy()[:, 2 * n :]
    u = u * total_gp.input_scales[2 * n :]
    return u.min(axis=0), u.max(axis=0)


def torque_limits_of(total_gp: IndependentGP) -> NDArray[np.float64]:
    """(n,) the torque limits, Nm, a total GP was fitted for: its torque input scales are a
    quarter of them (:func:`~gpcbf_gym.learning.gp.total_scales`)."""
    return np.asarray(4.0 * total_gp.input_scales[2 * total_gp.n_outputs :])


def default_query_torques(total_gp: IndependentGP) -> NDArray[np.float64]:
    """``c_j``: the largest-magnitude torque inside the data's range, at most 0.1 x limit.

    Positive when the data reach ``+0.1 x limit``; otherwise the endpoint of the sampled range
    with the larger magnitude (capped). Raises ``ValueError`` when a joint's data hold only
    zero torque (its input gain cannot be learned).
    """
    low, high = torque_range(total_gp)
    cap = QUERY_TORQUE_FRACTION * torque_limits_of(total_gp)
    positive, negative = np.minimum(high, cap), np.maximum(low, -cap)
    c = np.where(positive >= -negative, positive, negative)
    if np.any(np.abs(c) < 1e-9):
        raise ValueError(f"the data hold no non-zero torque for some joint: range [{low}, {high}]")
    return np.asarray(c, dtype=np.float64)
