"""The shared protocol of the transmission and delay experiments: what every seed shares, and its random streams.

Protocol (no leakage)
---------------------
For every seed ``r``:

1. **Data.**  A fresh set of ``n_demos`` synthetic expert demonstrations and
   one novice-like trajectory (``operator="novice"``: slower, hesitant,
   larger deviation).  With the user's ``demos``, replicate ``r`` holds out
   demonstration ``r mod N`` instead.
2. **Model.**  One expert model per seed, fitted on the ``N - 1`` other
   demonstrations; the held-out one is streamed (leave-one-out, one fold per
   seed rather than every fold, to keep the sweep affordable).  The novice
   trajectory was never seen by any model.  Every stream's demonstration is
   checked against the training set by id *and* by content fingerprint
   (:mod:`telesurg.experiments._prepare`).
3. **Tuning.**  The baselines' parameters are chosen on the *training*
   demonstrations' streams only, in two stages
   (:mod:`telesurg.experiments._tuning`, grids in
   :mod:`telesurg.experiments._grids`).
4. **Cells.**  The held-out streams go through every cell's channel and
   every predictor (:mod:`telesurg.experiments._run_cells`); all predictors
   of a cell see the *same* impaired stream (paired comparison), and all
   cells of a seed share one channel random stream (common random numbers:
   the packets lost at 10 % are a subset of those lost at 20 %).  Tick 0 is
   the session's handshake (:func:`~telesurg.experiments._cell.with_handshake`).

Randomness scheme
-----------------
Every draw comes from :func:`stream_rng`, ``np.random.SeedSequence(base_seed,
spawn_key=key)`` (the same numbers as ``SeedSequence(base_seed).spawn(...)``
children), with

=========================  ==============================================
key                         used for
=========================  ==============================================
``(r, 0)``                  the seed's expert demonstrations
``(r, 1)``                  its novice trajectory
``(r, 2, kind, mode)``      the tuning channel (kind and mode as indices)
``(r, 3, operator, kind)``  every cell's channel (the same for all cells)
``(r, 4, operator, kind)``  the start of the timed outage
``(r, 5, kind, mode)``      PED's own tuning channel (when its grid has a choice)
``(r, 6, kind, mode, c)``   the damping stage's channels (c: 0 average case, 1 bursts)
=========================  ==============================================

so a task's result depends only on its arguments, never on the worker that
runs it or on the order tasks run in.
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
from telesurg.experiments._predictors import PREDICTORS, REFERENCE, build_predictor
from telesurg.experiments._streams import STREAM_KINDS

__all__ = ["OPERATORS", "Protocol", "build_predictor", "stream_rng", "with_handshake"]

#: Operator populations of the streamed trajectories.
OPERATORS: tuple[str, ...] = ("expert", "novice")


def stream_rng(base_seed: int, *key: int) -> np.random.Generator:
    """The random stream ``key`` of the randomness scheme (see the module notes).

    Parameters
    ----------
    base_seed : int
        The experiment's base seed.
    *key : int
        The stream's spawn key.

    Returns
    -------
    numpy.random.Generator
        PCG64 on ``SeedSequence(base_seed, spawn_key=key)``.
    """
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(base_seed, spawn_key=key)))


@dataclass(frozen=True)
class Protocol:
    """What every seed of an experiment shares (see the module notes).

    Parameters
    ----------
    base_seed : int
    n_demos : int, default 10
        Synthetic expert demonstrations per seed (>= 3: the model sees
        ``n_demos - 1`` and needs 2).
    kmax : int, default 10
        Largest K of the expert model's BIC sweep.
    predictors : tuple of str, default all
        A selection of :data:`~telesurg.experiments._predictors.PREDICTORS`
        that includes the reference (paired differences are taken against it).
    operators : tuple of str, default all
        Which held-out trajectories to stream.
    streams : tuple of str, default all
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
        """Check the settings.

        Raises
        ------
        ConfigError
            On a count out of range, an unknown or repeated name, or no reference predictor.
        """
        integer("Protocol", "n_demos", self.n_demos, 3)  # hold one out, fit on at least 2
        integer("Protocol", "kmax", self.kmax, 1)
        _subset("predictors", self.predictors, PREDICTORS)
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
