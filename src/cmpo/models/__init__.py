"""World models: the probabilistic ensemble of MBPO (Section 5.2, Eqs. 13-15) and its trainer."""

from cmpo.models.ensemble import (
    EnsembleConfig,
    EnsembleLinear,
    GaussianEnsemble,
    PredictMode,
    gaussian_nll,
    soft_clamp_logvar,
)
from cmpo.models.normalizer import Normalizer
from cmpo.models.trainer import ModelTrainer, TrainerConfig, TrainReport

__all__ = [
    "EnsembleConfig",
    "EnsembleLinear",
    "GaussianEnsemble",
    "ModelTrainer",
    "Normalizer",
    "PredictMode",
    "TrainReport",
    "TrainerConfig",
    "gaussian_nll",
    "soft_clamp_logvar",
]
