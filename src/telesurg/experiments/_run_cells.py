"""Phase 2 of a sweep, one task per (seed, stream kind, operator): every cell's channel, every predictor, the scores.

All predictors of a cell see the same impaired stream, and all cells of a task share one channel random
stream (``docs/experiments.md``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from telesurg.channel import ImpairedStream, impair
from telesurg.experiments import _metrics as metrics
from telesurg.experiments._cell import Cell, parse_loss_model, with_handshake
from telesurg.experiments._predictors import build_predictor, uses_aux
from telesurg.experiments._protocol import OPERATORS, Protocol, stream_rng
from telesurg.experiments._streams import STREAM_KINDS, Stream
from telesurg.model import ExpertModel, model_from_dict
from telesurg.predict import run_batch

__all__ = ["CellsOutput", "CellsTask", "run_cells"]

#: Lanes of one batched predictor run (memory against speed; results do not depend on it).
_MAX_LANES = 2048


@dataclass(frozen=True)
class CellsTask:
    """Phase 2: every cell for one (seed, stream kind, operator) (an executor task).

    Parameters
    ----------
    stream : Stream
        The held-out trajectory's stream of ``kind``.
    model : dict
        The seed's expert model, as ``model_to_dict()``.
    tuned : dict
        ``mode -> predictor -> {"params", "rms"}`` for this stream kind.
    drop_threshold_N : float
        The seed's false-drop threshold.
    """

    protocol: Protocol
    replicate: int
    operator: str
    kind: str
    stream: Stream
    model: dict[str, Any]
    tuned: dict[str, dict[str, dict[str, Any]]]
    cells: tuple[Cell, ...]
    drop_threshold_N: float


@dataclass(frozen=True)
class CellsOutput:
    """Per-cell, per-predictor scores of one stream of one seed.

    Arrays are indexed ``[cell, predictor]`` (predictors in the protocol's
    order); ``delay_samples`` is ``[cell, predictor, breakthrough]``.
    ``false_drops`` and ``delay_samples`` are NaN-filled for the position stream.
    """

    replicate: int
    operator: str
    kind: str
    rms: np.ndarray
    puncture_rms: np.ndarray
    false_drops: np.ndarray
    delay_samples: np.ndarray
    realised_loss: np.ndarray
    realised_error: np.ndarray
    n_samples: int
    seconds: dict[str, float] = field(default_factory=dict)
    gap_rms: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


def run_cells(task: CellsTask) -> CellsOutput:
    """Phase 2 of one (seed, stream, operator) (a top-level function: spawn- and Dask-safe; BLAS on one thread)."""
    with threadpool_limits(limits=1):
        return _run_cells(task)


def _impaired(task: CellsTask) -> list[ImpairedStream]:
    """Every cell's impaired stream (with the handshake), from the task's one channel stream."""
    pr, s = task.protocol, task.stream
    oi, ki = OPERATORS.index(task.operator), STREAM_KINDS.index(task.kind)
    # the outage starts uniformly between skin contact and the end of the stream (minus its length)
    u_outage = float(stream_rng(pr.base_seed, task.replicate, 4, oi, ki).random())
    imps = []
    for cell in task.cells:
        lm, ms = parse_loss_model(cell.loss_model)
        span = max(0.0, (s.n - s.contact) * s.period_s - (ms / 1e3 if lm == "outage" else 0.0))
        start = s.contact * s.period_s + u_outage * span
        rng = stream_rng(pr.base_seed, task.replicate, 3, oi, ki)
        imps.append(with_handshake(impair(s.truth, cell.channel(task.kind, start, s.period_s), rng), s.truth))
    return imps


def _reconstruct(task: CellsTask, name: str, model: ExpertModel, imps: list[ImpairedStream]) -> list[np.ndarray]:
    """Predictor ``name``'s rendering of every cell's stream, one batched run per tuning mode."""
    s = task.stream
    by_mode: dict[str, list[int]] = {}
    for c, cell in enumerate(task.cells):
        by_mode.setdefault(cell.tuning_mode, []).append(c)
    out: list[np.ndarray] = [np.empty(0)] * len(task.cells)
    for mode, idx in by_mode.items():
        pred = build_predictor(name, task.kind, task.tuned[mode], model)
        # the compiled kernels, bit-identical to run_stream
        recs_mode = run_batch(pred, [imps[c] for c in idx], s.t_s, max_lanes=_MAX_LANES,
                              aux=[s.aux] * len(idx) if uses_aux(name) else None)
        for c, rec in zip(idx, recs_mode, strict=True):
            out[c] = rec
    return out


def _run_cells(task: CellsTask) -> CellsOutput:
    pr, s = task.protocol, task.stream
    model = model_from_dict(task.model)
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    imps = _impaired(task)
    seconds["impair"] = time.perf_counter() - t0
    recs: dict[str, list[np.ndarray]] = {}
    for name in pr.predictors:
        t0 = time.perf_counter()
        recs[name] = _reconstruct(task, name, model, imps)
        seconds[name] = time.perf_counter() - t0

    n, nc, npred = s.n, len(task.cells), len(pr.predictors)
    half = int(round(pr.puncture_window_s / s.period_s))
    mask = metrics.puncture_mask(n, s.breakthroughs, half)
    cap = int(round(pr.delay_cap_s / s.period_s))
    nb = len(s.breakthroughs)
    rms = np.empty((nc, npred))
    prms = np.empty((nc, npred))
    grms = np.empty((nc, npred))
    fdrops = np.full((nc, npred), np.nan)
    delays = np.full((nc, npred, nb), np.nan)
    for c in range(nc):
        gaps = metrics.gap_mask(imps[c])
        for j, name in enumerate(pr.predictors):
            rec = recs[name][c]
            rms[c, j] = metrics.rms(rec, s.truth)
            prms[c, j] = metrics.puncture_rms(rec, s.truth, mask)
            grms[c, j] = metrics.puncture_rms(rec, s.truth, gaps)
            if task.kind == "force":
                fdrops[c, j] = metrics.false_drops(rec[:, 2], s.truth[:, 2], task.drop_threshold_N)
                delays[c, j] = metrics.breakthrough_delays(rec[:, 2], s.breakthroughs, cap)
    return CellsOutput(
        replicate=task.replicate, operator=task.operator, kind=task.kind, rms=rms, puncture_rms=prms,
        false_drops=fdrops, delay_samples=delays,
        realised_loss=np.array([i.stats.loss_rate for i in imps]),
        realised_error=np.array([i.stats.error_rate for i in imps]),
        n_samples=n, seconds=seconds, gap_rms=grms,
    )
