"""Per-direction sender rate control: delay-based (the default), AIMD and fixed.

Each end of the link sends one packet per 1 kHz tick when it may, and a rate
controller decides which ticks may.  The default, :class:`DelayBasedRate`, is
our reading of BTP (Wirz et al. 2009, IEEE TIE 56(9)): delay-based rate
control as in LEDBAT (RFC 6817) and WebRTC's GCC (draft-ietf-rmcat-gcc-02),
which keeps the queuing delay at a small target, so the bottleneck's buffer
never fills; why not loss-based (:class:`AimdRate`, TCP Reno), and its
limitations, are in ``docs/link.md``.  :class:`FixedRate` sends every tick.
The signals the controllers read and the pacer are in
:mod:`telesurg.link._congestion_signals`.

Delay-based law (:class:`DelayBasedRate`), once per feedback interval
---------------------------------------------------------------------
The interval is ``max(interval_s, srtt)`` (20 ms by default on a LAN).  With
``q`` the forward queuing delay, ``p`` the loss fraction and ``R`` the
interval's received rate:

* ``p > loss_threshold`` (10 %, GCC section 6): ``rate *= 1 - p / 2``;
  ``p`` is measured over epochs of at least :data:`LOSS_EPOCH_PACKETS` = 10
  expected packets (one interval at 500 packets/s and more, several at low
  rates), so a single loss is at most a 10 % loss fraction and does not
  trigger it, and it acts once per epoch;
* else ``q > target``: ``rate = min(rate, beta * R)`` with ``beta = 0.85``,
  GCC's over-use decrease to a fraction of what actually got through
  (section 5.5): it undercuts the bottleneck's share, so the queue drains;
* else, unless the loss fraction of the last epoch or of the current one so
  far is above ``loss_threshold / 5`` (GCC's 2 % hold band) or no new packet
  of ours reached the peer in the interval,
  ``rate += gain_hz_per_s * dt * (target - q) / target``: LEDBAT's linear
  controller (section 2.4.2, ``off_target``) applied to the rate instead of
  the window, so the increase slows as the queue approaches the target.

``q`` is the peer's report or, if larger, the excess of the interval's
lowest RTT over the windowed minimum RTT less one ``target``: the reverse
direction, if its own controller holds it at the target, then leaves the
reading unchanged, and a peer whose reports are wrong (clock skew, a stale
base) still cannot hide a growing RTT.

After a decrease, the next may come only after one interval plus one RTT,
when its effect has been seen (libwebrtc's "time to reduce further").  The
rate is clamped to ``[min_rate_hz, max_rate_hz]``: the floor is what keeps
the link alive, so even a congested link carries 100 packets/s by default.

Feedback timeout
----------------
When the peer's reports stop showing progress (no report, or no new packet
of ours accepted) for ``max(feedback_timeout_s, 3 * srtt)``, the rate halves,
and again every such period while silent, down to the floor.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Protocol, runtime_checkable

from telesurg._validation import fraction, positive, real
from telesurg.errors import ConfigError
from telesurg.link._congestion_signals import (
    BASE_INTERVAL_S,
    BASE_INTERVALS,
    CURRENT_FILTER,
    LOSS_EPOCH_PACKETS,
    PACER_EARLY_S,
    QueueDelayEstimator,
    _FeedbackMeter,
    _ns,
    _Pacer,
)

__all__ = [
    "AimdRate",
    "BASE_INTERVALS",
    "BASE_INTERVAL_S",
    "CURRENT_FILTER",
    "DelayBasedRate",
    "FixedRate",
    "LOSS_EPOCH_PACKETS",
    "PACER_EARLY_S",
    "QueueDelayEstimator",
    "RateController",
    "make_rate_controller",
]

#: GCC's loss band: below loss_threshold / _LOSS_HOLD_DIVISOR the rate may increase (2 % for 10 %).
_LOSS_HOLD_DIVISOR = 5.0
#: Factor applied to the rate at each feedback timeout.
_TIMEOUT_BACKOFF = 0.5


def _rate_range(owner: str, min_rate_hz: object, max_rate_hz: object) -> tuple[float, float]:
    lo = positive(owner, "min_rate_hz", min_rate_hz)
    hi = positive(owner, "max_rate_hz", max_rate_hz)
    if lo > hi:
        raise ConfigError(f"{owner}: min_rate_hz must be <= max_rate_hz, got {lo!r} > {hi!r}")
    return lo, hi


def _initial(owner: str, value: object, lo: float, hi: float) -> float:
    if value is None:
        return lo
    x = real(owner, "initial_rate_hz", value)
    if not lo <= x <= hi:
        raise ConfigError(f"{owner}: initial_rate_hz must be in [min_rate_hz, max_rate_hz] = "
                          f"[{lo!r}, {hi!r}], got {x!r}")
    return x


@runtime_checkable
class RateController(Protocol):
    """What an endpoint needs of a sender rate controller."""

    @property
    def rate_hz(self) -> float:
        """Current sending rate, packets/s."""
        ...

    def on_feedback(self, now_ns: int, rtt_ns: int | None, rx_count: int, rx_highest_seq32: int,
                    qdelay_ns: int) -> None:
        """Take the report carried by one authenticated packet of the peer."""
        ...

    def due(self, now_ns: int) -> bool:
        """Whether this tick may send (call once per tick)."""
        ...

    def metrics(self) -> dict[str, float]:
        """Current state, JSON-ready floats."""
        ...


class _MeteredRate:
    """Shared state of the controllers: the pacer, the meter, the timeout and the metrics.

    ``owner`` names the controller in the errors of the shared parameters it checks.
    """

    def __init__(self, owner: str, min_rate_hz: object, max_rate_hz: object, initial_rate_hz: object,
                 interval_s: object, feedback_timeout_s: object) -> None:
        lo, hi = _rate_range(owner, min_rate_hz, max_rate_hz)
        rate_hz = _initial(owner, initial_rate_hz, lo, hi)
        interval_s = positive(owner, "interval_s", interval_s)
        feedback_timeout_s = positive(owner, "feedback_timeout_s", feedback_timeout_s)
        self._min_hz = lo
        self._max_hz = hi
        self._rate = rate_hz
        self._pacer = _Pacer(rate_hz)
        self._meter = _FeedbackMeter(_ns(interval_s))
        self._interval_ns = _ns(interval_s)
        self._timeout_ns = _ns(feedback_timeout_s)
        self._deadline_ns: int | None = None
        self._last_decrease_ns: int | None = None
        self._timeouts = 0
        self._decreases = 0

    @property
    def rate_hz(self) -> float:
        """Current sending rate, packets/s."""
        return self._rate

    def _set_rate(self, rate_hz: float) -> None:
        rate = min(self._max_hz, max(self._min_hz, rate_hz))
        if rate != self._rate:
            self._rate = rate
            self._pacer.set_rate(rate)

    def _timeout(self) -> int:
        srtt = self._meter.srtt_ns
        return self._timeout_ns if srtt is None else max(self._timeout_ns, int(3 * srtt))

    def _may_decrease(self, now_ns: int) -> bool:
        last = self._last_decrease_ns
        if last is None:
            return True
        srtt = self._meter.srtt_ns or 0.0
        return now_ns - last >= self._meter.interval_ns + srtt

    def _decrease(self, now_ns: int, rate_hz: float) -> None:
        if rate_hz < self._rate:
            self._set_rate(rate_hz)
            self._last_decrease_ns = now_ns
            self._decreases += 1

    def on_feedback(self, now_ns: int, rtt_ns: int | None, rx_count: int, rx_highest_seq32: int,
                    qdelay_ns: int) -> None:
        """Take the report carried by one authenticated packet of the peer.

        Parameters
        ----------
        now_ns : int
            Arrival time of the packet, ns (this end's monotonic clock).
        rtt_ns : int or None
            ``now - echo_time_ns - 1000 * echo_hold_us``, ns; None when the
            packet carries no echo (or the sample is negative).
        rx_count : int
            The peer's cumulative count of this end's packets accepted (u32, wraps).
        rx_highest_seq32 : int
            Low 32 bits of the highest sequence number of this end that the peer accepted.
        qdelay_ns : int
            The peer's estimate of the forward queuing delay, ns (``rx_qdelay_us * 1000``).

        Notes
        -----
        The counters are compared modulo 2**32.  A report whose highest
        sequence number is behind the last one by up to 1024 packets was
        overtaken by a newer report and its counters are ignored; further
        behind, the peer's counters restarted (a new session) and become the
        new baseline.  Late packets counted after their interval can make an
        interval's loss fraction negative: it is clamped to [0, 1].
        """
        meter = self._meter
        progress = meter.progress_ns
        closed = meter.on_feedback(now_ns, rtt_ns, rx_count, rx_highest_seq32, qdelay_ns)
        if meter.progress_ns != progress:
            self._deadline_ns = now_ns + self._timeout()
        if closed:
            self._update(now_ns)

    def _update(self, now_ns: int) -> None:
        """Apply the control law at the close of a feedback interval."""

    def due(self, now_ns: int) -> bool:
        """Whether this tick (``now_ns``, monotonic) may send; call once per tick.  Applies the feedback timeout."""
        deadline = self._deadline_ns
        if deadline is None:
            self._deadline_ns = now_ns + self._timeout()
        elif now_ns > deadline:
            self._timeouts += 1
            self._set_rate(self._rate * _TIMEOUT_BACKOFF)
            self._deadline_ns = now_ns + self._timeout()
        return self._pacer.due(now_ns)

    def metrics(self) -> dict[str, float]:
        """Current state, JSON-ready floats.

        Returns
        -------
        dict of str to float
            ``rate_hz``; ``rtt_ms`` (smoothed, RFC 6298) and ``rtt_min_ms``
            (windowed minimum), -1.0 until the first sample; ``loss`` (the
            forward loss fraction of the last epoch of at least
            LOSS_EPOCH_PACKETS packets) and ``loss_total`` (since the first
            report); ``qdelay_ms`` (the peer's latest report);
            ``recv_rate_hz`` (last interval); ``decreases`` and
            ``feedback_timeouts`` (counts).
        """
        meter = self._meter
        srtt = meter.srtt_ns
        rtt_min = meter.rtt_min_ns
        return {
            "rate_hz": float(self._rate),
            "rtt_ms": -1.0 if srtt is None else srtt * 1e-6,
            "rtt_min_ms": -1.0 if rtt_min is None else rtt_min * 1e-6,
            "loss": meter.loss,
            "loss_total": meter.loss_total,
            "qdelay_ms": meter.qdelay_ns * 1e-6,
            "recv_rate_hz": meter.recv_rate_hz,
            "decreases": float(self._decreases),
            "feedback_timeouts": float(self._timeouts),
        }


class DelayBasedRate(_MeteredRate):
    """Delay-based rate control, our reading of BTP (the default; law in the module docstring).

    Parameters
    ----------
    min_rate_hz : float, default 100
        Floor of the rate, packets/s; also the rate kept through feedback timeouts.
    max_rate_hz : float, default 1000
        Ceiling of the rate, packets/s (the tick rate).
    target_qdelay_s : float, default 0.003
        Target forward queuing delay, s: above two ticks of measurement noise
        (a packet waits up to one tick for the receiver's poll), well below
        the delay of a full buffer.
    gain_hz_per_s : float, default 500
        Rate increase per second at full headroom (no queue), packets/s^2:
        from the floor to the ceiling in 1.8 s.
    beta : float, default 0.85
        On over-use the rate drops to at most ``beta`` times the received rate, in (0, 1).
    interval_s : float, default 0.02
        Shortest feedback interval, s (the interval is ``max(interval_s, srtt)``).
    loss_threshold : float, default 0.1
        Loss fraction of an epoch of at least LOSS_EPOCH_PACKETS packets above
        which the rate decreases, in (0, 1); above a fifth of it the rate is held.
    feedback_timeout_s : float, default 0.2
        Shortest time without progress in the peer's reports before the rate halves, s.
    initial_rate_hz : float, optional
        Starting rate, packets/s, in ``[min_rate_hz, max_rate_hz]``; the floor by default.

    Raises
    ------
    ConfigError
        If a parameter is out of its range.
    """

    def __init__(self, *, min_rate_hz: float = 100.0, max_rate_hz: float = 1000.0, target_qdelay_s: float = 0.003,
                 gain_hz_per_s: float = 500.0, beta: float = 0.85, interval_s: float = 0.02,
                 loss_threshold: float = 0.1, feedback_timeout_s: float = 0.2,
                 initial_rate_hz: float | None = None) -> None:
        owner = "DelayBasedRate"
        super().__init__(owner, min_rate_hz, max_rate_hz, initial_rate_hz, interval_s, feedback_timeout_s)
        self._target_ns = _ns(positive(owner, "target_qdelay_s", target_qdelay_s))
        self._gain = positive(owner, "gain_hz_per_s", gain_hz_per_s)
        self._beta = fraction(owner, "beta", beta)
        self._loss_threshold = fraction(owner, "loss_threshold", loss_threshold)

    def _update(self, now_ns: int) -> None:
        meter = self._meter
        target = self._target_ns
        q = max(meter.qdelay_ns, meter.rtt_excess_ns - target)
        loss = meter.loss
        if meter.loss_new and loss > self._loss_threshold:
            if self._may_decrease(now_ns):
                self._decrease(now_ns, self._rate * (1.0 - 0.5 * loss))
        elif q > target:
            if self._may_decrease(now_ns):
                self._decrease(now_ns, self._beta * meter.recv_rate_hz)
        elif meter.expected > 0 and max(loss, meter.epoch_loss) <= self._loss_threshold / _LOSS_HOLD_DIVISOR:
            dt_s = min(meter.dt_s, 2e-9 * meter.interval_ns)
            self._set_rate(self._rate + self._gain * dt_s * (target - q) / target)


class AimdRate(_MeteredRate):
    """Loss-based baseline: additive increase, multiplicative decrease (TCP Reno, RFC 5681).

    At the close of each feedback interval the rate grows by
    ``increase_hz_per_s * dt`` if the interval lost nothing (and the peer
    accepted something new), and is multiplied by ``beta`` (Reno's halving) if
    it lost anything, at most once per interval plus RTT.

    Parameters
    ----------
    increase_hz_per_s : float, default 500
        Additive increase per second, packets/s^2 (the same slope as
        :class:`DelayBasedRate` at full headroom).
    beta : float, default 0.5
        Multiplicative decrease on loss, in (0, 1).
    min_rate_hz, max_rate_hz, interval_s, feedback_timeout_s, initial_rate_hz
        As for :class:`DelayBasedRate` (same defaults).

    Raises
    ------
    ConfigError
        If a parameter is out of its range.
    """

    def __init__(self, *, min_rate_hz: float = 100.0, max_rate_hz: float = 1000.0, increase_hz_per_s: float = 500.0,
                 beta: float = 0.5, interval_s: float = 0.02, feedback_timeout_s: float = 0.2,
                 initial_rate_hz: float | None = None) -> None:
        owner = "AimdRate"
        super().__init__(owner, min_rate_hz, max_rate_hz, initial_rate_hz, interval_s, feedback_timeout_s)
        self._increase = positive(owner, "increase_hz_per_s", increase_hz_per_s)
        self._beta = fraction(owner, "beta", beta)

    def _update(self, now_ns: int) -> None:
        meter = self._meter
        if meter.interval_loss > 0.0:
            if self._may_decrease(now_ns):
                self._decrease(now_ns, self._rate * self._beta)
        elif meter.expected > 0:
            dt_s = min(meter.dt_s, 2e-9 * meter.interval_ns)
            self._set_rate(self._rate + self._increase * dt_s)


class FixedRate(_MeteredRate):
    """No control: always ``max_rate_hz``; feedback only feeds :meth:`metrics`.

    Parameters
    ----------
    max_rate_hz : float, default 1000
        The rate, packets/s.

    Raises
    ------
    ConfigError
        If ``max_rate_hz`` is not a positive number.
    """

    def __init__(self, *, max_rate_hz: float = 1000.0) -> None:
        rate = positive("FixedRate", "max_rate_hz", max_rate_hz)
        super().__init__("FixedRate", rate, rate, rate, 0.02, 0.2)

    def due(self, now_ns: int) -> bool:
        """Whether this tick may send (the pacer alone: no timeout)."""
        return self._pacer.due(now_ns)


_CONTROLLERS: dict[str, Callable[..., RateController]] = {"delay": DelayBasedRate, "aimd": AimdRate, "fixed": FixedRate}


def make_rate_controller(name: str, **params: float | None) -> RateController:
    """Build a rate controller by name.

    Parameters
    ----------
    name : {"delay", "aimd", "fixed"}
        :class:`DelayBasedRate`, :class:`AimdRate` or :class:`FixedRate`.
    **params
        Keyword parameters of that class.

    Returns
    -------
    RateController

    Raises
    ------
    ConfigError
        If ``name`` is unknown, a parameter is not one of the class's, or a value is out of range.

    Examples
    --------
    >>> make_rate_controller("delay", target_qdelay_s=0.005).rate_hz
    100.0
    """
    cls = _CONTROLLERS.get(name) if isinstance(name, str) else None
    if cls is None:
        expected = ", ".join(repr(k) for k in _CONTROLLERS)
        raise ConfigError(f"rate controller must be one of {expected}, got {name!r}")
    accepted = [p for p in inspect.signature(cls).parameters if p != "self"]
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ConfigError(f"rate controller {name!r}: unknown parameter(s) {', '.join(map(repr, unknown))}; "
                          f"expected some of {', '.join(map(repr, accepted))}")
    return cls(**params)
