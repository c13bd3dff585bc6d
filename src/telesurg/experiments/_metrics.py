"""Scores of one reconstructed stream against what was sent (definitions: ``docs/experiments.md``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from telesurg.channel import ImpairedStream
from telesurg.experiments._streams import Breakthrough

__all__ = ["breakthrough_delays", "drop_threshold_N", "false_drops", "gap_mask", "puncture_mask", "puncture_rms",
           "rms"]

#: Samples over which a fall counts as one drop (as in :func:`telesurg.align.detect_punctures`).
DROP_WINDOW = 5


def rms(rec: np.ndarray, truth: np.ndarray) -> float:
    """Pooled RMS error of rendered ``rec`` against sent ``truth``, shape (n, d), over every tick and field.

    ``inf`` if it overflows (a rendered ``1e38``).
    """
    with np.errstate(over="ignore", invalid="ignore"):
        v = float(np.sqrt(np.mean(np.square(rec - truth))))
    return v if math.isfinite(v) else math.inf


def puncture_mask(n: int, breakthroughs: Sequence[Breakthrough], half_width: int) -> np.ndarray:
    """Boolean mask, shape (n,), of the ticks within ``half_width`` samples of a breakthrough's drop sample."""
    mask = np.zeros(n, dtype=bool)
    for b in breakthroughs:
        mask[max(0, b.index - half_width) : min(n, b.index + half_width + 1)] = True
    return mask


def gap_mask(imp: ImpairedStream) -> np.ndarray:
    """Boolean mask, shape (n,), of the ticks without a usable sample: lost, or arrived corrupted."""
    return ~np.asarray(imp.arrived, dtype=bool) | np.asarray(imp.corrupted, dtype=bool)


def puncture_rms(rec: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    """:func:`rms` over the ticks of ``mask`` (:func:`puncture_mask`, :func:`gap_mask`); NaN when it is empty."""
    if not mask.any():
        return math.nan
    return rms(rec[mask], truth[mask])


def breakthrough_delays(rec_fz: np.ndarray, breakthroughs: Sequence[Breakthrough], cap: int) -> np.ndarray:
    """Rendering delay of each breakthrough: from the last sample before the drop to the first showing half of it.

    Parameters
    ----------
    rec_fz : ndarray, shape (n,)
        Rendered axial force, N.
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
    """The false-drop threshold, N: half the median training breakthrough drop, ``fallback_N`` without one.

    Non-finite and non-positive drops are ignored.
    """
    d = np.asarray(training_drops_N, dtype=np.float64)
    d = d[np.isfinite(d) & (d > 0)]
    return 0.5 * float(np.median(d)) if d.size else fallback_N


def _recent_max(x: np.ndarray, w: int) -> np.ndarray:
    """``max(x[i-w:i])`` for each ``i`` (``x[0]`` for ``i = 0``)."""
    padded = np.concatenate([np.full(w, x[0]), x[:-1]])
    return sliding_window_view(padded, w).max(axis=1)


def false_drops(rec_fz: np.ndarray, truth_fz: np.ndarray, threshold_N: float) -> int:
    """Number of rendered drops of axial force the truth did not make (runs of consecutive samples).

    A drop is a fall of ``threshold_N`` (:func:`drop_threshold_N`) within :data:`DROP_WINDOW` samples while the
    truth fell less than half of it, landing at least ``threshold_N / 2`` below the truth.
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
