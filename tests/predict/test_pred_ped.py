"""PED predictors: exact when unimpaired, punctures accepted at once, corruption rejected, always finite."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.align import depth_profile
from telesurg.channel import BernoulliLoss, ChannelConfig, Corruption, impair
from telesurg.data import DemoSet
from telesurg.errors import ConfigError
from telesurg.model import ExpertModel
from telesurg.predict import PEDForcePredictor, PEDPositionPredictor, run_stream


def force_stream(demo) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    prof = depth_profile(demo)
    c = prof.contact_index
    return demo.force_N[c:], demo.t_s[c:], prof.depth_mm[c:, None]


def feed(pred, values, t, aux, arrived=None):
    pred.reset(values[0], t[0])
    out = np.empty_like(values)
    acc = np.zeros(values.shape, dtype=bool)
    for i in range(len(t)):
        y = values[i] if arrived is None or arrived[i] else None
        out[i] = pred.step(t[i], y, aux[i])
        acc[i] = pred.accepted_fields
    return out, acc


def test_unimpaired_force_is_reproduced_exactly(expert_model: ExpertModel, held_out_demos: DemoSet) -> None:
    f, t, depth = force_stream(held_out_demos[0])
    out, acc = feed(PEDForcePredictor(expert_model), f, t, depth)
    np.testing.assert_array_equal(out, f)
    assert acc.all()


def test_unimpaired_position_is_reproduced_exactly(expert_model: ExpertModel, held_out_demos: DemoSet) -> None:
    demo = held_out_demos[1]
    aux = np.zeros((demo.n_samples, 1))
    out, _ = feed(PEDPositionPredictor(expert_model, filter_params={"q": 1e6, "r": 1e-3}), demo.position_mm,
                  demo.t_s, aux)
    np.testing.assert_array_equal(out, demo.position_mm)


@pytest.mark.parametrize("k", range(4))
def test_true_puncture_accepted_in_its_first_sample(expert_model: ExpertModel, held_out_demos: DemoSet, k: int) -> None:
    f, t, depth = force_stream(held_out_demos[k])
    drops = f[:-1, 2] - f[1:, 2]
    i = int(np.argmax(drops)) + 1  # first sample after the final breakthrough
    assert drops[i - 1] > 30.0
    # 10% loss elsewhere, but the breakthrough sample itself arrives
    arrived = np.random.default_rng(k).random(len(t)) > 0.10
    arrived[i] = True
    out, acc = feed(PEDForcePredictor(expert_model), f, t, depth, arrived)
    assert acc[i, 2]
    assert out[i, 2] == f[i, 2]


def test_gross_corruption_is_rejected(expert_model: ExpertModel, held_out_demos: DemoSet) -> None:
    f, t, depth = force_stream(held_out_demos[2])
    rng = np.random.default_rng(5)
    bad = f.copy()
    hit = rng.choice(np.arange(100, len(t) - 100), size=60, replace=False)
    bad[hit, 2] += rng.choice([-1.0, 1.0], size=hit.size) * rng.uniform(10, 50, size=hit.size)
    out, acc = feed(PEDForcePredictor(expert_model), bad, t, depth)
    # nearly every corrupted axial sample is rejected and replaced by a prediction near the truth
    assert (~acc[hit, 2]).mean() >= 0.9
    err = np.abs(out[:, 2] - f[:, 2])
    assert np.median(err[hit]) < 1.0


def test_a_false_drop_costs_one_sample(expert_model: ExpertModel, held_out_demos: DemoSet) -> None:
    """One corrupted axial sample 20 samples before the final breakthrough, on a clean history.  Where
    breakthroughs land (the deepest layer's box: depth, force before and after all inside it) it is taken
    for a breakthrough and costs exactly that sample; outside every box it is rejected and costs nothing."""
    from telesurg.predict._ped_force import _puncture_boxes

    f, t, depth = force_stream(held_out_demos[3])
    boxes = _puncture_boxes(expert_model.punctures_, 3.0, 0.99)
    deepest = max(boxes, key=lambda b: b.centre[0])
    i = int(np.argmax(f[:-1, 2] - f[1:, 2])) - 20
    # the chosen sample is where this layer's breakthroughs happen (asserted, so the test always says something)
    assert deepest.lo[0] <= depth[i, 0] <= deepest.hi[0] and deepest.lo[1] <= f[i - 1, 2] <= deepest.hi[1]
    bad = f.copy()
    bad[i, 2] = deepest.centre[2]
    out, acc = feed(PEDForcePredictor(expert_model), bad, t, depth)
    np.testing.assert_array_equal(out[:i], f[:i])
    assert acc[i, 2] and out[i, 2] == bad[i, 2]  # taken for a breakthrough: rendered at once
    assert acc[i + 1, 2]  # the next sample restores the level
    np.testing.assert_array_equal(out[i + 1: i + 15], f[i + 1: i + 15])
    # below every box's force after: not a breakthrough of any layer, so rejected and predicted
    bad[i, 2] = min(b.lo[2] for b in boxes) - 1.0
    out, acc = feed(PEDForcePredictor(expert_model), bad, t, depth)
    assert not acc[i, 2] and abs(out[i, 2] - f[i, 2]) < 2.0
    np.testing.assert_array_equal(out[i + 1: i + 15], f[i + 1: i + 15])


@pytest.mark.parametrize("mode", ["bitflip", "noise"])
def test_never_non_finite(expert_model: ExpertModel, held_out_demos: DemoSet, mode: str) -> None:
    f, t, depth = force_stream(held_out_demos[4])
    cfg = ChannelConfig(loss=BernoulliLoss(0.3), corruption=Corruption(0.5, mode))
    imp = impair(f, cfg, np.random.default_rng(9))
    out = run_stream(PEDForcePredictor(expert_model), imp, t, aux=depth)
    assert np.all(np.isfinite(out))
    pos = held_out_demos[4].position_mm
    imp_p = impair(pos, cfg, np.random.default_rng(10))
    out_p = run_stream(PEDPositionPredictor(expert_model, filter_params={"q": 1e4, "r": 1e-3}), imp_p,
                       held_out_demos[4].t_s, aux=np.zeros((len(pos), 1)))
    assert np.all(np.isfinite(out_p))


def test_bad_parameters(expert_model: ExpertModel) -> None:
    with pytest.raises(ConfigError, match="gate_sigma"):
        PEDForcePredictor(expert_model, gate_sigma=-1.0).reset(np.zeros(3), 0.0)
    with pytest.raises(ConfigError, match="3 fields"):
        PEDForcePredictor(expert_model).reset(np.zeros(6), 0.0)
    with pytest.raises(ConfigError, match="n_confirm must be >= 2"):
        PEDForcePredictor(expert_model, n_confirm=1).reset(np.zeros(3), 0.0)
    with pytest.raises(ConfigError, match="revert_window_s must be >= 0"):
        PEDForcePredictor(expert_model, revert_window_s=-0.1).reset(np.zeros(3), 0.0)
    with pytest.raises(ConfigError, match="fitted ExpertModel"):
        PEDForcePredictor(ExpertModel()).reset(np.zeros(3), 0.0)
    with pytest.raises(ConfigError, match="filter_params"):
        PEDPositionPredictor(expert_model, filter_params={"bogus": 1}).reset(np.zeros(3), 0.0)


def test_position_gap_over_a_breakthrough_follows_the_plunge(expert_model: ExpertModel,
                                                            held_out_demos: DemoSet) -> None:
    """A 60 ms outage starting at the final breakthrough: the slave feels the force drop, the
    expert model says the operator plunges, a constant-velocity filter extrapolates the slow press."""
    from telesurg.predict import GatedKalmanPredictor

    params = {"q": 1e5, "r": 1e-3}
    wins = 0
    for demo in held_out_demos[:6]:
        prof = depth_profile(demo)
        fz = demo.force_N[:, 2]
        i = int(np.argmax(fz[:-1] - fz[1:])) + 1
        arrived = np.ones(demo.n_samples, dtype=bool)
        arrived[i: i + 60] = False
        z_contact = demo.position_mm[prof.contact_index, 2] - prof.depth_mm[prof.contact_index]
        aux = np.column_stack([np.full(demo.n_samples, z_contact), fz])
        ped, _ = feed(PEDPositionPredictor(expert_model, filter_params=params), demo.position_mm, demo.t_s, aux,
                      arrived)
        kf, _ = feed(GatedKalmanPredictor(**params), demo.position_mm, demo.t_s, aux, arrived)
        sl = slice(i, i + 60)
        err_ped = np.abs(ped[sl, 2] - demo.position_mm[sl, 2]).mean()
        err_kf = np.abs(kf[sl, 2] - demo.position_mm[sl, 2]).mean()
        wins += err_ped < err_kf
    assert wins >= 5


def test_position_expert_term_only_after_a_breakthrough_and_within_the_experts_depths(
        expert_model: ExpertModel, held_out_demos: DemoSet) -> None:
    """Away from a breakthrough, or deeper than any expert went, PED's position is the gated filter's."""
    from telesurg.predict import GatedKalmanPredictor

    params = {"q": 1e5, "r": 1e-3}
    demo = held_out_demos[2]
    prof = depth_profile(demo)
    fz = demo.force_N[:, 2]
    i = int(np.argmax(fz[:-1] - fz[1:])) + 1
    arrived = np.random.default_rng(1).random(demo.n_samples) > 0.2
    arrived[i: i + 60] = False
    z_contact = demo.position_mm[prof.contact_index, 2] - prof.depth_mm[prof.contact_index]
    kf, _ = feed(GatedKalmanPredictor(**params), demo.position_mm, demo.t_s, np.zeros((demo.n_samples, 1)), arrived)
    for shift_mm, same in ((0.0, False), (-100.0, True)):  # -100: every depth beyond the experts' range
        aux = np.column_stack([np.full(demo.n_samples, z_contact + shift_mm), fz])
        ped, _ = feed(PEDPositionPredictor(expert_model, filter_params=params), demo.position_mm, demo.t_s, aux,
                      arrived)
        differs = np.flatnonzero(np.any(ped != kf, axis=1))
        if same:
            assert differs.size == 0
        else:  # only in gaps within PLUNGE_S = 0.5 s after a breakthrough (8 N within 5 samples)
            recent_max = np.array([fz[max(0, k - 4): k + 1].max() for k in range(len(fz))])
            breaks = np.flatnonzero(recent_max - fz >= 8.0)
            since = demo.t_s[differs][:, None] - demo.t_s[breaks][None, :]
            assert differs.size > 0 and np.all(np.any((since >= 0) & (since <= 0.5), axis=1))


def test_boxes_cover_their_training_breakthroughs(expert_model: ExpertModel) -> None:
    from telesurg.predict._ped_force import _puncture_boxes

    p = expert_model.punctures_
    boxes = _puncture_boxes(p, 3.0, 0.99)
    inside = [any(np.all(b.lo <= row) and np.all(row <= b.hi) for b in boxes) for row in p]
    assert np.mean(inside) >= 0.9  # only outliers (beyond 5 robust sd of their layer) may be left out
    for b in boxes:
        assert np.all(b.lo < b.centre) and np.all(b.centre < b.hi) and np.all(b.sd > 0)


def test_a_drop_far_below_the_rupture_force_waits_for_a_second_sample(expert_model: ExpertModel,
                                                                   held_out_demos: DemoSet) -> None:
    """On a channel seen to corrupt 12% of the samples, a drop to the after-level while the layer holds far
    less than it ruptures at is most likely a corruption: rejected at once, but accepted when the next
    sample agrees.  (On a clean channel the same drop is more likely a breakthrough.)"""
    from telesurg.predict._ped_force import _puncture_boxes

    f, t, depth = force_stream(held_out_demos[3])
    box = min(_puncture_boxes(expert_model.punctures_, 3.0, 0.99), key=lambda b: b.centre[0])
    # the first tick inside the layer's depth box with the force 2 predictive sd below its rupture force
    level = box.centre[1] - 2.0 * box.sd[1]
    cand = np.flatnonzero((depth[:, 0] >= box.lo[0]) & (f[:, 2] >= max(level, box.lo[1])) & (f[:, 2] < box.centre[1]))
    assert cand.size
    i = int(cand[0])
    bad = f.copy()
    clean = f.copy()
    hit = np.flatnonzero(np.random.default_rng(4).random(i - 50) < 0.12)
    bad[hit, 2] += 200.0  # rejected for sure: the corruption rate the receiver has seen
    clean[i, 2] = bad[i, 2] = box.centre[2]  # a single corrupted sample exactly where breakthroughs land
    _, acc_clean = feed(PEDForcePredictor(expert_model), clean, t, depth)
    assert acc_clean[i, 2]
    out, acc = feed(PEDForcePredictor(expert_model), bad, t, depth)
    assert not acc[i, 2] and abs(out[i, 2] - f[i, 2]) < 2.0
    np.testing.assert_array_equal(out[i + 1: i + 10], f[i + 1: i + 10])
    # the same value held for two samples (a real drop that looks early) is accepted at the second
    bad[i + 1, 2] = box.centre[2] + 0.1
    out, acc = feed(PEDForcePredictor(expert_model), bad, t, depth)
    assert not acc[i, 2] and acc[i + 1, 2] and out[i + 1, 2] == bad[i + 1, 2]


def test_heavier_corruption_makes_the_breakthrough_test_stricter(expert_model: ExpertModel,
                                                               held_out_demos: DemoSet) -> None:
    """The same true breakthrough, after a history of many or few rejected samples: the posterior odds
    use the corruption rate seen so far, so acceptance at once can only get harder."""
    f, t, depth = force_stream(held_out_demos[0])
    i = int(np.argmax(f[:-1, 2] - f[1:, 2])) + 1
    rng = np.random.default_rng(3)
    verdicts = []
    for rate in (0.0, 0.5):
        bad = f.copy()
        hit = np.flatnonzero(rng.random(i - 50) < rate)
        bad[hit, 2] += 200.0  # rejected for sure, counted in the corruption rate
        pred = PEDForcePredictor(expert_model)
        out, acc = feed(pred, bad, t, depth)
        verdicts.append((bool(acc[i, 2]), pred.n_rejected / max(pred.n_received, 1)))
        assert acc[i + 1, 2] and out[i + 1, 2] == f[i + 1, 2]  # at most one sample late
    assert verdicts[0][0]  # clean history: the breakthrough is rendered in its first sample
    assert verdicts[1][1] > verdicts[0][1] + 0.3
    assert verdicts[1][0] <= verdicts[0][0]


def test_position_consistency_guard_catches_gross_mismatch_only(expert_model: ExpertModel) -> None:
    """The running residual against E[v | fz, depth]: the expert's own velocity passes, one many
    predictive sd away fails (and a moderately slower operator may pass: it is a guard, not a test)."""
    mean, cov = np.zeros(1), np.zeros((1, 1))
    reg = expert_model.regressor("velocity_force", given=("fz_N", "depth_mm"))
    reg.predict_into(np.array([20.0, 15.0]), mean, cov)
    v_e, s_e = float(mean[0]), float(np.sqrt(cov[0, 0]))
    verdicts = {}
    for label, v_m in (("expert", v_e), ("far", v_e + 5.0 * s_e)):
        p = PEDPositionPredictor(expert_model, filter_params={"q": 1e5, "r": 1e-3})
        p.reset(np.zeros(3), 0.0)
        assert not p.consistent  # nothing seen yet: no expert term
        for i in range(1, 1001):  # 1 s of exact samples at v_m, 15 mm deep (the contact moves along), 20 N
            z = v_m * i * 1e-3
            p.step(i * 1e-3, np.array([0.0, 0.0, z]), np.array([z - 15.0, 20.0]))
        verdicts[label] = p.consistent
    assert verdicts == {"expert": True, "far": False}
