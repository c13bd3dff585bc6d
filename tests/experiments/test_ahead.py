"""The delay sweep's force stream with prediction ahead of the delay (experiments/_ahead.py)."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from telesurg.errors import ConfigError
from telesurg.experiments import _ahead
from telesurg.experiments._ahead import AHEAD_PREDICTORS, AHEAD_SCORES, AheadResult, lagged_mask
from telesurg.experiments._delay import DelayConfig, run_ahead
from telesurg.experiments._delay import run as run_delay
from telesurg.experiments._streams import Breakthrough

SEED = 11


def _config() -> DelayConfig:
    return DelayConfig(delays_ms=(50.0,), seeds=1, n_demos=4, kmax=3, tuning="smoke", operators=("expert",),
                       predictors=("hold", "ekf_gated", "ped"), streams=("force",))


@pytest.fixture(scope="module")
def spied(request: pytest.FixtureRequest) -> dict[str, Any]:
    """One run, recording the streams the slope was tuned on and the streams scored."""
    seen: dict[str, Any] = {"tuned_on": [], "scored": []}
    mp = pytest.MonkeyPatch()
    request.addfinalizer(mp.undo)
    tune, prepare = _ahead._tune_slope, _ahead.prepare_seed

    def tune_spy(task: Any, train: Any, cells: Any) -> Any:
        seen["tuned_on"].extend(s.fingerprint for s in train)
        return tune(task, train, cells)

    def prepare_spy(task: Any) -> Any:
        p = prepare(task)
        seen["scored"].extend(s["force"].fingerprint for s in p.streams.values())
        return p

    mp.setattr(_ahead, "_tune_slope", tune_spy)
    mp.setattr(_ahead, "prepare_seed", prepare_spy)
    seen["result"] = run_ahead(_config(), SEED)
    return seen


def test_hold_and_ped_reproduce_the_delay_sweeps_force_scores(spied: dict[str, Any]) -> None:
    """Same seeds, streams and channel draws as the sweep: its hold and PED scores, bit for bit."""
    res: AheadResult = spied["result"]
    sweep = run_delay(_config(), SEED).raw["expert"]["force"]
    order = list(_config().predictors)
    for name in ("hold", "ped"):
        j, k = AHEAD_PREDICTORS.index(name), order.index(name)
        np.testing.assert_array_equal(res.scores["expert"]["rms"][:, :, j], sweep.rms[:, :, k])
        np.testing.assert_array_equal(res.scores["expert"]["puncture_rms"][:, :, j], sweep.puncture_rms[:, :, k])


def test_the_slope_is_tuned_on_training_streams_only(spied: dict[str, Any]) -> None:
    assert spied["tuned_on"] and spied["scored"]
    assert not set(spied["tuned_on"]) & set(spied["scored"])
    res: AheadResult = spied["result"]
    grid = _ahead.SLOPE_GRIDS["smoke"]
    for cell in res.slope_params[0]:
        assert all(cell[k] in grid[k] for k in grid)


def test_tuning_picks_the_lowest_training_rms() -> None:
    """With a two-setting grid the setting kept is the one with the lower training RMS, as its table says."""
    cfg = _config()
    task = _ahead._SeedTask(_ahead._protocol(cfg, SEED), 0, {"expert": cfg.cells()},
                            {"window": (20,), "max_ahead_mm": (0.05, math.inf)})
    from telesurg.experiments._prepare import PrepareTask, _split
    from telesurg.experiments._streams import streams_from_demo

    train = [streams_from_demo(d)["force"] for d in _split(PrepareTask(task.protocol, 0))[0][:2]]
    best, tables = _ahead._tune_slope(task, train, cfg.cells())
    rms = [row["rms"] for row in tables[0]]
    assert rms[0] != rms[1]
    assert best[0]["max_ahead_mm"] == (0.05, math.inf)[int(np.argmin(rms))]


def test_summary_pairs_each_predictor_with_hold_seed_by_seed(spied: dict[str, Any]) -> None:
    res: AheadResult = spied["result"]
    row = res.summary("expert")[0]
    assert row["delay_ms"] == 50.0
    for score in AHEAD_SCORES:
        assert set(row[f"{score}_vs_hold_N"]) == set(AHEAD_PREDICTORS) - {"hold"}
        a = res.scores["expert"][score][:, 0, :]
        for name, d in row[f"{score}_vs_hold_N"].items():
            j = AHEAD_PREDICTORS.index(name)
            assert d["mean"] == pytest.approx(float(np.mean(a[:, j] - a[:, 0])))
    json.dumps(res.to_dict())  # JSON-ready (no numpy scalars, no inf)


def test_lagged_windows_cover_the_delay_after_each_breakthrough() -> None:
    bts = (Breakthrough(100, 40.0, 5.0), Breakthrough(400, 30.0, 2.0))
    m = lagged_mask(1000, bts, half_width=10, lag=50)
    expected = np.zeros(1000, bool)
    expected[90:161] = True
    expected[390:461] = True
    np.testing.assert_array_equal(m, expected)
    np.testing.assert_array_equal(lagged_mask(1000, bts, 10, 0)[:200], np.r_[np.zeros(90), np.ones(21),
                                                                            np.zeros(89)].astype(bool))


def test_run_refuses_another_configuration() -> None:
    with pytest.raises(ConfigError, match="DelayConfig"):
        _ahead.run(object(), 0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="unknown predictor"):
        _ahead.ahead_predictor("magic", None)
