"""Means with t intervals and paired differences (against scipy); the exact Kruskal-Wallis test (brute force)."""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
import pytest
from scipy import stats

from telesurg.errors import ConfigError
from telesurg.experiments import kruskal_wallis_exact, mean_ci, paired_difference


def test_mean_ci_matches_scipy_t_interval() -> None:
    x = np.array([0.81, 1.12, 0.95, 1.40, 0.77, 1.05, 0.99])
    r = mean_ci(x)
    lo, hi = stats.t.interval(0.95, x.size - 1, loc=x.mean(), scale=stats.sem(x))
    assert r.mean == pytest.approx(x.mean(), rel=1e-14)
    assert (r.lo, r.hi) == (pytest.approx(lo, rel=1e-12), pytest.approx(hi, rel=1e-12))
    assert r.n == 7
    r90 = mean_ci(x, level=0.90)
    assert r.lo < r90.lo < r90.hi < r.hi


def test_paired_difference_matches_scipy_ttest_rel() -> None:
    rng = np.random.default_rng(4)
    b = rng.uniform(1.0, 2.0, 12)
    a = b - 0.2 + rng.normal(0.0, 0.1, 12)
    d = paired_difference(a, b)
    ci = stats.ttest_rel(a, b).confidence_interval(0.95)
    assert d.diff.mean == pytest.approx(np.mean(a - b), rel=1e-12)
    assert (d.diff.lo, d.diff.hi) == (pytest.approx(ci.low, rel=1e-10), pytest.approx(ci.high, rel=1e-10))
    assert d.relative == pytest.approx(1.0 - a.mean() / b.mean())
    assert d.wins == int(np.sum(a < b)) and d.n == 12
    assert d.excludes_zero  # a true shift of -0.2 with noise 0.1: the interval stays below 0
    # pairing removes the between-seed spread: the paired interval is narrower than the unpaired one
    unpaired = stats.ttest_ind(a, b).confidence_interval(0.95)
    assert d.diff.hi - d.diff.lo < unpaired.high - unpaired.low


def test_small_and_non_finite_inputs() -> None:
    one = mean_ci([3.0])
    assert one.mean == 3.0 and math.isnan(one.lo) and math.isnan(one.hi)
    assert one.to_dict() == {"mean": 3.0, "ci95": [None, None]}
    inf = mean_ci([1.0, math.inf])
    assert inf.mean == math.inf and inf.to_dict()["mean"] is None
    with pytest.raises(ConfigError, match="non-empty"):
        mean_ci([])
    with pytest.raises(ConfigError, match="level"):
        mean_ci([1.0, 2.0], level=1.5)
    with pytest.raises(ConfigError, match="pair seed by seed"):
        paired_difference([1.0, 2.0], [1.0, 2.0, 3.0])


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
