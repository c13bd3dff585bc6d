"""The closed-loop check of Experiment 1's position stream: the slave's force follows the slave's path."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from telesurg.channel import ChannelConfig, impair
from telesurg.errors import ConfigError, DataError
from telesurg.experiments import TransmissionConfig, TransmissionResult, run_transmission
from telesurg.experiments._cell import Cell, with_handshake
from telesurg.experiments._closed_loop_check import (
    DEFAULT_CELLS,
    SCORES,
    closed_loop_position,
    forces_along,
    run_closed_loop_position,
)
from telesurg.experiments._predictors import REFERENCE, build_predictor
from telesurg.experiments._replay import REPLAY_PARAMS
from telesurg.experiments._results import RawScores
from telesurg.experiments._streams import streams_from_demo
from telesurg.model import ExpertModel
from telesurg.predict import Predictor, run_stream
from telesurg.sim import InsertionTruth, generate_demonstrations, generate_insertions

_AVERAGE, _CLEAN = Cell(0.12, 0.10, "noise", "bernoulli"), Cell(0.0, 0.10, "none", "bernoulli")


@pytest.fixture(scope="module")
def insertions() -> tuple[list, tuple[InsertionTruth, ...]]:
    demos, truths = generate_insertions(4, np.random.default_rng(3))
    return list(demos), truths


@pytest.fixture(scope="module")
def small_model(insertions) -> ExpertModel:
    demos, _ = insertions
    from telesurg.data import DemoSet

    return ExpertModel(kmax=2).fit(DemoSet(tuple(demos[:3])))


@pytest.fixture(scope="module")
def tx() -> TransmissionResult:
    cfg = TransmissionConfig(errors=(0.12,), losses=(0.10,), modes=("noise",), loss_models=("bernoulli",),
                             include_clean=True, novice_errors=(), operators=("expert",), streams=("position",),
                             seeds=2, n_demos=3, kmax=2, tuning="smoke", headline_mode="noise")
    return run_transmission(cfg, 5)


def _position_params(mode: str) -> dict:
    return {name: {"params": p} for name, p in REPLAY_PARAMS["position"][mode].items()}


def _lossy(truth: np.ndarray, seed: int = 0):
    cfg = _AVERAGE.channel("position", 0.0, 1e-3)
    return with_handshake(impair(truth, cfg, np.random.default_rng(seed)), truth)


def _setup(demo, truth: InsertionTruth):
    """The position stream, where it starts in the recording, the true approach and the tracker-noise offset."""
    s = streams_from_demo(demo)["position"]
    start = demo.n_samples - s.n
    return s, start, truth.position_mm[:start], truth.position_mm[start:] - s.truth


def test_generate_insertions_draws_generate_demonstrations_and_the_wall_replays_the_recorded_force(insertions):
    demos, truths = insertions
    again = generate_demonstrations(4, np.random.default_rng(3))
    for d, e in zip(demos, again, strict=True):
        np.testing.assert_array_equal(d.position_mm, e.position_mm)
        np.testing.assert_array_equal(d.force_N, e.force_N)
    for truth in truths[:2]:
        # the slave's wall, along the insertion's own noise-free path, is the insertion's wall
        np.testing.assert_allclose(forces_along(truth.tissue, truth.position_mm, 1e-3), truth.force_N,
                                   rtol=0, atol=1e-9)
    # the first sample is the resting start, as simulate_insertion records it: no step, no force
    pressed = forces_along(truths[0].tissue, [[0.0, 0.0, 5.0]] * 2, 1e-3)
    assert np.all(pressed[0] == 0.0) and pressed[1, 2] > 1.0


def test_a_perfect_channel_gives_the_true_path_and_the_true_force(insertions, small_model):
    demos, truths = insertions
    demo, truth = demos[3], truths[3]
    s, start, approach, offset = _setup(demo, truth)
    perfect = with_handshake(impair(s.truth, ChannelConfig(period_s=s.period_s), np.random.default_rng(0)), s.truth)
    true_force = truth.force_N[start:]
    # a gate wide enough for the plunge and PED's defaults: every true sample is accepted (tuned settings may
    # gate a plunge's first samples away even on a perfect channel)
    params = {"ekf_gated": {"params": {"q": 1e5, "r": 1e-2, "gate": 10.0, "tau_s": 0.05}}, "ped": {"params": {}}}
    for name in ("ped", "ekf_gated", "hold"):
        pred = build_predictor(name, "position", params, small_model)
        run = closed_loop_position(pred, perfect, s.t_s, truth.tissue, approach_mm=approach, contact_mm=s.aux[:, 0],
                                   feed_aux=name == "ped", tip_offset_mm=offset)
        np.testing.assert_array_equal(run.position_mm, s.truth)
        np.testing.assert_allclose(run.force_N, true_force, rtol=0, atol=1e-9)
    # and the recorded force is that force plus the Nano25's noise (one count, 1/16 N, in z)
    assert np.sqrt(np.mean((demo.force_N[start:, 2] - true_force[:, 2]) ** 2)) < 0.1


class _Spy(Predictor):
    """Records the aux each tick receives."""

    def __init__(self, inner: Predictor) -> None:
        self.inner, self.seen = inner, []
        self.name = inner.name

    def reset(self, y0, t0_s):
        self.inner.reset(y0, t0_s)

    def step(self, t_s, y, aux=None):
        self.seen.append(None if aux is None else np.array(aux))
        return self.inner.step(t_s, y, aux)

    @property
    def cov(self):
        return self.inner.cov

    @property
    def accepted_fields(self):
        return self.inner.accepted_fields


def test_peds_force_comes_from_the_reconstructed_path_one_tick_late(insertions, small_model):
    demos, truths = insertions
    demo, truth = demos[3], truths[3]
    tissue = truth.tissue
    s, start, approach, offset = _setup(demo, truth)
    imp = with_handshake(impair(s.truth, Cell(0.0, 0.10, "none", "ge200").channel("position", 0.0, s.period_s),
                                np.random.default_rng(1)), s.truth)
    spy = _Spy(build_predictor("ped", "position", _position_params("none"), small_model))
    run = closed_loop_position(spy, imp, s.t_s, tissue, approach_mm=approach, contact_mm=s.aux[:, 0], feed_aux=True,
                               tip_offset_mm=offset)
    seen = np.array(spy.seen)
    np.testing.assert_array_equal(seen[:, 1], run.sensed_fz_N)
    np.testing.assert_array_equal(seen[:, 0], s.aux[:, 0])
    # tick t is told the force of the move made at tick t-1 ...
    np.testing.assert_array_equal(run.sensed_fz_N[1:], run.force_N[:-1, 2])
    assert run.sensed_fz_N[0] == forces_along(tissue, approach, s.period_s)[-1, 2]
    # ... and that force is the wall's along the reconstructed path, not along the recording
    along = forces_along(tissue, np.concatenate([approach, run.position_mm + offset]), s.period_s)[start:]
    np.testing.assert_allclose(run.force_N, along, rtol=0, atol=1e-9)
    assert np.max(np.abs(run.sensed_fz_N - s.aux[:, 1])) > 1.0  # the bursts leave the slave behind the master
    # a different channel from tick k on cannot change what PED was told up to tick k
    k = s.n // 2
    later = dataclasses.replace(imp, arrived=np.concatenate([imp.arrived[:k], np.zeros(s.n - k, dtype=bool)]))
    run2 = closed_loop_position(build_predictor("ped", "position", _position_params("none"), small_model), later,
                                s.t_s, tissue, approach_mm=approach, contact_mm=s.aux[:, 0], feed_aux=True,
                                tip_offset_mm=offset)
    np.testing.assert_array_equal(run2.sensed_fz_N[: k + 1], run.sensed_fz_N[: k + 1])
    assert not np.array_equal(run2.sensed_fz_N, run.sensed_fz_N)


def test_the_baselines_ignore_the_force_so_the_closed_loop_is_their_replay(insertions, small_model):
    demos, truths = insertions
    demo, truth = demos[3], truths[3]
    s, _, approach, offset = _setup(demo, truth)
    imp = _lossy(s.truth)
    for name in ("hold", "linear", "ekf_gated"):
        pred = build_predictor(name, "position", _position_params("noise"), small_model)
        replayed = run_stream(pred, imp, s.t_s)
        run = closed_loop_position(pred, imp, s.t_s, truth.tissue, approach_mm=approach, contact_mm=s.aux[:, 0],
                                   feed_aux=False, tip_offset_mm=offset)
        np.testing.assert_array_equal(run.position_mm, replayed)


def test_the_check_reruns_the_replay_and_scores_the_closed_loop_beside_it(tx):
    chk = run_closed_loop_position(tx, cells=[_AVERAGE, _CLEAN])
    assert chk.available and chk.cells == (_AVERAGE, _CLEAN) and chk.n_seeds == 2
    saved = tx.raw["expert"]["position"].rms
    np.testing.assert_array_equal(chk.scores["replay_rms_mm"], saved[:, [tx.cells().index(_AVERAGE),
                                                                           tx.cells().index(_CLEAN)], :])
    j = {p: i for i, p in enumerate(chk.predictors)}
    for name in chk.predictors:
        if name != "ped":  # their rendering does not read the slave's force
            for a, b in (("replay_rms_mm", "closed_loop_rms_mm"), ("replay_force_rms_N", "closed_loop_force_rms_N")):
                np.testing.assert_array_equal(chk.scores[a][..., j[name]], chk.scores[b][..., j[name]])
    closed = chk.scores["closed_loop_rms_mm"]
    assert np.all(np.isfinite(closed[..., j["ped"]]))
    assert np.any(closed[..., j["ped"]] != closed[..., j[REFERENCE]])  # PED's expert term acted on its own force
    assert chk.seconds["closed_loop_us_per_tick"] > 0
    row = chk.summary()[0]
    assert set(row[f"closed_loop_rms_mm_diff_vs_{REFERENCE}"]) == set(chk.predictors) - {REFERENCE}
    assert set(json.loads(json.dumps(chk.to_dict()))["raw"]) == set(SCORES)
    text = chk.to_markdown()
    assert "closed-loop RMS mm" in text and text.count("| ped |") == 2
    # the default cells present in the grid: only the average case here
    assert run_closed_loop_position(tx, seeds=1).cells == (DEFAULT_CELLS[0],)


def test_a_result_it_cannot_reproduce_is_refused(tx):
    raw = tx.raw["expert"]["position"]
    bumped = dataclasses.replace(raw, rms=raw.rms * (1 + 1e-6))
    with pytest.raises(DataError, match="replay RMS differs"):
        run_closed_loop_position(dataclasses.replace(tx, raw={"expert": {"position": bumped}}), seeds=1)
    leak = [dict(s, streamed={"expert": {"id": "x", "fingerprint": "0" * 16}}) for s in tx.leakage]
    with pytest.raises(DataError, match="regenerated"):
        run_closed_loop_position(dataclasses.replace(tx, leakage=leak), seeds=1)
    assert isinstance(bumped, RawScores)


def test_unavailable_without_a_simulated_patient_and_bad_arguments(tx):
    user = dataclasses.replace(tx, source={**tx.source, "demos": {"path": "demos.csv", "sha256": "ab", "n": 3}})
    chk = run_closed_loop_position(user)
    assert not chk.available and "user's recordings" in chk.reason
    assert "not available" in chk.to_markdown() and chk.to_dict()["cells"] == []
    with pytest.raises(ConfigError, match="not in the result's expert grid"):
        run_closed_loop_position(tx, cells=[Cell(0.5, 0.3, "noise", "bernoulli")])
    with pytest.raises(ConfigError, match="seeds"):
        run_closed_loop_position(tx, seeds=3)
    with pytest.raises(ConfigError, match="fixed model"):
        run_closed_loop_position(dataclasses.replace(tx, source={**tx.source, "model": {"sha256": "ab"}}))
