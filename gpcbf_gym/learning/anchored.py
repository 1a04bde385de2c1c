"""A sound fast posterior for the affine-kernel GP: the exact mean, a covariance never below the
exact one, at ``O(N r)`` per step instead of ``O(N^2)``.

The exact posterior covariance of the seven coefficients of output ``i`` at a state is
``S = P - C A^-1 C^T`` (``P`` the prior, ``C`` (7, N) the coefficients' covariances with the
training targets, ``A = K + s^2 I``); each step reads the cached ``L^-1`` (N x N per output), which
is memory-bound (``make bench``: 5 ms at N = 1000). For any basis ``W`` (N x r),
``W (W^T A W)^+ W^T <= A^-1`` in the PSD order (``A^1/2 W (W^T A W)^+ W^T A^1/2`` is an orthogonal
projector), so the **Galerkin covariance**

    S_W = P - (W^T C^T)^T (W^T A W)^+ (W^T C^T)  >=  S

is never below the exact one (NOTES section 8), for every ``W``. It equals ``S`` wherever the
query's ``A^-1 C^T`` lies in the span of ``W``. :class:`AnchoredProjection` takes ``W = A^-1
C(z)^T`` over the last few **anchor** states ``z`` the filter asked about (7 columns each, exact
at an anchor), adds a new anchor every ``refresh_steps`` queries or when the state has moved
``refresh_distance`` from the newest (the ``O(N^2)`` product, once per anchor), and per query
evaluates the kernel rows against all N points (``O(N)``), projects them (``O(N r)``) and keeps
the exact mean ``C A^-1 (y - m)``. Numerically, the basis is formed as the exact path does its
products, through the cached ``L^-1`` (two triangular products per anchor): ``V_z = L^-1 C(z)^T``
and ``B = L^-T V_z``, so that the Gram ``W^T A W = V_Z^T V_Z`` is a sum of squares, PSD to
rounding; the Gram of anchors a few steps apart is nearly singular, and its eigenvalues below
``rtol`` times the largest are dropped, a Galerkin projection on a smaller basis (still sound).
The covariance is then the squared norm of the projection of ``L^-1 C^T`` onto the span of
``V_Z``, never more than the exact ``||L^-1 C^T||^2`` (``tests/test_anchored.py`` checks
``S_W >= S`` on states near and far from the data).

The covariance depends on the anchors, so on the states asked about before: a posterior along a
trajectory, deterministic for a given sequence of queries; :meth:`AnchoredProjection.reset`
(called by the filter's ``reset`` at an episode's start) forgets them.

With a :class:`~gpcbf_gym.learning.conditioning.ConditioningWindow` the window is conditioned on
exactly, on top of this covariance: conditioning a Gaussian on the same noisy samples keeps the
PSD order of the covariances, and the corrected mean is a linear estimate whose true error
covariance is below the one reported, so the pair stays sound.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg.blas import dtrmv

from gpcbf_gym.learning.gp import STATE_SCALE, checked_array
from gpcbf_gym.robot._validate import positive

if TYPE_CHECKING:
    from gpcbf_gym.learning.affine_gp import AffineGP, AffinePosterior
    from gpcbf_gym.learning.conditioning import ConditioningWindow


REFRESH_METRICS = ("scaled", "kernel")
"""``AnchoredConfig.refresh_metric``: how far the state is from the newest anchor."""
POSTERIORS = ("exact", "anchored")
"""``AffineGPUncertainty.posterior``: the exact posterior, or :class:`AnchoredProjection`."""


class _Anchor(NamedTuple):
    B: NDArray[np.float64]  # (6, N, 7) A^-1 C^T
    V: NDArray[np.float64]  # (6, N, 7) L^-1 C^T


class _Basis(NamedTuple):
    anchors: list[_Anchor]
    BRt: NDArray[np.float64]  # (6, r, N)


Columns = tuple[NDArray[np.int64], NDArray[np.float64]]
"""A window's samples as ``(ids (n,), c (6, N, n))``: their serial numbers and training
covariance columns ``K_i(X, w)``."""

PREFETCH_LEAD = 4
"""With ``lag > 0`` and a window attached, the window's samples are projected onto a pending
basis in the worker this many queries before the basis is due (``min`` with the lag), so that
at the due query only the samples added since (about two at the default stride) cost a product
on the control thread."""


@dataclass
class _Pending:
    due: int  # the query that takes the basis in
    basis: Future[_Basis] | _Basis
    window: Future[Columns] | Columns | None = None  # the window's samples projected onto it


@dataclass(frozen=True)
class AnchoredConfig:
    """How :class:`AnchoredProjection` keeps its basis.

    Attributes:
        anchors: anchor states in the basis (7 columns per output each), >= 1.
        refresh_steps: a new anchor after at most this many new states asked about, >= 1.
        refresh_distance: or as soon as the state is this far from the newest anchor, > 0:
            in scaled units (1 rad, 1 rad/s; Euclidean over the 12 entries) for
            ``refresh_metric = "scaled"``, in lengthscales for ``"kernel"``.
        refresh_metric: how that distance is measured: ``"scaled"``, or ``"kernel"``: the
            largest over the 42 coefficient kernels of the lengthscale-normalised distance
            (what the kernel's correlation with the anchor depends on: entries a kernel does
            not see, or sees with a long lengthscale, do not count).
        rtol: eigenvalues of the basis Gram below this times the largest are dropped, in
            (0, 1).
        lag: 0: a new anchor's ``O(N^2)`` product is computed at once, in the query that asks
            for it; ``lag > 0``: in a worker thread, and the basis takes it in at the
            ``lag``-th query after (waiting for it then if need be), so that the control loop
            does not pay for it while the other core does. The anchor is then placed at the
            state **predicted** for that query (:func:`predicted_state`: the last three
            queries extrapolated ``lag`` queries ahead), not at the state that asked for it,
            which the trajectory has left by then. Which basis answers which query depends on
            the queries alone, never on timing: runs stay reproducible.
    """

    anchors: int = 3
    refresh_steps: int = 10
    refresh_distance: float = 0.1
    rtol: float = 1e-9
    lag: int = 0
    refresh_metric: str = "scaled"

    def __post_init__(self) -> None:
        for name, least in (("anchors", 1), ("refresh_steps", 1), ("lag", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < least:
                raise ValueError(
                    f"AnchoredConfig.{name} must be an integer >= {least}, got {value}"
                )
        positive("AnchoredConfig.refresh_distance", self.refresh_distance)
        if self.refresh_metric not in REFRESH_METRICS:
            raise ValueError(
                f"AnchoredConfig.refresh_metric must be one of {REFRESH_METRICS}, got "
                f"{self.refresh_metric!r}"
            )
        if not (np.isfinite(self.rtol) and 0.0 < self.rtol < 1.0):
            raise ValueError(f"AnchoredConfig.rtol must be in (0, 1), got {self.rtol}")

    def as_dict(self) -> dict[str, float | str]:
        """The fields, for a model file or a results file."""
        return {
            "anchors": self.anchors,
            "refresh_steps": self.refresh_steps,
            "refresh_distance": self.refresh_distance,
            "rtol": self.rtol,
            "lag": self.lag,
            "refresh_metric": self.refresh_metric,
        }


def predicted_state(history: list[NDArray[np.float64]], lead: int) -> NDArray[np.float64]:
    """The state ``lead`` queries after the last of ``history`` (the last states asked about,
    oldest first, at least one), extrapolated from the last three by Newton's backward formula,
    ``x + lead d1 + lead (lead + 1) d2 / 2`` with ``d1 = x_t - x_t-1`` and
    ``d2 = x_t - 2 x_t-1 + x_t-2`` (exact on a quadratic; fewer terms with fewer states). Any
    anchor keeps the posterior sound; a predicted one is near the states the basis will answer
    for (docs/speed.md, "Predicted anchors")."""
    x = history[-1]
    if lead == 0 or len(history) == 1:
        return x
    d1 = x - history[-2]
    if len(history) == 2:
        return np.asarray(x + lead * d1)
    d2 = d1 - (history[-2] - history[-3])
    return np.asarray(x + lead * d1 + 0.5 * lead * (lead + 1) * d2)


class AnchoredProjection:
    """The Galerkin posterior of an :class:`~gpcbf_gym.learning.affine_gp.AffineGP` on the
    basis ``A^-1 C(z)^T`` of recent anchor states (module docstring).

    It offers what the exact GP offers a :class:`~gpcbf_gym.learning.conditioning.
    ConditioningWindow` (:meth:`training_rows`, :meth:`features`, :attr:`version`) and a
    :meth:`posterior` in physical units.

    Args:
        gp: the fitted GP (its factors are read, never changed).
        config: the basis settings.
    """

    def __init__(self, gp: AffineGP, config: AnchoredConfig | None = None) -> None:
        self.gp = gp
        self.config = config if config is not None else AnchoredConfig()
        self._pool: ThreadPoolExecutor | None = None
        self._columns: Callable[[], Columns] | None = None
        self.version = 0
        """Changes whenever the basis does (a new anchor)."""
        self.refreshes = 0
        """Anchors added since the last :meth:`reset`."""
        self.reset()

    @property
    def n_features(self) -> int:
        """``r``: the basis' columns per output now (7 per anchor)."""
        return int(self._BRt.shape[1])

    def reset(self) -> None:
        """Forget the anchors (the next query becomes the first)."""
        self._wait()
        n = self.gp.n_train
        self._anchors: list[_Anchor] = []
        self._newest: NDArray[np.float64] | None = None  # the last anchor asked for, scaled
        self._history: list[NDArray[np.float64]] = []  # the last three states asked, scaled
        self._since = 0
        self._queries = 0
        self._pending: _Pending | None = None
        self._BRt = np.zeros((self.gp.n_joints, 0, n))
        self.prefetched: tuple[int, NDArray[np.int64], NDArray[np.float64]] | None = None
        """``(version, ids, F)``: the attached window's samples ``ids`` projected onto the basis
        of that version in the worker (``F`` (6, r, n): :meth:`features` of their columns), for
        the window to take instead of computing them (:meth:`attach`)."""
        self._last: tuple[bytes, tuple[Any, Any, Any]] | None = None
        self.refreshes = 0
        self.version += 1

    def __getstate__(self) -> dict[str, Any]:
        """Pickles (e.g. into a ``SubprocVecEnv`` worker) with a pending anchor finished and
        without the thread pool."""
        self._wait()
        state = dict(self.__dict__)
        state["_pool"] = None
        return state

    def _wait(self) -> None:
        """Finish a pending anchor's product and window projection (it keeps its due query)."""
        pending = getattr(self, "_pending", None)
        if pending is None:
            return
        if isinstance(pending.basis, Future):
            pending.basis = pending.basis.result()
        if isinstance(pending.window, Future):
            pending.window = pending.window.result()

    def attach(self, columns: Callable[[], Columns]) -> None:
        """Let a conditioning window's samples be projected onto each new basis in the worker:
        ``columns()`` gives them (called on the control thread, :data:`PREFETCH_LEAD` queries
        before a lagged basis is due); the result is :attr:`prefetched`."""
        self._columns = columns

    def kernel_rows(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``c_ij = [y_aj k_ij(x, x_a)]_a`` (6, 7, N) at state ``x`` (12,): the GP's own
        (:meth:`~gpcbf_gym.learning.affine_gp.AffineGP.kernel_rows`, cached for the last state:
        a filter's screen has usually just asked for them)."""
        return self.gp.kernel_rows(x)[1]

    def training_rows(
        self, x: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """At state ``x`` (12,): the normalised query ``Q`` (6, 7, 1, 12), ``C`` (6, 7, N) and
        the projected ``V`` (6, r, 7) with ``V^T V = C W (W^T A W)^+ W^T C^T`` (in place of the
        exact ``L^-1 C^T``); may add an anchor first (module docstring). Cached for the last
        state.

        Raises:
            ValueError: if ``x`` is not 2 n finite numbers.
        """
        x = checked_array("x", x, (2 * self.gp.n_joints,))
        key = x.tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        C = self.kernel_rows(x)
        self._queries += 1
        self._since += 1
        scaled = x / STATE_SCALE
        self._history = [*self._history[-2:], scaled]
        pending = self._pending
        if pending is not None:
            if self._queries >= pending.due:
                self._install()
            elif (
                pending.window is None
                and self._columns is not None
                and self._queries >= pending.due - min(self.config.lag, PREFETCH_LEAD)
            ):
                self._prefetch(pending)
        if self._pending is None and (
            self._newest is None
            or self._since >= self.config.refresh_steps
            or self._distance(scaled - self._newest) > self.config.refresh_distance
        ):
            self._request(C)
        rows = (self.gp.normalised_query(x), C, self.features(C.transpose(0, 2, 1)))
        self._last = (key, rows)
        return rows

    def _distance(self, d: NDArray[np.float64]) -> float:
        """The distance of a scaled state change ``d`` (12,) (``config.refresh_metric``)."""
        if self.config.refresh_metric == "kernel":
            return float(np.sqrt(np.max(self.gp.inverse_lengthscales_sq @ (d * d))))
        return float(np.linalg.norm(d))

    def features(self, c: NDArray[np.float64]) -> NDArray[np.float64]:
        """(6, r, n) projected features of training-covariance columns ``c`` (6, N, n)."""
        return np.asarray(self._BRt @ c)

    def _request(self, C: NDArray[np.float64]) -> None:
        """A new anchor: with ``lag = 0`` (or no basis yet) at this state, whose rows ``C``
        (6, 7, N) are at hand, computed and taken in at once; else at the state predicted for
        the ``lag``-th query from now, its kernel rows, ``O(N^2)`` product and new basis
        computed in the worker thread and taken in at that query."""
        lag = self.config.lag
        kept = self._anchors[-(self.config.anchors - 1) :] if self.config.anchors > 1 else []
        self._since = 0
        if lag == 0 or not self._anchors:  # the first anchor at once: no basis to use before
            self._newest = self._history[-1]
            self._pending = _Pending(self._queries, self._basis(kept, self._history[-1], C))
            self._install()
            return
        target = predicted_state(self._history, lag)
        self._newest = target
        job = self._worker().submit(self._basis, kept, target, None)
        self._pending = _Pending(self._queries + lag, job)

    def _worker(self) -> ThreadPoolExecutor:
        """The one worker thread (made on first use, and again after unpickling)."""
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="anchored")
        return self._pool

    def _prefetch(self, pending: _Pending) -> None:
        """Submit the projection of the attached window's samples (taken now) onto the pending
        basis, after it, to the worker."""
        assert self._columns is not None
        ids, c = self._columns()
        basis = pending.basis

        def project() -> tuple[NDArray[np.int64], NDArray[np.float64]]:
            done = basis.result() if isinstance(basis, Future) else basis
            return ids, np.asarray(done.BRt @ c)

        pending.window = self._worker().submit(project)

    def _basis(
        self, kept: list[_Anchor], scaled: NDArray[np.float64], C: NDArray[np.float64] | None
    ) -> _Basis:
        """The basis of the ``kept`` anchors and a new one at state ``scaled`` (12,) (scaled
        units; its rows ``C`` if known, else computed here): the new anchor's product, the
        Gram of all and its truncated eigenbasis, ``R^T B^T`` (6, r, N). Reads the GP's
        factors, changes nothing: safe in the worker thread."""
        if C is None:
            C = self.gp.query_covariances(scaled * STATE_SCALE)
        anchors = [*kept, _Anchor(*self._product(C))]
        Bz = np.concatenate([a.B for a in anchors], axis=2)  # (6, N, r)
        Vz = np.concatenate([a.V for a in anchors], axis=2)  # (6, N, r)
        G = Vz.transpose(0, 2, 1) @ Vz  # B^T A B in the exact path's metric: a Gram, PSD
        w, U = np.linalg.eigh(G)  # ascending, per output
        keep = w > self.config.rtol * w[:, -1:]
        root = np.where(keep, 1.0 / np.sqrt(np.where(keep, w, 1.0)), 0.0)  # dropped: 0
        R = U * root[:, None, :]  # (6, r, r): G^+ = R R^T on the kept eigenvectors
        return _Basis(anchors, np.ascontiguousarray((Bz @ R).transpose(0, 2, 1)))

    def _product(self, C: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``B = A^-1 C^T`` and ``V = L^-1 C^T`` (each (6, N, 7)) of rows ``C`` (6, 7, N):
        ``V`` as the exact path forms it (:meth:`~gpcbf_gym.learning.affine_gp.AffineGP.
        query_features`), ``B = L^-T V`` one triangular matrix-vector product per column
        (BLAS ``dtrmv``: with seven columns faster than ``dtrmm``; row blocks of
        ``np.matmul``, which release the GIL, took 26 against 21 ms median in the worker beside
        a control loop at N = 1000, one-off measurement). SciPy's ``dtrmv`` holds the GIL for
        its call, and a thread holding it gives it up only every ``sys.getswitchinterval()``
        (5 ms): the worker yields it after every column (``time.sleep(0)``), so that a control
        thread beside it waits at most one column's product."""
        V = self.gp.query_features(C)
        B = np.empty_like(V)
        for i, L_inv in enumerate(self.gp.L_inv):
            upper = L_inv.T  # a Fortran-ordered view of the upper triangle U = L^-T
            for j in range(V.shape[2]):
                time.sleep(0)
                B[i, :, j] = dtrmv(upper, V[i, :, j], lower=0, trans=0)
        return B, V

    def _install(self) -> None:
        """Take the pending basis in (the kept anchors and the new one)."""
        self._wait()
        pending = self._pending
        assert pending is not None and not isinstance(pending.basis, Future)
        self._pending = None
        self._anchors, self._BRt = pending.basis.anchors, pending.basis.BRt
        self.refreshes += 1
        self.version += 1
        window = pending.window
        assert not isinstance(window, Future)  # _wait finished it
        self.prefetched = None if window is None else (self.version, window[0], window[1])

    def posterior(self, x: ArrayLike, window: ConditioningWindow | None = None) -> AffinePosterior:
        """The posterior at state ``x`` (12,), physical units: the exact mean, the Galerkin
        covariance (never below the exact one), the ``window`` conditioned on if given.

        Raises:
            ValueError: if ``x`` is not 12 finite numbers, or ``window`` belongs to another GP.
        """
        return self.gp.posterior_from_rows(*self.training_rows(x), window)
