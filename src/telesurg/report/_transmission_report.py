"""Figures and report sections of the transmission (Fig. 7) and delay experiments, drawn from a result as is."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from telesurg.experiments import (
    PAPER_AVERAGE_CASE,
    REFERENCE,
    STREAM_UNITS,
    DelayResult,
    TransmissionResult,
    mean_ci,
)
from telesurg.report._figures import save_figure
from telesurg.report._html import Section, Table

__all__ = ["delay_figures", "delay_section", "figure_fig7", "figure_loss_models", "transmission_figures",
           "transmission_section"]

_LABEL = {"hold": "hold", "linear": "linear", "ekf": "EKF (paper-style)", "ekf_ca": "EKF CA",
          "ekf_gated": "gated EKF", "ped": "PED"}


def _fmt(x: float | None, digits: int = 3) -> str:
    if x is None or not math.isfinite(x):
        return "–"
    if x != 0 and (abs(x) >= 1e4 or abs(x) < 1e-3):
        return f"{x:.2e}"
    return f"{x:.{digits}g}"


def _pct(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:.1f}%"


def _ci(d: dict[str, Any]) -> str:
    lo, hi = d.get("ci95", [None, None])
    return f"{_fmt(d.get('mean'))} [{_fmt(lo)}, {_fmt(hi)}]"


def _rel(base: Path, p: Path) -> str:
    return str(p.relative_to(base)) if p.is_relative_to(base) else str(p)


def _bars(ax: Any, groups: Sequence[str], series: Sequence[str], means: np.ndarray, lo: np.ndarray,
          hi: np.ndarray, log: bool) -> None:
    """Grouped bars: ``means[g, s]`` with CI whiskers (clipped to the axis in log scale)."""
    n_s = len(series)
    width = 0.8 / max(n_s, 1)
    x = np.arange(len(groups))
    for s, name in enumerate(series):
        m = means[:, s]
        low = np.where(np.isfinite(lo[:, s]), lo[:, s], m)
        high = np.where(np.isfinite(hi[:, s]), hi[:, s], m)
        if log:
            low = np.maximum(low, m * 0.5)
        err = np.vstack([np.maximum(m - low, 0.0), np.maximum(high - m, 0.0)])
        ax.bar(x + (s - (n_s - 1) / 2) * width, m, width, yerr=err, capsize=2, label=name, error_kw={"lw": 0.8})
    ax.set_xticks(x, groups)
    if log:
        ax.set_yscale("log")
    ax.grid(axis="y", alpha=0.3)


def _needs_log(values: np.ndarray) -> bool:
    v = values[np.isfinite(values) & (values > 0)]
    return bool(v.size and v.max() / v.min() > 100.0)


def figure_fig7(result: TransmissionResult, kind: str, mode: str, operator: str = "expert",
                loss_model: str = "bernoulli", predictors: Sequence[str] = ("ekf", "ped", REFERENCE)) -> Figure:
    """Fig. 7 equivalent: RMS error against transmission error, bars by loss, one panel per predictor.

    ``predictors`` are the panels (those the result has).  The panels share the y axis, logarithmic when the
    values span more than two decades (the paper-style EKF renders corrupted values).
    """
    preds = [p for p in predictors if p in result.predictors]
    cells = result.find(operator, mode=mode, loss_model=loss_model)
    errors = sorted({c.error for _, c in cells})
    losses = sorted({c.loss for _, c in cells})
    raw = result.raw[operator][kind]
    means = np.full((len(preds), len(errors), len(losses)), np.nan)
    lo, hi = means.copy(), means.copy()
    for c, cell in cells:
        i, j = errors.index(cell.error), losses.index(cell.loss)
        for k, p in enumerate(preds):
            r = mean_ci(raw.rms[:, c, result.predictors.index(p)])
            means[k, i, j], lo[k, i, j], hi[k, i, j] = r.mean, r.lo, r.hi
    log = _needs_log(means)
    fig = Figure(figsize=(4.2 * len(preds), 3.6))
    axes = fig.subplots(1, len(preds), sharey=True, squeeze=False)[0]
    for k, (ax, p) in enumerate(zip(axes, preds, strict=True)):
        _bars(ax, [f"{100 * e:g}%" for e in errors], [f"{100 * x:g}% loss" for x in losses], means[k], lo[k], hi[k],
              log)
        ax.set_title(_LABEL.get(p, p))
        ax.set_xlabel("transmission error")
        if k == 0:
            ax.set_ylabel(f"RMS {kind} error ({STREAM_UNITS[kind]})")
    axes[-1].legend(fontsize=7)
    fig.suptitle(f"{kind} stream, {mode} errors, {loss_model} loss, {operator} trajectories "
                 f"({result.n_seeds} seeds, mean ± 95% CI)", fontsize=9)
    return fig


def figure_loss_models(result: TransmissionResult, kind: str, operator: str = "expert",
                       predictors: Sequence[str] = (REFERENCE, "ped")) -> Figure:
    """RMS at the average error (and without corruption) and average loss, by loss model: gated EKF vs PED."""
    cfg = result.config
    preds = [p for p in predictors if p in result.predictors]
    modes = list(cfg.modes) + (["none"] if cfg.include_clean else [])
    raw = result.raw[operator][kind]
    fig = Figure(figsize=(4.6 * len(modes), 3.6))
    axes = fig.subplots(1, len(modes), sharey=True, squeeze=False)[0]
    for ax, mode in zip(axes, modes, strict=True):
        err = 0.0 if mode == "none" else cfg.average_error
        means = np.full((len(cfg.loss_models), len(preds)), np.nan)
        lo, hi = means.copy(), means.copy()
        for g, lm in enumerate(cfg.loss_models):
            hit = result.find(operator, error=err, loss=cfg.average_loss, mode=mode, loss_model=lm)
            if not hit:
                continue
            c = hit[0][0]
            for s, p in enumerate(preds):
                r = mean_ci(raw.rms[:, c, result.predictors.index(p)])
                means[g, s], lo[g, s], hi[g, s] = r.mean, r.lo, r.hi
        _bars(ax, list(cfg.loss_models), [_LABEL.get(p, p) for p in preds], means, lo, hi, False)
        ax.set_title(f"{mode} errors at {100 * err:g}%" if mode != "none" else "no corruption", fontsize=9)
        ax.tick_params(axis="x", labelsize=8)
    axes[0].set_ylabel(f"RMS {kind} error ({STREAM_UNITS[kind]})")
    axes[-1].legend(fontsize=7)
    fig.suptitle(f"{kind} stream by loss model at {100 * cfg.average_loss:g}% loss, {operator} trajectories",
                 fontsize=9)
    return fig


def transmission_figures(result: TransmissionResult, out_dir: str | Path) -> dict[str, Path]:
    """Write every figure of the transmission experiment as PNGs into ``out_dir``: figure name -> path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    kinds = [k for k in ("position", "force") if k in result.raw.get("expert", {})]
    for kind in kinds:
        for mode in result.config.modes:
            if result.find("expert", mode=mode, loss_model="bernoulli"):
                paths[f"fig7_{kind}_{mode}"] = save_figure(figure_fig7(result, kind, mode),
                                                           out / f"fig7_{kind}_{mode}.png")
        if result.find("expert", error=result.config.average_error, loss=result.config.average_loss):
            paths[f"loss_models_{kind}"] = save_figure(figure_loss_models(result, kind),
                                                       out / f"loss_models_{kind}.png")
    return paths


def delay_figures(result: DelayResult, out_dir: str | Path) -> dict[str, Path]:
    """Write the delay figure (RMS against one-way delay, a panel per stream) into ``out_dir``: ``{"delay": path}``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    raw = result.raw["expert"]
    delays = list(result.config.delays_ms)
    fig = Figure(figsize=(5.0 * len(raw), 3.6))
    axes = fig.subplots(1, len(raw), squeeze=False)[0]
    for ax, (kind, scores) in zip(axes, raw.items(), strict=True):
        for j, p in enumerate(result.predictors):
            m = np.array([mean_ci(scores.rms[:, c, j]).mean for c in range(len(delays))])
            ax.plot(delays, m, marker="o", ms=3, label=_LABEL.get(p, p))
        ax.set_xlabel("one-way delay (ms)")
        ax.set_ylabel(f"RMS {kind} error vs current truth ({STREAM_UNITS[kind]})")
        ax.set_title(f"{kind} stream", fontsize=9)
        if _needs_log(scores.rms):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[-1].legend(fontsize=7)
    fig.suptitle(f"delay with {100 * result.config.jitter:g}% jitter at {100 * result.config.loss:g}% loss "
                 f"({result.n_seeds} seeds)", fontsize=9)
    return {"delay": save_figure(fig, out / "delay_sweep.png")}


def _headline_rows(cells: list[dict[str, Any]], kinds: Sequence[str], err: float, loss: float,
                   preds: Sequence[str]) -> list[list[str]]:
    rows = []
    for c in cells:
        if c["loss"] != loss or c["error"] not in (err, 0.0):
            continue
        row = [c["loss_model"], c["mode"], f"{100 * c['error']:g}%"]
        for kind in kinds:
            u = STREAM_UNITS[kind]
            for p in preds:
                row.append(_ci(c[f"{kind}_rms_{u}"][p]))
            d = c[f"{kind}_diff_vs_{REFERENCE}_{u}"].get("ped")
            row.append("–" if d is None else f"{_ci(d)} ({_pct(d['relative'])}, {d['wins']}/{d['n']})")
        rows.append(row)
    return rows


def _verdicts(cells: list[dict[str, Any]], kind: str) -> tuple[list[str], list[str]]:
    """Cells where PED is better / worse than the gated EKF beyond the paired CI."""
    u = STREAM_UNITS[kind]
    better, worse = [], []
    for c in cells:
        d = c.get(f"{kind}_diff_vs_{REFERENCE}_{u}", {}).get("ped")
        if not d or d["ci95"][0] is None:
            continue
        label = f"{c['loss_model']}/{c['mode']}/{100 * c['error']:g}%/{100 * c['loss']:g}%"
        if d["ci95"][1] < 0:
            better.append(label)
        elif d["ci95"][0] > 0:
            worse.append(label)
    return better, worse


def _claims(d: dict[str, Any], cfg: Any) -> Table:
    """The issue's claims, checked cell by cell (expert trajectories)."""
    cells = d["cells"]
    rows: list[list[str]] = []
    ac = d.get("average_case") or {}
    for kind, paper in PAPER_AVERAGE_CASE.items():
        v = ac.get(f"{kind}_improvement_vs_ekf")
        rows.append([f"average case: PED ≥ {100 * paper:.1f}% better than the paper-style EKF ({kind}, "
                     f"{ac.get('mode', '?')})", _pct(v), "yes" if v is not None and v >= paper else "no"])

    def diff(c: dict[str, Any], kind: str) -> dict[str, Any]:
        return c[f"{kind}_diff_vs_{REFERENCE}_{STREAM_UNITS[kind]}"]["ped"]

    at12 = [c for c in cells if c["error"] == cfg.average_error]
    if at12 and "force_rms_N" in at12[0]:
        ok = [c for c in at12 if (diff(c, "force")["relative"] or 0) >= 0.30
              and diff(c, "force")["ci95"][1] is not None and diff(c, "force")["ci95"][1] < 0]
        worst = min(at12, key=lambda c: diff(c, "force")["relative"] or -math.inf)
        rows.append([f"force: ≥ 30% lower RMS than the gated EKF, paired CI excluding 0, every loss model at "
                     f"{100 * cfg.average_error:g}% error (all losses, both modes)", f"{len(ok)}/{len(at12)} cells",
                     f"worst: {worst['loss_model']}/{worst['mode']}/{100 * worst['loss']:g}% loss, "
                     f"{_pct(diff(worst, 'force')['relative'])}"])
        clean = [c for c in cells if c["error"] == 0.0 and c["loss_model"] not in ("bernoulli", "ge20")]
        if clean:
            ok = [c for c in clean if diff(c, "force")["ci95"][1] is not None and diff(c, "force")["ci95"][1] < 0]
            rows.append(["force without corruption, bursts ≥ 50 ms and outage: lower RMS than the gated EKF "
                         "(CI excluding 0)", f"{len(ok)}/{len(clean)} cells", ""])
        med = [(c["breakthrough_delay_ms"]["ped"]["median"], c["breakthrough_delay_ms"][REFERENCE]["median"])
               for c in at12]
        one = sum(1 for p, _ in med if p is not None and p <= 1.0 + 1e-9)
        more = sum(1 for p, g in med if g is None or (p is not None and g > p))
        rows.append(["breakthrough rendering delay: PED median one sample, the gated EKF more",
                     f"PED 1 sample in {one}/{len(med)}; gated slower in {more}/{len(med)}", ""])
        fd = [c["false_drops_per_stream"]["ped"]["mean"] for c in at12]
        rows.append(["false drops per stream (PED), counted", f"{_fmt(min(fd))}–{_fmt(max(fd))}",
                     f"gated EKF: {_fmt(min(c['false_drops_per_stream'][REFERENCE]['mean'] for c in at12))}–"
                     f"{_fmt(max(c['false_drops_per_stream'][REFERENCE]['mean'] for c in at12))}"])
    if cells and "position_rms_mm" in cells[0]:
        worse = [c for c in cells if diff(c, "position")["ci95"][0] is not None and diff(c, "position")["ci95"][0] > 0]
        better = [c for c in cells if diff(c, "position")["ci95"][1] is not None and diff(c, "position")["ci95"][1] < 0]
        rows.append(["position: PED no worse than the gated EKF beyond the paired CI",
                     f"worse in {len(worse)}/{len(cells)} cells, better in {len(better)}",
                     ", ".join(f"{c['loss_model']}/{c['mode']}/{100 * c['error']:g}%/{100 * c['loss']:g}%"
                               for c in worse[:12])])
    return Table(["claim (issue 3)", "result", "note"], rows,
                 caption="The issue's claims checked on the expert trajectories, cell by cell.")


def _intro(result: TransmissionResult) -> list[str]:
    """The section's first paragraphs: what was run, and the leakage check."""
    cfg = result.config
    leak = result.leakage
    n_checked = sum(1 for x in leak if x.get("checked"))
    return [
        f"Experiment 1 (paper section 3.1, Fig. 7): the position (master → slave) and force (slave → master) "
        f"streams of a held-out expert insertion, reconstructed by {', '.join(result.predictors)} through "
        f"{len(result.cells('expert'))} impaired channels, {result.n_seeds} seeds. Each seed draws fresh "
        f"demonstrations, fits the expert model on all but the streamed one (leave-one-out), and tunes the "
        f"baselines on the training demonstrations only, at {100 * cfg.average_error:g}% error and "
        f"{100 * cfg.average_loss:g}% Bernoulli loss per corruption mode; the gated EKF's velocity damping "
        f"(tau_s, with q) in a second stage, in 50 ms bursts at the same rates, among settings that cost the "
        f"average case at most 2%. bitflip flips one bit of one field's "
        f"float32 encoding; noise adds 10-50 mm / 10-50 N to one field. Paired differences are per-seed "
        f"against the gated EKF (negative = lower error than it), with t intervals.",
        f"Leakage check: in {n_checked} of {len(leak)} seeds the streamed demonstration's id and content "
        "fingerprint were verified absent from the model's training set"
        + ("." if n_checked == len(leak) else " (the others used a supplied model)."),
    ]


def _average_case(ac: dict[str, Any], cfg: Any) -> tuple[Table, str]:
    """The average-case table (every mode) and its paragraph (the headline mode)."""
    rows = []
    for mode, e in ac["by_mode"].items():
        rows.append([mode] + [_pct(e.get(f"{k}_improvement_vs_ekf")) for k in ("position", "force")]
                    + [_pct(e.get(f"{k}_improvement_vs_{REFERENCE}")) for k in ("position", "force")])
    rows.append(["paper", _pct(PAPER_AVERAGE_CASE["position"]), _pct(PAPER_AVERAGE_CASE["force"]), "–", "–"])
    table = Table(["mode", "position vs EKF", "force vs EKF", "position vs gated EKF", "force vs gated EKF"], rows,
                  caption=f"Average case ({100 * cfg.average_error:g}% error, {100 * cfg.average_loss:g}% "
                          "Bernoulli loss): improvement of PED, 1 − RMS(PED)/RMS(other), means over seeds.")
    pos_ekf, force_ekf = ac.get("position_improvement_vs_ekf"), ac.get("force_improvement_vs_ekf")
    pos_ref = ac.get(f"position_improvement_vs_{REFERENCE}")
    force_ref = ac.get(f"force_improvement_vs_{REFERENCE}")
    text = (f"Average case ({ac['mode']} errors): PED improves on the paper-style EKF by "
            f"{_pct(pos_ekf)} for position and {_pct(force_ekf)} for force (paper: "
            f"{_pct(PAPER_AVERAGE_CASE['position'])} and {_pct(PAPER_AVERAGE_CASE['force'])}); "
            f"against the gated EKF, by {_pct(pos_ref)} and {_pct(force_ref)}. "
            "Against an EKF that accepts every finite value, most of the gain is rejecting corrupted samples, which "
            "the gated EKF does without any expert model.")
    return table, text


def _breakthrough_table(cells: list[dict[str, Any]], cfg: Any, preds: Sequence[str]) -> Table:
    """Breakthrough delay, puncture-window RMS and false drops at the average loss (average and zero error)."""
    rows = []
    for c in cells:
        if c["loss"] != cfg.average_loss or c["error"] not in (cfg.average_error, 0.0):
            continue
        bd, fd = c["breakthrough_delay_ms"], c["false_drops_per_stream"]
        rows.append([c["loss_model"], c["mode"], f"{100 * c['error']:g}%"]
                    + [f"{_fmt(bd[p]['median'])} ({bd[p]['missed']}/{bd[p]['n']} missed)" for p in preds]
                    + [_ci(c["force_puncture_rms_N"][p]) for p in preds]
                    + [_fmt(fd[p]["mean"]) for p in preds])
    return Table(["loss model", "mode", "error"] + [f"delay {_LABEL[p]} (ms)" for p in preds]
                 + [f"±50 ms RMS {_LABEL[p]} (N)" for p in preds]
                 + [f"false drops {_LABEL[p]}" for p in preds], rows,
                 caption="Breakthroughs: median rendering delay (1 ms = shown in the first post-drop "
                         "sample), RMS within ±50 ms of each breakthrough, false drops per stream.")


def _tuned_table(tuned: dict[str, Any]) -> Table:
    """The baselines' most common tuned settings."""
    rows = []
    for kind, modes in tuned.items():
        for mode, ps in modes.items():
            for name, slot in ps.items():
                params = ", ".join(f"{k}={v:g}" if isinstance(v, float) else
                                   f"{k}=<table of {len(v)}>" if isinstance(v, list) else f"{k}={v}"
                                   for k, v in slot["most_common"].items())
                rows.append([kind, mode, name, params, f"{slot['most_common_seeds']}/{len(slot['per_seed'])}"])
    return Table(["stream", "tuned for", "predictor", "most common setting", "seeds"], rows,
                 caption="Baseline parameters tuned on the training demonstrations (per seed; PED's position "
                         "predictor wraps the tuned gated filter).")


def _fig7_tables(cells: list[dict[str, Any]], cfg: Any, kinds: Sequence[str], preds: Sequence[str]) -> list[Table]:
    """The Fig. 7 grids as tables: RMS per error and loss, Bernoulli loss, one table per stream and mode."""
    tables = []
    for kind in kinds:
        for mode in cfg.modes:
            rows = []
            for c in cells:
                if c["mode"] != mode or c["loss_model"] != "bernoulli":
                    continue
                u = STREAM_UNITS[kind]
                rows.append([f"{100 * c['error']:g}%", f"{100 * c['loss']:g}%"]
                            + [_ci(c[f"{kind}_rms_{u}"][p]) for p in preds])
            if rows:
                caption = f"Fig. 7 grid, {kind} RMS ({STREAM_UNITS[kind]}), {mode} errors, Bernoulli loss."
                tables.append(Table(["error", "loss"] + [_LABEL[p] for p in preds], rows, caption=caption))
    return tables


def transmission_section(result: TransmissionResult, out_dir: str | Path) -> Section:
    """The report section of Experiment 1; its figures are written into ``out_dir``, linked relative to it.

    Paragraphs: the run, the leakage check, the average case, the verdicts against the gated EKF; tables: the
    average case, the issue's claims, headline RMS, breakthroughs, the novice trajectories, tuned settings and
    the Fig. 7 grids.
    """
    out = Path(out_dir)
    figs = transmission_figures(result, out)
    d = result.to_dict(raw=False)
    cfg = result.config
    preds = [p for p in ("ekf", REFERENCE, "ped") if p in result.predictors]
    kinds = [k for k in ("position", "force") if k in result.raw.get("expert", {})]
    paras = _intro(result)
    ac = d.get("average_case")
    tables = []
    if ac:
        table, text = _average_case(ac, cfg)
        tables.append(table)
        paras.append(text)
    tables.append(_claims(d, cfg))
    header = ["loss model", "mode", "error"]
    for kind in kinds:
        header += [f"{kind} {_LABEL[p]} ({STREAM_UNITS[kind]})" for p in preds] + [f"{kind} PED − gated (rel, wins)"]
    tables.append(Table(header, _headline_rows(d["cells"], kinds, cfg.average_error, cfg.average_loss, preds),
                        caption=f"RMS error, mean [95% CI] over seeds, at {100 * cfg.average_loss:g}% loss, "
                                f"{100 * cfg.average_error:g}% and 0% error, by loss model."))
    if "force" in kinds:
        tables.append(_breakthrough_table(d["cells"], cfg, preds))
    for kind in kinds:
        better, worse = _verdicts(d["cells"], kind)
        n = len(d["cells"])
        text = (f"{kind}: PED has a lower RMS than the gated EKF beyond the paired 95% CI in {len(better)} of {n} "
                f"cells and a higher one in {len(worse)}")
        text += (": " + ", ".join(worse[:24]) + (" …" if len(worse) > 24 else "") + ".") if worse else "."
        paras.append(text)
    nov = d.get("novice")
    if nov and nov["cells"]:
        tables.append(Table(header, _headline_rows(nov["cells"], kinds, cfg.average_error, cfg.average_loss, preds),
                            caption="The same on novice-like trajectories (slower, hesitant, larger deviation) "
                                    "that no model saw."))
        for kind in kinds:
            better, worse = _verdicts(nov["cells"], kind)
            paras.append(f"novice {kind}: PED better than the gated EKF beyond the CI in {len(better)} of "
                         f"{len(nov['cells'])} cells, worse in {len(worse)}.")
    tables.append(_tuned_table(d["tuned"]))
    tables += _fig7_tables(d["cells"], cfg, kinds, preds)
    captions = {
        k: (f"Fig. 7 equivalent, {k.split('_')[1]} stream, {k.split('_')[2]} errors: RMS by transmission error "
            "(x) and loss (bars)." if k.startswith("fig7") else
            f"{k.split('_')[-1]} stream: gated EKF vs PED by loss model.")
        for k in figs
    }
    return Section("Experiment 1: transmission errors and packet loss", paragraphs=paras, tables=tables,
                   figures=[(_rel(out, p), captions[k]) for k, p in figs.items()])


def delay_section(result: DelayResult, out_dir: str | Path) -> Section:
    """The report section of the delay sweep; its figure is written into ``out_dir``, linked relative to it."""
    out = Path(out_dir)
    figs = delay_figures(result, out)
    d = result.to_dict(raw=False)
    kinds = [k for k in ("position", "force") if k in result.raw.get("expert", {})]
    preds = list(result.predictors)
    rows = []
    for c in d["cells"]:
        row = [f"{c['delay_ms']:g}"]
        for kind in kinds:
            u = STREAM_UNITS[kind]
            row += [_fmt(c[f"{kind}_rms_{u}"][p]["mean"]) for p in preds]
        if "force" in kinds:
            row.append(_fmt(c["breakthrough_delay_ms"]["ped"]["median"]))
            row.append(_fmt(c["breakthrough_delay_ms"][REFERENCE]["median"]))
        rows.append(row)
    header = ["delay (ms)"] + [f"{k} {_LABEL.get(p, p)}" for k in kinds for p in preds]
    if "force" in kinds:
        header += ["PED breakthrough delay (ms)", "gated EKF breakthrough delay (ms)"]
    paras = [
        f"One-way delay with normal jitter ({100 * result.config.jitter:g}% of the delay) at "
        f"{100 * result.config.loss:g}% Bernoulli loss, no corruption, {result.n_seeds} seeds; scored against the "
        "value being sent at each receive tick, so the receiver must predict ahead. PED's force predictor knows "
        "the master's current depth. No predictor is told a sample's age (the Predictor interface has no send "
        "time), so an accepted stale sample is rendered as-is by all of them.",
    ]
    for kind in kinds:
        better, worse = _verdicts(d["cells"], kind)
        paras.append(f"{kind}: PED better than the gated EKF beyond the CI at {len(better)} of {len(d['cells'])} "
                     f"delays, worse at {len(worse)}" + (f" ({', '.join(worse)})." if worse else "."))
    return Section("Beyond the paper: delay", paragraphs=paras,
                   tables=[Table(header, rows, caption="RMS error against the current truth, means over seeds.")],
                   figures=[(_rel(out, p), "RMS against one-way delay.") for p in figs.values()])
