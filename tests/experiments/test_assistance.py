"""Experiment 2's statistics and design: exact Kruskal-Wallis, one participant population, randomisation."""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
import pytest
from scipy import stats

from telesurg.errors import ConfigError
from telesurg.experiments import AssistanceConfig, kruskal_wallis_exact, plan_study
from telesurg.experiments._study_result import GROUPS, PAPER_TABLE1, PAPER_TABLE2


def brute_force_pvalue(*samples: np.ndarray) -> tuple[float, int]:
    """P(H >= H_obs) by listing every assignment of the pooled ranks to groups of the same sizes."""
    pooled = np.concatenate(samples)
    ranks = stats.rankdata(pooled)
    n = pooled.size
    _, ties = np.unique(pooled, return_counts=True)
    correction = 1.0 - np.sum(ties**3 - ties) / (n**3 - n)
    sizes = [len(s) for s in samples]

    def h(parts: list[list[int]]) -> float:
        stat = sum(ranks[p].sum() ** 2 / len(p) for p in parts)
        return (12.0 / (n * (n + 1)) * stat - 3.0 * (n + 1)) / correction

    bounds = np.cumsum([0, *sizes])
    h_obs = h([list(range(bounds[j], bounds[j + 1])) for j in range(len(sizes))])
    hits = total = 0

    def assign(remaining: tuple[int, ...], j: int, parts: list[list[int]]) -> None:
        nonlocal hits, total
        if j == len(sizes) - 1:
            total += 1
            hits += h([*parts, list(remaining)]) >= h_obs - 1e-9 * max(1.0, h_obs)
            return
        for comb in combinations(remaining, sizes[j]):
            rest = tuple(i for i in remaining if i not in comb)
            assign(rest, j + 1, [*parts, list(comb)])

    assign(tuple(range(n)), 0, [])
    return hits / total, total


@pytest.mark.parametrize(
    "samples",
    [
        [[1.2, 3.4, 0.5], [2.2, 5.1, 4.4], [6.0, 3.9, 7.7]],
        [[1.0, 1.0, 2.0], [2.0, 3.0, 3.0], [3.0, 4.0, 4.0]],  # ties
        [[0.3, 1.9], [2.5, 0.1, 3.3], [4.0, 0.7, 2.9, 5.5]],  # unequal sizes
        [[1.0, 2.5, 3.0, 0.2], [4.0, 2.0, 6.0]],  # two groups
    ],
)
def test_exact_pvalue_matches_brute_force_enumeration(samples: list[list[float]]) -> None:
    arrays = [np.asarray(s) for s in samples]
    exact = kruskal_wallis_exact(*arrays)
    brute, total = brute_force_pvalue(*arrays)
    assert exact.n_assignments == total
    assert exact.pvalue == pytest.approx(brute, abs=1e-12)
    assert exact.statistic == pytest.approx(stats.kruskal(*arrays).statistic)


def test_random_three_by_three_cases_match_brute_force() -> None:
    rng = np.random.default_rng(4)
    for _ in range(3):
        arrays = [rng.normal(mu, 1.0, 3) for mu in (0.0, 0.8, 1.6)]
        assert kruskal_wallis_exact(*arrays).pvalue == pytest.approx(brute_force_pvalue(*arrays)[0], abs=1e-12)


def test_exact_differs_from_the_chi_square_approximation_on_small_samples() -> None:
    separated = kruskal_wallis_exact([1, 2, 3], [4, 5, 6], [7, 8, 9])
    assert separated.n_assignments == math.factorial(9) // math.factorial(3) ** 3 == 1680
    assert separated.pvalue == pytest.approx(6 / 1680)  # the 3! orderings of the groups
    chi2 = stats.kruskal([1, 2, 3], [4, 5, 6], [7, 8, 9]).pvalue
    assert separated.pvalue_chi2 == pytest.approx(chi2)
    assert separated.pvalue < chi2 / 5  # 0.0036 against 0.027


def test_study_sizes() -> None:
    overall = kruskal_wallis_exact(np.arange(5), np.arange(5, 10), np.arange(10, 15))
    assert overall.n_assignments == 756_756
    assert overall.pvalue == pytest.approx(6 / 756_756)
    pair = kruskal_wallis_exact(np.arange(5), np.arange(5, 10))
    assert pair.n_assignments == 252
    assert pair.pvalue == pytest.approx(2 / 252)  # the smallest attainable 5 v 5 p-value
    assert PAPER_TABLE2["PEDA_vs_NA"]["PD"] < pair.pvalue  # so the paper's 0.0041 cannot be on participants


def test_invalid_samples() -> None:
    with pytest.raises(ConfigError):
        kruskal_wallis_exact([1.0, 2.0])
    with pytest.raises(ConfigError):
        kruskal_wallis_exact([1.0, 2.0], [])
    with pytest.raises(ConfigError):
        kruskal_wallis_exact([1.0, np.nan], [2.0])
    with pytest.raises(ConfigError):
        kruskal_wallis_exact([1.0, 1.0], [1.0, 1.0])
    with pytest.raises(ConfigError):
        kruskal_wallis_exact(np.arange(30), np.arange(30, 60), np.arange(60, 90))  # too large to enumerate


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
