"""Experiment 2's design: the exact test at the study's sizes, one participant population, randomisation."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.errors import ConfigError
from telesurg.experiments import AssistanceConfig, kruskal_wallis_exact, plan_study
from telesurg.experiments._study_result import GROUPS, PAPER_TABLE1, PAPER_TABLE2


def test_study_sizes() -> None:
    overall = kruskal_wallis_exact(np.arange(5), np.arange(5, 10), np.arange(10, 15))
    assert overall.n_assignments == 756_756
    assert overall.pvalue == pytest.approx(6 / 756_756)
    pair = kruskal_wallis_exact(np.arange(5), np.arange(5, 10))
    assert pair.n_assignments == 252
    assert pair.pvalue == pytest.approx(2 / 252)  # the smallest attainable 5 v 5 p-value
    assert PAPER_TABLE2["PEDA_vs_NA"]["PD"] < pair.pvalue  # so the paper's 0.0041 cannot be on participants


def test_same_participant_whatever_the_group() -> None:
    """One population: participant i is the same person whichever group the randomisation picks."""
    a = plan_study(AssistanceConfig(seed=5, assignment_seed=1))
    b = plan_study(AssistanceConfig(seed=5, assignment_seed=2))
    assert a.groups != b.groups
    assert a.participants == b.participants
    moved = [i for i in range(15) if a.groups[i] != b.groups[i]]
    assert moved  # some participants changed group and stayed who they were
    # ... and the same trial streams
    for i in range(15):
        assert [s.entropy for s in a.trial_seeds[i]] == [s.entropy for s in b.trial_seeds[i]]
        assert [s.spawn_key for s in a.trial_seeds[i]] == [s.spawn_key for s in b.trial_seeds[i]]
    # the number of trials does not change who the participants are
    c = plan_study(AssistanceConfig(seed=5, assignment_seed=1, trials=2))
    assert c.participants == a.participants


def test_randomisation_is_balanced_and_seeded() -> None:
    plan = plan_study(AssistanceConfig(seed=9))
    assert sorted(plan.groups.count(g) for g in GROUPS) == [5, 5, 5]
    assert plan_study(AssistanceConfig(seed=9)).groups == plan.groups
    assert plan_study(AssistanceConfig(seed=10)).participants != plan.participants
    odd = plan_study(AssistanceConfig(participants=7, trials=1))
    assert sorted(odd.groups.count(g) for g in GROUPS) == [2, 2, 3]
    with_rng = plan_study(AssistanceConfig(seed=9), np.random.default_rng(3))
    assert with_rng.participants == plan_study(AssistanceConfig(seed=9), np.random.default_rng(3)).participants


def test_invalid_config() -> None:
    with pytest.raises(ConfigError):
        AssistanceConfig(participants=2)
    with pytest.raises(ConfigError):
        AssistanceConfig(trials=0)
    with pytest.raises(ConfigError):
        AssistanceConfig(expert_model="model.json")
    with pytest.raises(ConfigError):
        plan_study(AssistanceConfig(), rng=3)  # type: ignore[arg-type]
    assert set(PAPER_TABLE1) == set(GROUPS)
