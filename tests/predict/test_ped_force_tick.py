"""PEDForcePredictor: the whole-stream path equals step() (one tick, two drivers); the GMR step equals a
textbook matrix-form reference."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from telesurg.channel import BernoulliLoss, ChannelConfig, Corruption, Delay, GilbertElliottLoss, impair
from telesurg.data import DemoSet
from telesurg.errors import ConfigError, NotFittedError
from telesurg.experiments import streams_from_demo
from telesurg.model import ExpertModel
from telesurg.predict import PEDForcePredictor, run_stream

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

SEEDS = (0, 1)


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
    """Drops to where the experts' breakthroughs land, singly and in agreeing pairs (the breakthrough test,
    the confirmation of a candidate and the revert to the level before the drop): both paths agree."""
    from telesurg.predict._ped_force import _puncture_boxes

    s = _force(held_out_demos, seed)
    rng = np.random.default_rng(500 + seed)
    pred = PEDForcePredictor(expert_model)
    centres = np.array([b.centre for b in _puncture_boxes(expert_model.punctures_, 3.0, 0.99)])
    bad = s.truth.copy()
    n = len(bad)
    for i in rng.choice(np.arange(50, n - 5), size=80, replace=False):
        level = centres[rng.integers(len(centres)), 2] + rng.normal(0.0, 1.0)
        bad[i, 2] = level
        if rng.random() < 0.5:
            bad[i + 1, 2] = level + rng.normal(0.0, 0.3)  # a second sample that agrees
    arrived = rng.random(n) > 0.05
    reference = _stepped(pred, bad, arrived, s.t_s, s.aux, s.truth[0])
    accepted_drops = np.sum((reference[1:, 2] - reference[:-1, 2] < -5.0) & (bad[1:, 2] == reference[1:, 2]))
    assert accepted_drops > 0  # some false drops were taken for breakthroughs (and reverted)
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


def _textbook_gmr(mixture, given: list[int], out: list[int], x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian mixture regression in matrix form (eqs. 4-8), from the joint mixture's parameters."""
    means, covs, w = mixture.means, mixture.covariances, mixture.weights
    resp = np.array([w[k] * multivariate_normal(means[k, given], covs[k][np.ix_(given, given)]).pdf(x)
                     for k in range(len(w))])
    resp /= resp.sum()
    mus, sigmas = [], []
    for k in range(len(w)):
        S_ii = covs[k][np.ix_(given, given)]
        S_oi = covs[k][np.ix_(out, given)]
        A = S_oi @ np.linalg.inv(S_ii)
        mus.append(means[k, out] + A @ (x - means[k, given]))
        sigmas.append(covs[k][np.ix_(out, out)] - A @ S_oi.T)
    mean = sum(g * m for g, m in zip(resp, mus, strict=True))
    cov = sum(g * (S + np.outer(m, m)) for g, S, m in zip(resp, sigmas, mus, strict=True)) - np.outer(mean, mean)
    return mean, cov


def test_prediction_is_the_anchor_plus_the_textbook_gmr_step(expert_model: ExpertModel,
                                                             held_out_demos: DemoSet) -> None:
    """Where a field is not accepted, the rendered force is the last accepted sample plus
    E[f_t - f_s | f_s,z, z_t - z_s, z_s] and ``cov`` is the GMR covariance plus noise_N^2 (to roundoff:
    10 eps times the input blocks' condition number)."""
    from telesurg.model._transition import FORCE_STEP_GIVEN

    s = _force(held_out_demos, 0)
    imp = impair(s.truth, CONFIGS["noise_gilbert_elliott"], np.random.default_rng(11))
    mixture = expert_model.signals_["force_step"].mixture
    names = list(mixture.dims)
    given = [names.index(c) for c in FORCE_STEP_GIVEN]
    out_idx = [names.index(c) for c in ("dfx_N", "dfy_N", "dfz_N")]
    pred = PEDForcePredictor(expert_model, noise_N=0.1)
    pred.reset(s.truth[0], float(s.t_s[0]))
    anchor, z_anchor = s.truth[0].copy(), None
    # two implementations of the same Schur complements differ by roundoff: about the input block's
    # condition number times the machine epsilon, relative to the values' scale (here 1e-13 to 1e-11)
    cond = max(np.linalg.cond(c[np.ix_(given, given)]) for c in mixture.covariances)
    tol = 10.0 * np.finfo(float).eps * cond
    checked = 0
    for i in range(0, 3000):
        z = float(s.aux[i, 0])
        z_anchor = z if z_anchor is None else z_anchor
        y = imp.received[i] if imp.arrived[i] else None
        got = pred.step(float(s.t_s[i]), y, s.aux[i])
        acc = pred.accepted_fields if y is not None else np.zeros(3, bool)
        if i % 7 == 0 or not acc.all():  # every tick with a prediction, and a sample of the others
            mean, cov = _textbook_gmr(mixture, given, out_idx, np.array([anchor[2], z - z_anchor, z_anchor]))
            np.testing.assert_allclose(got[~acc], (anchor + mean)[~acc], rtol=tol, atol=tol)
            if not acc.any():
                np.testing.assert_allclose(pred.cov, cov + 0.01 * np.eye(3), rtol=max(tol, 1e-10), atol=tol)
            checked += int((~acc).sum())
        if acc.any():
            anchor, z_anchor = got.copy(), z
    assert checked > 300
