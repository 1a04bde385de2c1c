"""Datasets of measured model error, for the two GPs of the paper (sections 4.2-4.3).

At a visited (or perturbed) state ``x`` the residual of the nominal model is

    r = qdd_meas - f0_low(x) - g0_low(x) u

With ``u = 0`` it samples the drift uncertainty ``Da(x)``; with ``u != 0`` it samples the total
uncertainty ``Delta(x, u) = Da(x) + Dm(x) u``.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.robot.limits import N_JOINTS

_KEYS = ("drift_x", "drift_r", "total_x", "total_u", "total_r")


@dataclass(frozen=True)
class UncertaintyDataset:
    """Drift samples ``(x, Da)`` and total samples ``([x, u], Delta)``.

    Attributes:
        drift_x: (N, 12) states ``[q rad, qd rad/s]``.
        drift_r: (N, 6) residual accelerations at ``u = 0``, rad/s^2.
        total_x: (M, 12) states.
        total_u: (M, 6) torques, Nm.
        total_r: (M, 6) residual accelerations under ``total_u``, rad/s^2.
    """

    drift_x: NDArray[np.float64]
    drift_r: NDArray[np.float64]
    total_x: NDArray[np.float64]
    total_u: NDArray[np.float64]
    total_r: NDArray[np.float64]

    def __post_init__(self) -> None:
        widths = {"drift_x": 2 * N_JOINTS, "total_x": 2 * N_JOINTS}
        for key in _KEYS:
            value = np.asarray(getattr(self, key), dtype=np.float64)
            width = widths.get(key, N_JOINTS)
            if value.ndim != 2 or value.shape[1] != width:
                raise ValueError(f"{key} must have shape (n, {width}), got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{key} must be finite")
            object.__setattr__(self, key, value)
        if len(self.drift_x) != len(self.drift_r):
            raise ValueError(
                f"drift_x and drift_r differ in length: {len(self.drift_x)}, {len(self.drift_r)}"
            )
        if not len(self.total_x) == len(self.total_u) == len(self.total_r):
            raise ValueError("total_x, total_u and total_r must have the same length")

    @property
    def total_z(self) -> NDArray[np.float64]:
        """(M, 18) total-GP inputs ``z = [x, u]``."""
        return np.hstack([self.total_x, self.total_u])

    def __len__(self) -> int:
        return len(self.drift_x)

    @classmethod
    def empty(cls) -> UncertaintyDataset:
        """A dataset with no samples."""
        s, a = np.zeros((0, 2 * N_JOINTS)), np.zeros((0, N_JOINTS))
        return cls(s, a, s, a, a)

    def merge(self, other: UncertaintyDataset) -> UncertaintyDataset:
        """Concatenation of this dataset and ``other``."""
        return UncertaintyDataset(
            *(np.vstack([getattr(self, key), getattr(other, key)]) for key in _KEYS)
        )

    def save(self, path: str | Path) -> None:
        """Write to an ``.npz`` file at exactly ``path``."""
        with Path(path).open("wb") as handle:
            np.savez(handle, **{key: getattr(self, key) for key in _KEYS})

    @classmethod
    def load(cls, path: str | Path) -> UncertaintyDataset:
        """Read a file written by :meth:`save`; raise ``ValueError`` if it is not one."""
        try:
            with np.load(Path(path), allow_pickle=False) as data:
                return cls(*(data[key] for key in _KEYS))
        except FileNotFoundError:
            raise
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as error:
            raise ValueError(f"{path} is not a gpcbf-gym dataset: {error}") from error
