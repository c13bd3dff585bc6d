"""Compiled (numba) kernels of the Kalman baselines: whole streams, lane by lane.

A *lane* is one field of one stream with one parameter setting.  The kernels
repeat, in the same floating-point order, the per-step arithmetic of
:class:`~telesurg.predict.KalmanPredictor` (``_step_cv`` / ``_step_ca``), of
:class:`~telesurg.predict.GatedKalmanPredictor`'s gating and jump recovery
(``_reject`` and :func:`~telesurg.predict._gated.candidate_track`) and of
:class:`~telesurg.predict.LinearPredictor`, so their results equal the
Python ``step`` path bit for bit (IEEE + - * / without fast-math; the tests
check it).  They are what :func:`~telesurg.predict.run_batch` and
:func:`~telesurg.predict.tune` run: a few tens of nanoseconds per lane and
tick instead of microseconds.

The white-noise models and the damped constant-velocity model (``tau_s``
with ``"cv"``) have a kernel; :func:`transition_entries` is the one
implementation of their transition entries, called by the per-step path too.
The damped constant-acceleration (Singer) model needs a matrix exponential and
runs step by step.

A lane's state is one float64 row (layout ``L_*`` below), so that
:func:`gated_tick` can also drive the filter inside another kernel (PED's
position predictor).  The kernels here call only each other (numba's on-disk
cache does not notice edits to other modules a cached kernel calls into).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["lane_size", "entries_table", "gated_tick", "kalman_lanes", "linear_lanes", "tick_steps",
           "transition_entries"]

MAX_ABS = 1e100  # as telesurg.predict._base.MAX_ABS (kept literal: no cross-module constant in a kernel)

# Layout of a lane's state row.  State x (up to 3), covariance upper triangle P (up to 6), their
# prior at the current tick, parameters, the time of the last accepted value, the window's count,
# the damping time, and the window of rejected values (n_confirm times, then n_confirm values).
L_X = 0
L_P = 3
L_XPR = 9
L_PPR = 12
L_Q = 18
L_R = 19
L_G2 = 20
L_GAP_AFTER = 21
L_GAP_SCALE = 22
L_AGREE2 = 23
L_REINIT = 24
L_TACC = 25
L_COUNT = 26
L_TAU = 27  # velocity correlation time of the damped cv model, seconds (0: white-noise model)
L_WINDOW = 28


def lane_size(n_confirm: int) -> int:
    """Length of a lane's state row for a window of ``n_confirm`` values."""
    return L_WINDOW + 2 * n_confirm


@njit(cache=True, nogil=True, error_model="numpy")
def _ou_q00(h):  # pragma: no cover - compiled
    """Position variance of the integrated Ornstein-Uhlenbeck velocity over ``h = dt / tau``, in units of ``tau^3``.

    ``h - 2 (1 - e^-h) + (1 - e^-2h) / 2``, which cancels to ``h^3 / 3`` for a
    small ``h``: there the series ``sum_k (-1)^(k+1) (2^(k-1) - 2) h^k / k!``
    (k >= 3, to k = 26) is used instead.
    """
    if h >= 1.0:
        return h + 2.0 * math.expm1(-h) - 0.5 * math.expm1(-2.0 * h)
    term = h * h * h / 6.0  # h^k / k!
    pow2 = 4.0  # 2^(k-1)
    sign = 1.0
    total = 0.0
    for k in range(3, 27):
        total += sign * (pow2 - 2.0) * term
        term = term * h / (k + 1)
        pow2 *= 2.0
        sign = -sign
    return total


@njit(cache=True, nogil=True, error_model="numpy")
def transition_entries(m, dt, tau, fu):  # pragma: no cover - compiled
    """``F`` (upper triangle without ``F[0, 0]``) then unit ``Q`` (upper triangle) into ``fu``.

    cv: ``fu = [f01, f11, u00, u01, u11]``; ca: ``[f01, f02, f11, f12, f22,
    u00, u01, u02, u11, u12, u22]`` (as ``_Discretisation``).  ``tau > 0``
    (cv only) is the damped velocity, an integrated Ornstein-Uhlenbeck process
    ``dv = -v / tau dt + dW``::

        F = [[1, tau a], [0, 1 - a]],   a = 1 - exp(-dt / tau)
        Q = [[tau^3 q00(dt / tau), tau^2 a^2 / 2], [., tau (1 - exp(-2 dt / tau)) / 2]]

    ``tau = 0`` is the white-noise model.  This is the one implementation of
    these entries: the per-step path (``_kalman._transition``) calls it too.
    """
    if m == 2:
        if tau > 0.0:
            h = dt / tau
            a = -math.expm1(-h)
            fu[0] = tau * a
            fu[1] = math.exp(-h)
            fu[2] = tau * tau * tau * _ou_q00(h)
            fu[3] = 0.5 * tau * tau * a * a
            fu[4] = -0.5 * tau * math.expm1(-2.0 * h)
        else:
            fu[0] = dt
            fu[1] = 1.0
            fu[2] = dt * dt * dt / 3.0
            fu[3] = dt * dt / 2.0
            fu[4] = dt
    else:
        fu[0] = dt
        fu[1] = dt * dt / 2.0
        fu[2] = 1.0
        fu[3] = dt
        fu[4] = 1.0
        fu[5] = dt * dt * dt * dt * dt / 20.0
        fu[6] = dt * dt * dt * dt / 8.0
        fu[7] = dt * dt * dt / 6.0
        fu[8] = dt * dt * dt / 3.0
        fu[9] = dt * dt / 2.0
        fu[10] = dt


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _predict(m, fu, src, xs, ps, qs, dst, xd, pd):  # pragma: no cover - compiled
    """``packed_predict``: ``x = F x``, ``P = F P F^T + qs Q`` (triangles) from ``src`` to ``dst``.

    ``xs``/``ps`` (``xd``/``pd``) are the offsets of the state and of its
    covariance triangle in ``src`` (``dst``); offsets, not slices, because an
    array view per tick costs more than the arithmetic.
    """
    if m == 2:
        f01, f11 = fu[0], fu[1]
        u00, u01, u11 = fu[2], fu[3], fu[4]
        x0, x1 = src[xs], src[xs + 1]
        p00, p01, p11 = src[ps], src[ps + 1], src[ps + 2]
        a00 = p00 + f01 * p01
        a01 = p01 + f01 * p11
        dst[xd] = x0 + f01 * x1
        dst[xd + 1] = f11 * x1
        dst[pd] = a00 + a01 * f01 + qs * u00
        dst[pd + 1] = a01 * f11 + qs * u01
        dst[pd + 2] = f11 * f11 * p11 + qs * u11
    else:
        f01, f02, f11, f12, f22 = fu[0], fu[1], fu[2], fu[3], fu[4]
        u00, u01, u02, u11, u12, u22 = fu[5], fu[6], fu[7], fu[8], fu[9], fu[10]
        x0, x1, x2 = src[xs], src[xs + 1], src[xs + 2]
        p00, p01, p02, p11, p12, p22 = src[ps], src[ps + 1], src[ps + 2], src[ps + 3], src[ps + 4], src[ps + 5]
        a00 = p00 + f01 * p01 + f02 * p02
        a01 = p01 + f01 * p11 + f02 * p12
        a02 = p02 + f01 * p12 + f02 * p22
        a11 = f11 * p11 + f12 * p12
        a12 = f11 * p12 + f12 * p22
        a22 = f22 * p22
        dst[xd] = x0 + f01 * x1 + f02 * x2
        dst[xd + 1] = f11 * x1 + f12 * x2
        dst[xd + 2] = f22 * x2
        dst[pd] = a00 + a01 * f01 + a02 * f02 + qs * u00
        dst[pd + 1] = a01 * f11 + a02 * f12 + qs * u01
        dst[pd + 2] = a02 * f22 + qs * u02
        dst[pd + 3] = a11 * f11 + a12 * f12 + qs * u11
        dst[pd + 4] = a12 * f22 + qs * u12
        dst[pd + 5] = a22 * f22 + qs * u22


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _update(m, src, xs, ps, e, S, r, dst, xd, pd):  # pragma: no cover - compiled
    """``packed_update``: the Joseph-form update by innovation ``e``, ``src`` to ``dst`` (offsets as ``_predict``)."""
    if m == 2:
        x0, x1 = src[xs], src[xs + 1]
        p00, p01, p11 = src[ps], src[ps + 1], src[ps + 2]
        k0 = p00 / S
        k1 = p01 / S
        b00 = p00 - k0 * p00
        b01 = p01 - k0 * p01
        b10 = p01 - k1 * p00
        b11 = p11 - k1 * p01
        dst[xd] = x0 + k0 * e
        dst[xd + 1] = x1 + k1 * e
        dst[pd] = b00 - b00 * k0 + r * k0 * k0
        dst[pd + 1] = b01 - b00 * k1 + r * k0 * k1
        dst[pd + 2] = b11 - b10 * k1 + r * k1 * k1
    else:
        x0, x1, x2 = src[xs], src[xs + 1], src[xs + 2]
        p00, p01, p02, p11, p12, p22 = src[ps], src[ps + 1], src[ps + 2], src[ps + 3], src[ps + 4], src[ps + 5]
        k0 = p00 / S
        k1 = p01 / S
        k2 = p02 / S
        b00 = p00 - k0 * p00
        b01 = p01 - k0 * p01
        b02 = p02 - k0 * p02
        b10 = p01 - k1 * p00
        b11 = p11 - k1 * p01
        b12 = p12 - k1 * p02
        b20 = p02 - k2 * p00
        b22 = p22 - k2 * p02
        dst[xd] = x0 + k0 * e
        dst[xd + 1] = x1 + k1 * e
        dst[xd + 2] = x2 + k2 * e
        dst[pd] = b00 - b00 * k0 + r * k0 * k0
        dst[pd + 1] = b01 - b00 * k1 + r * k0 * k1
        dst[pd + 2] = b02 - b00 * k2 + r * k0 * k2
        dst[pd + 3] = b11 - b10 * k1 + r * k1 * k1
        dst[pd + 4] = b12 - b10 * k2 + r * k1 * k2
        dst[pd + 5] = b22 - b20 * k2 + r * k2 * k2


@njit(cache=True, nogil=True, error_model="numpy")
def _candidate(m, nc, lane, work):  # pragma: no cover - compiled
    """``candidate_track`` on the lane's full window: do its values agree?  The new posterior in ``work[0:9]``.

    ``work`` layout: posterior x (0:3) and P (3:9), prior x (9:12) and P (12:18), entries (18:29).
    """
    r = lane[L_R]
    q = lane[L_Q]
    s = lane[L_REINIT]
    agree2 = lane[L_AGREE2]
    wt = L_WINDOW
    wv = L_WINDOW + nc
    zero = r * 0.0
    work[0] = lane[wv]
    work[1] = lane[L_XPR + 1]
    if m == 2:
        work[3] = r
        work[4] = zero
        work[5] = lane[L_PPR + 2] * s
    else:
        work[2] = lane[L_XPR + 2]
        work[3] = r
        work[4] = zero
        work[5] = zero
        work[6] = lane[L_PPR + 3] * s
        work[7] = lane[L_PPR + 4] * s
        work[8] = lane[L_PPR + 5] * s
    fu = work[18:29]
    agree = True
    for j in range(1, nc):
        transition_entries(m, lane[wt + j] - lane[wt + j - 1], lane[L_TAU], fu)
        _predict(m, fu, work, 0, 3, q, work, 9, 12)
        S = work[12] + r
        e = lane[wv + j] - work[9]
        agree = agree and (e * e <= agree2 * S)
        _update(m, work, 9, 12, e, S, r, work, 0, 3)
    return agree


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def gated_tick(m, nc, gated, lane, fu, t, v, work):  # pragma: no cover - compiled
    """One tick of one lane: predict to ``t``, then gate and update with ``v`` (NaN: nothing arrived).

    ``fu`` holds the transition entries of this tick's ``dt``; ``t`` is the
    filter's time (the largest tick time so far).  Updates ``lane`` in place
    (state, prior, last-accepted time, window) and returns ``(rendered, accepted)``.
    ``work`` is a scratch array of at least 29 floats.
    """
    q = lane[L_Q]
    qs = q * lane[L_GAP_SCALE] if t - lane[L_TACC] > lane[L_GAP_AFTER] else q
    _predict(m, fu, lane, L_X, L_P, qs, lane, L_XPR, L_PPR)
    k2 = m * (m + 1) // 2
    r = lane[L_R]
    S = lane[L_PPR] + r
    if -MAX_ABS <= v <= MAX_ABS:
        e = v - lane[L_XPR]
        if e * e <= lane[L_G2] * S:
            _update(m, lane, L_XPR, L_PPR, e, S, r, lane, L_X, L_P)
            lane[L_TACC] = t
            lane[L_COUNT] = 0.0
            return v, True
        if gated:
            c = int(lane[L_COUNT])
            wt = L_WINDOW
            wv = L_WINDOW + nc
            if c == nc:  # slide the full window
                for j in range(nc - 1):
                    lane[wt + j] = lane[wt + j + 1]
                    lane[wv + j] = lane[wv + j + 1]
                c -= 1
            lane[wt + c] = t
            lane[wv + c] = v
            c += 1
            lane[L_COUNT] = float(c)
            if c == nc and _candidate(m, nc, lane, work):
                for j in range(m):
                    lane[L_X + j] = work[j]
                for j in range(k2):
                    lane[L_P + j] = work[3 + j]
                lane[L_COUNT] = 0.0
                lane[L_TACC] = t
                return v, True
    for j in range(m):
        lane[L_X + j] = lane[L_XPR + j]
    for j in range(k2):
        lane[L_P + j] = lane[L_PPR + j]
    return lane[L_XPR], False


def tick_steps(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each tick's step ``dt`` as ``(index, unique)``: ``unique[index[i]] == t[i] - t[i-1]`` (0 at tick 0).

    The step of a tick is what ``step`` computes from non-decreasing tick
    times; the kernels look the transition entries up per distinct step
    instead of recomputing them (the steps of ``arange(n) * period`` differ in
    their last bits, so "recompute when dt changes" would mean every tick).
    """
    t = np.ascontiguousarray(t, dtype=np.float64)
    d = np.diff(t, prepend=t[:1]) if t.size else t
    unique, index = np.unique(d, return_inverse=True)
    return np.ascontiguousarray(index, dtype=np.int64), np.ascontiguousarray(unique)


@njit(cache=True, nogil=True, error_model="numpy")
def entries_table(m, tau, steps, table):  # pragma: no cover - compiled
    """:func:`transition_entries` of every step in ``steps`` into the rows of ``table`` (len(steps), 11)."""
    for u in range(steps.shape[0]):
        transition_entries(m, steps[u], tau, table[u])


@njit(cache=True, nogil=True, error_model="numpy")
def kalman_lanes(m, nc, gated, lanes, values, t, step_index, steps, out):  # pragma: no cover - compiled
    """Every lane over every tick: ``values`` (L, n) received (NaN: nothing arrived), ``out`` (L, n).

    ``lanes`` (L, lane_size(nc)) holds each lane's state after ``reset`` and is
    updated in place; ``t`` (n,) non-decreasing tick times and
    ``(step_index, steps)`` their steps (:func:`tick_steps`).
    """
    n = t.shape[0]
    fu = np.empty(11)
    work = np.empty(29)
    table = np.empty((steps.shape[0], 11))
    for j in range(lanes.shape[0]):
        lane = lanes[j]
        entries_table(m, lane[L_TAU], steps, table)
        last = -1
        for i in range(n):
            k = step_index[i]
            if k != last:
                for c in range(11):
                    fu[c] = table[k, c]
                last = k
            y, _ = gated_tick(m, nc, gated, lane, fu, t[i], values[j, i], work)
            out[j, i] = y


@njit(cache=True, nogil=True, error_model="numpy")
def linear_lanes(specs, values, t, out):  # pragma: no cover - compiled
    """:class:`LinearPredictor` on every lane: ``specs`` (L, 4) ``[y2, t2, slope, horizon]``, ``values`` (L, n)."""
    n = t.shape[0]
    for j in range(specs.shape[0]):
        y2 = specs[j, 0]
        t2 = specs[j, 1]
        slope = specs[j, 2]
        h = specs[j, 3]
        tc = t[0]
        for i in range(n):
            if t[i] > tc:
                tc = t[i]
            v = values[j, i]
            if -MAX_ABS <= v <= MAX_ABS:
                dt = tc - t2
                if dt > 0.0:
                    slope = (v - y2) / dt
                y2 = v
                t2 = tc
                out[j, i] = v
                continue
            tau = tc - t2
            out[j, i] = y2 + slope * (tau if tau < h else h)
