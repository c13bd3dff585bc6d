"""Model-free baselines: zero-order hold and linear extrapolation.

Both accept every usable (finite, ``|v| <= MAX_ABS``) field and drop the rest;
they never reject a finite corrupted value.  Fields are independent.
"""

from __future__ import annotations

import math

import numpy as np

from ._base import (
    MAX_ABS,
    Predictor,
    as_values,
    check_name,
    check_start,
    not_ready,
    per_field,
    positive,
    usable,
    wrong_length,
)

__all__ = ["HoldPredictor", "LinearPredictor"]

_BIG = MAX_ABS


class HoldPredictor(Predictor):
    """Zero-order hold: render the last accepted value of each field.

    Parameters
    ----------
    drift_var_per_s : float or sequence of float, default 0.0
        Variance growth of the held value per second of age (units**2/s), one
        value or one per field.  Used only for :attr:`cov`.
    name : str, default "hold"

    Notes
    -----
    ``cov`` is ``diag(drift_var_per_s * age_s)`` where ``age_s`` is the time
    since the field's last accepted value (a random-walk model of the signal;
    zero for an accepted field, and always zero with the default).
    """

    def __init__(self, drift_var_per_s: float | tuple[float, ...] = 0.0, name: str = "hold") -> None:
        self.drift_var_per_s = drift_var_per_s
        self.name = name

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        owner = type(self).__name__
        check_name(owner, self.name)
        values, t0 = check_start(owner, y0, t0_s)
        d = len(values)
        self._drift = per_field(owner, "drift_var_per_s", self.drift_var_per_s, d, "non_negative")
        self._d = d
        self._last = values
        self._t_last = [t0] * d
        self._t = t0
        self._acc = [False] * d
        self.accepted = False
        self._ready = True

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        if t_s > self._t:
            self._t = t_s
        t = self._t
        last = self._last
        d = self._d
        if y is None:
            self._acc = [False] * d
            self.accepted = False
            return np.array(last)
        ys = as_values(y)
        if len(ys) != d:
            raise wrong_length(type(self).__name__, len(ys), d)
        acc = [False] * d
        t_last = self._t_last
        for a in range(d):
            v = ys[a]
            if -_BIG <= v <= _BIG:
                last[a] = v
                t_last[a] = t
                acc[a] = True
        self._acc = acc
        self.accepted = all(acc)
        return np.array(last)

    @property
    def cov(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        age = np.subtract(self._t, self._t_last)
        return np.diag(np.asarray(self._drift) * age)

    @property
    def accepted_fields(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        return np.array(self._acc, dtype=bool)

    def _batch_key(self) -> tuple[object, ...]:
        return ("hold",)

    def _lane_spec(self, field: int) -> tuple[float, ...]:
        return (self._last[field],)

    @classmethod
    def _batch_run(
        cls, key: tuple[object, ...], specs: np.ndarray, values: np.ndarray, arrived: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        n, L = values.shape
        ok = arrived & usable(values)
        newest = np.maximum.accumulate(np.where(ok, np.arange(n)[:, None], -1), axis=0)
        held = values[np.maximum(newest, 0), np.arange(L)[None, :]]
        return np.where(newest >= 0, held, specs[:, 0][None, :])


class LinearPredictor(Predictor):
    """Linear extrapolation from the last two accepted values of each field.

    The slope is ``(y2 - y1) / (t2 - t1)`` over the two newest accepted values
    of the field (zero until two have been accepted at different times; the
    ``y0`` given to :meth:`reset` counts as the first).  Between accepted
    values the field is ``y2 + slope * min(t - t2, horizon_s)``: with a horizon
    the extrapolation stops and holds after ``horizon_s``.

    Parameters
    ----------
    horizon_s : float or None, default None
        Longest extrapolation, seconds (> 0); None extrapolates without limit.
    drift_var_per_s : float or sequence of float, default 0.0
        Variance growth per second of extrapolation (units**2/s), for :attr:`cov`.
    name : str, default "linear"

    Notes
    -----
    ``cov`` is ``diag(drift_var_per_s * age_s)`` as for :class:`HoldPredictor`.
    """

    def __init__(
        self,
        horizon_s: float | None = None,
        drift_var_per_s: float | tuple[float, ...] = 0.0,
        name: str = "linear",
    ) -> None:
        self.horizon_s = horizon_s
        self.drift_var_per_s = drift_var_per_s
        self.name = name

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        owner = type(self).__name__
        check_name(owner, self.name)
        values, t0 = check_start(owner, y0, t0_s)
        d = len(values)
        self._horizon = math.inf if self.horizon_s is None else positive(owner, "horizon_s", self.horizon_s)
        self._drift = per_field(owner, "drift_var_per_s", self.drift_var_per_s, d, "non_negative")
        self._d = d
        self._y2 = values
        self._t2 = [t0] * d
        self._slope = [0.0] * d
        self._t = t0
        self._acc = [False] * d
        self.accepted = False
        self._ready = True

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        if t_s > self._t:
            self._t = t_s
        t = self._t
        d = self._d
        y2, t2, slope, h = self._y2, self._t2, self._slope, self._horizon
        acc = [False] * d
        out = [0.0] * d
        ys = None
        if y is not None:
            ys = as_values(y)
            if len(ys) != d:
                raise wrong_length(type(self).__name__, len(ys), d)
        for a in range(d):
            if ys is not None:
                v = ys[a]
                if -_BIG <= v <= _BIG:
                    dt = t - t2[a]
                    # a second value at the same time replaces the first, slope kept
                    if dt > 0.0:
                        slope[a] = (v - y2[a]) / dt
                    y2[a] = v
                    t2[a] = t
                    acc[a] = True
                    out[a] = v
                    continue
            tau = t - t2[a]
            out[a] = y2[a] + slope[a] * (tau if tau < h else h)
        self._acc = acc
        self.accepted = ys is not None and all(acc)
        return np.array(out)

    @property
    def cov(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        age = np.subtract(self._t, self._t2)
        return np.diag(np.asarray(self._drift) * age)

    @property
    def accepted_fields(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        return np.array(self._acc, dtype=bool)

    def _batch_key(self) -> tuple[object, ...]:
        return ("linear",)

    def _lane_spec(self, field: int) -> tuple[float, ...]:
        return (self._y2[field], self._t2[field], self._slope[field], self._horizon)

    @classmethod
    def _batch_run(
        cls, key: tuple[object, ...], specs: np.ndarray, values: np.ndarray, arrived: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        from ._kalman_kernel import linear_lanes  # compiled, the per-step arithmetic above

        vals = np.ascontiguousarray(np.where(arrived, values, np.nan).T)
        out = np.empty_like(vals)
        if vals.shape[1]:
            linear_lanes(np.ascontiguousarray(specs, dtype=np.float64), vals,
                         np.ascontiguousarray(t, dtype=np.float64), out)
        return out.T
