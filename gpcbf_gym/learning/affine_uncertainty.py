"""Row bounds from the exact posterior of ``a Delta(x, u)`` (the affine-kernel GP).

For a row ``a`` (6,) the posterior of ``a Delta(x, u) = beta_a^T [1, u]`` is Gaussian with mean
``beta_a^T [1, u]`` and variance ``[1, u]^T S_a [1, u]`` (:class:`~gpcbf_gym.learning.affine_gp.
AffinePosterior`): one posterior for every torque, from both kinds of samples. The chance
constraint at ``k_delta`` standard deviations is the second-order cone
``beta_a^T [1, u] - k_delta ||S_a^1/2 [1, u]|| >= ...``; this source bounds it from inside by
the triangle inequality on standard deviations (``std(sum_j y_j e_j) <= sum_j |y_j| std(e_j)``),

    a Delta(x, u)  >=  beta_a0 - k_delta sqrt(S_a,00)  +  beta_a,u^T u  -  k_delta s_a^T |u|,
    s_a,j = sqrt(S_a,jj),

which is the filter's row form (``drift_lower``, ``m``, ``rho``), so the fast QP path, the
certificate and the polish apply unchanged. It is never tighter than the exact cone (at most
``sqrt(7)`` wider) and, unlike the interval bound of :class:`~gpcbf_gym.learning.GPUncertainty`,
divides no GP error by a query torque and sums no per-output bounds: the outputs combine
exactly (``S_a = sum_i a_i^2 S_i``).

**Centred at a torque** ``u_c`` (``row_bounds(..., centre=u_c)``, the filter's default at the
clipped nominal torque): with ``y = [1, u]``, ``y_c = [1, u_c]`` and ``R = S_a^1/2``,

    ||R y||  <=  ||R y_c|| + ||R (y - y_c)||  <=  ||R y_c|| + sum_j s_a,j |u_j - u_c,j|,

so ``a Delta(x, u) >= beta_a^T y_c - k ||R y_c|| + beta_a,u^T (u - u_c) - k s_a^T |u - u_c|``:
the same row form with the ``|.|`` term centred, **equal to the exact cone at** ``u_c`` and
losing at most ``k sum_j s_a,j |u_j - u_c,j|`` to it elsewhere. Near the data the coefficients'
errors are strongly correlated (the data pin ``Da + Dm u`` at the torques they saw, not each
coefficient), which the triangle inequality at zero throws away: on the demo's active steps it
was 2.4x (median; 2.2-2.7x p10-p90) the exact cone's standard deviation at the applied torque
(``1368ca3:benchmarks/cone_gap.py``).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any, Protocol, TypeVar, cast

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.learning.affine_gp import (
    AffineGP,
    AffineGPFitConfig,
    AffinePosterior,
    fit_affine_gp,
)
from gpcbf_gym.learning.anchored import POSTERIORS, AnchoredConfig, AnchoredProjection
from gpcbf_gym.learning.conditioning import ConditioningWindow
from gpcbf_gym.learning.dataset import UncertaintyDataset
from gpcbf_gym.learning.model_file import prefixed, read_model_file, write_model_file
from gpcbf_gym.learning.uncertainty import RowBounds
from gpcbf_gym.robot._validate import nonnegative
from gpcbf_gym.safety.bounds import ScreenTerms, cone_bounds

_Model = TypeVar("_Model")


class AffinePosteriorModel(Protocol):
    """A posterior of the affine GP's coefficients at a state: the exact GP
    (:class:`~gpcbf_gym.learning.affine_gp.AffineGP`) or a sound approximation of it (never a
    smaller covariance: :class:`~gpcbf_gym.learning.anchored.AnchoredProjection`)."""

    def posterior(
        self, x: NDArray[np.float64], window: ConditioningWindow | None = None
    ) -> AffinePosterior: ...

    def reset(self) -> None: ...


@dataclass
class AffineGPUncertainty:
    """Bounds on the drift and input-gain error from one affine-kernel GP.

    Attributes:
        gp: the fitted :class:`~gpcbf_gym.learning.affine_gp.AffineGP`.
        k_delta: standard deviations in the bounds (>= 0).
    """

    gp: AffineGP
    k_delta: float = 2.0
    mode: str = field(default="gp", init=False)
    centres: bool = field(default=True, init=False)
    """It can centre its bound (module docstring): the filter passes ``centre``."""

    window: ConditioningWindow | None = field(default=None, repr=False)
    """The closed-loop samples the posterior is also conditioned on (None: the training data
    alone); make one with :meth:`conditioned`."""

    approximation: AnchoredConfig | None = None
    """None: the exact posterior (:meth:`AffineGP.posterior`); an
    :class:`~gpcbf_gym.learning.anchored.AnchoredConfig`: the sound fast one (exact mean,
    covariance never below the exact, :class:`~gpcbf_gym.learning.anchored.AnchoredProjection`),
    whose anchors belong to this object (a filter makes its own copy)."""

    def __post_init__(self) -> None:
        nonnegative("k_delta", self.k_delta)
        if self.approximation is not None and not isinstance(self.approximation, AnchoredConfig):
            raise ValueError(
                f"approximation must be None or an AnchoredConfig, got {self.approximation!r}"
            )
        self.model: AffinePosteriorModel = (
            self.gp
            if self.approximation is None
            else AnchoredProjection(self.gp, self.approximation)
        )
        """The posterior the bounds are computed from (the GP, or its sound approximation)."""
        if self.window is not None:
            if self.window.gp is not self.gp:
                raise ValueError("the conditioning window belongs to another GP")
            if self.window.source is not self.model:
                raise ValueError("the conditioning window reads another posterior's rows")
        self._last: tuple[bytes, int, AffinePosterior] | None = None

    @property
    def robot(self) -> str:
        """The arm the GP was fitted on (:attr:`AffineGP.robot`)."""
        return self.gp.robot

    @property
    def n_joints(self) -> int:
        """``n``: the arm's joints."""
        return self.gp.n_joints

    @property
    def posterior_kind(self) -> str:
        """``"exact"`` or ``"anchored"`` (:data:`~gpcbf_gym.learning.anchored.POSTERIORS`)."""
        return "exact" if self.approximation is None else "anchored"

    @property
    def stateful(self) -> bool:
        """Whether the posterior depends on the states asked about before (the anchored one):
        a filter then makes its own copy (:meth:`conditioned`), window or not."""
        return self.approximation is not None

    # -- online conditioning (gpcbf_gym.learning.conditioning) ------------------------------
    def conditioned(self, size: int) -> AffineGPUncertainty:
        """A copy (sharing the fitted GP) whose posterior is also conditioned on the last
        ``size`` samples given to :meth:`observe` (``size = 0``: a plain copy, with anchors of
        its own for the anchored posterior): the filter makes one of its own, so that filters
        never share a window or anchors.

        Raises:
            ValueError: if ``size < 0``.
        """
        if int(size) != size or size < 0:
            raise ValueError(f"a conditioning window needs size >= 0, got {size}")
        copy = AffineGPUncertainty(self.gp, self.k_delta, approximation=self.approximation)
        if size > 0:
            source = copy.model if isinstance(copy.model, AnchoredProjection) else None
            copy.window = ConditioningWindow(self.gp, int(size), source=source)
        return copy

    @property
    def learns_online(self) -> bool:
        """Whether :meth:`observe` conditions the posterior (a window is attached)."""
        return self.window is not None

    def observe(
        self, x: NDArray[np.float64], u: NDArray[np.float64], r: NDArray[np.float64]
    ) -> None:
        """Condition on one more sample: model error ``r`` (6,) rad/s^2 measured at state ``x``
        (12,) under torque ``u`` (6,) Nm (a no-op without a window).

        Raises:
            ValueError: naming the argument, for a misshapen or non-finite one.
        """
        if self.window is not None:
            self.window.add(x, u, r)

    def forget(self) -> None:
        """Drop the window's samples and the anchored posterior's anchors (the training data
        stay): at an episode's start."""
        if self.window is not None:
            self.window.clear()
        self.model.reset()
        self._last = None

    @property
    def online_samples(self) -> int | None:
        """Samples in the window now, None without one."""
        return None if self.window is None else len(self.window)

    def row_bounds(
        self,
        x: NDArray[np.float64],
        A: NDArray[np.float64],
        k_delta: float | None = None,
        centre: NDArray[np.float64] | None = None,
        gradient: bool = False,
    ) -> RowBounds:
        """Bounds for rows ``A`` (k, 6) at ``x`` (12,); ``k_delta`` overrides :attr:`k_delta`;
        ``centre`` (6,) Nm centres the bound there (module docstring), else at zero;
        ``gradient`` (with a centre) takes the cone's tangent there (valid only where the
        tangent's value stays >= 0: check the answer with :meth:`RowBounds.cone_lower`)."""
        return self._bounds(self._posterior(x), A, k_delta, centre, gradient)

    screens: bool = field(default=True, init=False)
    """:meth:`screen_terms` answers, whatever the posterior: the screen certifies against the
    exact posterior given the training data (the anchored posterior shares its mean and is
    never tighter, so a torque it lets through meets the exact chance constraint the anchored
    rows approximate from the safe side)."""

    @property
    def screening_levels(self) -> int:
        """The levels of :meth:`screen_terms`, loosest first."""
        return self.gp.screening_levels

    def screen_terms(
        self,
        x: NDArray[np.float64],
        A: NDArray[np.float64],
        u: NDArray[np.float64],
        k_delta: float | None = None,
        centred: bool = True,
        level: int = 0,
    ) -> ScreenTerms:
        """The screen's bounds for rows ``A`` (k, 6) at state ``x`` (12,) and torque ``u`` (6,)
        Nm, from :meth:`AffineGP.screening_posterior` at ``level`` (the training data's exact
        mean; the prior's covariance, or at level 1 the covariance given a subset of the
        training points; no ``N^2`` product, the window not read) through
        :meth:`AffineGP.screening_moments`: the cone ``beta_a^T y - k sqrt(y^T S_a y)`` at ``y
        = [1, u]`` and, in the row form, the same (``centred``: :meth:`row_bounds` centred at
        ``u`` is exact there) or the triangle inequality at zero, ``beta_a^T y - k sum_j
        s_a,j |y_j|``. Every bound is at most that posterior's, so a torque whose rows hold
        with them meets the chance constraint of the posterior given the training data
        (``FilterConfig.screen``). The standard deviations reported are the level's (at zero,
        which needs them) or the GP prior's (``centred``: an upper bound on every posterior's
        that costs nothing; the level's coefficient variances would cost level 1 a product
        seven times the one it decides with).

        Raises:
            ValueError: for a ``level`` outside ``range(screening_levels)``, or a misshapen or
                non-finite ``x`` or ``u``.
        """
        if level not in range(self.screening_levels):
            raise ValueError(f"level must be in range({self.screening_levels}), got {level!r}")
        walk = self.screen_levels(x, A, u, k_delta, centred, bounded=False)
        return next(islice(walk, level, None))

    def screen_levels(
        self,
        x: NDArray[np.float64],
        A: NDArray[np.float64],
        u: NDArray[np.float64],
        k_delta: float | None = None,
        centred: bool = True,
        bounded: bool = True,
    ) -> Iterator[ScreenTerms]:
        """The screen's bounds at every step of :meth:`AffineGP.screening_walk`, cheapest
        first, each computed when asked for (the filter stops at the first whose rows hold):
        with ``bounded`` and a recent state's mean kept, first levels 0 and 2 with the mean
        bounded from it (``bounded_mean``: the rows' mean ``a^T mu`` minus ``|a|^T`` the
        interval's half-width; no kernel value at the N training points), then
        :meth:`screen_terms` at each level (the exact mean). Every one is at most the exact
        posterior's bound.

        Raises:
            ValueError: for a misshapen or non-finite ``x`` or ``u``.
        """
        k = self.k_delta if k_delta is None else k_delta
        squares = A * A  # S_a = sum_i a_i^2 S_i: the outputs are independent
        interval: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        y = np.empty(self.gp.n_coefficients)
        y[0] = 1.0
        for step in self.gp.screening_walk(x, u, not centred, bounded):
            if not step.bounded:
                mean_a = A @ step.mean  # (k,)
            elif interval is not None and interval[0] is step.mean:  # the walk's bounded steps
                mean_a = interval[1]  # share one interval: its rows' lower end once
            else:
                mean_a = A @ step.mean - np.abs(A) @ step.mean_error
                interval = (step.mean, mean_a)
            cone = mean_a - k * np.sqrt(np.maximum(squares @ step.variance, 0.0))
            if step.coefficients is None:  # centred: the row form is the cone; prior sigmas
                std = self.gp.prior_std
                yield ScreenTerms(cone, cone, std[:, 0], std[:, 1:], step.level, step.bounded)
                continue
            y[1:] = u  # the walk has checked u by now
            spread = np.sqrt(np.maximum(squares @ step.coefficients, 0.0)) @ np.abs(y)
            std = np.sqrt(np.maximum(step.coefficients, 0.0))
            yield ScreenTerms(
                mean_a - k * spread, cone, std[:, 0], std[:, 1:], step.level, step.bounded
            )

    def _bounds(
        self,
        posterior: AffinePosterior,
        A: NDArray[np.float64],
        k_delta: float | None,
        centre: NDArray[np.float64] | None,
        gradient: bool,
    ) -> RowBounds:
        k = self.k_delta if k_delta is None else k_delta
        beta, cov = posterior.row(A)
        per_output = np.sqrt(np.maximum(np.einsum("ijj->ij", posterior.cov), 0.0))  # (6, 7)
        return cone_bounds(beta, cov, k, centre, gradient, per_output[:, 0], per_output[:, 1:])

    def _posterior(self, x: NDArray[np.float64]) -> AffinePosterior:
        """The posterior at ``x`` (given the window too), cached for the last state and window
        (the filter asks several times per step)."""
        key = np.asarray(x, dtype=np.float64).tobytes()
        if self._last is None or self._last[:2] != (key, self._window_version()):
            posterior = self.model.posterior(x, self.window)  # may re-project the window
            self._last = (key, self._window_version(), posterior)
        return self._last[2]

    def _window_version(self) -> int:
        return -1 if self.window is None else self.window.version

    def predict_error(
        self, X: NDArray[np.float64], U: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], ...]:
        """Mean and std (n, 6) of ``Da`` and of ``Delta(x, u)`` along states ``X`` (n, 12) and
        torques ``U`` (n, 6) Nm (the posterior at each state, given the training data: the
        exact one, or the anchored one along ``X`` in order, from fresh anchors)."""
        out = np.zeros((4, len(X), self.gp.n_joints))
        model: AffinePosteriorModel = (
            self.gp
            if self.approximation is None
            else AnchoredProjection(self.gp, self.approximation)
        )
        for n, (x, u) in enumerate(zip(X, U, strict=True)):
            post = model.posterior(x)
            y = np.concatenate([[1.0], u])
            out[0, n], out[1, n] = post.mean[:, 0], np.sqrt(np.maximum(post.cov[:, 0, 0], 0))
            var = np.einsum("j,ijl,l->i", y, post.cov, y)
            out[2, n], out[3, n] = post.mean @ y, np.sqrt(np.maximum(var, 0.0))
        return out[0], out[1], out[2], out[3]

    def save(self, path: str | Path) -> None:
        """Write the GP to one file (kind ``"affine"``, atomically), with the posterior's kind
        (``posterior/kind``; files without it load as ``"exact"``) and its settings."""
        arrays = {f"gp/{key}": value for key, value in self.gp.state().items()}
        arrays["posterior/kind"] = np.array(self.posterior_kind)
        if self.approximation is not None:
            arrays["posterior/config"] = np.array(json.dumps(self.approximation.as_dict()))
        write_model_file(path, "affine", self.k_delta, arrays)

    @classmethod
    def load(cls, path: str | Path) -> AffineGPUncertainty:
        """Read a file written by :meth:`save`.

        Raises:
            FileNotFoundError: no such file.
            ValueError: the file is unreadable, of another format, version or kind, or an array
                is invalid (the message names it).
        """
        kind, k_delta, arrays = read_model_file(path)
        if kind != "affine":
            raise ValueError(f"{path} holds an {kind!r} model: use load_uncertainty")
        try:
            approximation = _approximation(prefixed(arrays, "posterior"))
        except (TypeError, ValueError) as error:
            raise ValueError(f"{path} is incomplete or invalid: posterior: {error}") from error
        try:
            gp = AffineGP.from_state(prefixed(arrays, "gp"))
        except (KeyError, RuntimeError, ValueError) as error:
            raise ValueError(f"{path} is incomplete or invalid: affine GP: {error}") from error
        return cls(gp, k_delta, approximation=approximation)


def _approximation(arrays: dict[str, NDArray[Any]]) -> AnchoredConfig | None:
    """The posterior settings of a model file's ``posterior/`` arrays (none: exact)."""
    kind = str(arrays["kind"]) if "kind" in arrays else "exact"
    if kind not in POSTERIORS:
        raise ValueError(f"kind {kind!r}, expected one of {POSTERIORS}")
    if kind == "exact":
        return None
    settings = json.loads(str(arrays["config"])) if "config" in arrays else {}
    if not isinstance(settings, dict):
        raise ValueError(f"config must be a JSON object, got {settings!r}")
    return AnchoredConfig(**settings)


def fit_affine_uncertainty(
    dataset: UncertaintyDataset,
    config: AffineGPFitConfig | None = None,
    k_delta: float = 2.0,
    approximation: AnchoredConfig | None = None,
) -> AffineGPUncertainty:
    """Fit the affine-kernel GP on both kinds of samples of ``dataset``: ``(x, 0, Da)`` and
    ``(x, u, Delta)``; its bounds from the exact posterior, or with ``approximation`` from the
    anchored one (:mod:`gpcbf_gym.learning.anchored`)."""
    x = np.vstack([dataset.drift_x, dataset.total_x])
    u = np.vstack([np.zeros_like(dataset.drift_r), dataset.total_u])
    r = np.vstack([dataset.drift_r, dataset.total_r])
    gp = fit_affine_gp(x, u, r, config, dataset.limits, dataset.robot)
    return AffineGPUncertainty(gp, k_delta, approximation=approximation)


def with_posterior(model: _Model, posterior: str | None) -> _Model:
    """``model`` answering from the posterior ``posterior`` (:data:`~gpcbf_gym.learning.
    anchored.POSTERIORS`; the default :class:`~gpcbf_gym.learning.anchored.AnchoredConfig` for
    ``"anchored"``), sharing its fitted GP; ``model`` itself if it already does, or if
    ``posterior`` is None (a model file's own tag stands).

    Raises:
        ValueError: an unknown ``posterior``, or one asked of a model without an affine GP
            (the interval GP has no posterior choice).
    """
    if posterior is None:
        return model
    if posterior not in POSTERIORS:
        raise ValueError(f"posterior must be one of {POSTERIORS}, got {posterior!r}")
    if not isinstance(model, AffineGPUncertainty):
        raise ValueError(f"a posterior choice needs an affine GP, got {type(model).__name__}")
    approximation = AnchoredConfig() if posterior == "anchored" else None
    if approximation == model.approximation:
        return model
    return cast(_Model, AffineGPUncertainty(model.gp, model.k_delta, approximation=approximation))
