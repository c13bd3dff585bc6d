"""Predicting the force ahead of the delay at the master: the received sample's age is known, and so is the depth.

Under one-way delay the newest force sample ``f_s`` the master holds was sent at tick ``s < t``.  The master
knows how old it is (the packet's sequence number gives its send time) and knows its own depth at every tick
(its own position), so it knows both ``z_s`` (its depth when the sample was sent) and ``z_t`` (now).  The force
depends on the depth, so the master can predict the current force

``f_t = f_s + Δf(f_s, z_s, z_t)``

with one of three increments (``method``):

* ``"expert"``: the GMR of the expert model's ``force_step`` mixture (eqs. 4-8 with three inputs, as in
  :class:`~telesurg.predict.PEDForcePredictor`), ``Δf = E[f_t - f_s | f_s,z, z_t - z_s, z_s]``;
* ``"slope"``: no expert model, a depth-local slope ``Δf = b (z_t - z_s)``, with ``b`` (per field) the ridge
  least-squares slope of the last ``window`` received samples against their send-time depths, clipped to
  ``±max_slope_N_per_mm``, over at most ``max_ahead_mm`` of depth (``z_t - z_s`` clipped to
  ``±max_ahead_mm``: a slope measured over a fraction of a millimetre says little about the force a plunge
  further on);
* ``"hold"``: ``Δf = 0`` (the zero-order hold of the newest sample).

What the receiver is told (``aux`` of :meth:`AheadForcePredictor.step`, built by :func:`ahead_aux`):
``[depth_mm, sent_s]`` -- the master's current depth, and the send time of the sample ``y`` that arrived at
this tick (NaN when nothing arrived).  The predictor records its own depth every tick and looks up ``z_s``
in that record at ``sent_s``; it never sees a depth or a force from after the current tick.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable

import numpy as np

from telesurg._validation import check_name, choice, integer, non_negative, positive
from telesurg.channel import ImpairedStream
from telesurg.errors import ConfigError
from telesurg.model import ExpertModel
from telesurg.model._transition import FORCE_STEP_GIVEN

from ._base import Predictor, check_start, not_ready, usable, wrong_length

__all__ = ["AHEAD_METHODS", "AheadForcePredictor", "ahead_aux"]

#: The increments of :class:`AheadForcePredictor` (``method``).
AHEAD_METHODS: tuple[str, ...] = ("expert", "slope", "hold")

_DF = ("dfx_N", "dfy_N", "dfz_N")

#: A sample's send time matches a recorded tick within this much, seconds.
_TIME_TOL_S = 1e-9


def ahead_aux(depth_mm: np.ndarray, impaired: ImpairedStream, t_s: np.ndarray) -> np.ndarray:
    """``aux`` for :class:`AheadForcePredictor`: ``[depth_mm, sent_s]`` at every receive tick.

    Parameters
    ----------
    depth_mm : ndarray, shape (n,) or (n, k)
        The master's own depth at each tick (column 0 of a 2-D array).
    impaired : ImpairedStream
        The force stream as received; ``seq_at_tick[i]`` is the index of the tick the sample accepted at tick
        ``i`` was sent at (what the packet's sequence number tells the receiver).
    t_s : ndarray, shape (n,)
        Tick times, seconds (send and receive ticks share the grid).

    Returns
    -------
    ndarray, shape (n, 2)
        ``sent_s`` is NaN where nothing arrived.

    Raises
    ------
    ConfigError
        If the lengths disagree.
    """
    d = np.asarray(depth_mm, dtype=np.float64)
    d = d if d.ndim == 1 else d[:, 0]
    t = np.asarray(t_s, dtype=np.float64)
    seq = np.asarray(impaired.seq_at_tick)
    if not (d.shape == t.shape == seq.shape == (impaired.arrived.shape[0],)):
        raise ConfigError(f"ahead_aux: depth {d.shape}, t_s {t.shape} and the stream's {seq.shape} ticks must agree")
    got = np.asarray(impaired.arrived, dtype=bool) & (seq >= 0)
    sent = np.full(t.shape, np.nan)
    sent[got] = t[seq[got]]
    return np.column_stack([d, sent])


class AheadForcePredictor(Predictor):
    """The force stream at the master (3 fields ``[fx, fy, fz]``, N), predicted ahead of the delay.

    Parameters
    ----------
    model : ExpertModel or None
        A fitted model with a ``force_step`` group (``method="expert"`` only).
    method : {"expert", "slope", "hold"}, default "expert"
        The increment (module notes).
    window : int, default 50
        (>= 2) Received samples the slope is fitted on (``"slope"``).
    ridge_mm2 : float, default 0.01
        Added to the window's sum of squared depth deviations, mm²: a window that did not move in depth
        (the tool at rest) gives a slope near 0 instead of noise over nothing (``"slope"``).
    max_slope_N_per_mm : float, default 20.0
        The slope is clipped to this magnitude per field (``"slope"``).
    max_ahead_mm : float, default inf
        The depth change the slope is extrapolated over is clipped to this magnitude, mm (``"slope"``; 0 is
        the hold).
    history_s : float, default 2.0
        How long the master keeps its depth record; a sample sent earlier than that is dropped as too old.
    name : str, default "ahead"

    Notes
    -----
    ``aux`` at each step is ``[depth_mm, sent_s]`` (:func:`ahead_aux`).  The newest sample by send time
    wins: a sample sent no later than the one held (reordered, duplicated) is ignored, as is one with a
    non-finite field (the whole sample: its fields share one depth) or one sent before the depth record
    begins.  A sample without ``sent_s`` (NaN, or ``aux`` of length 1) is taken as sent now, as every
    other predictor takes it.  A sample sent at the current tick is rendered as-is; an older one is
    predicted ahead.  ``y0`` at
    :meth:`reset` is the handshake sample, sent at ``t0_s``.  Without ``aux`` (or a non-finite depth) the
    depth is unknown and the newest sample is held.  ``cov`` is the GMR predictive covariance (eq. 8) of
    the rendered value for ``"expert"`` when predicting ahead, zero when rendering a current sample; the
    model-free methods carry no error model and report NaN.
    """

    def __init__(
        self,
        model: ExpertModel | None = None,
        *,
        method: str = "expert",
        window: int = 50,
        ridge_mm2: float = 0.01,
        max_slope_N_per_mm: float = 20.0,
        max_ahead_mm: float = math.inf,
        history_s: float = 2.0,
        name: str = "ahead",
    ) -> None:
        self.model = model
        self.method = method
        self.window = window
        self.ridge_mm2 = ridge_mm2
        self.max_slope_N_per_mm = max_slope_N_per_mm
        self.max_ahead_mm = max_ahead_mm
        self.history_s = history_s
        self.name = name

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        owner = type(self).__name__
        check_name(owner, self.name)
        method = choice(owner, "method", self.method, AHEAD_METHODS)
        self._w = integer(owner, "window", self.window, 2)
        self._ridge = non_negative(owner, "ridge_mm2", self.ridge_mm2)
        self._smax = non_negative(owner, "max_slope_N_per_mm", self.max_slope_N_per_mm)
        self._ahead_max = math.inf if self.max_ahead_mm == math.inf else non_negative(
            owner, "max_ahead_mm", self.max_ahead_mm)
        self._history = positive(owner, "history_s", self.history_s)
        values, t0 = check_start(owner, y0, t0_s)
        if len(values) != 3:
            raise ConfigError(f"{owner}: the force stream has 3 fields [fx, fy, fz], y0 has {len(values)}")
        if method == "expert":
            if not isinstance(self.model, ExpertModel) or "force_step" not in getattr(self.model, "signals_", {}):
                raise ConfigError(f"{owner}: method 'expert' needs a fitted ExpertModel with a 'force_step' group")
            self._gmr = self.model.regressor("force_step", given=FORCE_STEP_GIVEN, predict=_DF)
            self._x = np.empty(3)
            self._mean = np.empty(3)
            self._gcov = np.empty((3, 3))
        self._increment: Callable[[float, float], np.ndarray] = _INCREMENTS[method].__get__(self)
        self._f = np.array(values)  # the newest sample
        self._sent = t0
        self._z_s = math.nan  # its send-time depth, looked up once the record covers t0
        self._hist_t: list[float] = []  # the master's own depth record (tick time, depth)
        self._hist_z: list[float] = []
        self._win_z = np.full(self._w, np.nan)  # the last `window` samples (send-time depth, force)
        self._win_f = np.full((self._w, 3), np.nan)
        self._n_win = 0
        self._slope = np.zeros(3)
        self._out = self._f.copy()
        self._cov = np.zeros((3, 3))
        self._acc = np.zeros(3, dtype=bool)
        self.accepted = True
        self._ready = True

    # --- the increments Δf(z_s, z_t) of the newest sample f_s (dispatched once at reset) ---------------

    def _hold(self, z_s: float, z_t: float) -> np.ndarray:
        self._cov[:] = math.nan
        return np.zeros(3)

    def _slope_step(self, z_s: float, z_t: float) -> np.ndarray:
        self._cov[:] = math.nan
        return self._slope * min(max(z_t - z_s, -self._ahead_max), self._ahead_max)

    def _expert(self, z_s: float, z_t: float) -> np.ndarray:
        x = self._x
        x[0], x[1], x[2] = self._f[2], z_t - z_s, z_s  # FORCE_STEP_GIVEN: fz_N, ddepth_mm, depth_mm
        self._gmr.predict_into(x, self._mean, self._gcov)
        self._cov[:] = self._gcov
        return self._mean

    # --- the tick ------------------------------------------------------------------------------------

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        now = float(t_s)
        z_t = math.nan if aux is None else float(aux[0])
        sent = math.nan if aux is None or len(aux) < 2 else float(aux[1])
        if math.isnan(sent):
            sent = now  # no send time: taken as current, as every other predictor takes it
        if math.isfinite(z_t):
            self._record(now, z_t)
        self._acc[:] = False
        if y is not None:
            values = np.asarray(y, dtype=np.float64)
            if values.shape != (3,):
                raise wrong_length(type(self).__name__, values.size, 3)
            if sent > self._sent + _TIME_TOL_S and bool(np.all(usable(values))):
                z_new = self._depth_at(sent)
                if z_new is not None or not math.isfinite(z_t):
                    self._take(values, sent, math.nan if z_new is None else z_new)
        if math.isnan(self._z_s):
            z_s = self._depth_at(self._sent)
            self._z_s = math.nan if z_s is None else z_s
        current = self._sent >= now - _TIME_TOL_S
        if current or not (math.isfinite(z_t) and math.isfinite(self._z_s)):
            self._out[:] = self._f
            self._cov[:] = 0.0 if current else math.nan
        else:
            self._out[:] = self._f + self._increment(self._z_s, z_t)
            if not np.all(np.isfinite(self._out)):
                self._out[:] = self._f
        self.accepted = bool(self._acc.all())
        return self._out.copy()

    def _record(self, t: float, z: float) -> None:
        """Append the current depth to the record; forget what is older than ``history_s``."""
        ht, hz = self._hist_t, self._hist_z
        if ht and t <= ht[-1]:
            hz[-1] = z  # no time elapsed: the newest depth of this tick
            return
        ht.append(t)
        hz.append(z)
        if t - ht[0] > 2.0 * self._history:
            k = bisect.bisect_left(ht, t - self._history)
            del ht[:k], hz[:k]

    def _depth_at(self, sent: float) -> float | None:
        """The recorded depth at the last tick at or before ``sent``; None outside the record."""
        ht = self._hist_t
        i = bisect.bisect_right(ht, sent + _TIME_TOL_S) - 1
        if i < 0 or (ht and sent < ht[-1] - self._history):
            return None
        return self._hist_z[i]

    def _take(self, values: np.ndarray, sent: float, z_s: float) -> None:
        """Make ``values`` (sent at ``sent``, depth ``z_s``) the newest sample; refit the slope."""
        self._f[:] = values
        self._sent = sent
        self._z_s = z_s
        self._acc[:] = True
        if self.method != "slope" or math.isnan(z_s):
            return
        k = self._n_win % self._w
        self._win_z[k] = z_s
        self._win_f[k] = values
        self._n_win += 1
        m = min(self._n_win, self._w)
        if m < 2:
            return
        z = self._win_z[:m] if m < self._w else self._win_z
        f = self._win_f[:m] if m < self._w else self._win_f
        zc = z - z.mean()
        b = (zc @ (f - f.mean(axis=0))) / (zc @ zc + self._ridge)
        np.clip(b, -self._smax, self._smax, out=self._slope)

    @property
    def slope_N_per_mm(self) -> np.ndarray:
        """The current depth-local slope per field (``"slope"``; zeros for the other methods)."""
        if not self._ready:
            raise not_ready(type(self).__name__)
        return self._slope.copy()

    @property
    def cov(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        return self._cov.copy()

    @property
    def accepted_fields(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        return self._acc.copy()


_INCREMENTS: dict[str, Callable[..., np.ndarray]] = {
    "expert": AheadForcePredictor._expert,
    "slope": AheadForcePredictor._slope_step,
    "hold": AheadForcePredictor._hold,
}
