"""Transmission-experiment speed: cost per predicted sample, and the grid's wall time.

Each figure is printed next to a named baseline measured in the same run:

* cost per sample of every predictor on the same impaired stream (a held-out
  expert insertion at 12 % bitflip errors and 10 % Bernoulli loss, one
  ``step`` per 1 kHz tick), median and p99 over ticks, as a ratio to the
  zero-order hold (``hold``), the cheapest possible receiver;
* the same per-sample cost through the compiled kernels that the
  experiments and the tuning run (:func:`telesurg.predict.run_batch`), as a
  ratio to the same predictor's ``step``;
* wall time of a transmission configuration (default: the full grid) on
  ``--workers`` local processes, as a ratio to the smoke configuration the
  tests use, run serially in the same session.

Run: ``python benchmarks/bench_transmission.py`` (``--grid quick`` for the
``telesurg demo`` configuration instead of the full grid, ``--grid smoke``
for the smoke configuration alone, ``--grid none`` to time only the
predictors).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from telesurg.channel import BernoulliLoss, ChannelConfig, Corruption, impair
from telesurg.experiments import (
    PREDICTORS,
    TransmissionConfig,
    make_executor,
    run_transmission,
    streams_from_demo,
)
from telesurg.experiments._protocol import build_predictor
from telesurg.experiments._replay import REPLAY_PARAMS
from telesurg.model import ExpertModel
from telesurg.predict import run_batch
from telesurg.sim import generate_demonstrations


def per_sample_us(pred, imp, t: np.ndarray, aux: np.ndarray | None) -> np.ndarray:
    """Microseconds of each ``step`` call over one stream."""
    rows = list(imp.received)
    flags = imp.arrived.tolist()
    times = t.tolist()
    out = np.empty(len(times))
    pred.reset(imp.received[0] if flags[0] else np.zeros(imp.received.shape[1]), times[0])
    clock = time.perf_counter_ns
    step = pred.step
    for i, ti in enumerate(times):
        y = rows[i] if flags[i] else None
        a = aux[i] if aux is not None else None
        t0 = clock()
        step(ti, y, a)
        out[i] = clock() - t0
    return out / 1e3


def compiled_us(pred, imp, t: np.ndarray, aux: np.ndarray | None, n_streams: int = 16) -> float:
    """Microseconds per sample of :func:`run_batch` on ``n_streams`` copies of one stream (best of 5)."""
    streams = [imp] * n_streams
    auxes = [aux] * n_streams if aux is not None else None
    run_batch(pred, streams[:1], t, aux=auxes[:1] if auxes else None)  # compile / load the kernels
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        run_batch(pred, streams, t, aux=auxes)
        best = min(best, time.perf_counter() - t0)
    return best / (n_streams * len(t)) * 1e6


def bench_predictors() -> None:
    demos = generate_demonstrations(10, np.random.default_rng(2013))
    model = ExpertModel().fit(demos[:9])
    model.warm_up()
    streams = streams_from_demo(demos[9])
    compiled: dict[str, dict[str, tuple[float, float]]] = {}
    print("cost per predicted sample (µs), held-out expert insertion, 12% bitflip errors, 10% loss")
    print(f"  {'stream':10s}{'predictor':12s}{'median':>9s}{'p99':>9s}{'× hold':>9s}")
    for kind, s in streams.items():
        cfg = ChannelConfig(loss=BernoulliLoss(0.10), corruption=Corruption(0.12, "bitflip"))
        imp = impair(s.truth, cfg, np.random.default_rng(0))
        params = {name: {"params": p} for name, p in REPLAY_PARAMS[kind]["bitflip"].items()}
        med = {}
        for name in PREDICTORS:
            pred = build_predictor(name, kind, params, model)
            per_sample_us(pred, imp, s.t_s, s.aux if name == "ped" else None)  # warm caches
            us = per_sample_us(pred, imp, s.t_s, s.aux if name == "ped" else None)
            med[name] = float(np.median(us))
            print(f"  {kind:10s}{name:12s}{med[name]:9.2f}{np.percentile(us, 99):9.2f}{med[name] / med['hold']:9.1f}")
        compiled[kind] = {name: (compiled_us(build_predictor(name, kind, params, model), imp, s.t_s,
                                             s.aux if name == "ped" else None), med[name]) for name in PREDICTORS}
    print("\nthe same streams through the compiled kernels (run_batch: what experiments and tuning run),"
          " µs per sample, best of 5 runs of 16 streams,\nas a ratio to the same predictor's step() median above")
    print(f"  {'stream':10s}{'predictor':12s}{'compiled':>9s}{'step/comp':>10s}")
    for kind, rows in compiled.items():
        for name, (us, step_us) in rows.items():
            print(f"  {kind:10s}{name:12s}{us:9.3f}{step_us / us:10.1f}")


def bench_grid(grid: str, workers: int, seeds: int | None) -> None:
    from dataclasses import replace

    t0 = time.perf_counter()
    run_transmission(TransmissionConfig.smoke(), 0)
    smoke_s = time.perf_counter() - t0
    print(f"\nsmoke configuration (the tests'), serial: {smoke_s:.1f} s")
    if grid == "smoke":
        return
    cfg = TransmissionConfig() if grid == "full" else TransmissionConfig.quick()
    if seeds is not None:
        cfg = replace(cfg, seeds=seeds)
    n_cells = len(cfg.cells("expert")) + (len(cfg.cells("novice")) if "novice" in cfg.operators else 0)
    t0 = time.perf_counter()
    res = run_transmission(cfg, 0, executor=make_executor(workers))
    grid_s = time.perf_counter() - t0
    print(f"{grid} grid ({cfg.seeds} seeds × {n_cells} cells × {len(cfg.streams)} streams × "
          f"{len(cfg.predictors)} predictors), --workers {workers}: {grid_s:.0f} s "
          f"= {grid_s / smoke_s:.1f} × smoke  (prepare {res.seconds['prepare']:.0f} s, "
          f"cells {res.seconds['cells']:.0f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grid", choices=("full", "quick", "smoke", "none"), default="full",
                    help="which configuration to time after the smoke one (none: predictors only)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=None, help="override the grid's number of seeds")
    args = ap.parse_args()
    bench_predictors()
    if args.grid != "none":
        bench_grid(args.grid, args.workers, args.seeds)


if __name__ == "__main__":
    main()
