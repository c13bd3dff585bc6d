"""The adaptive receiver: its gap statistics, the member it renders, and step against the compiled stream."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.channel import BernoulliLoss, ChannelConfig, GilbertElliottLoss, impair
from telesurg.errors import ConfigError
from telesurg.predict import GapAdaptivePredictor, GatedKalmanPredictor, HoldPredictor, run_batch, run_stream
from telesurg.predict._adaptive import GAP_WEIGHT, R_BURSTS, R_K, R_LAST, R_MEAN, R_PERIOD, R_WEIGHT, regime_tick

BURSTS = (0.002, 0.02, 0.2)


def record(t0: float = 0.0) -> np.ndarray:
    r = np.zeros(R_BURSTS + len(BURSTS))
    r[[R_LAST, R_MEAN, R_PERIOD, R_WEIGHT, R_K]] = (t0, BURSTS[0], 1e-3, GAP_WEIGHT, len(BURSTS))
    r[R_BURSTS:] = BURSTS
    return r


def run_arrivals(r: np.ndarray, arrived: np.ndarray) -> np.ndarray:
    return np.array([regime_tick(r, i * 1e-3, bool(a)) for i, a in enumerate(arrived)])


def test_regime_follows_the_mean_of_completed_gaps() -> None:
    arrived = np.ones(3000, dtype=bool)
    for start in (500, 1500, 2500):  # three 200 ms gaps
        arrived[start : start + 200] = False
    r = record()
    regime = run_arrivals(r, arrived)
    assert regime[:100].max() == 0  # no gap yet: the first member
    # first gap: 201 ms between arrivals, the mean jumps to it
    assert r[R_MEAN] == pytest.approx(0.201 + (0.201 - 0.201) * GAP_WEIGHT)
    assert regime[800] == 2 and regime[-1] == 2
    # inside the first gap the age takes over once it is nearer 20 ms than 2 ms (log scale: past 6.3 ms)
    assert regime[500 + 4] == 0 and regime[500 + 10] == 1 and regime[500 + 100] == 2


def test_short_gaps_keep_the_first_member_and_the_mean_is_an_exponential_average() -> None:
    arrived = np.ones(2000, dtype=bool)
    arrived[100::10] = False  # single losses: 2 ms between arrivals
    r = record()
    regime = run_arrivals(r, arrived)
    assert set(regime.tolist()) == {0}
    assert r[R_MEAN] == pytest.approx(0.002)
    # then one 60 ms gap moves the mean by GAP_WEIGHT of the difference only
    r2 = r.copy()
    regime_tick(r2, 2.061, True)  # last arrival at 1.999 s
    assert r2[R_MEAN] == pytest.approx(0.002 + GAP_WEIGHT * (2.061 - 1.999 - 0.002))


def test_bank_renders_the_chosen_member_and_step_equals_the_stream(synth) -> None:
    rng = np.random.default_rng(4)
    truth = synth.smooth_stream(rng, n=5000)
    t = synth.times(5000)
    ge = GilbertElliottLoss.from_loss_and_burst(0.1, burst_ms=200.0, period_s=1e-3)
    imp = impair(truth, ChannelConfig(loss=ge), rng)
    members = [GatedKalmanPredictor(q=1e4, r=1e-2, tau_s=0.002), HoldPredictor(),
               GatedKalmanPredictor(q=1e4, r=1e-2)]
    bank = GapAdaptivePredictor(members, BURSTS)
    a = run_stream(bank, imp, t, y0=truth[0])
    b = run_batch(bank, [imp], t, y0=[truth[0]])[0]
    np.testing.assert_array_equal(a, b)
    alone = [run_batch(m, [imp], t, y0=[truth[0]])[0] for m in members]
    which = run_arrivals(record(), imp.arrived)
    np.testing.assert_array_equal(a, np.stack(alone)[which, np.arange(len(t))])
    assert len(set(which.tolist())) >= 2  # the bank did switch


def test_bank_of_one_is_that_member(synth) -> None:
    rng = np.random.default_rng(5)
    truth = synth.smooth_stream(rng, n=3000)
    imp = impair(truth, ChannelConfig(loss=BernoulliLoss(0.2)), rng)
    t = synth.times(3000)
    one = GapAdaptivePredictor([GatedKalmanPredictor(q=1e4, r=1e-2)], [0.002])
    np.testing.assert_array_equal(run_stream(one, imp, t), run_stream(GatedKalmanPredictor(q=1e4, r=1e-2), imp, t))


def test_bad_banks() -> None:
    with pytest.raises(ConfigError, match="one Predictor per burst"):
        GapAdaptivePredictor([HoldPredictor()], [0.002, 0.02]).reset(np.zeros(3), 0.0)
    with pytest.raises(ConfigError, match="burst_s"):
        GapAdaptivePredictor([HoldPredictor()], [0.0]).reset(np.zeros(3), 0.0)
