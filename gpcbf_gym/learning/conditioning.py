"""Condition the affine-kernel GP on the closed loop's latest samples, exactly and cheaply.

The GP is fitted once on collected data (``N`` points, cached ``L^-1`` and ``alpha``). While the
filter runs, each control period yields one more sample of the model error where the controller
actually goes: the state ``x_t``, the applied torque ``u_t`` and the measured acceleration give
``r_t = qdd_t - f0_low(x_t) - g0_low(x_t) u_t`` (:meth:`GPHOCBFFilter.observe
<gpcbf_gym.safety.GPHOCBFFilter.observe>`). A :class:`ConditioningWindow` keeps the last ``m`` of
them and makes :meth:`AffineGP.posterior <gpcbf_gym.learning.affine_gp.AffineGP.posterior>` the
**exact posterior given the training data and the window** (same hyperparameters), by a block
update of the training-data posterior rather than a new factorisation. Per output ``i``, in the
GP's standardised units, with ``K_i`` the compound kernel, ``v_w = L^-1 K_i(X, w)`` and the
window's observations ``t_w`` (noise ``s_i^2``, the fitted one):

    P_ww'   = K_i(w, w') - v_w^T v_w'                      (training-data posterior, latent)
    S       = P + s_i^2 I,   e_w = t_w - mu_i(w)            (its prediction of the window)
    Q_jw    = y_wj k_ij(x, x_w) - V_j^T v_w                 (query coefficient j vs window)
    mean_j += Q_j S^-1 e,    cov_jl -= Q_j S^-1 Q_l^T

which is the Schur complement of the joint Gaussian: a posterior given more data, never a
shortcut, so its variance is the exact GP's on ``N + m`` points. Cost: ``6 N`` kernel values and
one ``(6, N, N)`` product per added sample, ``6 m^3 / 3`` to refactor ``S``, and ``6 x 7 x N x m``
per query (0.8 Mflop at ``N = 400``, ``m = 50``). Adding a sample only stores it, with its
``O(N)`` row ``K_i(X, w)`` if the filter's query at that state left its kernel values cached; the
rest (that row if not, its kernel values with the window, its features and its rows of ``P``)
waits for the next query that reads the window, which computes them for every sample added
since at once (a filter that screened those steps never asked), so a sample that leaves the
ring before any query reads it costs nothing. The window is a ring: the oldest sample leaves
when a new one arrives (a GP's posterior does not depend on the data's order).

Measured (``benchmarks/random_scenarios.py``): on the Reach scenario with the largest
correction over the oracle's, a 50-sample window (every other step, the last 0.2 s) halved
gp's mean correction (0.287 -> 0.144 Nm; the oracle's 0.134) with the tool still out.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.learning.gp import LOG_TINY, checked_array, cholesky_factors

if TYPE_CHECKING:
    from gpcbf_gym.learning.affine_gp import AffineGP


class RowSource(Protocol):
    """What a window reads of the training-data posterior (the exact GP, or a sound
    approximation of it): the query rows ``(Q, C, V)`` with ``V^T V`` the covariance reduction,
    the same map for any training-covariance columns, and a counter that changes with it."""

    version: int

    @property
    def n_features(self) -> int: ...

    def training_rows(
        self, x: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]: ...

    def features(self, c: NDArray[np.float64]) -> NDArray[np.float64]: ...


class ConditioningWindow:
    """The last ``size`` samples ``(x, u, r)`` an :class:`AffineGP` is conditioned on.

    Args:
        gp: the fitted GP (its factors are read, never changed).
        size: how many samples to keep (>= 1).
        source: where the training-data posterior's rows come from: the GP itself (exact,
            ``V = L^-1 C^T``) or a sound approximation of it with the same interface
            (:class:`RowSource`; :class:`~gpcbf_gym.learning.anchored.AnchoredProjection`),
            whose feature space may change between calls (the window re-projects its samples
            then).

    Raises:
        ValueError: if ``size < 1``, or ``source`` belongs to another GP.
    """

    def __init__(self, gp: AffineGP, size: int, source: RowSource | None = None) -> None:
        if int(size) != size or size < 1:
            raise ValueError(f"a conditioning window needs size >= 1, got {size}")
        self.gp, self.size = gp, int(size)
        self.source: RowSource = gp if source is None else source
        if getattr(self.source, "gp", gp) is not gp:
            raise ValueError("the row source belongs to another GP")
        self._basis = self.source.version
        self._new_basis = False
        n, n_train, d = gp.n_joints, gp.n_train, 2 * gp.n_joints
        self._Wn = np.zeros((n, gp.n_coefficients, self.size, d))  # states / lengthscale
        self._Wsq = np.zeros((n, gp.n_coefficients, self.size))  # their squared norms
        self._Yw = np.zeros((gp.n_coefficients, self.size))  # y = [1, u / s] per sample
        self._c = np.zeros((n, n_train, self.size))  # K(X, w): to re-project
        self._V = np.zeros((self.gp.n_joints, self.source.n_features, self.size))  # L^-1 K(X, w)
        self._e = np.zeros((n, self.size))  # t_w - mu(w)
        self._P = np.zeros((n, self.size, self.size))  # latent posterior cov of window
        self._K = np.zeros((n, self.size, self.size))  # its prior cov K(w, w'): kept,
        # since it does not depend on the feature space (a re-projection needs only V_w)
        self._x = np.zeros((self.size, d))  # the samples' states
        self._t = np.zeros((n, self.size))  # the observations t_w (standardised)
        self._pending = np.zeros(self.size, dtype=bool)  # V_w and P not computed yet
        self._unrowed = np.zeros(self.size, dtype=bool)  # nor K(X, w) and e_w
        self._unkerneled = np.zeros(self.size, dtype=bool)  # nor K(w, .), nor the normalised w
        self._ids = np.full(self.size, -1, dtype=np.int64)  # each slot's sample's serial number
        self._serial = 0
        self._count, self._next = 0, 0
        self._factor: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        attach = getattr(self.source, "attach", None)
        if attach is not None:  # the source may project the samples onto its next basis
            attach(self.columns)
        self.version = 0
        """Changes whenever the window does (a key for caches of the posterior)."""
        self.failures = 0
        """Times the window's covariance could not be factorised (it was then cleared)."""

    def __len__(self) -> int:
        """Samples in the window now (at most ``size``)."""
        return self._count

    def clear(self) -> None:
        """Forget every sample (e.g. at an episode's start)."""
        self._count, self._next, self._factor = 0, 0, None
        self.version += 1

    def add(self, x: ArrayLike, u: ArrayLike, r: ArrayLike) -> None:
        """Add the sample ``r`` (6,) rad/s^2 of the model error at state ``x`` (12,) under torque
        ``u`` (6,) Nm, replacing the oldest one if the window is full.

        Raises:
            ValueError: naming the argument, for a misshapen or non-finite one.
        """
        gp = self.gp
        n = gp.n_joints
        x = checked_array("x", x, (2 * n,))
        u = checked_array("u", u, (n,))
        r = checked_array("r", r, (n,))
        V: NDArray[np.float64] | None
        y = gp.kernel_coordinates(u)
        if self.source is gp:  # the rows if the filter computed them (not if it screened)
            c = gp.cached_compound_row(x, y)  # K_i(X, w) = sum_j y_j c_ij, or None
            V = None if c is None else gp.cached_features(x)
        else:
            _, C, V = self.source.training_rows(x)
            c = np.einsum("ijn,j->in", C, y)
        self._sync()  # the rows may have come in a new feature space
        slot = self._next
        self._ids[slot], self._serial = self._serial, self._serial + 1
        self._x[slot] = x
        self._Yw[:, slot] = y
        self._t[:, slot] = (r - gp.target_mean) / gp.target_std
        self._unkerneled[slot] = True  # K(w, .) and P's row: at the next query (_integrate)
        self._unrowed[slot] = c is None  # K(X, w) too: a sample replaced first never costs it
        if c is not None:
            self._set_rows(np.array([slot]), c[:, :, None])
        if V is None:  # L^-1 K(X, w) later too, for every such sample at once
            self._pending[slot] = True
        else:
            self._V[:, :, slot] = V @ y  # L^-1 K_i(X, w)
            self._pending[slot] = False
        self._count, self._next = min(self._count + 1, self.size), (slot + 1) % self.size
        self._factor = None
        self.version += 1

    def columns(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The samples whose rows are known, as ``(ids (n,), K(X, w) (6, N, n))`` (copies): for
        a source that projects them onto its next basis ahead of time (``attach``)."""
        rowed = np.flatnonzero(~self._unrowed[: self._count])
        return self._ids[rowed].copy(), self._c[:, :, rowed].copy()

    def correct(
        self,
        Qn: NDArray[np.float64],
        V: NDArray[np.float64],
        mean: NDArray[np.float64],
        cov: NDArray[np.float64],
    ) -> None:
        """Update, in place, the training-data posterior ``mean`` (6, 7) and ``cov`` (6, 7, 7)
        (standardised) at the query ``Qn`` (6, 7, 1, d) with ``V = L^-1 C^T`` (6, N, 7) (or
        the row source's features) to the posterior given the window too (module docstring)."""
        self._sync()
        self._integrate()
        factor = self._factorised() if self._count else None
        if factor is None:
            return
        L_inv, whitened = factor
        n = self._count
        k = self._kernel(Qn, np.arange(n))[:, :, 0, :]  # (6, 7, n)
        Q = k * self._Yw[None, :, :n] - V.transpose(0, 2, 1) @ self._V[:, :, :n]
        Z = L_inv @ Q.transpose(0, 2, 1)  # (6, n, 7)
        mean += np.einsum("inj,in->ij", Z, whitened)
        cov -= Z.transpose(0, 2, 1) @ Z

    def _integrate(self) -> None:
        """Complete the samples added since the last query: the rows ``K(X, w)`` and
        innovations of those added without their state's kernel values cached, their kernel
        values with the window (``K(w, w')``, one kernel evaluation for all of them), ``V_w =
        L^-1 K(X, w)`` of those added without the query's features (their state was screened,
        :meth:`GPHOCBFFilter.filter <gpcbf_gym.safety.GPHOCBFFilter.filter>`, or the feature
        space changed: one triangular product for all of them, which costs about what one
        sample's does, the product reading ``L^-1`` once either way) and their rows of ``P``.
        A sample the ring replaces before a query reads it costs no kernel value at all."""
        n = self._count
        unrowed = np.flatnonzero(self._unrowed[:n])
        if len(unrowed):  # their state was screened: no kernel values at X were cached
            self._set_rows(unrowed, self.gp.compound_rows(self._x[unrowed], self._Yw[:, unrowed].T))
            self._unrowed[unrowed] = False
        stale_mask, pending_mask = self._unkerneled[:n], self._pending[:n]
        redo = np.flatnonzero(stale_mask | pending_mask)
        if not len(redo) and not self._new_basis:
            return
        stale = np.flatnonzero(stale_mask)
        if len(stale):
            Qn = self.gp.normalised_query_many(self._x[stale])  # (6, 7, s, d)
            self._Wn[:, :, stale] = Qn
            self._Wsq[:, :, stale] = np.einsum("ijsd,ijsd->ijs", Qn, Qn)
            k = self._kernel(Qn, np.arange(n))  # (6, 7, s, n)
            kw = np.einsum("ijsw,js,jw->isw", k, self._Yw[:, stale], self._Yw[:, :n])
            self._K[:, stale, :n] = kw
            self._K[:, :n, stale] = kw.transpose(0, 2, 1)
            stale_mask[:] = False
        pending = np.flatnonzero(pending_mask)
        if len(pending):
            self._V[:, :, pending] = self.source.features(self._c[:, :, pending])
            pending_mask[:] = False
        V = self._V[:, :, :n]
        if len(redo) == n or self._new_basis:  # a new feature space: every row, one product
            self._new_basis = False
            self._P[:, :n, :n] = self._K[:, :n, :n] - V.transpose(0, 2, 1) @ V
        else:
            rows = self._K[:, redo, :n] - V[:, :, redo].transpose(0, 2, 1) @ V
            self._P[:, redo, :n] = rows
            self._P[:, :n, redo] = rows.transpose(0, 2, 1)
        self._factor = None

    def _set_rows(self, slots: NDArray[np.intp], c: NDArray[np.float64]) -> None:
        """Store the samples ``slots``' rows ``K_i(X, w)`` (6, N, s) and their innovations
        ``e_w = t_w - mu_i(w)`` under the training data."""
        gp = self.gp
        self._c[:, :, slots] = c
        mean = np.einsum("ins,in->is", c, gp.alpha) + gp.prior_mean[:, None]
        self._e[:, slots] = self._t[:, slots] - mean

    def _sync(self) -> None:
        """If the row source's feature space changed, mark every sample for re-projection
        (``V_w`` and its rows of ``P`` in the new features, at the next :meth:`_integrate`)."""
        version = self.source.version
        if version == self._basis:
            return
        self._basis = version
        self._new_basis = True  # every row of P again, also of samples projected ahead
        self._V = np.zeros((self.gp.n_joints, self.source.n_features, self.size))
        self._pending[: self._count] = True
        prefetched = getattr(self.source, "prefetched", None)
        if prefetched is not None and prefetched[0] == version:  # projected in the worker
            ids, features = prefetched[1], prefetched[2]
            where = {int(sample): j for j, sample in enumerate(ids)}
            for slot in range(self._count):
                j = where.get(int(self._ids[slot]))
                if j is not None and not self._unrowed[slot]:
                    self._V[:, :, slot] = features[:, :, j]
                    self._pending[slot] = False
        self._factor = None
        self.version += 1

    def _factorised(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """``S^-1/2`` (6, n, n) and ``S^-1/2 e`` (6, n), refactored after every change; None
        (and the window cleared, so the training-data posterior stands) if rounding made ``S``
        indefinite, counted in :attr:`failures`."""
        if self._factor is None:
            n = self._count
            P = self._P[:, :n, :n]
            try:
                _, L_inv = cholesky_factors(0.5 * (P + P.transpose(0, 2, 1)), self.gp.noise)
            except ValueError:
                self.failures += 1
                self.clear()
                return None
            self._factor = (L_inv, np.einsum("iab,ib->ia", L_inv, self._e[:, :n]))
        return self._factor

    def _kernel(self, Qn: NDArray[np.float64], slots: NDArray[np.intp]) -> NDArray[np.float64]:
        """``k_ij(x, x_w)`` (6, 7, q, len(slots)) for normalised queries ``Qn`` (6, 7, q, d)."""
        W = self._Wn[:, :, slots]  # squared distances as norms and a product: no (.., d) temp
        sq = np.einsum("ijqd,ijqd->ijq", Qn, Qn)[..., None] + self._Wsq[:, :, None, slots]
        sq -= 2.0 * (Qn @ W.swapaxes(-1, -2))
        np.clip(sq, 0.0, -2.0 * LOG_TINY, out=sq)  # no subnormal results: 100x slower
        return np.asarray(self.gp.outputscale[:, :, None, None] * np.exp(-0.5 * sq))
