"""What every seed of Experiment 1 and the delay sweep shares (:class:`Protocol`), and its random streams.

The protocol (no leakage) and the randomness scheme of :func:`stream_rng` are in ``docs/experiments.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from telesurg._validation import choice, integer
from telesurg.errors import ConfigError

# build_predictor and with_handshake are re-exported for importers outside this package that
# still use this module's path (telesurg.teleop._live, tests/predict, benchmarks/bench_transmission).
from telesurg.experiments._cell import MODES, with_handshake
from telesurg.experiments._grids import GRIDS
from telesurg.experiments._predictors import FORCE_ONLY, KNOWN, PREDICTORS, REFERENCE, build_predictor
from telesurg.experiments._streams import STREAM_KINDS

__all__ = ["OPERATORS", "Protocol", "build_predictor", "stream_rng", "with_handshake"]

#: Operator populations of the streamed trajectories.
OPERATORS: tuple[str, ...] = ("expert", "novice")


def stream_rng(base_seed: int, *key: int) -> np.random.Generator:
    """PCG64 on ``SeedSequence(base_seed, spawn_key=key)``: stream ``key`` of the randomness scheme."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(base_seed, spawn_key=key)))


@dataclass(frozen=True)
class Protocol:
    """What every seed of an experiment shares.

    Parameters
    ----------
    n_demos : int, default 10
        Synthetic expert demonstrations per seed (>= 3: the model sees
        ``n_demos - 1`` and needs 2).
    kmax : int, default 10
        Largest K of the expert model's BIC sweep.
    predictors : tuple of str, default all
        A selection of :data:`~telesurg.experiments._predictors.KNOWN`
        (default :data:`~telesurg.experiments._predictors.PREDICTORS`; the
        force-only ablations need ``streams=("force",)``) that includes the
        reference (paired differences are taken against it).
    operators : tuple of str, default all
        Which held-out trajectories to stream.
    tuning : {"full", "smoke"}, default "full"
        Tuning grids (:data:`~telesurg.experiments._grids.GRIDS`).
    tune_error, tune_loss : float, default 0.12, 0.10
        The average-case channel the baselines are tuned at.
    modes : tuple of str, default all
        Corruption modes the cells use (one tuning each).
    tune_streams : int, default 5
        Training demonstrations the baselines are tuned on (the first ones of
        the training set; more add lanes, not information).
    puncture_window_s : float, default 0.05
        Half-width of the puncture windows, seconds.
    delay_cap_s : float, default 0.5
        Longest breakthrough rendering delay searched, seconds.
    """

    base_seed: int
    n_demos: int = 10
    kmax: int = 10
    predictors: tuple[str, ...] = PREDICTORS
    operators: tuple[str, ...] = OPERATORS
    streams: tuple[str, ...] = STREAM_KINDS
    tuning: str = "full"
    tune_error: float = 0.12
    tune_loss: float = 0.10
    modes: tuple[str, ...] = MODES
    tune_streams: int = 5
    puncture_window_s: float = 0.05
    delay_cap_s: float = 0.5

    def validate(self) -> None:
        """Raise ConfigError on a count out of range, an unknown or repeated name, or no reference predictor."""
        integer("Protocol", "n_demos", self.n_demos, 3)  # hold one out, fit on at least 2
        integer("Protocol", "kmax", self.kmax, 1)
        _subset("predictors", self.predictors, KNOWN)
        force_only = [p for p in self.predictors if p in FORCE_ONLY]
        if force_only and "position" in self.streams:
            raise ConfigError(f"predictors {force_only} reconstruct the force stream only: use streams=('force',)")
        if REFERENCE not in self.predictors:
            raise ConfigError(f"predictors must include the reference {REFERENCE!r} (paired differences)")
        _subset("operators", self.operators, OPERATORS)
        _subset("streams", self.streams, STREAM_KINDS)
        _subset("modes", self.modes, MODES)
        integer("Protocol", "tune_streams", self.tune_streams, 1)
        choice("Protocol", "tuning", self.tuning, sorted(GRIDS))


def _subset(name: str, values: Sequence[str], allowed: Sequence[str]) -> None:
    bad = isinstance(values, str) or not values or any(v not in allowed for v in values)
    if bad or len(set(values)) != len(values):
        raise ConfigError(f"{name} must be a non-empty selection of {list(allowed)} without repeats, got {values!r}")
