"""Kernel values of one query against many points, as matrix products.

For ``r`` ARD RBF kernels ``k_r(x, x') = s_r exp(-|x - x'|^2_r / 2)`` (``|v|^2_r = sum_d w_rd
v_d^2``, ``w_rd = mask_rd / l_rd^2``) and fixed points ``x_a``, the exponents at a query ``x``
are

    log s_r - |x - x_a|^2_r / 2 = [w_r * x, -|x|^2_r / 2] . [x_a, 1] + (log s_r - |x_a|^2_r / 2),

one ``(r, d + 1) x (d + 1, n)`` product plus a cached ``(r, n)`` term; the exponentials are taken
in place. The kernels may be split into groups, each against its own points (the affine GP's
gain kernels are needed only at the samples with a torque): one product per group, the
query's weights and the clipping decision shared.

Exponents are clipped at :data:`~gpcbf_gym.learning.gp.LOG_TINY` (``exp(-600) = 3e-261``:
subnormal results cost a hundred times more) unless the query is near enough to every group's
points for none to be that low: within a precomputed radius of their centre in plain scaled
units, ``|x - c|^2 <= min_r reach_r^2 / max_d w_rd`` (``|x - x_a|_r <= |x - c|_r + |x_a -
c|_r``), one dot product per query.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.learning.gp import LOG_TINY


class KernelValues:
    """The values of ``r`` kernels between a query and fixed points (see the module docstring).

    Args:
        inverse_lengthscales_sq: (r, d) ``w_r = mask_r / l_r^2`` (scaled units).
        log_outputscales: (r,) ``log s_r``.
        groups: ``(rows, points)`` pairs: the kernels ``rows`` (a slice of the ``r``) against
            ``points`` (n_k, d), scaled units (``n_k`` may be 0).
        centre: (d,) where the clipping radius is measured from (e.g. the points' mean).
    """

    def __init__(
        self,
        inverse_lengthscales_sq: NDArray[np.float64],
        log_outputscales: NDArray[np.float64],
        groups: Sequence[tuple[slice, NDArray[np.float64]]],
        centre: NDArray[np.float64],
    ) -> None:
        self._weights = np.ascontiguousarray(inverse_lengthscales_sq)  # (r, d)
        self._centre = np.asarray(centre, dtype=np.float64)
        self._rows = tuple(rows for rows, _ in groups)
        self._points_1: list[NDArray[np.float64]] = []  # (d + 1, n_k) each
        self._log_offset: list[NDArray[np.float64]] = []  # (r_k, n_k) each
        radius_sq = np.inf  # no clip needed for |x - c|^2 below it
        for rows, points in groups:
            w, log_s = self._weights[rows], log_outputscales[rows]
            n = len(points)
            self._points_1.append(np.ascontiguousarray(np.vstack([points.T, np.ones((1, n))])))
            self._log_offset.append(
                np.ascontiguousarray(log_s[:, None] - 0.5 * (w @ (points * points).T))
            )
            spread = w @ ((points - self._centre) ** 2).T  # (r_k, n_k)
            far = np.sqrt(spread.max(axis=1)) if n else np.zeros(len(w))
            reach = np.sqrt(2.0 * (log_s - LOG_TINY)) - far  # in each kernel's metric
            widest = w.max(axis=1)  # |v|_r^2 <= widest_r |v|^2
            plain = np.where(reach > 0.0, reach**2, -1.0) / np.maximum(widest, 1e-300)
            radius_sq = min(radius_sq, float(plain.min(initial=np.inf)))
        self._radius_sq = radius_sq

    def values(self, scaled: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """``k_r(x, x_a)`` at the query ``scaled`` (d,) (scaled units; finite, not checked):
        one (r_k, n_k) array per group, equal to the kernels written out to rounding, never
        subnormal."""
        r, d = self._weights.shape
        product = np.empty((r, d + 1))
        np.multiply(self._weights, scaled, out=product[:, :-1])  # w_rd x_d
        product[:, -1] = -0.5 * (product[:, :-1] @ scaled)
        offset = scaled - self._centre
        clip = bool(offset @ offset > self._radius_sq)
        out = []
        for rows, points_1, log_offset in zip(
            self._rows, self._points_1, self._log_offset, strict=True
        ):
            e = product[rows] @ points_1  # (r_k, n_k)
            e += log_offset
            if clip:
                np.maximum(e, LOG_TINY, out=e)
            np.exp(e, out=e)
            out.append(e)
        return tuple(out)
