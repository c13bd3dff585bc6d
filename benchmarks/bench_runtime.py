"""The 1 kHz live runtime on this machine: the loop alone, then the full slave + master on loopback.

Two measurements in one run, each ``--duration-s`` long (60 s by default):

* **baseline — the loop alone**: :class:`telesurg.teleop.Scheduler` ticking
  with no work (sleep, then spin the last 200 µs), in a child process, as the
  research probe ``loop3.py`` does: what this VM gives any 1 kHz Python loop;
* **the full runtime**: ``telesurg slave`` and ``telesurg master`` as two
  processes on loopback (``telesurg teleop --no-netem``: the expert operator,
  PED, PEDA, both session logs written), each ticking its station at 1 kHz.

Printed per process: rate, lateness p50/p99/max, ticks more than 1 ms late
per 10,000, skipped slots, CPU (fraction of one core), and the tick cost of
each stage (poll, station, send; p50/p99) — and the ratios of the full
runtime's lateness and overrun rate to the baseline's.  Targets (issue 10):
>= 999 Hz, p99 lateness <= 100 µs, overruns <= 0.05 %, slave tick <= 250 µs p99.

With ``--realtime`` the full runtime runs a second time with SCHED_FIFO and
the two loops pinned to CPUs 1 and 0 (``telesurg teleop --realtime``).

Run: ``python benchmarks/bench_runtime.py [--duration-s 60] [--realtime] [--out docs/figures/runtime.json]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

_LOOP_ALONE = r"""
import json, sys, time
from telesurg.teleop import Scheduler
s = Scheduler(1e-3, spin_s=2e-4)
n = int(float(sys.argv[1]) * 1000)
cpu0, wall0 = time.process_time(), time.monotonic()
s.start()
for _ in range(n):
    if s.wait().slot >= n:
        break
st = s.stats()
st["cpu_fraction"] = (time.process_time() - cpu0) / (time.monotonic() - wall0)
print(json.dumps(st))
"""


def _loop_alone(duration_s: float) -> dict[str, Any]:
    out = subprocess.run([sys.executable, "-c", _LOOP_ALONE, str(duration_s)], capture_output=True, text=True,
                         check=True, timeout=duration_s + 60)
    return json.loads(out.stdout)


def _full(duration_s: float, realtime: bool) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="telesurg-bench-") as tmp:
        out = subprocess.run([sys.executable, "-m", "telesurg", "teleop", "--no-netem", "--operator", "expert",
                              "--duration-s", str(duration_s), "--linger", "--out", str(Path(tmp) / "run"), "--json",
                              *(["--realtime"] if realtime else [])],
                             capture_output=True, text=True, check=True, timeout=duration_s + 300)
        return json.loads(out.stdout)


def _per_10k(overruns: int, ticks: int) -> float:
    return 1e4 * overruns / ticks if ticks else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=None, help="Also write the figures as JSON here.")
    ap.add_argument("--realtime", action="store_true", help="Also run the full runtime with --realtime "
                                                              "(SCHED_FIFO, pinned).")
    args = ap.parse_args()
    t0 = time.time()
    base = _loop_alone(args.duration_s)
    runs = {"": _full(args.duration_s, False)}
    if args.realtime:
        runs[" (realtime)"] = _full(args.duration_s, True)
    rows = {"loop alone (baseline)": {"rate_hz": base["rate_hz"], "lateness_us": base["lateness_us"],
                                      "overruns_per_10k": _per_10k(base["overruns"], base["ticks"]),
                                      "skipped": base["skipped"], "cpu_fraction": base["cpu_fraction"],
                                      "stage_us": None}}
    for p, (suffix, full) in ((p, r) for r in runs.items() for p in ("master", "slave")):
        ticks = round(full["rate_hz"][p] * full["duration_s"]) if full["duration_s"] else 0
        rows[p + suffix] = {"rate_hz": full["rate_hz"][p], "lateness_us": full["lateness_us"][p],
                   "overruns_per_10k": _per_10k(full["overruns"][p], ticks), "skipped": full["skipped"][p],
                   "cpu_fraction": full["cpu_fraction"][p], "stage_us": full["stage_us"][p]}
    print(f"{'':24s} {'rate Hz':>8s} {'p50 us':>8s} {'p99 us':>8s} {'max us':>9s} {'>1ms/10k':>9s} "
          f"{'skipped':>8s} {'CPU':>6s}")
    for name, r in rows.items():
        late = r["lateness_us"]
        print(f"{name:24s} {r['rate_hz']:8.1f} {late['p50']:8.1f} {late['p99']:8.1f} {late['max']:9.0f} "
              f"{r['overruns_per_10k']:9.1f} {r['skipped']:8d} {r['cpu_fraction']:6.0%}")
    procs = [name for name in rows if name != "loop alone (baseline)"]
    for p in procs:
        st = rows[p]["stage_us"]
        print(f"{p} tick stages (p50 / p99 us): " + ", ".join(
            f"{k} {v['p50']:.0f} / {v['p99']:.0f}" for k, v in st.items()))
    b = rows["loop alone (baseline)"]
    for p in procs:
        r = rows[p]
        print(f"{p} vs the loop alone: p99 lateness x{r['lateness_us']['p99'] / max(b['lateness_us']['p99'], 1e-9):.1f}"
              f", overruns x{r['overruns_per_10k'] / max(b['overruns_per_10k'], 1e-9):.1f}")
    for suffix, full in runs.items():
        print(f"trial{suffix} completed: {full['completed']}, tracking RMS {full['tracking_rms_mm']:.4f} mm, "
              f"force RMS {full['force_rms_N']:.3f} N")
    print(f"({time.time() - t0:.0f} s)")
    if args.out is not None:
        args.out.write_text(json.dumps({"duration_s": args.duration_s, "rows": rows,
                                        "completed": {k or "default": r["completed"] for k, r in runs.items()}},
                                       indent=1) + "\n")


if __name__ == "__main__":
    main()
