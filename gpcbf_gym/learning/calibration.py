"""Split-conformal calibration of the affine GP's variance scale.

Maximising the marginal likelihood on noise-free simulator data gives lengthscales at the cap
along every direction the data leave unexplored, and a posterior that is overconfident there:
along the default Track run the 2-sigma coverage is 0.94 for ``Da`` and 0.92 for ``Delta``
(``make demo``, ``uncertainty.coverage_on_gp``), and on ``make bench``'s held-out states it is
below 95 % at some N (README, "Calibrated variances"). No hyperparameter search fixes that from
the training data alone, because the training data are where the model is right.

Held-out samples ``(x_n, u_n, r_n)``, ``n = 1..m``, drawn as the filter's queries are, fix it
with a finite-sample guarantee. For output ``i`` the normalised errors

    z_ni = |r_ni - mu_i(x_n, u_n)| / sigma_i(x_n, u_n)

(``u = 0`` rows: ``Da``; others ``Delta``; ``mu``, ``sigma`` the GP's exact posterior) are
scores of split conformal prediction (Vovk et al. 2005; Angelopoulos and Bates 2021, normalised
residual scores): with ``q_i`` the ``ceil((m + 1) p)``-th smallest of the ``m`` scores, a new
query exchangeable with the held-out ones has ``z_i <= q_i`` with probability ``>= p``.

Scaling output ``i``'s kernel and noise variances by ``c_i = max(1, (q_i / k)^2)``
(:meth:`AffineGP.scaled`) leaves the mean unchanged and multiplies the posterior covariance by
``c_i`` exactly, so the filter's ``k sigma_i`` becomes ``max(k, q_i) sigma_i``: it covers with
probability ``>= p``. Only inflation (``c_i >= 1``): the calibrated posterior is never below the
fitted one, and every approximation sound against the exact posterior (``>=`` its variance)
stays sound against the calibrated one, since all read the same hyperparameters. ``Da`` and
``Delta`` are scored apart (drift and total samples) and the larger factor is taken, so that
each has the guarantee.

The guarantee is for queries distributed like the held-out samples; ``collect(...,
excitation=CALIBRATION_EXCITATION)`` samples the states a policy visits (unperturbed) under the
default excitation's torques. Measured residuals with sensor noise make the scores larger:
conservative. Samples along one episode are correlated in time, so exchangeability holds only
approximately (the episode, not the sample, is the independent unit): the coverages measured
on other episodes and scenarios (README) are the evidence, not the theorem alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.learning.affine_gp import AffineGP, checked_samples
from gpcbf_gym.learning.affine_uncertainty import AffineGPUncertainty
from gpcbf_gym.learning.dataset import UncertaintyDataset

_CHUNK = 500


@dataclass(frozen=True)
class Calibration:
    """What :func:`calibrate_affine` found.

    Attributes:
        scale: (6,) variance factors applied, ``c_i >= 1``.
        quantile: (2, 6) the conformal quantiles ``q_i`` of the normalised errors of ``Da``
            (the drift samples) and of ``Delta`` (the total samples).
        covered: (2, 6) fraction of those held-out samples with ``z_i <= k`` before.
        coverage: the target ``p``.
        k: the multiplier ``k`` (the model's ``k_delta``).
        samples: (drift, total) held-out samples.
    """

    scale: NDArray[np.float64]
    quantile: NDArray[np.float64]
    covered: NDArray[np.float64]
    coverage: float
    k: float
    samples: tuple[int, int]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "scale": self.scale.tolist(),
            "quantile_da": self.quantile[0].tolist(),
            "quantile_delta": self.quantile[1].tolist(),
            "covered_before_da": self.covered[0].tolist(),
            "covered_before_delta": self.covered[1].tolist(),
            "coverage": self.coverage,
            "k": self.k,
            "samples": list(self.samples),
        }


def normalised_errors(
    gp: AffineGP, x: ArrayLike, u: ArrayLike, r: ArrayLike
) -> NDArray[np.float64]:
    """(m, n) ``|r - mu(x, u)| / sigma(x, u)`` under ``gp``'s exact posterior (given its training
    data; GPyTorch's batched solve, :meth:`AffineGP.predict_gpytorch`) at states ``x`` (m, 2 n),
    torques ``u`` (m, n) Nm, residuals ``r`` (m, n) rad/s^2 of its ``n``-joint arm.

    Raises:
        ValueError: misshapen or non-finite samples, or samples of another number of joints.
    """
    x, u, r = checked_samples("normalised_errors", x, u, r)
    if u.shape[1] != gp.n_joints:
        raise ValueError(
            f"normalised_errors: the GP is of a {gp.n_joints}-joint arm, the samples of "
            f"{u.shape[1]} joints"
        )
    m = len(x)
    scores = np.empty((m, gp.n_joints))
    for start in range(0, m, _CHUNK):  # one batched exact solve per chunk
        part = slice(start, start + _CHUNK)
        mean, std = gp.predict_gpytorch(x[part], u[part])
        scores[part] = np.abs(r[part] - mean) / np.maximum(std, 1e-300)
    return scores


def conformal_scale(
    scores: ArrayLike, coverage: float = 0.95, k: float = 2.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(scale, quantile)`` (6,) each: the split-conformal quantile ``q_i`` of the scores
    (m, 6) at level ``coverage`` and ``c_i = max(1, (q_i / k)^2)`` (module docstring).

    Raises:
        ValueError: ``coverage`` outside (0, 1), ``k <= 0``, misshapen or non-finite scores, or
            too few of them for the level (``m >= coverage / (1 - coverage)``, 19 for 0.95).
    """
    scores = np.asarray(scores, dtype=np.float64)
    if not 0.0 < coverage < 1.0 or not (np.isfinite(k) and k > 0):
        raise ValueError(f"need 0 < coverage < 1 and k > 0, got {coverage}, {k}")
    if scores.ndim != 2 or scores.shape[1] < 1 or not np.all(np.isfinite(scores)):
        raise ValueError(f"scores must be finite, of shape (m, n), got {scores.shape}")
    m = len(scores)
    rank = math.ceil((m + 1) * coverage)
    if rank > m:
        raise ValueError(
            f"{m} held-out samples cannot certify coverage {coverage}: need at least "
            f"{math.ceil(coverage / (1 - coverage))}"
        )
    quantile = np.sort(scores, axis=0)[rank - 1]
    return np.maximum(1.0, (quantile / k) ** 2), quantile


def calibrate_affine(
    model: AffineGPUncertainty, held_out: UncertaintyDataset, coverage: float = 0.95
) -> tuple[AffineGPUncertainty, Calibration]:
    """``model`` with its GP's variances scaled so that ``k_delta`` sigma covers the error of
    every output on a fraction ``>= coverage`` of queries exchangeable with ``held_out``, for
    ``Da`` (scored on its drift samples) and for ``Delta`` (its total samples) each: the larger
    of the two factors per output. The same posterior kind.

    A calibrated model calibrated again on new held-out samples is calibrated for those (the
    factors multiply, :attr:`AffineGP.calibration`); on the same samples nothing changes.

    Raises:
        ValueError: as :func:`conformal_scale` (for either kind of sample).
    """
    k = model.k_delta
    drift = normalised_errors(
        model.gp, held_out.drift_x, np.zeros_like(held_out.drift_r), held_out.drift_r
    )
    total = normalised_errors(model.gp, held_out.total_x, held_out.total_u, held_out.total_r)
    (scale_da, q_da), (scale_delta, q_delta) = (
        conformal_scale(scores, coverage, k) for scores in (drift, total)
    )
    scale = np.maximum(scale_da, scale_delta)
    report = Calibration(
        scale=scale,
        quantile=np.stack([q_da, q_delta]),
        covered=np.stack([np.mean(drift <= k, axis=0), np.mean(total <= k, axis=0)]),
        coverage=float(coverage),
        k=k,
        samples=(len(drift), len(total)),
    )
    calibrated = AffineGPUncertainty(
        model.gp.scaled(scale), model.k_delta, approximation=model.approximation
    )
    return calibrated, report
