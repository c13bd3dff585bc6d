"""The strong baseline: the Kalman filter with innovation gating and jump recovery.

Everything is per field, on top of :class:`KalmanPredictor`'s model:

Gating
    A usable value ``z`` with innovation ``e = z - H x_prior`` and variance
    ``S = H P_prior H^T + r`` is accepted iff ``e**2 <= gate**2 * S`` (a
    chi-square test, one degree of freedom).  A transmission error corrupts one
    field of a packet, so per-field gating keeps the packet's good fields.
    A rejected value is not rendered and does not update the state.

Jump recovery (M-of-N track confirmation)
    A gate also rejects a *real* change -- a tissue puncture drops the force by
    30-60 N within a millisecond; after an outage the operator may be moving at
    a new speed.  Rejected values of a field are kept in a window of the last
    ``n_confirm`` (an accepted value of the field empties it; dropped non-finite
    values and lost ticks do not).  When the window is full, a *candidate
    track* is started at the window's first value -- position variance ``r``,
    velocity (and acceleration) taken from the current prediction with their
    covariance multiplied by ``reinit_scale`` (the dynamics may change with the
    level), no cross-covariance -- and Kalman-filtered through the rest of the
    window.  If every later value of the window falls within ``agree``
    standard deviations of the candidate's prediction (``e_c**2 <= agree**2 *
    S_c``), the values agree with each other within their noise: the jump is
    confirmed, the candidate's state (at the current time) replaces the
    field's state, and the current value is accepted and rendered.  So a clean
    step is followed from its ``n_confirm``-th sample (one more if the first
    sample is caught mid-step).  Random corruption is not confirmed: that needs
    ``n_confirm`` consecutive rejected values of one field lying on one track
    (with ``n_confirm = 2`` and a large ``reinit_scale`` any two would do --
    prefer ``n_confirm >= 3`` at high corruption rates).

Gap inflation
    When a field has had no accepted value for more than ``gap_after_s``
    (a burst, an outage, a streak of rejections), the process noise added per
    prediction is multiplied by ``gap_q_scale``, so the gate opens faster than
    the nominal model would and re-acquisition after a long gap does not wait
    for jump recovery.

The rules are written once, in the compiled tick
:func:`telesurg.predict._kalman_kernel.gated_tick`, which ``step``,
``run_batch``, ``tune`` and PED's position predictor all run.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from telesurg._validation import at_least, integer, non_negative, positive
from telesurg.errors import ConfigError, NotFittedError

from ._kalman import KalmanPredictor

__all__ = ["GatedKalmanPredictor"]


class GatedKalmanPredictor(KalmanPredictor):
    """Kalman filter (CV/CA) with per-field innovation gating and jump recovery.

    See the module notes for the exact rules.

    Parameters
    ----------
    model, q, r, tau_s, init_var
        As for :class:`KalmanPredictor`.
    gate : float, default 4.0
        Innovation gate in standard deviations (> 0).
    n_confirm : int, default 3
        Consecutive rejected values of a field, agreeing with each other, that
        confirm a jump (>= 2).
    agree : float, default 4.0
        Threshold, in standard deviations, for the window values to lie on one
        candidate track (> 0).
    gap_after_s : float, default 0.005
        Time without an accepted value after which process noise is inflated (>= 0).
    gap_q_scale : float, default 10.0
        Process-noise multiplier during such a gap (>= 1; 1 disables inflation).
    reinit_scale : float, default 100.0
        Multiplier of the derivative covariance of a candidate track (>= 1):
        how freely its velocity may differ from the prediction's.  Large values
        follow speed changes (e.g. after an outage); with ``n_confirm = 2`` keep
        it small, since two values always fit a free-velocity track.
    name : str, default "ekf_gated"

    Attributes
    ----------
    n_jumps : int
        Re-initialisations since :meth:`reset`.
    n_rejected : int
        Values gated away since :meth:`reset` (including those that confirmed a jump).

    Other attributes and ``cov`` as for :class:`KalmanPredictor`.
    """

    def __init__(
        self,
        model: str = "cv",
        q: float | Sequence[float] = 1e3,
        r: float | Sequence[float] = 1e-2,
        gate: float = 4.0,
        n_confirm: int = 3,
        agree: float = 4.0,
        gap_after_s: float = 0.005,
        gap_q_scale: float = 10.0,
        reinit_scale: float = 100.0,
        tau_s: float | None = None,
        init_var: Sequence[float] | None = None,
        name: str = "ekf_gated",
    ) -> None:
        super().__init__(model=model, q=q, r=r, gate=gate, tau_s=tau_s, init_var=init_var, name=name)
        self.n_confirm = n_confirm
        self.agree = agree
        self.gap_after_s = gap_after_s
        self.gap_q_scale = gap_q_scale
        self.reinit_scale = reinit_scale

    def _gating(self, owner: str) -> dict[str, float]:
        if self.gate is None:
            raise ConfigError(
                f"{owner}: gate must be a positive number of standard deviations, got None "
                "(use KalmanPredictor for an ungated filter)"
            )
        return {
            "G2": positive(owner, "gate", self.gate) ** 2,
            "GAP_AFTER": non_negative(owner, "gap_after_s", self.gap_after_s),
            "GAP_SCALE": at_least(owner, "gap_q_scale", self.gap_q_scale, 1.0),
            "AGREE2": positive(owner, "agree", self.agree) ** 2,
            "REINIT": at_least(owner, "reinit_scale", self.reinit_scale, 1.0),
            "n_confirm": integer(owner, "n_confirm", self.n_confirm, 2),
        }

    def _count(self, slot: str) -> int:
        from . import _kalman_kernel as kk

        if not self._ready:
            raise NotFittedError(f"{type(self).__name__}: call reset(y0, t0_s) before reading {slot}")
        return int(np.sum(self._lanes[:, getattr(kk, slot)]))

    @property
    def n_jumps(self) -> int:
        """Re-initialisations (confirmed jumps) since :meth:`reset`, over all fields."""
        return self._count("L_NJUMP")

    @property
    def n_rejected(self) -> int:
        """Values gated away since :meth:`reset`, over all fields (including those that confirmed a jump)."""
        return self._count("L_NREJ")
