"""The exact posterior of the input-gain error: a GP with the affine dot-product compound kernel.

Per output ``i`` (the six joint accelerations) the model error is affine in the torque,

    Delta_i(x, u) = Da_i(x) + Dm_i(x) u = y^T f_i(x),     y = [1, u_1 / s_1, ..., u_6 / s_6]

with ``s`` a quarter of the torque limits and seven independent GPs ``f_ij`` on the state
(constant mean on ``f_i0`` only, ARD RBF kernels ``k_ij``), so the GP on ``(x, u)`` has the
kernel (Castaneda et al. 2021, "Pointwise feasibility of Gaussian process-based safety-critical
control under model uncertainty"; NOTES section 9)

    k_i((x, y), (x', y')) = sum_j y_j y'_j k_ij(x, x').

It is fitted on both kinds of samples at once (``u = 0``: ``Da``; ``u != 0``: ``Delta``) by the
exact marginal likelihood. The posterior of the seven coefficients at a state, given the
training data ``(x_a, y_a, r_a)``, ``A = K + sigma_i^2 I`` and ``c_ij = [y_aj k_ij(x, x_a)]_a``,
is Gaussian,

    mu_ij(x) = c_ij^T A^-1 (r - m_i),     S_i,jl(x) = delta_jl k_ij(x, x) - c_ij^T A^-1 c_il,

so ``Delta_i(x, u)`` has mean ``y^T mu_i`` (affine in ``u``) and variance ``y^T S_i y``
(quadratic in ``u``), one posterior for every torque: no finite difference over query torques.
:meth:`AffineGP.posterior` returns it in physical units (coefficients of ``[1, u]``, ``u`` in Nm).

Calibration (the issue's prototype was overconfident on held-out episodes when the noise sat at
its floor and the lengthscales grew to hundreds of scaled units, turning the posterior nearly
parametric): lengthscales are capped (``max_lengthscale``, scaled units: 1 rad, 1 rad/s) and the
noise has a floor (``noise_floor``, standardised variance) of the order of the simulator's
one-step acceleration error; ``1368ca3:benchmarks/gp_coverage.py`` reported coverage on held-out
states (docs/design-decisions.md).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from itertools import islice
from typing import TYPE_CHECKING, Any, NamedTuple

import gpytorch
import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from scipy.linalg.blas import dtrmm, dtrmv

from gpcbf_gym.learning.gp import (
    STATE_SCALE,
    checked_array,
    cholesky_factors,
    exact_settings,
    load_parameters,
    maximise_marginal_likelihood,
    model_arrays,
)
from gpcbf_gym.learning.kernel_values import KernelValues
from gpcbf_gym.learning.model_file import stored_robot
from gpcbf_gym.robot._validate import positive
from gpcbf_gym.robot.limits import N_JOINTS, TORQUE_LIMITS

if TYPE_CHECKING:
    from gpcbf_gym.learning.conditioning import ConditioningWindow

N_COEFFICIENTS = N_JOINTS + 1
"""The UR3's coefficients of ``y = [1, u / s]`` (7): the drift and one input gain per torque;
an arm of ``n`` joints has ``n + 1`` (:attr:`AffineGP.n_coefficients`)."""

TORQUE_SCALE_FRACTION = 0.25
"""``s = 0.25 u_max``: torques enter the kernel as ``u / s``, a quarter of the arm's limits."""

TORQUE_SCALES = TORQUE_SCALE_FRACTION * TORQUE_LIMITS
"""(6,) the UR3's ``s``, Nm; another arm's are a quarter of its torque limits
(:func:`fit_affine_gp`'s ``torque_limits``, recorded in the model)."""

SCREEN_SUBSET = 100
"""Training points (at most half of them) given which level 1 of
:meth:`AffineGP.screening_posterior` is the posterior: enough to be near the exact covariance
on trajectory data, few enough for a product of ~0.1 ms at N = 400 (the level's extra cost,
measured)."""

KEPT_STATES = 8
"""Recent states whose exact posterior mean, and whose level-1 covariance, the screen keeps to
bound a nearby state's from (:meth:`AffineGP.mean_bound`, :meth:`AffineGP.std_bound`; several:
filters sharing one GP)."""

GAIN_KERNELS = ("state", "pose")
"""``AffineGPFitConfig.gain_kernel``: the input-gain kernels on ``[q, qd]`` or on ``q``."""


def state_mask(pose_gain: bool, n_joints: int = N_JOINTS) -> NDArray[np.float64]:
    """(n + 1, 2 n) which state entries each coefficient's kernel sees (1) or ignores (0): all
    for every coefficient, or with ``pose_gain`` the joint speeds hidden from the ``n`` gains."""
    mask = np.ones((n_joints + 1, 2 * n_joints))
    if pose_gain:
        mask[1:, n_joints:] = 0.0
    return mask


@dataclass(frozen=True)
class AffineGPFitConfig:
    """How the affine-kernel GP is fitted.

    Attributes:
        n_max: at most this many training points for the posterior (a random subset of drift and
            total samples).
        n_hyper: the first this many of them fit the hyperparameters (the marginal likelihood's
            cost grows with the cube of the count; the posterior then conditions on all
            ``n_max`` with those hyperparameters).
        iterations: Adam steps on the negative exact marginal log likelihood.
        learning_rate: Adam step size.
        max_lengthscale: cap on every lengthscale, scaled units (> 0).
        noise_floor: lower bound on the noise variance, standardised units (> 0).
        seed: seeds the subset choice.
        gain_kernel: what the six input-gain coefficients' kernels see: ``"pose"`` (the
            default: ``q`` alone, since ``Dm(x) = M(q)^-1 - Mh(q)^-1`` does not depend on the
            joint speeds, so a known pose at new speeds is not new data) or ``"state"``
            (``[q, qd]``, like the drift's; the default before: on 30 random Track and 10 Reach
            scenarios the pose kernels corrected 1.02x / 1.05x the oracle's (median / worst)
            against 1.04x / 1.12x on Track, and kept a three-obstacle Reach out where the state
            kernels entered; ``benchmarks/random_scenarios.py``).
    """

    n_max: int = 400
    n_hyper: int = 200
    iterations: int = 100
    learning_rate: float = 0.1
    max_lengthscale: float = 2.0
    noise_floor: float = 1e-4
    seed: int = 0
    gain_kernel: str = "pose"

    def __post_init__(self) -> None:
        if self.gain_kernel not in GAIN_KERNELS:
            raise ValueError(
                f"AffineGPFitConfig.gain_kernel must be one of {GAIN_KERNELS}, "
                f"got {self.gain_kernel!r}"
            )
        if self.n_max < 2 or self.n_hyper < 2 or self.iterations < 0:
            raise ValueError(
                "AffineGPFitConfig needs n_max >= 2, n_hyper >= 2 and iterations >= 0, got "
                f"{self.n_max}, {self.n_hyper}, {self.iterations}"
            )
        for name in ("learning_rate", "max_lengthscale", "noise_floor"):
            value = getattr(self, name)
            positive(f"AffineGPFitConfig.{name}", value)


@dataclass(frozen=True)
class AffinePosterior:
    """The posterior of ``Delta_i(x, u) = beta_i^T [1, u]`` at one state (physical units).

    Attributes:
        mean: (6, 7) posterior mean of ``beta_i``: ``[Da_i rad/s^2, Dm_i1..6 rad/s^2 per Nm]``.
        cov: (6, 7, 7) posterior covariance of ``beta_i`` (outputs independent).
    """

    mean: NDArray[np.float64]
    cov: NDArray[np.float64]

    def row(self, a: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Mean (k, 7) and covariance (k, 7, 7) of ``a Delta = beta_a^T [1, u]`` for rows ``a``
        (k, 6): ``beta_a = sum_i a_i beta_i``, ``cov_a = sum_i a_i^2 cov_i``."""
        return a @ self.mean, np.einsum("ki,ijl->kjl", a**2, self.cov)


class AffineCompoundKernel(gpytorch.kernels.Kernel):
    """``k_i(z, z') = sum_j y_j y'_j k_ij(x, x')`` for ``z = [x (d), y (7)]``; batch ``[6]``.

    Args:
        n_state: ``d``, the state's dimension.
        batch_shape: ``[6]``, one kernel per output.
        max_lengthscale: upper bound of the lengthscale constraint.
        pose_gain: the gains' kernels see ``q`` only (:func:`state_mask`).
    """

    def __init__(
        self,
        n_state: int,
        batch_shape: torch.Size,
        max_lengthscale: float,
        pose_gain: bool = False,
    ) -> None:
        super().__init__(batch_shape=batch_shape)
        self.n_state = n_state
        self.pose_gain = pose_gain
        n_joints = n_state // 2
        self._mask = torch.as_tensor(state_mask(pose_gain, n_joints))[:, None, :]  # (7, 1, d)
        inner = torch.Size([*batch_shape, n_joints + 1])
        self.components = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.RBFKernel(
                ard_num_dims=n_state,
                batch_shape=inner,
                lengthscale_constraint=gpytorch.constraints.Interval(1e-2, max_lengthscale),
            ),
            batch_shape=inner,
        )

    @property
    def batch_shape(self) -> torch.Size:
        """``[6]``: the inner kernels' extra coefficient dimension is summed out."""
        return self._batch_shape

    @batch_shape.setter
    def batch_shape(self, value: torch.Size) -> None:
        self._batch_shape = value

    def forward(
        self, x1: torch.Tensor, x2: torch.Tensor, diag: bool = False, **params: Any
    ) -> torch.Tensor:
        d = self.n_state
        # states (..., 7, n, d) (each coefficient's visible part) against its kernel; y (..., 7, n)
        mask = self._mask.to(x1.dtype)
        s1, y1 = x1[..., :d].unsqueeze(-3) * mask, x1[..., d:].transpose(-1, -2)
        s2, y2 = x2[..., :d].unsqueeze(-3) * mask, x2[..., d:].transpose(-1, -2)
        if diag:
            K = self.components(s1, s2, diag=True)  # (..., 7, n)
            return (K * y1 * y2).sum(-2)
        K = self.components(s1, s2).to_dense()  # (..., 7, n, m)
        return (K * y1.unsqueeze(-1) * y2.unsqueeze(-2)).sum(-3)


class BatchAffineGP(gpytorch.models.ExactGP):
    """Canonical ``ExactGP`` with the affine compound kernel, ``batch_shape = [6]``.

    Args:
        train_x: (6, N, 19) ``[x / state scales, 1, u / s]``, the same for every output.
        train_y: (6, N) standardised residuals.
        likelihood: ``GaussianLikelihood(batch_shape=[6])``.
        max_lengthscale: lengthscale cap, scaled units.
    """

    def __init__(
        self,
        train_x: torch.Tensor,
        train_y: torch.Tensor,
        likelihood: gpytorch.likelihoods.GaussianLikelihood,
        max_lengthscale: float,
        pose_gain: bool = False,
    ) -> None:
        super().__init__(train_x, train_y, likelihood)
        batch = torch.Size([train_y.shape[0]])
        self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
        n_state = 2 * (train_x.shape[-1] - 1) // 3  # [x (2 n), 1, u / s (n)]
        self.covar_module = AffineCompoundKernel(n_state, batch, max_lengthscale, pose_gain)

    def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        # the constant mean belongs to the drift coefficient (y_0 = 1 everywhere)
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


def affine_inputs(
    x: ArrayLike, u: ArrayLike, torque_scales: ArrayLike | None = None
) -> NDArray[np.float64]:
    """(m, 3 n + 1) kernel inputs ``[x / state scales, 1, u / s]`` for states (m, 2 n) and
    torques (m, n) Nm; ``torque_scales`` ``s`` (n,) Nm (None: the UR3's :data:`TORQUE_SCALES`)."""
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    u = np.atleast_2d(np.asarray(u, dtype=np.float64))
    s = TORQUE_SCALES if torque_scales is None else np.asarray(torque_scales, dtype=np.float64)
    return np.hstack([x / STATE_SCALE, np.ones((len(x), 1)), u / s])


class AffineGP:
    """A fitted affine-kernel GP with a cached exact posterior (see the module docstring).

    Build with :func:`fit_affine_gp` or :meth:`from_state`.

    Args:
        model: the GPyTorch model (inputs from :func:`affine_inputs`, standardised targets).
        target_mean, target_std: (6,) standardisation of the residuals (std > 0).
        max_lengthscale: the cap the model was built with.
        calibration: (6,) the factors output ``i``'s variances were scaled by after the fit
            (:meth:`scaled`, :mod:`gpcbf_gym.learning.calibration`); ones for none (a record:
            the model's hyperparameters already include them).
        torque_scales: (n,) ``s``, Nm, the torques were divided by in the kernel inputs (None:
            the UR3's, :data:`TORQUE_SCALES`, for a 6-joint model only).
        robot: the name of the arm the data are of (a model file records it, and the safety
            filter refuses an env of another arm).

    Shapes below are the UR3's (``n = 6`` joints: 7 coefficients, 12 state entries, 42
    coefficient kernels); an arm of ``n`` joints has ``n + 1``, ``2 n`` and ``n (n + 1)``.

    Raises:
        ValueError: naming the field, for a misshapen, non-finite or non-positive array, or a
            kernel matrix that is not positive definite.
    """

    def __init__(
        self,
        model: BatchAffineGP,
        target_mean: ArrayLike,
        target_std: ArrayLike,
        max_lengthscale: float,
        calibration: ArrayLike | None = None,
        torque_scales: ArrayLike | None = None,
        robot: str = "ur3",
    ) -> None:
        if not (isinstance(robot, str) and robot):
            raise ValueError(f"robot must be an arm's name, got {robot!r}")
        self.robot = robot
        """The arm the GP was fitted on (its :attr:`~gpcbf_gym.robot.RobotSpec.name`)."""
        self.model = model.eval()
        self.likelihood = model.likelihood.eval()
        n = int(model.train_targets.shape[0])
        self.n_joints = n
        """``n``: the arm's joints (outputs, torques)."""
        self.n_coefficients = n + 1
        """``n + 1``: the drift and one input gain per torque."""
        self.target_mean = checked_array("target_mean", target_mean, (n,))
        self.target_std = checked_array("target_std", target_std, (n,), positive=True)
        self.max_lengthscale = float(max_lengthscale)
        self.calibration = checked_array(
            "calibration", np.ones(n) if calibration is None else calibration, (n,), positive=True
        )
        if torque_scales is None and n != N_JOINTS:
            raise ValueError(f"a {n}-joint AffineGP needs its torque_scales (the UR3's are for 6)")
        self.torque_scales = checked_array(
            "torque_scales",
            TORQUE_SCALES if torque_scales is None else torque_scales,
            (n,),
            positive=True,
        )
        """(n,) ``s``, Nm: torques enter the kernel as ``u / s``."""
        """(6,) variance factors applied after the fit (ones: none)."""
        self.pose_gain = bool(model.covar_module.pose_gain)
        """Whether the input-gain kernels see ``q`` only (``AffineGPFitConfig.gain_kernel``)."""
        self._mask = state_mask(self.pose_gain, n)  # (7, 12)
        scale = np.concatenate([[1.0], 1.0 / self.torque_scales])  # y = T [1, u]
        self._coordinate_scale = scale  # (7,)
        self._mean_scale = self.target_std[:, None] * scale[None, :]  # (6, 7): to physical
        self._target_var = self.target_std**2
        self._cov_scale = self._target_var[:, None, None] * np.outer(scale, scale)[None]
        self._variance_scale = self._target_var[:, None] * (scale**2)[None, :]  # (6, 7)
        self._cache_posterior()
        self._prior_std = np.sqrt(self._outputscale * self._variance_scale)

    @property
    def n_train(self) -> int:
        """Number of training points ``N``."""
        return int(self.model.train_inputs[0].shape[-2])

    def hyperparameters(self) -> dict[str, NDArray[np.float64]]:
        """Lengthscales (6, 7, 12), outputscales (6, 7), noise (6,), mean (6,)."""
        comp = self.model.covar_module.components
        n, n_coefficients = self.n_joints, self.n_coefficients
        return {
            "lengthscale": comp.base_kernel.lengthscale.detach()
            .numpy()
            .reshape(n, n_coefficients, -1),
            "outputscale": comp.outputscale.detach().numpy().reshape(n, n_coefficients),
            "noise": self.likelihood.noise.detach().numpy().reshape(n),
            "mean": self.model.mean_module.constant.detach().numpy().reshape(n),
        }

    def _cache_posterior(self) -> None:
        h = self.hyperparameters()
        n, n_coefficients = self.n_joints, self.n_coefficients
        Z = checked_array("train_x", self.model.train_inputs[0][0].detach().numpy())
        R = checked_array("train_y", self.model.train_targets.detach().numpy(), (n, len(Z)))
        checked_array("lengthscale", h["lengthscale"], positive=True)
        for name in ("outputscale", "noise"):
            checked_array(name, h[name], positive=True)
        d = Z.shape[1] - n_coefficients
        # the points without a torque first (stable): a query's gain columns of C are then
        # zero on a leading block, so their features are a trailing block's (query_features)
        self._order = np.argsort(np.any(Z[:, d + 1 :] != 0.0, axis=1), kind="stable")
        Z, R = Z[self._order], R[:, self._order]
        self._states = np.ascontiguousarray(Z[:, :d])  # (N, 12) scaled
        self._lengthscale, self._outputscale, self._mean, self._noise = (
            h["lengthscale"],
            h["outputscale"],
            h["mean"],
            h["noise"],
        )
        visible = Z[None, None, :, :d] * self._mask[None, :, None, :]
        self._Xn = visible / self._lengthscale[:, :, None, :]  # (6, 7, N, d)
        self._Xn_sq = (self._Xn**2).sum(-1)  # (6, 7, N)
        self._Y = Z[:, d:].T  # (7, N)
        self._inv_lengthscale_sq = (self._mask[None] / self._lengthscale**2).reshape(-1, d)
        log_scale = np.log(self._outputscale).reshape(-1)  # (42,)
        centre = self._states.mean(axis=0)
        everywhere = [(slice(None), self._states)]
        self._kernels = KernelValues(self._inv_lengthscale_sq, log_scale, everywhere, centre)
        # A gain coefficient's kernel enters only times the training point's y_j = u_j / s_j:
        # at drift samples (u = 0) it is never needed. A query computes the six drift kernels
        # at all N points and the 36 gain kernels at the T points with a torque (half, on the
        # collected data): the step's kernel values (kernels_at) in 6 N + 36 T exponentials.
        self._gain_points = np.flatnonzero(np.any(self._Y[1:] != 0.0, axis=0))  # (T,)
        drift = np.arange(n) * n_coefficients  # rows of the 42 (output-major)
        order = np.concatenate([drift, np.setdiff1d(np.arange(len(log_scale)), drift)])
        self._step_kernels = KernelValues(
            self._inv_lengthscale_sq[order],
            log_scale[order],
            [
                (slice(0, n), self._states),
                (slice(n, None), self._states[self._gain_points]),
            ],
            centre,
        )
        self._prior_cov = np.einsum("ij,jl->ijl", self._outputscale, np.eye(n_coefficients))
        compound = np.empty((n, len(Z), len(Z)))  # sum_j y_j y'_j k_ij
        for i in range(n):  # one output at a time: (6, 7, N, N) is 5 GB at N = 4000
            Xn, Xn_sq = self._Xn[i], self._Xn_sq[i]
            sq = Xn_sq[:, :, None] + Xn_sq[:, None, :] - 2.0 * Xn @ Xn.swapaxes(-1, -2)
            K = self._outputscale[i, :, None, None] * np.exp(-0.5 * np.maximum(sq, 0.0))
            compound[i] = np.einsum("jab,ja,jb->ab", K, self._Y, self._Y)
        del sq, K
        _, self._L_inv = cholesky_factors(compound, h["noise"])
        m = min(SCREEN_SUBSET, len(Z) // 2)
        self._subset = np.stack(
            [_greedy_subset(A, s2, m) for A, s2 in zip(compound, self._noise, strict=True)]
        )  # (6, m)
        picked = np.take_along_axis(
            np.take_along_axis(compound, self._subset[:, :, None], axis=1),
            self._subset[:, None, :],
            axis=2,
        )
        self._subset_L_inv = cholesky_factors(picked, h["noise"])[1] if m else picked  # (6, m, m)
        centred = R - self._mean[:, None]
        whitened = np.einsum("iab,ib->ia", self._L_inv, centred)  # L^-1 (r - m)
        self._alpha = np.einsum("iba,ib->ia", self._L_inv, whitened)  # A^-1 (r - m)
        # the RKHS norm of output i's posterior mean minus its prior mean, sum_a alpha_ia
        # k_i(., z_a) in the compound kernel's space: sqrt(alpha^T K alpha) (mean_bound)
        norm_sq = np.einsum("ia,ia->i", self._alpha, (compound @ self._alpha[:, :, None])[..., 0])
        # the bounds from kept states, physical units (Delta's): ||g_i|| times target_std_i;
        # -2 s_ij and -1/2 l^-2 so that expm1 of one product gives minus the distances' gaps
        self._mean_norm = self.target_std * np.sqrt(np.maximum(norm_sq, 0.0))  # (6,)
        self._minus_two_outputscale = -2.0 * self._outputscale  # (6, 7)
        self._minus_half_inv_lengthscale_sq_t = -0.5 * self._inv_lengthscale_sq.T  # (12, 42)
        # both rings' states in one array, so one kernel-distance product serves both bounds
        self._kept_states = np.zeros((2 * KEPT_STATES, 2 * n))
        # physical outputs, standardised inputs: Delta_i = mean_i^T [1, u / s], y^T S_i y
        self._kept_means = _KeptStates((n, n_coefficients), self._kept_states, 0)
        self._kept_covariances = _KeptStates(
            (n, n_coefficients, n_coefficients), self._kept_states, KEPT_STATES
        )
        # the mean given the training data as 6 N + 36 T products of kernel values with y_aj
        # alpha_ia (the drift's, then the gains' at the points with a torque)
        gains = self._gain_points
        self._alpha_drift = (self._alpha * self._Y[0])[:, :, None]  # (6, N, 1)
        alpha_gain = self._alpha[:, None, gains] * self._Y[None, 1:, gains]  # (6, 6, T)
        self._alpha_gain = alpha_gain.reshape(n * n, len(gains), 1)
        # the subset's kernel values as two takes from a query's blocks, and their y_aj
        # (a gain kernel at a subset point without a torque reads any value: its y_aj is 0)
        position = np.zeros(len(Z), dtype=np.intp)  # training point -> its index among gains
        position[gains] = np.arange(len(gains))
        outputs = np.arange(n)[:, None]
        self._subset_drift = outputs * len(Z) + self._subset  # (6, m) into (6, N)
        self._subset_gain = (outputs[:, :, None] * n + np.arange(n)[:, None]) * len(
            gains
        ) + position[self._subset][:, None, :]  # (6, 6, m) into (36, T)
        self._subset_Y = self._Y[:, self._subset].transpose(1, 0, 2)  # (6, 7, m)
        self._rows: dict[bytes, _QueryRows] = {}  # state bytes -> its rows
        self._capacity = 1  # the last state, and the last prefetch's

    # -- the cached factors, read by a ConditioningWindow ------------------------------------
    @property
    def state_mask(self) -> NDArray[np.float64]:
        """(7, 12) which state entries each coefficient's kernel sees (:func:`state_mask`)."""
        return self._mask

    @property
    def inverse_lengthscales_sq(self) -> NDArray[np.float64]:
        """(42, 12) ``mask / lengthscale^2`` of the 42 coefficient kernels (output-major): a
        state change ``d`` (scaled) moves kernel ``k`` by ``sqrt(row_k . d^2)`` lengthscales."""
        return self._inv_lengthscale_sq

    @property
    def training_states(self) -> NDArray[np.float64]:
        """(N, 12) the training states in scaled units (divided by the state scales), in the
        order the GP holds them (:attr:`training_order`), as every per-point array here."""
        return self._states

    @property
    def training_order(self) -> NDArray[np.intp]:
        """(N,) the stored training data's row (``state()["train_x"]``) of each training
        point as the GP holds them: those without a torque (the drift samples) first, each
        kind in the stored order (the posterior does not depend on the order)."""
        return self._order

    @property
    def L_inv(self) -> NDArray[np.float64]:
        """(6, N, N) ``L^-1`` of ``K + s^2 I`` per output (standardised units)."""
        return self._L_inv

    version = 0
    """The exact posterior's feature space never changes (a :class:`~gpcbf_gym.learning.
    conditioning.RowSource`)."""

    @property
    def n_features(self) -> int:
        """``N``: the exact rows ``V = L^-1 C^T`` have one feature per training point."""
        return self.n_train

    def features(self, c: NDArray[np.float64]) -> NDArray[np.float64]:
        """``L^-1 c`` (6, N, n) for training-covariance columns ``c`` (6, N, n).

        One triangular product per output (BLAS ``dtrmm``): it reads only the triangle of
        ``L^-1``, half the bytes of a full product (equal to it to rounding). For few columns
        it is slow for its bytes (seven columns took 10 times one ``dtrmv`` with the matrix
        warm in the cache): a query's own rows use :meth:`query_features`."""
        out = np.empty((self.n_joints, self.n_train, c.shape[2]))
        for i, L_inv in enumerate(self._L_inv):
            # L_inv.T is a Fortran-ordered view of the upper triangle U = L^-T: U^T c = L^-1 c
            out[i] = dtrmm(1.0, L_inv.T, np.asfortranarray(c[i]), side=0, lower=0, trans_a=1)
        return out

    def query_features(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        """``V = L^-1 C^T`` (6, N, 7) of a query's covariances ``C`` (6, 7, N) (zero in the
        gain columns at the points without a torque, as :meth:`query_covariances` makes them).
        The training points are held with those without a torque first
        (:attr:`training_order`), so the six gain columns are zero on a leading block and
        their features are the trailing ``T x T`` block of ``L^-1`` times theirs; the drift
        column is one triangular matrix-vector product per output (BLAS ``dtrmv``; ``dtrmm``
        with seven columns is slow for so few). Half of :meth:`features`' time on the recorded
        data (``N`` = 400, ``T`` = 211; ``1368ca3:benchmarks/bench_features.py``), equal to it to
        rounding."""
        gains = len(self._gain_points)
        if gains == self.n_train:  # no leading block to skip
            return self.features(C.transpose(0, 2, 1))
        first = self.n_train - gains
        out = np.empty((self.n_joints, self.n_train, self.n_coefficients))
        for i, L_inv in enumerate(self._L_inv):
            out[i, :, 0] = dtrmv(L_inv.T, C[i, 0], lower=0, trans=1)
        out[:, :first, 1:] = 0.0
        trailing = self._L_inv[:, first:, first:]  # (6, T, T), lower triangular
        out[:, first:, 1:] = trailing @ C[:, 1:, first:].transpose(0, 2, 1)
        return out

    @property
    def alpha(self) -> NDArray[np.float64]:
        """(6, N) ``(K + s^2 I)^-1 (r - m)`` per output."""
        return self._alpha

    @property
    def prior_mean(self) -> NDArray[np.float64]:
        """(6,) the constant prior mean of the drift coefficient (standardised)."""
        return self._mean

    @property
    def noise(self) -> NDArray[np.float64]:
        """(6,) the fitted noise variance per output (standardised)."""
        return self._noise

    @property
    def outputscale(self) -> NDArray[np.float64]:
        """(6, 7) the coefficient kernels' output scales."""
        return self._outputscale

    @property
    def training_coordinates(self) -> NDArray[np.float64]:
        """(7, N) ``y = [1, u / s]`` of the training points (:attr:`training_order`)."""
        return self._Y

    def normalised_query(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """(6, 7, 1, 12) state ``x`` (12,) scaled and divided by every coefficient's
        lengthscales."""
        return self.normalised_query_many(x[None])

    def normalised_query_many(self, X: NDArray[np.float64]) -> NDArray[np.float64]:
        """(6, 7, n, 12) :meth:`normalised_query` of states ``X`` (n, 12) (finite; not
        checked)."""
        scaled = (X / STATE_SCALE)[None, None, :, :] * self._mask[None, :, None, :]
        return np.asarray(scaled / self._lengthscale[:, :, None, :])

    def kernel_coordinates(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """(7,) ``y = [1, u / s]`` of a torque ``u`` (6,) Nm."""
        return np.concatenate([[1.0], u / self.torque_scales])

    def kernel_rows(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """At state ``x`` (12,): the normalised query ``Q`` (6, 7, 1, 12) and the coefficients'
        covariances with the training targets ``C`` (6, 7, N) (``c_ij``): the ``O(N)`` part of
        :meth:`training_rows`, enough for the exact mean (cached with it).

        Raises:
            ValueError: if ``x`` is not 12 finite numbers.
        """
        entry = self._entry(x)
        return entry.query(self), entry.covariances(self)

    def training_rows(
        self, x: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """At state ``x`` (12,): the normalised query ``Q`` (6, 7, 1, 12), the coefficients'
        covariances with the training targets ``C`` (6, 7, N) (``c_ij``) and ``V = L^-1 C^T``
        (6, N, 7); cached for the last state (a window's new sample is usually the state the
        filter has just asked about, so adding it costs no kernel row and no ``N^2`` product).
        The cache holds the last state and whatever :meth:`prefetch_rows` computed since.

        Raises:
            ValueError: if ``x`` is not 12 finite numbers.
        """
        entry = self._entry(x)
        if entry.rows is None:
            C = entry.covariances(self)
            if entry.V is None:
                entry.V = self.query_features(C)  # (6, N, 7)
            entry.rows = (entry.query(self), C, entry.V)
        return entry.rows

    def compound_row(self, x: ArrayLike, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``K_i(X, (x, y)) = sum_j y_j c_ij`` (6, N): the compound kernel between the training
        points and the point of state ``x`` (12,) with kernel coordinates ``y`` (7,)
        (:meth:`kernel_coordinates`), from the state's cached kernel values (``C`` is not formed
        for it).

        Raises:
            ValueError: if ``x`` is not 12 finite numbers.
        """
        return self._entry_row(self._entry(x), y)

    def cached_compound_row(
        self, x: ArrayLike, y: NDArray[np.float64]
    ) -> NDArray[np.float64] | None:
        """:meth:`compound_row` if the kernel values at ``x`` are cached (a query at ``x``
        computed them), else None: no kernel value is computed."""
        entry = self._rows.get(np.asarray(x, dtype=np.float64).tobytes())
        if entry is None or (entry.C is None and entry.K is None):
            return None
        return self._entry_row(entry, y)

    def _entry_row(self, entry: _QueryRows, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`compound_row` from a state's cache entry: from its ``C`` if formed, else
        from its kernel values."""
        if entry.C is not None:
            return np.einsum("ijn,j->in", entry.C, y)
        return self._compound(entry.kernels(self), y)

    def compound_rows(self, X: NDArray[np.float64], Y: NDArray[np.float64]) -> NDArray[np.float64]:
        """(6, N, n) :meth:`compound_row` of states ``X`` (n, 12) with kernel coordinates ``Y``
        (n, 7) (finite; not checked), computed without the cache (neither read nor filled)."""
        rows = [self._compound(self.kernels_at(x), y) for x, y in zip(X, Y, strict=True)]
        return np.stack(rows, axis=-1) if rows else np.zeros((self.n_joints, self.n_train, 0))

    def _compound(self, K: _Kernels, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``sum_j y_j c_ij`` (6, N) from a state's kernel values (``C`` not formed)."""
        row = K.drift * (y[0] * self._Y[0])
        gains = self._gain_points
        Ky = K.gain.reshape(self.n_joints, self.n_joints, len(gains))
        row[:, gains] += np.einsum("ijt,jt->it", Ky, self._Y[1:, gains] * y[1:, None])
        return row

    def cached_features(self, x: ArrayLike) -> NDArray[np.float64] | None:
        """``V`` (6, N, 7) of :meth:`training_rows` if it is cached for ``x``, else None."""
        rows = self._rows.get(np.asarray(x, dtype=np.float64).tobytes())
        return None if rows is None else rows.V

    def _entry(self, x: ArrayLike) -> _QueryRows:
        """The cache entry of state ``x``: made with the kernel values alone, the rest computed
        when asked for."""
        x = checked_array("x", x, (2 * self.n_joints,))
        key = x.tobytes()
        rows = self._rows.get(key)
        if rows is None:
            rows = _QueryRows(x, self.kernels_at(x))
            self._remember(key, rows, self._capacity)
        return rows

    def query_kernels(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``K`` (6, 7, N), ``k_ij(x, X)`` for one state ``x`` (12,) (finite; not checked or
        cached: :meth:`kernel_rows` is): the 42 kernels' exponents as one product, clipped
        at ``-600`` where they could be that low (:class:`~gpcbf_gym.learning.kernel_values.
        KernelValues`). Equal to the kernel's own to rounding."""
        shape = (self.n_joints, self.n_coefficients, -1)
        return self._kernels.values(x / STATE_SCALE)[0].reshape(shape)

    def kernels_at(self, x: NDArray[np.float64]) -> _Kernels:
        """The kernel values that the rows at state ``x`` (12,) need (finite; not checked or
        cached): the six drift kernels at the N training points and the 36 gain kernels at the
        T points with a torque (:attr:`gain_points`); a gain kernel's value at a drift sample
        only ever enters times its ``y_aj = 0``."""
        return _Kernels(*self._step_kernels.values(x / STATE_SCALE))

    @property
    def gain_points(self) -> NDArray[np.intp]:
        """(T,) the training points with a torque (``u != 0``: the total samples), where the
        input-gain coefficients' covariances with the data are not zero: the last ``T`` of
        :attr:`training_order`."""
        return self._gain_points

    def query_covariances(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``C`` (6, 7, N), ``c_ij = y_j k_ij(x, X)`` for one state ``x`` (12,) (finite; not
        checked or cached: :meth:`kernel_rows` is): the kernel values times the training
        points' coordinates."""
        return self._covariances(self.kernels_at(x))

    def _covariances(self, K: _Kernels) -> NDArray[np.float64]:
        """``C`` (6, 7, N) from a query's kernel values (zero where ``y_aj = 0``)."""
        C = np.zeros((self.n_joints, self.n_coefficients, self.n_train))
        np.multiply(K.drift, self._Y[0], out=C[:, 0])
        gains = self._gain_points
        shape = (self.n_joints, self.n_joints, len(gains))
        C[:, 1:, gains] = K.gain.reshape(shape) * self._Y[1:, gains]
        return C

    def prefetch_rows(self, states: ArrayLike) -> None:
        """Compute :meth:`training_rows` for every state of ``states`` (n, 12) at once (one
        ``L^-1`` product for all: the matrix is read once instead of ``n`` times) and cache them
        until the next call, so that filters asking about these states next (one per env of a
        vector env sharing this GP) find them. Equal to the one-state path to rounding.

        Raises:
            ValueError: if a state is not 12 finite numbers.
        """
        X = checked_array("states", states)
        if X.ndim != 2 or X.shape[1] != 2 * self.n_joints:
            raise ValueError(f"states must have shape (n, 12), got {X.shape}")
        self._rows = {}
        self._capacity = len(X) + 1  # a state asked about besides them keeps them
        if len(X) == 0:
            return
        Cs = [self.query_covariances(x) for x in X]  # O(N) each; the product is shared
        n, N = len(X), self.n_train
        outputs, coefficients = self.n_joints, self.n_coefficients
        stacked = np.stack(Cs, axis=1).reshape(outputs, n * coefficients, N)
        V = self.features(stacked.transpose(0, 2, 1)).reshape(outputs, N, n, coefficients)
        for k, (x, C_k) in enumerate(zip(X, Cs, strict=True)):
            rows = _QueryRows(x, None, C_k, np.ascontiguousarray(V[:, :, k, :]))
            self._remember(x.tobytes(), rows, self._capacity)

    def _remember(self, key: bytes, rows: _QueryRows, limit: int) -> None:
        """Cache ``rows`` for state ``key``, keeping at most ``limit`` (oldest out first)."""
        while len(self._rows) >= limit:
            self._rows.pop(next(iter(self._rows)))
        self._rows[key] = rows

    def reset(self) -> None:
        """Nothing to forget: the exact posterior depends on the state alone (the
        :class:`~gpcbf_gym.learning.affine_uncertainty.AffinePosteriorModel` protocol)."""

    def posterior(self, x: ArrayLike, window: ConditioningWindow | None = None) -> AffinePosterior:
        """The exact posterior of ``beta_i`` at state ``x`` (12,), physical units: given the
        training data, and the samples of ``window`` too if one is given.

        Raises:
            ValueError: if ``x`` is not 12 finite numbers, or ``window`` belongs to another GP.
        """
        return self.posterior_from_rows(*self.training_rows(x), window)

    def posterior_from_rows(
        self,
        Q: NDArray[np.float64],
        C: NDArray[np.float64],
        V: NDArray[np.float64],
        window: ConditioningWindow | None = None,
    ) -> AffinePosterior:
        """The posterior from a query's rows (:meth:`training_rows`, or a sound approximation's
        with ``V^T V`` in place of ``C A^-1 C^T``): the mean ``C A^-1 (r - m)`` exact, the
        covariance ``P - V^T V``, the window conditioned on if given, in physical units.

        Raises:
            ValueError: if ``window`` belongs to another GP.
        """
        mean = np.einsum("ijn,in->ij", C, self._alpha)
        mean[:, 0] += self._mean
        cov = self._prior_cov - V.transpose(0, 2, 1) @ V
        if window is not None:
            if window.gp is not self:
                raise ValueError("the conditioning window belongs to another GP")
            window.correct(Q, V, mean, cov)
        return self._physical(mean, cov)

    @property
    def screening_levels(self) -> int:
        """How many levels :meth:`screening_posterior` has: 2 (the prior's covariance, the
        subset's), 1 if the training data are too few for a subset (``N < 2``)."""
        return 2 if self._subset.shape[1] > 0 else 1

    @property
    def screening_subset(self) -> NDArray[np.intp]:
        """(6, m) per output, the training points whose posterior is level 1 of
        :meth:`screening_posterior`: ``m = min(SCREEN_SUBSET, N // 2)`` chosen greedily, each
        the point with the largest variance left given those before (pivoted Cholesky of
        ``K + s^2 I``), as rows of the stored training data (``state()["train_x"]``)."""
        return self._order[self._subset]

    def screening_posterior(self, x: ArrayLike, level: int = 0) -> AffinePosterior:
        """At state ``x`` (12,): the exact posterior mean given the training data, with a
        covariance never below that posterior's (``P - V^T V``), from the ``O(N)`` kernel rows
        and no ``N^2`` product: level 0 the prior's ``P``; level 1 the covariance given the
        :attr:`screening_subset` S alone, ``P - C_S A_S^-1 C_S^T`` (conditioning on more data
        only shrinks a Gaussian's covariance, so it lies between the two; an ``m^2``
        product). A torque that meets rows built from it meets the chance constraint of the
        posterior given the training data (a proper posterior, given part of what a
        window-conditioned filter has seen): the filter's screen (``FilterConfig.screen``),
        which reads only what :meth:`screening_moments` returns of it.

        Raises:
            ValueError: if ``x`` is not 12 finite numbers or ``level`` is not a level.
        """
        self._check_level(level)
        entry = self._entry(x)
        mean = entry.mean(self).copy()
        if level == 0:
            return self._physical(mean, self._prior_cov.copy())
        V_S = self._subset_features(entry)  # (6, m, 7)
        return self._physical(mean, self._prior_cov - V_S.transpose(0, 2, 1) @ V_S)

    def screening_moments(
        self, x: ArrayLike, u: ArrayLike, level: int = 0, coefficients: bool = True
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
        """What the screen needs of :meth:`screening_posterior` at state ``x`` (12,) and torque
        ``u`` (6,) Nm, without its (6, 7, 7) covariances: the mean (6, 7) of ``beta_i``, the
        variance (6,) of ``Delta_i(x, u) = beta_i^T [1, u]`` and, with ``coefficients``, the
        variances (6, 7) of the coefficients (else None), physical units (equal to the
        posterior's to rounding). Level 0 reads the kernel values and the cached ``A^-1 (r -
        m)`` alone (the coordinates ``y_a`` folded into it); level 1 also one ``m^2`` product
        for the variance at ``u`` (one vector per output) and, for the coefficients, one for
        seven vectors. :meth:`screening_levels_at` gives every level in turn.

        Raises:
            ValueError: if ``x`` is not 12 finite numbers, ``u`` not 6, or ``level`` is not a
                level.
        """
        self._check_level(level)
        return next(islice(self.screening_levels_at(x, u, coefficients), level, None))

    def screening_levels_at(
        self, x: ArrayLike, u: ArrayLike, coefficients: bool = True
    ) -> Iterator[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]]:
        """:meth:`screening_moments` at every level, loosest first, each computed when the
        caller asks for it (the screen stops at the first level whose rows hold); the inputs
        are checked and the mean computed once (it is the same at every level).

        Raises:
            ValueError: if ``x`` is not 12 finite numbers or ``u`` not 6 (when the first level
                is asked for).
        """
        u = checked_array("u", u, (self.n_joints,))
        entry = self._entry(x)
        ys = self._standardised(u)
        prior = self._outputscale @ (ys * ys)  # (6,): y^T P y, P diagonal
        scaled = entry.x / STATE_SCALE
        mean = entry.mean(self) * self._mean_scale
        mean[:, 0] += self.target_mean
        # kept for the states after: Delta_i = kept_i^T [1, u / s] (the coordinates of ys)
        self._kept_means.add(scaled, mean / self._coordinate_scale)
        yield (
            mean,
            self._target_var * prior,
            self._outputscale * self._variance_scale if coefficients else None,
        )
        if self.screening_levels < 2:
            return
        cov_S = self._subset_covariance(self._subset_covariances(entry))
        self._kept_covariances.add(scaled, cov_S * self._target_var[:, None, None])
        variance, per_coefficient = self._level_one(cov_S, ys, coefficients)
        yield mean, self._target_var * variance, per_coefficient

    def screening_walk(
        self, x: ArrayLike, u: ArrayLike, coefficients: bool = True, bounded: bool = True
    ) -> Iterator[ScreeningStep]:
        """The screen's steps at state ``x`` (12,) and torque ``u`` (6,) Nm, cheapest first,
        each computed when the caller asks for it. With ``bounded`` and recent states kept
        (:meth:`mean_bound`), first two with the **mean bounded** from a nearby state's exact
        mean, without a kernel value at the training points: the prior's covariance (level 0)
        and a nearby state's level-1 covariance widened by the kernel distance (level 2,
        :meth:`std_bound`). Then levels 0 and 1 with the exact mean
        (:meth:`screening_levels_at`: the kernel values at the N points; level 1 also the
        subset's ``m^2`` product). Every step's ``mean +- mean_error`` holds the exact posterior
        mean of ``Delta_i(x, u)`` and its variance is never below the exact posterior's, so
        each is a sound screen. The exact means and the level-1 covariances computed are kept
        for later states. Physical units. (The subset's covariance at ``x`` with the mean
        bounded, 42 m kernel values, was a step too: it passed 1-4 % of the steps on a Track
        sequence and behind a learner, and cost more than it saved where it failed.)

        Raises:
            ValueError: if ``x`` is not 12 finite numbers or ``u`` not 6 (when the first step
                is asked for).
        """
        u = checked_array("u", u, (self.n_joints,))
        x = checked_array("x", x, (2 * self.n_joints,))
        if bounded and self._kept_means.count:
            ys = self._standardised(u)
            scaled = x / STATE_SCALE
            roots = self._roots(scaled, ys, self._kept_states)  # both rings in one product
            mean, error = self._mean_interval(ys, roots[:KEPT_STATES])
            prior = self._target_var * (self._outputscale @ (ys * ys))
            prior_coefficients = self._outputscale * self._variance_scale if coefficients else None
            yield ScreeningStep(0, True, mean, error, prior, prior_coefficients)
            if self.screening_levels > 1 and self._kept_covariances.count:
                std, per = self._nearby_std(scaled, ys, roots[KEPT_STATES:], coefficients)
                per = None if per is None else per * per
                yield ScreeningStep(2, True, mean, error, std * std, per)
        y = np.concatenate([[1.0], u])
        zero = np.zeros(self.n_joints)
        for level, (mean, variance, per) in enumerate(self.screening_levels_at(x, u, coefficients)):
            yield ScreeningStep(level, False, mean @ y, zero, variance, per)

    def _distances(
        self, scaled: NDArray[np.float64], states: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """(n, 6, 7) ``2 s_ij (1 - k_ij(x, x') / s_ij)``, the squared feature distances of
        each coefficient's kernel between the scaled state ``scaled`` (12,) and ``states``
        (n, 12) (``>= 0``)."""
        d = scaled - states
        gap = np.expm1((d * d) @ self._minus_half_inv_lengthscale_sq_t)  # k / s - 1, exact near 0
        shape = (len(states), self.n_joints, self.n_coefficients)
        return gap.reshape(shape) * self._minus_two_outputscale

    def _roots(
        self, scaled: NDArray[np.float64], ys: NDArray[np.float64], states: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """(n, 6) ``||phi_i(x, y) - phi_i(x', y)||`` for each of ``states`` (n, 12) (scaled) and
        output ``i``, standardised: the feature distance the bounds from kept states grow
        with, ``sqrt(sum_j y_j^2 2 s_ij (1 - k_ij(x, x') / s_ij))``, from one product and one
        ``expm1`` for all of them."""
        return np.sqrt(self._distances(scaled, states) @ (ys * ys))  # both factors >= 0

    def _mean_interval(
        self, ys: NDArray[np.float64], roots: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`mean_bound` from the kept means' :meth:`_roots` (rows past the count
        ignored)."""
        states, means = self._kept_means.kept()
        error = roots[: len(states)] * self._mean_norm  # (n, 6)
        best = int(np.add.reduce(error, axis=1).argmin())  # (no numpy wrappers: ~2 us less)
        return means[best] @ ys, error[best]

    def _nearby_std(
        self,
        scaled: NDArray[np.float64],
        ys: NDArray[np.float64],
        roots: NDArray[np.float64],
        coefficients: bool,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """:meth:`std_bound` from the kept covariances' :meth:`_roots` (rows past the count
        ignored)."""
        states, covariances = self._kept_covariances.kept()
        n = len(states)
        at = (covariances @ ys) @ ys  # (n, 6) y^T S y, physical
        std = np.sqrt(np.maximum(at, 0.0)) + roots[:n] * self.target_std
        best = int(np.add.reduce(std, axis=1).argmin())
        if not coefficients:
            return std[best], None
        diagonal = np.sqrt(np.maximum(np.einsum("ijj->ij", covariances[best]), 0.0))
        distances = self._distances(scaled, states[best : best + 1])[0]  # (6, 7)
        diagonal *= self._coordinate_scale  # the coefficients of [1, u], not of [1, u / s]
        return std[best], diagonal + np.sqrt(distances) * self._mean_scale

    def mean_bound(
        self, scaled: NDArray[np.float64], ys: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """An interval for the exact posterior mean of ``Delta_i(x, u) = y^T f_i`` at the
        scaled state ``scaled`` (12,) and standardised ``ys = [1, u / s]`` (7,), from a kept
        state's exact mean (the one of the last :data:`KEPT_STATES` whose bound is tightest),
        without the query's kernel values: ``(centre, error)`` (6,) each, physical units
        (rad/s^2), or None if no state is kept. The mean minus the prior mean is ``g_i =
        sum_a alpha_ia k_i(., z_a)`` in the RKHS of the compound kernel ``k_i``, so by
        Cauchy-Schwarz ``|g_i(x, y) - g_i(x', y)| <= ||g_i|| ||k_i(., (x, y)) - k_i(., (x',
        y))||``, with ``||g_i||^2 = alpha_i^T K_i alpha_i`` (cached) and the second norm
        squared ``sum_j y_j^2 2 s_ij (1 - k_ij(x, x') / s_ij)``: exact, whatever the distance
        (it only grows with it)."""
        states, _ = self._kept_means.kept()
        if len(states) == 0:
            return None
        return self._mean_interval(ys, self._roots(scaled, ys, states))

    def std_bound(
        self, scaled: NDArray[np.float64], ys: NDArray[np.float64], coefficients: bool = False
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None] | None:
        """An upper bound on the exact posterior standard deviation of ``Delta_i(x, u) = y^T
        f_i`` (6,) at the scaled state ``scaled`` (12,) and ``ys`` (7,), physical units, from
        a kept state's level-1 covariance (the tightest of the last :data:`KEPT_STATES`), and
        with ``coefficients`` the same for each coefficient of ``[1, u]`` (6, 7) (rad/s^2 and
        rad/s^2 per Nm); None if none is kept. A posterior standard deviation is the norm of
        the feature ``phi(x, y)`` projected off the data's span (in the space that adds the
        noise), so it is 1-Lipschitz in the feature distance: ``sigma(x, y) <= sigma(x', y) +
        ||phi(x, y) - phi(x', y)||``, and the level-1 one at ``x'`` is never below the exact
        one there."""
        states, _ = self._kept_covariances.kept()
        if len(states) == 0:
            return None
        return self._nearby_std(scaled, ys, self._roots(scaled, ys, states), coefficients)

    def _subset_covariance(self, C_S: NDArray[np.float64]) -> NDArray[np.float64]:
        """Level 1's covariance (6, 7, 7), standardised, from the subset's ``C_S`` (6, 7, m)."""
        V_S = np.asarray(self._subset_L_inv @ C_S.transpose(0, 2, 1))  # (6, m, 7)
        return self._prior_cov - V_S.transpose(0, 2, 1) @ V_S

    def _level_one(
        self, cov: NDArray[np.float64], ys: NDArray[np.float64], coefficients: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """From level 1's covariance (6, 7, 7): the standardised variance (6,) of ``y^T f_i``
        and, with ``coefficients``, the coefficients' physical variances (6, 7)."""
        variance = np.einsum("ijk,j,k->i", cov, ys, ys)
        if not coefficients:
            return variance, None
        return variance, np.einsum("ijj->ij", cov) * self._variance_scale

    def _standardised(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """``y = [1, u / s]`` (7,) of a torque (6,) Nm."""
        ys = np.empty(self.n_coefficients)
        ys[0] = 1.0
        np.divide(u, self.torque_scales, out=ys[1:])
        return ys

    @property
    def prior_std(self) -> NDArray[np.float64]:
        """(6, 7) the GP prior's standard deviations of the coefficients of ``[1, u]``,
        physical units: an upper bound on every posterior's."""
        return self._prior_std

    def _check_level(self, level: int) -> None:
        if level not in range(self.screening_levels):
            raise ValueError(f"level must be in range({self.screening_levels}), got {level!r}")

    def _subset_features(self, entry: _QueryRows) -> NDArray[np.float64]:
        """``V_S = L_S^-1 C_S^T`` (6, m, 7) of a query's rows on the :attr:`screening_subset`."""
        return np.asarray(self._subset_L_inv @ self._subset_covariances(entry).transpose(0, 2, 1))

    def _subset_covariances(self, entry: _QueryRows) -> NDArray[np.float64]:
        """``C_S`` (6, 7, m): a query's ``c_ij`` at the :attr:`screening_subset`."""
        if entry.C is not None:
            return np.take_along_axis(entry.C, self._subset[:, None, :], axis=2)
        K = entry.kernels(self)
        C_S = np.empty((self.n_joints, self.n_coefficients, self._subset.shape[1]))
        C_S[:, 0] = np.take(K.drift, self._subset_drift)
        C_S[:, 1:] = np.take(K.gain, self._subset_gain) if len(self._gain_points) else 0.0
        C_S *= self._subset_Y
        return C_S

    def _physical(self, mean: NDArray[np.float64], cov: NDArray[np.float64]) -> AffinePosterior:
        """The posterior of standardised coefficients ``mean`` (6, 7), ``cov`` (6, 7, 7) in
        physical units (coefficients of ``[1, u]``, ``u`` in Nm)."""
        mean = mean * self._mean_scale
        mean[:, 0] += self.target_mean
        cov = cov * self._cov_scale
        return AffinePosterior(mean, 0.5 * (cov + cov.swapaxes(-1, -2)))

    def predict_gpytorch(
        self, x: ArrayLike, u: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Mean and std (n, 6) of ``Delta(x, u)`` through GPyTorch (exact settings): the
        reference for :meth:`posterior`."""
        z = torch.as_tensor(affine_inputs(x, u, self.torque_scales)).expand(self.n_joints, -1, -1)
        with torch.no_grad(), exact_settings():
            out = self.model(z)
            mean = out.mean.numpy().T
            std = out.variance.clamp_min(0.0).sqrt().numpy().T
        return self.target_mean + self.target_std * mean, self.target_std * std

    def scaled(self, scale: ArrayLike) -> AffineGP:
        """This GP with output ``i``'s prior variances (every coefficient's kernel) and noise
        variance multiplied by ``scale[i]`` (6,) > 0, the same data and lengthscales.

        The posterior mean is unchanged and the posterior covariance of output ``i`` is exactly
        ``scale[i]`` times this one's (``(c K + c s^2 I)^-1`` against ``c k``), at every state
        and for every posterior built on it (online window, anchored projection, screen).

        Raises:
            ValueError: a misshapen, non-finite or non-positive ``scale``.
        """
        factors = checked_array("scale", scale, (self.n_joints,), positive=True)
        old = self.model
        model = _build(
            old.train_inputs[0][0], old.train_targets, self.max_lengthscale, 1e-12, self.pose_gain
        )
        noise_floor = "likelihood.noise_covar.raw_noise_constraint"
        kept = {k: v for k, v in old.state_dict().items() if not k.startswith(noise_floor)}
        model.load_state_dict(kept, strict=False)  # the noise floor scales too (1e-12 here)
        c = torch.as_tensor(factors)
        components = model.covar_module.components
        components.outputscale = components.outputscale.detach() * c[:, None]
        noise = old.likelihood.noise.detach()
        model.likelihood.noise = noise * c.reshape(noise.shape)
        return AffineGP(
            model,
            self.target_mean,
            self.target_std,
            self.max_lengthscale,
            calibration=self.calibration * factors,
            torque_scales=self.torque_scales,
            robot=self.robot,
        )

    # -- persistence ------------------------------------------------------------------------
    def state(self) -> dict[str, NDArray[np.float64]]:
        """Everything needed to rebuild the GP."""
        arrays = model_arrays(self.model)
        arrays["target_mean"] = self.target_mean
        arrays["target_std"] = self.target_std
        arrays["max_lengthscale"] = np.array(self.max_lengthscale)
        arrays["pose_gain"] = np.array(self.pose_gain)
        arrays["calibration"] = self.calibration
        arrays["torque_scales"] = self.torque_scales
        arrays["robot"] = np.array(self.robot)
        return arrays

    @classmethod
    def from_state(cls, arrays: dict[str, NDArray[Any]]) -> AffineGP:
        """Inverse of :meth:`state`.

        Raises:
            ValueError: naming the field, for a missing or invalid array.
        """
        needed = {"train_x", "train_y", "target_mean", "target_std", "max_lengthscale"}
        missing = needed - set(arrays)
        if missing:
            raise ValueError(f"missing fields {sorted(missing)}")
        train_x = checked_array("train_x", arrays["train_x"])
        train_y = checked_array("train_y", arrays["train_y"])
        n = train_y.shape[0] if train_y.ndim == 2 else 0
        if n < 1 or train_x.ndim != 2 or train_x.shape[1] != 3 * n + 1:
            raise ValueError(
                f"train_x (N, 3 n + 1) and train_y (n, N) do not fit, got {train_x.shape} and "
                f"{train_y.shape}"
            )
        if train_y.shape != (n, len(train_x)):
            raise ValueError(f"train_y must have shape ({n}, {len(train_x)}), got {train_y.shape}")
        cap = float(checked_array("max_lengthscale", arrays["max_lengthscale"], (), positive=True))
        pose = arrays.get("pose_gain", np.array(False))  # files before the option: "state"
        if np.shape(pose) != () or np.asarray(pose).dtype.kind != "b":
            raise ValueError(f"pose_gain must be one boolean, got {pose!r}")
        model = _build(torch.as_tensor(train_x), torch.as_tensor(train_y), cap, 1e-12, bool(pose))
        load_parameters(model, arrays)
        # files before calibration: none applied; before other arms: the UR3's torque scales
        return cls(
            model,
            arrays["target_mean"],
            arrays["target_std"],
            cap,
            arrays.get("calibration"),
            arrays.get("torque_scales"),
            stored_robot(arrays.get("robot")),
        )


class _KeptStates:
    """The last :data:`KEPT_STATES` (scaled state, value) pairs, the oldest out first; a state
    equal to the last one added is not added again. The states are rows ``first ..
    first + KEPT_STATES`` of ``buffer`` (2 * KEPT_STATES, 12), which another ring shares."""

    def __init__(self, shape: tuple[int, ...], buffer: NDArray[np.float64], first: int) -> None:
        self._buffer = buffer  # the shared array itself, not a view of it: a copy or a pickle
        self._first = first  # of the GP then keeps the two rings sharing it
        self._values = np.zeros((KEPT_STATES, *shape))
        self._count = 0
        self._next = 0

    def add(self, scaled: NDArray[np.float64], value: NDArray[np.float64]) -> None:
        states = self._buffer[self._first : self._first + KEPT_STATES]
        last = (self._next - 1) % KEPT_STATES
        if self._count and np.array_equal(states[last], scaled):
            return
        states[self._next] = scaled
        self._values[self._next] = value
        self._next = (self._next + 1) % KEPT_STATES
        self._count = min(self._count + 1, KEPT_STATES)

    @property
    def count(self) -> int:
        """How many states are kept (<= :data:`KEPT_STATES`)."""
        return self._count

    def kept(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(states (n, 12), values (n, ...))`` kept, ``n <= KEPT_STATES`` (views)."""
        first = self._first
        return self._buffer[first : first + self._count], self._values[: self._count]


class ScreeningStep(NamedTuple):
    """One step of :meth:`AffineGP.screening_walk` at a state and a torque ``u``, physical
    units (``Delta_i(x, u) = beta_i^T [1, u]``)."""

    level: int
    """The covariance: 0 the GP prior's, 1 given the :attr:`AffineGP.screening_subset`, 2
    level 1's at a nearby state widened by the kernel distance (:meth:`AffineGP.std_bound`)."""
    bounded: bool
    """Whether the mean is bounded from a recent state's (:meth:`AffineGP.mean_bound`) rather
    than computed (``mean_error`` zero)."""
    mean: NDArray[np.float64]
    """(6,) the centre of the interval holding the exact posterior mean of ``Delta_i(x, u)``."""
    mean_error: NDArray[np.float64]
    """(6,) its half-width (>= 0)."""
    variance: NDArray[np.float64]
    """(6,) a variance of ``Delta_i(x, u)`` never below the exact posterior's."""
    coefficients: NDArray[np.float64] | None
    """(6, 7) the level's variances of the coefficients of ``[1, u]``, if asked for."""


class _Kernels(NamedTuple):
    """A query's kernel values (:meth:`AffineGP.kernels_at`): ``drift`` (6, N), the drift
    coefficients' at every training point; ``gain`` (36, T), the gains' (output-major) at the
    points with a torque (:attr:`AffineGP.gain_points`)."""

    drift: NDArray[np.float64]
    gain: NDArray[np.float64]


class _QueryRows:
    """One state's rows in :class:`AffineGP`'s cache, each computed when first asked for: the
    kernel values ``K`` (:class:`_Kernels`), the normalised query ``Q`` (6, 7, 1, 12), ``C = K
    y_a`` (6, 7, N), ``V = L^-1 C^T`` (6, N, 7) and the mean (6, 7) given the training data
    (standardised, the prior mean included). A screened step needs ``K`` and the mean alone."""

    __slots__ = ("C", "K", "M", "Q", "V", "rows", "x")

    def __init__(
        self,
        x: NDArray[np.float64],
        K: _Kernels | None,
        C: NDArray[np.float64] | None = None,
        V: NDArray[np.float64] | None = None,
    ) -> None:
        self.x = x.copy()  # the key's state: a caller may change its own array later
        self.K, self.C, self.V = K, C, V
        self.Q: NDArray[np.float64] | None = None
        self.M: NDArray[np.float64] | None = None
        self.rows: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None = (
            None
        )

    def kernels(self, gp: AffineGP) -> _Kernels:
        if self.K is None:  # a prefetched entry carries C
            self.K = gp.kernels_at(self.x)
        return self.K

    def query(self, gp: AffineGP) -> NDArray[np.float64]:
        if self.Q is None:
            self.Q = gp.normalised_query(self.x)
        return self.Q

    def covariances(self, gp: AffineGP) -> NDArray[np.float64]:
        if self.C is None:
            self.C = gp._covariances(self.kernels(gp))
        return self.C

    def mean(self, gp: AffineGP) -> NDArray[np.float64]:
        if self.M is None:
            if self.C is not None:
                self.M = np.einsum("ijn,in->ij", self.C, gp.alpha)
            else:  # 42 dot products: a quarter of the einsum's time
                K = self.kernels(gp)
                n = gp.n_joints
                M = np.empty((n, n + 1))
                M[:, 0] = (K.drift[:, None, :] @ gp._alpha_drift)[:, 0, 0]
                gain = K.gain[:, None, :] @ gp._alpha_gain  # (36, 1, 1)
                M[:, 1:] = gain.reshape(n, n)
                self.M = M
            self.M[:, 0] += gp.prior_mean
        return self.M


def _greedy_subset(A: NDArray[np.float64], noise: float, m: int) -> NDArray[np.intp]:
    """(m,) indices into ``A + noise I`` (N, N), each the one with the largest variance left
    given those before (the pivots of a partial pivoted Cholesky factorisation, ``O(N m^2)``)."""
    residual = np.diag(A) + noise
    rows = np.zeros((m, len(A)))
    picked = np.zeros(m, dtype=np.intp)
    for k in range(m):
        p = int(np.argmax(residual))
        picked[k] = p
        column = A[p] - rows[:k, p] @ rows[:k]
        column[p] += noise
        rows[k] = column / np.sqrt(residual[p])
        residual -= rows[k] ** 2
        residual[p] = -np.inf  # stays -inf: never picked again
    return picked


def _build(
    train_x: torch.Tensor,
    train_y: torch.Tensor,
    max_lengthscale: float,
    noise_floor: float,
    pose_gain: bool = False,
) -> BatchAffineGP:
    n = int(train_y.shape[0])
    likelihood = gpytorch.likelihoods.GaussianLikelihood(
        batch_shape=torch.Size([n]),
        noise_constraint=gpytorch.constraints.GreaterThan(noise_floor),
    )
    model = BatchAffineGP(
        train_x.expand(n, -1, -1), train_y, likelihood, max_lengthscale, pose_gain
    )
    return model.double()


def checked_samples(
    caller: str, x: ArrayLike, u: ArrayLike, r: ArrayLike, minimum: int = 0
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """States ``x`` (m, 2 n), torques ``u`` (m, n) Nm and residuals ``r`` (m, n) rad/s^2 as
    float64 arrays (``n`` from ``u``: any arm).

    Raises:
        ValueError: naming ``caller``, for misshapen or non-finite samples, or fewer than
            ``minimum``.
    """
    x, u, r = (np.asarray(v, dtype=np.float64) for v in (x, u, r))
    n = len(x)
    joints = u.shape[1] if u.ndim == 2 and u.shape[1] else -1
    if x.shape != (n, 2 * joints) or u.shape != (n, joints) or r.shape != (n, joints):
        raise ValueError(
            f"{caller} needs x (m, 2 n), u (m, n), r (m, n); got {x.shape}, {u.shape}, {r.shape}"
        )
    if n < minimum or not all(np.all(np.isfinite(v)) for v in (x, u, r)):
        raise ValueError(f"{caller} needs at least {minimum} finite samples, got {n}")
    return x, u, r


def fit_affine_gp(
    x: ArrayLike,
    u: ArrayLike,
    r: ArrayLike,
    config: AffineGPFitConfig | None = None,
    torque_limits: ArrayLike | None = None,
    robot: str = "ur3",
) -> AffineGP:
    """Fit to residuals ``r`` (m, n) measured at states ``x`` (m, 2 n) under torques ``u``
    (m, n) Nm (``u = 0`` rows are drift samples) of an arm with ``torque_limits`` (n,) Nm (None:
    the UR3's; needed for any other arm) named ``robot``.

    Raises:
        ValueError: for misshapen or non-finite data, or fewer than 2 samples.
    """
    config = config if config is not None else AffineGPFitConfig()
    x, u, r = checked_samples("fit_affine_gp", x, u, r, minimum=2)
    if torque_limits is None and u.shape[1] != N_JOINTS:
        raise ValueError(f"fit_affine_gp needs the torque_limits of a {u.shape[1]}-joint arm")
    limits = (
        TORQUE_LIMITS
        if torque_limits is None
        else checked_array("torque_limits", torque_limits, (u.shape[1],), positive=True)
    )
    scales = TORQUE_SCALE_FRACTION * limits
    n = len(x)
    subset = np.random.default_rng(config.seed).permutation(n)[: config.n_max]
    x, u, r = x[subset], u[subset], r[subset]
    mean, std = r.mean(axis=0), np.maximum(r.std(axis=0), 1e-9)
    train_x = torch.as_tensor(affine_inputs(x, u, scales))
    train_y = torch.as_tensor(((r - mean) / std).T.copy())
    hyper = min(config.n_hyper, len(x))
    pose = config.gain_kernel == "pose"
    model = _build(
        train_x[:hyper], train_y[:, :hyper], config.max_lengthscale, config.noise_floor, pose
    )
    model.likelihood.noise = max(1e-2, 10 * config.noise_floor)
    maximise_marginal_likelihood(model, train_y[:, :hyper], config.iterations, config.learning_rate)
    full = _build(train_x, train_y, config.max_lengthscale, config.noise_floor, pose)
    full.load_state_dict(model.state_dict())  # the hyperparameters; the data are all n_max
    return AffineGP(full, mean, std, config.max_lengthscale, torque_scales=scales, robot=robot)
