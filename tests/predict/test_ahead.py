"""AheadForcePredictor: the force predicted ahead of the delay from the sample's send time and the master's depth."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from telesurg.channel import BernoulliLoss, ChannelConfig, Delay, impair
from telesurg.data import DemoSet
from telesurg.errors import ConfigError
from telesurg.experiments._cell import with_handshake
from telesurg.experiments._streams import streams_from_demo
from telesurg.model import ExpertModel
from telesurg.predict import AheadForcePredictor, HoldPredictor, ahead_aux, rms, run_stream

PERIOD_S = 1e-3


def _delayed(truth: np.ndarray, delay_s: float, rng: np.random.Generator, *, loss: float = 0.1,
             stale_policy: str = "drop", reorder_p: float = 0.0):
    delay = Delay(delay_s, jitter="normal", jitter_s=0.1 * delay_s, reorder_p=reorder_p, reorder_hold_s=0.02)
    cfg = ChannelConfig(loss=BernoulliLoss(loss), delay=delay, period_s=PERIOD_S, stale_policy=stale_policy)
    return with_handshake(impair(truth, cfg, rng), truth)


def _linear_stream(rng: np.random.Generator, noise_N: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth advancing at 4-8 mm/s with a varying speed; force an exact linear function of depth plus noise."""
    n = 4000
    t = np.arange(n) * PERIOD_S
    v = 6.0 + 2.0 * np.sin(2 * np.pi * 0.4 * t)  # mm/s
    depth = np.cumsum(v) * PERIOD_S
    slope = np.array([0.5, -0.3, 2.0])  # N/mm
    force = depth[:, None] * slope + rng.normal(0.0, noise_N, (n, 3))
    return t, depth, force


def test_slope_recovers_a_linear_force_under_delay_while_hold_lags_by_slope_times_depth() -> None:
    rng = np.random.default_rng(1)
    noise = 0.05
    t, depth, force = _linear_stream(rng, noise)
    imp = _delayed(force, 0.1, rng)
    aux = ahead_aux(depth, imp, t)
    rec_slope = run_stream(AheadForcePredictor(method="slope", window=50), imp, t, aux=aux, y0=force[0])
    rec_hold = run_stream(AheadForcePredictor(method="hold"), imp, t, aux=aux, y0=force[0])
    later = slice(500, None)  # after the first delay and window
    # the hold renders f_s: it lags the truth by slope * (z_t - z_s) (+ noise); the slope removes that
    held_seq = np.maximum.accumulate(np.where(imp.arrived, imp.seq_at_tick, 0))
    lag_N = (depth - depth[held_seq])[:, None] * np.array([0.5, -0.3, 2.0])
    expected_hold = np.sqrt(np.mean(lag_N[later] ** 2) + noise**2)
    assert rms(rec_hold[later], force[later]) == pytest.approx(expected_hold, rel=0.05)
    assert expected_hold > 10 * noise
    # slope fitted on noisy samples: the error is the noise of the received sample and a small slope error
    assert rms(rec_slope[later], force[later]) < 2.0 * noise


def test_hold_method_is_the_zero_order_hold() -> None:
    rng = np.random.default_rng(2)
    t, depth, force = _linear_stream(rng, 0.1)
    imp = _delayed(force, 0.05, rng)
    got = run_stream(AheadForcePredictor(method="hold"), imp, t, aux=ahead_aux(depth, imp, t), y0=force[0])
    np.testing.assert_array_equal(got, run_stream(HoldPredictor(), imp, t, y0=force[0]))


@pytest.mark.parametrize("method", ["slope", "hold"])
def test_without_delay_every_received_sample_is_rendered_as_is(method: str) -> None:
    rng = np.random.default_rng(3)
    t, depth, force = _linear_stream(rng, 0.1)
    cfg = ChannelConfig(loss=BernoulliLoss(0.1), period_s=PERIOD_S)
    imp = with_handshake(impair(force, cfg, rng), force)
    got = run_stream(AheadForcePredictor(method=method), imp, t, aux=ahead_aux(depth, imp, t), y0=force[0])
    np.testing.assert_array_equal(got[imp.arrived], force[imp.arrived])


@pytest.mark.parametrize("method", ["slope", "hold"])
def test_an_older_packet_never_replaces_a_newer_one(method: str) -> None:
    """Stale packets delivered (reordered by the channel) change nothing: the newest sequence number wins."""
    rng = np.random.default_rng(4)
    t, depth, force = _linear_stream(rng, 0.1)
    imp = _delayed(force, 0.02, rng, loss=0.05, stale_policy="deliver", reorder_p=0.2)
    assert imp.stale.sum() > 50  # the channel did deliver old packets after newer ones
    fresh = replace(imp, arrived=imp.arrived & ~imp.stale)
    rec = run_stream(AheadForcePredictor(method=method), imp, t, aux=ahead_aux(depth, imp, t), y0=force[0])
    rec_fresh = run_stream(AheadForcePredictor(method=method), fresh, t, aux=ahead_aux(depth, fresh, t),
                           y0=force[0])
    np.testing.assert_array_equal(rec, rec_fresh)
    if method == "hold":
        newest = np.maximum.accumulate(np.where(imp.arrived, imp.seq_at_tick, 0))
        np.testing.assert_array_equal(rec, force[newest])


def test_a_stale_packet_by_hand() -> None:
    pred = AheadForcePredictor(method="hold")
    pred.reset(np.zeros(3), 0.0)
    pred.step(0.0, None, np.array([0.0, np.nan]))
    pred.step(0.001, np.array([1.0, 1.0, 1.0]), np.array([1.0, 0.001]))
    assert pred.accepted
    out = pred.step(0.002, np.array([9.0, 9.0, 9.0]), np.array([2.0, 0.0005]))  # sent before the one held
    assert not pred.accepted
    np.testing.assert_array_equal(out, [1.0, 1.0, 1.0])


@pytest.mark.parametrize("method", ["expert", "slope", "hold"])
def test_no_information_from_after_the_current_tick(method: str, expert_model: ExpertModel,
                                                    held_out_demos: DemoSet) -> None:
    s = streams_from_demo(held_out_demos[0])["force"]
    rng = np.random.default_rng(5)
    imp = _delayed(s.truth, 0.1, rng)
    aux = ahead_aux(s.aux, imp, s.t_s)
    cut = s.n // 2
    depth = s.aux.copy()
    depth[cut + 1 :] -= 7.0  # the master's depth after the cut
    received = imp.received.copy()
    received[cut + 1 :] += 25.0  # and every force that arrives after it
    pert = replace(imp, received=received)
    a = run_stream(AheadForcePredictor(expert_model, method=method), imp, s.t_s, aux=aux, y0=s.truth[0])
    b = run_stream(AheadForcePredictor(expert_model, method=method), pert, s.t_s, aux=ahead_aux(depth, pert, s.t_s),
                   y0=s.truth[0])
    np.testing.assert_array_equal(a[: cut + 1], b[: cut + 1])
    assert np.abs(a[cut + 1 :] - b[cut + 1 :]).max() > 1.0  # the perturbation does reach the later ticks


def test_expert_predicts_ahead_better_than_hold_on_held_out_streams(expert_model: ExpertModel,
                                                                    held_out_demos: DemoSet) -> None:
    """At 100 ms one-way delay, 10 % loss, the expert's RMS is below the hold's on each of three held-out streams.

    Measured ratios 0.67-0.70 with this suite's model (its force-step mixture's K depends on the BIC's
    sample size: docs/experiments.md); the bound leaves room for the channel's draws, not for a tie.
    """
    rng = np.random.default_rng(6)
    ratios = []
    for demo in held_out_demos[:3]:
        s = streams_from_demo(demo)["force"]
        imp = _delayed(s.truth, 0.1, rng)
        aux = ahead_aux(s.aux, imp, s.t_s)
        ped = run_stream(AheadForcePredictor(expert_model), imp, s.t_s, aux=aux, y0=s.truth[0])
        hold = run_stream(AheadForcePredictor(method="hold"), imp, s.t_s, aux=aux, y0=s.truth[0])
        ratios.append(rms(ped, s.truth) / rms(hold, s.truth))
    assert max(ratios) < 0.85


def test_expert_cov_is_the_gmr_covariance_when_predicting(expert_model: ExpertModel) -> None:
    pred = AheadForcePredictor(expert_model)
    pred.reset(np.array([0.0, 0.0, 5.0]), 0.0)
    pred.step(0.0, None, np.array([2.0, np.nan]))
    out = pred.step(0.05, None, np.array([2.5, np.nan]))
    gmr = expert_model.regressor("force_step", given=("fz_N", "ddepth_mm", "depth_mm"),
                                 predict=("dfx_N", "dfy_N", "dfz_N"))
    mean, cov = gmr.predict([5.0, 0.5, 2.0])
    np.testing.assert_allclose(out, [0.0, 0.0, 5.0] + mean, atol=1e-12)
    np.testing.assert_allclose(pred.cov, cov, atol=1e-12)


def test_ahead_aux_gives_the_send_time_of_each_arrived_sample() -> None:
    rng = np.random.default_rng(7)
    t, depth, force = _linear_stream(rng, 0.1)
    imp = _delayed(force, 0.05, rng)
    aux = ahead_aux(depth, imp, t)
    np.testing.assert_array_equal(aux[:, 0], depth)
    np.testing.assert_array_equal(aux[imp.arrived, 1], t[imp.seq_at_tick[imp.arrived]])
    assert np.isnan(aux[~imp.arrived, 1]).all()
    assert np.all(aux[imp.arrived, 1] <= t[imp.arrived])
    with pytest.raises(ConfigError, match="must agree"):
        ahead_aux(depth[:-1], imp, t)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"method": "magic"}, "method"),
    ({"method": "expert"}, "ExpertModel"),
    ({"method": "slope", "window": 1}, "window"),
    ({"method": "slope", "max_ahead_mm": -1.0}, "max_ahead_mm"),
    ({"method": "hold", "history_s": 0.0}, "history_s"),
])
def test_bad_parameters_are_refused_at_reset(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        AheadForcePredictor(**kwargs).reset(np.zeros(3), 0.0)
