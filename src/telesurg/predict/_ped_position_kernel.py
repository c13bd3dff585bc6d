"""Compiled (numba) kernel of :class:`~telesurg.predict.PEDPositionPredictor`: one whole stream.

It repeats :meth:`PEDPositionPredictor.step` operation for operation -- the
gated constant-velocity filter of each field (:func:`gated_tick`, the same
kernel the gated baseline runs), the breakthrough the slave senses, the
consistency guard and the expert-velocity fusion with the GMR of eqs. 4-8
(:func:`telesurg.model._kernels.gmr_one`, the very function the Python path
calls) -- so its output equals the ``step`` path's bit for bit; the tests
check it.

This kernel calls compiled functions of two other modules.  Numba's on-disk
cache does not notice edits there, so :data:`CALLEE_SOURCES` stamps their
sources: a test fails when a stamp is out of date, and updating the stamp
edits this file, which invalidates its cache.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from telesurg.model._kernels import gmr_one
from telesurg.predict._kalman_kernel import L_PPR, L_TAU, L_XPR, entries_table, gated_tick

__all__ = ["CALLEE_SOURCES", "ped_position_run"]

#: SHA-256 (first 16 hex digits) of the modules whose compiled functions this kernel calls.
CALLEE_SOURCES = {
    "telesurg/model/_kernels.py": "e2281657c83bc6bd",
    "telesurg/predict/_kalman_kernel.py": "bcfc4f11c3adfd63",
}


@njit(cache=True, nogil=True, error_model="numpy")
def ped_position_run(received, arrived, t, step_index, steps, contact_mm, fz_N, has_aux, lanes, nc,  # pragma: no cover
                     y0_z, t0, weight, depth_lo_mm, depth_hi_mm, drop_N, window, plunge_s, cons_sd, cons_alpha,
                     v1, v2, out):
    """Run the whole stream; ``out`` (n, 3) receives the rendered positions.

    Parameters
    ----------
    received : (n, 3) received samples; arrived : (n,) bool.
    t : (n,) non-decreasing tick times, seconds; step_index, steps: their steps
        (:func:`telesurg.predict._kalman_kernel.tick_steps`).
    contact_mm, fz_N : (n,) the ``aux`` columns (NaN: not known this tick).
    has_aux : bool, whether ``aux`` was given at all.
    lanes : (3, L) the gated filter's lane rows after reset (updated in place).
    nc : the filter's ``n_confirm``.
    y0_z, t0 : the start ``z`` and time.
    weight, depth_lo_mm, depth_hi_mm : expert weight and the experts' depth range.
    drop_N, window, plunge_s, cons_sd, cons_alpha : the breakthrough and consistency constants.
    v1, v2 : tuples of the ``velocity`` and ``velocity_force`` GMR matrices
        ``(log_norm, mu_in, prec_chol, A, b, cov_cond)``.
    """
    n = t.shape[0]
    fu = np.empty(11)
    work = np.empty(29)
    table = np.empty((steps.shape[0], 11))
    entries_table(2, lanes[0, L_TAU], steps, table)
    last = -1
    hist = np.empty(window)
    n_hist = 0
    x1 = np.empty(1)
    x2 = np.empty(2)
    vm = np.empty(1)
    vc = np.empty((1, 1))
    lg1 = np.empty(v1[0].shape[0])
    mh1 = np.empty((v1[0].shape[0], 1))
    lg2 = np.empty(v2[0].shape[0])
    mh2 = np.empty((v2[0].shape[0], 1))
    contact = 0.0
    has_contact = False
    fz = 0.0
    has_fz = False
    z_pred = y0_z
    t_ped = t0
    in_gap = False
    res_mean = 0.0
    var_mean = 0.0
    n_cons = 0
    t_break = -math.inf
    for i in range(n):
        ts = t[i]
        if has_aux:
            c = contact_mm[i]
            if math.isfinite(c):
                contact = c
                has_contact = True
            f = fz_N[i]
            if math.isfinite(f):
                fz = f
                has_fz = True
            if has_fz:
                if n_hist == window:
                    for j in range(window - 1):
                        hist[j] = hist[j + 1]
                    n_hist -= 1
                hist[n_hist] = fz
                n_hist += 1
                hmax = hist[0]
                for j in range(1, n_hist):
                    if hist[j] > hmax:
                        hmax = hist[j]
                if hmax - fz >= drop_N:
                    t_break = ts
        dt = ts - t_ped
        if dt < 0.0:
            dt = 0.0
        t_ped = ts
        # the gated filter's step (KalmanPredictor.step)
        k = step_index[i]
        if k != last:
            for c in range(11):
                fu[c] = table[k, c]
            last = k
        got = arrived[i]
        acc_z = False
        for a in range(3):
            v = received[i, a] if got else np.nan
            y, ok = gated_tick(2, nc, True, lanes[a], fu, ts, v, work)
            out[i, a] = y
            if a == 2:
                acc_z = ok
        if acc_z:
            in_gap = False
            z_pred = out[i, 2]
            if has_contact and has_fz and weight > 0.0:
                x2[0] = fz
                x2[1] = out[i, 2] - contact
                gmr_one(x2, v2[0], v2[1], v2[2], v2[3], v2[4], v2[5], vm, vc, lg2, mh2)
                v_m = lanes[2, L_XPR + 1]
                res_mean += cons_alpha * ((v_m - vm[0]) - res_mean)
                var_mean += cons_alpha * (vc[0, 0] - var_mean)
                n_cons += 1
            continue
        consistent = n_cons > 0 and abs(res_mean) <= cons_sd * math.sqrt(var_mean)
        depth = out[i, 2] - contact
        if (not has_contact or weight == 0.0 or ts - t_break > plunge_s or not consistent
                or not (depth_lo_mm <= depth <= depth_hi_mm)):
            in_gap = False
            continue
        v_m = lanes[2, L_XPR + 1]
        p_vv = lanes[2, L_PPR + 2]
        if not in_gap:
            in_gap = True
            z_pred = out[i, 2]
        else:
            if not has_fz:
                x1[0] = z_pred - contact
                gmr_one(x1, v1[0], v1[1], v1[2], v1[3], v1[4], v1[5], vm, vc, lg1, mh1)
            else:
                x2[0] = fz
                x2[1] = z_pred - contact
                gmr_one(x2, v2[0], v2[1], v2[2], v2[3], v2[4], v2[5], vm, vc, lg2, mh2)
            prec_e = weight / max(vc[0, 0], 1e-12)
            prec_m = 1.0 / max(p_vv, 1e-12)
            vel = (v_m * prec_m + vm[0] * prec_e) / (prec_m + prec_e)
            z_pred += vel * dt
        out[i, 2] = z_pred
