"""Closed-loop speed: one 1 kHz tick of the full chain, and the whole Experiment 2.

Each figure is printed next to a named baseline measured in the same run:

* one tick of the full chain -- the master station (PEDA rendering with its
  GMR query, the passivity guard, the simulated operator and hand, master IK
  and the mapping) and the slave station (the command's IK targets, the DLS
  IK, forward kinematics, the layered tissue, the sensed state), joined by
  the in-process channel -- (median over a whole PEDA trial) against the slave IK call alone (tracking a moving
  target, one call per tick) and the GMR query alone; target <= 200 us;
* the whole study (15 participants x 5 trials, default executor: one process
  per CPU) against the ideal parallel time, 75 x one trial measured serially
  / workers; target <= 120 s on 2 cores.

Run: ``python benchmarks/bench_closed_loop.py`` (``--quick`` skips the full
study and runs 6 x 2 instead).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from telesurg.experiments import AssistanceConfig, ProcessExecutor, SerialExecutor, run_assistance
from telesurg.kinematics import SLAVE_READY_Q
from telesurg.model import ExpertModel
from telesurg.sim import generate_demonstrations
from telesurg.teleop import ClosedLoop
from telesurg.teleop._operator import sample_teleoperator

TARGET_STEP_US = 200.0
TARGET_STUDY_S = 120.0


def timed(fn, n: int) -> np.ndarray:
    ts = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn(i)
        ts[i] = clock() - t0
    return ts / 1e3  # microseconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="a 6 x 2 study instead of 15 x 5")
    args = ap.parse_args()

    model = ExpertModel().fit(generate_demonstrations(15, np.random.default_rng(2013)))
    loop = ClosedLoop(model)
    who = sample_teleoperator(np.random.default_rng(5))

    # --- one tick of the full chain --------------------------------------------------------
    steps: list[int] = []
    t0 = time.perf_counter()
    trial = loop.run_trial(who, "PEDA", np.random.default_rng(7), step_times_ns=steps)
    one_trial_s = time.perf_counter() - t0
    tick = np.asarray(steps) / 1e3

    # --- baselines: the slave IK alone, the GMR query alone ---------------------------------
    _, p0, r0 = loop.slave_target(loop.hand_from_tip_mm(np.array([0.0, 0.0, -10.0])))
    q_sec = np.array(SLAVE_READY_Q)
    q = [np.array(SLAVE_READY_Q)]
    for _ in range(50):  # converge onto the start pose first
        q[0] = loop.ik.solve(p0, r0, q[0], q_sec).q
    target = p0.copy()

    def ik_call(i: int) -> None:
        target[:] = p0 + np.array([0.003 * np.sin(6e-4 * i), 0.002 * np.sin(9e-4 * i), 3.5e-6 * i])
        q[0] = loop.ik.solve_unchecked(target, r0, q[0], q_sec).q

    n = min(len(steps), 20_000)
    ik = timed(ik_call, n)
    out = np.empty(model.query_size)
    depths = np.random.default_rng(0).uniform(0.0, 45.0, n)
    gmr = timed(lambda i: model.query_into(depths[i], out), n)
    print(f"one 1 kHz tick of the full chain, PEDA trial of {trial.duration_s:.1f} s simulated ({len(steps)} ticks)")
    print(f"  {'':34s}{'median µs':>10s}{'p99 µs':>10s}{'ratio':>8s}")
    print(f"  {'full chain (operator..assistance)':34s}{np.median(tick):10.1f}{np.percentile(tick, 99):10.1f}"
          f"{'':>8s}")
    print(f"  {'baseline: slave DLS IK call':34s}{np.median(ik):10.1f}{np.percentile(ik, 99):10.1f}"
          f"{np.median(tick) / np.median(ik):8.2f}")
    print(f"  {'baseline: GMR query_into':34s}{np.median(gmr):10.1f}{np.percentile(gmr, 99):10.1f}"
          f"{np.median(tick) / np.median(gmr):8.1f}")
    verdict = "meets" if np.median(tick) <= TARGET_STEP_US else "MISSES"
    print(f"  target <= {TARGET_STEP_US:.0f} µs median: {verdict}; one trial serially: {one_trial_s:.2f} s "
          f"({1e6 * one_trial_s / len(steps):.1f} µs per tick all in)")

    # --- the whole study -------------------------------------------------------------------
    cfg = AssistanceConfig(participants=6, trials=2) if args.quick else AssistanceConfig()
    workers = os.cpu_count() or 1
    executor = ProcessExecutor(workers) if workers > 1 else SerialExecutor()
    t0 = time.perf_counter()
    result = run_assistance(cfg, executor=executor)
    study_s = time.perf_counter() - t0
    n_trials = cfg.participants * cfg.trials
    ideal = n_trials * one_trial_s / workers
    print(f"\nExperiment 2, {cfg.participants} x {cfg.trials} = {n_trials} trials on {executor!r}")
    print(f"  total {study_s:.1f} s (expert model {result.seconds['model']:.1f} s, trials "
          f"{result.seconds['trials']:.1f} s)")
    print(f"  baseline: ideal parallel time {n_trials} x {one_trial_s:.2f} s / {workers} = {ideal:.1f} s; "
          f"ratio {study_s / ideal:.2f}")
    if not args.quick:
        verdict = "meets" if study_s <= TARGET_STUDY_S else "MISSES"
        print(f"  target <= {TARGET_STUDY_S:.0f} s on 2 cores: {verdict}")


if __name__ == "__main__":
    main()
