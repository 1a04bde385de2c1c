"""Exact GP regression with 6 independent outputs (GPyTorch batch mode), exact inference.

Model, per output ``i`` (``batch_shape = [6]``): constant mean ``c_i``, ARD RBF kernel
``k_i(x, x') = s_i^2 exp(-0.5 sum_d ((x_d - x'_d) / l_id)^2)``, Gaussian noise ``sigma_i^2``, all
fitted by maximising the exact marginal likelihood (Adam) on at most ``n_max`` random points.
Inputs are divided by fixed physical scales (1 rad, 1 rad/s, a quarter of the torque limits);
targets are standardised per output.

Inference is exact: GPyTorch's CG/Lanczos shortcuts (which gave means off by 1e-2 and variances
by up to 0.37 at 6N > 800 on this problem) are switched off and Cholesky is forced
(:func:`exact_settings`). After fitting, :class:`IndependentGP` caches the Cholesky factor and
``alpha = K^-1 (y - c)`` per output (``L^-1`` explicitly, so the variance is one batched matrix
product instead of six triangular solves), and :meth:`IndependentGP.predict` is plain linear
algebra:

    mean_i(x*) = c_i + k_i(x*, X) alpha_i
    var_i(x*)  = s_i^2 - ||L_i^-1 k_i(X, x*)||^2                (latent function, no noise)

:meth:`IndependentGP.predict_gpytorch` computes the same through GPyTorch, as the reference.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import gpytorch
import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dtrtri

from gpcbf_gym.robot._validate import all_finite, positive
from gpcbf_gym.robot.limits import N_JOINTS, TORQUE_LIMITS

STATE_SCALE = 1.0
"""The input scale of every entry of ``x = [q, qd]`` (any arm): 1 rad, 1 rad/s."""

STATE_SCALES = np.full(2 * N_JOINTS, STATE_SCALE)
"""(12,) the UR3's state input scales (:data:`STATE_SCALE` per entry)."""

LOG_TINY = -600.0
"""Kernel exponents are clipped here (``exp(-600) = 3e-261``, far below rounding, and a normal
number: products of subnormal ones cost a hundred times more)."""

TOTAL_SCALES = np.concatenate([STATE_SCALES, 0.25 * TORQUE_LIMITS])
"""(18,) the UR3's input scales of ``z = [x, u]``: 1 rad, 1 rad/s, a quarter of each torque
limit (Nm); :func:`total_scales` gives any arm's."""


def total_scales(torque_limits: ArrayLike) -> NDArray[np.float64]:
    """(3 n,) input scales of ``z = [x, u]`` for an arm with ``torque_limits`` (n,) Nm."""
    limits = np.asarray(torque_limits, dtype=np.float64)
    return np.concatenate([np.full(2 * len(limits), STATE_SCALE), 0.25 * limits])


@contextlib.contextmanager
def exact_settings() -> Iterator[None]:
    """GPyTorch settings for exact Cholesky inference (no CG, no Lanczos, no fast variances)."""
    with (
        gpytorch.settings.fast_computations(
            covar_root_decomposition=False, log_prob=False, solves=False
        ),
        gpytorch.settings.max_cholesky_size(10**7),
        gpytorch.settings.fast_pred_var(False),
        gpytorch.settings.skip_posterior_variances(False),
    ):
        yield


class BatchIndependentGP(gpytorch.models.ExactGP):
    """GPyTorch ``ExactGP`` with ``batch_shape = [n_outputs]``: one independent GP per output.

    Args:
        train_x: (n_outputs, N, d) scaled inputs (the same points for every output).
        train_y: (n_outputs, N) standardised targets.
        likelihood: ``GaussianLikelihood(batch_shape=[n_outputs])``.
    """

    def __init__(
        self,
        train_x: torch.Tensor,
        train_y: torch.Tensor,
        likelihood: gpytorch.likelihoods.GaussianLikelihood,
    ) -> None:
        super().__init__(train_x, train_y, likelihood)
        batch = torch.Size([train_y.shape[0]])
        self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.RBFKernel(ard_num_dims=train_x.shape[-1], batch_shape=batch),
            batch_shape=batch,
        )

    def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


@dataclass(frozen=True)
class GPFitConfig:
    """How the GP hyperparameters are fitted.

    Attributes:
        n_max: at most this many training points (a random subset of the data).
        iterations: Adam steps on the negative exact marginal log likelihood.
        learning_rate: Adam step size.
        seed: seeds the subset choice.
    """

    n_max: int = 400
    iterations: int = 150
    learning_rate: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_max < 2 or self.iterations < 0:
            raise ValueError(
                f"GPFitConfig needs n_max >= 2 and iterations >= 0, got {self.n_max}, "
                f"{self.iterations}"
            )
        positive("GPFitConfig.learning_rate", self.learning_rate)


class IndependentGP:
    """A fitted 6-output exact GP with a cached posterior.

    Build with :func:`fit_gp` or :meth:`from_state`. Inputs and outputs are in physical units.

    Args:
        model: the GPyTorch model (train data already scaled and standardised).
        input_scales: (d,) scales the raw inputs are divided by (finite, > 0).
        target_mean, target_std: (6,) standardisation of the targets (finite; std > 0).

    Raises:
        ValueError: naming the field, if an input, a hyperparameter or the training data has the
            wrong shape or type, is not finite, or is not positive where it must be (scales,
            std, lengthscales, outputscale, noise), or if the kernel matrix is not positive
            definite.
    """

    def __init__(
        self,
        model: BatchIndependentGP,
        input_scales: ArrayLike,
        target_mean: ArrayLike,
        target_std: ArrayLike,
    ) -> None:
        self.model = model.eval()
        self.likelihood = model.likelihood.eval()
        n_inputs = int(model.train_inputs[0].shape[-1])
        self.input_scales = checked_array("input_scales", input_scales, (n_inputs,), positive=True)
        n = int(model.train_targets.shape[0])
        self.n_outputs = n
        """``n``: one output per joint."""
        self.target_mean = checked_array("target_mean", target_mean, (n,))
        self.target_std = checked_array("target_std", target_std, (n,), positive=True)
        self._check_model()
        self._cache_posterior()

    def _check_model(self) -> None:
        train_x = self.model.train_inputs[0][0].detach().numpy()
        checked_array("train_x", train_x, (self.n_train, self.n_inputs))
        checked_array(
            "train_y", self.model.train_targets.detach().numpy(), (self.n_outputs, self.n_train)
        )
        h = self.hyperparameters()
        n = self.n_outputs
        checked_array("lengthscale", h["lengthscale"], (n, self.n_inputs), positive=True)
        for name in ("outputscale", "noise"):
            checked_array(name, h[name], (n,), positive=True)
        checked_array("mean", h["mean"], (n,))

    @property
    def n_inputs(self) -> int:
        """Input dimension ``d``."""
        return len(self.input_scales)

    @property
    def n_train(self) -> int:
        """Number of training points ``N``."""
        return int(self.model.train_inputs[0].shape[-2])

    def hyperparameters(self) -> dict[str, NDArray[np.float64]]:
        """Lengthscales (6, d) in scaled units, outputscale (6,), noise (6,), mean (6,)."""
        covar = self.model.covar_module
        n = self.n_outputs
        return {
            "lengthscale": covar.base_kernel.lengthscale.detach().numpy().reshape(n, -1),
            "outputscale": covar.outputscale.detach().numpy().reshape(n),
            "noise": self.likelihood.noise.detach().numpy().reshape(n),
            "mean": self.model.mean_module.constant.detach().numpy().reshape(n),
        }

    def _cache_posterior(self) -> None:
        """Precompute everything that does not depend on the query (once, after fitting)."""
        h = self.hyperparameters()
        X = self.model.train_inputs[0][0].detach().numpy()
        Y = self.model.train_targets.detach().numpy()
        self._lengthscale = h["lengthscale"]  # (6, d), scaled units
        self._outputscale, self._mean = h["outputscale"], h["mean"]
        self._Xn = X[None, :, :] / self._lengthscale[:, None, :]  # (6, N, d)
        self._Xn_sq = (self._Xn**2).sum(-1)  # (6, N)
        K = self._kernel(self._Xn, self._Xn_sq)
        L, self._L_inv = cholesky_factors(K, h["noise"])
        self._alpha = np.stack(
            [
                solve_triangular(Lo, solve_triangular(Lo, y - c, lower=True), lower=True, trans=1)
                for Lo, y, c in zip(L, Y, self._mean, strict=True)
            ]
        )

    def _kernel(
        self, A: NDArray[np.float64], A_sq: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """``k(A, X)`` (6, n, N) for lengthscale-normalised ``A`` (6, n, d)."""
        A_sq = (A**2).sum(-1) if A_sq is None else A_sq
        sq = A_sq[:, :, None] + self._Xn_sq[:, None, :] - 2.0 * A @ self._Xn.transpose(0, 2, 1)
        return np.asarray(self._outputscale[:, None, None] * np.exp(-0.5 * np.maximum(sq, 0.0)))

    def _scaled(self, inputs: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(inputs, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_inputs:
            raise ValueError(f"inputs must have shape (n, {self.n_inputs}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("GP inputs must be finite")
        return x / self.input_scales

    def predict(self, inputs: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean and standard deviation of the latent function, physical units.

        Exact; uses the cached factors: ``mean = c + k alpha``, ``var = s^2 - ||L^-1 k||^2``.

        Args:
            inputs: (n, d) query points.

        Returns:
            mean: (n, 6); std: (n, 6).
        """
        x = self._scaled(inputs)
        Ks = self._kernel(x[None, :, :] / self._lengthscale[:, None, :])  # (6, n, N)
        mean = self._mean[:, None] + (Ks @ self._alpha[:, :, None])[..., 0]
        V = self._L_inv @ Ks.transpose(0, 2, 1)  # (6, N, n)
        var = np.maximum(self._outputscale[:, None] - np.einsum("onq,onq->oq", V, V), 0.0)
        return self._unstandardise(mean.T, np.sqrt(var).T)

    def predict_gpytorch(
        self, inputs: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Same as :meth:`predict`, computed by GPyTorch with exact settings (the reference)."""
        x = torch.as_tensor(self._scaled(inputs)).expand(self.n_outputs, -1, -1)
        with torch.no_grad(), exact_settings():
            posterior = self.model(x)
            mean = posterior.mean.numpy().T
            std = posterior.variance.clamp_min(0.0).sqrt().numpy().T
        return self._unstandardise(mean, std)

    def _unstandardise(
        self, mean: NDArray[np.float64], std: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.target_mean + self.target_std * mean, self.target_std * std

    # -- persistence ------------------------------------------------------------------------
    def state(self) -> dict[str, NDArray[np.float64]]:
        """Everything needed to rebuild the GP: training data, hyperparameters, scalings."""
        arrays = model_arrays(self.model)
        arrays["input_scales"] = self.input_scales
        arrays["target_mean"] = self.target_mean
        arrays["target_std"] = self.target_std
        return arrays

    @classmethod
    def from_state(cls, arrays: dict[str, NDArray[Any]]) -> IndependentGP:
        """Inverse of :meth:`state`.

        Raises:
            ValueError: naming the field, for a missing, mistyped, misshapen, non-finite or
                non-positive array (see the class docstring).
        """
        missing = {"train_x", "train_y", "input_scales", "target_mean", "target_std"} - set(arrays)
        if missing:
            raise ValueError(f"missing fields {sorted(missing)}")
        train_x = checked_array("train_x", arrays["train_x"])
        train_y = checked_array("train_y", arrays["train_y"])
        n_ok = train_y.ndim == 2 and train_y.shape[0] >= 1
        if (
            train_x.ndim != 2
            or not n_ok
            or train_y.shape[1:] != (len(train_x),)
            or not train_x.size
        ):
            raise ValueError(
                f"train_x must be (N, d) and train_y (n, N), got {train_x.shape} and "
                f"{train_y.shape}"
            )
        model = _build(torch.as_tensor(train_x), torch.as_tensor(train_y))
        load_parameters(model, arrays)
        return cls(model, arrays["input_scales"], arrays["target_mean"], arrays["target_std"])


def checked_array(
    name: str, value: Any, shape: tuple[int, ...] | None = None, positive: bool = False
) -> NDArray[np.float64]:
    """``value`` as a finite float64 array (of ``shape`` if given; ``> 0`` if ``positive``).

    Raises:
        ValueError: naming ``name``, for a non-numeric (bool, string, complex, object) value or
            a wrong shape, a non-finite entry, or a non-positive one when ``positive``.
    """
    array = np.asarray(value)
    if array.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be real numbers, got dtype {array.dtype}")
    array = array.astype(np.float64)
    if shape is not None and array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not all_finite(array):
        raise ValueError(f"{name} must be finite, got {array}")
    if positive and np.any(array <= 0.0):
        raise ValueError(f"{name} must be > 0, got {array}")
    return array


def cholesky_factors(
    K: NDArray[np.float64], noise: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``L`` and ``L^-1`` (6, N, N) of ``K + noise I`` per output (``K`` (6, N, N), ``noise``
    (6,)); ``L^-1`` explicit so that a posterior variance is one batched matrix product.

    Raises:
        ValueError: if a matrix is not positive definite (or its factor singular).
    """
    A = K + noise[:, None, None] * np.eye(K.shape[-1])
    try:
        L = np.linalg.cholesky(A)
        L_inv = triangular_inverse(L)
    except np.linalg.LinAlgError as error:
        raise ValueError(f"the GP kernel matrix is not positive definite: {error}") from error
    return np.asarray(L, dtype=np.float64), np.ascontiguousarray(L_inv)


def model_arrays(model: gpytorch.models.ExactGP) -> dict[str, NDArray[np.float64]]:
    """A GPyTorch model's parameters (``param/<name>``) and training data (``train_x`` of the
    first output, ``train_y``), for saving."""
    arrays = {f"param/{k}": v.detach().numpy() for k, v in model.state_dict().items()}
    arrays["train_x"] = model.train_inputs[0][0].detach().numpy()
    arrays["train_y"] = model.train_targets.detach().numpy()
    return arrays


def load_parameters(model: gpytorch.models.ExactGP, arrays: dict[str, NDArray[Any]]) -> None:
    """Load the checked ``param/<name>`` arrays into ``model``.

    Raises:
        ValueError: naming the field, for a non-numeric or NaN parameter, or parameters of
            other shapes than the model's.
    """
    params = {
        key.removeprefix("param/"): torch.as_tensor(_checked_parameter(key, value))
        for key, value in arrays.items()
        if key.startswith("param/")
    }
    built = {
        name: (type(c), c.lower_bound.clone(), c.upper_bound.clone())
        for name, c in model.named_constraints()
    }
    try:
        model.load_state_dict(params)
    except RuntimeError as error:
        raise ValueError(f"hyperparameters do not fit the model: {error}") from error
    for name, constraint in model.named_constraints():
        _check_constraint(name, constraint, *built[name])


def _check_constraint(
    name: str,
    constraint: Any,
    kind: type,
    lower: torch.Tensor,
    upper: torch.Tensor,
) -> None:
    """A loaded constraint must be the one the model was built with: only a lower bound of a
    ``GreaterThan`` (the noise floor the fit used) may differ, and it must stay finite and
    positive (every hyperparameter here is a positive quantity: a negative noise floor would
    let the noise, and with it the Gram's diagonal, go below zero).

    Raises:
        ValueError: naming the constraint's file key.
    """
    key = f"param/{name}"
    if not torch.equal(constraint.upper_bound, upper):
        raise ValueError(
            f"{key}.upper_bound was edited: {constraint.upper_bound.tolist()}, the model's is "
            f"{upper.tolist()}"
        )
    loaded = constraint.lower_bound
    if kind is gpytorch.constraints.GreaterThan:
        if not bool(torch.all(torch.isfinite(loaded) & (loaded > 0))):
            raise ValueError(f"{key}.lower_bound must be finite and > 0, got {loaded.tolist()}")
    elif not torch.equal(loaded, lower):
        raise ValueError(
            f"{key}.lower_bound was edited: {loaded.tolist()}, the model's is {lower.tolist()}"
        )


def maximise_marginal_likelihood(
    model: gpytorch.models.ExactGP, targets: torch.Tensor, iterations: int, learning_rate: float
) -> None:
    """``iterations`` Adam steps on the negative exact marginal log likelihood (exact
    inference, :func:`exact_settings`); leaves ``model`` in training mode."""
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate)
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(model.likelihood, model)
    with exact_settings():
        for _ in range(iterations):
            optimizer.zero_grad()
            loss = -mll(model(*model.train_inputs), targets).sum()
            loss.backward()
            optimizer.step()


def _checked_parameter(key: str, value: Any) -> NDArray[np.float64]:
    """A raw GPyTorch parameter (finite) or constraint bound (may be infinite, not NaN)."""
    if "_constraint." not in key:
        return checked_array(key, value)
    array = np.asarray(value)
    if array.dtype.kind not in "iuf" or np.any(np.isnan(array)):
        raise ValueError(f"{key} must be real numbers (not NaN), got {array}")
    return array.astype(np.float64)


def _build(train_x: torch.Tensor, train_y: torch.Tensor) -> BatchIndependentGP:
    n = int(train_y.shape[0])
    likelihood = gpytorch.likelihoods.GaussianLikelihood(
        batch_shape=torch.Size([n]),
        noise_constraint=gpytorch.constraints.GreaterThan(1e-6),
    )
    model = BatchIndependentGP(train_x.expand(n, -1, -1), train_y, likelihood)
    return model.double()


def fit_gp(
    inputs: ArrayLike,
    targets: ArrayLike,
    input_scales: ArrayLike,
    config: GPFitConfig | None = None,
) -> IndependentGP:
    """Fit an exact GP with one output per joint to ``targets`` (m, n) at ``inputs`` (m, d).

    A random subset of at most ``config.n_max`` points is used for the hyperparameters and
    for prediction. Hyperparameters start at lengthscale 1 (scaled units), outputscale 1 and
    noise 1e-2 (standardised targets).
    """
    config = config if config is not None else GPFitConfig()
    x = np.asarray(inputs, dtype=np.float64)
    y = np.asarray(targets, dtype=np.float64)
    scales = np.asarray(input_scales, dtype=np.float64)
    if x.ndim != 2 or y.ndim != 2 or y.shape[0] != len(x) or scales.shape != (x.shape[1],):
        raise ValueError(
            f"fit_gp needs inputs (m, d), targets (m, n), scales (d,); got {x.shape}, "
            f"{y.shape}, {scales.shape}"
        )
    if len(x) < 2 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError(f"fit_gp needs at least 2 finite samples, got {len(x)}")
    rng = np.random.default_rng(config.seed)
    subset = rng.permutation(len(x))[: config.n_max]
    x, y = x[subset], y[subset]
    mean, std = y.mean(axis=0), np.maximum(y.std(axis=0), 1e-9)
    train_x = torch.as_tensor(x / scales)
    train_y = torch.as_tensor(((y - mean) / std).T.copy())
    model = _build(train_x, train_y)
    model.likelihood.noise = 1e-2
    maximise_marginal_likelihood(model, train_y, config.iterations, config.learning_rate)
    return IndependentGP(model, scales, mean, std)


def triangular_inverse(L: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
    """``L^-1`` (k, n, n) of lower-triangular ``L`` (k, n, n) by LAPACK's ``dtrtri`` (it knows the
    matrix is triangular, which ``np.linalg.inv`` does not)

    Raises:
        numpy.linalg.LinAlgError: if a diagonal entry is zero.
    """
    out = np.empty(L.shape)
    for i, factor in enumerate(L):
        inverse, info = dtrtri(factor, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"singular triangular factor (dtrtri info {info})")
        out[i] = inverse
    return out
