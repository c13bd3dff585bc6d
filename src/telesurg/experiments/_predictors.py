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
    DepthResidualPredictor,
    GapAdaptivePredictor,
    GatedBreakthroughPredictor,
    GatedKalmanPredictor,
    HoldPredictor,
    KalmanPredictor,
    LinearPredictor,
    PEDForcePredictor,
    PEDPositionPredictor,
    Predictor,
)

__all__ = [
    "ABLATIONS",
    "ADAPTIVE",
    "ADAPTIVE_LOSS_MODELS",
    "FORCE_ONLY",
    "KNOWN",
    "PAPER_EKF",
    "PREDICTORS",
    "REFERENCE",
    "TUNED",
    "build_predictor",
    "ped_force_factory",
    "ped_position_factory",
    "tuning_factory",
    "uses_aux",
]

#: Every predictor, in table order.
PREDICTORS: tuple[str, ...] = ("hold", "linear", "ekf", "ekf_ca", "ekf_gated", "ped")
#: The ablations of PED's force predictor (issue 12), in table order: the gated filter, + PED's breakthrough
#: rule, a non-expert depth regression under the gated filter, PED without the depth, PED.
ABLATIONS: tuple[str, ...] = ("ekf_gated", "ekf_gated_bt", "depth_gated", "ped_nodepth", "ped")
#: Predictors of the force stream only (they read the master's depth).
FORCE_ONLY: tuple[str, ...] = ("ekf_gated_bt", "depth_gated", "ped_nodepth")
#: The loss models of the adaptive receiver's bank (one member tuned in each; issue 12).
ADAPTIVE_LOSS_MODELS: tuple[str, ...] = ("bernoulli", "ge20", "ge50", "ge200")
#: The adaptive receivers, and each bank member alone (``<name>@<loss model>``: the best fixed tuning for it).
ADAPTIVE: tuple[str, ...] = ("ekf_gated_adaptive", "ped_adaptive") + tuple(
    f"{p}@{lm}" for p in ("ekf_gated", "ped") for lm in ADAPTIVE_LOSS_MODELS)
#: Every name the registry builds.
KNOWN: tuple[str, ...] = PREDICTORS + FORCE_ONLY + ADAPTIVE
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
    "ekf_gated_bt": (GatedBreakthroughPredictor, {"model": "cv"}),
    "depth_gated": (DepthResidualPredictor, {"model": "cv"}),
}
#: The baselines whose parameters are tuned on training streams, in tuning order.
TUNED: tuple[str, ...] = tuple(_BASELINES)


def uses_aux(name: str) -> bool:
    """Does predictor ``name`` read the receiver's side information (``aux``: the depth, the slave's force)?"""
    return name.startswith("ped") or name in FORCE_ONLY


def tuning_factory(name: str, model: ExpertModel | None = None) -> Callable[..., Predictor]:
    """``factory(**params) -> Predictor``: baseline ``name``'s class with its fixed arguments.

    ``model`` is the seed's expert model, whose training breakthroughs ``ekf_gated_bt`` reads.

    Raises
    ------
    ConfigError
        If ``name`` is not one of :data:`TUNED`, or ``ekf_gated_bt`` has no model.
    """
    if name not in _BASELINES:
        raise ConfigError(f"no tuning for predictor {name!r}; tuned baselines: {TUNED}")
    cls, fixed = _BASELINES[name]
    if name == "ekf_gated_bt":
        if model is None:
            raise ConfigError("ekf_gated_bt needs the expert model (its training breakthroughs)")
        fixed = {**fixed, "expert": model}
    return functools.partial(cls, **fixed) if fixed else cls


def ped_force_factory(model: ExpertModel, name: str = "ped") -> Callable[..., Predictor]:
    """``factory(**params)``: PED's force predictor (``"ped_nodepth"``: without the master's depth)."""
    if name not in ("ped", "ped_nodepth"):
        raise ConfigError(f"no PED force predictor named {name!r}")
    return functools.partial(PEDForcePredictor, model, use_depth=name == "ped")


def ped_position_factory(model: ExpertModel, gated_params: Mapping[str, Any]) -> Callable[..., Predictor]:
    """``factory(**ped_params)``: PED's position predictor around the gated filter with its tuned ``gated_params``."""
    return functools.partial(PEDPositionPredictor, model, filter_params={"model": "cv", **gated_params})


def _member(base: str, lm: str, kind: str, params: Mapping[str, Mapping[str, Any]], model: ExpertModel) -> Predictor:
    """The bank member of ``base`` (``ekf_gated`` or ``ped``) tuned for loss model ``lm``."""
    try:
        gated = params["ekf_gated"]["members"][lm]
        if base == "ekf_gated":
            return GatedKalmanPredictor(model="cv", **gated)
        if kind == "force":
            return ped_force_factory(model)(**params["ped"]["members"][lm])
    except KeyError:
        raise ConfigError(f"no tuned bank member {base}@{lm} for the {kind} stream (tune with it among the "
                          "predictors)") from None
    return ped_position_factory(model, gated)(**dict(params.get("ped", {}).get("params", {})))


def _bank_predictor(name: str, kind: str, params: Mapping[str, Mapping[str, Any]], model: ExpertModel) -> Predictor:
    if "@" in name:
        base, lm = name.split("@")
        return _member(base, lm, kind, params, model)
    base = name.removesuffix("_adaptive")
    slot = params.get(base if kind == "force" or base == "ekf_gated" else "ekf_gated", {})
    bursts = slot.get("bursts_s", {})
    if set(bursts) != set(ADAPTIVE_LOSS_MODELS):
        raise ConfigError(f"{name}: the tuned parameters have no bank (bursts_s for {list(ADAPTIVE_LOSS_MODELS)})")
    members = [_member(base, lm, kind, params, model) for lm in ADAPTIVE_LOSS_MODELS]
    return GapAdaptivePredictor(members, [bursts[lm] for lm in ADAPTIVE_LOSS_MODELS],
                                period_s=float(slot.get("period_s", 1e-3)), name=name)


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
    if name in FORCE_ONLY and kind != "force":
        raise ConfigError(f"predictor {name!r} reconstructs the force stream only, not {kind!r}")
    if name in ADAPTIVE:
        return _bank_predictor(name, kind, params, model)
    tuned = dict(params.get(name, {}).get("params", {}))
    if name == "hold":
        return HoldPredictor()
    if name in _BASELINES:
        return tuning_factory(name, model)(**tuned)
    if name in ("ped", "ped_nodepth"):
        if kind == "force":
            return ped_force_factory(model, name)(**tuned)
        return ped_position_factory(model, params["ekf_gated"]["params"])(**tuned)
    raise ConfigError(f"unknown predictor {name!r}; known: {KNOWN}")
