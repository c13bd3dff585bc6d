"""The shared protocol of the transmission and delay experiments: seeds, tasks, predictors.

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
   checked against the training set by id *and* by content fingerprint.
3. **Tuning.**  The baselines' parameters are chosen by
   :func:`telesurg.predict.tune` on the *training* demonstrations' streams,
   impaired at the average-case channel (12 % error, 10 % Bernoulli loss),
   once per corruption mode (``bitflip``, ``noise``) and once without
   corruption (``none``, used by the error-free and delay cells); each cell
   uses the values tuned for its mode.  The gated filter's velocity damping
   (``tau_s``, with ``q`` again) is tuned in a second stage: the lowest RMS
   on the same streams in Gilbert-Elliott bursts of 50 ms at the same rates,
   among the settings that cost the average-case channel at most 2 %
   (:func:`_tune_damping`: damping only matters in gaps the Bernoulli
   channel does not make).  PED's position predictor wraps the
   gated filter with the gated baseline's tuned values, so the two differ
   only by the expert term.  PED's force predictor runs with its documented
   defaults (not tuned).
4. **Cells.**  The held-out streams go through every cell's channel and
   every predictor; all predictors of a cell see the *same* impaired stream
   (paired comparison), and all cells of a seed share one channel random
   stream (common random numbers: the packets lost at 10 % are a subset of
   those lost at 20 %).  Tick 0 is the session's handshake: every predictor
   starts from the true first sample (:func:`with_handshake`).

Randomness scheme
-----------------
Every draw comes from ``np.random.SeedSequence(base_seed, spawn_key=key)``
(the same numbers as ``SeedSequence(base_seed).spawn(...)`` children), with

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

Transmission-error sizes
------------------------
``bitflip`` flips one random bit of one field's float32 encoding (huge
values, NaN and Inf happen).  ``noise`` adds a gross error of uniform size
in 10-50 mm to one position field, or 10-50 N to one force field, with a
random sign (:class:`telesurg.channel.Corruption` defaults,
``noise_scale=1`` in the stream's units).
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from telesurg.channel import (
    BernoulliLoss,
    ChannelConfig,
    Corruption,
    Delay,
    GilbertElliottLoss,
    ImpairedStream,
    Outage,
    impair,
)
from telesurg.data import Demonstration, DemoSet
from telesurg.errors import ConfigError, DataError
from telesurg.experiments import _metrics as metrics
from telesurg.experiments._streams import STREAM_KINDS, Stream, streams_from_demo
from telesurg.model import ExpertModel, model_from_dict, model_to_dict
from telesurg.predict import (
    GatedKalmanPredictor,
    HoldPredictor,
    KalmanPredictor,
    LinearPredictor,
    PEDForcePredictor,
    PEDPositionPredictor,
    Predictor,
    run_batch,
    tune,
)

__all__ = [
    "MODES",
    "OPERATORS",
    "PREDICTORS",
    "REFERENCE",
    "Cell",
    "CellsOutput",
    "CellsTask",
    "Prepared",
    "PrepareTask",
    "Protocol",
    "parse_loss_model",
    "prepare_seed",
    "run_cells",
    "with_handshake",
]

#: Every predictor, in table order.
PREDICTORS: tuple[str, ...] = ("hold", "linear", "ekf", "ekf_ca", "ekf_gated", "ped")
#: The strong baseline every paired difference is taken against.
REFERENCE = "ekf_gated"
#: The paper-style baseline of the average-case comparison.
PAPER_EKF = "ekf"
#: Operator populations of the streamed trajectories.
OPERATORS: tuple[str, ...] = ("expert", "novice")
#: Corruption modes; ``"none"`` marks an error-free cell.
MODES: tuple[str, ...] = ("bitflip", "noise", "none")
#: ``"noise"`` error size, in the stream's units (mm or N): uniform in [lo, hi], random sign.
NOISE_RANGE: tuple[float, float] = (10.0, 50.0)

_TUNED = ("linear", "ekf", "ekf_ca", "ekf_gated")

#: Tuning grids per stream kind.  cv ``q``: white-noise acceleration density
#: (units²/s³); ca ``q``: white-noise jerk density (units²/s⁵); ``r``: measurement
#: variance (units²); ``gate``: innovation gate in standard deviations.  The gate
#: stops at 20 σ: on the training streams 40-80 σ scores about as well (the
#: objective is flat there), but such a gate lets 10-50 N corruption through,
#: and in exploratory runs the filter so tuned diverged on held-out streams
#: (RMS of 10²-10³ N after a corrupted sample kicked its velocity before a gap).
GRIDS: dict[str, dict[str, dict[str, dict[str, list[Any]]]]] = {
    "full": {
        "position": {
            "linear": {"horizon_s": [None, 0.002, 0.005, 0.02, 0.1]},
            "ekf": {"q": [1e1, 1e3, 1e5, 1e7], "r": [1e-4, 1e-2, 1.0, 1e2]},
            "ekf_ca": {"q": [1e3, 1e5, 1e7, 1e9], "r": [1e-4, 1e-2, 1.0, 1e2]},
            "ekf_gated": {"q": [1e4, 1e5, 1e6, 1e7], "r": [1e-4, 1e-3, 1e-2], "gate": [3.0, 5.0, 10.0, 20.0]},
            # stage 2 (see _tune_damping): the velocity's correlation time, s (None: undamped), and q again
            "ekf_gated_damping": {"tau_s": [None, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.3],
                                  "q": [1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8]},
            # PED's weight of the expert's velocity, with the gated filter's tuned values inside (0: the gated
            # filter).  Fixed at 1 (the precision-weighted fusion): the term acts only after a breakthrough,
            # which the tuning channel's short Bernoulli gaps hardly cover (tuned on them, the weight came
            # out anywhere from 0.1 to 3 with RMS differences of 0.1 %).
            "ped": {"expert_weight": [1.0]},
        },
        "force": {
            "linear": {"horizon_s": [None, 0.002, 0.005, 0.02, 0.1]},
            "ekf": {"q": [1e1, 1e3, 1e5, 1e7], "r": [1e-3, 1e-1, 1e1, 1e3]},
            "ekf_ca": {"q": [1e3, 1e5, 1e7, 1e9], "r": [1e-3, 1e-1, 1e1, 1e3]},
            "ekf_gated": {"q": [1e4, 1e5, 1e6, 1e7], "r": [1e-3, 1e-2, 1e-1], "gate": [3.0, 5.0, 10.0, 20.0],
                          "n_confirm": [2, 3]},
            "ekf_gated_damping": {"tau_s": [None, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.3],
                                  "q": [1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8]},
        },
    },
    # a few seconds: one value where the full grid's choice is stable, two for the gated filter
    "smoke": {
        "position": {
            "linear": {"horizon_s": [0.002]},
            "ekf": {"q": [1e5], "r": [1e-2]},
            "ekf_ca": {"q": [1e7], "r": [1e-2]},
            "ekf_gated": {"q": [1e5, 1e6], "r": [1e-3], "gate": [3.0, 10.0]},
            "ekf_gated_damping": {"tau_s": [None, 0.05]},
            "ped": {"expert_weight": [1.0]},
        },
        "force": {
            "linear": {"horizon_s": [0.002]},
            "ekf": {"q": [1e5], "r": [1e-1]},
            "ekf_ca": {"q": [1e7], "r": [1e-1]},
            "ekf_gated": {"q": [1e5, 1e6], "r": [1e-1], "gate": [3.0, 10.0]},
            "ekf_gated_damping": {"tau_s": [None, 0.05]},
        },
    },
}

#: The bursty training channel of the damping stage: mean bursts of 50 ms at the tuning loss rate.
DAMPING_LOSS_MODEL = "ge50"
#: Largest increase of the average-case training RMS the damping stage accepts (relative).
DAMPING_TOLERANCE = 0.02

_LOSS_MODEL = re.compile(r"^(bernoulli|ge(\d+(?:\.\d+)?)|outage(\d+(?:\.\d+)?))$")


def parse_loss_model(name: str) -> tuple[str, float]:
    """``"bernoulli"`` → ``("bernoulli", 0)``; ``"ge50"`` → ``("ge", 50.0)``; ``"outage500"`` → ``("outage", 500.0)``.

    ``geB``: Gilbert-Elliott loss with mean bursts of ``B`` ms at the cell's
    overall loss rate.  ``outageD``: the cell's Bernoulli loss plus one
    outage of ``D`` ms, starting at a random time after skin contact.

    Raises
    ------
    ConfigError
        On any other name.
    """
    m = _LOSS_MODEL.match(name) if isinstance(name, str) else None
    if m is None:
        raise ConfigError(f"loss model must be 'bernoulli', 'ge<ms>' or 'outage<ms>', got {name!r}")
    if m.group(2):
        return "ge", float(m.group(2))
    if m.group(3):
        return "outage", float(m.group(3))
    return "bernoulli", 0.0


@dataclass(frozen=True)
class Cell:
    """One channel condition of an experiment grid.

    Attributes
    ----------
    error : float
        Fraction of delivered packets corrupted.
    loss : float
        Loss rate (overall, for Gilbert-Elliott; the background Bernoulli
        rate, for an outage cell).
    mode : {"bitflip", "noise", "none"}
        Corruption mode (``"none"`` iff ``error == 0``).
    loss_model : str
        See :func:`parse_loss_model`.
    delay_ms : float, default 0
        One-way delay.
    jitter : float, default 0
        Normal jitter's standard deviation as a fraction of the delay.
    """

    error: float
    loss: float
    mode: str
    loss_model: str
    delay_ms: float = 0.0
    jitter: float = 0.0

    def __post_init__(self) -> None:
        for name in ("error", "loss"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
                raise ConfigError(f"cell {name} must be a rate in [0, 1], got {v!r}")
        if self.mode not in MODES:
            raise ConfigError(f"cell mode must be one of {MODES}, got {self.mode!r}")
        if (self.mode == "none") != (self.error == 0.0):
            raise ConfigError(f"cell mode 'none' goes with error 0 and only then, got {self.mode!r}, {self.error!r}")
        parse_loss_model(self.loss_model)
        finite = math.isfinite(self.delay_ms) and math.isfinite(self.jitter)
        if not (finite and self.delay_ms >= 0 and self.jitter >= 0):
            raise ConfigError(f"cell delay_ms and jitter must be finite and >= 0, got {self.delay_ms}, {self.jitter}")

    @property
    def tuning_mode(self) -> str:
        """Which tuned parameters the cell uses."""
        return self.mode

    def to_dict(self) -> dict[str, object]:
        return {"error": self.error, "loss": self.loss, "mode": self.mode, "loss_model": self.loss_model,
                "delay_ms": self.delay_ms, "jitter": self.jitter}

    def channel(self, kind: str, outage_start_s: float, period_s: float) -> ChannelConfig:
        """The channel of this cell for one stream kind."""
        lm, ms = parse_loss_model(self.loss_model)
        outages: tuple[Outage, ...] = ()
        if lm == "ge" and self.loss > 0.0:
            loss: BernoulliLoss | GilbertElliottLoss = GilbertElliottLoss.from_loss_and_burst(
                self.loss, burst_ms=ms, period_s=period_s)
        else:
            loss = BernoulliLoss(self.loss)
        if lm == "outage":
            outages = (Outage(outage_start_s, ms / 1e3),)
        corruption = Corruption() if self.mode == "none" else Corruption(
            self.error, self.mode, noise_scale=1.0, noise_lo=NOISE_RANGE[0], noise_hi=NOISE_RANGE[1])
        d = self.delay_ms / 1e3
        delay = Delay(d, jitter="normal", jitter_s=self.jitter * d) if d > 0 and self.jitter > 0 else Delay(d)
        return ChannelConfig(loss=loss, outages=outages, corruption=corruption, delay=delay, period_s=period_s)


@dataclass(frozen=True)
class Protocol:
    """What every seed of an experiment shares (see the module notes).

    Attributes
    ----------
    base_seed : int
    n_demos : int
        Synthetic expert demonstrations per seed (the model sees ``n_demos - 1``).
    kmax : int
        Largest K of the expert model's BIC sweep.
    predictors : tuple of str
    operators : tuple of str
        Which held-out trajectories to stream.
    streams : tuple of str
    tuning : {"full", "smoke"}
        Tuning grids (:data:`GRIDS`).
    tune_error, tune_loss : float
        The average-case channel the baselines are tuned at.
    modes : tuple of str
        Corruption modes the cells use (one tuning each).
    tune_streams : int
        Training demonstrations the baselines are tuned on (the first ones of
        the training set; more add lanes, not information).
    puncture_window_s : float
        Half-width of the puncture windows, seconds.
    delay_cap_s : float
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
        if isinstance(self.n_demos, bool) or not isinstance(self.n_demos, int) or self.n_demos < 3:
            raise ConfigError(f"n_demos must be an integer >= 3 (the model needs 2 after holding one out), "
                              f"got {self.n_demos!r}")
        if isinstance(self.kmax, bool) or not isinstance(self.kmax, int) or self.kmax < 1:
            raise ConfigError(f"kmax must be an integer >= 1, got {self.kmax!r}")
        _subset("predictors", self.predictors, PREDICTORS)
        if REFERENCE not in self.predictors:
            raise ConfigError(f"predictors must include the reference {REFERENCE!r} (paired differences)")
        _subset("operators", self.operators, OPERATORS)
        _subset("streams", self.streams, STREAM_KINDS)
        _subset("modes", self.modes, MODES)
        if isinstance(self.tune_streams, bool) or not isinstance(self.tune_streams, int) or self.tune_streams < 1:
            raise ConfigError(f"tune_streams must be an integer >= 1, got {self.tune_streams!r}")
        if self.tuning not in GRIDS:
            raise ConfigError(f"tuning must be one of {sorted(GRIDS)}, got {self.tuning!r}")


def _subset(name: str, values: Sequence[str], allowed: Sequence[str]) -> None:
    bad = isinstance(values, str) or not values or any(v not in allowed for v in values)
    if bad or len(set(values)) != len(values):
        raise ConfigError(f"{name} must be a non-empty selection of {list(allowed)} without repeats, got {values!r}")


def _rng(base_seed: int, *key: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(base_seed, spawn_key=key)))


def with_handshake(imp: ImpairedStream, truth: np.ndarray) -> ImpairedStream:
    """The impaired stream with tick 0 carrying the true first sample (the handshake).

    Both ends agree on the start value when the session opens, so every
    predictor starts from the truth (``run_stream``'s default start value is
    the first usable received value): a corrupted first packet would otherwise
    be rendered until a filter's jump recovery re-acquires the stream, an
    artefact of the start-up and not of the channel.  The channel counts
    (``stats``) are left as drawn.
    """
    received = imp.received.copy()
    received[0] = truth[0]
    arrived = imp.arrived.copy()
    arrived[0] = True
    corrupted = imp.corrupted.copy()
    corrupted[0] = False
    seq = imp.seq_at_tick.copy()
    seq[0] = 0
    return replace(imp, received=received, arrived=arrived, corrupted=corrupted, seq_at_tick=seq)


def _impair_with_handshake(config: ChannelConfig) -> Any:
    def impair_fn(stream: np.ndarray, rng: np.random.Generator) -> ImpairedStream:
        return with_handshake(impair(stream, config, rng), stream)

    return impair_fn


# ------------------------------------------------------------------ phase 1: prepare a seed


@dataclass(frozen=True)
class PrepareTask:
    """Phase 1 of one seed: data, model fit and baseline tuning."""

    protocol: Protocol
    replicate: int
    demos: DemoSet | None = None
    model: Mapping[str, Any] | None = None  # a user's model, as model_to_dict()


@dataclass(frozen=True)
class Prepared:
    """What phase 1 hands to the cell tasks of one seed.

    Attributes
    ----------
    replicate : int
    model : dict
        The expert model (``model_to_dict``), rebuilt by every cell task.
    tuned : dict
        ``kind -> mode -> predictor -> {"params": {...}, "rms": score | None}``.
    streams : dict
        ``operator -> kind -> Stream``: the held-out trajectories.
    leakage : dict
        Ids and fingerprints of the training set and of each streamed demo.
    drop_threshold_N : float
        False-drop threshold (half the median training breakthrough drop).
    """

    replicate: int
    model: dict[str, Any]
    tuned: dict[str, dict[str, dict[str, dict[str, Any]]]]
    streams: dict[str, dict[str, Stream]]
    leakage: dict[str, Any]
    drop_threshold_N: float


def _renamed(demos: DemoSet, prefix: str) -> DemoSet:
    """Ids unique across seeds (``s3-e7``), so leakage checks are meaningful."""
    return DemoSet(tuple(Demonstration(f"{prefix}{d.demo_id}", d.t_s, d.position_mm, d.force_N, d.torque_Nm)
                         for d in demos), source=demos.source, sha256=demos.sha256)


def prepare_seed(task: PrepareTask) -> Prepared:
    """Phase 1 of one seed (a top-level function: spawn- and Dask-safe)."""
    with threadpool_limits(limits=1):
        return _prepare(task)


def _prepare(task: PrepareTask) -> Prepared:
    from telesurg.sim import generate_demonstrations

    pr, r = task.protocol, task.replicate
    if task.demos is not None:
        n = len(task.demos)
        if n < 3:
            raise ConfigError(f"--demos needs at least 3 demonstrations (train on 2, stream 1), found {n}")
        held = task.demos[r % n]
        train = task.demos.without(held.demo_id)
    else:
        expert = _renamed(generate_demonstrations(pr.n_demos, _rng(pr.base_seed, r, 0)), f"s{r}-e")
        held = expert[len(expert) - 1]
        train = expert.without(held.demo_id)
    novice = None
    if "novice" in pr.operators:
        novice = _renamed(generate_demonstrations(1, _rng(pr.base_seed, r, 1), operator="novice"), f"s{r}-n")[0]

    if task.model is not None:
        model = model_from_dict(dict(task.model))
        model_dict = dict(task.model)
        if task.demos is not None and task.demos.sha256 and model.source_.get("sha256") == task.demos.sha256:
            raise ConfigError(
                "the model was fitted on the demonstrations being streamed (same file SHA-256): leave-one-out "
                "is impossible with a fixed model; drop --model to fit one per held-out demonstration"
            )
        trained_on: list[str] | None = None
    else:
        fitted = ExpertModel(kmax=pr.kmax).fit(train)
        trained_on = [a.demo_id for a in fitted.alignment_.demos] if fitted.alignment_ is not None else list(train.ids)
        model_dict = model_to_dict(fitted)
        model = model_from_dict(model_dict)

    train_prints = {d.demo_id: _print(d) for d in train}
    leakage: dict[str, Any] = {"train_ids": list(train.ids), "model_trained_on": trained_on,
                               "checked": trained_on is not None, "streamed": {}}
    streamed: dict[str, Demonstration] = {"expert": held}
    if novice is not None:
        streamed["novice"] = novice
    streams: dict[str, dict[str, Stream]] = {}
    for op in pr.operators:
        demo = streamed[op]
        s = streams_from_demo(demo)
        fp = s["position"].fingerprint
        if trained_on is not None and (demo.demo_id in trained_on or fp in train_prints.values()):
            raise DataError("leakage: the streamed demonstration is in the model's training set", demo=demo.demo_id)
        leakage["streamed"][op] = {"id": demo.demo_id, "fingerprint": fp}
        streams[op] = {k: s[k] for k in pr.streams}
    leakage["train_fingerprints"] = list(train_prints.values())

    tuned = _tune_all(pr, r, train, model)
    drops = model.punctures_[:, 1] - model.punctures_[:, 2] if model.punctures_.size else np.zeros(0)
    return Prepared(r, model_dict, tuned, streams, leakage, metrics.drop_threshold_N(drops))


def _print(d: Demonstration) -> str:
    from telesurg.experiments._streams import demo_fingerprint

    return demo_fingerprint(d)


def _factory(name: str) -> Any:
    if name == "linear":
        return LinearPredictor
    if name == "ekf":
        return functools.partial(KalmanPredictor, model="cv")
    if name == "ekf_ca":
        return functools.partial(KalmanPredictor, model="ca")
    if name == "ekf_gated":
        return functools.partial(GatedKalmanPredictor, model="cv")
    raise ConfigError(f"no tuning for predictor {name!r}")


def _tune_all(pr: Protocol, r: int, train: DemoSet,
              model: ExpertModel) -> dict[str, dict[str, dict[str, dict[str, Any]]]]:
    """Tune every baseline on the training streams, per stream kind and corruption mode.

    PED's position predictor has one parameter of its own, the weight of the
    expert's velocity in a gap; it is tuned the same way, on the same training
    streams and channel, with the gated filter's tuned values inside.
    """
    needed = [p for p in _TUNED if p in pr.predictors]
    if "ped" in pr.predictors and "ekf_gated" not in needed:
        needed.append("ekf_gated")  # PED's position predictor wraps the tuned gated filter
    train_streams = [streams_from_demo(d) for d in train[: pr.tune_streams]]
    out: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}
    for ki, kind in enumerate(pr.streams):
        truths = [s[kind].truth for s in train_streams]
        period = train_streams[0][kind].period_s
        out[kind] = {}
        for mi, mode in enumerate(MODES):
            if mode not in pr.modes:
                continue
            cell = Cell(0.0 if mode == "none" else pr.tune_error, pr.tune_loss, mode, "bernoulli")
            config = cell.channel(kind, 0.0, period)
            out[kind][mode] = {}
            for name in needed:
                grid = GRIDS[pr.tuning][kind][name]
                if all(len(v) == 1 for v in grid.values()):
                    out[kind][mode][name] = {"params": {k: v[0] for k, v in grid.items()}, "rms": None}
                    continue
                res = tune(_factory(name), truths, _impair_with_handshake(config), grid,
                           _rng(pr.base_seed, r, 2, ki, mi), period_s=period, max_lanes=2048)
                params = dict(res.params)
                damping = GRIDS[pr.tuning][kind].get(f"{name}_damping")
                if damping is not None:
                    params = _tune_damping(pr, r, ki, mi, name, params, damping, truths, cell, kind, period)
                out[kind][mode][name] = {"params": params, "rms": res.score}
            ped_grid = GRIDS[pr.tuning][kind].get("ped")
            if "ped" in pr.predictors and ped_grid is not None:
                if all(len(v) == 1 for v in ped_grid.values()):
                    out[kind][mode]["ped"] = {"params": {k: v[0] for k, v in ped_grid.items()}, "rms": None}
                    continue
                fp = {"model": "cv", **out[kind][mode]["ekf_gated"]["params"]}
                res = tune(functools.partial(PEDPositionPredictor, model, filter_params=fp), truths,
                           _impair_with_handshake(config), ped_grid, _rng(pr.base_seed, r, 5, ki, mi),
                           period_s=period, train_aux=[s[kind].aux for s in train_streams])
                out[kind][mode]["ped"] = {"params": dict(res.params), "rms": res.score}
    return out


def _tune_damping(pr: Protocol, r: int, ki: int, mi: int, name: str, params: dict[str, Any],
                  grid: Mapping[str, Sequence[Any]], truths: list[np.ndarray], cell: Cell, kind: str,
                  period: float) -> dict[str, Any]:
    """Stage 2 of a filter's tuning: its damping time (and ``q``) with the other stage-1 values held.

    A damped velocity matters only in gaps longer than the average-case
    Bernoulli channel makes (a few ms), so it cannot be identified there.
    Every setting of ``grid`` is scored on the training streams through that
    channel and, separately, through the same error and loss in
    Gilbert-Elliott bursts (:data:`DAMPING_LOSS_MODEL`); the setting with the
    lowest bursty RMS among those whose average-case RMS is within
    :data:`DAMPING_TOLERANCE` of the stage-1 setting's (undamped, stage-1
    ``q``) is kept -- damping may not buy bursts with the average case.
    """
    fixed = {k: v for k, v in params.items() if k not in grid}
    ref = {k: params.get(k) for k in grid}  # the stage-1 setting: tau_s None, its q
    grid = {k: list(v) if ref[k] in v else [*v, ref[k]] for k, v in grid.items()}
    factory = functools.partial(_factory(name), **fixed)
    scores = []
    for c, channel in enumerate((cell, replace(cell, loss_model=DAMPING_LOSS_MODEL))):
        res = tune(factory, truths, _impair_with_handshake(channel.channel(kind, 0.0, period)), grid,
                   _rng(pr.base_seed, r, 6, ki, mi, c), period_s=period, max_lanes=2048)
        scores.append({tuple(row[k] for k in grid): float(row["rms"]) for row in res.table})  # type: ignore[arg-type]
    average, bursty = scores
    ref_key = tuple(ref[k] for k in grid)
    ok = [p for p in average if average[p] <= (1.0 + DAMPING_TOLERANCE) * average[ref_key]]
    best = min(ok, key=lambda p: bursty[p])  # ref_key is always in ok; min keeps the first of ties
    return {**fixed, **dict(zip(grid, best, strict=True))}


# ------------------------------------------------------------------ phase 2: run the cells


@dataclass(frozen=True)
class CellsTask:
    """Phase 2: every cell for one (seed, stream kind, operator)."""

    protocol: Protocol
    replicate: int
    operator: str
    kind: str
    stream: Stream
    model: dict[str, Any]
    tuned: dict[str, dict[str, dict[str, Any]]]  # mode -> predictor -> {"params", "rms"}
    cells: tuple[Cell, ...]
    drop_threshold_N: float


@dataclass(frozen=True)
class CellsOutput:
    """Per-cell, per-predictor scores of one stream of one seed.

    Arrays are indexed ``[cell, predictor]`` (predictors in the protocol's
    order); ``delay_samples`` is ``[cell, predictor, breakthrough]``.
    ``false_drops`` and ``delay_samples`` are NaN-filled for the position stream.
    """

    replicate: int
    operator: str
    kind: str
    rms: np.ndarray
    puncture_rms: np.ndarray
    false_drops: np.ndarray
    delay_samples: np.ndarray
    realised_loss: np.ndarray
    realised_error: np.ndarray
    n_samples: int
    seconds: dict[str, float] = field(default_factory=dict)


def build_predictor(name: str, kind: str, params: Mapping[str, Mapping[str, Any]], model: ExpertModel) -> Predictor:
    """One predictor for a stream kind, with the tuned ``params[name]["params"]``."""
    p = dict(params.get(name, {}).get("params", {}))
    if name == "hold":
        return HoldPredictor()
    if name == "linear":
        return LinearPredictor(**p)
    if name == "ekf":
        return KalmanPredictor(model="cv", **p)
    if name == "ekf_ca":
        return KalmanPredictor(model="ca", **p)
    if name == "ekf_gated":
        return GatedKalmanPredictor(model="cv", **p)
    if name == "ped":
        if kind == "force":
            return PEDForcePredictor(model)
        return PEDPositionPredictor(model, filter_params={"model": "cv", **params["ekf_gated"]["params"]},
                                    **params.get("ped", {}).get("params", {}))
    raise ConfigError(f"unknown predictor {name!r}; known: {PREDICTORS}")


def run_cells(task: CellsTask) -> CellsOutput:
    """Phase 2 of one (seed, stream, operator) (a top-level function: spawn- and Dask-safe)."""
    with threadpool_limits(limits=1):
        return _run_cells(task)


def _run_cells(task: CellsTask) -> CellsOutput:
    import time

    pr, s = task.protocol, task.stream
    model = model_from_dict(task.model)
    oi, ki = OPERATORS.index(task.operator), STREAM_KINDS.index(task.kind)
    n, nc, npred = s.n, len(task.cells), len(pr.predictors)
    t = s.t_s
    # the outage starts uniformly between skin contact and the end of the stream (minus its length)
    u_outage = float(_rng(pr.base_seed, task.replicate, 4, oi, ki).random())
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    imps = []
    for cell in task.cells:
        lm, ms = parse_loss_model(cell.loss_model)
        span = max(0.0, (n - s.contact) * s.period_s - (ms / 1e3 if lm == "outage" else 0.0))
        start = s.contact * s.period_s + u_outage * span
        rng = _rng(pr.base_seed, task.replicate, 3, oi, ki)
        imps.append(with_handshake(impair(s.truth, cell.channel(task.kind, start, s.period_s), rng), s.truth))
    seconds["impair"] = time.perf_counter() - t0

    recs: dict[str, list[np.ndarray]] = {}
    for name in pr.predictors:
        t0 = time.perf_counter()
        by_mode: dict[str, list[int]] = {}
        for c, cell in enumerate(task.cells):
            by_mode.setdefault(cell.tuning_mode, []).append(c)
        out: list[np.ndarray] = [np.empty(0)] * nc
        for mode, idx in by_mode.items():
            pred = build_predictor(name, task.kind, task.tuned[mode], model)
            # the compiled kernels, bit-identical to run_stream
            recs_mode = run_batch(pred, [imps[c] for c in idx], t, max_lanes=2048,
                                  aux=[s.aux] * len(idx) if name == "ped" else None)
            for c, rec in zip(idx, recs_mode, strict=True):
                out[c] = rec
        recs[name] = out
        seconds[name] = time.perf_counter() - t0

    half = int(round(pr.puncture_window_s / s.period_s))
    mask = metrics.puncture_mask(n, s.breakthroughs, half)
    cap = int(round(pr.delay_cap_s / s.period_s))
    nb = len(s.breakthroughs)
    rms = np.empty((nc, npred))
    prms = np.empty((nc, npred))
    fdrops = np.full((nc, npred), np.nan)
    delays = np.full((nc, npred, nb), np.nan)
    for c in range(nc):
        for j, name in enumerate(pr.predictors):
            rec = recs[name][c]
            rms[c, j] = metrics.rms(rec, s.truth)
            prms[c, j] = metrics.puncture_rms(rec, s.truth, mask)
            if task.kind == "force":
                fdrops[c, j] = metrics.false_drops(rec[:, 2], s.truth[:, 2], task.drop_threshold_N)
                delays[c, j] = metrics.breakthrough_delays(rec[:, 2], s.breakthroughs, cap)
    return CellsOutput(
        replicate=task.replicate, operator=task.operator, kind=task.kind, rms=rms, puncture_rms=prms,
        false_drops=fdrops, delay_samples=delays,
        realised_loss=np.array([i.stats.loss_rate for i in imps]),
        realised_error=np.array([i.stats.error_rate for i in imps]),
        n_samples=n, seconds=seconds,
    )
