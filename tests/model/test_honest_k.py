"""An honest K: effective sample sizes from the data, several EM starts, and a BIC minimum inside the range."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from telesurg.data import DemoSet
from telesurg.model import ExpertModel, autocorrelation_time, effective_sample_size
from telesurg.model._transition import force_step_effective_size, spans_after_contact_s, time_residuals

#: A range well above the K the synthetic data support (1-4): a BIC minimum at its edge means BIC is still falling.
GENEROUS_KMAX = 8
#: EM seeds of the stability check.
RANDOM_STATES = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def fits(expert_demos: DemoSet) -> list[ExpertModel]:
    """The default model with a generous kmax, for several EM seeds."""
    return [ExpertModel(kmax=GENEROUS_KMAX, random_state=r).fit(expert_demos) for r in RANDOM_STATES]


def test_bic_minimum_lies_inside_the_range(fits: list[ExpertModel], expert_demos: DemoSet) -> None:
    full = ExpertModel(kmax=GENEROUS_KMAX, bic_patience=None).fit(expert_demos)
    for name, s in full.signals_.items():
        assert len(s.bic) == GENEROUS_KMAX, name
        assert s.k < GENEROUS_KMAX, f"{name}: BIC chose K = kmax = {s.k} (still falling: K set by the range)"
        # stopping the sweep after bic_patience rises finds the same minimum
        early = fits[0].signals_[name]
        assert early.k == s.k and early.bic == s.bic[: len(early.bic)], name
        assert len(early.bic) == GENEROUS_KMAX or len(early.bic) - early.k == fits[0].bic_patience, name


def test_k_is_stable_over_em_seeds(fits: list[ExpertModel]) -> None:
    for name in fits[0].signals_:
        ks = [f.signals_[name].k for f in fits]
        assert max(ks) - min(ks) <= 1, f"{name}: K over random_state {RANDOM_STATES} is {ks}"


@pytest.mark.parametrize("rho", [0.3, 0.6, 0.9])
def test_autocorrelation_time_of_ar1(rho: float) -> None:
    n_seq, m = 40, 500
    x = lfilter([1.0], [1.0, -rho], np.random.default_rng(7).normal(size=(n_seq, m)), axis=1)
    tau = (1.0 + rho) / (1.0 - rho)
    # Sokal's variance of the estimate, var(tau_hat) / tau^2 ~ 2 (2 M + 1) / N, at his window M = 5 tau
    sd = tau * np.sqrt(2.0 * (2.0 * 5.0 * tau + 1.0) / (n_seq * m))
    assert autocorrelation_time(list(x)) == pytest.approx(tau, abs=3.0 * sd)
    n_eff = effective_sample_size(list(x))
    assert n_eff == pytest.approx(n_seq * m * (1.0 - rho) / (1.0 + rho), rel=3.0 * sd / tau)


def test_per_sequence_offsets_count_as_correlation() -> None:
    """A residual that stays on one side over a whole sequence is one observation, not m."""
    rng = np.random.default_rng(3)
    offsets = rng.normal(0.0, 1.0, size=(30, 1)) + rng.normal(0.0, 0.1, size=(30, 200))
    assert effective_sample_size(list(offsets)) < 2.0 * 30
    white = rng.normal(size=(30, 200))
    assert effective_sample_size(list(white)) > 0.8 * white.size


def test_force_step_pairs_count_no_more_than_the_demos_independent_samples(
    fits: list[ExpertModel], expert_demos: DemoSet
) -> None:
    model = fits[0]
    al = model.alignment_
    assert al is not None
    step = model.signals_["force_step"]
    assert step.n_effective is not None and step.n_effective <= step.n_samples
    # the demonstrations' independent force samples in time, each counted at least once
    residuals = time_residuals(expert_demos, al, ("force",))
    independent = effective_sample_size(residuals)
    assert step.n_effective <= independent + len(expert_demos)
    # more pairs per demonstration buy nothing once every independent sample is covered
    w = [span / 2.0 for span in spans_after_contact_s(expert_demos, al)]
    assert force_step_effective_size(w, pairs_per_demo=10_000) == force_step_effective_size(w, pairs_per_demo=300)
    assert force_step_effective_size(w, pairs_per_demo=2) == 2 * len(w)


def test_every_mixture_records_its_effective_sample_size(fits: list[ExpertModel]) -> None:
    for name, s in fits[0].signals_.items():
        assert s.n_effective is not None and 1.0 <= s.n_effective < s.n_samples, name


def test_explicit_spacing_counts_depth(expert_demos: DemoSet) -> None:
    m = ExpertModel(kmax=2, bic_spacing_mm=2.0).fit(expert_demos)
    al = m.alignment_
    assert al is not None
    per_depth = sum(float(d.depth_mm[-1]) / 2.0 for d in al.demos)
    for name in ("force", "velocity", "velocity_force", "force_step"):
        n_eff = m.signals_[name].n_effective
        assert n_eff is not None and n_eff == pytest.approx(min(per_depth, m.signals_[name].n_samples)), name
