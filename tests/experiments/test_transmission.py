"""Experiment 1 end to end on the smoke configuration: JSON contract, leakage, reproducibility."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from telesurg.data import read_csv, write_csv
from telesurg.errors import ConfigError
from telesurg.experiments import PREDICTORS, REFERENCE, TransmissionConfig, TransmissionResult, run_transmission
from telesurg.model import ExpertModel
from telesurg.sim import generate_demonstrations


def _walk_numbers(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _walk_numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _walk_numbers(v)
    elif isinstance(obj, float):
        yield obj


def _t_interval(x: np.ndarray) -> tuple[float, float, float]:
    """Mean and two-sided 95 % t interval, written out (the summaries' intervals are checked against it)."""
    from scipy.stats import t

    m = float(np.mean(x))
    half = float(t.ppf(0.975, x.size - 1)) * float(np.std(x, ddof=1)) / math.sqrt(x.size)
    return m, m - half, m + half


def test_smoke_result_has_the_design_json_shape(smoke_transmission: TransmissionResult) -> None:
    d = json.loads(json.dumps(smoke_transmission.to_dict(), allow_nan=False))
    cfg = TransmissionConfig.smoke()
    assert len(d["cells"]) == len(cfg.cells("expert"))
    for cell in d["cells"]:
        assert {"error", "loss", "mode", "loss_model"} <= set(cell)
        for key in ("position_rms_mm", "force_rms_N"):
            assert set(cell[key]) == set(PREDICTORS)
        for key in (f"position_diff_vs_{REFERENCE}_mm", f"force_diff_vs_{REFERENCE}_N"):
            assert set(cell[key]) == set(PREDICTORS) - {REFERENCE}
            assert cell[key]["ped"]["n"] == cfg.seeds
        bd = cell["breakthrough_delay_ms"]
        assert all(bd[p]["n"] >= 2 * cfg.seeds for p in PREDICTORS)  # two breakthroughs per insertion at least
        assert cell["realised"]["force"]["error"] == pytest.approx(cell["error"], abs=0.02)
    assert d["average_case"]["paper"] == {"position_improvement_vs_ekf": 0.588, "force_improvement_vs_ekf": 0.426}
    assert d["novice"]["cells"] and all(math.isfinite(x) for x in _walk_numbers(d["novice"]["cells"]))


@pytest.mark.parametrize("operator", ["expert", "novice"])
def test_summaries_are_the_statistics_of_the_raw_per_seed_scores(smoke_transmission: TransmissionResult,
                                                                operator: str) -> None:
    """Every mean, 95 % interval, paired difference, win count and delay in the saved table, recomputed
    here from the raw per-seed scores (t quantile from scipy, written out; not through the package)."""
    res = smoke_transmission
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    rows = d["cells"] if operator == "expert" else d["novice"]["cells"]
    preds = list(res.predictors)
    ref = preds.index(REFERENCE)
    for c, row in enumerate(rows):
        for kind, unit in (("position", "mm"), ("force", "N")):
            r = res.raw[operator][kind].rms[:, c, :]
            assert r.shape == (res.n_seeds, len(preds))
            for j, p in enumerate(preds):
                m, lo, hi = _t_interval(r[:, j])
                got = row[f"{kind}_rms_{unit}"][p]
                assert got["mean"] == pytest.approx(m, rel=1e-12)
                assert got["ci95"] == pytest.approx([lo, hi], rel=1e-9)
                if j == ref:
                    continue
                diff = row[f"{kind}_diff_vs_{REFERENCE}_{unit}"][p]
                dm, dlo, dhi = _t_interval(r[:, j] - r[:, ref])
                assert diff["mean"] == pytest.approx(dm, rel=1e-9, abs=1e-12 * abs(r[:, j]).max())
                assert diff["ci95"] == pytest.approx([dlo, dhi], rel=1e-9, abs=1e-12 * abs(r[:, j]).max())
                assert diff["wins"] == int(np.sum(r[:, j] < r[:, ref]))
                assert diff["relative"] == pytest.approx(1.0 - r[:, j].mean() / r[:, ref].mean(), rel=1e-12)
        scores = res.raw[operator]["force"]
        ms = scores.period_s * 1e3
        for j, p in enumerate(preds):
            delays = np.concatenate([x[c, j] for x in scores.delay_samples])
            assert row["breakthrough_delay_ms"][p]["median"] == pytest.approx(float(np.median(delays)) * ms)
            assert row["breakthrough_delay_ms"][p]["n"] == delays.size


def test_average_case_improvements_are_computed_from_the_raw_scores(smoke_transmission: TransmissionResult) -> None:
    """``1 - mean(PED) / mean(other)`` over seeds at the 12 % x 10 % Bernoulli cell, from the raw scores."""
    res = smoke_transmission
    ac = res.to_dict(raw=False)["average_case"]
    cfg = res.config
    [(c, cell)] = res.find("expert", error=cfg.average_error, loss=cfg.average_loss, mode=cfg.headline_mode,
                           loss_model="bernoulli")
    assert (ac["error"], ac["loss"], ac["mode"]) == (cell.error, cell.loss, cell.mode)
    j_ped = res.predictors.index("ped")
    for kind in ("position", "force"):
        r = res.raw["expert"][kind].rms[:, c, :]
        for other in ("ekf", REFERENCE):
            j = res.predictors.index(other)
            assert ac[f"{kind}_improvement_vs_{other}"] == pytest.approx(1.0 - r[:, j_ped].mean() / r[:, j].mean(),
                                                                        rel=1e-12), (kind, other)
        per_seed = 1.0 - r[:, j_ped] / r[:, res.predictors.index("ekf")]
        got = ac["by_mode"][cfg.headline_mode][f"{kind}_improvement_per_seed_vs_ekf"]
        assert got["mean"] == pytest.approx(per_seed.mean(), rel=1e-12) and got["min"] == per_seed.min()


def test_smoke_findings_are_physical(smoke_transmission: TransmissionResult) -> None:
    d = smoke_transmission.to_dict(raw=False)
    cell = d["cells"][0]
    assert (cell["mode"], cell["loss_model"]) == ("bitflip", "bernoulli")
    # PED accepts true breakthroughs at once (one sample); the gated filter needs its confirmation window
    assert cell["breakthrough_delay_ms"]["ped"]["median"] == 1.0
    assert cell["breakthrough_delay_ms"][REFERENCE]["median"] > 1.0


def test_leakage_guard(smoke_transmission: TransmissionResult) -> None:
    seen_streamed = set()
    for seed in smoke_transmission.leakage:
        assert seed["checked"]
        assert seed["model_trained_on"] == seed["train_ids"]
        for op, s in seed["streamed"].items():
            assert s["id"] not in seed["model_trained_on"], op
            assert s["fingerprint"] not in seed["train_fingerprints"], op
            seen_streamed.add(s["id"])
    assert len(seen_streamed) == 2 * smoke_transmission.n_seeds  # fresh expert and novice demos every seed


def test_round_trip_of_a_saved_result(smoke_transmission: TransmissionResult) -> None:
    saved = json.loads(json.dumps(smoke_transmission.to_dict(), allow_nan=False))
    again = TransmissionResult.from_dict(saved)
    assert again.to_dict(raw=False) == {**smoke_transmission.to_dict(raw=False)}
    np.testing.assert_array_equal(again.raw["expert"]["force"].rms, smoke_transmission.raw["expert"]["force"].rms)


def test_tuned_values_are_reported(smoke_transmission: TransmissionResult) -> None:
    tuned = smoke_transmission.to_dict(raw=False)["tuned"]
    for kind in ("position", "force"):
        gated = tuned[kind]["bitflip"][REFERENCE]
        assert len(gated["per_seed"]) == smoke_transmission.n_seeds
        assert {"q", "r", "gate"} <= set(gated["most_common"])
        assert all(s is not None and s > 0 for s in gated["rms_per_seed"])  # really tuned, on a grid


@pytest.fixture(scope="module")
def user_csv(tmp_path_factory: pytest.TempPathFactory):
    p = tmp_path_factory.mktemp("user") / "demos.csv"
    write_csv(generate_demonstrations(3, np.random.default_rng(8)), p)
    return read_csv(p)


def test_user_demos_are_held_out_in_turn(user_csv) -> None:
    cfg = TransmissionConfig(errors=(0.12,), losses=(0.10,), modes=("noise",), loss_models=("bernoulli",),
                             include_clean=False, novice_errors=(), operators=("expert",), seeds=5, n_demos=4,
                             kmax=3, tuning="smoke", headline_mode="noise")
    res = run_transmission(cfg, 0, demos=user_csv)
    assert res.n_seeds == 3  # one seed per demonstration
    assert [s["streamed"]["expert"]["id"] for s in res.leakage] == user_csv.ids
    for s in res.leakage:
        assert s["streamed"]["expert"]["id"] not in s["model_trained_on"] and len(s["train_ids"]) == 2


def test_a_model_fitted_on_the_streamed_file_is_refused(user_csv) -> None:
    model = ExpertModel(kmax=3).fit(user_csv)
    with pytest.raises(ConfigError, match="leave-one-out"):
        run_transmission(TransmissionConfig.smoke(), 0, demos=user_csv, model=model)
