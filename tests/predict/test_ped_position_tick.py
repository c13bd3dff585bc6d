"""PED's position predictor: the whole-stream path equals step() (one tick, two drivers)."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.channel import (
    BernoulliLoss,
    ChannelConfig,
    Corruption,
    Delay,
    GilbertElliottLoss,
    Outage,
    impair,
)
from telesurg.data import DemoSet
from telesurg.errors import NotFittedError
from telesurg.experiments import streams_from_demo
from telesurg.experiments._protocol import with_handshake
from telesurg.model import ExpertModel
from telesurg.predict import GatedKalmanPredictor, PEDPositionPredictor, run_batch, run_stream

NOISE = {"noise_scale": 1.0, "noise_lo": 10.0, "noise_hi": 50.0}
CONFIGS = {
    "noise_bernoulli": ChannelConfig(loss=BernoulliLoss(0.10), corruption=Corruption(0.12, "noise", **NOISE)),
    "bitflip_ge200": ChannelConfig(loss=GilbertElliottLoss.from_loss_and_burst(0.2, burst_ms=200),
                                   corruption=Corruption(0.25, "bitflip")),
    "outage": ChannelConfig(loss=BernoulliLoss(0.05), outages=(Outage(1.5, 0.5), Outage(4.0, 0.5))),
    "delay_reorder": ChannelConfig(
        loss=BernoulliLoss(0.05), corruption=Corruption(0.5, "noise", **NOISE),
        delay=Delay(delay_s=0.01, jitter="pareto", jitter_s=0.003, reorder_p=0.05, reorder_hold_s=0.004,
                    duplicate_p=0.05)),
    "clean": ChannelConfig(),
}
FILTER = {"q": 1e5, "r": 1e-3, "gate": 5.0}


@pytest.fixture(scope="module")
def position(held_out_demos: DemoSet):
    return streams_from_demo(held_out_demos[0])["position"]


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_position_kernel_equals_step_path(expert_model: ExpertModel, position, config: str, seed: int) -> None:
    s = position
    imp = with_handshake(impair(s.truth, CONFIGS[config], np.random.default_rng(seed)), s.truth)
    for params, aux in [(FILTER, s.aux), ({**FILTER, "n_confirm": 2}, s.aux), (FILTER, s.aux[:, :1]),
                        (FILTER, None), ({**FILTER, "tau_s": 0.03}, s.aux)]:
        pred = PEDPositionPredictor(expert_model, filter_params=params)
        ref = run_stream(pred, imp, s.t_s, aux=aux)
        got = run_batch(pred, [imp], s.t_s, aux=[aux])[0]
        np.testing.assert_array_equal(got, ref)


def test_the_kernel_runs_the_expert_term(expert_model: ExpertModel, position) -> None:
    """A bursty channel over breakthroughs: PED's output differs from its inner gated filter's (the term acts)."""
    s = position
    imp = with_handshake(impair(s.truth, CONFIGS["bitflip_ge200"], np.random.default_rng(3)), s.truth)
    ped = run_batch(PEDPositionPredictor(expert_model, filter_params=FILTER), [imp], s.t_s, aux=[s.aux])[0]
    gated = run_stream(GatedKalmanPredictor(**FILTER), imp, s.t_s)
    np.testing.assert_array_equal(ped[:, :2], gated[:, :2])
    assert np.count_nonzero(ped[:, 2] != gated[:, 2]) > 10


def test_a_constant_acceleration_filter_runs_compiled_too(expert_model: ExpertModel, position) -> None:
    s = position
    imp = impair(s.truth, CONFIGS["noise_bernoulli"], np.random.default_rng(0))
    pred = PEDPositionPredictor(expert_model, filter_params={**FILTER, "model": "ca", "q": 1e7})
    np.testing.assert_array_equal(run_batch(pred, [imp], s.t_s, aux=[s.aux])[0],
                                  run_stream(pred, imp, s.t_s, aux=s.aux))


def test_compiled_run_needs_reset(expert_model: ExpertModel, position) -> None:
    s = position
    with pytest.raises(NotFittedError):
        PEDPositionPredictor(expert_model)._run_compiled(s.truth, np.ones(s.n, bool), s.t_s, s.aux)
