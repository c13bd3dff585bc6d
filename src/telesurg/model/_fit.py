"""EM fitting of Gaussian mixtures with the number of components chosen by BIC."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture as _SkGMM
from threadpoolctl import threadpool_limits

from telesurg.errors import ConfigError, DataError
from telesurg.model._mixture import GaussianMixture

__all__ = ["BICFit", "autocorrelation_time", "effective_sample_size", "fit_gmm_bic"]

@dataclass(frozen=True, eq=False)
class BICFit:
    """Result of a BIC sweep.

    Attributes
    ----------
    mixture : GaussianMixture
        The fit with the lowest BIC.
    k : int
        Its number of components.
    bic : ndarray, shape (n_k,)
        BIC of the best EM run for each K tried, in the data's own units
        (Schwarz 1978, ref. [41]: ``-2 log L + p log n``); ``n_k`` is
        ``kmax - kmin + 1`` unless the sweep stopped early (``patience``).
    ks : ndarray of int
        The K of each entry of ``bic`` (``kmin, kmin + 1, ...``).
    n_samples : int
        Number of samples EM ran on.
    n_effective : float
        Sample count the BIC penalty and likelihood were scaled to.
    converged : ndarray of bool
        Whether EM converged for each K.
    """

    mixture: GaussianMixture
    k: int
    bic: NDArray[np.float64]
    ks: NDArray[np.int64]
    n_samples: int
    n_effective: float
    converged: NDArray[np.bool_]


def _n_parameters(k: int, d: int) -> int:
    """Free parameters of a K-component full-covariance mixture in D dimensions."""
    return k * d + k * d * (d + 1) // 2 + k - 1


def autocorrelation_time(sequences: Sequence[NDArray[np.float64]]) -> float:
    """Integrated autocorrelation time of residual sequences, in samples.

    ``tau = 1 + 2 sum_{l >= 1} rho(l)``: ``n`` samples of a sequence with
    this correlation carry the information of ``n / tau`` independent ones
    (for an AR(1) sequence ``tau = (1 + rho) / (1 - rho)``).

    The autocorrelation ``rho(l)`` is pooled over the sequences (one per
    demonstration: the lagged products of every sequence summed, over the
    summed energy, after removing each column's pooled mean) and averaged over
    the columns, each standardised.  Pooling is what makes the estimate
    usable: one insertion gives ~80 depth samples, too few for its own
    ``tau`` of ~10-15 samples (per-sequence estimates range over a factor of
    ten).  Per-sequence means are *not* removed: a residual from the set's
    mean profile that stays on one side over a whole insertion is
    correlation, not an offset to discard.

    The sum is truncated by Geyer's initial monotone sequence estimator
    (Geyer 1992, "Practical Markov chain Monte Carlo", Stat. Sci. 7): the
    sums of adjacent pairs ``G_m = rho(2m) + rho(2m + 1)`` are positive and
    non-increasing for any stationary sequence, so the series stops at the
    first non-positive ``G_m`` and each ``G_m`` is capped by the one before.
    No tuning constant (a cutoff on ``rho`` or a window factor): the rule
    follows from the estimand.

    Parameters
    ----------
    sequences : sequence of ndarray, shape (m_i, d) or (m_i,)
        Residuals of each independent sequence (a demonstration), in order.

    Returns
    -------
    float
        At least 1 (a white sequence); 1 also when there are no samples or no variance.
    """
    seqs = [np.asarray(r, dtype=np.float64) for r in sequences]
    seqs = [r[:, None] if r.ndim == 1 else r for r in seqs if r.size]
    if not seqs:
        return 1.0
    d = seqs[0].shape[1]
    if any(r.ndim != 2 or r.shape[1] != d for r in seqs):
        raise DataError(f"every residual sequence must have the same {d} column(s)")
    stacked = np.vstack(seqs)
    centred = [r - stacked.mean(axis=0) for r in seqs]
    energy = sum((c * c).sum(axis=0) for c in centred)
    live = energy > 0.0
    if not np.any(live):
        return 1.0
    max_lag = max(c.shape[0] for c in centred)
    cov = np.zeros((max_lag, d))
    for c in centred:
        m = c.shape[0]
        for j in np.flatnonzero(live):
            cov[:m, j] += np.correlate(c[:, j], c[:, j], "full")[m - 1:]
    rho = (cov[:, live] / energy[live]).mean(axis=1)
    pairs = rho[: 2 * (max_lag // 2)].reshape(-1, 2).sum(axis=1)
    tau = -1.0
    cap = np.inf
    for g in pairs:
        if g <= 0.0:
            break
        cap = min(cap, float(g))
        tau += 2.0 * cap
    return max(tau, 1.0)


def effective_sample_size(residuals: Sequence[NDArray[np.float64]]) -> float:
    """Number of effectively independent samples in autocorrelated sequences.

    ``sum(len) / tau`` with ``tau`` from :func:`autocorrelation_time`.

    Parameters
    ----------
    residuals : sequence of ndarray, shape (m_i, d) or (m_i,)
        One demonstration's residual from the set's mean profile each.

    Returns
    -------
    float
        Between 1 and the total number of samples (1 if there are none).
    """
    total = sum(int(np.shape(r)[0]) for r in residuals if np.size(r))
    if total == 0:
        return 1.0
    return float(np.clip(total / autocorrelation_time(residuals), 1.0, total))


def fit_gmm_bic(
    X: NDArray[np.float64],
    dims: Sequence[str],
    *,
    kmax: int = 10,
    kmin: int = 1,
    n_init: int = 2,
    reg_covar: float = 1e-6,
    max_iter: int = 500,
    random_state: int = 0,
    n_effective: float | None = None,
    patience: int | None = None,
) -> BICFit:
    """Fit full-covariance GMMs by EM for K in ``kmin..kmax``; keep the lowest BIC.

    Each column is standardised before EM (so ``reg_covar`` is relative to
    each dimension's spread and the forces, torques and depths of very
    different scales are treated alike); the fitted parameters are mapped back
    exactly, and the BIC is reported in the original units (the Jacobian of
    the standardisation is a constant that does not change the chosen K).

    Parameters
    ----------
    X : ndarray, shape (n, D)
        Samples of the joint ``[outputs, inputs]``.
    dims : sequence of str, length D
        Names of the columns.
    kmax, kmin : int
        Range of K to try.
    n_init : int
        EM restarts per K (k-means initialisations); the best is kept.
    reg_covar : float
        Added to the diagonal of the standardised covariances.
    max_iter : int
        EM iterations per run.
    random_state : int
        Seed of the initialisations.
    n_effective : float, optional
        Effective number of independent samples (see
        :func:`effective_sample_size`).  The BIC is then
        ``-2 (n_eff / n) log L + p log n_eff``: the log-likelihood of ``n``
        correlated samples carries the information of ``n_eff`` independent
        ones.  Default ``n`` (the classical BIC).
    patience : int, optional
        Stop the sweep once the BIC has been above its lowest value for this
        many consecutive K (the penalty grows linearly in K while the gain in
        likelihood shrinks, so a minimum followed by ``patience`` rises is
        taken as the minimum).  Default: try every K up to ``kmax``.

    Raises
    ------
    DataError
        If ``X`` holds non-finite values or fewer samples than parameters of a K=kmin model.
    ConfigError
        If the K range or a parameter is invalid.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != len(dims):
        raise ConfigError(f"X must have shape (n, {len(dims)}) for dims {list(dims)}, found {X.shape}")
    if not 1 <= kmin <= kmax:
        raise ConfigError(f"need 1 <= kmin <= kmax, found kmin={kmin}, kmax={kmax}")
    if n_init < 1 or reg_covar <= 0:
        raise ConfigError(f"need n_init >= 1 and reg_covar > 0, found {n_init}, {reg_covar}")
    if patience is not None and (not isinstance(patience, int) or patience < 1):
        raise ConfigError(f"patience must be an integer >= 1 or None, found {patience!r}")
    if not np.all(np.isfinite(X)):
        raise DataError("samples for the mixture contain NaN or Inf")
    n, D = X.shape
    if n < 2 * D + 2:
        raise DataError(f"need at least {2 * D + 2} samples to fit a {D}-D mixture, found {n}")
    kmax = min(kmax, max(kmin, n // (D + 1)))
    loc = X.mean(axis=0)
    scale = X.std(axis=0)
    scale[scale <= 0] = 1.0
    Xs = (X - loc) / scale
    n_eff = float(n) if n_effective is None else float(n_effective)
    if not 1.0 <= n_eff <= n:
        raise ConfigError(f"n_effective must be in [1, {n}], found {n_effective}")
    log_jac = np.log(scale).sum()
    ks = np.arange(kmin, kmax + 1)
    bics = np.full(ks.size, np.inf)
    conv = np.zeros(ks.size, dtype=bool)
    models: list[_SkGMM] = []
    for i, k in enumerate(ks):
        # the K tried so far (indices < i) end with (i - 1 - best) BICs above the lowest
        if patience is not None and i > 0 and i - 1 - int(np.argmin(bics[:i])) >= patience:
            ks, bics, conv = ks[:i], bics[:i], conv[:i]
            break
        gm = _SkGMM(
            n_components=int(k),
            covariance_type="full",
            reg_covar=reg_covar,
            n_init=n_init,
            max_iter=max_iter,
            random_state=random_state + int(k),
        )
        # A few thousand samples: BLAS/OpenMP threads only add start-up and
        # contention cost (seconds on a loaded 2-core machine), so run EM on one.
        with warnings.catch_warnings(), threadpool_limits(1):
            warnings.simplefilter("ignore", ConvergenceWarning)
            gm.fit(Xs)
        conv[i] = bool(gm.converged_)
        # mean log-likelihood per sample in the data's own units
        mean_ll = float(gm.score(Xs)) - log_jac
        bics[i] = -2.0 * n_eff * mean_ll + _n_parameters(int(k), D) * np.log(n_eff)
        models.append(gm)
    best = int(np.argmin(bics))
    gm = models[best]
    order = np.argsort(gm.means_[:, -1])  # components sorted by the last (input) dimension
    means = gm.means_[order] * scale + loc
    covs = gm.covariances_[order] * np.outer(scale, scale)[None]
    covs = 0.5 * (covs + covs.transpose(0, 2, 1))
    w = gm.weights_[order]
    w = w / w.sum()
    return BICFit(
        mixture=GaussianMixture(w, means, covs, tuple(dims)),
        k=int(ks[best]),
        bic=bics,
        ks=ks,
        n_samples=n,
        n_effective=n_eff,
        converged=conv,
    )
