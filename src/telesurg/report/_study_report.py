"""Experiment 2, the simulated novice study, in the report: Fig. 8-style box plots, Tables 1-2, example trials."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from telesurg.errors import ConfigError
from telesurg.experiments import AssistanceResult
from telesurg.experiments._study_result import GROUPS, METRICS, PAIRS, PAPER_TABLE1
from telesurg.report._figures import save_figure
from telesurg.report._html import Section, Table

if TYPE_CHECKING:
    from telesurg.haptics import AssistanceParams, ForceScaling

__all__ = ["assistance_figures", "assistance_section", "figure_fig8", "figure_trials"]

_COLOURS = {"NA": "#d62728", "HA": "#1f77b4", "PEDA": "#2ca02c"}
_TITLES = {
    "PD": "(a) penetration depth PD (mm)",
    "DV": "(b) instrument deviation DV (mm)",
    "PF": "(c) peak force PF (N)",
}


def _loop_settings(result: AssistanceResult) -> tuple[AssistanceParams, ForceScaling]:
    """The study loop's assistance law and force scaling (``ClosedLoopConfig`` fills both in when built)."""
    loop = result.config.closed_loop
    if loop.assistance is None or loop.scaling is None:  # pragma: no cover - set by ClosedLoopConfig
        raise ConfigError("the study's ClosedLoopConfig has no assistance or scaling settings")
    return loop.assistance, loop.scaling


def figure_fig8(result: AssistanceResult) -> Figure:
    """Fig. 8 equivalent: box plots of PD, DV and PF per group (trials), participant means and the paper's means."""
    fig = Figure(figsize=(11.0, 3.8))
    axes = fig.subplots(1, 3)
    for ax, metric in zip(axes, ("PD", "DV", "PF"), strict=True):
        key = METRICS[metric]
        data = [[r[key] for r in result.trials if r["group"] == g] for g in GROUPS]
        box = ax.boxplot(data, patch_artist=True, widths=0.55)
        ax.set_xticks(range(1, len(GROUPS) + 1), list(GROUPS))
        for patch, g in zip(box["boxes"], GROUPS, strict=True):
            patch.set_facecolor(_COLOURS[g])
            patch.set_alpha(0.35)
        for i, g in enumerate(GROUPS, start=1):
            pm = result.participant_means[g][key]
            ax.plot(np.full(len(pm), i) + np.linspace(-0.12, 0.12, len(pm)), pm, "o", color=_COLOURS[g], ms=4,
                    label="participant means" if i == 1 else None)
            ax.plot([i], [PAPER_TABLE1[g][key]], "D", color="k", ms=6, mfc="none",
                    label="paper's group mean" if i == 1 else None)
        if metric == "PD":
            ax.axhline(_loop_settings(result)[0].max_depth_mm, color="0.4", ls="--", lw=1)
        ax.set_title(_TITLES[metric], fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(f"Simulated study: {result.config.participants} novices, {result.config.trials} trials each "
                 f"(boxes: trials; dots: participant means; diamonds: the paper's Table 1)", fontsize=10)
    fig.tight_layout()
    return fig


def figure_trials(result: AssistanceResult) -> Figure:
    """The first trial of each group: depth, slave axial force, felt force at the master and lateral offset."""
    fig = Figure(figsize=(10.0, 8.0))
    axes = fig.subplots(4, 1, sharex=True)
    for g in GROUPS:
        idx = next((k for k, r in enumerate(result.trials) if r["group"] == g), None)
        if idx is None:
            continue
        tr = result.trial_results[idx]
        row = result.trials[idx]
        t = tr.column("t_s")
        label = f"{g} (participant {row['participant']}, trial {row['trial']})"
        c = _COLOURS[g]
        axes[0].plot(t, tr.column("tip_z_mm"), color=c, label=label)
        axes[1].plot(t, tr.column("fz_N"), color=c)
        axes[2].plot(t, -tr.column("master_fz_N"), color=c)
        axes[3].plot(t, np.hypot(tr.column("tip_x_mm"), tr.column("tip_y_mm")), color=c)
    axes[0].axhline(_loop_settings(result)[0].max_depth_mm, color="0.4", ls="--", lw=1)
    axes[0].set_ylabel("tip depth (mm)")
    axes[1].set_ylabel("slave $f_z$ (N)")
    axes[2].set_ylabel("felt resistance (N)")
    axes[3].set_ylabel("lateral offset from\nthe axis (mm)")
    axes[3].set_xlabel("time (s)")
    axes[0].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def assistance_figures(result: AssistanceResult, out_dir: str | Path) -> dict[str, Path]:
    """Write the experiment's figures as PNGs into ``out_dir``: ``{"fig8": path, "trials": path}``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return {
        "fig8": save_figure(figure_fig8(result), out / "fig8_assistance.png"),
        "trials": save_figure(figure_trials(result), out / "assistance_trials.png"),
    }


def _p(x: float) -> str:
    return f"{x:.4f}" if x >= 1e-4 else f"{x:.1e}"


def _direction_sentences(result: AssistanceResult) -> list[str]:
    agree = result.agreement()
    ok: list[str] = []
    bad: list[str] = []
    for metric, pairs in agree.items():
        for pair, a in pairs.items():
            text = f"{metric} {pair.replace('_vs_', ' vs ')} ({a['ours']:+.2f} here, {a['paper']:+.2f} in the paper)"
            (ok if a["agrees"] else bad).append(text)
    out = [f"Direction of the group differences, ours against the paper's Table 1 -- agrees: "
           f"{'; '.join(ok) if ok else 'none'}."]
    if bad:
        out.append(f"Disagrees: {'; '.join(bad)}.")
    return out


def _explanations(result: AssistanceResult) -> list[str]:
    """Model facts behind the effects, with the numbers of this run."""
    assistance, scaling = _loop_settings(result)
    wall = assistance.max_depth_mm
    beyond = {g: np.mean([r["PD_mm"] > wall for r in result.trials if r["group"] == g]) for g in GROUPS}
    over = {g: np.mean([r["PD_mm"] - r["breakthrough_depth_mm"] for r in result.trials
                        if r["group"] == g and r["breakthrough_depth_mm"] is not None]) for g in GROUPS}
    ms = result.config.closed_loop.motion_scale
    return [
        "Why the effects look as they do in this model. "
        f"PD = breakthrough depth + overshoot; the overshoot past the breakthrough averaged "
        f"{over['NA']:.1f} / {over['HA']:.1f} / {over['PEDA']:.1f} mm (NA / HA / PEDA): without haptic feedback the "
        "novice stops only when the video shows the breakthrough (0.6-1.5 s), with it at the felt loss of resistance "
        "(0.2-0.35 s), slowed beforehand by the felt resistance. "
        f"The {wall:g} mm wall of PEDA only acts beyond {wall:g} mm, which {100 * beyond['HA']:.0f} % of HA trials "
        f"and {100 * beyond['NA']:.0f} % of NA trials reached, so PEDA cannot lower PD much below HA.",
        "PF is bounded below by the wall's rupture strength: the slave is a stiff position servo, so the peak is the "
        "force at which the posterior fascia/peritoneum gives way (~60-70 N in this porcine-like wall, the paper's "
        "surrogate phantom peaked at 19-30 N); feedback changes it only through shaft friction and lateral load.",
        f"Force reflection scales the slave's load by {scaling.force_scale:.3f} and the motion by {ms:g}, so the "
        f"wall's lateral stiffness (~1 N/mm at the slave) reaches the hand as ~{scaling.force_scale * ms:.2f} N/mm "
        "against a 1-2.5 N/mm hand: HA barely holds the drifting hand (DV); PEDA's deviation band renders "
        f"{assistance.stiffness_N_per_mm:g} N/mm at the master beyond the expert's "
        "+-2 sigma, which does. With 5 participants per group, which participants the randomisation puts in a group "
        "moves the group means as much as these effects; the counterfactual analysis (every participant in every "
        "condition) separates the two"
        + (" (table below)." if result.counterfactual is not None else " (run with --counterfactual)."),
    ]


def assistance_section(result: AssistanceResult, out_dir: str | Path, base: str | Path | None = None) -> Section:
    """The Experiment 2 section; figures written into ``out_dir``, linked relative to ``base`` (default ``out_dir``)."""
    out = Path(out_dir)
    figs = assistance_figures(result, out)
    base_dir = Path(base) if base is not None else out
    cfg = result.config
    kw = result.kruskal_wallis
    t1 = Table(
        ["metric", "NA", "NA (paper)", "HA", "HA (paper)", "PEDA", "PEDA (paper)", "p exact", "p (paper)"],
        [[f"mean {r['metric']} ({r['unit']})", f"{r['NA']:.2f}", r["NA_paper"], f"{r['HA']:.2f}", r["HA_paper"],
          f"{r['PEDA']:.2f}", r["PEDA_paper"], _p(r["p"]), r["p_paper"]] for r in result.table1()],
        caption="Table 1: group means over all trials, ours next to the paper's; p: exact Kruskal-Wallis test over "
                "the three groups on participant means.",
    )
    t2 = Table(
        ["comparison", "PD p", "PD p (paper)", "PF p", "PF p (paper)", "DV p", "DV p (paper)"],
        [[r["comparison"], _p(r["PD"]), r["PD_paper"], _p(r["PF"]), r["PF_paper"], _p(r["DV"]), r["DV_paper"]]
         for r in result.table2()],
        caption="Table 2: exact Kruskal-Wallis tests between two groups, on participant means (5 v 5: the smallest "
                "attainable p is 2/252 = 0.0079; the paper's 0.0041 and 0.0043 are below it, so the paper cannot "
                "have tested participant means there).",
    )
    comp = result.completion
    t3 = Table(
        ["group", "participants", "completing every trial", "trials completed"],
        [[g, comp[g]["participants"], comp[g]["participants_completing_every_trial"],
          f"{comp[g]['trials_completed']} / {comp[g]['trials']}"] for g in GROUPS],
        caption="Task completion (the trocar went through the wall).",
    )
    tables = [t1, t2, t3]
    paras = [
        f"Experiment 2 (section 3.2) simulated in the 1 kHz closed loop: {cfg.participants} novices drawn from one "
        f"population, randomised into NA (no haptic feedback), HA (force reflection) and PEDA (force reflection + "
        f"PED assistance), {cfg.trials} trials each on a fresh wall; the groups differ only in what the master "
        "renders. PD: deepest tip position; PF: largest slave force; DV: largest lateral distance in the tissue "
        "from the expert mean trajectory (entry point + GMR mean deviation).",
        f"Exact Kruskal-Wallis tests on participant means (trials of one participant are not independent); "
        f"overall p: PD {_p(kw['overall']['PD'])}, PF {_p(kw['overall']['PF'])}, DV {_p(kw['overall']['DV'])}. "
        f"All participants completed every trial: {'yes' if comp['all_participants_completed'] else 'no'}.",
        *_direction_sentences(result),
        *_explanations(result),
    ]
    cf = result.counterfactual
    if cf is not None:
        rows = []
        for a, b in PAIRS:
            name = f"{a}_vs_{b}"
            rows.append([f"{a} - {b}", *(f"{cf['paired'][name][m]['mean']:+.2f} ± {cf['paired'][name][m]['se']:.2f}"
                                         for m in METRICS)])
        tables.append(Table(["paired difference", "PD (mm)", "PF (N)", "DV (mm)"], rows,
                            caption="Counterfactual: every participant's trials in every condition (same patients, "
                                    "same hand); mean ± standard error of the participants' paired differences."))
    secs = result.seconds
    paras.append(f"Run time: {secs.get('total', 0.0):.0f} s ({secs.get('model', 0.0):.0f} s expert model, "
                 f"{secs.get('trials', 0.0):.0f} s trials on {result.executor}).")
    figures = [
        (_rel(figs["fig8"], base_dir), "Fig. 8 equivalent: PD, DV and PF per group."),
        (_rel(figs["trials"], base_dir), "One trial of each group: depth, slave force, felt force, lateral offset."),
    ]
    return Section("Experiment 2: haptic assistance (NA / HA / PEDA)", paragraphs=paras, tables=tables,
                   figures=figures)


def _rel(path: Path, base: Path) -> str:
    try:
        return str(path.resolve().relative_to(base.resolve()))
    except ValueError:
        return str(path)
