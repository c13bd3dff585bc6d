"""Report sections for a fitted expert model (BIC, chosen K, Fig. 2-4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from telesurg.align import Alignment
from telesurg.model import ExpertModel
from telesurg.report._figures import figure_bic, figure_gmm, figure_gmr, figure_profiles, save_figure
from telesurg.report._html import Section, Table

__all__ = ["model_figures", "model_section"]


def model_figures(model: ExpertModel, out_dir: str | Path, alignment: Alignment | None = None) -> dict[str, Path]:
    """Write the model's figures as PNGs into ``out_dir``.

    Parameters
    ----------
    model : ExpertModel
    out_dir : str or Path
    alignment : Alignment, optional
        The training data (default: the model's own, when it kept it).

    Returns
    -------
    dict
        Figure name -> path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    al = alignment if alignment is not None else model.alignment_
    paths = {"bic": save_figure(figure_bic(model), out / "bic.png")}
    if al is not None:
        paths["profiles"] = save_figure(figure_profiles(al), out / "fig2_profiles.png")
    for signal in ("force", "torque"):
        paths[f"gmm_{signal}"] = save_figure(figure_gmm(model, signal, al), out / f"fig3_gmm_{signal}.png")
        paths[f"gmr_{signal}"] = save_figure(figure_gmr(model, signal, al), out / f"fig3_gmr_{signal}.png")
    paths["gmr_deviation"] = save_figure(figure_gmr(model, "deviation", al), out / "fig4_gmr_deviation.png")
    paths["gmr_velocity"] = save_figure(figure_gmr(model, "velocity", al), out / "gmr_velocity.png")
    return paths


def model_section(model: ExpertModel, figures: dict[str, Path], base: str | Path) -> Section:
    """The expert-model section of the report.

    Parameters
    ----------
    model : ExpertModel
    figures : dict
        Figure name -> path, from :func:`model_figures`.
    base : str or Path
        The folder the report's figure links are relative to.

    Returns
    -------
    Section
    """
    base = Path(base)
    rows = []
    for name, s in model.signals_.items():
        rows.append([name, ", ".join(s.outputs), s.k, s.n_samples, f"{min(s.bic):.1f}"])
    punct = model.puncture_depths_mm_
    paras = [
        f"Fitted on {model.n_demos_} demonstrations; depth range "
        f"{model.depth_range_mm_[0]:.1f}–{model.depth_range_mm_[1]:.1f} mm. "
        f"EM ran on each insertion's advancing front resampled every {model.grid_step_mm} mm of depth; "
        f"K was chosen by BIC over 1..{model.kmax}, counting one independent observation per "
        + ("autocorrelation time of the residuals" if model.bic_spacing_mm is None
           else f"{model.bic_spacing_mm} mm of depth per insertion")
        + " (the paper found K = 5 sufficient).",
    ]
    if punct.size:
        paras.append(
            f"{punct.size} breakthroughs detected in the training data, at depths "
            f"{np.min(punct):.1f}–{np.max(punct):.1f} mm (median {np.median(punct):.1f} mm)."
        )
    captions = {
        "bic": "BIC against K for each signal group (star: chosen K).",
        "profiles": "Fig. 2 equivalent: axial force against time and depth.",
        "gmm_force": "Fig. 3(a) equivalent: GMM of force (2σ ellipses) over the data.",
        "gmr_force": "Fig. 3(b, c) equivalent: GMR force mean ± 2σ against depth.",
        "gmm_torque": "GMM of torque (2σ ellipses).",
        "gmr_torque": "Fig. 3 equivalent: GMR torque mean ± 2σ.",
        "gmr_deviation": "Fig. 4 equivalent: GMR of lateral deviation from the mean trajectory.",
        "gmr_velocity": "GMR of the expert's insertion velocity given depth.",
    }
    figs = [(str(p.relative_to(base)) if p.is_relative_to(base) else str(p), captions.get(k, k))
            for k, p in figures.items()]
    return Section(
        "Expert model",
        paragraphs=paras,
        tables=[Table(["signal", "outputs", "K (BIC)", "EM samples", "min BIC"], rows)],
        figures=figs,
    )
