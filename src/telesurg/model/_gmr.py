"""Gaussian mixture regression (GMR), eqs. 3-8 of the paper.

Given a joint mixture over ``[outputs, inputs]`` (eq. 3 partitions each
component into output and input blocks), the conditional ``p(out | in = x)``
is again a mixture whose components have

* mean ``mu_o,k + Sigma_oi,k Sigma_ii,k^-1 (x - mu_i,k)``  (eq. 4),
* covariance ``Sigma_oo,k - Sigma_oi,k Sigma_ii,k^-1 Sigma_io,k``  (eq. 5; the
  paper prints a ``+``, the Schur complement has a ``-``),
* weight ``gamma_k(x) ∝ w_k N(x; mu_i,k, Sigma_ii,k)``  (eq. 6), computed in
  log space with log-sum-exp.

The moments of that mixture are the GMR prediction: the mean
``mu = sum_k gamma_k mu_k`` (eq. 7) and, by the law of total covariance,
``Sigma = sum_k gamma_k (Sigma_k + mu_k mu_k^T) - mu mu^T``.  Eq. 8 as printed
(``sum_k gamma_k mu_k``) is a typesetting error: it repeats eq. 7.

Conditioning works on any subset of the joint's dimensions (not only depth).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from telesurg.errors import ConfigError
from telesurg.model import _kernels
from telesurg.model._mixture import GaussianMixture

__all__ = ["GMR", "RegressionMatrices"]


class RegressionMatrices:
    """Per-component arrays that a GMR query needs, precomputed once.

    Attributes
    ----------
    log_norm : ndarray, shape (K,)
        ``log w_k - d_in/2 log 2 pi - log |L_k|`` of the input marginal.
    mu_in : ndarray, shape (K, d_in)
    prec_chol : ndarray, shape (K, d_in, d_in)
        Lower-triangular ``L_k^-1`` with ``Sigma_ii,k = L_k L_k^T``.
    A : ndarray, shape (K, d_out, d_in)
        ``Sigma_oi,k Sigma_ii,k^-1`` (eq. 4).
    b : ndarray, shape (K, d_out)
        ``mu_o,k - A_k mu_i,k``.
    cov_cond : ndarray, shape (K, d_out, d_out)
        Schur complement (eq. 5).
    """

    __slots__ = ("log_norm", "mu_in", "prec_chol", "A", "b", "cov_cond")

    def __init__(self, mixture: GaussianMixture, in_idx: NDArray[np.intp], out_idx: NDArray[np.intp]) -> None:
        K = mixture.n_components
        d_in, d_out = in_idx.size, out_idx.size
        self.log_norm = np.empty(K)
        self.mu_in = np.ascontiguousarray(mixture.means[:, in_idx])
        self.prec_chol = np.zeros((K, d_in, d_in))
        self.A = np.empty((K, d_out, d_in))
        self.b = np.empty((K, d_out))
        self.cov_cond = np.empty((K, d_out, d_out))
        for k in range(K):
            S = mixture.covariances[k]
            S_ii = S[np.ix_(in_idx, in_idx)]
            S_io = S[np.ix_(in_idx, out_idx)]
            S_oo = S[np.ix_(out_idx, out_idx)]
            try:
                L = np.linalg.cholesky(S_ii)
            except np.linalg.LinAlgError:
                raise ConfigError(
                    f"input block of component {k} is singular: raise reg_covar or condition on fewer dimensions"
                ) from None
            L_inv = np.linalg.solve(L, np.eye(d_in))
            self.prec_chol[k] = np.tril(L_inv)
            A = np.linalg.solve(S_ii, S_io).T
            self.A[k] = A
            self.b[k] = mixture.means[k, out_idx] - A @ mixture.means[k, in_idx]
            C = S_oo - A @ S_io
            self.cov_cond[k] = 0.5 * (C + C.T)
            with np.errstate(divide="ignore"):
                log_w = np.log(mixture.weights[k])
            self.log_norm[k] = log_w - 0.5 * d_in * np.log(2.0 * np.pi) - np.log(np.diag(L)).sum()


class GMR:
    """Gaussian mixture regression ``p(predict | given = x)`` of a mixture.

    Parameters
    ----------
    mixture : GaussianMixture
        The joint density (eq. 2).
    given : sequence of str
        Names of the input dimensions to condition on (e.g. ``["depth_mm"]``,
        or ``["depth_mm", "fz_N", "ddepth_mm"]``).
    predict : sequence of str, optional
        Names of the output dimensions; default all dimensions not in ``given``.

    Examples
    --------
    >>> gmr = GMR(mixture, given=["depth_mm"])          # doctest: +SKIP
    >>> mean, cov = gmr.predict([12.5])                 # doctest: +SKIP
    """

    def __init__(self, mixture: GaussianMixture, given: Sequence[str], predict: Sequence[str] | None = None) -> None:
        given = [given] if isinstance(given, str) else list(given)
        if not given:
            raise ConfigError("GMR needs at least one input dimension to condition on")
        if predict is None:
            predict = [d for d in mixture.dims if d not in given]
        else:
            predict = [predict] if isinstance(predict, str) else list(predict)
        if not predict:
            raise ConfigError("GMR needs at least one output dimension")
        overlap = set(given) & set(predict)
        if overlap:
            raise ConfigError(f"dimensions both given and predicted: {sorted(overlap)}")
        self.mixture = mixture
        self.given: tuple[str, ...] = tuple(given)
        self.predicted: tuple[str, ...] = tuple(predict)
        self.matrices = RegressionMatrices(mixture, mixture.index(given), mixture.index(predict))
        self._P, self._I, self._out_size = _pack([self])
        self._out = np.empty(self._out_size)

    @property
    def n_inputs(self) -> int:
        return len(self.given)

    @property
    def n_outputs(self) -> int:
        return len(self.predicted)

    def predict_into(self, x: NDArray[np.float64], mean_out: NDArray[np.float64], cov_out: NDArray[np.float64]) -> None:
        """Unchecked single query into caller-owned buffers (the 1 kHz path).

        ``x`` must be a contiguous float64 array of shape (d_in,); ``mean_out``
        (d_out,) and ``cov_out`` (d_out, d_out) are overwritten.  Not
        thread-safe (shares work buffers).
        """
        _kernels.gmr_at(x, 0, self._P, self._I, 0, self._out, 0)
        d = self.n_outputs
        mean_out[:] = self._out[:d]
        cov_out[:] = self._out[d:].reshape(d, d)

    def predict(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Conditional mean (eq. 7) and covariance at one input.

        Parameters
        ----------
        x : array_like, shape (d_in,)
            Values of the ``given`` dimensions, in that order.

        Returns
        -------
        mean : ndarray, shape (d_out,)
        cov : ndarray, shape (d_out, d_out)
        """
        xv = self._check_inputs(x)[0]
        mean = np.empty(self.n_outputs)
        cov = np.empty((self.n_outputs, self.n_outputs))
        self.predict_into(xv, mean, cov)
        return mean, cov

    def predict_batch(self, X: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Conditional means and covariances for each row of ``X`` (n, d_in).

        A 1-D ``X`` is read as n values of a single input dimension.

        Returns
        -------
        means : ndarray, shape (n, d_out)
        covs : ndarray, shape (n, d_out, d_out)
        """
        Xv = self._check_inputs(X)
        n, d = Xv.shape[0], self.n_outputs
        out = np.empty((n, self._out_size))
        _kernels.gmr_rows(Xv, self._P, self._I, out)
        return np.ascontiguousarray(out[:, :d]), out[:, d:].reshape(n, d, d).copy()

    def conditional_mixture(self, x: ArrayLike) -> GaussianMixture:
        """The full conditional mixture ``p(predict | given = x)`` (eqs. 4-6)."""
        xv = self._check_inputs(x)[0]
        m = self.matrices
        z = np.einsum("kij,kj->ki", m.prec_chol, xv[None, :] - m.mu_in)
        lg = m.log_norm - 0.5 * np.sum(z * z, axis=1)
        g = np.exp(lg - lg.max())
        g /= g.sum()
        means = m.b + np.einsum("koi,i->ko", m.A, xv)
        return GaussianMixture(g, means, m.cov_cond.copy(), self.predicted)

    def _check_inputs(self, X: ArrayLike) -> NDArray[np.float64]:
        arr = np.asarray(X, dtype=np.float64)
        d = self.n_inputs
        if arr.ndim == 0:
            arr = arr.reshape(1, 1)
        elif arr.ndim == 1:
            arr = arr.reshape(-1, 1) if d == 1 else arr.reshape(1, -1)
        if arr.ndim != 2 or arr.shape[1] != d:
            raise ConfigError(f"inputs must have {d} column(s) {list(self.given)}, found shape {np.shape(X)}")
        if not np.all(np.isfinite(arr)):
            raise ConfigError("inputs must be finite numbers")
        return np.ascontiguousarray(arr)


class PackedGMR:
    """Several GMRs in one buffer, queried in one kernel call.

    This is the 1 kHz path of :meth:`telesurg.model.ExpertModel.query` and of
    PED's compiled ticks: every group's regression matrices live in one
    buffer (see :func:`telesurg.model._kernels.gmr_at`), so a query costs
    one dispatch, or none inside another kernel.

    Parameters
    ----------
    regressors : sequence of GMR
    shared_inputs : bool, default True
        Require every regressor to condition on the same ``given`` dimensions
        (what :meth:`query_into` assumes); False packs regressors with
        different inputs for kernels that query one group at a time.

    Attributes
    ----------
    buffers : tuple of ndarray
        ``(P, layout)``, the float64 buffer and int64 layout of
        :func:`~telesurg.model._kernels.gmr_at`.
    out_slices : list of (slice, slice, int)
        Per group, where its mean and covariance land in the output and ``d_out``.
    out_size : int
        Length of the output buffer.
    """

    def __init__(self, regressors: Sequence[GMR], *, shared_inputs: bool = True) -> None:
        regs = list(regressors)
        if not regs:
            raise ConfigError("PackedGMR needs at least one regressor")
        given = regs[0].given
        if shared_inputs and any(r.given != given for r in regs):
            raise ConfigError("all packed regressors must condition on the same dimensions")
        self.given = given
        self._P, self._I, self.out_size = _pack(regs)
        self.out_slices: list[tuple[slice, slice, int]] = []
        o_off = 0
        for r in regs:
            d_out = r.n_outputs
            self.out_slices.append((slice(o_off, o_off + d_out), slice(o_off + d_out, o_off + d_out * (d_out + 1)),
                                    d_out))
            o_off += d_out * (d_out + 1)
        self._x = np.empty(len(given))

    @property
    def buffers(self) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        return self._P, self._I

    def query_into(self, x: NDArray[np.float64], out: NDArray[np.float64]) -> None:
        """Unchecked query: ``x`` (d_in,) float64, ``out`` (out_size,) float64."""
        _kernels.gmr_flat(x, self._P, self._I, out)

    def query_scalar(self, value: float, out: NDArray[np.float64]) -> None:
        """Unchecked query of a single-input pack (e.g. depth) into ``out``."""
        self._x[0] = value
        _kernels.gmr_flat(self._x, self._P, self._I, out)

    def unpack(self, out: NDArray[np.float64], i: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Views of regressor ``i``'s mean (d_out,) and covariance (d_out, d_out) in ``out``."""
        ms, cs, d = self.out_slices[i]
        return out[ms], out[cs].reshape(d, d)


def _pack(regs: Sequence[GMR]) -> tuple[NDArray[np.float64], NDArray[np.int64], int]:
    """The flat buffer, layout and output size of :func:`telesurg.model._kernels.gmr_at` for ``regs``."""
    chunks: list[NDArray[np.float64]] = []
    layout = [len(regs)]
    p_off = 0
    o_off = 0
    for r in regs:
        m = r.matrices
        K, d_out = m.b.shape
        layout += [K, r.n_inputs, d_out]
        for arr in (m.log_norm, m.mu_in, m.prec_chol, m.A, m.b, m.cov_cond, np.zeros(K), np.zeros(K * d_out)):
            layout.append(p_off)
            flat = np.ascontiguousarray(arr, dtype=np.float64).ravel()
            chunks.append(flat)
            p_off += flat.size
        layout += [o_off, o_off + d_out]
        o_off += d_out + d_out * d_out
    return np.concatenate(chunks), np.asarray(layout, dtype=np.int64), o_off
