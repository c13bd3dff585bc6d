"""PED against the strong baseline, the gated EKF, on a fixed small configuration of Experiment 1's average case.

The gated filter is tuned on the model's training demonstrations (the full grid of Experiment 1, at the
same channel); both predictors are built by the experiments' factory and replay the same impaired force
streams of held-out demonstrations.  The claim is a paired one over the held-out streams, distribution-free: the
sign test's one-sided 97.5 % upper confidence bound on the median of the per-stream differences
``RMS(PED) - RMS(gated)`` lies below zero.  (Not a t interval: on one of these streams the gated filter
renders a corrupted value of ~1e37 N for two samples, the same bit flipped in two consecutive packets of
an unchanged reading, which its two-sample confirmation takes for a real change; one such stream makes
the mean difference meaningless while every other stream still says the same.)
"""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.channel import impair
from telesurg.data import DemoSet
from telesurg.experiments._cell import Cell, impair_with_handshake, with_handshake
from telesurg.experiments._grids import GRIDS
from telesurg.experiments._metrics import rms
from telesurg.experiments._predictors import REFERENCE, build_predictor, tuning_factory
from telesurg.experiments._protocol import stream_rng
from telesurg.experiments._streams import streams_from_demo
from telesurg.model import ExpertModel
from telesurg.predict import run_stream, tune

#: Base seed of the channels (tuning and replay draw disjoint streams from it).
SEED = 11
#: The paper's average case: 12 % of the delivered packets bit-flipped, 10 % Bernoulli loss.
CELL = Cell(0.12, 0.10, "bitflip", "bernoulli")
#: Training streams the gated filter is tuned on (Experiment 1's protocol uses 5).
TUNE_STREAMS = 5


@pytest.fixture(scope="module")
def force_rms(expert_model: ExpertModel, expert_demos: DemoSet, held_out_demos: DemoSet) -> dict[str, np.ndarray]:
    """Force RMS (N) of the gated EKF and PED on each held-out demonstration's force stream, same channel draws."""
    train = [streams_from_demo(d)["force"] for d in expert_demos[:TUNE_STREAMS]]
    period_s = train[0].period_s
    channel = CELL.channel("force", 0.0, period_s)
    tuned = tune(tuning_factory(REFERENCE), [s.truth for s in train], impair_with_handshake(channel),
                 GRIDS["full"]["force"][REFERENCE], stream_rng(SEED, 0), period_s=period_s)
    params = {REFERENCE: {"params": dict(tuned.params)}}
    out: dict[str, list[float]] = {REFERENCE: [], "ped": []}
    for i, demo in enumerate(held_out_demos):
        s = streams_from_demo(demo)["force"]
        imp = with_handshake(impair(s.truth, channel, stream_rng(SEED, 1, i)), s.truth)
        for name in out:
            pred = build_predictor(name, "force", params, expert_model)
            rec = run_stream(pred, imp, s.t_s, aux=s.aux if name == "ped" else None)
            out[name].append(rms(rec, s.truth))
    return {name: np.asarray(v) for name, v in out.items()}


def test_ped_force_rms_is_below_the_tuned_gated_ekf(force_rms: dict[str, np.ndarray]) -> None:
    from scipy.stats import binom

    gated, ped = force_rms[REFERENCE], force_rms["ped"]
    n = ped.size
    assert n == gated.size == 10 and np.all(np.isfinite(gated)) and np.all(np.isfinite(ped))
    diff_N = np.sort(ped - gated)
    # Sign test: under "the median difference is m", #(d_i < m) ~ Binomial(n, 1/2); the k-th smallest
    # difference is a one-sided upper bound for the median at level P(Binomial(n, 1/2) <= k - 1).
    # Level 97.5 % one-sided (the upper end of a two-sided 95 % interval): the 9th of 10 (exactly 98.9 %).
    k = int(np.searchsorted(binom.cdf(np.arange(n + 1), n, 0.5), 0.975)) + 1
    assert k == 9 and binom.cdf(k - 1, n, 0.5) >= 0.975
    assert diff_N[k - 1] < 0.0, (diff_N, ped, gated)

