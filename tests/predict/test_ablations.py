"""PED's ablations: the gated filter with PED's breakthrough rule, the depth-regression residual filter, no depth."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.align import depth_profile
from telesurg.channel import BernoulliLoss, ChannelConfig, Corruption, impair
from telesurg.data import DemoSet
from telesurg.errors import ConfigError, DataError
from telesurg.model import ExpertModel
from telesurg.predict import (
    DepthResidualPredictor,
    GatedBreakthroughPredictor,
    GatedKalmanPredictor,
    PEDForcePredictor,
    fit_depth_regression,
    rms,
    run_batch,
    run_stream,
)
from telesurg.predict._ped_force import _puncture_boxes

GATED = {"q": 1e5, "r": 1e-2, "gate": 5.0, "n_confirm": 3}


def force_stream(demo) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    prof = depth_profile(demo)
    c = prof.contact_index
    return demo.force_N[c:], demo.t_s[c:] - demo.t_s[c], prof.depth_mm[c:, None]


def test_breakthrough_rule_renders_a_true_puncture_in_its_first_sample(expert_model: ExpertModel,
                                                                        held_out_demos: DemoSet) -> None:
    """The gated filter gates a 30-60 N drop away; with PED's rule it renders it at once, like PED."""
    hits = {"gated": 0, "bt": 0}
    for k in range(4):
        f, t, depth = force_stream(held_out_demos[k])
        i = int(np.argmax(f[:-1, 2] - f[1:, 2])) + 1  # first sample after the final breakthrough
        assert f[i - 1, 2] - f[i, 2] > 30.0
        for name, pred in (("gated", GatedKalmanPredictor(**GATED)), ("bt", GatedBreakthroughPredictor(
                expert_model, **GATED))):
            pred.reset(f[0], t[0])
            for j in range(i + 1):
                out = pred.step(t[j], f[j], depth[j])
            hits[name] += int(out[2] == f[i, 2])
    assert hits == {"gated": 0, "bt": 4}


def test_breakthrough_rule_rejects_a_drop_where_no_expert_punctured(expert_model: ExpertModel,
                                                                     held_out_demos: DemoSet) -> None:
    """A corrupted 40 N drop at a depth outside every layer's box is gated away (rendered: the prediction)."""
    f, t, depth = force_stream(held_out_demos[0])
    boxes = _puncture_boxes(expert_model.punctures_, 3.0, 0.99)
    outside = np.ones(len(t), dtype=bool)
    for b in boxes:
        outside &= ~((depth[:, 0] >= b.lo[0] - 1.0) & (depth[:, 0] <= b.hi[0] + 1.0))
    i = int(np.flatnonzero(outside & (f[:, 2] > 10.0) & (np.arange(len(t)) > 200))[0])
    pred = GatedBreakthroughPredictor(expert_model, **GATED)
    pred.reset(f[0], t[0])
    for j in range(i):
        pred.step(t[j], f[j], depth[j])
    bad = f[i].copy()
    bad[2] -= 0.8 * f[i, 2]  # a fall well past drop_min_N, like a breakthrough's
    out = pred.step(t[i], bad, depth[i])
    assert abs(out[2] - f[i, 2]) < 2.0
    assert not pred.accepted_fields[2]


@pytest.mark.parametrize("make", ["bt", "depth"])
def test_step_equals_the_compiled_stream(expert_model: ExpertModel, held_out_demos: DemoSet, make: str) -> None:
    f, t, depth = force_stream(held_out_demos[2])
    if make == "bt":
        pred = GatedBreakthroughPredictor(expert_model, **GATED)
    else:
        grid, table = fit_depth_regression([depth[:, 0]], [f])
        pred = DepthResidualPredictor(grid, table, **GATED)
    cfg = ChannelConfig(loss=BernoulliLoss(0.2), corruption=Corruption(0.12, "noise", noise_scale=1.0,
                                                                        noise_lo=10.0, noise_hi=50.0))
    imp = impair(f, cfg, np.random.default_rng(7))
    a = run_stream(pred, imp, t, aux=depth, y0=f[0])
    b = run_batch(pred, [imp], t, y0=[f[0]], aux=[depth])[0]
    np.testing.assert_array_equal(a, b)


def test_depth_residual_knows_the_depth_the_filter_does_not() -> None:
    """Force an exact function of depth: with the regression, gaps cost nothing; the plain filter lags."""
    n = 6000
    t = np.arange(n) * 1e-3
    z = 40.0 * (1.0 - np.cos(np.pi * t / t[-1])) / 2.0  # 0 to 40 mm and back is not needed: one stroke
    g = np.column_stack([0.1 * z, -0.05 * z, 0.02 * z**2 + 2.0 * np.sin(z / 3.0)])
    grid, table = fit_depth_regression([z], [g])
    imp = impair(g, ChannelConfig(loss=BernoulliLoss(0.3)), np.random.default_rng(3))
    plain = run_stream(GatedKalmanPredictor(q=1e2, r=1e-4, tau_s=0.01), imp, t, y0=g[0])
    with_z = run_stream(DepthResidualPredictor(grid, table, q=1e2, r=1e-4, tau_s=0.01), imp, t, aux=z, y0=g[0])
    # the spline of exact samples is exact to ~1e-3 N; the plain filter's damped gaps lag the ramp
    assert rms(with_z, g) < 0.01
    assert rms(plain, g) > 5 * rms(with_z, g)


def test_fit_depth_regression_recovers_a_smooth_function_under_noise() -> None:
    rng = np.random.default_rng(0)
    zs = [np.sort(rng.uniform(0.0, 30.0, 4000)) for _ in range(5)]
    truth = lambda z: np.column_stack([np.sin(z / 4.0), 0.5 * z, np.exp(z / 15.0)])  # noqa: E731
    values = [truth(z) + rng.normal(0.0, 0.5, (z.size, 3)) for z in zs]
    grid, table = fit_depth_regression(zs, values)
    g = np.asarray(grid)
    inner = (g > 1.0) & (g < 29.0)
    # 20 000 samples over 120 bins: the binned means' standard error is ~0.5/sqrt(166) = 0.04
    err = np.abs(np.asarray(table)[inner] - truth(g[inner]))
    assert err.max() < 0.15


def test_fit_depth_regression_needs_data() -> None:
    with pytest.raises(DataError, match="5 depth bins"):
        fit_depth_regression([np.array([1.0, 1.1])], [np.ones((2, 3))])


def test_ped_without_depth_ignores_it(expert_model: ExpertModel, held_out_demos: DemoSet) -> None:
    f, t, depth = force_stream(held_out_demos[3])
    imp = impair(f, ChannelConfig(loss=BernoulliLoss(0.2)), np.random.default_rng(1))
    blind = run_stream(PEDForcePredictor(expert_model, use_depth=False), imp, t, aux=depth, y0=f[0])
    nothing = run_stream(PEDForcePredictor(expert_model), imp, t, aux=np.full_like(depth, np.nan), y0=f[0])
    seeing = run_stream(PEDForcePredictor(expert_model), imp, t, aux=depth, y0=f[0])
    np.testing.assert_array_equal(blind, nothing)
    assert not np.array_equal(blind, seeing)
    with pytest.raises(ConfigError, match="use_depth"):
        PEDForcePredictor(expert_model, use_depth="yes").reset(f[0], 0.0)  # type: ignore[arg-type]


def test_bad_ablation_parameters(expert_model: ExpertModel) -> None:
    with pytest.raises(ConfigError, match="fitted ExpertModel"):
        GatedBreakthroughPredictor(None).reset(np.zeros(3), 0.0)
    with pytest.raises(ConfigError, match="3 fields"):
        GatedBreakthroughPredictor(expert_model).reset(np.zeros(2), 0.0)
    with pytest.raises(ConfigError, match="increasing"):
        DepthResidualPredictor([0.0, 0.0], [[0.0] * 3] * 2).reset(np.zeros(3), 0.0)
    with pytest.raises(ConfigError, match="table"):
        DepthResidualPredictor([0.0, 1.0], [[0.0] * 2] * 2).reset(np.zeros(3), 0.0)
