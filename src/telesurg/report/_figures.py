"""Figures of the expert model: Fig. 2-, 3- and 4-style plots and the BIC curve.

Uses matplotlib's object API (``Figure`` + Agg canvas): no pyplot state,
no GUI backend, safe in worker processes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse

from telesurg.align import Alignment
from telesurg.model import DEPTH_DIM, ExpertModel

__all__ = ["figure_bic", "figure_gmm", "figure_gmr", "figure_profiles", "save_figure"]

_LABELS = {
    "fx_N": "$f_x$ (N)", "fy_N": "$f_y$ (N)", "fz_N": "$f_z$ (N)",
    "tx_Nm": r"$\tau_x$ (N·m)", "ty_Nm": r"$\tau_y$ (N·m)", "tz_Nm": r"$\tau_z$ (N·m)",
    "dx_mm": "deviation $x$ (mm)", "dy_mm": "deviation $y$ (mm)",
    "vz_mm_per_s": "insertion velocity (mm/s)",
}


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Render ``fig`` to a PNG at ``path``.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str or Path
    dpi : int, default 110

    Returns
    -------
    Path
        ``path``.
    """
    FigureCanvasAgg(fig)
    p = Path(path)
    fig.savefig(p, dpi=dpi, bbox_inches="tight")
    return p


def figure_bic(model: ExpertModel) -> Figure:
    """BIC against K for every signal group, with the chosen K marked.

    Parameters
    ----------
    model : ExpertModel
        A fitted model.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(6.4, 3.6))
    ax = fig.add_subplot()
    for name, s in model.signals_.items():
        bic = np.asarray(s.bic)
        ks = np.arange(1, bic.size + 1)
        rel = bic - bic.min()
        (line,) = ax.plot(ks, rel, marker="o", ms=3, label=f"{name} (K={s.k})")
        ax.plot([s.k], [rel[s.k - 1]], marker="*", ms=12, color=line.get_color())
    ax.set_xlabel("number of components K")
    ax.set_ylabel("BIC − min BIC")
    ax.set_yscale("symlog", linthresh=10.0)
    ax.set_title("Model selection by BIC")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def _scatter(alignment: Alignment | None, signal: str, j: int) -> tuple[np.ndarray, np.ndarray] | None:
    if alignment is None:
        return None
    X = alignment.stacked(signal)
    return X[:, -1], X[:, j]


def figure_gmm(model: ExpertModel, signal: str, alignment: Alignment | None = None) -> Figure:
    """Fig. 3(a)-style: GMM components (2σ ellipses) over the data, one panel per output axis.

    Parameters
    ----------
    model : ExpertModel
    signal : str
        A signal group of the model (``"force"``, ``"torque"``, ...).
    alignment : Alignment, optional
        The aligned training data to scatter underneath (none drawn without it).

    Returns
    -------
    matplotlib.figure.Figure
    """
    s = model.signals_[signal]
    mix = s.mixture
    outs = s.outputs
    di = mix.dims.index(DEPTH_DIM)
    fig = Figure(figsize=(4.0 * len(outs), 3.4))
    for j, name in enumerate(outs):
        ax = fig.add_subplot(1, len(outs), j + 1)
        oj = mix.dims.index(name)
        pts = _scatter(alignment, signal, oj)
        if pts is not None:
            ax.scatter(pts[0], pts[1], s=2, color="0.6", alpha=0.5, rasterized=True)
        for k in range(mix.n_components):
            c = mix.covariances[k][np.ix_([di, oj], [di, oj])]
            vals, vecs = np.linalg.eigh(c)
            angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
            w, h = 2 * 2 * np.sqrt(np.maximum(vals[::-1], 0))
            ax.add_patch(Ellipse((mix.means[k, di], mix.means[k, oj]), w, h, angle=angle,
                                 facecolor="C0", alpha=0.25, edgecolor="C0"))
            ax.plot(mix.means[k, di], mix.means[k, oj], "k+", ms=6)
        ax.autoscale_view()
        ax.set_xlabel("penetration depth (mm)")
        ax.set_ylabel(_LABELS.get(name, name))
        ax.grid(alpha=0.3)
    fig.suptitle(f"GMM of expert {signal}, K = {s.k}")
    return fig


def figure_gmr(model: ExpertModel, signal: str, alignment: Alignment | None = None, n_sigma: float = 2.0) -> Figure:
    """Fig. 3(b)/Fig. 4-style: GMR mean ± n·σ against depth, one panel per output axis.

    Parameters
    ----------
    model : ExpertModel
    signal : str
        A signal group of the model.
    alignment : Alignment, optional
        The aligned training data to scatter underneath.
    n_sigma : float, default 2
        Half-width of the band, in standard deviations.

    Returns
    -------
    matplotlib.figure.Figure
    """
    s = model.signals_[signal]
    lo, hi = model.depth_range_mm_
    depth = np.linspace(lo, hi, 400)
    means, covs = model.predict(depth, signal)
    outs = s.outputs
    fig = Figure(figsize=(4.0 * len(outs), 3.4))
    for j, name in enumerate(outs):
        ax = fig.add_subplot(1, len(outs), j + 1)
        pts = _scatter(alignment, signal, s.mixture.dims.index(name))
        if pts is not None:
            ax.scatter(pts[0], pts[1], s=2, color="0.6", alpha=0.5, rasterized=True, label="demonstrations")
        sd = np.sqrt(np.maximum(covs[:, j, j], 0))
        ax.fill_between(depth, means[:, j] - n_sigma * sd, means[:, j] + n_sigma * sd, color="C1", alpha=0.3,
                        label=f"GMR ± {n_sigma:g}σ")
        ax.plot(depth, means[:, j], color="C1", lw=2, label="GMR mean")
        ax.set_xlabel("penetration depth (mm)")
        ax.set_ylabel(_LABELS.get(name, name))
        ax.grid(alpha=0.3)
        if j == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f"GMR of expert {signal} given depth")
    return fig


def figure_profiles(alignment: Alignment) -> Figure:
    """Fig. 2(b)/(c)-style: axial force of each demonstration against time and against depth.

    Parameters
    ----------
    alignment : Alignment

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(10, 3.6))
    ax_t = fig.add_subplot(1, 2, 1)
    ax_d = fig.add_subplot(1, 2, 2)
    for d in alignment.demos:
        ax_t.plot(d.t_s, d.force_N[:, 2], lw=0.8)
        ax_d.plot(d.depth_mm, d.force_N[:, 2], lw=0.8, alpha=0.7)
    grid = alignment.depth_grid_mm[: alignment.dtw.template.size]
    ax_d.plot(grid, alignment.dtw.template, "k", lw=2, label="DTW-aligned mean")
    for p in alignment.puncture_depths_mm:
        ax_d.axvline(p, color="r", alpha=0.15, lw=0.8)
    ax_t.set_xlabel("time since skin contact (s)")
    ax_d.set_xlabel("penetration depth (mm)")
    for ax in (ax_t, ax_d):
        ax.set_ylabel("axial force $f_z$ (N)")
        ax.grid(alpha=0.3)
    ax_d.legend(fontsize=8)
    fig.suptitle("Expert force profiles (red lines: detected breakthroughs)")
    return fig
