"""Expert model: GMM fitting with BIC, GMR (mean + covariance), safe JSON model files."""

from telesurg.model._expert import (
    DEPTH_DIM,
    QUERY_SIGNALS,
    SIGNALS,
    ExpertModel,
    ExpertPrediction,
    SignalModel,
)
from telesurg.model._fit import BICFit, autocorrelation_time, effective_sample_size, fit_gmm_bic
from telesurg.model._gmr import GMR, PackedGMR
from telesurg.model._io import load_model, model_checksum, model_from_dict, model_to_dict, save_model
from telesurg.model._kernels import warm_up
from telesurg.model._mixture import GaussianMixture

__all__ = [
    "BICFit",
    "DEPTH_DIM",
    "ExpertModel",
    "ExpertPrediction",
    "GMR",
    "GaussianMixture",
    "PackedGMR",
    "QUERY_SIGNALS",
    "SIGNALS",
    "SignalModel",
    "autocorrelation_time",
    "effective_sample_size",
    "fit_gmm_bic",
    "load_model",
    "model_checksum",
    "model_from_dict",
    "model_to_dict",
    "save_model",
    "warm_up",
]
