"""The experiments' predictor registry: every method by name, built from its tuned parameters.

The tuning stage and the scored run build a baseline through the same factory (:func:`tuning_factory`), so
a tuned and a scored predictor differ only in the tuned values.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

from telesurg.errors import ConfigError
from telesurg.model import ExpertModel
from telesurg.predict import (
    GatedKalmanPredictor,
    HoldPredictor,
    KalmanPredictor,
    LinearPredictor,
    PEDForcePredictor,
    PEDPositionPredictor,
    Predictor,
)

__all__ = [
    "PAPER_EKF",
    "PREDICTORS",
    "REFERENCE",
    "TUNED",
    "build_predictor",
    "ped_position_factory",
    "tuning_factory",
]

#: Every predictor, in table order.
PREDICTORS: tuple[str, ...] = ("hold", "linear", "ekf", "ekf_ca", "ekf_gated", "ped")
#: The strong baseline every paired difference is taken against.
REFERENCE = "ekf_gated"
#: The paper-style baseline of the average-case comparison.
PAPER_EKF = "ekf"

#: The tuned baselines: constructor and the arguments fixed by the method's name.
_BASELINES: dict[str, tuple[type[Predictor], dict[str, Any]]] = {
    "linear": (LinearPredictor, {}),
    "ekf": (KalmanPredictor, {"model": "cv"}),
    "ekf_ca": (KalmanPredictor, {"model": "ca"}),
    "ekf_gated": (GatedKalmanPredictor, {"model": "cv"}),
}
#: The baselines whose parameters are tuned on training streams, in tuning order.
TUNED: tuple[str, ...] = tuple(_BASELINES)


def tuning_factory(name: str) -> Callable[..., Predictor]:
    """``factory(**params) -> Predictor``: baseline ``name``'s class with its fixed arguments.

    Raises
    ------
    ConfigError
        If ``name`` is not one of :data:`TUNED`.
    """
    if name not in _BASELINES:
        raise ConfigError(f"no tuning for predictor {name!r}; tuned baselines: {TUNED}")
    cls, fixed = _BASELINES[name]
    return functools.partial(cls, **fixed) if fixed else cls


def ped_position_factory(model: ExpertModel, gated_params: Mapping[str, Any]) -> Callable[..., Predictor]:
    """``factory(**ped_params)``: PED's position predictor around the gated filter with its tuned ``gated_params``."""
    return functools.partial(PEDPositionPredictor, model, filter_params={"model": "cv", **gated_params})


def build_predictor(name: str, kind: str, params: Mapping[str, Mapping[str, Any]], model: ExpertModel) -> Predictor:
    """One predictor for a stream kind, with the tuned ``params[name]["params"]``.

    Parameters
    ----------
    name : str
        One of :data:`PREDICTORS`.
    kind : {"position", "force"}
        The stream it will reconstruct (PED has one predictor per kind).
    params : mapping
        ``predictor -> {"params": {...}, ...}`` for one stream kind and
        corruption mode (the tuning's output, or ``REPLAY_PARAMS``); PED's
        position predictor reads ``params["ekf_gated"]`` too.
    model : ExpertModel
        The expert model behind PED.

    Raises
    ------
    ConfigError
        On an unknown name.
    """
    if name == "hold":
        return HoldPredictor()
    if name in _BASELINES:
        return tuning_factory(name)(**dict(params.get(name, {}).get("params", {})))
    if name == "ped":
        if kind == "force":
            return PEDForcePredictor(model)
        factory = ped_position_factory(model, params["ekf_gated"]["params"])
        return factory(**params.get("ped", {}).get("params", {}))
    raise ConfigError(f"unknown predictor {name!r}; known: {PREDICTORS}")
