"""Model-free baselines: zero-order hold and linear extrapolation.

Both accept every usable (finite, ``|v| <= MAX_ABS``) field and drop the rest;
they never reject a finite corrupted value.  Fields are independent; their
compiled ticks are in :mod:`telesurg.predict._simple_kernel`.
"""

from __future__ import annotations

import math

import numpy as np

from telesurg._validation import check_name, per_field, positive

from ._base import LanePredictor, check_start

__all__ = ["HoldPredictor", "LinearPredictor"]


class _Extrapolator(LanePredictor):
    """Hold and linear extrapolation: one lane per field, one compiled tick (``_simple_kernel._tick``)."""

    drift_var_per_s: float | tuple[float, ...]

    def _horizon(self, owner: str) -> float:
        raise NotImplementedError

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        from . import _simple_kernel as sk

        owner = type(self).__name__
        check_name(owner, self.name)
        values, t0 = check_start(owner, y0, t0_s)
        horizon = self._horizon(owner)
        self._drift = np.array(per_field(owner, "drift_var_per_s", self.drift_var_per_s, len(values), "non_negative"))
        lanes = np.zeros((len(values), sk.LANE))
        lanes[:, sk.L_Y2] = values
        lanes[:, sk.L_T2] = t0
        lanes[:, sk.L_HORIZON] = horizon
        self._start(sk.extrapolate_step, np.array([t0]), lanes)

    @property
    def cov(self) -> np.ndarray:
        from ._simple_kernel import L_T2

        hdr, lanes = self._checked_state()
        return np.diag(self._drift * (hdr[0] - lanes[:, L_T2]))

    @property
    def accepted_fields(self) -> np.ndarray:
        from ._simple_kernel import L_ACC

        return self._checked_state()[1][:, L_ACC] != 0.0

    def _batch_key(self) -> tuple[object, ...]:
        return ("extrapolate",)

    @classmethod
    def _batch_run(
        cls, key: tuple[object, ...], specs: np.ndarray, values: np.ndarray, arrived: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        from ._simple_kernel import extrapolate_lanes

        lanes, vals, out = cls._as_lanes(specs, values, arrived)
        extrapolate_lanes(lanes, vals, np.ascontiguousarray(t, dtype=np.float64), out)
        return out.T


class HoldPredictor(_Extrapolator):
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
    zero for an accepted field, and always zero with the default).  The hold
    is linear extrapolation with a zero horizon (one compiled tick).
    """

    def __init__(self, drift_var_per_s: float | tuple[float, ...] = 0.0, name: str = "hold") -> None:
        self.drift_var_per_s = drift_var_per_s
        self.name = name

    def _horizon(self, owner: str) -> float:
        return 0.0


class LinearPredictor(_Extrapolator):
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

    def _horizon(self, owner: str) -> float:
        return math.inf if self.horizon_s is None else positive(owner, "horizon_s", self.horizon_s)
