"""The ablation and adaptive-receiver sweeps at smoke size: the same channels as Experiment 1, and their tables."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.errors import ConfigError
from telesurg.experiments import (
    ABLATIONS,
    TransmissionConfig,
    ablation_config,
    ablation_rows,
    ablation_verdicts,
    adaptive_config,
    adaptive_rows,
    paired_difference,
    run_transmission,
)
from telesurg.experiments._predictors import ADAPTIVE_LOSS_MODELS


@pytest.fixture(scope="module")
def ablation():
    return run_transmission(ablation_config(TransmissionConfig.smoke()), 3)


@pytest.fixture(scope="module")
def adaptive():
    return run_transmission(adaptive_config(TransmissionConfig.smoke()), 3)


def test_ablation_scores_the_same_streams_as_experiment_1(ablation) -> None:
    """Same seeds, models, tuning and channel draws: the gated EKF and PED score exactly as in Experiment 1."""
    base = run_transmission(TransmissionConfig.smoke(), 3)
    raw = base.raw["expert"]["force"].rms
    for name in ("ekf_gated", "ped"):
        np.testing.assert_array_equal(ablation.raw["expert"]["force"].rms[:, :, ablation.predictors.index(name)],
                                      raw[:, :, base.predictors.index(name)])


def test_breakthrough_rule_renders_more_breakthroughs_at_once_than_the_gated_filter(ablation) -> None:
    """(b) differs from (a) by PED's breakthrough rule: its first-sample share of breakthroughs is higher."""
    cells = ablation.summary("expert")
    first = {p: np.mean([c["breakthrough_delay_ms"][p]["first_sample"] for c in cells]) for p in ABLATIONS}
    assert first["ekf_gated_bt"] > first["ekf_gated"] + 0.25
    assert first["ped"] > first["ekf_gated"] + 0.25


def test_ablation_tables_come_from_the_raw_scores(ablation) -> None:
    rows = ablation_rows(ablation)
    assert len(rows) == len(ablation.cells("expert")) * len(ABLATIONS)
    raw = ablation.raw["expert"]["force"]
    for r in rows:
        c = next(i for i, cell in enumerate(ablation.cells("expert"))
                 if (cell.loss_model, cell.mode) == (r["loss_model"], r["mode"]))
        j = ablation.predictors.index(r["predictor"])
        assert r["overall"]["mean"] == pytest.approx(float(np.mean(raw.rms[:, c, j])))
        assert r["gaps"]["mean"] == pytest.approx(float(np.nanmean(raw.gap_rms[:, c, j])))
    verdicts = ablation_verdicts(ablation)
    for entry in verdicts["ped_vs_ekf_gated_bt"]:
        c = next(i for i, cell in enumerate(ablation.cells("expert"))
                 if (cell.loss_model, cell.mode) == (entry["loss_model"], entry["mode"]))
        d = paired_difference(raw.rms[:, c, ablation.predictors.index("ped")],
                              raw.rms[:, c, ablation.predictors.index("ekf_gated_bt")])
        assert entry["diff_N"] == pytest.approx(d.diff.mean)
        assert entry["ped_lower"] == bool(d.diff.hi < 0)


def test_adaptive_bank_against_its_members(adaptive) -> None:
    preds = list(adaptive.predictors)
    rows = adaptive_rows(adaptive)
    assert {r["base"] for r in rows} == {"ekf_gated", "ped"}
    for r in rows:
        raw = adaptive.raw[r["operator"]][r["kind"]].rms
        c = next(i for i, cell in enumerate(adaptive.cells(r["operator"]))
                 if (cell.loss_model, cell.mode) == (r["loss_model"], r["mode"]))
        a = raw[:, c, preds.index(f"{r['base']}_adaptive")]
        f = raw[:, c, preds.index(r["best_fixed"]["name"])]
        assert r["diff_vs_best_fixed"]["mean"] == pytest.approx(float(np.mean(a - f)), abs=1e-15)
        if r["loss_model"] in ADAPTIVE_LOSS_MODELS:
            assert r["best_fixed"]["name"] == f"{r['base']}@{r['loss_model']}"


def test_adaptive_in_bernoulli_loss_is_its_bernoulli_member(adaptive) -> None:
    """Bernoulli gaps are nearest the Bernoulli member's: the bank renders it throughout."""
    preds = list(adaptive.predictors)
    for op, by_kind in adaptive.raw.items():
        for c, cell in enumerate(adaptive.cells(op)):
            if cell.loss_model != "bernoulli":
                continue
            for raw in by_kind.values():
                for base in ("ekf_gated", "ped"):
                    np.testing.assert_array_equal(raw.rms[:, c, preds.index(f"{base}_adaptive")],
                                                  raw.rms[:, c, preds.index(f"{base}@bernoulli")])


def test_force_only_ablations_refuse_the_position_stream() -> None:
    with pytest.raises(ConfigError, match="force stream only"):
        TransmissionConfig.smoke().__class__(**{**TransmissionConfig.smoke().to_dict(),
                                                "predictors": list(ABLATIONS)})
