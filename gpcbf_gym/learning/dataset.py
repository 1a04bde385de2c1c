"""Datasets of measured model error, for the two GPs of the paper (sections 4.2-4.3).

At a visited (or perturbed) state ``x`` the residual of the nominal model is

    r = qdd_meas - f0_low(x) - g0_low(x) u

With ``u = 0`` it samples the drift uncertainty ``Da(x)``; with ``u != 0`` it samples the total
uncertainty ``Delta(x, u) = Da(x) + Dm(x) u``.
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gpcbf_gym.robot.limits import TORQUE_LIMITS

_KEYS = ("drift_x", "drift_r", "total_x", "total_u", "total_r")


@dataclass(frozen=True)
class UncertaintyDataset:
    """Drift samples ``(x, Da)`` and total samples ``([x, u], Delta)``.

    Attributes:
        drift_x: (N, 2 n) states ``[q rad, qd rad/s]`` of an arm of ``n`` joints.
        drift_r: (N, n) residual accelerations at ``u = 0``, rad/s^2.
        total_x: (M, 2 n) states.
        total_u: (M, n) torques, Nm.
        total_r: (M, n) residual accelerations under ``total_u``, rad/s^2.
        robot: the name of the arm the samples are of (the model file records it; ``""``:
            unknown, files before other arms: the UR3).
        torque_limits: (n,) the arm's torque limits, Nm (the GP's torque scales); None: the
            UR3's (6 joints only).
    """

    drift_x: NDArray[np.float64]
    drift_r: NDArray[np.float64]
    total_x: NDArray[np.float64]
    total_u: NDArray[np.float64]
    total_r: NDArray[np.float64]
    robot: str = "ur3"
    torque_limits: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        n = np.shape(self.drift_r)[1] if np.ndim(self.drift_r) == 2 else -1
        if not isinstance(self.robot, str):
            raise ValueError(f"robot must be an arm's name, got {self.robot!r}")
        if self.torque_limits is None and n != TORQUE_LIMITS.size:
            raise ValueError(f"a dataset of a {n}-joint arm needs its torque_limits")
        limits = TORQUE_LIMITS if self.torque_limits is None else self.torque_limits
        limits = np.asarray(limits, dtype=np.float64)
        if limits.shape != (n,) or not np.all(np.isfinite(limits)) or np.any(limits <= 0):
            raise ValueError(f"torque_limits must be {n} finite numbers > 0 Nm, got {limits}")
        object.__setattr__(self, "torque_limits", limits)
        widths = {"drift_x": 2 * n, "total_x": 2 * n}
        for key in _KEYS:
            value = np.asarray(getattr(self, key), dtype=np.float64)
            width = widths.get(key, n)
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
    def n_joints(self) -> int:
        """``n``: the arm's joints."""
        return int(self.drift_r.shape[1])

    @property
    def limits(self) -> NDArray[np.float64]:
        """(n,) :attr:`torque_limits`, Nm (never None after construction)."""
        assert self.torque_limits is not None
        return self.torque_limits

    @property
    def total_z(self) -> NDArray[np.float64]:
        """(M, 3 n) total-GP inputs ``z = [x, u]``."""
        return np.hstack([self.total_x, self.total_u])

    def __len__(self) -> int:
        return len(self.drift_x)

    @classmethod
    def empty(
        cls, robot: str = "ur3", torque_limits: NDArray[np.float64] | None = None
    ) -> UncertaintyDataset:
        """A dataset with no samples, of ``robot`` with ``torque_limits`` (default the UR3)."""
        n = TORQUE_LIMITS.size if torque_limits is None else len(torque_limits)
        s, a = np.zeros((0, 2 * n)), np.zeros((0, n))
        return cls(s, a, s, a, a, robot, torque_limits)

    def merge(self, other: UncertaintyDataset) -> UncertaintyDataset:
        """Concatenation of this dataset and ``other`` (of the same arm).

        Raises:
            ValueError: if the two are of different arms.
        """
        if other.robot != self.robot or not np.array_equal(other.limits, self.limits):
            raise ValueError(f"cannot merge samples of {other.robot!r} into {self.robot!r}")
        merged = {key: np.vstack([getattr(self, key), getattr(other, key)]) for key in _KEYS}
        return self.of_arrays(merged, self.robot, self.limits)

    @classmethod
    def of_arrays(
        cls,
        arrays: Mapping[str, NDArray[np.float64]],
        robot: str = "ur3",
        torque_limits: NDArray[np.float64] | None = None,
    ) -> UncertaintyDataset:
        """A dataset from a mapping of the five sample arrays (``drift_x`` ... ``total_r``).

        Raises:
            KeyError: an array missing. ValueError: as the constructor.
        """
        return cls(
            arrays["drift_x"],
            arrays["drift_r"],
            arrays["total_x"],
            arrays["total_u"],
            arrays["total_r"],
            robot=robot,
            torque_limits=torque_limits,
        )

    def save(self, path: str | Path) -> None:
        """Write to an ``.npz`` file at exactly ``path``."""
        with Path(path).open("wb") as handle:
            np.savez(
                handle,
                **{key: getattr(self, key) for key in _KEYS},
                robot=np.array(self.robot),
                torque_limits=self.limits,
            )

    @classmethod
    def load(cls, path: str | Path) -> UncertaintyDataset:
        """Read a file written by :meth:`save`; raise ``ValueError`` if it is not one (files
        before other arms are the UR3's)."""
        try:
            with np.load(Path(path), allow_pickle=False) as data:
                robot = str(data["robot"]) if "robot" in data else "ur3"
                limits = data["torque_limits"] if "torque_limits" in data else None
                return cls.of_arrays({key: data[key] for key in _KEYS}, robot, limits)
        except FileNotFoundError:
            raise
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as error:
            raise ValueError(f"{path} is not a gpcbf-gym dataset: {error}") from error
