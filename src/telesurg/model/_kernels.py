"""Numba kernels of Gaussian mixture regression (eqs. 4-8), for the 1 kHz loop.

The kernels take the per-component regression matrices precomputed by
:class:`telesurg.model.GMR`; they allocate nothing when given work buffers.
Compilation happens on first call (``cache=True`` keeps the machine code on
disk for later processes); :func:`warm_up` triggers it explicitly before a
real-time loop starts.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["FLAT_HEADER", "FLAT_STRIDE", "gmr_batch", "gmr_flat", "gmr_group", "gmr_one", "warm_up"]

#: Ints before the first group in a flat layout: (n_groups,).
FLAT_HEADER = 1
#: Ints per group in a flat layout (see :func:`gmr_group`).
FLAT_STRIDE = 13


@njit(cache=True, nogil=True, error_model="numpy")
def gmr_one(x, log_norm, mu_in, prec_chol, A, b, cov_cond, mean_out, cov_out, log_gamma, mu_hat):  # pragma: no cover
    """Condition one mixture on one input vector.

    Parameters
    ----------
    x : (d_in,) input values.
    log_norm : (K,) ``log w_k + log N-normaliser`` of the input marginal.
    mu_in : (K, d_in) input-marginal means.
    prec_chol : (K, d_in, d_in) inverse Cholesky factors ``L_k^-1`` of Sigma_ii,k.
    A : (K, d_out, d_in) regression matrices ``Sigma_oi Sigma_ii^-1`` (eq. 4).
    b : (K, d_out) offsets ``mu_o - A mu_i`` (eq. 4).
    cov_cond : (K, d_out, d_out) conditional covariances (eq. 5).
    mean_out : (d_out,) output, conditional mean (eq. 7).
    cov_out : (d_out, d_out) output, conditional covariance (law of total covariance).
    log_gamma, mu_hat : (K,), (K, d_out) work buffers.
    """
    K = log_norm.shape[0]
    d_in = x.shape[0]
    d_out = b.shape[1]
    # responsibilities gamma_k(x) in log space (eq. 6)
    m = -np.inf
    for k in range(K):
        q = 0.0
        for i in range(d_in):
            s = 0.0
            for j in range(i + 1):
                s += prec_chol[k, i, j] * (x[j] - mu_in[k, j])
            q += s * s
        lg = log_norm[k] - 0.5 * q
        log_gamma[k] = lg
        if lg > m:
            m = lg
    tot = 0.0
    for k in range(K):
        g = math.exp(log_gamma[k] - m)
        log_gamma[k] = g
        tot += g
    inv = 1.0 / tot
    for o in range(d_out):
        mean_out[o] = 0.0
        for p in range(d_out):
            cov_out[o, p] = 0.0
    for k in range(K):
        g = log_gamma[k] * inv
        for o in range(d_out):
            s = b[k, o]
            for i in range(d_in):
                s += A[k, o, i] * x[i]
            mu_hat[k, o] = s
            mean_out[o] += g * s
        for o in range(d_out):
            for p in range(o + 1):
                cov_out[o, p] += g * (cov_cond[k, o, p] + mu_hat[k, o] * mu_hat[k, p])
    for o in range(d_out):
        for p in range(o + 1):
            c = cov_out[o, p] - mean_out[o] * mean_out[p]
            cov_out[o, p] = c
            cov_out[p, o] = c


@njit(cache=True, nogil=True, error_model="numpy")
def gmr_batch(X, log_norm, mu_in, prec_chol, A, b, cov_cond, means, covs):  # pragma: no cover - compiled
    """:func:`gmr_one` for every row of ``X`` (n, d_in) into ``means`` (n, d_out), ``covs`` (n, d_out, d_out)."""
    K = log_norm.shape[0]
    d_out = b.shape[1]
    log_gamma = np.empty(K)
    mu_hat = np.empty((K, d_out))
    for n in range(X.shape[0]):
        gmr_one(X[n], log_norm, mu_in, prec_chol, A, b, cov_cond, means[n], covs[n], log_gamma, mu_hat)


@njit(cache=True, nogil=True, error_model="numpy")
def gmr_group(x, P, layout, g, out):  # pragma: no cover - compiled
    """Condition group ``g`` of a flat pack on ``x``: :func:`gmr_one` on views of one buffer.

    Numba's dispatch costs about 0.1-0.25 us per array argument, so the 1 kHz
    paths keep every group's matrices in one float64 buffer ``P`` described
    by an int64 ``layout``: ``layout[0]`` groups, then per group
    ``FLAT_STRIDE`` ints: K, d_in, d_out and the offsets in ``P`` of log_norm
    (K,), mu_in (K, d_in), prec_chol (K, d_in, d_in), A (K, d_out, d_in),
    b (K, d_out), cov_cond (K, d_out, d_out), of the work buffers log_gamma
    (K,) and mu_hat (K, d_out), then the offsets in ``out`` of the group's
    mean (d_out,) and row-major covariance (d_out, d_out).  ``x`` has the
    group's d_in values; ``P``'s work regions are overwritten.
    """
    h = FLAT_HEADER + FLAT_STRIDE * g
    K = layout[h]
    d_in = layout[h + 1]
    d_out = layout[h + 2]
    o = layout[h + 3 : h + 13]
    gmr_one(x, P[o[0] : o[0] + K], P[o[1] : o[1] + K * d_in].reshape((K, d_in)),
            P[o[2] : o[2] + K * d_in * d_in].reshape((K, d_in, d_in)),
            P[o[3] : o[3] + K * d_out * d_in].reshape((K, d_out, d_in)),
            P[o[4] : o[4] + K * d_out].reshape((K, d_out)),
            P[o[5] : o[5] + K * d_out * d_out].reshape((K, d_out, d_out)),
            out[o[8] : o[8] + d_out], out[o[9] : o[9] + d_out * d_out].reshape((d_out, d_out)),
            P[o[6] : o[6] + K], P[o[7] : o[7] + K * d_out].reshape((K, d_out)))


@njit(cache=True, nogil=True, error_model="numpy")
def gmr_flat(x, P, layout, out):  # pragma: no cover - compiled
    """Every group of a flat pack (:func:`gmr_group`) conditioned on the same input ``x``, in one call."""
    for g in range(layout[0]):
        gmr_group(x, P, layout, g, out)


def warm_up() -> None:
    """Compile every kernel for float64 inputs (call before a real-time loop)."""
    K, d_in, d_out = 1, 1, 1
    x = np.zeros(d_in)
    ln = np.zeros(K)
    mu = np.zeros((K, d_in))
    pc = np.ones((K, d_in, d_in))
    A = np.zeros((K, d_out, d_in))
    b = np.zeros((K, d_out))
    cc = np.ones((K, d_out, d_out))
    gmr_one(x, ln, mu, pc, A, b, cc, np.empty(d_out), np.empty((d_out, d_out)), np.empty(K), np.empty((K, d_out)))
    gmr_batch(x[None, :], ln, mu, pc, A, b, cc, np.empty((1, d_out)), np.empty((1, d_out, d_out)))
    P = np.concatenate([ln, mu.ravel(), pc.ravel(), A.ravel(), b.ravel(), cc.ravel(), np.zeros(2 * K)])
    layout = np.array([1, K, d_in, d_out, 0, 1, 2, 3, 4, 5, 6, 7, 0, 1], dtype=np.int64)
    gmr_flat(x, P, layout, np.empty(2))
