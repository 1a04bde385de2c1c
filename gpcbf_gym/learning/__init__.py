"""Learning the model error: data collection, exact GPs, and bounds for the safety filter."""

from gpcbf_gym.learning.affine_gp import AffineGP, AffineGPFitConfig, fit_affine_gp
from gpcbf_gym.learning.affine_uncertainty import (
    AffineGPUncertainty,
    AffinePosteriorModel,
    fit_affine_uncertainty,
    with_posterior,
)
from gpcbf_gym.learning.anchored import POSTERIORS, AnchoredConfig, AnchoredProjection
from gpcbf_gym.learning.calibration import Calibration, calibrate_affine
from gpcbf_gym.learning.collection import (
    CALIBRATION_EXCITATION,
    EXCITATION_PRESETS,
    Excitation,
    collect,
    residual,
)
from gpcbf_gym.learning.dataset import UncertaintyDataset
from gpcbf_gym.learning.gp import GPFitConfig, IndependentGP, fit_gp
from gpcbf_gym.learning.loading import load_uncertainty
from gpcbf_gym.learning.uncertainty import (
    GPUncertainty,
    NominalUncertainty,
    OracleUncertainty,
    RowBounds,
    UncertaintySource,
    fit_uncertainty,
)

__all__ = [
    "CALIBRATION_EXCITATION",
    "EXCITATION_PRESETS",
    "POSTERIORS",
    "AffineGP",
    "AffineGPFitConfig",
    "AffineGPUncertainty",
    "AffinePosteriorModel",
    "AnchoredConfig",
    "AnchoredProjection",
    "Calibration",
    "Excitation",
    "GPFitConfig",
    "GPUncertainty",
    "IndependentGP",
    "NominalUncertainty",
    "OracleUncertainty",
    "RowBounds",
    "UncertaintyDataset",
    "UncertaintySource",
    "calibrate_affine",
    "collect",
    "fit_affine_gp",
    "fit_affine_uncertainty",
    "fit_gp",
    "fit_uncertainty",
    "load_uncertainty",
    "residual",
    "with_posterior",
]
