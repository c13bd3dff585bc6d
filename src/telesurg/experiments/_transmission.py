"""Experiment 1 of the paper (section 3.1, Fig. 7): transmission errors and packet loss.

Every predictor reconstructs the held-out streams through a grid of impaired channels; the grid, the
protocol and the scores are described in ``docs/experiments.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from telesurg._validation import fraction, integer, positive, real
from telesurg.data import DemoSet
from telesurg.errors import ConfigError
from telesurg.experiments._cell import MODES, Cell, parse_loss_model
from telesurg.experiments._exec import Executor
from telesurg.experiments._predictors import PAPER_EKF, PREDICTORS, REFERENCE
from telesurg.experiments._protocol import OPERATORS, Protocol
from telesurg.experiments._results import RawScores, SweepResultMixin, run_record, run_record_from_dict
from telesurg.experiments._streams import STREAM_KINDS
from telesurg.experiments._sweep import ConfigJSONMixin, ProgressFn, run_sweep, tuples_from_lists
from telesurg.model import ExpertModel

__all__ = ["PAPER_AVERAGE_CASE", "TransmissionConfig", "TransmissionResult", "run"]

#: The paper's average-case improvements of PED over the EKF (12 % error, 10 % loss).
PAPER_AVERAGE_CASE = {"position": 0.588, "force": 0.426}


def _rates(name: str, values: object, allow_zero: bool = False) -> tuple[float, ...]:
    """``values`` as distinct rates in (0, 1) (or [0, 1) with ``allow_zero``)."""
    if isinstance(values, str) or not isinstance(values, tuple | list) or not values:
        raise ConfigError(f"TransmissionConfig: {name} must be a non-empty tuple of rates, got {values!r}")
    out: list[float] = []
    for i, v in enumerate(values):
        x = real("TransmissionConfig", f"{name}[{i}]", v)
        if x != 0.0 or not allow_zero:
            fraction("TransmissionConfig", f"{name}[{i}]", x)
        out.append(x)
    if len(set(out)) != len(out):
        raise ConfigError(f"TransmissionConfig: {name} has repeated values: {values!r}")
    return tuple(out)


@dataclass(frozen=True)
class TransmissionConfig(ConfigJSONMixin):
    """The grid and protocol of Experiment 1 (validated when built).

    Parameters
    ----------
    errors : tuple of float
        Transmission-error rates (fraction of delivered packets corrupted).
    losses : tuple of float
        Loss rates.
    modes : tuple of {"bitflip", "noise"}
        Corruption modes.
    loss_models : tuple of str
        ``"bernoulli"``, ``"ge<ms>"`` (Gilbert-Elliott bursts of that mean at
        the same overall loss), ``"outage<ms>"`` (Bernoulli loss plus one
        outage of that length).
    include_clean : bool
        Also run every loss and loss model without corruption (mode ``"none"``).
    novice_errors : tuple of float
        Error rates run on the novice trajectory too (0.0 = the clean cells);
        a subset of the grid, to keep the sweep affordable.
    seeds : int
        Independent replicates (>= 2 for confidence intervals; >= 20 for the paper's claims).
    n_demos : int
        Synthetic expert demonstrations per seed (the model is fitted on ``n_demos - 1``).
    kmax : int
        Largest K of the expert model's BIC sweep.
    tuning : {"full", "smoke"}
        Baseline tuning grids.
    average_error, average_loss : float
        The paper's average case (12 %, 10 %), also the tuning channel.
    headline_mode : {"bitflip", "noise"}
        Corruption mode of the headline average-case figures (``noise``: with
        ``bitflip`` the paper-style EKF renders values up to 1e38, so any
        improvement over it rounds to 100 %).
    puncture_window_s : float
        Half-width of the puncture windows, seconds.
    """

    errors: tuple[float, ...] = (0.01, 0.12, 0.25, 0.50)
    losses: tuple[float, ...] = (0.05, 0.10, 0.20, 0.30)
    modes: tuple[str, ...] = ("bitflip", "noise")
    loss_models: tuple[str, ...] = ("bernoulli", "ge20", "ge50", "ge200", "outage500")
    include_clean: bool = True
    novice_errors: tuple[float, ...] = (0.0, 0.12)
    seeds: int = 20
    n_demos: int = 10
    kmax: int = 10
    predictors: tuple[str, ...] = PREDICTORS
    streams: tuple[str, ...] = STREAM_KINDS
    operators: tuple[str, ...] = OPERATORS
    tuning: str = "full"
    average_error: float = 0.12
    average_loss: float = 0.10
    headline_mode: str = "noise"
    puncture_window_s: float = 0.05

    def __post_init__(self) -> None:
        tuples_from_lists(self, ("errors", "losses", "modes", "loss_models", "novice_errors", "predictors", "streams",
                                 "operators"))
        object.__setattr__(self, "errors", _rates("errors", self.errors))
        object.__setattr__(self, "losses", _rates("losses", self.losses))
        novice = self.novice_errors
        object.__setattr__(self, "novice_errors", _rates("novice_errors", novice, True) if novice else ())
        if not self.modes or any(m not in ("bitflip", "noise") for m in self.modes):
            raise ConfigError(f"TransmissionConfig: modes must be 'bitflip' and/or 'noise', got {self.modes!r}")
        if not self.loss_models:
            raise ConfigError("TransmissionConfig: loss_models must not be empty")
        for lm in self.loss_models:
            parse_loss_model(lm)
        bad = [e for e in self.novice_errors if e not in self.errors and not (e == 0.0 and self.include_clean)]
        if bad:
            raise ConfigError(f"TransmissionConfig: novice_errors {bad} are not in the grid (errors, or 0 with "
                              "include_clean)")
        integer("TransmissionConfig", "seeds", self.seeds, 1)
        if self.headline_mode not in self.modes:
            raise ConfigError(f"TransmissionConfig: headline_mode {self.headline_mode!r} is not among modes "
                              f"{self.modes}")
        positive("TransmissionConfig", "puncture_window_s", self.puncture_window_s)
        self.protocol(0).validate()

    @classmethod
    def smoke(cls) -> TransmissionConfig:
        """The tests' configuration (seconds): 2 seeds, 4 demonstrations, 12 % error × 10 % loss, 2 loss models."""
        return cls(errors=(0.12,), losses=(0.10,), modes=("bitflip",), loss_models=("bernoulli", "ge50"),
                   include_clean=False, novice_errors=(0.12,), seeds=2, n_demos=4, kmax=3, tuning="smoke",
                   headline_mode="bitflip")

    @classmethod
    def quick(cls) -> TransmissionConfig:
        """The demo's configuration (``telesurg demo``): 4 seeds, the 12 % column, every loss model, expert only."""
        return cls(errors=(0.12,), losses=(0.10, 0.30), modes=("bitflip", "noise"),
                   include_clean=False, novice_errors=(), seeds=4, n_demos=6, kmax=6, tuning="full",
                   operators=("expert",))

    def protocol(self, base_seed: int) -> Protocol:
        """The shared protocol: tuned at the average case per mode (and ``"none"`` with ``include_clean``)."""
        modes = tuple(m for m in MODES if m in self.modes or (m == "none" and self.include_clean))
        return Protocol(base_seed=base_seed, n_demos=self.n_demos, kmax=self.kmax, predictors=self.predictors,
                        operators=self.operators, streams=self.streams, tuning=self.tuning,
                        tune_error=self.average_error, tune_loss=self.average_loss, modes=modes,
                        puncture_window_s=self.puncture_window_s)

    def cells(self, operator: str = "expert") -> tuple[Cell, ...]:
        """The grid for one operator, in table order (loss model, mode, error, loss).

        The novice runs only the errors of ``novice_errors``.

        Raises
        ------
        ConfigError
            On an unknown operator.
        """
        if operator not in OPERATORS:
            raise ConfigError(f"operator must be one of {OPERATORS}, got {operator!r}")
        out: list[Cell] = []
        for lm in self.loss_models:
            for mode in self.modes:
                for e in self.errors:
                    if operator == "novice" and e not in self.novice_errors:
                        continue
                    out.extend(Cell(e, loss, mode, lm) for loss in self.losses)
            if self.include_clean and (operator == "expert" or 0.0 in self.novice_errors):
                out.extend(Cell(0.0, loss, "none", lm) for loss in self.losses)
        return tuple(out)


@dataclass(frozen=True, eq=False)
class TransmissionResult(SweepResultMixin):
    """Outcome of :func:`run`: raw per-seed scores plus everything needed to summarise them.

    Attributes
    ----------
    raw : dict
        ``operator -> stream kind -> RawScores`` (axes: seed, cell, predictor).
    tuned : list of dict
        Per seed: ``kind -> mode -> predictor -> {"params", "rms"}``.
    leakage : list of dict
        Per seed: training ids and fingerprints, the streamed demos' ids and fingerprints.
    drop_threshold_N : list of float
        Per seed: the false-drop threshold.
    seconds : dict
        Wall time of the phases.
    source : dict
        Where the demonstrations and the model came from.
    """

    config: TransmissionConfig
    base_seed: int
    n_seeds: int
    raw: dict[str, dict[str, RawScores]]
    tuned: list[dict[str, Any]]
    leakage: list[dict[str, Any]]
    drop_threshold_N: list[float]
    seconds: dict[str, float] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)

    def cells(self, operator: str = "expert") -> tuple[Cell, ...]:
        """The grid of one operator, in table order (:meth:`TransmissionConfig.cells`)."""
        return self.config.cells(operator)

    def find(self, operator: str = "expert", **match: Any) -> list[tuple[int, Cell]]:
        """``(index, cell)`` of each cell of one operator whose attributes equal ``match`` (``error=0.12, ...``)."""
        return [(c, cell) for c, cell in enumerate(self.cells(operator))
                if all(getattr(cell, k) == v for k, v in match.items())]

    def average_case(self, operator: str = "expert") -> dict[str, Any] | None:
        """Improvement of PED over the paper-style EKF at the average case (Bernoulli loss).

        Returns
        -------
        dict or None
            ``<kind>_improvement_vs_ekf`` and ``<kind>_improvement_vs_<reference>``
            (``1 - mean(PED) / mean(other)`` over seeds) in the headline mode,
            the paper's figures, and ``by_mode`` (every mode, with per-seed
            improvements); None if the grid or the predictors do not include
            the average case, PED and the EKF.
        """
        cfg = self.config
        if operator not in self.raw or "ped" not in self.predictors or PAPER_EKF not in self.predictors:
            return None
        by_mode: dict[str, Any] = {}
        for mode in cfg.modes:
            hit = self.find(operator, error=cfg.average_error, loss=cfg.average_loss, mode=mode,
                            loss_model="bernoulli")
            if not hit:
                continue
            c = hit[0][0]
            entry: dict[str, Any] = {}
            for kind, scores in self.raw[operator].items():
                j_ped, j_ekf = self.predictors.index("ped"), self.predictors.index(PAPER_EKF)
                j_ref = self.predictors.index(REFERENCE)
                r = scores.rms[:, c, :]
                entry[f"{kind}_improvement_vs_ekf"] = _improvement(r[:, j_ped], r[:, j_ekf])
                entry[f"{kind}_improvement_vs_{REFERENCE}"] = _improvement(r[:, j_ped], r[:, j_ref])
                entry[f"{kind}_improvement_per_seed_vs_ekf"] = _per_seed(r[:, j_ped], r[:, j_ekf])
            by_mode[mode] = entry
        if cfg.headline_mode not in by_mode:
            return None
        head = by_mode[cfg.headline_mode]
        out: dict[str, Any] = {
            "error": cfg.average_error, "loss": cfg.average_loss, "loss_model": "bernoulli",
            "mode": cfg.headline_mode,
        }
        for kind in ("position", "force"):
            if f"{kind}_improvement_vs_ekf" in head:
                out[f"{kind}_improvement_vs_ekf"] = head[f"{kind}_improvement_vs_ekf"]
                out[f"{kind}_improvement_vs_{REFERENCE}"] = head[f"{kind}_improvement_vs_{REFERENCE}"]
        out["paper"] = {f"{k}_improvement_vs_ekf": v for k, v in PAPER_AVERAGE_CASE.items()}
        out["by_mode"] = by_mode
        return out

    def to_dict(self, *, raw: bool = True) -> dict[str, Any]:
        """The result as JSON: DESIGN.md's ``transmission`` shape plus tuning, leakage and, with ``raw``, the raw
        per-seed scores (needed by :meth:`from_dict`)."""
        out: dict[str, Any] = {
            **self._json_head("transmission"),
            "cells": self.summary("expert"),
            "average_case": self.average_case("expert"),
        }
        if "novice" in self.raw:
            out["novice"] = {"cells": self.summary("novice"), "average_case": self.average_case("novice")}
        out.update(run_record(self, raw=raw))
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TransmissionResult:
        """Rebuild a result saved with ``to_dict(raw=True)`` (tables and figures from saved results).

        Raises
        ------
        ConfigError
            If ``d`` is not a saved transmission result with raw scores.
        """
        return cls(config=TransmissionConfig.from_dict(d["config"]),
                   drop_threshold_N=list(d.get("drop_threshold_N", [])), **run_record_from_dict(d, "transmission"))


def _improvement(ped: np.ndarray, other: np.ndarray) -> float | None:
    """``1 - mean(ped) / mean(other)`` over seeds (None if undefined)."""
    with np.errstate(over="ignore", invalid="ignore"):
        a, b = float(np.mean(ped)), float(np.mean(other))
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return None
    return 1.0 - a / b


def _per_seed(ped: np.ndarray, other: np.ndarray) -> dict[str, Any]:
    """Per-seed improvements ``1 - ped_s / other_s``: mean with CI and the worst seed."""
    from telesurg.experiments._stats import mean_ci

    with np.errstate(divide="ignore", invalid="ignore"):
        v = 1.0 - ped / other
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "ci95": [None, None], "min": None}
    return {**mean_ci(v).to_dict(), "min": float(np.min(v))}


def run(
    config: TransmissionConfig,
    rng: np.random.Generator | int,
    *,
    demos: DemoSet | None = None,
    model: ExpertModel | None = None,
    executor: Executor | None = None,
    progress: ProgressFn | None = None,
) -> TransmissionResult:
    """Run Experiment 1.

    Parameters
    ----------
    rng : numpy.random.Generator or int
        The base seed of the randomness scheme (a Generator gives one draw).
        The same base seed gives the same result on any executor.
    demos : DemoSet, optional
        The user's demonstrations instead of synthetic ones: seed ``r`` holds
        out demonstration ``r mod N`` and fits on the rest; there are at most
        ``N`` seeds.  Novice trajectories stay synthetic.
    model : ExpertModel, optional
        A fixed model instead of one fitted per seed (the streamed
        demonstrations must not be its training data; with ``demos`` from the
        very file the model was fitted on this is refused).
    executor : SerialExecutor, ProcessExecutor or DaskExecutor, optional
        Default: serial, in this process.
    progress : callable, optional
        ``progress(done, total)`` after each finished task.

    Raises
    ------
    ConfigError
        On an invalid configuration or argument.
    DataError
        On unusable demonstrations (e.g. no skin contact), or a leak.
    """
    if not isinstance(config, TransmissionConfig):
        raise ConfigError(f"config must be a TransmissionConfig, got {type(config).__name__}")
    sw = run_sweep(config, rng, demos=demos, model=model, executor=executor, progress=progress)
    out = sw.output
    return TransmissionResult(config=sw.config, base_seed=sw.base_seed, n_seeds=out.n_seeds, raw=out.raw,
                              tuned=out.tuned, leakage=out.leakage, drop_threshold_N=out.drop_threshold_N,
                              seconds=out.seconds, source=sw.source)
