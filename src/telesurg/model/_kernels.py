"""Numba kernels of Gaussian mixture regression (eqs. 4-8), for the 1 kHz loop.

:func:`gmr_at` is the one implementation; it reads the per-component
regression matrices precomputed by :class:`telesurg.model.GMR`, packed in one
buffer (:class:`telesurg.model.PackedGMR`), and allocates nothing.
Compilation happens on first call (``cache=True`` keeps the machine code on
disk for later processes); :func:`warm_up` triggers it explicitly before a
real-time loop starts.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["FLAT_HEADER", "FLAT_STRIDE", "gmr_at", "gmr_flat", "gmr_rows", "warm_up"]

#: Ints before the first group in a flat layout: (n_groups,).
FLAT_HEADER = 1
#: Ints per group in a flat layout (see :func:`gmr_at`).
FLAT_STRIDE = 13


@njit(cache=True, nogil=True, error_model="numpy")
def gmr_at(x, x_at, P, layout, g, out, out_at):  # pragma: no cover - compiled
    """Condition group ``g`` of a flat pack on one input ``x`` (eqs. 4-8): the one GMR implementation.

    Numba's dispatch costs about 0.1-0.25 us per array argument and an array
    view inside a kernel about as much as the arithmetic, so every group's
    matrices live in one float64 buffer ``P`` described by an int64
    ``layout`` and are indexed by hand: ``layout[0]`` groups, then per group
    ``FLAT_STRIDE`` ints: K, d_in, d_out and the offsets in ``P`` of
    log_norm (K,), mu_in (K, d_in), prec_chol (K, d_in, d_in), A (K, d_out,
    d_in), b (K, d_out), cov_cond (K, d_out, d_out) (see
    :class:`~telesurg.model.RegressionMatrices`), of the work buffers
    log_gamma (K,) and mu_hat (K, d_out), then the offsets in ``out`` of the
    group's mean (d_out,) and row-major covariance (d_out, d_out), counted
    from ``out_at``.  The input is ``x[x_at : x_at + d_in]`` (offsets, not
    views: a kernel may keep its input and output in its own state record).

    The responsibilities ``gamma_k(x)`` are computed in log space (eq. 6),
    the mean is ``sum_k gamma_k mu_k(x)`` (eq. 7, ``mu_k(x) = A_k x + b_k``,
    eq. 4), the covariance ``sum_k gamma_k (Sigma_k + mu_k mu_k^T) - mu
    mu^T`` (law of total covariance; ``Sigma_k`` from eq. 5).
    """
    h = FLAT_HEADER + FLAT_STRIDE * g
    K = layout[h]
    d_in = layout[h + 1]
    d_out = layout[h + 2]
    o_ln = layout[h + 3]
    o_mu = layout[h + 4]
    o_pc = layout[h + 5]
    o_A = layout[h + 6]
    o_b = layout[h + 7]
    o_cc = layout[h + 8]
    o_lg = layout[h + 9]
    o_mh = layout[h + 10]
    o_mean = out_at + layout[h + 11]
    o_cov = out_at + layout[h + 12]
    m = -np.inf
    for k in range(K):
        q = 0.0
        for i in range(d_in):
            s = 0.0
            row = o_pc + (k * d_in + i) * d_in
            for j in range(i + 1):
                s += P[row + j] * (x[x_at + j] - P[o_mu + k * d_in + j])
            q += s * s
        lg = P[o_ln + k] - 0.5 * q
        P[o_lg + k] = lg
        if lg > m:
            m = lg
    tot = 0.0
    for k in range(K):
        e = math.exp(P[o_lg + k] - m)
        P[o_lg + k] = e
        tot += e
    inv = 1.0 / tot
    for o in range(d_out):
        out[o_mean + o] = 0.0
        for p in range(d_out):
            out[o_cov + o * d_out + p] = 0.0
    for k in range(K):
        gk = P[o_lg + k] * inv
        for o in range(d_out):
            s = P[o_b + k * d_out + o]
            arow = o_A + (k * d_out + o) * d_in
            for i in range(d_in):
                s += P[arow + i] * x[x_at + i]
            P[o_mh + k * d_out + o] = s
            out[o_mean + o] += gk * s
        for o in range(d_out):
            mo = P[o_mh + k * d_out + o]
            crow = o_cc + (k * d_out + o) * d_out
            for p in range(o + 1):
                out[o_cov + o * d_out + p] += gk * (P[crow + p] + mo * P[o_mh + k * d_out + p])
    for o in range(d_out):
        for p in range(o + 1):
            c = out[o_cov + o * d_out + p] - out[o_mean + o] * out[o_mean + p]
            out[o_cov + o * d_out + p] = c
            out[o_cov + p * d_out + o] = c


@njit(cache=True, nogil=True, error_model="numpy")
def gmr_flat(x, P, layout, out):  # pragma: no cover - compiled
    """Every group of a flat pack (:func:`gmr_at`) conditioned on the same input ``x``, in one call."""
    for g in range(layout[0]):
        gmr_at(x, 0, P, layout, g, out, 0)


@njit(cache=True, nogil=True, error_model="numpy")
def gmr_rows(X, P, layout, out):  # pragma: no cover - compiled
    """:func:`gmr_flat` for every row of ``X`` (n, d_in) into the rows of ``out`` (n, out_size)."""
    for n in range(X.shape[0]):
        gmr_flat(X[n], P, layout, out[n])


def warm_up() -> None:
    """Compile every kernel for float64 inputs (call before a real-time loop)."""
    K, d_in, d_out = 1, 1, 1
    P = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0])  # log_norm, mu, prec_chol, A, b, cov, work
    layout = np.array([1, K, d_in, d_out, 0, 1, 2, 3, 4, 5, 6, 7, 0, 1], dtype=np.int64)
    out = np.empty(2)
    gmr_at(np.zeros(d_in), 0, P, layout, 0, out, 0)
    gmr_flat(np.zeros(d_in), P, layout, out)
    gmr_rows(np.zeros((1, d_in)), P, layout, np.empty((1, 2)))
