"""Cells, channels and the randomness scheme of the experiments' protocol."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.channel import BernoulliLoss, GilbertElliottLoss
from telesurg.errors import ConfigError
from telesurg.experiments import Cell, DelayConfig, TransmissionConfig
from telesurg.experiments._cell import parse_loss_model
from telesurg.experiments._prepare import PrepareTask, prepare_seed


def test_full_grid_is_the_issues_grid() -> None:
    cfg = TransmissionConfig()
    assert cfg.seeds >= 20
    cells = cfg.cells("expert")
    corrupted = [c for c in cells if c.mode != "none"]
    assert {c.error for c in corrupted} == {0.01, 0.12, 0.25, 0.50}
    assert {c.loss for c in cells} == {0.05, 0.10, 0.20, 0.30}
    assert {c.mode for c in corrupted} == {"bitflip", "noise"}
    assert {c.loss_model for c in cells} == {"bernoulli", "ge20", "ge50", "ge200", "outage500"}
    assert len(corrupted) == 4 * 4 * 2 * 5 and len(cells) - len(corrupted) == 4 * 5
    assert len(set(cells)) == len(cells)
    novice = cfg.cells("novice")
    assert {c.error for c in novice} == {0.0, 0.12} and set(novice) <= set(cells)
    assert {c.delay_ms for c in DelayConfig().cells()} == {0.0, 20.0, 50.0, 100.0, 200.0}


def test_cell_channels() -> None:
    ge = Cell(0.12, 0.10, "noise", "ge50").channel("force", 0.0, 1e-3)
    assert isinstance(ge.loss, GilbertElliottLoss)
    assert ge.loss.loss_rate == pytest.approx(0.10) and ge.loss.mean_burst_packets == pytest.approx(50.0)
    assert ge.corruption.mode == "noise" and (ge.corruption.noise_lo, ge.corruption.noise_hi) == (10.0, 50.0)
    out = Cell(0.0, 0.05, "none", "outage500").channel("position", 2.5, 1e-3)
    assert isinstance(out.loss, BernoulliLoss) and out.loss.p == 0.05 and out.corruption.rate == 0.0
    assert [(o.start_s, o.duration_s) for o in out.outages] == [(2.5, 0.5)]
    d = Cell(0.0, 0.1, "none", "bernoulli", delay_ms=50.0, jitter=0.1).channel("force", 0.0, 1e-3).delay
    assert (d.delay_s, d.jitter, d.jitter_s) == (0.05, "normal", pytest.approx(0.005))
    assert parse_loss_model("ge200") == ("ge", 200.0) and parse_loss_model("outage500") == ("outage", 500.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"error": 1.5, "loss": 0.1, "mode": "bitflip", "loss_model": "bernoulli"}, "probability in"),
        ({"error": 0.1, "loss": 0.1, "mode": "none", "loss_model": "bernoulli"}, "mode 'none'"),
        ({"error": 0.1, "loss": 0.1, "mode": "bitflip", "loss_model": "bursty"}, "loss model"),
    ],
)
def test_bad_cells(kwargs, message) -> None:
    with pytest.raises(ConfigError, match=message):
        Cell(**kwargs)


def test_bad_configs() -> None:
    with pytest.raises(ConfigError, match="errors"):
        TransmissionConfig(errors=(1.2,))
    with pytest.raises(ConfigError, match="novice_errors"):
        TransmissionConfig(novice_errors=(0.3,))
    with pytest.raises(ConfigError, match="reference"):
        TransmissionConfig(predictors=("hold", "ped"))
    with pytest.raises(ConfigError, match="loss model"):
        TransmissionConfig(loss_models=("ge",))
    assert TransmissionConfig.from_dict(TransmissionConfig().to_dict()) == TransmissionConfig()


def test_a_seed_depends_only_on_its_task() -> None:
    pr = TransmissionConfig.smoke().protocol(123)
    a, b = prepare_seed(PrepareTask(pr, 1)), prepare_seed(PrepareTask(pr, 1))
    other = prepare_seed(PrepareTask(pr, 0))
    assert a.model == b.model and a.tuned == b.tuned and a.leakage == b.leakage
    np.testing.assert_array_equal(a.streams["expert"]["force"].truth, b.streams["expert"]["force"].truth)
    assert a.leakage["streamed"]["expert"]["fingerprint"] != other.leakage["streamed"]["expert"]["fingerprint"]


def test_handshake_fixes_only_the_first_tick() -> None:
    from telesurg.channel import ChannelConfig, Corruption, impair
    from telesurg.experiments._cell import with_handshake

    truth = np.cumsum(np.full((500, 3), 0.1), axis=0)
    cfg = ChannelConfig(loss=BernoulliLoss(0.3), corruption=Corruption(0.5, "bitflip"))
    for seed in range(20):
        imp = impair(truth, cfg, np.random.default_rng(seed))
        h = with_handshake(imp, truth)
        np.testing.assert_array_equal(h.received[0], truth[0])
        assert h.arrived[0] and not h.corrupted[0] and h.seq_at_tick[0] == 0
        np.testing.assert_array_equal(h.received[1:], imp.received[1:])
        np.testing.assert_array_equal(h.arrived[1:], imp.arrived[1:])
        assert h.stats == imp.stats


def test_damping_stage_keeps_the_average_case_and_never_loses_in_bursts(held_out_demos) -> None:
    """The damping stage's choice costs the average-case training RMS at most DAMPING_TOLERANCE and
    is no worse in bursts than the stage-1 (undamped) setting it started from."""
    import functools

    from telesurg.experiments._cell import impair_with_handshake
    from telesurg.experiments._grids import DAMPING_LOSS_MODEL, DAMPING_TOLERANCE, GRIDS
    from telesurg.experiments._protocol import Protocol, stream_rng
    from telesurg.experiments._streams import streams_from_demo
    from telesurg.experiments._tuning import tune_damping
    from telesurg.predict import GatedKalmanPredictor, tune

    truths = [streams_from_demo(d)["position"].truth for d in held_out_demos[:2]]
    stage1 = {"q": 1e5, "r": 1e-3, "gate": 5.0}
    cell = Cell(0.12, 0.10, "noise", "bernoulli")
    pr = Protocol(base_seed=5)
    grid = GRIDS["full"]["position"]["ekf_gated_damping"]
    best = tune_damping(pr, 0, 0, 1, "ekf_gated", dict(stage1), grid, truths, cell, "position", 1e-3)
    assert set(best) == {"q", "r", "gate", "tau_s"} and best["r"] == 1e-3 and best["gate"] == 5.0

    def score(params: dict, c: int, loss_model: str) -> float:
        channel = Cell(0.12, 0.10, "noise", loss_model).channel("position", 0.0, 1e-3)
        res = tune(functools.partial(GatedKalmanPredictor, model="cv"), truths, impair_with_handshake(channel),
                   {k: [v] for k, v in params.items()}, stream_rng(5, 0, 6, 0, 1, c), period_s=1e-3)
        return res.score

    ref = {**stage1, "tau_s": None}
    assert score(best, 0, "bernoulli") <= (1 + DAMPING_TOLERANCE) * score(ref, 0, "bernoulli")
    assert score(best, 1, DAMPING_LOSS_MODEL) <= score(ref, 1, DAMPING_LOSS_MODEL)
