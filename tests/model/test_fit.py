"""EM + BIC model selection."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.errors import ConfigError, DataError
from telesurg.model import fit_gmm_bic


@pytest.mark.parametrize(("true_k", "seed"), [(1, 0), (3, 1), (5, 2)])
def test_bic_recovers_true_k(true_k: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_per = 400
    # well-separated components along the "depth" axis, as in an insertion profile
    centres = np.column_stack([10.0 * np.arange(true_k) ** 1.1, 8.0 * np.arange(true_k)])
    X = np.vstack([
        rng.multivariate_normal(c, [[1.0, 0.6], [0.6, 2.0]], size=n_per) for c in centres
    ])
    res = fit_gmm_bic(X, ("f_N", "depth_mm"), kmax=8, random_state=seed)
    assert res.k == true_k
    assert res.bic.shape == (8,)
    assert np.argmin(res.bic) == true_k - 1
    # fitted parameters are mapped back to the data's units
    np.testing.assert_allclose(np.sort(res.mixture.means[:, 1]), np.sort(centres[:, 1]), atol=0.4)


def test_fit_is_reproducible_and_unit_invariant() -> None:
    rng = np.random.default_rng(5)
    X = np.vstack([rng.normal([0, 0], 1, (300, 2)), rng.normal([6, 40], 1, (300, 2))])
    a = fit_gmm_bic(X, ("a", "b"), kmax=4, random_state=1)
    b = fit_gmm_bic(X, ("a", "b"), kmax=4, random_state=1)
    np.testing.assert_array_equal(a.bic, b.bic)
    scaled = fit_gmm_bic(X * [1000.0, 1.0], ("a", "b"), kmax=4, random_state=1)
    assert scaled.k == a.k == 2
    # BIC differences between K do not depend on the units
    np.testing.assert_allclose(np.diff(scaled.bic), np.diff(a.bic), rtol=1e-6, atol=1e-6)


def test_fit_errors() -> None:
    with pytest.raises(DataError, match="NaN or Inf"):
        fit_gmm_bic(np.array([[0.0, np.nan]] * 20), ("a", "b"))
    with pytest.raises(ConfigError, match="kmin <= kmax"):
        fit_gmm_bic(np.zeros((20, 2)), ("a", "b"), kmax=0)
    with pytest.raises(ConfigError, match="shape"):
        fit_gmm_bic(np.zeros((20, 3)), ("a", "b"))
    with pytest.raises(DataError, match="at least"):
        fit_gmm_bic(np.zeros((3, 2)), ("a", "b"))


def test_patience_stops_the_sweep_at_the_same_minimum() -> None:
    rng = np.random.default_rng(4)
    X = np.vstack([rng.normal([5.0 * i, 8.0 * i], 1.0, (300, 2)) for i in range(3)])
    full = fit_gmm_bic(X, ("f_N", "depth_mm"), kmax=8, random_state=2)
    early = fit_gmm_bic(X, ("f_N", "depth_mm"), kmax=8, random_state=2, patience=2)
    assert early.k == full.k == 3
    # it stopped after two rises past the minimum, and what it tried is the full sweep's start
    assert early.ks.tolist() == [1, 2, 3, 4, 5]
    np.testing.assert_array_equal(early.bic, full.bic[:5])
    with pytest.raises(ConfigError, match="patience"):
        fit_gmm_bic(X, ("f_N", "depth_mm"), patience=0)
