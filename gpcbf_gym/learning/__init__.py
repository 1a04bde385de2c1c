"""Learning the model error: data collection, exact GPs, and bounds for the safety filter."""

from gpcbf_gym.learning.collection import EXCITATION_PRESETS, Excitation, collect, residual
from gpcbf_gym.learning.dataset import UncertaintyDataset
from gpcbf_gym.learning.gp import GPFitConfig, IndependentGP, fit_gp
from gpcbf_gym.learning.uncertainty import (
    GPUncertainty,
    NominalUncertainty,
    OracleUncertainty,
    RowBounds,
    UncertaintySource,
    fit_uncertainty,
)

__all__ = [
    "EXCITATION_PRESETS",
    "Excitation",
    "GPFitConfig",
    "GPUncertainty",
    "IndependentGP",
    "NominalUncertainty",
    "OracleUncertainty",
    "RowBounds",
    "UncertaintyDataset",
    "UncertaintySource",
    "collect",
    "fit_gp",
    "fit_uncertainty",
    "residual",
]
