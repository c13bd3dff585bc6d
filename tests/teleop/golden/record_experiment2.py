"""Record Experiment 2's figures as a golden file (run once, before a refactor of the loop).

``experiment2.json`` was recorded with the inline loop of
``telesurg/sim/_closed_loop.py`` as of commit 9b28048, before it became the
two stations of ``telesurg.teleop``; ``tests/teleop/test_golden.py`` checks
the stations against it.  Re-record only for an intended change of the
study's results.

``python tests/teleop/golden/record_experiment2.py [--standard]`` writes
``experiment2.json`` next to this file: single trials of ``ClosedLoop.run_trial``
for a few (participant, mode, seed) cases on the suite's expert model
(``tests/conftest.py``), the small ``run_assistance`` configuration of
``tests/experiments/test_assistance_run.py`` and, with ``--standard``, the
standard 15 x 5 study (``AssistanceConfig()``).  Floats are written with
``repr`` (JSON round-trips them exactly); traces by their SHA-256.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np

from telesurg.experiments import AssistanceConfig, ProcessExecutor, run_assistance
from telesurg.model import ExpertModel
from telesurg.sim import generate_demonstrations
from telesurg.teleop._closed_loop import ClosedLoop, ClosedLoopConfig
from telesurg.teleop._operator import sample_teleoperator

HERE = Path(__file__).resolve().parent
TRAIN_SEED = 20130401  # tests/conftest.py
#: (participant seed, mode, trial seed, closed-loop settings)
TRIALS = [
    (41, "NA", 7, {}), (41, "HA", 7, {}), (41, "PEDA", 7, {}),
    (5, "NA", 7, {}), (5, "HA", 7, {}), (5, "PEDA", 7, {}),
    (2, "PEDA", 11, {}), (3, "HA", 12, {}), (4, "NA", 13, {}),
]
# Only the study's delays (one tick each way): with a longer feedback delay the stations' operator sees the
# site through the delayed STATE, which the inline loop did not model (it showed the last tick's tip).
SMOKE = {"participants": 6, "trials": 2, "seed": 3}  # tests/experiments/test_assistance_run.py
KEYS = ("PD_mm", "PF_N", "DV_mm", "duration_s", "breakthrough_time_s", "arrest_time_s", "pops_felt", "completed",
        "arrest_cue", "energy_J", "dissipated_J", "assistance_fraction", "passivity_fraction")


def trial_record(res) -> dict:
    m = res.metrics()
    out = {k: m[k] for k in KEYS}
    out["trace_sha256"] = hashlib.sha256(np.ascontiguousarray(res.trace).tobytes()).hexdigest()
    return out


def study_record(result) -> dict:
    return {
        "means": result.means,
        "trials": [{k: r[k] for k in ("participant", "group", "trial", "PD_mm", "PF_N", "DV_mm")}
                   for r in result.trials],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--standard", action="store_true", help="also the standard 15 x 5 study (minutes)")
    args = ap.parse_args()
    model = ExpertModel().fit(generate_demonstrations(15, np.random.default_rng(TRAIN_SEED)))
    loops: dict = {}
    trials = []
    for pseed, mode, tseed, settings in TRIALS:
        key = tuple(sorted(settings.items()))
        if key not in loops:
            loops[key] = ClosedLoop(model, ClosedLoopConfig(**settings))
        who = sample_teleoperator(np.random.default_rng(pseed))
        res = loops[key].run_trial(who, mode, np.random.default_rng(tseed))
        trials.append({"participant_seed": pseed, "mode": mode, "trial_seed": tseed, "config": settings,
                       **trial_record(res)})
    out = {"trials": trials}
    out["smoke_study"] = {"config": SMOKE, **study_record(
        run_assistance(AssistanceConfig(**SMOKE, expert_model=model), executor=ProcessExecutor(2)))}
    path = HERE / "experiment2.json"
    if args.standard:
        out["standard_study"] = study_record(run_assistance(AssistanceConfig(), executor=ProcessExecutor(2)))
    elif path.exists():
        old = json.loads(path.read_text())
        if "standard_study" in old:
            out["standard_study"] = old["standard_study"]
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
