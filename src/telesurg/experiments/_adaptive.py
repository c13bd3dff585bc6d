"""The receivers that adapt to the loss they observe, against the best fixed tuning for each loss model (issue 12).

A :class:`~telesurg.experiments.TransmissionConfig` at the average-case error and loss in every loss model,
both streams and both operators, whose predictors are Experiment 1's (as it tunes them), the gated EKF's and PED's
adaptive banks (:class:`~telesurg.predict.GapAdaptivePredictor`) and every bank member alone
(``<name>@<loss model>``, tuned in that loss model's training channel).  The members are tuned once, on
training streams only; the bank's choice among them has nothing to tune.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from telesurg.experiments._predictors import ADAPTIVE, ADAPTIVE_LOSS_MODELS, PREDICTORS
from telesurg.experiments._stats import mean_ci, paired_difference
from telesurg.experiments._streams import STREAM_UNITS
from telesurg.experiments._transmission import TransmissionConfig, TransmissionResult

__all__ = ["adaptive_config", "adaptive_rows"]


def adaptive_config(base: TransmissionConfig | None = None) -> TransmissionConfig:
    """``base``'s channels at its average-case error and loss, every loss model, with the adaptive receivers.

    Parameters
    ----------
    base : TransmissionConfig, optional
        Default :class:`TransmissionConfig()`; its seeds, models, tuning and
        channel streams are kept.
    """
    base = TransmissionConfig() if base is None else base
    novice = tuple(e for e in base.novice_errors if e in (0.0, base.average_error))
    return replace(base, errors=(base.average_error,), losses=(base.average_loss,),
                   predictors=(*PREDICTORS, *ADAPTIVE), novice_errors=novice)


def _best_fixed(scores: np.ndarray, preds: list[str], base: str, loss_model: str) -> tuple[str, bool]:
    """The fixed member to compare with: the one tuned for ``loss_model``, else the lowest mean (an oracle)."""
    if loss_model in ADAPTIVE_LOSS_MODELS:
        return f"{base}@{loss_model}", False
    names = [f"{base}@{lm}" for lm in ADAPTIVE_LOSS_MODELS]
    with np.errstate(over="ignore", invalid="ignore"):
        means = [float(np.mean(scores[:, preds.index(n)])) for n in names]
    return names[int(np.nanargmin(means))], True


def adaptive_rows(result: TransmissionResult) -> list[dict[str, Any]]:
    """One row per (operator, stream, loss model, mode, method): the adaptive bank against the best fixed tuning.

    Returns
    -------
    list of dict
        ``operator, kind, loss_model, mode, base`` (``ekf_gated`` or ``ped``),
        ``adaptive`` (mean and 95 % CI of its RMS), ``as_tuned`` (the method as
        Experiment 1 tunes it), ``best_fixed`` (the name and mean of the member
        tuned for this loss model; for a loss model outside the bank the
        member with the lowest mean, marked ``oracle``), ``diff_vs_best_fixed``
        (paired, adaptive minus fixed), ``not_worse`` (its CI's lower end <= 0).
    """
    preds = list(result.predictors)
    rows = []
    for op, by_kind in result.raw.items():
        cells = result.cells(op)
        for kind, raw in by_kind.items():
            u = STREAM_UNITS[kind]
            for c, cell in enumerate(cells):
                r = raw.rms[:, c, :]
                for base in ("ekf_gated", "ped"):
                    fixed, oracle = _best_fixed(r, preds, base, cell.loss_model)
                    a, f = r[:, preds.index(f"{base}_adaptive")], r[:, preds.index(fixed)]
                    keep = np.isfinite(a) & np.isfinite(f)
                    pd = paired_difference(a[keep], f[keep])
                    d = pd.to_dict()
                    rows.append({
                        "operator": op, "kind": kind, "unit": u, "loss_model": cell.loss_model, "mode": cell.mode,
                        "base": base, "adaptive": mean_ci(a[keep]).to_dict(),
                        "as_tuned": mean_ci(r[:, preds.index(base)][np.isfinite(r[:, preds.index(base)])]).to_dict(),
                        "best_fixed": {"name": fixed, "oracle": oracle, **mean_ci(f[keep]).to_dict()},
                        "diff_vs_best_fixed": d,
                        "not_worse": not pd.diff.lo > 0.0,  # NaN bounds (one seed): not shown worse
                    })
    return rows
