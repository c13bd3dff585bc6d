"""Numba whole-stream kernel of :class:`telesurg.predict.PEDForcePredictor`.

:func:`ped_force_run` repeats :meth:`PEDForcePredictor.step
<telesurg.predict.PEDForcePredictor.step>` for every tick of one stream and
gives its rendered values bit for bit: every branch of ``step`` and of
``_breakthrough`` is ported in the same floating-point operation order
(numba without ``fastmath`` evaluates ``+ - * / sqrt`` as IEEE double, like
CPython), and the force-transition GMR is conditioned by the very
:func:`telesurg.model._kernels.gmr_one` the Python path calls.  The kernel
takes plain arrays and numbers only; :meth:`PEDForcePredictor._run_compiled
<telesurg.predict.PEDForcePredictor._run_compiled>` builds them from the
predictor after ``reset``.

Python semantics kept by hand:

* ``sum(window) / len(window)`` in ``_agree`` is a left-to-right sum from 0
  on CPython 3.11, but a Neumaier-compensated sum on CPython >= 3.12 (the
  built-in ``sum`` of floats changed); ``compensated_sum`` selects which.
* ``del w[0]`` of the pending windows is a shift of a fixed row of length
  ``n_confirm`` with a count.
* ``max(rate * dt, min_rise)`` returns its first argument unless the second
  is strictly larger (so a NaN first argument is kept).
* ``_z_anchor is None`` and ``_cand is None`` are boolean flags.
* The usable-value test ``-MAX_ABS <= v <= MAX_ABS`` is false for NaN.

Every constant is an argument: numba freezes module globals into the cached
machine code, and the cache would not notice a constant changed in another
module.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from telesurg.model._kernels import gmr_one

__all__ = ["CALLEE_SOURCES", "ped_force_run", "window_mean"]

#: SHA-256 (first 16 hex digits) of every module whose jitted functions the kernels here call.
#: Numba's on-disk cache (``cache=True``) is keyed on this file's own timestamp and size only:
#: after an edit of a callee's module it would keep loading machine code with the old callee
#: inlined.  The stamp makes such an edit edit this file too, which invalidates its cache;
#: ``tests/predict/test_ped_force_kernel.py`` fails until the stamp is updated.
CALLEE_SOURCES = {"telesurg/model/_kernels.py": "e2281657c83bc6bd"}

# Outcomes of the breakthrough test (as REJECT, CANDIDATE, ACCEPT of telesurg.predict._ped).
_REJECT = 0
_CANDIDATE = 1
_ACCEPT = 2


@njit(cache=True, nogil=True, error_model="numpy")
def window_mean(w, count, compensated_sum):  # pragma: no cover - compiled
    """``sum(w[:count]) / count`` as CPython's built-in ``sum`` computes it.

    Parameters
    ----------
    w : (m,) float64 window, the first ``count`` entries used (``count >= 1``).
    count : int, number of values in the window.
    compensated_sum : bool
        True for CPython >= 3.12 (Neumaier-compensated float ``sum``),
        False for CPython 3.11 (plain left-to-right sum).
    """
    s = 0.0 + w[0]  # sum() starts from the int 0
    if compensated_sum:
        c = 0.0
        for k in range(1, count):
            x = w[k]
            t = s + x
            if abs(s) >= abs(x):
                c += (s - t) + x
            else:
                c += (x - t) + s
            s = t
        if c != 0.0 and math.isfinite(c):
            s += c
    else:
        for k in range(1, count):
            s += w[k]
    return s / count


@njit(cache=True, nogil=True, error_model="numpy")
def _breakthrough(depth_mm, force_before_N, fz_N, dt_s, rate, n_received, n_rejected, gate, noise,
                  corruption_range, eps_rejected, eps_accepted, min_rise, box_lo, box_hi, box_centre,
                  box_sd):  # pragma: no cover - compiled
    """``PEDForcePredictor._breakthrough``: ``(verdict, tolerance_N)`` for a fall of fz."""
    for k in range(box_lo.shape[0]):
        if not (box_lo[k, 0] <= depth_mm and depth_mm <= box_hi[k, 0] and box_lo[k, 1] <= force_before_N
                and box_lo[k, 2] <= fz_N and fz_N <= box_hi[k, 2]):
            continue
        if fz_N < -gate * noise:
            return _REJECT, 0.0
        sd_b = box_sd[k, 1]
        sd_a = box_sd[k, 2]
        rise_N = rate * dt_s
        if min_rise > rise_N:  # Python's max(rate * dt_s, min_rise)
            rise_N = min_rise
        zb = (force_before_N - box_centre[k, 1]) / sd_b
        surv = 0.5 * math.erfc(zb / math.sqrt(2.0))
        surv_next = 0.5 * math.erfc((zb + rise_N / sd_b) / math.sqrt(2.0))
        if surv > 1e-300:
            h = (surv - surv_next) / surv
        else:
            h = 1.0
        za = (fz_N - box_centre[k, 2]) / sd_a
        lik = math.exp(-0.5 * za * za) / (sd_a * math.sqrt(2.0 * math.pi))
        eps = (n_rejected + eps_rejected) / (n_received + eps_rejected + eps_accepted)
        if h * lik >= eps * (1.0 - h) / corruption_range:
            return _ACCEPT, sd_a
        return _CANDIDATE, sd_a
    return _REJECT, 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def ped_force_run(received, arrived, t, depth,
                  f0, z0, has_anchor0, z_anchor0, pending0, n_pending0, alt_fz0, alt_until0,
                  n_received0, n_rejected0, rate0, t_fz0, has_cand0, cand_value0, cand_tol0,
                  gate, noise, n_confirm, drop_min, revert_window_s, corruption_range,
                  eps_rejected, eps_accepted, min_rise, rate_weight, max_abs, compensated_sum,
                  box_lo, box_hi, box_centre, box_sd,
                  log_norm, mu_in, prec_chol, A, b, cov_cond,
                  out):  # pragma: no cover - compiled
    """Every ``PEDForcePredictor.step`` of one stream; the rendered values into ``out``.

    Tick ``i`` is ``step(t[i], received[i] if arrived[i] else None, [depth[i]])``.
    No argument is modified except ``out``.

    Parameters
    ----------
    received : (n, 3) float64
        Received samples ``[fx, fy, fz]``; read only where ``arrived``.
    arrived : (n,) bool
        A sample arrived at tick ``i``.
    t : (n,) float64
        Tick times, seconds.
    depth : (n,) float64
        Depth known at tick ``i``, millimetres; non-finite (NaN: no ``aux``)
        leaves the depth unchanged.
    f0 : (3,) float64
        Anchor force, the last accepted sample (``_f``).
    z0 : float
        Current depth (``_z``).
    has_anchor0 : bool
        ``_z_anchor is not None``.
    z_anchor0 : float
        Depth of the anchor (``_z_anchor``; ignored unless ``has_anchor0``).
    pending0 : (3, n_confirm) float64
        Rejected values waiting for confirmation, per field (``_pending``).
    n_pending0 : (3,) int64
        Lengths of the windows in ``pending0``.
    alt_fz0, alt_until0 : float
        Level before an accepted drop and how long a return to it is accepted
        (``_alt_fz``, ``_alt_until_s``; ``-inf``: none).
    n_received0, n_rejected0 : int
        Axial samples received and rejected so far.
    rate0 : float
        Recent rate of the accepted axial force, N/s.
    t_fz0 : float
        Time of the last accepted axial sample.
    has_cand0 : bool
        ``_cand is not None``.
    cand_value0, cand_tol0 : float
        ``_cand`` (ignored unless ``has_cand0``).
    gate, noise : float
        ``gate_sigma`` and ``noise_N`` as validated by ``reset``.
    n_confirm : int
        Rejected samples that confirm a change.
    drop_min : float
        ``drop_min_N``.
    revert_window_s : float
    corruption_range : float
        ``corruption_range_N``.
    eps_rejected, eps_accepted : float
        Beta prior of the axial corruption rate (``_EPS_PRIOR``).
    min_rise : float
        ``_MIN_RISE_N``.
    rate_weight : float
        ``_RATE_WEIGHT``.
    max_abs : float
        ``MAX_ABS``.
    compensated_sum : bool
        CPython's ``sum`` of floats is compensated (>= 3.12), see :func:`window_mean`.
    box_lo, box_hi, box_centre, box_sd : (n_boxes, 3) float64
        The breakthrough boxes over ``[depth, force before, force after]``.
    log_norm, mu_in, prec_chol, A, b, cov_cond : float64 arrays
        The ``force_step`` regressor's matrices (see :func:`telesurg.model._kernels.gmr_one`).
    out : (n, 3) float64
        Output, the rendered value at each tick.
    """
    n = received.shape[0]
    K = log_norm.shape[0]
    d_out = b.shape[1]
    log_gamma = np.empty(K)
    mu_hat = np.empty((K, d_out))
    x = np.empty(3)
    mean = np.empty(d_out)
    pcov = np.empty((d_out, d_out))
    pred = np.empty(3)
    f = f0.copy()
    pending = pending0.copy()
    n_pending = n_pending0.copy()
    z = z0
    has_anchor = has_anchor0
    z_anchor = z_anchor0
    alt_fz = alt_fz0
    alt_until = alt_until0
    n_received = n_received0
    n_rejected = n_rejected0
    rate = rate0
    t_fz = t_fz0
    has_cand = has_cand0
    cand_value = cand_value0
    cand_tol = cand_tol0
    noise2 = noise * noise
    agree_tol = gate * noise * math.sqrt(2.0)
    for i in range(n):
        t_s = t[i]
        d = depth[i]
        if math.isfinite(d):
            z = d
        if not has_anchor:
            z_anchor = z
            has_anchor = True
        x[0] = f[2]
        x[1] = z - z_anchor
        x[2] = z_anchor
        gmr_one(x, log_norm, mu_in, prec_chol, A, b, cov_cond, mean, pcov, log_gamma, mu_hat)
        for j in range(3):
            pred[j] = f[j] + mean[j]
        if not arrived[i]:
            for j in range(3):
                out[i, j] = pred[j]
            continue
        n_acc = 0
        for j in range(3):
            v = received[i, j]
            ok = False
            if -max_abs <= v and v <= max_abs:
                sd = math.sqrt(pcov[j, j] + noise2)
                ok = abs(v - pred[j]) <= gate * sd
                if not ok and j == 2 and f[2] - v >= drop_min:
                    verdict, tol = _breakthrough(z, f[2], v, t_s - t_fz, rate, n_received, n_rejected, gate,
                                                 noise, corruption_range, eps_rejected, eps_accepted, min_rise,
                                                 box_lo, box_hi, box_centre, box_sd)
                    if verdict == _CANDIDATE and has_cand and abs(v - cand_value) <= cand_tol:
                        verdict = _ACCEPT  # the second sample of a drop inside a layer's box agrees with the first
                    if verdict == _CANDIDATE:
                        has_cand = True
                        cand_value = v
                        cand_tol = tol
                    else:
                        has_cand = False
                    ok = verdict == _ACCEPT
                    if ok:
                        alt_fz = f[2]
                        alt_until = t_s + revert_window_s
                elif not ok and j == 2 and t_s <= alt_until and abs(v - alt_fz) <= gate * sd:
                    ok = True
                    alt_until = -np.inf
                if not ok:
                    c = n_pending[j]
                    if c < n_confirm:
                        pending[j, c] = v
                        c += 1
                    else:  # append, then del w[0]
                        for k in range(n_confirm - 1):
                            pending[j, k] = pending[j, k + 1]
                        pending[j, n_confirm - 1] = v
                    n_pending[j] = c
                    if c == n_confirm:
                        m = window_mean(pending[j], c, compensated_sum)
                        ok = True
                        for k in range(c):
                            if not abs(pending[j, k] - m) <= agree_tol:
                                ok = False
                                break
            if j == 2:
                n_received += 1
                if not ok:
                    n_rejected += 1
                else:
                    dt = t_s - t_fz
                    inc = v - f[2]
                    if dt > 0.0 and abs(inc) < drop_min:
                        rate += rate_weight * (inc / dt - rate)
                    t_fz = t_s
                    has_cand = False
            if ok:
                n_pending[j] = 0
                out[i, j] = v
                n_acc += 1
            else:
                out[i, j] = pred[j]
        if n_acc > 0:  # the accepted fields re-anchor the prediction; the rejected ones carry their prediction
            for j in range(3):
                f[j] = out[i, j]
            z_anchor = z
