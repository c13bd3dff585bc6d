"""GMR against the analytic Gaussian conditional and the ``gmr`` package."""

from __future__ import annotations

import numpy as np
import pytest
from gmr import GMM

from telesurg.errors import ConfigError
from telesurg.model import GMR, GaussianMixture, PackedGMR


def random_mixture(rng: np.random.Generator, K: int, D: int) -> GaussianMixture:
    w = rng.dirichlet(np.ones(K) * 2.0)
    mu = rng.normal(scale=3.0, size=(K, D))
    A = rng.normal(size=(K, D, D))
    cov = A @ A.transpose(0, 2, 1) + 0.2 * np.eye(D)
    return GaussianMixture(w, mu, cov, tuple(f"d{i}" for i in range(D)))


@pytest.mark.parametrize("seed", range(10))
def test_single_component_equals_gaussian_conditional(seed: int) -> None:
    rng = np.random.default_rng(seed)
    D = int(rng.integers(2, 6))
    mix = random_mixture(rng, 1, D)
    n_in = int(rng.integers(1, D))
    perm = rng.permutation(D)
    given, out = perm[:n_in], perm[n_in:]
    x = rng.normal(size=n_in)
    S, mu = mix.covariances[0], mix.means[0]
    S_oo, S_oi, S_ii = S[np.ix_(out, out)], S[np.ix_(out, given)], S[np.ix_(given, given)]
    mean_ref = mu[out] + S_oi @ np.linalg.solve(S_ii, x - mu[given])
    cov_ref = S_oo - S_oi @ np.linalg.solve(S_ii, S_oi.T)
    g = GMR(mix, [mix.dims[i] for i in given], [mix.dims[i] for i in out])
    mean, cov = g.predict(x)
    np.testing.assert_allclose(mean, mean_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cov, cov_ref, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("seed", range(25))
def test_matches_gmr_package(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    K = int(rng.integers(1, 11))
    D = int(rng.integers(2, 6))
    mix = random_mixture(rng, K, D)
    n_in = int(rng.integers(1, D))
    given = np.sort(rng.choice(D, size=n_in, replace=False))
    out = np.array([i for i in range(D) if i not in given])
    ref = GMM(n_components=K, priors=mix.weights, means=mix.means, covariances=mix.covariances)
    g = GMR(mix, [mix.dims[i] for i in given])
    X = rng.normal(scale=3.0, size=(20, n_in))
    means, covs = g.predict_batch(X)
    for x, m, c in zip(X, means, covs, strict=True):
        mvn = ref.condition(given, x).to_mvn()
        np.testing.assert_allclose(m, mvn.mean, rtol=0, atol=1e-10 * max(1.0, np.abs(mvn.mean).max()))
        np.testing.assert_allclose(c, mvn.covariance, rtol=0, atol=1e-10 * max(1.0, np.abs(mvn.covariance).max()))
        m1, c1 = g.predict(x)
        np.testing.assert_array_equal(m1, m)
        np.testing.assert_array_equal(c1, c)
    assert out.size == g.n_outputs


def test_far_input_stays_finite_log_space() -> None:
    rng = np.random.default_rng(7)
    mix = random_mixture(rng, 5, 3)
    g = GMR(mix, ["d2"])
    # 1e4 standard deviations away: every density underflows in linear space
    mean, cov = g.predict([1e4])
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))
    np.testing.assert_allclose(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def hand_mixture() -> GaussianMixture:
    """Three components in (d0, d1, d2) with parameters written out (strongly correlated, unequal weights)."""
    w = np.array([0.5, 0.3, 0.2])
    mu = np.array([[0.0, 1.0, -2.0], [3.0, -1.0, 0.5], [-2.0, 4.0, 2.0]])
    cov = np.array([
        [[1.0, 0.9, 0.5], [0.9, 2.0, -0.4], [0.5, -0.4, 1.5]],
        [[0.5, -0.4, 0.2], [-0.4, 1.0, 0.3], [0.2, 0.3, 0.8]],
        [[2.0, 1.4, -0.8], [1.4, 1.5, -0.3], [-0.8, -0.3, 1.0]],
    ])
    return GaussianMixture(w, mu, cov, ("d0", "d1", "d2"))


@pytest.mark.parametrize("x", [(0.5, -1.0), (2.0, 0.0), (-3.0, 3.5)])
def test_conditional_mixture_equals_the_textbook_conditional(x: tuple[float, float]) -> None:
    """Eqs. 4-6 by hand: responsibilities from scipy's Gaussian density of the given block, means and
    covariances from explicit Schur complements; the prediction's moments from the law of total covariance."""
    from scipy.stats import multivariate_normal

    mix = hand_mixture()
    given, out = [2, 0], [1]  # given out of index order: x[0] is d2, x[1] is d0
    xv = np.asarray(x)
    dens, means, covs = [], [], []
    for w, mu, S in zip(mix.weights, mix.means, mix.covariances, strict=True):
        S_ii, S_oi = S[np.ix_(given, given)], S[np.ix_(out, given)]
        dens.append(w * multivariate_normal(mu[given], S_ii).pdf(xv))
        means.append(mu[out] + S_oi @ np.linalg.solve(S_ii, xv - mu[given]))
        covs.append(S[np.ix_(out, out)] - S_oi @ np.linalg.solve(S_ii, S_oi.T))
    h = np.array(dens) / np.sum(dens)
    means_ref, covs_ref = np.array(means), np.array(covs)
    g = GMR(mix, ["d2", "d0"])
    cm = g.conditional_mixture(xv)
    assert cm.dims == ("d1",)
    np.testing.assert_allclose(cm.weights, h, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(cm.means, means_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cm.covariances, covs_ref, rtol=1e-12, atol=1e-12)
    mean_ref = h @ means_ref
    spread = means_ref - mean_ref
    cov_ref = np.einsum("k,kij->ij", h, covs_ref + np.einsum("ki,kj->kij", spread, spread))
    m, c = g.predict(xv)
    np.testing.assert_allclose(m, mean_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(c, cov_ref, rtol=1e-11, atol=1e-12)


def test_prediction_matches_monte_carlo_of_the_joint() -> None:
    """An oracle that shares no algebra with GMR: sample the joint, keep the draws whose given coordinate
    falls in a narrow window, compare their mean and variance with the prediction (tolerance: 5 standard
    errors plus the window's bias)."""
    mix = hand_mixture()
    rng = np.random.default_rng(12)
    n = 2_000_000
    comp = rng.choice(3, size=n, p=mix.weights)
    z = rng.standard_normal((n, 3))
    chol = np.linalg.cholesky(mix.covariances)
    samples = mix.means[comp] + np.einsum("nij,nj->ni", chol[comp], z)
    g = GMR(mix, ["d0"])
    for x0 in (-1.0, 0.5, 2.5):
        half = 0.02
        sel = samples[np.abs(samples[:, 0] - x0) <= half, 1:]
        m, c = g.predict([x0])
        # the window's bias: the conditional moments vary over +-half (both are smooth, so their values at
        # the window's edges bound it); the spread of the mean over the window adds at most bias**2
        edges = [g.predict([x0 + s]) for s in (-half, half)]
        bias = np.max([np.abs(em - m) for em, _ in edges], axis=0)
        var_bias = np.max([np.abs(np.diag(ec) - np.diag(c)) for _, ec in edges], axis=0) + bias**2
        assert sel.shape[0] > 5000
        se = sel.std(axis=0, ddof=1) / np.sqrt(sel.shape[0])
        np.testing.assert_array_less(np.abs(sel.mean(axis=0) - m), 5.0 * se + bias)
        se_var = np.sqrt(np.var((sel - sel.mean(axis=0)) ** 2, axis=0, ddof=1) / sel.shape[0])
        np.testing.assert_array_less(np.abs(sel.var(axis=0, ddof=1) - np.diag(c)), 5.0 * se_var + var_bias)


def test_packed_equals_separate_regressors() -> None:
    rng = np.random.default_rng(11)
    regs = []
    for D, K in ((4, 5), (4, 3), (3, 7), (2, 1)):
        m = random_mixture(rng, K, D)
        mix = GaussianMixture(m.weights, m.means, m.covariances, m.dims[:-1] + ("depth_mm",))
        regs.append(GMR(mix, ["depth_mm"]))
    pack = PackedGMR(regs)
    out = np.empty(pack.out_size)
    for x in rng.normal(size=30):
        pack.query_scalar(float(x), out)
        for i, r in enumerate(regs):
            m, c = r.predict([x])
            pm, pc = pack.unpack(out, i)
            np.testing.assert_allclose(pm, m, rtol=1e-13, atol=1e-13)
            np.testing.assert_allclose(pc, c, rtol=1e-13, atol=1e-13)


def test_bad_conditioning_is_a_clear_error() -> None:
    mix = random_mixture(np.random.default_rng(0), 2, 3)
    with pytest.raises(ConfigError, match="unknown dimension 'depth'"):
        GMR(mix, ["depth"])
    with pytest.raises(ConfigError, match="both given and predicted"):
        GMR(mix, ["d0"], ["d0", "d1"])
    g = GMR(mix, ["d0", "d1"])
    with pytest.raises(ConfigError, match="2 column"):
        g.predict_batch(np.zeros((3, 3)))
    with pytest.raises(ConfigError, match="finite"):
        g.predict([np.nan, 0.0])


def test_mixture_validation_names_the_problem() -> None:
    w = np.array([0.5, 0.6])
    mu = np.zeros((2, 2))
    cov = np.stack([np.eye(2), np.eye(2)])
    with pytest.raises(ConfigError, match="sum to 1"):
        GaussianMixture(w, mu, cov, ("a", "b"))
    bad = cov.copy()
    bad[1] = [[1.0, 2.0], [2.0, 1.0]]
    with pytest.raises(ConfigError, match="component 1 is not positive definite"):
        GaussianMixture([0.5, 0.5], mu, bad, ("a", "b"))
    asym = cov.copy()
    asym[0, 0, 1] = 0.3
    with pytest.raises(ConfigError, match="component 0 is not symmetric"):
        GaussianMixture([0.5, 0.5], mu, asym, ("a", "b"))
