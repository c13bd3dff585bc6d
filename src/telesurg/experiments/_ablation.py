"""What PED's parts add: Experiment 1's force stream with the ablations of PED (issue 12, ``docs/experiments.md``).

The same channels, seeds, models and tuning protocol as :func:`~telesurg.experiments.run_transmission`
(the ablation is a :class:`~telesurg.experiments.TransmissionConfig` whose predictors are
:data:`~telesurg.experiments._predictors.ABLATIONS` on the force stream), at the average-case error and loss
in every loss model.  Each predictor is tuned on the training streams with the gated filter's budget.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from telesurg.experiments._predictors import ABLATIONS, REFERENCE
from telesurg.experiments._transmission import TransmissionConfig, TransmissionResult

__all__ = ["ABLATION_LABELS", "ablation_config", "ablation_rows", "ablation_verdicts"]

#: What each ablation is, for tables.
ABLATION_LABELS: dict[str, str] = {
    "ekf_gated": "(a) gated EKF",
    "ekf_gated_bt": "(b) gated EKF + PED's breakthrough rule (no GMR)",
    "depth_gated": "(c) gated EKF on a spline of force on depth (no GMM)",
    "ped_nodepth": "(d) PED without the master's depth",
    "ped": "(e) PED",
}

#: The scores of the table: summary key and the row's key for it.
_SCORES = (("force_rms_N", "overall"), ("force_puncture_rms_N", "breakthroughs"), ("force_gap_rms_N", "gaps"))


def ablation_config(base: TransmissionConfig | None = None) -> TransmissionConfig:
    """``base``'s channels at its average-case error and loss, every loss model and mode, with the ablations.

    Parameters
    ----------
    base : TransmissionConfig, optional
        Default :class:`TransmissionConfig()` (Experiment 1's full protocol).

    Returns
    -------
    TransmissionConfig
        Force stream only, predictors :data:`ABLATIONS`; the seeds, models,
        tuning grids and channel streams are ``base``'s.
    """
    base = TransmissionConfig() if base is None else base
    novice = tuple(e for e in base.novice_errors if e in (0.0, base.average_error))
    return replace(base, errors=(base.average_error,), losses=(base.average_loss,), predictors=ABLATIONS,
                   streams=("force",), novice_errors=novice)


def ablation_rows(result: TransmissionResult, operator: str = "expert") -> list[dict[str, Any]]:
    """One row per (cell, predictor): the force RMS overall, near breakthroughs and in gaps, mean and 95 % CI.

    Returns
    -------
    list of dict
        ``{"loss_model", "mode", "predictor", "label", "<score>": {"mean", "ci95"},
        "<score>_diff_vs_ekf_gated": {...}}`` for the scores ``overall``,
        ``breakthroughs`` and ``gaps``.
    """
    rows = []
    for cell in result.summary(operator):
        for p in result.predictors:
            row: dict[str, Any] = {"loss_model": cell["loss_model"], "mode": cell["mode"], "predictor": p,
                                   "label": ABLATION_LABELS.get(p, p)}
            for key, short in _SCORES:
                if key not in cell:
                    continue
                row[short] = cell[key][p]
                diff_key = key.replace("_rms_N", f"_diff_vs_{REFERENCE}_N")
                if p != REFERENCE and diff_key in cell:
                    row[f"{short}_diff_vs_{REFERENCE}"] = cell[diff_key][p]
            rows.append(row)
    return rows


def ablation_verdicts(result: TransmissionResult, operator: str = "expert") -> dict[str, Any]:
    """What PED adds beyond (b) and (c): per loss model and mode, PED's paired difference against each.

    Returns
    -------
    dict
        ``{"ped_vs_ekf_gated_bt": [...], "ped_vs_depth_gated": [...]}``, one
        entry per cell with the mean difference (N; negative: PED lower), its
        95 % CI and whether the CI excludes 0; and ``"sentence"``, the
        summary in words.
    """
    import numpy as np

    from telesurg.experiments._stats import paired_difference

    preds = list(result.predictors)
    scores = result.raw[operator]["force"].rms
    out: dict[str, Any] = {}
    words = []
    for other in ("ekf_gated_bt", "depth_gated"):
        if other not in preds or "ped" not in preds:
            continue
        entries: list[dict[str, Any]] = []
        for c, cell in enumerate(result.cells(operator)):
            a, b = scores[:, c, preds.index("ped")], scores[:, c, preds.index(other)]
            keep = np.isfinite(a) & np.isfinite(b)
            pd = paired_difference(a[keep], b[keep])
            d = pd.to_dict()
            entries.append({"loss_model": cell.loss_model, "mode": cell.mode, "diff_N": d["mean"],
                            "ci95": pd.diff.to_dict()["ci95"], "ped_lower": bool(pd.diff.hi < 0.0),
                            "ped_higher": bool(pd.diff.lo > 0.0)})
        out[f"ped_vs_{other}"] = entries
        n = len(entries)
        lower = sum(bool(e["ped_lower"]) for e in entries)
        higher = sum(bool(e["ped_higher"]) for e in entries)
        words.append(f"against {ABLATION_LABELS[other]} PED is lower in {lower} of {n} cells and higher in "
                     f"{higher} (95 % paired CI excluding 0)")
    out["sentence"] = "; ".join(words) + "." if words else ""
    return out
