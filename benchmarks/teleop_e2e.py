"""End to end on loopback: PED, the tuned gated EKF and hold filling what a lossy, erroneous link loses.

Each run is ``telesurg teleop``: slave, ``netem`` and master as three
processes, the simulated expert operator inserting the trocar to the end of
the trial, PEDA feedback, both session logs.  The conditions are Experiment
1's average case (10 % loss each way, 12 % of the sent values corrupted at the
source) and a clean link; every predictor sees the same patient, operator and
impairment draws (``--seed``).  Reported per run, from the two logs on one
clock (:func:`telesurg.teleop.compare_sessions`):

* ``tracking_rms_mm`` -- the slave's tip against the master's latest command;
* ``prediction_rms_mm`` -- what the slave followed against the master's latest command;
* ``force_rms_N`` -- the force the master rendered from against the slave's latest sensed force;

and whether the trocar went through, the deepest point, HOLDs and the loop rates.

Run: ``python benchmarks/teleop_e2e.py [--seeds 1] [--out docs/figures/teleop-e2e.json]`` (about 25 s a run).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

CONDITIONS = {"clean": {"loss": 0.0, "inject_error": 0.0}, "10% loss, 12% error": {"loss": 0.10, "inject_error": 0.12}}
PREDICTORS = ("ped", "ekf_gated", "hold")


def run_once(predictor: str, loss: float, inject_error: float, seed: int, out: Path) -> dict[str, Any]:
    """One ``telesurg teleop`` run; its JSON object."""
    proc = subprocess.run(
        [sys.executable, "-m", "telesurg", "teleop", "--operator", "expert", "--predictor", predictor,
         "--loss", str(loss), "--inject-error", str(inject_error), "--seed", str(seed), "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=300, check=True)
    return json.loads(proc.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="telesurg-e2e-") as tmp:
        for seed in range(args.seed0, args.seed0 + args.seeds):
            for cond, c in CONDITIONS.items():
                for p in PREDICTORS:
                    r = run_once(p, c["loss"], c["inject_error"], seed, Path(tmp) / f"{seed}-{cond[:5]}-{p}")
                    holds = sum(1 for t in r["safety"] if t["to"] == "HOLD")
                    row = {"seed": seed, "condition": cond, "predictor": p, "completed": r["completed"],
                           "tracking_rms_mm": r["tracking_rms_mm"], "prediction_rms_mm": r["prediction_rms_mm"],
                           "force_rms_N": r["force_rms_N"], "max_depth_mm": r["max_depth_mm"],
                           "peak_force_N": r["peak_force_N"], "holds": holds,
                           "faults": sum(1 for t in r["safety"] if t["to"] == "FAULT"),
                           "rate_hz": r["rate_hz"], "lateness_p99_us": {k: (v or {}).get("p99")
                                                                         for k, v in r["lateness_us"].items()},
                           "netem_lost": {d: (r.get("netem") or {}).get(d, {}).get("lost")
                                          for d in ("to_slave", "to_master")},
                           "duration_s": r["duration_s"]}
                    rows.append(row)
                    print(f"seed {seed} {cond:20s} {p:10s} completed {row['completed']!s:5s} tracking "
                          f"{row['tracking_rms_mm']:.4f} mm  prediction {row['prediction_rms_mm']:.4f} mm  force "
                          f"{row['force_rms_N']:.3f} N  depth {row['max_depth_mm']:.1f} mm  HOLDs {holds}  "
                          f"rate {r['rate_hz']['master']:.0f}/{r['rate_hz']['slave']:.0f} Hz", flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps({"rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
