"""Samples of how an expert's force evolves over a gap: the joint behind PED's wrench prediction.

PED predicts the force at depth ``z_t`` from the last force received,
``f_s`` at depth ``z_s``, by GMR on a mixture over

``[dfx_N, dfy_N, dfz_N, fz_N, ddepth_mm, depth_mm]``
= ``[f_t - f_s, f_s,z, z_t - z_s, z_s]``,

i.e. ``E[f_t - f_s | z_s, f_s, z_t - z_s]`` (eqs. 4-8 conditioned on three
inputs).  Conditioning on the last received sample fuses the expert model
with what this operator and this patient actually did: a depth-only
``E[f | z]`` carries the 4-10 N by which each insertion differs from the
mean (each punctures at its own depth) into every gap.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from telesurg.align import Alignment
from telesurg.data import Demonstration
from telesurg.errors import ConfigError

__all__ = [
    "FORCE_STEP_DIMS",
    "PAIRS_PER_DEMO",
    "FORCE_STEP_GIVEN",
    "VELOCITY_FORCE_DIMS",
    "force_step_effective_size",
    "force_step_samples",
    "spans_after_contact_s",
    "time_residuals",
    "velocity_force_samples",
]

#: Dimensions of the force-transition mixture (``depth_mm`` is the depth of the last sample).
FORCE_STEP_DIMS: tuple[str, ...] = ("dfx_N", "dfy_N", "dfz_N", "fz_N", "ddepth_mm", "depth_mm")
#: Fewest samples after contact a demonstration needs to give force-step pairs.
_MIN_AFTER_CONTACT = 3
#: Pairs :func:`force_step_samples` draws from each demonstration.
PAIRS_PER_DEMO = 300
#: Inputs PED conditions the force-transition mixture on.
FORCE_STEP_GIVEN: tuple[str, ...] = ("fz_N", "ddepth_mm", "depth_mm")
#: Dimensions of the mixture of the insertion velocity given the axial force and depth.
VELOCITY_FORCE_DIMS: tuple[str, ...] = ("vz_mm_per_s", "fz_N", "depth_mm")


def _after_contact(demo: Demonstration, contact_index: int, every_s: float) -> NDArray[np.int64]:
    """Sample indices every ``every_s`` (at least every sample) from skin contact to the end."""
    if not every_s > 0:
        raise ConfigError(f"every_s must be > 0, found {every_s}")
    dt = float(np.median(np.diff(demo.t_s)))
    return np.arange(contact_index, demo.n_samples, max(1, int(round(every_s / dt))), dtype=np.int64)


def velocity_force_samples(
    demos: Sequence[Demonstration], alignment: Alignment, *, every_s: float = 0.02
) -> NDArray[np.float64]:
    """Rows ``[vz_mm_per_s, fz_N, depth_mm]`` every ``every_s`` after skin contact, all phases.

    Unlike the depth grid (the advancing front only), these include the
    plunge after each breakthrough, the arrest, the hold and retractions: how
    the expert moves *given what the trocar feels*.  PED's position predictor
    conditions on the slave's own axial force, which it measures locally.
    """
    rows = []
    for demo, a in zip(demos, alignment.demos, strict=True):
        idx = _after_contact(demo, a.profile.contact_index, every_s)
        rows.append(np.column_stack([a.profile.velocity_mm_per_s[idx], demo.force_N[idx, 2],
                                     a.profile.depth_mm[idx]]))
    return np.vstack(rows)


#: Signal groups :func:`time_residuals` can read in time, and the columns they give.
_TIME_SIGNALS = {"force": 3, "velocity": 1}


def time_residuals(
    demos: Sequence[Demonstration],
    alignment: Alignment,
    signals: Sequence[str],
    *,
    every_s: float = 0.02,
) -> list[NDArray[np.float64]]:
    """Each demonstration's residuals in time, every ``every_s`` after contact, all phases.

    The residual of a signal at time ``t`` is its value minus the set's mean
    profile (:meth:`Alignment.residuals`, on the depth grid) at the depth
    reached at ``t``: the same residual the depth-grid groups' effective
    sample size is computed from, read on the samples the time-domain
    mixtures (``velocity_force``, ``force_step``) are drawn from.

    Parameters
    ----------
    demos : sequence of Demonstration
        The demonstrations ``alignment`` was computed from, in the same order.
    alignment : Alignment
    signals : sequence of {"force", "velocity"}
        Groups whose columns are concatenated (force: 3, velocity: 1).
    every_s : float, default 0.02
        Sampling period, seconds (:func:`velocity_force_samples`'s).

    Returns
    -------
    list of ndarray, shape (m_i, d)
    """
    unknown = [s for s in signals if s not in _TIME_SIGNALS]
    if unknown or not signals:
        raise ConfigError(f"signals must be some of {sorted(_TIME_SIGNALS)}, found {list(signals)}")
    grid = alignment.depth_grid_mm
    deepest = int(np.argmax([a.depth_mm.size for a in alignment.demos]))
    means = {}
    for name in signals:
        # the set's mean profile: the deepest demo reaches every grid depth
        mean = alignment.values(name)[deepest] - alignment.residuals(name)[deepest]
        means[name] = mean
    out = []
    for demo, a in zip(demos, alignment.demos, strict=True):
        idx = _after_contact(demo, a.profile.contact_index, every_s)
        depth = a.profile.depth_mm[idx]
        cols = []
        for name in signals:
            raw = demo.force_N[idx] if name == "force" else a.profile.velocity_mm_per_s[idx, None]
            mean = means[name]
            cols.append(raw - np.column_stack([np.interp(depth, grid[: mean.shape[0]], mean[:, j])
                                               for j in range(mean.shape[1])]))
        out.append(np.hstack(cols))
    return out


def force_step_samples(
    demos: Sequence[Demonstration],
    alignment: Alignment,
    rng: np.random.Generator,
    *,
    pairs_per_demo: int = PAIRS_PER_DEMO,
    max_lag_s: float = 0.5,
) -> NDArray[np.float64]:
    """Random pairs of samples (s, t = s + lag) after skin contact, as rows of :data:`FORCE_STEP_DIMS`.

    The lag is log-uniform between one sample and ``max_lag_s`` (most gaps
    are short; bursts and outages are long), and ``s`` uniform over the
    samples after contact, retractions included.

    Parameters
    ----------
    demos : sequence of Demonstration
        The demonstrations ``alignment`` was computed from, in the same order.
    alignment : Alignment
    rng : numpy.random.Generator
    pairs_per_demo : int
    max_lag_s : float

    Returns
    -------
    ndarray, shape (n_pairs, 6)
    """
    if pairs_per_demo < 1 or not max_lag_s > 0:
        raise ConfigError(f"need pairs_per_demo >= 1 and max_lag_s > 0, found {pairs_per_demo}, {max_lag_s}")
    rows = []
    for demo, a in zip(demos, alignment.demos, strict=True):
        c = a.profile.contact_index
        n = demo.n_samples
        if n - c < _MIN_AFTER_CONTACT:
            continue
        dt = float(np.median(np.diff(demo.t_s)))
        max_lag = max(1, min(int(round(max_lag_s / dt)), n - c - 2))
        lag = np.floor(np.exp(rng.uniform(0.0, np.log(max_lag + 1.0), size=pairs_per_demo))).astype(np.int64)
        lag = np.clip(lag, 1, max_lag)
        s = c + (rng.random(pairs_per_demo) * (n - c - lag)).astype(np.int64)
        t = s + lag
        depth = a.profile.depth_mm
        f = demo.force_N
        rows.append(np.column_stack([f[t] - f[s], f[s, 2], depth[t] - depth[s], depth[s]]))
    if not rows:
        raise ConfigError("no demonstration is long enough after contact to sample force transitions")
    return np.vstack(rows)


def force_step_effective_size(
    independent_samples: Sequence[float], *, pairs_per_demo: int = PAIRS_PER_DEMO
) -> float:
    """Effective number of independent pairs drawn by :func:`force_step_samples`.

    A pair ``(s, s + lag)`` is a function of one demonstration's force at
    two times at most ``max_lag_s`` apart.  If demonstration ``i``'s force
    after contact holds ``W_i`` independent samples (its duration over the
    integrated autocorrelation time of its residual, see
    :func:`time_residuals`), every pair drawn from it is a statistic of those
    ``W_i`` values: pairs whose start points lie within one correlation time
    say no more than one, and a statistic of pairs of ``W`` independent
    samples has a variance of order ``1 / W`` (a U-statistic, Hoeffding
    1948), not ``1 / W^2``.  So demonstration ``i`` counts

    ``n_eff,i = min(pairs_i, max(1, W_i))``,

    and the pair mixture's BIC uses ``n_eff = sum_i n_eff,i``: never more than
    the demonstrations' independent samples, however many pairs are drawn.

    Parameters
    ----------
    independent_samples : sequence of float
        ``W_i`` of each demonstration; 0 for one too short to draw pairs from
        (see :func:`spans_after_contact_s`).
    pairs_per_demo : int, default :data:`PAIRS_PER_DEMO`
        As passed to :func:`force_step_samples`.

    Returns
    -------
    float
        At least 1.
    """
    w = np.asarray(independent_samples, dtype=np.float64)
    if pairs_per_demo < 1 or w.ndim != 1 or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ConfigError(f"need pairs_per_demo >= 1 and finite independent_samples >= 0, found {pairs_per_demo}, "
                          f"{w.tolist()}")
    counted = np.where(w > 0.0, np.minimum(float(pairs_per_demo), np.maximum(w, 1.0)), 0.0)
    return max(float(counted.sum()), 1.0)


def spans_after_contact_s(demos: Sequence[Demonstration], alignment: Alignment) -> list[float]:
    """Seconds from skin contact to the end of each demonstration; 0 where :func:`force_step_samples` draws no pair."""
    out = []
    for demo, a in zip(demos, alignment.demos, strict=True):
        c = a.profile.contact_index
        out.append(float(demo.t_s[-1] - demo.t_s[c]) if demo.n_samples - c >= _MIN_AFTER_CONTACT else 0.0)
    return out
