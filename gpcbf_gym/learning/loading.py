"""Load an uncertainty-model file of either kind (``model_file.py`` holds the format)."""

from __future__ import annotations

from pathlib import Path

from gpcbf_gym.learning.affine_uncertainty import AffineGPUncertainty
from gpcbf_gym.learning.model_file import read_model_file
from gpcbf_gym.learning.uncertainty import GPUncertainty


def load_uncertainty(path: str | Path) -> AffineGPUncertainty | GPUncertainty:
    """The uncertainty source in the model file at ``path``, of whichever kind it holds: an
    :class:`~gpcbf_gym.learning.AffineGPUncertainty` (``"affine"``) or a
    :class:`~gpcbf_gym.learning.GPUncertainty` (``"interval"``).

    Raises:
        ValueError: an unreadable file, or one whose tags or arrays are not a model's.
    """
    kind, _, _ = read_model_file(path)
    return AffineGPUncertainty.load(path) if kind == "affine" else GPUncertainty.load(path)
