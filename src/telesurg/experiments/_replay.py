"""Replay a user's recording both ways through one impaired channel: every method's RMS error (``telesurg replay``).

The baselines run with :data:`REPLAY_PARAMS`, since a replay has no training data to tune on; what is
streamed and scored is described in ``docs/experiments.md``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from telesurg._validation import choice, integer, non_negative, positive, probability
from telesurg.data import DemoSet
from telesurg.errors import ConfigError
from telesurg.experiments._cell import Cell, with_handshake
from telesurg.experiments._predictors import PREDICTORS, build_predictor
from telesurg.experiments._protocol import stream_rng
from telesurg.experiments._streams import STREAM_KINDS, streams_from_demo
from telesurg.model import ExpertModel
from telesurg.predict import run_stream

__all__ = ["REPLAY_PARAMS", "replay", "replay_cell"]

#: Baseline settings per stream kind and corruption mode (see the module notes).
REPLAY_PARAMS: dict[str, dict[str, dict[str, dict[str, Any]]]] = {
    # the most common tuned settings of `telesurg experiment transmission --seed 2013` (20 seeds)
    "position": {
        "bitflip": {"linear": {"horizon_s": None}, "ekf": {"q": 10.0, "r": 100.0},
                    "ekf_ca": {"q": 1000.0, "r": 100.0},
                    "ekf_gated": {"q": 1e5, "r": 1e-3, "gate": 3.0, "tau_s": 0.02}},
        "noise": {"linear": {"horizon_s": 0.002}, "ekf": {"q": 10.0, "r": 100.0},
                  "ekf_ca": {"q": 1000.0, "r": 100.0},
                  "ekf_gated": {"q": 1e5, "r": 1e-3, "gate": 20.0, "tau_s": 0.005}},
        "none": {"linear": {"horizon_s": 0.002}, "ekf": {"q": 1000.0, "r": 1e-4},
                 "ekf_ca": {"q": 1e9, "r": 1e-4}, "ekf_gated": {"q": 1e5, "r": 1e-2, "gate": 10.0, "tau_s": 0.05}},
    },
    "force": {
        "bitflip": {"linear": {"horizon_s": 0.002}, "ekf": {"q": 10.0, "r": 1000.0},
                    "ekf_ca": {"q": 1000.0, "r": 1000.0},
                    "ekf_gated": {"q": 1e5, "r": 0.01, "gate": 3.0, "n_confirm": 2, "tau_s": 0.1}},
        "noise": {"linear": {"horizon_s": 0.002}, "ekf": {"q": 10.0, "r": 1e-3},
                  "ekf_ca": {"q": 1000.0, "r": 1e-3},
                  "ekf_gated": {"q": 1e6, "r": 0.01, "gate": 20.0, "n_confirm": 2, "tau_s": 0.002}},
        "none": {"linear": {"horizon_s": 0.002}, "ekf": {"q": 1e7, "r": 1e-3},
                 "ekf_ca": {"q": 1e9, "r": 1e-3},
                 "ekf_gated": {"q": 1e4, "r": 0.1, "gate": 20.0, "n_confirm": 2, "tau_s": 0.1}},
    },
}


def replay_cell(
    *,
    loss: float,
    error: float,
    mode: str = "bitflip",
    burst_ms: float | None = None,
    delay_ms: float = 0.0,
    jitter: float = 0.1,
    seed: int = 0,
) -> Cell:
    """The channel :func:`replay` runs with these arguments (the same), after checking them.

    The command line calls it before it reads any file; the messages name its options (``--loss``, ...).
    Mode ``"none"`` when ``error`` is 0; loss model ``"ge<burst_ms>"`` with a burst, else ``"bernoulli"``.

    Raises
    ------
    ConfigError
        On a rate outside [0, 1], a bad mode, burst, delay or seed.
    """
    loss_r, error_r = probability("", "--loss", loss), probability("", "--error", error)
    choice("", "--mode", mode, ("bitflip", "noise"))
    if burst_ms is not None:
        positive("", "--burst-ms", burst_ms)
        if loss_r >= 1.0:
            raise ConfigError("--burst-ms needs --loss < 1 (a bursty channel that loses everything has no bursts)")
    non_negative("", "--delay-ms", delay_ms)
    integer("", "--seed", seed, 0)
    eff_mode = mode if error_r > 0 else "none"
    lm = "bernoulli" if burst_ms is None else f"ge{burst_ms:g}"
    return Cell(error_r, loss_r, eff_mode, lm, delay_ms=float(delay_ms), jitter=jitter if delay_ms > 0 else 0.0)


def replay(
    model: ExpertModel,
    demos: DemoSet,
    *,
    loss: float,
    error: float,
    mode: str = "bitflip",
    burst_ms: float | None = None,
    delay_ms: float = 0.0,
    jitter: float = 0.1,
    seed: int = 0,
) -> dict[str, Any]:
    """Stream every demonstration of ``demos`` both ways through one impaired channel.

    Parameters
    ----------
    loss, error : float
        Loss rate and transmission-error rate, in [0, 1].
    mode : {"bitflip", "noise"}
    burst_ms : float or None
        Gilbert-Elliott loss with this mean burst (ms) at the overall rate ``loss``;
        None is Bernoulli loss.
    delay_ms : float
        One-way delay, ms, with normal jitter of ``jitter × delay``; RMS is
        then against the current truth.

    Returns
    -------
    dict
        DESIGN.md's replay JSON: ``position_rms_mm`` and ``force_rms_N`` per
        method, ``realised`` ``{loss, error}`` over both directions, and details.

    Raises
    ------
    ConfigError
        On a rate outside [0, 1], a bad mode, burst or delay.
    DataError
        On a demonstration without skin contact.
    """
    cell = replay_cell(loss=loss, error=error, mode=mode, burst_ms=burst_ms, delay_ms=delay_ms, jitter=jitter,
                       seed=seed)
    eff_mode = cell.mode
    from telesurg.channel import impair

    sq = {k: dict.fromkeys(PREDICTORS, 0.0) for k in STREAM_KINDS}
    count = dict.fromkeys(STREAM_KINDS, 0)
    counts = {k: {"sent": 0, "lost": 0, "delivered": 0, "corrupted": 0} for k in STREAM_KINDS}
    channels: dict[str, Any] = {}
    params = {k: {name: {"params": p} for name, p in REPLAY_PARAMS[k][eff_mode].items()} for k in STREAM_KINDS}
    for i, demo in enumerate(demos):
        streams = streams_from_demo(demo)
        for ki, kind in enumerate(STREAM_KINDS):
            s = streams[kind]
            config = cell.channel(kind, 0.0, s.period_s)
            channels[kind] = config.to_dict()
            rng = stream_rng(seed, i, ki)
            imp = with_handshake(impair(s.truth, config, rng), s.truth)
            st = imp.stats
            for key in counts[kind]:
                counts[kind][key] += getattr(st, key)
            for name in PREDICTORS:
                pred = build_predictor(name, kind, params[kind], model)
                rec = run_stream(pred, imp, s.t_s, aux=s.aux if name == "ped" else None)
                with np.errstate(over="ignore", invalid="ignore"):
                    sq[kind][name] += float(np.sum(np.square(rec - s.truth)))
            count[kind] += s.truth.size

    total = {k: sum(counts[s][k] for s in STREAM_KINDS) for k in counts["position"]}
    return {
        "position_rms_mm": _pooled_rms(sq["position"], count["position"]),
        "force_rms_N": _pooled_rms(sq["force"], count["force"]),
        "realised": _rates(total),
        "realised_by_stream": {k: _rates(counts[k]) for k in STREAM_KINDS},
        "n_demos": len(demos),
        "n_samples": {k: count[k] // 3 for k in STREAM_KINDS},
        "seed": seed,
        "cell": cell.to_dict(),
        "channel": channels,
        "baseline_params": {k: REPLAY_PARAMS[k][eff_mode] for k in STREAM_KINDS},
        "scored_against": "the value being sent at each receive tick (the current truth)",
    }


def _pooled_rms(sq: dict[str, float], count: int) -> dict[str, float | None]:
    """Each predictor's RMS from its summed squared error over ``count`` values (None if not finite)."""
    out = {}
    for name in PREDICTORS:
        v = math.sqrt(sq[name] / count) if count else math.nan
        out[name] = v if math.isfinite(v) else None
    return out


def _rates(c: dict[str, int]) -> dict[str, float | None]:
    """Realised loss and error rates from the channel's counts (None where nothing was sent or delivered)."""
    return {"loss": c["lost"] / c["sent"] if c["sent"] else None,
            "error": c["corrupted"] / c["delivered"] if c["delivered"] else None}
