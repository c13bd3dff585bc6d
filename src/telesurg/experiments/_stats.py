"""Summary statistics of per-seed and per-participant results: t intervals, paired differences, exact tests.

Why a t interval over seeds, paired differences, and the exact Kruskal-Wallis test on participant means
(and how it is counted): ``docs/experiments.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from telesurg._validation import fraction
from telesurg.errors import ConfigError

__all__ = ["KruskalWallisResult", "MeanCI", "PairedDifference", "kruskal_wallis_exact", "mean_ci", "paired_difference"]

# Largest dynamic-programming table of the exact Kruskal-Wallis test (float64 entries).
_MAX_DP_STATES = 30_000_000


@dataclass(frozen=True)
class MeanCI:
    """Mean of ``n`` values with a two-sided t confidence interval.

    Attributes
    ----------
    lo, hi : float
        Interval bounds (NaN when ``n < 2`` or a value is not finite).
    """

    mean: float
    lo: float
    hi: float
    n: int

    def to_dict(self) -> dict[str, object]:
        """``{"mean": m, "ci95": [lo, hi]}`` (non-finite numbers as ``None``)."""
        return {"mean": _num(self.mean), "ci95": [_num(self.lo), _num(self.hi)]}


@dataclass(frozen=True)
class PairedDifference:
    """Per-seed differences ``a - b`` of two predictors on the same seeds.

    Attributes
    ----------
    diff : MeanCI
        Mean difference with its paired t interval (in the metric's units;
        negative means ``a`` is lower, i.e. better for an error).
    relative : float
        ``1 - mean(a) / mean(b)``: the fraction by which ``a`` improves on
        ``b`` (NaN if ``mean(b)`` is zero or not finite).
    wins : int
        Seeds with ``a < b``.
    """

    diff: MeanCI
    relative: float
    wins: int
    n: int

    @property
    def excludes_zero(self) -> bool:
        """The confidence interval lies entirely on one side of zero."""
        return bool(self.diff.hi < 0.0 or self.diff.lo > 0.0)

    def to_dict(self) -> dict[str, object]:
        """``{"mean", "ci95", "relative", "wins", "n"}`` (non-finite numbers as ``None``)."""
        return {**self.diff.to_dict(), "relative": _num(self.relative), "wins": self.wins, "n": self.n}


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _values(name: str, values: ArrayLike) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    if a.ndim != 1 or a.size == 0:
        raise ConfigError(f"{name}: expected a non-empty 1-D array of per-seed values, got shape {a.shape}")
    return a


def mean_ci(values: ArrayLike, level: float = 0.95) -> MeanCI:
    """Mean and two-sided t confidence interval of independent per-seed values.

    Parameters
    ----------
    level : float, default 0.95
        Confidence level, in (0, 1).

    Returns
    -------
    MeanCI
        With NaN bounds when ``n < 2``; with a non-finite value the mean is
        that value's infinity (or NaN) and the bounds are NaN.

    Raises
    ------
    ConfigError
        On an empty input or a level outside (0, 1).

    Examples
    --------
    >>> r = mean_ci([1.0, 2.0, 3.0])
    >>> r.mean, round(r.lo, 4), round(r.hi, 4)
    (2.0, -0.4841, 4.4841)
    """
    fraction("mean_ci", "level", level)
    a = _values("mean_ci", values)
    n = int(a.size)
    with np.errstate(over="ignore", invalid="ignore"):
        m = float(np.mean(a))
    if n < 2 or not np.all(np.isfinite(a)):
        return MeanCI(m, math.nan, math.nan, n)
    half = float(stats.t.ppf(0.5 + level / 2.0, n - 1)) * float(np.std(a, ddof=1)) / math.sqrt(n)
    return MeanCI(m, m - half, m + half, n)


def paired_difference(a: ArrayLike, b: ArrayLike, level: float = 0.95) -> PairedDifference:
    """Paired comparison of ``a`` against ``b`` over the same seeds.

    ``a`` and ``b`` hold the two predictors' per-seed values, seed ``s`` in position ``s`` of both.

    Raises
    ------
    ConfigError
        If the shapes differ or are empty.
    """
    x = _values("paired_difference", a)
    y = _values("paired_difference", b)
    if x.shape != y.shape:
        raise ConfigError(f"paired_difference: a and b must pair seed by seed, got shapes {x.shape} and {y.shape}")
    with np.errstate(over="ignore", invalid="ignore"):
        d = x - y
        mx, my = float(np.mean(x)), float(np.mean(y))
        rel = 1.0 - mx / my if (math.isfinite(mx) and math.isfinite(my) and my != 0.0) else math.nan
    return PairedDifference(mean_ci(d, level), rel, int(np.sum(x < y)), int(x.size))


@dataclass(frozen=True)
class KruskalWallisResult:
    """An exact Kruskal-Wallis test.

    Attributes
    ----------
    statistic : float
        ``H``, tie-corrected.
    pvalue : float
        ``P(H >= H_observed)`` over all assignments of the pooled ranks to
        groups of the observed sizes (each equally likely under the null).
    n_assignments : int
        Number of those assignments (the multinomial coefficient).
    pvalue_chi2 : float
        The chi-square approximation (``scipy.stats.kruskal``), for comparison.
    """

    statistic: float
    pvalue: float
    n_assignments: int
    pvalue_chi2: float


def kruskal_wallis_exact(*samples: ArrayLike) -> KruskalWallisResult:
    """Exact Kruskal-Wallis test by enumeration of rank assignments (dynamic programme).

    ``samples`` are two or more groups of finite observations; the method is in ``docs/experiments.md``.

    Raises
    ------
    ConfigError
        With fewer than two non-empty groups, non-finite values, all values
        equal, or a problem too large to enumerate.

    Examples
    --------
    >>> r = kruskal_wallis_exact([1, 2, 3], [4, 5, 6], [7, 8, 9])
    >>> r.n_assignments, round(r.pvalue, 5)   # 6 of 1680 assignments are this extreme
    (1680, 0.00357)
    """
    groups = [np.asarray(s, dtype=np.float64).ravel() for s in samples]
    if len(groups) < 2 or any(g.size == 0 for g in groups):
        raise ConfigError("the Kruskal-Wallis test needs at least two non-empty groups")
    pooled = np.concatenate(groups)
    if not np.all(np.isfinite(pooled)):
        raise ConfigError("Kruskal-Wallis: observations must be finite")
    sizes = [int(g.size) for g in groups]
    n_total = int(pooled.size)
    ranks = stats.rankdata(pooled)
    r2 = np.rint(2.0 * ranks).astype(np.int64)  # doubled mid-ranks: integers
    _, tie_counts = np.unique(pooled, return_counts=True)
    tie = 1.0 - float(np.sum(tie_counts**3 - tie_counts)) / float(n_total**3 - n_total)
    if tie <= 0.0:
        raise ConfigError("Kruskal-Wallis: all observations are equal")
    k = len(groups)
    # Observed sum of R_j^2 / n_j (doubled ranks) and H.
    bounds = np.cumsum([0, *sizes])
    sums_obs = [int(np.sum(r2[bounds[j] : bounds[j + 1]])) for j in range(k)]
    stat_obs = sum(s * s / n for s, n in zip(sums_obs, sizes, strict=True))
    h_obs = (12.0 / (n_total * (n_total + 1)) * (stat_obs / 4.0) - 3.0 * (n_total + 1)) / tie
    final, s_max = _rank_sum_counts(r2, sizes)
    m = k - 1
    grids = np.meshgrid(*[np.arange(s + 1, dtype=np.float64) for s in s_max], indexing="ij")
    rest = float(np.sum(r2)) - sum(grids)
    stat = sum(g * g / n for g, n in zip(grids, sizes[:m], strict=True)) + rest * rest / sizes[m]
    total = float(np.sum(final))
    n_assign = math.factorial(n_total)
    for n in sizes:
        n_assign //= math.factorial(n)
    if abs(total - n_assign) > 0.5:  # pragma: no cover - an internal invariant
        raise ConfigError(f"exact Kruskal-Wallis: counted {total} assignments, expected {n_assign}")
    extreme = stat >= stat_obs - 1e-9 * max(1.0, abs(stat_obs))
    p = float(np.sum(final[extreme & (rest >= 0)])) / total
    p_chi2 = float(stats.chi2.sf(h_obs, k - 1))
    return KruskalWallisResult(float(h_obs), min(1.0, p), n_assign, p_chi2)


def _rank_sum_counts(r2: np.ndarray, sizes: list[int]) -> tuple[np.ndarray, list[int]]:
    """``final[s_1, ..., s_{k-1}]``, the assignments with doubled rank sums ``s_j``, and each sum's maximum."""
    k = len(sizes)
    r_sorted = np.sort(r2)[::-1]
    s_max = [int(np.sum(r_sorted[: sizes[j]])) for j in range(k - 1)]
    shape = tuple(sizes[j] + 1 for j in range(k - 1)) + tuple(s + 1 for s in s_max)
    n_states = int(np.prod(shape))
    if n_states > _MAX_DP_STATES:
        raise ConfigError(
            f"exact Kruskal-Wallis with group sizes {sizes} needs {n_states:,} states "
            f"(> {_MAX_DP_STATES:,}): use fewer or smaller groups (e.g. participant means)"
        )
    ways = np.zeros(shape)
    ways[(0,) * (2 * (k - 1))] = 1.0
    m = k - 1
    for r in r2.tolist():
        new = ways.copy()  # the observation goes to group k
        for j in range(m):
            if r > s_max[j]:
                continue
            dst = [slice(None)] * (2 * m)
            src = [slice(None)] * (2 * m)
            dst[j] = slice(1, None)
            src[j] = slice(None, -1)
            dst[m + j] = slice(r, None)
            src[m + j] = slice(None, s_max[j] + 1 - r)
            new[tuple(dst)] += ways[tuple(src)]
        ways = new
    return ways[tuple(sizes[:m])], s_max
