"""The report section of the ablations of PED (:mod:`telesurg.experiments._ablation`)."""

from __future__ import annotations

from typing import Any

from telesurg.experiments import REFERENCE, TransmissionResult
from telesurg.experiments._ablation import ablation_rows, ablation_verdicts
from telesurg.report._html import Section, Table

__all__ = ["ablation_section"]


def _ci(d: dict[str, Any] | None) -> str:
    if not d or d.get("mean") is None:
        return "–"
    lo, hi = d["ci95"]
    return f"{d['mean']:.3f} [{lo:.3f}, {hi:.3f}]" if lo is not None else f"{d['mean']:.3f}"


def _diff(d: dict[str, Any] | None) -> str:
    if not d or d.get("mean") is None:
        return ""
    lo, hi = d["ci95"]
    return f"{d['mean']:+.3f} [{lo:+.3f}, {hi:+.3f}]" if lo is not None else f"{d['mean']:+.3f}"


def ablation_section(result: TransmissionResult, out_dir: object = None) -> Section:
    """Tables of the force RMS of every ablation (overall, near breakthroughs, in gaps) per loss model and mode.

    ``out_dir`` is accepted for the CLI's section signature; the section has no figures.
    """
    cfg = result.config
    paras = [
        f"Experiment 1's force stream at {100 * cfg.average_error:g}% error and {100 * cfg.average_loss:g}% loss "
        f"in every loss model, {result.n_seeds} seeds, each method tuned on the training streams "
        f"({cfg.tuning} grids; PED's constants coordinate-wise within the gated filter's budget). The ablations: "
        "(b) keeps PED's breakthrough rule (the training breakthroughs' boxes) and drops its mixtures; (c) knows the "
        "depth through a smoothing spline of force on depth and no mixture; (d) is PED without the depth.",
    ]
    tables = []
    for op in result.raw:
        rows = ablation_rows(result, op)
        verdict = ablation_verdicts(result, op)
        if verdict["sentence"]:
            paras.append(f"{op}: {verdict['sentence']}")
        body = [[r["loss_model"], r["mode"], r["label"], _ci(r.get("overall")),
                 _diff(r.get(f"overall_diff_vs_{REFERENCE}")), _ci(r.get("breakthroughs")), _ci(r.get("gaps"))]
                for r in rows]
        tables.append(Table(["loss model", "mode", "method", "force RMS (N)", f"− {REFERENCE} (N)",
                             f"±{1e3 * cfg.puncture_window_s:g} ms of breakthroughs (N)", "in gaps (N)"], body,
                            caption=f"{op} trajectories: mean [95% CI] over seeds; the difference is paired, per "
                                    "seed, against the gated EKF."))
    return Section("What the expert model adds: ablations of PED's force predictor", paragraphs=paras,
                   tables=tables)
