"""The delay sweep's force stream with prediction ahead of the delay (:func:`run`; ``docs/experiments.md``).

The delay sweep's own predictors are not told a sample's age.  Here the master is: each received force sample
carries its sequence number, so the master knows when it was sent and, from its own depth record, the depth
it was at then (:class:`~telesurg.predict.AheadForcePredictor`).  Every seed, stream and channel are the
delay sweep's (same protocol, same random streams, same cells), so ``hold`` and ``ped`` reproduce its force
scores; the new methods are

* ``ahead_ped``: ``f_t = f_s + E[f_t - f_s | f_s,z, z_t - z_s, z_s]`` by the expert model's GMR;
* ``ahead_slope``: ``f_t = f_s + b (z_t - z_s)``, a depth-local slope, no expert model; its window and
  extrapolation cap are tuned per seed and delay on the seed's *training* streams (channel stream
  ``(r, 7, cell)``), never on the scored ones.

Scores per seed, cell and predictor: RMS over the stream, within ``±puncture_window_s`` of a true
breakthrough, over the lagged breakthrough windows (from ``puncture_window_s`` before a breakthrough to
``delay + puncture_window_s`` after it, where a lagging receiver still shows the old force), and outside
those lagged windows.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from telesurg.channel import impair
from telesurg.errors import ConfigError
from telesurg.experiments import _metrics as metrics
from telesurg.experiments._cell import Cell, with_handshake
from telesurg.experiments._delay import DelayConfig
from telesurg.experiments._exec import Executor, SerialExecutor
from telesurg.experiments._predictors import build_predictor
from telesurg.experiments._prepare import PrepareTask, _split, prepare_seed
from telesurg.experiments._protocol import Protocol, stream_rng
from telesurg.experiments._run_cells import CellsTask, _impaired
from telesurg.experiments._stats import mean_ci, paired_difference
from telesurg.experiments._streams import Breakthrough, Stream, streams_from_demo
from telesurg.experiments._sweep import ProgressFn, base_seed_from
from telesurg.model import ExpertModel, model_from_dict
from telesurg.predict import AheadForcePredictor, Predictor, ahead_aux, run_stream
from telesurg.predict._tuning import _pooled_rms

__all__ = ["AHEAD_PREDICTORS", "AHEAD_REFERENCE", "AHEAD_SCORES", "SLOPE_GRIDS", "AheadResult", "ahead_predictor",
           "lagged_mask", "run"]

#: The force predictors scored, in table order.
AHEAD_PREDICTORS: tuple[str, ...] = ("hold", "ped", "ahead_ped", "ahead_slope")
#: Every paired difference is taken against the hold.
AHEAD_REFERENCE = "hold"
#: The scores (per seed, cell and predictor), RMS in newtons.
AHEAD_SCORES: tuple[str, ...] = ("rms", "puncture_rms", "lagged_rms", "rest_rms")
#: The slope's tuning grids (``"full"``, ``"smoke"``): window (samples) x extrapolation cap (mm).
SLOPE_GRIDS: dict[str, dict[str, tuple[float, ...]]] = {
    "full": {"window": (20, 100), "max_ahead_mm": (0.1, 0.3, 1.0, math.inf)},
    "smoke": {"window": (20,), "max_ahead_mm": (0.3,)},
}
#: Key of the slope's tuning channel in the randomness scheme: ``(r, 7, cell)``.
_TUNE_KEY = 7


def ahead_predictor(name: str, model: ExpertModel | None, slope_params: Mapping[str, Any] | None = None) -> Predictor:
    """Force predictor ``name`` of :data:`AHEAD_PREDICTORS` (``hold`` and ``ped`` from the sweep's registry).

    Raises
    ------
    ConfigError
        On an unknown name.
    """
    if name in ("hold", "ped"):
        if model is None and name == "ped":
            raise ConfigError("predictor 'ped' needs the expert model")
        return build_predictor(name, "force", {}, model)  # type: ignore[arg-type]
    if name == "ahead_ped":
        return AheadForcePredictor(model, method="expert", name=name)
    if name == "ahead_slope":
        return AheadForcePredictor(method="slope", name=name, **dict(slope_params or {}))
    raise ConfigError(f"unknown predictor {name!r}; known: {AHEAD_PREDICTORS}")


def _protocol(config: DelayConfig, base_seed: int) -> Protocol:
    """The delay sweep's protocol, force stream only.

    Its seeds, streams and channels are the sweep's; no tuned baseline is scored here (``hold`` and PED's
    force predictor are untuned), so the protocol tunes only its reference, on the smoke grid.
    """
    return replace(config.protocol(base_seed), predictors=("hold", "ekf_gated"), streams=("force",), tuning="smoke")


@dataclass(frozen=True)
class _SeedTask:
    protocol: Protocol
    replicate: int
    cells: dict[str, tuple[Cell, ...]]  # operator -> cells
    slope_grid: dict[str, tuple[float, ...]]


@dataclass(frozen=True)
class _SeedOutput:
    replicate: int
    scores: dict[str, np.ndarray]  # "operator/score" -> (n_cells, n_predictors)
    slope_params: list[dict[str, float]]  # per cell of the first operator
    slope_table: list[list[dict[str, float]]]
    seconds: float


def _render(pred: Predictor, s: Stream, imp: Any) -> np.ndarray:
    aux = ahead_aux(s.aux, imp, s.t_s) if isinstance(pred, AheadForcePredictor) else s.aux
    return run_stream(pred, imp, s.t_s, aux=aux, y0=s.truth[0])


def _tune_slope(task: _SeedTask, train: Sequence[Stream], cells: tuple[Cell, ...]
                ) -> tuple[list[dict[str, float]], list[list[dict[str, float]]]]:
    """Per cell, the grid setting with the lowest pooled RMS on the training streams (first of ties)."""
    names = list(task.slope_grid)
    points = list(itertools.product(*(task.slope_grid[k] for k in names)))
    best, tables = [], []
    for c, cell in enumerate(cells):
        rng = stream_rng(task.protocol.base_seed, task.replicate, _TUNE_KEY, c)
        imps = [with_handshake(impair(s.truth, cell.channel("force", 0.0, s.period_s), rng), s.truth) for s in train]
        table = []
        for point in points:
            params = dict(zip(names, point, strict=True))
            recs = [_render(ahead_predictor("ahead_slope", None, params), s, imp)
                    for s, imp in zip(train, imps, strict=True)]
            table.append({**params, "rms": _pooled_rms(recs, [s.truth for s in train])})
        i = min(range(len(points)), key=lambda j: table[j]["rms"])
        best.append({k: table[i][k] for k in names})
        tables.append(table)
    return best, tables


def lagged_mask(n: int, breakthroughs: Sequence[Breakthrough], half_width: int, lag: int) -> np.ndarray:
    """Mask (n,) of the ticks from ``half_width`` before a breakthrough to ``lag + half_width`` after it.

    A receiver ``lag`` ticks behind shows the force before the drop for ``lag`` ticks after it: the
    breakthrough's error under delay sits there, not only within ``half_width`` of the drop.
    """
    mask = np.zeros(n, dtype=bool)
    for b in breakthroughs:
        mask[max(0, b.index - half_width) : min(n, b.index + lag + half_width + 1)] = True
    return mask


def _scores(rec: np.ndarray, s: Stream, pr: Protocol, delay_ms: float) -> list[float]:
    """:data:`AHEAD_SCORES` of one rendering."""
    half = int(round(pr.puncture_window_s / s.period_s))
    near = metrics.puncture_mask(s.n, s.breakthroughs, half)
    lagged = lagged_mask(s.n, s.breakthroughs, half, int(round(delay_ms / 1e3 / s.period_s)))
    return [metrics.rms(rec, s.truth), metrics.puncture_rms(rec, s.truth, near),
            metrics.puncture_rms(rec, s.truth, lagged), metrics.puncture_rms(rec, s.truth, ~lagged)]


def _run_seed(task: _SeedTask) -> _SeedOutput:
    """One seed: the sweep's phase 1, the slope's tuning, every operator's cells (BLAS on one thread)."""
    with threadpool_limits(limits=1):
        t0 = time.perf_counter()
        pr, r = task.protocol, task.replicate
        prepared = prepare_seed(PrepareTask(pr, r))
        model = model_from_dict(prepared.model)
        train_demos = _split(PrepareTask(pr, r))[0]
        train = [streams_from_demo(d)["force"] for d in train_demos[: pr.tune_streams]]
        first = next(iter(task.cells.values()))
        slope_params, slope_table = _tune_slope(task, train, first)
        scores: dict[str, np.ndarray] = {}
        for op, cells in task.cells.items():
            if cells != first:
                raise ConfigError("every operator must have the same cells (the slope is tuned once per cell)")
            s = prepared.streams[op]["force"]
            ct = CellsTask(pr, r, op, "force", s, prepared.model, prepared.tuned["force"], cells,
                           prepared.drop_threshold_N)
            imps = _impaired(ct)  # the delay sweep's channel draws, cell by cell
            arr = np.empty((len(AHEAD_SCORES), len(cells), len(AHEAD_PREDICTORS)))
            for c, (cell, imp) in enumerate(zip(cells, imps, strict=True)):
                for j, name in enumerate(AHEAD_PREDICTORS):
                    rec = _render(ahead_predictor(name, model, slope_params[c]), s, imp)
                    arr[:, c, j] = _scores(rec, s, pr, cell.delay_ms)
            for k, score in enumerate(AHEAD_SCORES):
                scores[f"{op}/{score}"] = arr[k]
        return _SeedOutput(r, scores, slope_params, slope_table, time.perf_counter() - t0)


@dataclass(frozen=True, eq=False)
class AheadResult:
    """Outcome of :func:`run`.

    Attributes
    ----------
    config : DelayConfig
        The delay sweep configuration whose force stream was scored (its ``predictors``, ``streams`` and
        ``tuning`` are not used).
    scores : dict
        ``operator -> score -> ndarray (n_seeds, n_cells, n_predictors)``, scores :data:`AHEAD_SCORES`,
        predictors :data:`AHEAD_PREDICTORS`, cells ``config.cells()``.
    slope_params : list
        Per seed, per cell: the slope's tuned ``{"window", "max_ahead_mm"}``.
    slope_tables : list
        Per seed, per cell: every grid setting's training RMS.
    """

    config: DelayConfig
    base_seed: int
    slope_grid: dict[str, tuple[float, ...]]
    scores: dict[str, dict[str, np.ndarray]]
    slope_params: list[list[dict[str, float]]]
    slope_tables: list[list[list[dict[str, float]]]]
    seconds: dict[str, float] = field(default_factory=dict)

    def summary(self, operator: str = "expert") -> list[dict[str, Any]]:
        """Per delay: each predictor's mean score with its 95 % CI, and each one's paired difference vs hold.

        A window score is averaged over the seeds whose stream has a breakthrough (``<score>_n_seeds``).
        """
        sc = self.scores[operator]
        ref = AHEAD_PREDICTORS.index(AHEAD_REFERENCE)
        rows = []
        for c, cell in enumerate(self.config.cells(operator)):
            row: dict[str, Any] = {"delay_ms": cell.delay_ms, "jitter": cell.jitter, "loss": cell.loss}
            for score in AHEAD_SCORES:
                a = sc[score][:, c, :]
                a = a[np.all(np.isfinite(a), axis=1)]  # a window score is NaN on a seed without breakthroughs
                row[f"{score}_n_seeds"] = int(a.shape[0])
                if not a.shape[0]:
                    continue
                row[f"{score}_N"] = {p: mean_ci(a[:, j]).to_dict() for j, p in enumerate(AHEAD_PREDICTORS)}
                row[f"{score}_vs_hold_N"] = {p: paired_difference(a[:, j], a[:, ref]).to_dict()
                                             for j, p in enumerate(AHEAD_PREDICTORS) if j != ref}
            rows.append(row)
        return rows

    def to_dict(self) -> dict[str, Any]:
        """The result as JSON: configuration, per-operator summaries, tuned slopes and raw per-seed scores."""
        def nested(a: np.ndarray) -> Any:
            return [nested(x) for x in a] if a.ndim else (float(a) if math.isfinite(float(a)) else None)

        return {
            "experiment": "delay_ahead",
            "config": self.config.to_dict(),
            "base_seed": self.base_seed,
            "predictors": list(AHEAD_PREDICTORS),
            "reference": AHEAD_REFERENCE,
            "scored_against": "current truth (the force being sent at the receive tick)",
            "slope_grid": {k: [None if math.isinf(v) else v for v in vs] for k, vs in self.slope_grid.items()},
            "cells": {op: self.summary(op) for op in self.scores},
            "slope_params": [[{k: (None if math.isinf(v) else v) for k, v in p.items()} for p in seed]
                             for seed in self.slope_params],
            "raw": {op: {k: nested(v) for k, v in d.items()} for op, d in self.scores.items()},
            "seconds": self.seconds,
        }


def run(
    config: DelayConfig,
    rng: np.random.Generator | int,
    *,
    executor: Executor | None = None,
    progress: ProgressFn | None = None,
) -> AheadResult:
    """Score the force stream of the delay sweep with prediction ahead of the delay (module notes).

    Parameters
    ----------
    config : DelayConfig
        Delays, jitter, loss, seeds, demonstrations, ``kmax``, operators and ``delay_cap_s`` are used; the
        slope's grid is :data:`SLOPE_GRIDS` ``[config.tuning]``.
    rng : numpy.random.Generator or int
        The base seed, as for :func:`telesurg.experiments.run_delay` (the same seed gives the same streams
        and channels).
    executor : Executor, optional
        One task per seed; default serial.
    progress : callable, optional
        ``progress(done, total)`` after each seed.

    Raises
    ------
    ConfigError
        On an invalid configuration.
    """
    if not isinstance(config, DelayConfig):
        raise ConfigError(f"config must be a DelayConfig, got {type(config).__name__}")
    base = base_seed_from(rng)
    pr = _protocol(config, base)
    pr.validate()
    grid = SLOPE_GRIDS[config.tuning]
    cells = {op: config.cells(op) for op in config.operators}
    ex = executor if executor is not None else SerialExecutor()
    t0 = time.perf_counter()
    outs: list[_SeedOutput] = ex.map(_run_seed, [_SeedTask(pr, r, cells, grid) for r in range(config.seeds)],
                                     progress)
    scores = {op: {k: np.stack([o.scores[f"{op}/{k}"] for o in outs]) for k in AHEAD_SCORES}
              for op in config.operators}
    return AheadResult(config=config, base_seed=base, slope_grid=grid, scores=scores,
                       slope_params=[o.slope_params for o in outs], slope_tables=[o.slope_table for o in outs],
                       seconds={"total": time.perf_counter() - t0,
                                "per_seed": float(np.mean([o.seconds for o in outs]))})
