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

The per-step path below is the reference; the compiled kernel of
:mod:`telesurg.predict._kalman_kernel` repeats it operation for operation
(``run_batch`` and ``tune`` use it) and the tests check the two agree bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence

from telesurg.errors import ConfigError

from ._base import integer, non_negative, positive, real
from ._kalman import KalmanPredictor, _Discretisation, packed_predict, packed_update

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

    def _validate_gate(self, owner: str) -> None:
        if self.gate is None:
            raise ConfigError(
                f"{owner}: gate must be a positive number of standard deviations, got None "
                "(use KalmanPredictor for an ungated filter)"
            )
        self._g2 = positive(owner, "gate", self.gate) ** 2
        self._nc = integer(owner, "n_confirm", self.n_confirm, 2)
        self._agree2 = positive(owner, "agree", self.agree) ** 2
        self._gap_after = non_negative(owner, "gap_after_s", self.gap_after_s)
        self._gap_scale = _at_least_one(owner, "gap_q_scale", self.gap_q_scale)
        self._reinit = _at_least_one(owner, "reinit_scale", self.reinit_scale)
        self.n_jumps = 0
        self.n_rejected = 0

    def _reject(self, a: int, t: float, v: float, e: float) -> tuple[float, ...] | None:
        self.n_rejected += 1
        window = self._cand[a]
        window.append((t, v))
        nc = self._nc
        if len(window) > nc:
            del window[0]
        if len(window) < nc:
            return None
        m = self._m
        agree, state = candidate_track(
            m, self._disc, list(self._Xpr[a]), list(self._Ppr[a]),
            [w[0] for w in window], [w[1] for w in window],
            self._r[a], self._q[a], self._reinit, self._agree2,
        )
        if not agree:
            return None
        self._cand[a] = []
        self.n_jumps += 1
        return tuple(state)

    # --- compiled kernel (_kalman_kernel: the same rules, lane by lane) ------------------

    def _kernel_window(self) -> tuple[int, bool]:
        return self._nc, True


def candidate_track(
    m: int,
    disc: _Discretisation,
    x_prior: list[float],
    P_prior: list[float],
    times: list[float],
    values: list[float],
    r: float,
    q: float,
    reinit_scale: float,
    agree2: float,
) -> tuple[bool, list[float]]:
    """Filter a window of rejected values as a new track; do they lie on one?

    Parameters
    ----------
    m : int
        State size (2 cv, 3 ca).
    disc : _Discretisation
        ``F``, unit ``Q`` per step.
    x_prior, P_prior : list
        The field's current prediction: ``m`` state entries and the upper
        triangle of its covariance.
    times, values : list
        The window, oldest first (``n_confirm`` entries).
    r, q, reinit_scale, agree2 : float
        Measurement variance, process-noise density, derivative-covariance
        multiplier and the squared agreement threshold.

    Returns
    -------
    agree : bool
        Every value after the first fell within the threshold of the candidate's prediction.
    state : list
        The candidate's state and covariance triangle at the window's last time
        (packed like the filter state).
    """
    zero = r * 0.0
    s = reinit_scale
    if m == 2:
        st = [values[0], x_prior[1], r, zero, P_prior[2] * s]
    else:
        st = [values[0], x_prior[1], x_prior[2], r, zero, zero, P_prior[3] * s, P_prior[4] * s, P_prior[5] * s]
    agree = True
    for k in range(1, len(times)):
        st = packed_predict(m, disc(times[k] - times[k - 1]), st, q)
        S = st[m] + r
        e = values[k] - st[0]
        agree = agree and e * e <= agree2 * S
        st = packed_update(m, st, e, S, r)
    return agree, st


def _at_least_one(owner: str, name: str, value: object) -> float:
    x = real(owner, name, value)
    if x < 1.0:
        raise ConfigError(f"{owner}: {name} must be >= 1, got {x!r}")
    return x
