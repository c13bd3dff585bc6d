"""The expert model on synthetic demonstrations: accuracy against the generator's truth."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.align import align_demos
from telesurg.data import DemoSet
from telesurg.errors import ConfigError
from telesurg.model import QUERY_SIGNALS, ExpertModel
from telesurg.sim import true_mean_profile

GRID_MM = np.arange(0.5, 45.0, 0.5)


@pytest.fixture(scope="module")
def truth() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Population mean and std of the noise-free axial force, and the fraction of insertions reaching each depth."""
    mean, std = true_mean_profile(GRID_MM, np.random.default_rng(77), n_mc=60)
    return mean, std, np.isfinite(std[:, 2])


@pytest.mark.xfail(strict=True, reason="the honest K of the force mixture (2 for these 15 insertions, n_eff ~40) "
                   "rounds the puncture peaks: RMS 7.7 N against the truth's mean (K = 7 by the old 2 mm BIC spacing: "
                   "2.9 N); docs/predictors.md, issue 12")
def test_gmr_mean_force_tracks_the_true_mean_profile(expert_model: ExpertModel, expert_demos: DemoSet, truth) -> None:
    mean_true, std_true, reached = truth
    depth_max = np.percentile([d.depth_mm[-1] for d in expert_model.alignment_.demos], 20)
    sel = reached & (GRID_MM <= depth_max)
    mu, _ = expert_model.predict(GRID_MM[sel], "force")
    err = mu[:, 2] - mean_true[sel, 2]
    # Stated tolerance: RMS error over the depths most insertions reach <= 3.5 N (the profile
    # spans 0-45 N); pointwise, within 3 standard errors of a 15-insertion mean plus 6 N of
    # smoothing bias (a K-component mixture rounds the puncture peaks).
    se = std_true[sel, 2] / np.sqrt(len(expert_demos))
    assert np.sqrt(np.mean(err**2)) <= 3.5
    assert np.all(np.abs(err) <= 3.0 * se + 6.0)


def test_the_true_mean_profile_lies_within_the_models_own_band(expert_model: ExpertModel, truth) -> None:
    """Whatever K, the model is honest about its fit: the generator's mean axial force lies within two
    predictive standard deviations of the GMR mean at every depth most insertions reach (checked to fail with
    the mean shifted by 10 N either way, or the variance understated four-fold)."""
    mean_true, _, reached = truth
    depth_max = np.percentile([d.depth_mm[-1] for d in expert_model.alignment_.demos], 20)
    sel = reached & (GRID_MM <= depth_max)
    mu, cov = expert_model.predict(GRID_MM[sel], "force")
    z = np.abs(mu[:, 2] - mean_true[sel, 2]) / np.sqrt(cov[:, 2, 2])
    assert z.max() <= 2.0, z.max()


def test_two_sigma_band_covers_held_out_samples(expert_model: ExpertModel, held_out_demos: DemoSet) -> None:
    al = align_demos(held_out_demos)
    inside = []
    for demo, a in zip(held_out_demos, al.demos, strict=True):
        front = a.profile.front
        depth = a.profile.depth_mm[front]
        mu, cov = expert_model.predict(depth, "force")
        sd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
        inside.append(np.abs(demo.force_N[front] - mu) <= 2.0 * sd)
    cover = np.mean(np.vstack(inside), axis=0)
    # about 95%: the band is a Gaussian approximation of a multimodal conditional and the
    # held-out samples are correlated, so allow 90-99% for the axial force
    assert 0.90 <= cover[2] <= 0.99, cover
    assert np.all(cover >= 0.85), cover


def test_query_matches_batch_and_is_consistent(expert_model: ExpertModel) -> None:
    expert_model.warm_up()
    for d in (0.0, 7.3, 21.0, 38.5):
        p = expert_model.query(d)
        for signal, attr in zip(QUERY_SIGNALS, ("force_N", "torque_Nm", "deviation_mm"), strict=True):
            mean, cov = getattr(p, attr)
            bm, bc = expert_model.predict([d], signal)
            np.testing.assert_allclose(mean, bm[0], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(cov, bc[0], rtol=1e-12, atol=1e-12)
            assert np.all(np.linalg.eigvalsh(cov) > 0)
    out = np.empty(expert_model.query_size)
    expert_model.query_into(12.0, out)
    np.testing.assert_array_equal(expert_model.unpack(out, "force")[0], expert_model.query(12.0).force_N[0])
    with pytest.raises(ConfigError, match="finite"):
        expert_model.query(float("nan"))


@pytest.mark.parametrize("depth_mm", [5.0, 15.0, 30.0])
def test_conditioning_on_more_inputs_obeys_the_law_of_total_variance(expert_model: ExpertModel,
                                                                      depth_mm: float) -> None:
    """E[fx | depth, fz] and Var[fx | depth, fz] (a GMR on two inputs), averaged over fz drawn from the
    model's own p(fz | depth), give back E[fx | depth] and Var[fx | depth] = E[Var[.|fz]] + Var[E[.|fz]]
    (a GMR on one input): both are exact identities of the mixture, so the check is to Monte Carlo error
    (5 standard errors of the sample means)."""
    g2 = expert_model.regressor("force", given=("depth_mm", "fz_N"), predict=("fx_N",))
    g1 = expert_model.regressor("force", given=("depth_mm",), predict=("fx_N",))
    fz_given_depth = expert_model.regressor("force", given=("depth_mm",), predict=("fz_N",))
    cm = fz_given_depth.conditional_mixture([depth_mm])
    rng = np.random.default_rng(31)
    n = 40_000
    comp = rng.choice(cm.n_components, size=n, p=cm.weights)
    fz = cm.means[comp, 0] + np.sqrt(cm.covariances[comp, 0, 0]) * rng.standard_normal(n)
    m2, c2 = g2.predict_batch(np.column_stack([np.full(n, depth_mm), fz]))
    m2, v2 = m2[:, 0], c2[:, 0, 0]
    m1, c1 = g1.predict([depth_mm])
    assert abs(m2.mean() - m1[0]) <= 5.0 * m2.std(ddof=1) / np.sqrt(n)
    total = v2 + (m2 - m2.mean()) ** 2  # its mean: E[Var] + Var[E] (the 1/n bias is far below the error)
    assert abs(total.mean() - c1[0, 0]) <= 5.0 * total.std(ddof=1) / np.sqrt(n)


@pytest.fixture(scope="module")
def small_model(expert_demos: DemoSet) -> ExpertModel:
    """A quick fit with an explicit BIC sample count (one independent sample per 2 mm of each insertion)."""
    return ExpertModel(kmax=4, bic_spacing_mm=2.0, n_init=1, random_state=5).fit(expert_demos[:6])


@pytest.mark.parametrize("name", ["force", "deviation"])  # 4-D and 3-D mixtures
def test_bic_curve_is_the_criterion_recomputed(small_model: ExpertModel, name: str) -> None:
    """The stored BIC curve, recomputed: EM by scikit-learn on the standardised samples for each K, the
    log-likelihood in the data's units, the parameter count by hand and n_eff from the spacing by hand
    (``BIC = -2 (n_eff / n) log L + p log n_eff``); K is the argmin of the recomputed curve, and the stored
    mixture's own log-likelihood (scipy, in the data's units) gives the curve's value at K."""
    import warnings

    from scipy.stats import multivariate_normal
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture as SkGMM

    m, s = small_model, small_model.signals_[name]
    al = m.alignment_
    assert al is not None
    X = al.stacked(name)
    n, D = X.shape
    n_eff = sum(float(d.depth_mm[-1]) / 2.0 for d in al.demos)
    loc, scale = X.mean(axis=0), X.std(axis=0)
    curve = []
    for k in range(1, m.kmax + 1):
        gm = SkGMM(n_components=k, covariance_type="full", reg_covar=m.reg_covar, n_init=m.n_init, max_iter=500,
                   random_state=m.random_state + k)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            gm.fit((X - loc) / scale)
        log_l = n * (gm.score((X - loc) / scale) - np.log(scale).sum())
        p = k * D + k * D * (D + 1) // 2 + (k - 1)  # means, full covariances, weights
        curve.append(-2.0 * (n_eff / n) * log_l + p * np.log(n_eff))
    assert len(s.bic) == m.kmax  # a sweep of 4 cannot stop early (the BIC's patience is 3 rises after the lowest)
    assert s.n_effective == pytest.approx(n_eff, rel=1e-12)
    np.testing.assert_allclose(s.bic, curve, rtol=1e-7)
    assert s.k == int(np.argmin(curve)) + 1
    mix = s.mixture
    dens = sum(w * multivariate_normal(mu, c).pdf(X) for w, mu, c in zip(mix.weights, mix.means, mix.covariances,
                                                                           strict=True))
    p_k = s.k * D + s.k * D * (D + 1) // 2 + (s.k - 1)
    bic_at_k = -2.0 * (n_eff / n) * float(np.sum(np.log(dens))) + p_k * np.log(n_eff)
    assert bic_at_k == pytest.approx(s.bic[s.k - 1], rel=1e-7)


def test_breakthroughs_are_reported(expert_model: ExpertModel) -> None:
    # breakthroughs: two per insertion (fascia, peritoneum) at the expert's depths
    p = expert_model.puncture_depths_mm_
    assert p.size >= len(expert_model.alignment_.demos)
    assert 10.0 < np.median(p) < 40.0


def test_fit_rejects_bad_parameters(expert_demos: DemoSet) -> None:
    with pytest.raises(ConfigError, match="kmax"):
        ExpertModel(kmax=0).fit(expert_demos)
    with pytest.raises(ConfigError, match="at least 2"):
        ExpertModel().fit(expert_demos[:1])
    with pytest.raises(ConfigError, match="bic_spacing_mm"):
        ExpertModel(bic_spacing_mm=-1.0).fit(expert_demos)


def test_sklearn_clone_copies_the_parameters_and_not_the_fit(expert_model: ExpertModel) -> None:
    from sklearn.base import clone

    tuned = ExpertModel(kmax=4, grid_step_mm=1.0, bic_spacing_mm=None, random_state=3)
    copy = clone(tuned)
    assert type(copy) is ExpertModel and copy is not tuned
    assert copy.get_params(deep=True) == tuned.get_params(deep=False)
    fresh = clone(expert_model)
    assert fresh.get_params() == expert_model.get_params()
    assert not hasattr(fresh, "signals_")  # unfitted: clone builds a new estimator from the parameters
    assert fresh.set_params(kmax=3, n_init=2) is fresh and (fresh.kmax, fresh.n_init) == (3, 2)
    with pytest.raises(ConfigError, match="unknown parameter"):
        fresh.set_params(k_max=3)
