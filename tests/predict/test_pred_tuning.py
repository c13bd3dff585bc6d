"""Tuning on training streams: recovers the generating noise intensity, beats mis-set values held out."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from telesurg.channel import BernoulliLoss, ChannelConfig, Corruption, GilbertElliottLoss, impair
from telesurg.errors import ConfigError
from telesurg.predict import GatedKalmanPredictor, HoldPredictor, KalmanPredictor, TunedResult, run_batch, tune

Q_TRUE, R_TRUE = 2e3, 1e-4
LOSS = ChannelConfig(loss=GilbertElliottLoss.from_loss_and_burst(0.2, burst_ms=10))


@pytest.fixture(scope="module")
def cv_streams(synth) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(51)
    train = [synth.cv_process(rng, 3000, 2, Q_TRUE, R_TRUE) for _ in range(4)]
    test = [synth.cv_process(rng, 3000, 2, Q_TRUE, R_TRUE) for _ in range(4)]
    return train, test


def _held_out_rms(predictor, streams: list[np.ndarray], config: ChannelConfig, seed: int) -> float:
    rng = np.random.default_rng(seed)
    imps = [impair(s, config, rng) for s in streams]
    recs = run_batch(predictor, imps, np.arange(max(s.shape[0] for s in streams)) * 1e-3)
    return float(np.sqrt(np.mean(np.concatenate([(r - s).ravel() ** 2 for r, s in zip(recs, streams, strict=True)]))))


def test_tuning_recovers_the_generating_process_noise(cv_streams) -> None:
    """With the model right, the filter with the true q is the MMSE predictor in the gaps."""
    train, test = cv_streams
    grid = {"q": [Q_TRUE * 10.0**k for k in range(-3, 4)]}
    res = tune(functools.partial(KalmanPredictor, model="cv", r=R_TRUE), train, LOSS, grid, np.random.default_rng(1))
    assert Q_TRUE / 10 <= res.params["q"] <= Q_TRUE * 10
    assert len(res.table) == 7 and res.score == min(row["rms"] for row in res.table)
    # the tuned value generalises: better on held-out streams than deliberately mis-set ones
    tuned = _held_out_rms(KalmanPredictor("cv", q=res.params["q"], r=R_TRUE), test, LOSS, 7)
    for wrong in (Q_TRUE * 1e-3, Q_TRUE * 1e3):
        assert tuned < 0.9 * _held_out_rms(KalmanPredictor("cv", q=wrong, r=R_TRUE), test, LOSS, 7)


def test_tuning_the_gated_filter_under_corruption(cv_streams) -> None:
    train, test = cv_streams
    cfg = ChannelConfig(loss=BernoulliLoss(0.1), corruption=Corruption(0.12, "noise"))
    grid = {"q": [Q_TRUE / 100, Q_TRUE, Q_TRUE * 100], "gate": [3.0, 5.0], "n_confirm": [2, 3]}
    factory = functools.partial(GatedKalmanPredictor, model="cv", r=R_TRUE)
    res = tune(factory, train, cfg, grid, np.random.default_rng(2), method="coordinate")
    assert res.params["q"] == Q_TRUE
    assert {tuple(sorted(row)) for row in res.table} == {("gate", "n_confirm", "q", "rms")}
    held = _held_out_rms(factory(**res.params), test, cfg, 8)
    assert held < 0.5 * _held_out_rms(KalmanPredictor("cv", q=res.params["q"], r=R_TRUE), test, cfg, 8)
    assert held < 0.5 * _held_out_rms(HoldPredictor(), test, cfg, 8)


def test_coordinate_search_ends_at_a_coordinatewise_optimum(cv_streams) -> None:
    train, _ = cv_streams
    grid = {"q": [Q_TRUE / 100, Q_TRUE / 10, Q_TRUE, Q_TRUE * 10], "gate": [2.0, 3.0, 4.0, 6.0]}
    factory = functools.partial(GatedKalmanPredictor, model="cv", r=R_TRUE)
    full = tune(factory, train, LOSS, grid, np.random.default_rng(3), method="grid")
    coord = tune(factory, train, LOSS, grid, np.random.default_rng(3), method="coordinate")
    score = {(row["q"], row["gate"]): row["rms"] for row in full.table}  # same impairment: same scores
    q, g = coord.params["q"], coord.params["gate"]
    assert coord.score == score[(q, g)]
    assert all(score[(q, g)] <= score[(q2, g)] for q2 in grid["q"])
    assert all(score[(q, g)] <= score[(q, g2)] for g2 in grid["gate"])
    assert full.score <= coord.score
    assert len(coord.table) < len(full.table) == 16
    rows = [tuple(sorted(r.items())) for r in coord.table]
    assert len(rows) == len(set(rows))  # each setting evaluated once


def test_same_rng_same_result_and_json(cv_streams) -> None:
    train, _ = cv_streams
    grid = {"q": [1e2, 1e4]}
    a = tune(KalmanPredictor, train, LOSS, grid, np.random.default_rng(4))
    b = tune(KalmanPredictor, train, LOSS, grid, np.random.default_rng(4))
    assert a == b and isinstance(a, TunedResult)
    data = json.loads(json.dumps(a.to_dict()))
    assert data["params"] == a.params and data["rms"] == a.score and len(data["table"]) == 2


def test_an_impair_function_is_called_once_per_stream_in_order(cv_streams) -> None:
    train, _ = cv_streams
    calls = []

    def impair_fn(stream: np.ndarray, rng: np.random.Generator):
        calls.append(stream.shape)
        return impair(stream, LOSS, rng)

    tune(KalmanPredictor, train, impair_fn, {"q": [1e2, 1e3, 1e4]}, np.random.default_rng(5))
    assert calls == [s.shape for s in train]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"grid": {}}, "grid must be a non-empty mapping"),
        ({"grid": {"q": []}}, r"grid\['q'\] must be a non-empty list"),
        ({"grid": {"q": [1.0, -1.0]}}, r"grid setting \{'q': -1.0\} is invalid: KalmanPredictor: q must be > 0"),
        ({"grid": {"bogus": [1]}}, "predictor_factory does not accept"),
        ({"method": "random"}, "method must be one of"),
        ({"rng": 5}, "rng must be a numpy.random.Generator"),
        ({"train_streams": []}, "train_streams must be a non-empty list"),
        ({"train_streams": [np.zeros(10)]}, r"train_streams\[0\] must be an \(n >= 2, d >= 1\) array"),
        ({"train_streams": [np.full((10, 2), np.nan)]}, "contains NaN or Inf"),
        ({"impair_fn": "bernoulli"}, "impair_fn must be callable or a ChannelConfig"),
        ({"impair_fn": lambda s, g: s}, "impair_fn must return an ImpairedStream"),
        ({"period_s": 0.0}, "period_s must be > 0"),
        ({"max_sweeps": 0}, "max_sweeps must be >= 1"),
    ],
)
def test_bad_tuning_inputs_raise_config_error(kwargs: dict, message: str) -> None:
    args = {
        "predictor_factory": KalmanPredictor,
        "train_streams": [np.zeros((50, 2))],
        "impair_fn": LOSS,
        "grid": {"q": [1.0]},
        "rng": np.random.default_rng(0),
        **kwargs,
    }
    with pytest.raises(ConfigError, match=message):
        tune(**args)


class _AuxEcho(HoldPredictor):
    """Hold, but renders the side information in a gap: tuning must pass each stream's own aux."""

    def __init__(self, scale: float = 1.0) -> None:
        super().__init__()
        self.scale = scale

    def _batch_key(self):  # no vectorised kernel: run_stream with aux
        return None

    def step(self, t_s, y, aux=None):
        out = super().step(t_s, y, aux)
        return out if y is not None or aux is None else np.asarray(aux, dtype=np.float64) * self.scale


def test_side_information_reaches_each_training_stream() -> None:
    truths = [np.linspace(0.0, k + 1.0, 400)[:, None] for k in range(3)]
    cfg = ChannelConfig(loss=BernoulliLoss(0.3))
    # aux is the truth itself: scale 1 reconstructs every gap exactly, any other scale does not
    res = tune(_AuxEcho, truths, cfg, {"scale": [0.5, 1.0, 2.0]}, np.random.default_rng(0), train_aux=truths)
    assert res.params == {"scale": 1.0} and res.score == 0.0
    with pytest.raises(ConfigError, match="train_aux"):
        tune(_AuxEcho, truths, cfg, {"scale": [1.0]}, np.random.default_rng(0), train_aux=truths[:2])
