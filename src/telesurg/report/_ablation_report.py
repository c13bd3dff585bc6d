"""The report section of the ablations of PED (:mod:`telesurg.experiments._ablation`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from telesurg.experiments import REFERENCE, KSpread, TransmissionResult
from telesurg.experiments._ablation import ablation_rows, ablation_verdicts
from telesurg.report._html import Section, Table

__all__ = ["ablation_section", "adaptive_section", "closed_loop_table", "k_table"]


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


def k_table(spread: KSpread) -> Table:
    """The K that BIC chose for every mixture of the expert model, over data seeds and EM seeds."""
    rows = []
    for name, m in spread.over_data.items():
        r = spread.over_random_state[name]
        ne = m.n_effective
        rows.append([name, " ".join(map(str, m.ks)), f"{m.median:g} [{min(m.ks)}, {max(m.ks)}]",
                     f"{m.at_kmax}/{len(m.ks)}", " ".join(map(str, r.ks)), int(np.median(m.n_samples)),
                     f"{np.median(ne):.0f} [{min(ne):.0f}, {max(ne):.0f}]"])
    return Table(["mixture", f"K over {len(spread.data_seeds)} data seeds", "median [min, max]", "at kmax",
                  f"K over {len(spread.random_states)} EM seeds", "samples", "effective samples"], rows,
                 caption=f"kmax {spread.params.get('kmax')}, n_init {spread.params.get('n_init')}; "
                         f"{spread.n_demos} synthetic demonstrations per data seed, fitted on "
                         f"{spread.n_demos - 1}; effective samples as the BIC counts them "
                         "(docs/predictors.md).")


def ablation_section(result: TransmissionResult, out_dir: object = None, *, spread: KSpread | None = None) -> Section:
    """Tables of the force RMS of every ablation (overall, near breakthroughs, in gaps) per loss model and mode.

    ``out_dir`` is accepted for the CLI's section signature; the section has no figures.  With ``spread``
    (:func:`~telesurg.experiments.k_spread`), the expert model's K table too.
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
    if spread is not None:
        tables.append(k_table(spread))
    return Section("What the expert model adds: ablations of PED's force predictor", paragraphs=paras,
                   tables=tables)


def adaptive_section(result: TransmissionResult, out_dir: object = None) -> Section:
    """The adaptive receivers against the best fixed tuning for each loss model, per stream and operator."""
    from telesurg.experiments._adaptive import adaptive_rows

    cfg = result.config
    rows = adaptive_rows(result)
    worse = [r for r in rows if not r["not_worse"]]
    paras = [
        f"{100 * cfg.average_error:g}% error and {100 * cfg.average_loss:g}% loss in every loss model, "
        f"{result.n_seeds} seeds. Each bank member is tuned on the training streams of one loss model "
        "(bernoulli, ge20, ge50, ge200); the adaptive receiver renders the member whose loss model's mean gap is "
        "nearest the gaps it has seen (the running mean of completed gaps, or the current gap's age when longer). "
        "'Best fixed' is the member tuned for the cell's loss model (for a loss model outside the bank, the "
        "member with the lowest mean RMS, chosen after the fact: an oracle).",
        f"The adaptive receiver is worse than the best fixed tuning beyond the paired 95% CI in {len(worse)} of "
        f"{len(rows)} rows" + (": " + ", ".join(f"{r['operator']} {r['kind']} {r['base']} {r['loss_model']} "
                                                 f"{r['mode']}" for r in worse) + "." if worse else "."),
    ]
    body = [[r["operator"], r["kind"], r["loss_model"], r["mode"], r["base"], _ci(r["as_tuned"]), _ci(r["adaptive"]),
             f"{r['best_fixed']['name']}{' (oracle)' if r['best_fixed']['oracle'] else ''}", _ci(r["best_fixed"]),
             _diff(r["diff_vs_best_fixed"])] for r in rows]
    table = Table(["operator", "stream", "loss model", "mode", "method", "as Experiment 1 tunes it", "adaptive",
                   "best fixed", "its RMS", "adaptive − fixed"], body,
                  caption="RMS (mm for position, N for force), mean [95% CI] over seeds; the difference is paired.")
    return Section("A receiver that adapts to the loss it observes", paragraphs=paras, tables=[table])


def closed_loop_table(check: Any) -> Table | str:
    """The closed-loop check of the position stream beside its replay (a :class:`ClosedLoopCheck`).

    Returns the reason as text when the check was not available (e.g. a user's recording: no tissue to
    simulate).
    """
    if not check.available:
        return f"Closed-loop check of the position stream: not available ({check.reason})."
    rows = []
    for row in check.summary():
        for p in check.predictors:
            rows.append([row["loss_model"], row["mode"], f"{100 * row['error']:g}%", p, _ci(row["replay_rms_mm"][p]),
                         _ci(row["closed_loop_rms_mm"][p]),
                         _diff(row.get(f"replay_rms_mm_diff_vs_{REFERENCE}", {}).get(p)),
                         _diff(row.get(f"closed_loop_rms_mm_diff_vs_{REFERENCE}", {}).get(p))])
    return Table(["loss model", "mode", "error", "predictor", "replay RMS (mm)", "closed-loop RMS (mm)",
                  f"replay − {REFERENCE}", f"closed loop − {REFERENCE}"], rows,
                 caption=f"The position stream replayed (the slave's force from the recording) and in a closed "
                         f"loop (the slave's force from the simulated wall along its reconstructed path), "
                         f"{check.n_seeds} seeds, same channels and tuned parameters; mean [95% CI], differences "
                         "paired by seed.")
