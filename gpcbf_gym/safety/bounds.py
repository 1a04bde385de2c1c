"""What the filter needs from an uncertainty source: bounds on a HOCBF row's error terms.

For a barrier gradient row ``a = grad_b`` (1x6) the second-order condition contains ``a Da(x)`` and
``a Dm(x) u``. Every uncertainty source (nominal, oracle, the GP models in
:mod:`gpcbf_gym.learning`) returns, per row, bounds of the form

    a Da  >=  drift_lower                  a Dm u  >=  m^T u - rho^T |u|      (rho >= 0)

or, from a source that can centre its bound at a torque ``u_c`` (the affine-kernel GP, asked
with ``centre=u_c``), one bound on their sum that is exact at ``u_c``,

    a (Da + Dm u)  >=  drift_lower + m^T u - rho^T |u - u_c|.

Both are linear in ``u`` up to the ``|.|`` term, so the filter's QP keeps one form.

These types live in the filter core so that ``gpcbf_gym.safety`` needs no learning code, no
environment and no simulator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class RowBounds:
    """Bounds on the error terms of ``k`` HOCBF rows (see the module docstring).

    Attributes:
        drift_lower: (k,) lower bound on ``a Da``, m^2/s^2.
        m: (k, 6) centre of the ``a Dm`` interval, m^2/s^2 per Nm.
        rho: (k, 6) half-width of the ``a Dm`` interval (>= 0).
        sig_a: (6,) drift GP standard deviations at ``x`` (GP mode only), rad/s^2.
        sig_d: (6, 6) total GP standard deviations, row ``j`` at ``z_j`` (interval GP only).
        sig_dm: (6, 6) posterior std of ``Dm`` (output ``i``, torque ``j``), rad/s^2 per Nm
            (affine GP only).
        drift_spread: (k,) how far ``drift_lower`` lies below the drift's estimate (the
            ``k_delta`` standard deviations; with a centre, of the whole error at ``u_c``),
            m^2/s^2; None: 0 (no uncertainty in the drift).
        centre: (6,) ``u_c``, Nm, where the bound is centred; None: zero.
        cone: the exact bound, when the source has one: ``(mean (k, 7), cov (k, 7, 7), k_delta)``
            of ``a Delta(x, u) = beta^T [1, u]``, whose lower bound is the second-order cone
            ``mean [1, u] - k_delta sqrt([1, u]^T cov [1, u])`` (:meth:`cone_lower`).
    """

    drift_lower: NDArray[np.float64]
    m: NDArray[np.float64]
    rho: NDArray[np.float64]
    sig_a: NDArray[np.float64] | None = None
    sig_d: NDArray[np.float64] | None = None
    sig_dm: NDArray[np.float64] | None = None
    drift_spread: NDArray[np.float64] | None = None
    centre: NDArray[np.float64] | None = None
    cone: tuple[NDArray[np.float64], NDArray[np.float64], float] | None = None

    def cone_lower(self, u: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """(k,) the exact (second-order cone) lower bound at ``u`` (6,) Nm, or None."""
        if self.cone is None:
            return None
        mean, cov, k = self.cone
        y = np.concatenate([[1.0], u])
        var = np.einsum("j,kjl,l->k", y, cov, y)
        return np.asarray(mean @ y - k * np.sqrt(np.maximum(var, 0.0)))

    def lower(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """(k,) the lower bound on ``a (Da + Dm u)`` at torque ``u`` (6,) Nm."""
        offset = u if self.centre is None else u - self.centre
        return np.asarray(self.drift_lower + self.m @ u - self.rho @ np.abs(offset))


@dataclass(frozen=True)
class ScreenTerms:
    """A screening source's bounds on the error terms ``A_i Delta(x, u)`` of ``k`` rows at one
    state and one torque ``u`` (the filter's screen, ``FilterConfig.screen``), each at most the
    source's posterior's.

    Attributes:
        lower: (k,) the bound in the filter's row form (:class:`RowBounds` centred at ``u``,
            where it equals the cone, or at zero), the one the screen decides with.
        cone: (k,) the chance constraint's own (second-order cone) bound at ``u``, ``>= lower``
            (the report's ``error_lower``).
        sig_a: (6,) standard deviations of ``Da``, rad/s^2, never below the posterior's (the
            source says which covariance they come from).
        sig_dm: (6, 6) standard deviations of ``Dm`` (output ``i``, torque ``j``), rad/s^2
            per Nm, the same.
        level: the source's screening level (its covariance), None if it does not say.
        bounded_mean: whether the bounds rest on an interval for the posterior mean (from a
            nearby state's) rather than the mean itself.
    """

    lower: NDArray[np.float64]
    cone: NDArray[np.float64]
    sig_a: NDArray[np.float64]
    sig_dm: NDArray[np.float64]
    level: int | None = None
    bounded_mean: bool = False


class UncertaintySource(Protocol):
    """Anything that bounds the error terms of HOCBF rows ``A`` (k, 6) at a state ``x`` (12,).

    A source that can centre its bound also accepts ``centre`` (6,) Nm and ``gradient`` (bool)
    as keywords and says so with ``centres = True``; the filter asks only those.
    """

    mode: str

    def row_bounds(
        self, x: NDArray[np.float64], A: NDArray[np.float64], k_delta: float | None = None
    ) -> RowBounds: ...


def cone_bounds(
    beta: NDArray[np.float64],
    cov: NDArray[np.float64],
    k_delta: float,
    centre: NDArray[np.float64] | None = None,
    gradient: bool = False,
    sig_a: NDArray[np.float64] | None = None,
    sig_dm: NDArray[np.float64] | None = None,
) -> RowBounds:
    """Row bounds from an exact Gaussian row posterior ``a Delta(x, u) ~ N(beta^T y, y^T S y)``,
    ``y = [1, u]``, for ``k`` rows: ``beta`` (k, 7), ``cov`` (k, 7, 7) (``S``, positive
    semi-definite). The chance constraint is the second-order cone ``beta^T y - k ||R y||``
    (``R^T R = S``); the returned bound is an inner approximation of it in the filter's row
    form (:class:`RowBounds`, ``cone`` set):

    * no ``centre``: the triangle inequality at zero, ``||R y|| <= sum_j s_j |y_j|``
      (``s_j = sqrt(S_jj)``);
    * ``centre`` ``u_c``: ``||R y|| <= ||R y_c|| + sum_j s_j |u_j - u_c,j|``, exact at ``u_c``;
    * ``gradient`` too: the tangent, ``||R y|| <= phi + g^T (y - y_c) + sum_j t_j |u_j - u_c,j|``
      with ``phi = ||R y_c||``, ``g = S y_c / phi``, ``t_j^2 = S_jj - g_j^2``: valid where the
      tangent's value ``phi + g^T (y - y_c)`` is >= 0 (``sqrt(a^2 + b^2) <= a + |b|`` for
      ``a >= 0``), so an answer must be checked with :meth:`RowBounds.cone_lower`.

    ``sig_a``, ``sig_dm`` are passed through to the result (:class:`RowBounds`).
    """
    k = float(k_delta)
    std = np.sqrt(np.maximum(np.einsum("kjj->kj", cov), 0.0))  # (k, 7)
    m, rho = beta[:, 1:], k * std[:, 1:]
    if centre is None:
        spread = k * std[:, 0]
    else:  # k ||R y_c||: the whole error's spread at u_c
        centre = np.asarray(centre, dtype=np.float64)
        y = np.concatenate([[1.0], centre])
        phi = np.sqrt(np.maximum(np.einsum("j,kjl,l->k", y, cov, y), 1e-300))
        spread = k * phi
        if gradient:
            g = np.einsum("kjl,l->kj", cov, y) / phi[:, None]
            t = np.sqrt(np.maximum(np.einsum("kjj->kj", cov) - g**2, 0.0))
            spread = spread - k * g[:, 1:] @ centre
            m, rho = m - k * g[:, 1:], k * t[:, 1:]
    return RowBounds(
        drift_lower=beta[:, 0] - spread,
        m=m,
        rho=rho,
        drift_spread=spread,
        centre=None if centre is None else centre.copy(),
        cone=(beta, cov, k),
        sig_a=sig_a,
        sig_dm=sig_dm,
    )
