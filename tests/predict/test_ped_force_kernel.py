"""The compiled whole-stream kernel of PEDForcePredictor gives step()'s rendered values bit for bit."""

from __future__ import annotations

import sys
from collections import Counter

import numpy as np
import pytest

from telesurg.channel import BernoulliLoss, ChannelConfig, Corruption, Delay, GilbertElliottLoss, impair
from telesurg.data import DemoSet
from telesurg.errors import ConfigError, NotFittedError
from telesurg.experiments import streams_from_demo
from telesurg.model import ExpertModel
from telesurg.predict import run_stream
from telesurg.predict._ped import ACCEPT, CANDIDATE, REJECT, PEDForcePredictor

CONFIGS = {
    "bitflip_bernoulli": ChannelConfig(loss=BernoulliLoss(0.10), corruption=Corruption(0.12, "bitflip")),
    "noise_gilbert_elliott": ChannelConfig(
        loss=GilbertElliottLoss.from_loss_and_burst(0.2, burst_ms=50), corruption=Corruption(0.25, "noise")
    ),
    "outage_noise": ChannelConfig(outages=[(0.5, 0.5)], corruption=Corruption(0.12, "noise")),
    "delay_reorder_duplicate": ChannelConfig(
        loss=BernoulliLoss(0.05),
        corruption=Corruption(0.12, "noise"),
        delay=Delay(delay_s=0.01, jitter="pareto", jitter_s=0.003, reorder_p=0.05, reorder_hold_s=0.004,
                    duplicate_p=0.05),
    ),
    "noise_50pct": ChannelConfig(corruption=Corruption(0.5, "noise")),
    "unimpaired": ChannelConfig(),
}

SEEDS = (0, 1, 2)


def _force(held_out_demos: DemoSet, seed: int):
    return streams_from_demo(held_out_demos[seed % len(held_out_demos)])["force"]


def _compiled(pred: PEDForcePredictor, received, arrived, t, aux, y0) -> np.ndarray:
    pred.reset(y0, float(t[0]))
    return pred._run_compiled(received, arrived, t, aux)


def _stepped(pred: PEDForcePredictor, received, arrived, t, aux, y0) -> np.ndarray:
    """step() for every tick, as the docstring of _run_compiled states it."""
    pred.reset(y0, float(t[0]))
    out = np.empty(received.shape)
    for i in range(len(t)):
        out[i] = pred.step(float(t[i]), received[i] if arrived[i] else None, None if aux is None else aux[i])
    return out


def _check_against_run_stream(pred: PEDForcePredictor, imp, t, aux, y0) -> None:
    compiled = _compiled(pred, imp.received, imp.arrived, t, aux, y0)
    reference = run_stream(pred, imp, t, aux=aux, y0=y0)
    assert np.array_equal(compiled, reference)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_equals_run_stream_bit_for_bit(expert_model: ExpertModel, held_out_demos: DemoSet, config: str,
                                       seed: int) -> None:
    s = _force(held_out_demos, seed)
    imp = impair(s.truth, CONFIGS[config], np.random.default_rng(100 + seed))
    _check_against_run_stream(PEDForcePredictor(expert_model), imp, s.t_s, s.aux, s.truth[0])


@pytest.mark.parametrize("seed", SEEDS)
def test_without_aux(expert_model: ExpertModel, held_out_demos: DemoSet, seed: int) -> None:
    s = _force(held_out_demos, seed)
    imp = impair(s.truth, CONFIGS["noise_gilbert_elliott"], np.random.default_rng(200 + seed))
    _check_against_run_stream(PEDForcePredictor(expert_model), imp, s.t_s, None, s.truth[0])


@pytest.mark.parametrize("seed", SEEDS)
def test_with_unknown_depths(expert_model: ExpertModel, held_out_demos: DemoSet, seed: int) -> None:
    s = _force(held_out_demos, seed)
    rng = np.random.default_rng(300 + seed)
    aux = s.aux.copy()
    aux[rng.random(len(aux)) < 0.2, 0] = np.nan
    aux[:3, 0] = np.nan  # unknown at the start: the anchor depth is the initial 0
    aux[500:800, 0] = np.nan
    aux[rng.random(len(aux)) < 0.01, 0] = np.inf  # non-finite too: depth unchanged
    imp = impair(s.truth, CONFIGS["bitflip_bernoulli"], rng)
    _check_against_run_stream(PEDForcePredictor(expert_model), imp, s.t_s, aux, s.truth[0])


PARAMS = {
    "strict_gate": dict(gate_sigma=3.0, n_confirm=2, box_coverage=0.9),
    "loose": dict(gate_sigma=5.0, noise_N=0.3, n_confirm=2, drop_min_N=3.0, revert_window_s=0.05,
                  corruption_range_N=40.0, puncture_margin_mm=2.0),
}


@pytest.mark.parametrize("seed", SEEDS[:2])
@pytest.mark.parametrize("params", sorted(PARAMS))
def test_non_default_parameters(expert_model: ExpertModel, held_out_demos: DemoSet, params: str,
                                seed: int) -> None:
    s = _force(held_out_demos, seed)
    for config in ("bitflip_bernoulli", "noise_gilbert_elliott"):
        imp = impair(s.truth, CONFIGS[config], np.random.default_rng(400 + seed))
        _check_against_run_stream(PEDForcePredictor(expert_model, **PARAMS[params]), imp, s.t_s, s.aux, s.truth[0])


@pytest.mark.parametrize("seed", SEEDS)
def test_false_drops_at_breakthrough_levels(expert_model: ExpertModel, held_out_demos: DemoSet, seed: int) -> None:
    """Drops to where the experts' breakthroughs land, singly and in agreeing pairs: every verdict of
    _breakthrough, the confirmation of a candidate and the revert to the level before the drop."""
    s = _force(held_out_demos, seed)
    rng = np.random.default_rng(500 + seed)
    pred = PEDForcePredictor(expert_model)
    pred.reset(s.truth[0], float(s.t_s[0]))
    centres = np.array([b.centre for b in pred._boxes])
    bad = s.truth.copy()
    n = len(bad)
    for i in rng.choice(np.arange(50, n - 5), size=80, replace=False):
        level = centres[rng.integers(len(centres)), 2] + rng.normal(0.0, 1.0)
        bad[i, 2] = level
        if rng.random() < 0.5:
            bad[i + 1, 2] = level + rng.normal(0.0, 0.3)  # a second sample that agrees
    arrived = rng.random(n) > 0.05
    verdicts: Counter[int] = Counter()
    original = pred._breakthrough

    def counting(*args: float) -> tuple[int, float]:
        verdict, tol = original(*args)
        verdicts[verdict] += 1
        return verdict, tol

    pred._breakthrough = counting  # type: ignore[method-assign]
    reference = _stepped(pred, bad, arrived, s.t_s, s.aux, s.truth[0])
    assert {REJECT, CANDIDATE, ACCEPT} <= set(verdicts)
    compiled = _compiled(pred, bad, arrived, s.t_s, s.aux, s.truth[0])
    assert np.array_equal(compiled, reference)


def test_one_dimensional_aux_is_the_depth(expert_model: ExpertModel, held_out_demos: DemoSet) -> None:
    s = _force(held_out_demos, 3)
    imp = impair(s.truth, CONFIGS["bitflip_bernoulli"], np.random.default_rng(7))
    pred = PEDForcePredictor(expert_model)
    two_d = _compiled(pred, imp.received, imp.arrived, s.t_s, s.aux, s.truth[0])
    one_d = _compiled(pred, imp.received, imp.arrived, s.t_s, s.aux[:, 0], s.truth[0])
    assert np.array_equal(one_d, two_d)
    assert np.array_equal(run_stream(pred, imp, s.t_s, aux=s.aux[:, 0], y0=s.truth[0]), two_d)  # step path too


def test_leaves_the_reset_state(expert_model: ExpertModel, held_out_demos: DemoSet) -> None:
    """After _run_compiled, step() continues from the state reset left (nothing was stepped)."""
    s = _force(held_out_demos, 4)
    imp = impair(s.truth, CONFIGS["noise_50pct"], np.random.default_rng(8))
    pred = PEDForcePredictor(expert_model)
    compiled = _compiled(pred, imp.received, imp.arrived, s.t_s, s.aux, s.truth[0])
    out = np.empty_like(compiled)
    for i in range(len(s.t_s)):
        out[i] = pred.step(float(s.t_s[i]), imp.received[i] if imp.arrived[i] else None, s.aux[i])
    assert np.array_equal(compiled, out)


def test_raises_before_reset(expert_model: ExpertModel) -> None:
    n = 10
    with pytest.raises(NotFittedError, match="reset"):
        PEDForcePredictor(expert_model)._run_compiled(np.zeros((n, 3)), np.ones(n, bool), np.arange(n) * 1e-3, None)


def test_bad_shapes(expert_model: ExpertModel) -> None:
    n = 10
    pred = PEDForcePredictor(expert_model)
    pred.reset(np.zeros(3), 0.0)
    t = np.arange(n) * 1e-3
    with pytest.raises(ConfigError, match="received"):
        pred._run_compiled(np.zeros((n, 2)), np.ones(n, bool), t, None)
    with pytest.raises(ConfigError, match="received"):
        pred._run_compiled(np.zeros((n, 3)), np.ones(n - 1, bool), t, None)
    with pytest.raises(ConfigError, match="aux"):
        pred._run_compiled(np.zeros((n, 3)), np.ones(n, bool), t, np.zeros((n, 0)))
    with pytest.raises(ConfigError, match="aux"):
        pred._run_compiled(np.zeros((n, 3)), np.ones(n, bool), t, np.zeros(n + 1))


def test_empty_stream(expert_model: ExpertModel) -> None:
    pred = PEDForcePredictor(expert_model)
    pred.reset(np.zeros(3), 0.0)
    assert pred._run_compiled(np.zeros((0, 3)), np.zeros(0, bool), np.zeros(0), None).shape == (0, 3)


def _cpython312_sum(values: list[float]) -> float:
    """CPython >= 3.12's built-in sum of floats (Neumaier), transcribed from Python/bltinmodule.c."""
    s = 0 + values[0]
    c = 0.0
    for x in values[1:]:
        t = s + x
        c += (s - t) + x if abs(s) >= abs(x) else (x - t) + s
        s = t
    if c and np.isfinite(c):
        s += c
    return s


def test_window_mean_is_the_mean_of_agree() -> None:
    from telesurg.predict._ped_force_kernel import window_mean

    rng = np.random.default_rng(9)
    windows = [[1e16, 1.0, -1e16], [0.1, 0.2, 0.3], [-0.0], [-0.0, -0.0], [1e308, 1e308, -1e308], [3.0, np.inf]]
    windows += [list(rng.normal(0.0, 10.0 ** rng.integers(-3, 17), size=rng.integers(1, 6))) for _ in range(300)]
    on_312 = sys.version_info >= (3, 12)
    for w in windows:
        w = [float(v) for v in w]
        arr = np.array(w + [np.nan])  # a longer buffer: only the first len(w) count
        got = window_mean(arr, len(w), on_312)
        assert got == sum(w) / len(w) or (np.isnan(got) and np.isnan(sum(w) / len(w)))
        if not on_312:  # the other interpreter's sum, from its transcription
            want = _cpython312_sum(w) / len(w)
            got312 = window_mean(arr, len(w), True)
            assert got312 == want or (np.isnan(got312) and np.isnan(want))
