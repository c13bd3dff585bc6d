"""Scores of one reconstructed stream against what was sent.

``rms``
    Root-mean-square error over every tick and field of the stream (mm or N),
    as the paper's section 3.1 ("RMS error between transmitted and received
    data").
``puncture_rms``
    The same over the ticks within ``±window_s`` (50 ms) of a true
    breakthrough: where the force falls 30-60 N within a millisecond and a
    gate is most tempted to reject the true step.
``breakthrough_delays``
    Force stream: for each true breakthrough, the time from the last sample
    before the drop to the first rendered sample showing at least half of it
    (``rendered fz <= before - drop / 2``).  A breakthrough shown in its first
    post-drop sample scores one sample (1 ms at 1 kHz), the minimum; one not
    shown within ``cap_s`` scores ``inf`` (so the median is censored, not
    flattered).
``false_drops``
    Force stream: events where the rendered axial force falls by at least
    ``threshold_N`` (half the median training breakthrough drop) within 5
    samples, while the truth did not fall by half of that in the same window,
    and the rendered value lands at least ``threshold_N / 2`` below the truth
    (so the return from an upward spike is not a drop).  Counted as runs of
    consecutive samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from telesurg.experiments._streams import Breakthrough

__all__ = ["breakthrough_delays", "drop_threshold_N", "false_drops", "puncture_mask", "puncture_rms", "rms"]

#: Samples over which a fall counts as one drop (as in :func:`telesurg.align.detect_punctures`).
DROP_WINDOW = 5


def rms(rec: np.ndarray, truth: np.ndarray) -> float:
    """Pooled RMS error over every tick and field.

    Parameters
    ----------
    rec, truth : ndarray, shape (n, d)
        Rendered and sent values (mm or N).

    Returns
    -------
    float
        The RMS error, ``inf`` if it overflows (a rendered ``1e38``).
    """
    with np.errstate(over="ignore", invalid="ignore"):
        v = float(np.sqrt(np.mean(np.square(rec - truth))))
    return v if math.isfinite(v) else math.inf


def puncture_mask(n: int, breakthroughs: Sequence[Breakthrough], half_width: int) -> np.ndarray:
    """Ticks within ``half_width`` samples of a breakthrough's drop sample.

    Parameters
    ----------
    n : int
        Stream length, samples.
    breakthroughs : sequence of Breakthrough
    half_width : int
        Half-width of each window, samples.

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    mask = np.zeros(n, dtype=bool)
    for b in breakthroughs:
        mask[max(0, b.index - half_width) : min(n, b.index + half_width + 1)] = True
    return mask


def puncture_rms(rec: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    """RMS error over the masked ticks.

    Parameters
    ----------
    rec, truth : ndarray, shape (n, d)
    mask : ndarray of bool, shape (n,)
        From :func:`puncture_mask`.

    Returns
    -------
    float
        NaN when the mask is empty (the stream has no breakthrough).
    """
    if not mask.any():
        return math.nan
    return rms(rec[mask], truth[mask])


def breakthrough_delays(rec_fz: np.ndarray, breakthroughs: Sequence[Breakthrough], cap: int) -> np.ndarray:
    """Rendering delay of each breakthrough (see the module notes).

    Parameters
    ----------
    rec_fz : ndarray, shape (n,)
        Rendered axial force, N.
    breakthroughs : sequence of Breakthrough
    cap : int
        Longest delay searched, samples.

    Returns
    -------
    ndarray, shape (len(breakthroughs),)
        Delay in samples (1 is the minimum), ``inf`` when not shown within ``cap``.
    """
    out = np.full(len(breakthroughs), math.inf)
    for i, b in enumerate(breakthroughs):
        half = b.before_N - b.drop_N / 2.0
        seg = rec_fz[b.index : b.index + cap]
        hit = np.flatnonzero(seg <= half)
        if hit.size:
            out[i] = float(hit[0] + 1)
    return out


def drop_threshold_N(training_drops_N: np.ndarray, fallback_N: float = 10.0) -> float:
    """The false-drop threshold: half the median training breakthrough drop.

    Parameters
    ----------
    training_drops_N : array_like
        The training set's breakthrough drops, N (non-finite and non-positive values are ignored).
    fallback_N : float, default 10
        The threshold when there is no usable drop.

    Returns
    -------
    float
        Threshold, N.
    """
    d = np.asarray(training_drops_N, dtype=np.float64)
    d = d[np.isfinite(d) & (d > 0)]
    return 0.5 * float(np.median(d)) if d.size else fallback_N


def _recent_max(x: np.ndarray, w: int) -> np.ndarray:
    """``max(x[i-w:i])`` for each ``i`` (``x[0]`` for ``i = 0``)."""
    padded = np.concatenate([np.full(w, x[0]), x[:-1]])
    return sliding_window_view(padded, w).max(axis=1)


def false_drops(rec_fz: np.ndarray, truth_fz: np.ndarray, threshold_N: float) -> int:
    """Number of rendered drops the truth did not make (see the module notes).

    Parameters
    ----------
    rec_fz, truth_fz : ndarray, shape (n,)
        Rendered and true axial force, N.
    threshold_N : float
        From :func:`drop_threshold_N`.

    Returns
    -------
    int
        Runs of consecutive samples that meet the false-drop condition.
    """
    if rec_fz.size < 2:
        return 0
    with np.errstate(over="ignore", invalid="ignore"):
        fall = _recent_max(rec_fz, DROP_WINDOW) - rec_fz
        true_fall = _recent_max(truth_fz, DROP_WINDOW) - truth_fz
        below = truth_fz - rec_fz
        cond = (fall >= threshold_N) & (true_fall < threshold_N / 2.0) & (below >= threshold_N / 2.0)
    starts = cond & ~np.concatenate([[False], cond[:-1]])
    return int(np.count_nonzero(starts))
