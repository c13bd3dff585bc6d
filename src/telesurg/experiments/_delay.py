"""Beyond the paper: one-way delay with jitter at 10 % loss, scored against the *current* truth.

No predictor of the sweep (:func:`run`) is told a sample's age, so none can compensate the delay by itself.
:func:`run_ahead` scores the same force stream with predictors that are told it and predict ahead of the
delay (:mod:`telesurg.experiments._ahead`).  What both measure is described in ``docs/experiments.md``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from telesurg._validation import integer, non_negative, probability
from telesurg.data import DemoSet
from telesurg.errors import ConfigError
from telesurg.experiments._cell import Cell
from telesurg.experiments._exec import Executor
from telesurg.experiments._predictors import PREDICTORS
from telesurg.experiments._protocol import OPERATORS, Protocol
from telesurg.experiments._results import RawScores, SweepResultMixin, run_record, run_record_from_dict
from telesurg.experiments._streams import STREAM_KINDS
from telesurg.experiments._sweep import ConfigJSONMixin, ProgressFn, run_sweep, tuples_from_lists
from telesurg.model import ExpertModel

if TYPE_CHECKING:
    from telesurg.experiments._ahead import AheadResult

__all__ = ["DelayConfig", "DelayResult", "run", "run_ahead"]


@dataclass(frozen=True)
class DelayConfig(ConfigJSONMixin):
    """The delay sweep (validated when built).

    Parameters
    ----------
    delays_ms : tuple of float
        One-way delays, milliseconds.
    jitter : float
        Standard deviation of the normal jitter, as a fraction of the delay.
    loss : float
        Bernoulli loss rate.
    seeds, n_demos, kmax, predictors, streams, operators, tuning
        As for :class:`~telesurg.experiments.TransmissionConfig`.
    delay_cap_s : float
        Longest breakthrough rendering delay searched, seconds (beyond it: missed).
    """

    delays_ms: tuple[float, ...] = (0.0, 20.0, 50.0, 100.0, 200.0)
    jitter: float = 0.1
    loss: float = 0.10
    seeds: int = 20
    n_demos: int = 10
    kmax: int = 10
    predictors: tuple[str, ...] = PREDICTORS
    streams: tuple[str, ...] = STREAM_KINDS
    operators: tuple[str, ...] = OPERATORS
    tuning: str = "full"
    delay_cap_s: float = 0.5

    def __post_init__(self) -> None:
        tuples_from_lists(self, ("delays_ms", "predictors", "streams", "operators"))
        d = self.delays_ms
        if isinstance(d, str) or not isinstance(d, tuple) or not d:
            raise ConfigError(f"DelayConfig: delays_ms must be a non-empty tuple of delays (ms), got {d!r}")
        object.__setattr__(self, "delays_ms",
                           tuple(non_negative("DelayConfig", f"delays_ms[{i}]", x) for i, x in enumerate(d)))
        non_negative("DelayConfig", "jitter", self.jitter)
        if probability("DelayConfig", "loss", self.loss) == 1.0:
            raise ConfigError("DelayConfig: loss must be < 1 (nothing would arrive), got 1.0")
        integer("DelayConfig", "seeds", self.seeds, 1)
        if not self.delay_cap_s > max(self.delays_ms) / 1e3:
            raise ConfigError("DelayConfig: delay_cap_s must exceed the longest delay")
        self.protocol(0).validate()

    @classmethod
    def smoke(cls) -> DelayConfig:
        """The tests' configuration (seconds): 2 seeds, delays 0 and 50 ms, expert trajectories only."""
        return cls(delays_ms=(0.0, 50.0), seeds=2, n_demos=4, kmax=3, tuning="smoke", operators=("expert",))

    def protocol(self, base_seed: int) -> Protocol:
        """The shared protocol: baselines tuned without corruption (mode ``"none"``)."""
        return Protocol(base_seed=base_seed, n_demos=self.n_demos, kmax=self.kmax, predictors=self.predictors,
                        operators=self.operators, streams=self.streams, tuning=self.tuning, modes=("none",),
                        delay_cap_s=self.delay_cap_s)

    def cells(self, operator: str = "expert") -> tuple[Cell, ...]:
        """One cell per delay, the same for both operators: Bernoulli ``loss``, no corruption, jitter with a delay."""
        return tuple(Cell(0.0, self.loss, "none", "bernoulli", delay_ms=d, jitter=self.jitter if d else 0.0)
                     for d in self.delays_ms)


@dataclass(frozen=True, eq=False)
class DelayResult(SweepResultMixin):
    """Outcome of :func:`run` (attributes as for :class:`~telesurg.experiments.TransmissionResult`)."""

    config: DelayConfig
    base_seed: int
    n_seeds: int
    raw: dict[str, dict[str, RawScores]]
    tuned: list[dict[str, Any]]
    leakage: list[dict[str, Any]]
    seconds: dict[str, float] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)

    def to_dict(self, *, raw: bool = True) -> dict[str, Any]:
        """The result as JSON, ``{"cells": [{"delay_ms", "jitter", "position_rms_mm": {...}, ...}], ...}``.

        With ``raw``, the raw per-seed scores too (needed by :meth:`from_dict`).
        """
        out: dict[str, Any] = {
            **self._json_head("delay"),
            "scored_against": "current truth (the value being sent at the receive tick)",
            "cells": self.summary("expert"),
        }
        if "novice" in self.raw:
            out["novice"] = {"cells": self.summary("novice")}
        out.update(run_record(self, raw=raw))
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DelayResult:
        """Rebuild a result saved with ``to_dict(raw=True)``.

        Raises
        ------
        ConfigError
            If ``d`` is not a saved delay result with raw scores.
        """
        return cls(config=DelayConfig.from_dict(d["config"]), **run_record_from_dict(d, "delay"))


def run(
    config: DelayConfig,
    rng: np.random.Generator | int,
    *,
    demos: DemoSet | None = None,
    model: ExpertModel | None = None,
    executor: Executor | None = None,
    progress: ProgressFn | None = None,
) -> DelayResult:
    """Run the delay sweep.

    ``rng`` (the base seed), ``demos``, ``model``, ``executor`` and ``progress`` are as for
    :func:`telesurg.experiments.run_transmission`.

    Raises
    ------
    ConfigError
        On an invalid configuration or argument.
    DataError
        On unusable demonstrations, or a leak.
    """
    if not isinstance(config, DelayConfig):
        raise ConfigError(f"config must be a DelayConfig, got {type(config).__name__}")
    sw = run_sweep(config, rng, demos=demos, model=model, executor=executor, progress=progress)
    out = sw.output
    return DelayResult(config=sw.config, base_seed=sw.base_seed, n_seeds=out.n_seeds, raw=out.raw, tuned=out.tuned,
                       leakage=out.leakage, seconds=out.seconds, source=sw.source)


def run_ahead(
    config: DelayConfig,
    rng: np.random.Generator | int,
    *,
    executor: Executor | None = None,
    progress: ProgressFn | None = None,
) -> AheadResult:
    """The sweep's force stream with prediction ahead of the delay: :func:`telesurg.experiments._ahead.run`.

    The same ``config`` and ``rng`` give the same seeds, streams and channel draws as :func:`run`, so the
    ``hold`` and ``ped`` force scores of both agree; the extra predictors are ``ahead_ped`` and
    ``ahead_slope``.
    """
    from telesurg.experiments._ahead import run as run_ahead_sweep  # _ahead imports this module

    return run_ahead_sweep(config, rng, executor=executor, progress=progress)
