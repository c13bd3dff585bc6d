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
from telesurg.experiments._predictors import PREDICTORS, build_predictor, uses_aux
from telesurg.experiments._protocol import stream_rng
from telesurg.experiments._streams import STREAM_KINDS, streams_from_demo
from telesurg.model import ExpertModel
from telesurg.predict import run_stream

__all__ = ["REPLAY_BANKS", "REPLAY_METHODS", "REPLAY_PARAMS", "replay", "replay_cell", "replay_params"]

#: The loss rate the replay settings were tuned at (the bank's Bernoulli member's mean gap).
REPLAY_TUNE_LOSS = 0.10

#: Settings per stream kind and corruption mode (see the module notes): the most common tuned settings of
#: Experiment 1's protocol at the average case, base seed 2013, 8 seeds, 10 demonstrations (noise and none:
#: ``adaptive_config``'s run; bitflip: the same protocol with bitflip errors only).
REPLAY_PARAMS: dict[str, dict[str, dict[str, dict[str, Any]]]] = {
    "position": {
        "bitflip": {
            "linear": {"horizon_s": None},
            "ekf": {"q": 10.0, "r": 100.0},
            "ekf_ca": {"q": 1000.0, "r": 100.0},
            "ekf_gated": {"gate": 3.0, "q": 10000.0, "r": 0.001, "tau_s": 0.05},
            "ped": {"consistency_sd": 2.0, "consistency_window_s": 0.2, "expert_weight": 4.0, "plunge_s": 1.0},
        },
        "noise": {
            "linear": {"horizon_s": 0.002},
            "ekf": {"q": 10.0, "r": 100.0},
            "ekf_ca": {"q": 1000.0, "r": 100.0},
            "ekf_gated": {"gate": 10.0, "q": 100000.0, "r": 0.01, "tau_s": 0.02},
            "ped": {"consistency_sd": 2.0, "consistency_window_s": 0.2, "expert_weight": 0.25, "plunge_s": 1.0},
        },
        "none": {
            "linear": {"horizon_s": 0.002},
            "ekf": {"q": 1000.0, "r": 0.0001},
            "ekf_ca": {"q": 1000000000.0, "r": 0.0001},
            "ekf_gated": {"gate": 20.0, "q": 10000.0, "r": 0.001, "tau_s": 0.05},
            "ped": {"consistency_sd": 1.0, "consistency_window_s": 0.2, "expert_weight": 4.0, "plunge_s": 1.0},
        },
    },
    "force": {
        "bitflip": {
            "linear": {"horizon_s": 0.002},
            "ekf": {"q": 10.0, "r": 1000.0},
            "ekf_ca": {"q": 1000.0, "r": 1000.0},
            "ekf_gated": {"gate": 3.0, "n_confirm": 3, "q": 100000000.0, "r": 0.01, "tau_s": 0.005},
            "ped": {
                "box_coverage": 0.99,
                "corruption_range_N": 150.0,
                "drop_min_N": 5.0,
                "gate_sigma": 2.0,
                "n_confirm": 2,
                "noise_N": 0.3,
                "puncture_margin_mm": 3.0,
                "revert_window_s": 0.01,
            },
        },
        "noise": {
            "linear": {"horizon_s": 0.002},
            "ekf": {"q": 10.0, "r": 0.001},
            "ekf_ca": {"q": 1000.0, "r": 0.001},
            "ekf_gated": {"gate": 20.0, "n_confirm": 2, "q": 1000000.0, "r": 0.001, "tau_s": 0.002},
            "ped": {
                "box_coverage": 0.99,
                "corruption_range_N": 50.0,
                "drop_min_N": 5.0,
                "gate_sigma": 2.0,
                "n_confirm": 3,
                "noise_N": 1.0,
                "puncture_margin_mm": 3.0,
                "revert_window_s": 0.01,
            },
        },
        "none": {
            "linear": {"horizon_s": 0.002},
            "ekf": {"q": 10000000.0, "r": 0.001},
            "ekf_ca": {"q": 1000000000.0, "r": 0.001},
            "ekf_gated": {"gate": 20.0, "n_confirm": 2, "q": 100000000.0, "r": 0.1, "tau_s": 0.001},
            "ped": {
                "box_coverage": 0.99,
                "corruption_range_N": 150.0,
                "drop_min_N": 5.0,
                "gate_sigma": 4.0,
                "n_confirm": 3,
                "noise_N": 0.1,
                "puncture_margin_mm": 3.0,
                "revert_window_s": 0.01,
            },
        },
    },
}

#: The adaptive receivers' banks per stream kind and corruption mode: ``owner -> loss model -> params``
#: (the same runs' most common members; the owners are the gated filter and, on the force stream, PED).
REPLAY_BANKS: dict[str, dict[str, dict[str, dict[str, dict[str, Any]]]]] = {
    "position": {
        "bitflip": {
            "ekf_gated": {
                "bernoulli": {"gate": 3.0, "q": 10000.0, "r": 0.001, "tau_s": 0.05},
                "ge20": {"gate": 3.0, "q": 10000.0, "r": 0.001, "tau_s": 0.02},
                "ge50": {"gate": 3.0, "q": 10000.0, "r": 0.001, "tau_s": 0.05},
                "ge200": {"gate": 3.0, "q": 10000.0, "r": 0.001, "tau_s": 0.3},
            }
        },
        "noise": {
            "ekf_gated": {
                "bernoulli": {"gate": 20.0, "q": 100000.0, "r": 0.001, "tau_s": 0.01},
                "ge20": {"gate": 10.0, "q": 10000.0, "r": 0.01, "tau_s": 0.02},
                "ge50": {"gate": 20.0, "q": 100000.0, "r": 0.001, "tau_s": 0.002},
                "ge200": {"gate": 20.0, "q": 10000.0, "r": 0.001, "tau_s": 0.005},
            }
        },
        "none": {
            "ekf_gated": {
                "bernoulli": {"gate": 20.0, "q": 100000.0, "r": 0.001, "tau_s": 0.01},
                "ge20": {"gate": 20.0, "q": 100000.0, "r": 0.001, "tau_s": 0.01},
                "ge50": {"gate": 20.0, "q": 10000.0, "r": 0.001, "tau_s": 0.05},
                "ge200": {"gate": 20.0, "q": 1000.0, "r": 0.001, "tau_s": 0.3},
            }
        },
    },
    "force": {
        "bitflip": {
            "ekf_gated": {
                "bernoulli": {"gate": 3.0, "n_confirm": 2, "q": 10000000.0, "r": 0.01, "tau_s": 0.001},
                "ge20": {"gate": 3.0, "n_confirm": 2, "q": 10000000.0, "r": 0.01, "tau_s": 0.001},
                "ge50": {"gate": 3.0, "n_confirm": 3, "q": 100000000.0, "r": 0.01, "tau_s": 0.005},
                "ge200": {"gate": 3.0, "n_confirm": 3, "q": 100000000.0, "r": 0.01, "tau_s": 0.002},
            },
            "ped": {
                "bernoulli": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 150.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 2.0,
                    "n_confirm": 2,
                    "noise_N": 0.3,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
                "ge20": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 150.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 3.0,
                    "n_confirm": 2,
                    "noise_N": 0.3,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
                "ge50": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 150.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 3.0,
                    "n_confirm": 2,
                    "noise_N": 0.3,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
                "ge200": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 150.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 3.0,
                    "n_confirm": 2,
                    "noise_N": 0.3,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
            },
        },
        "noise": {
            "ekf_gated": {
                "bernoulli": {"gate": 20.0, "n_confirm": 2, "q": 1000000.0, "r": 0.01, "tau_s": 0.002},
                "ge20": {"gate": 20.0, "n_confirm": 2, "q": 1000000.0, "r": 0.001, "tau_s": 0.001},
                "ge50": {"gate": 20.0, "n_confirm": 2, "q": 1000000.0, "r": 0.001, "tau_s": 0.001},
                "ge200": {"gate": 5.0, "n_confirm": 2, "q": 1000000.0, "r": 0.001, "tau_s": 0.002},
            },
            "ped": {
                "bernoulli": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 50.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 2.0,
                    "n_confirm": 3,
                    "noise_N": 1.0,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
                "ge20": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 50.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 3.0,
                    "n_confirm": 3,
                    "noise_N": 1.0,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
                "ge50": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 50.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 3.0,
                    "n_confirm": 3,
                    "noise_N": 1.0,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
                "ge200": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 50.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 3.0,
                    "n_confirm": 3,
                    "noise_N": 1.0,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
            },
        },
        "none": {
            "ekf_gated": {
                "bernoulli": {"gate": 20.0, "n_confirm": 2, "q": 1000000.0, "r": 0.1, "tau_s": 0.001},
                "ge20": {"gate": 20.0, "n_confirm": 2, "q": 100000000.0, "r": 0.1, "tau_s": 0.002},
                "ge50": {"gate": 20.0, "n_confirm": 2, "q": 100000000.0, "r": 0.1, "tau_s": 0.001},
                "ge200": {"gate": 20.0, "n_confirm": 2, "q": 100.0, "r": 0.1, "tau_s": None},
            },
            "ped": {
                "bernoulli": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 150.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 4.0,
                    "n_confirm": 3,
                    "noise_N": 0.1,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
                "ge20": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 150.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 6.0,
                    "n_confirm": 3,
                    "noise_N": 0.1,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
                "ge50": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 150.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 3.0,
                    "n_confirm": 3,
                    "noise_N": 0.1,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
                "ge200": {
                    "box_coverage": 0.99,
                    "corruption_range_N": 150.0,
                    "drop_min_N": 5.0,
                    "gate_sigma": 6.0,
                    "n_confirm": 3,
                    "noise_N": 0.1,
                    "puncture_margin_mm": 3.0,
                    "revert_window_s": 0.01,
                },
            },
        },
    },
}

#: The methods a replay scores: Experiment 1's and the adaptive receivers.
REPLAY_METHODS: tuple[str, ...] = (*PREDICTORS, "ekf_gated_adaptive", "ped_adaptive")


def replay_params(kind: str, mode: str, period_s: float) -> dict[str, dict[str, Any]]:
    """The tuned-parameter mapping :func:`~telesurg.experiments._predictors.build_predictor` reads, for a replay."""
    from telesurg.experiments._tuning import bank_bursts

    params: dict[str, dict[str, Any]] = {name: {"params": dict(p)} for name, p in REPLAY_PARAMS[kind][mode].items()}
    bursts = bank_bursts(period_s, REPLAY_TUNE_LOSS)
    for owner, members in REPLAY_BANKS.get(kind, {}).get(mode, {}).items():
        params.setdefault(owner, {"params": {}}).update(members=members, bursts_s=bursts, period_s=period_s)
    return params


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
    cell = replay_cell(
        loss=loss, error=error, mode=mode, burst_ms=burst_ms, delay_ms=delay_ms, jitter=jitter, seed=seed
    )
    eff_mode = cell.mode
    from telesurg.channel import impair

    sq = {k: dict.fromkeys(REPLAY_METHODS, 0.0) for k in STREAM_KINDS}
    count = dict.fromkeys(STREAM_KINDS, 0)
    counts = {k: {"sent": 0, "lost": 0, "delivered": 0, "corrupted": 0} for k in STREAM_KINDS}
    channels: dict[str, Any] = {}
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
            params = replay_params(kind, eff_mode, s.period_s)
            for name in REPLAY_METHODS:
                pred = build_predictor(name, kind, params, model)
                rec = run_stream(pred, imp, s.t_s, aux=s.aux if uses_aux(name) else None)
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
        "adaptive_banks": {k: REPLAY_BANKS.get(k, {}).get(eff_mode, {}) for k in STREAM_KINDS},
        "scored_against": "the value being sent at each receive tick (the current truth)",
    }


def _pooled_rms(sq: dict[str, float], count: int) -> dict[str, float | None]:
    """Each predictor's RMS from its summed squared error over ``count`` values (None if not finite)."""
    out = {}
    for name in REPLAY_METHODS:
        v = math.sqrt(sq[name] / count) if count else math.nan
        out[name] = v if math.isfinite(v) else None
    return out


def _rates(c: dict[str, int]) -> dict[str, float | None]:
    """Realised loss and error rates from the channel's counts (None where nothing was sent or delivered)."""
    return {
        "loss": c["lost"] / c["sent"] if c["sent"] else None,
        "error": c["corrupted"] / c["delivered"] if c["delivered"] else None,
    }
