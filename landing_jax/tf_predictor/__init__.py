"""Predictors of the optimal final time t_f from the initial state x0 (the initial guess of the
free final time for the boundary value solver): a constant, a linear fit on altitude features,
and a 3 x 64 MLP, with training, saving/loading and a shipped default."""

from ._io import DEFAULT_PREDICTOR_PATH, default_predictor, load_predictor, save_predictor
from ._predictors import (
    ACTIVATIONS,
    DEFAULT_FEATURES,
    FEATURES,
    REFERENCE_LINEAR_FIT,
    AbstractTfPredictor,
    ConstantTfPredictor,
    LinearTfPredictor,
    MLPTfPredictor,
    fit_linear,
    reference_linear_predictor,
    tf_features,
)
from ._training import train_mlp

__all__ = [
    "ACTIVATIONS",
    "DEFAULT_FEATURES",
    "DEFAULT_PREDICTOR_PATH",
    "FEATURES",
    "REFERENCE_LINEAR_FIT",
    "AbstractTfPredictor",
    "ConstantTfPredictor",
    "LinearTfPredictor",
    "MLPTfPredictor",
    "default_predictor",
    "fit_linear",
    "load_predictor",
    "reference_linear_predictor",
    "save_predictor",
    "tf_features",
    "train_mlp",
]
