"""Per-direction sender rate control: delay-based (the default), AIMD and fixed.

Each end of the link sends one packet per 1 kHz tick when it may, and a rate
controller decides which ticks may.  The default, :class:`DelayBasedRate`, is
our reading of BTP (Wirz et al. 2009, "Bidirectional transport protocol for
teleoperated robots", IEEE TIE 56(9)), of which only the abstract is public:
minimise the round-trip time while maximising the transmission frequency by
*avoiding* congestion signals (timeouts and losses) instead of reacting to
them.  That is delay-based rate control, as in TCP Vegas, LEDBAT (RFC 6817)
and WebRTC's Google Congestion Control (GCC, draft-ietf-rmcat-gcc-02): a
queue at the bottleneck shows up as queuing delay long before it overflows,
so a sender that keeps the queuing delay at a small target never fills the
buffer, never loses packets to it and keeps the RTT near its minimum.  A
loss-based sender (:class:`AimdRate`, TCP Reno's additive increase and
multiplicative decrease) only learns of congestion once the buffer has
overflowed, so it fills the queue on every cycle: the RTT then carries the
whole buffer (``queue_bytes / capacity``), which is what a tele-operation
loop can least afford.  :class:`FixedRate` sends every tick (no control).

Signals
-------
Every packet carries the fields below, so feedback arrives with every
packet from the peer (up to 1 kHz) and needs no clock synchronisation:

* ``rtt_ns = now - echo_time_ns - 1000 * echo_hold_us`` (same clock at both
  ends of the subtraction);
* ``rx_count`` and ``rx_highest_seq32`` (u32, wrap): over an interval,
  ``1 - d(rx_count) / d(rx_highest_seq32)`` is the forward loss fraction and
  ``d(rx_count) / dt`` the received rate;
* ``rx_qdelay_us``: the peer's :class:`QueueDelayEstimator` of the forward
  queuing delay, from one-way delays with an unknown constant clock offset
  (RFC 6817 section 2.4.2).

Queuing-delay estimator (receiver side, RFC 6817 section 2.4.2)
----------------------------------------------------------------
``delay = now_ns - peer_send_ns`` (plus an unknown constant offset);
base delay = minimum over :data:`BASE_INTERVALS` = 10 per-interval minima of
:data:`BASE_INTERVAL_S` = 6 s (the last 54-60 s), current delay = minimum of
the last :data:`CURRENT_FILTER` = 4 samples, queuing delay = current - base.
RFC 6817 keeps 10 one-minute minima (BASE_HISTORY); a tele-operation session
on a LAN lasts minutes and a route change should be learned within a
minute, hence 6 s intervals.  The shorter history also bounds the error
from clock skew, which a 1-minute window turns into at most
``skew * 60 s`` of phantom queuing delay (60 us at 1 ppm, an NTP-disciplined
``CLOCK_MONOTONIC``; 3 ms at a free-running 50 ppm crystal, where
``base_interval_s`` should be shortened).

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

Pacer
-----
Credit grows by ``rate * elapsed`` at every call of ``due`` (once per tick)
and a packet costs one credit; a tick sends if the credit is at most
:data:`PACER_EARLY_S` = 0.25 ms of credit short of one packet, so a 1 kHz
loop whose ticks jitter by up to a quarter tick still sends on every tick at
1000 Hz.  At most one packet per call: a 1 kHz tick at 400 Hz sends on 40 %
of the ticks, with gaps of 2 or 3 ticks (in general ``floor`` or ``ceil`` of
the period in ticks).  Credit beyond two packets (the caller was away for
more than a period) is forgotten: the next tick sends and the following ones
resume the regular spacing, never a burst.  The credit is an integer
(mHz x ns), so counts are exact.

Limitations
-----------
As for every delay-based controller (LEDBAT and GCC alike):

* a route that becomes longer by more than the target reads as queuing
  delay until the old minimum leaves the base history (under 60 s), and
  the rate sinks towards the floor meanwhile;
* a buffer shorter than the target never shows the target's delay: the
  controller then falls back on the loss threshold;
* loss-based flows sharing the bottleneck fill it anyway, and the
  delay-based sender yields to them down to its floor (GCC's adaptive
  threshold, section 5.4, trades delay for share there; a tele-operation
  link is better served by a priority queue, e.g. DSCP EF).
"""

from __future__ import annotations

import inspect
from collections import deque
from collections.abc import Callable
from typing import Protocol, runtime_checkable

from telesurg._validation import fraction, positive, real
from telesurg.errors import ConfigError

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

#: Length of one base-delay interval, s (RFC 6817 uses one minute).
BASE_INTERVAL_S = 6.0
#: Number of per-interval minima in the base-delay history (RFC 6817 BASE_HISTORY).
BASE_INTERVALS = 10
#: Samples in the current-delay minimum filter (RFC 6817 CURRENT_FILTER).
CURRENT_FILTER = 4
#: Fewest packets of ours over which the delay-based controller measures a loss fraction.
LOSS_EPOCH_PACKETS = 10
#: How early a tick may be, s, and still send the packet that falls due just after it.
PACER_EARLY_S = 250e-6

_U32 = 0xFFFF_FFFF
_HALF_U32 = 1 << 31
#: A counter that goes back by more than this many packets is a restart (new session), not reordering.
_RESTART_PACKETS = 1024
#: Larger than any delay in ns: the minimum of an interval that saw no sample.
_NO_SAMPLE = 1 << 80
#: One packet of pacer credit, in mHz x ns.
_PACKET = 10**12
_EARLY_NS = round(PACER_EARLY_S * 1e9)
#: RFC 6298's smoothing weight of the RTT.
_SRTT_WEIGHT = 0.125
#: GCC's loss band: below loss_threshold / _LOSS_HOLD_DIVISOR the rate may increase (2 % for 10 %).
_LOSS_HOLD_DIVISOR = 5.0
#: Factor applied to the rate at each feedback timeout.
_TIMEOUT_BACKOFF = 0.5


# ------------------------------------------------------------------ validation
def _count(owner: str, name: str, value: object) -> int:
    # Not telesurg._validation.integer: the message names both requirements at once ("an integer >= 1").
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{owner}: {name} must be an integer >= 1, got {value!r}")
    return value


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


def _ns(seconds: float) -> int:
    return round(seconds * 1e9)


# ------------------------------------------------------------- windowed minimum
class _WindowedMin:
    """Minimum over a history of per-interval minima (RFC 6817 ``update_base_delay``).

    Intervals are aligned on the first sample; an interval without samples
    counts as empty, so the history spans ``intervals * interval_ns`` of time
    (between ``intervals - 1`` and ``intervals`` whole intervals) even across
    gaps.  O(1) per sample; O(intervals) once per interval.
    """

    __slots__ = ("_interval_ns", "_hist", "_past", "_cur", "_start_ns")

    def __init__(self, interval_ns: int, intervals: int) -> None:
        self._interval_ns = interval_ns
        self._hist: deque[int] = deque(maxlen=intervals - 1)
        self._past = _NO_SAMPLE
        self._cur = _NO_SAMPLE
        self._start_ns: int | None = None

    def update(self, now_ns: int, x: int) -> None:
        start = self._start_ns
        if start is None:
            self._start_ns = now_ns
            self._cur = x
        elif now_ns - start >= self._interval_ns:
            self._roll(now_ns, start)
            self._cur = x
        elif x < self._cur:
            self._cur = x

    def _roll(self, now_ns: int, start: int) -> None:
        k = (now_ns - start) // self._interval_ns
        hist = self._hist
        hist.append(self._cur)
        for _ in range(min(k - 1, hist.maxlen or 0)):
            hist.append(_NO_SAMPLE)
        self._past = min(hist) if hist else _NO_SAMPLE
        self._start_ns = start + k * self._interval_ns

    @property
    def value(self) -> int | None:
        """The minimum over the history, or None before the first sample."""
        m = min(self._past, self._cur)
        return None if m == _NO_SAMPLE else m


# ---------------------------------------------------------- receiver: qdelay
class QueueDelayEstimator:
    """Forward queuing delay of the peer's packets from one-way delays (RFC 6817 section 2.4.2).

    The clocks need not be synchronised: ``now_ns - peer_send_ns`` is the
    one-way delay plus an unknown constant offset, which cancels in
    ``current - base``.

    Parameters
    ----------
    base_interval_s : float, default :data:`BASE_INTERVAL_S` (6 s)
        Length of one interval of the base-delay history, s.
    base_intervals : int, default :data:`BASE_INTERVALS` (10)
        Number of per-interval minima kept (RFC 6817 BASE_HISTORY): the base
        delay is the minimum one-way delay of the last
        ``(base_intervals - 1) * base_interval_s`` to
        ``base_intervals * base_interval_s`` seconds, so it follows a route
        that became longer within that time and a shorter one at once.
    current_filter : int, default :data:`CURRENT_FILTER` (4)
        Number of most recent samples whose minimum is the current delay
        (RFC 6817 CURRENT_FILTER): it removes positive jitter, such as the
        up-to-one-tick wait of a packet for the receiver's next poll.

    Raises
    ------
    ConfigError
        If a parameter is not a positive number (integer for the counts).

    Examples
    --------
    >>> est = QueueDelayEstimator()
    >>> offset = 123_456_789  # the peer's clock is ahead
    >>> for k in range(10):  # 2 ms path, no queue
    ...     est.on_packet(k * 1_000_000 + 2_000_000, k * 1_000_000 + offset)
    >>> est.qdelay_ns
    0
    >>> for k in range(10, 20):  # 5 ms of queue builds up
    ...     est.on_packet(k * 1_000_000 + 7_000_000, k * 1_000_000 + offset)
    >>> est.qdelay_ns, est.qdelay_us_u32()
    (5000000, 5000)
    """

    __slots__ = ("_base", "_ring", "_i", "_n")

    def __init__(
        self,
        *,
        base_interval_s: float = BASE_INTERVAL_S,
        base_intervals: int = BASE_INTERVALS,
        current_filter: int = CURRENT_FILTER,
    ) -> None:
        owner = "QueueDelayEstimator"
        interval_ns = _ns(positive(owner, "base_interval_s", base_interval_s))
        if interval_ns < 1:
            raise ConfigError(f"{owner}: base_interval_s must be at least 1 ns, got {base_interval_s!r}")
        self._base = _WindowedMin(interval_ns, _count(owner, "base_intervals", base_intervals))
        self._n = _count(owner, "current_filter", current_filter)
        self._ring: list[int] = []
        self._i = 0

    def on_packet(self, now_ns: int, peer_send_ns: int) -> None:
        """Take one accepted packet of the peer.

        Parameters
        ----------
        now_ns : int
            Arrival time on this end's monotonic clock, ns.
        peer_send_ns : int
            The packet's ``send_time_ns`` on the peer's clock, ns.
        """
        d = now_ns - peer_send_ns
        ring = self._ring
        if len(ring) == self._n:
            i = self._i
            ring[i] = d
            self._i = (i + 1) % self._n
        else:
            ring.append(d)
        self._base.update(now_ns, d)

    @property
    def qdelay_ns(self) -> int:
        """Current queuing delay estimate, ns (>= 0; 0 before the first packet)."""
        base = self._base.value
        if base is None:
            return 0
        return max(0, min(self._ring) - base)

    def qdelay_us_u32(self) -> int:
        """:attr:`qdelay_ns` in whole microseconds, saturated to the u32 wire field."""
        return min(self.qdelay_ns // 1000, _U32)


# ------------------------------------------------------------ the interface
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


# --------------------------------------------------------------------- pacer
class _Pacer:
    """Deterministic credit pacer: at most one packet per call, no bursts (module docstring)."""

    __slots__ = ("_rate_mhz", "_send_at", "_credit", "_last_ns")

    def __init__(self, rate_hz: float) -> None:
        self._credit = 0
        self._last_ns: int | None = None
        self.set_rate(rate_hz)

    def set_rate(self, rate_hz: float) -> None:
        self._rate_mhz = round(rate_hz * 1000.0)
        self._send_at = _PACKET - self._rate_mhz * _EARLY_NS

    def due(self, now_ns: int) -> bool:
        last = self._last_ns
        self._last_ns = now_ns
        if last is None:
            credit = _PACKET
        else:
            credit = self._credit + self._rate_mhz * max(0, now_ns - last)
            if credit > 2 * _PACKET:  # away longer than a period: forget the missed slots
                credit = _PACKET
        if credit >= self._send_at:
            self._credit = credit - _PACKET
            return True
        self._credit = credit
        return False


# ----------------------------------------------------------- feedback meter
class _FeedbackMeter:
    """RTT, loss fraction, received rate and the peer's qdelay, per feedback interval.

    ``on_feedback`` returns True when an interval closes; the interval's
    ``interval_loss``, ``expected`` (packets of ours the peer's highest
    sequence number moved by), ``recv_rate_hz``, ``dt_s`` and
    ``rtt_excess_ns`` are then valid until the next close.  ``loss`` is the
    loss fraction of the last epoch of at least LOSS_EPOCH_PACKETS expected
    packets; ``loss_new`` says whether that epoch closed with this interval,
    ``epoch_loss`` is the loss fraction of the current epoch so far (this
    interval included).
    """

    __slots__ = (
        "_interval_ns", "srtt_ns", "_rtt_min", "_rtt_lo_ns", "rtt_excess_ns", "qdelay_ns",
        "_count", "_high", "_count0", "_high0", "_t0_ns", "progress_ns",
        "interval_loss", "epoch_loss", "loss", "loss_new", "expected", "recv_rate_hz", "dt_s",
        "_epoch_got", "_epoch_expected", "_sum_got", "_sum_expected",
    )

    def __init__(self, interval_ns: int) -> None:
        self._interval_ns = interval_ns
        self.srtt_ns: float | None = None
        self._rtt_min = _WindowedMin(_ns(BASE_INTERVAL_S), BASE_INTERVALS)
        self._rtt_lo_ns = _NO_SAMPLE
        self.rtt_excess_ns = 0
        self.qdelay_ns = 0
        self._count = self._high = self._count0 = self._high0 = 0
        self._t0_ns: int | None = None
        self.progress_ns: int | None = None
        self.interval_loss = self.epoch_loss = self.loss = 0.0
        self.loss_new = False
        self.expected = 0
        self.recv_rate_hz = 0.0
        self.dt_s = 0.0
        self._epoch_got = self._epoch_expected = 0
        self._sum_got = self._sum_expected = 0

    @property
    def rtt_min_ns(self) -> int | None:
        return self._rtt_min.value

    @property
    def interval_ns(self) -> int:
        """Length of a feedback interval: ``max(interval_s, srtt)``."""
        srtt = self.srtt_ns
        return self._interval_ns if srtt is None or srtt < self._interval_ns else int(srtt)

    @property
    def loss_total(self) -> float:
        return _loss_fraction(self._sum_got, self._sum_expected)

    def on_feedback(self, now_ns: int, rtt_ns: int | None, rx_count: int, rx_high: int, qdelay_ns: int) -> bool:
        if qdelay_ns >= 0:
            self.qdelay_ns = qdelay_ns
        if rtt_ns is not None and rtt_ns >= 0:
            srtt = self.srtt_ns
            self.srtt_ns = float(rtt_ns) if srtt is None else srtt + _SRTT_WEIGHT * (rtt_ns - srtt)
            self._rtt_min.update(now_ns, rtt_ns)
            if rtt_ns < self._rtt_lo_ns:
                self._rtt_lo_ns = rtt_ns
        rx_count &= _U32
        rx_high &= _U32
        t0 = self._t0_ns
        if t0 is None:  # the first report: the baseline
            self._count = self._count0 = rx_count
            self._high = self._high0 = rx_high
            self._t0_ns = self.progress_ns = now_ns
            return False
        dh = (rx_high - self._high) & _U32
        if dh == 0:  # same highest: a late packet may still have been counted
            if 0 < ((rx_count - self._count) & _U32) < _HALF_U32:
                self._count = rx_count
        elif dh < _HALF_U32:
            self._count, self._high = rx_count, rx_high
            self.progress_ns = now_ns
        elif (1 << 32) - dh > _RESTART_PACKETS:  # the peer's counters restarted (new session)
            self._count = self._count0 = rx_count
            self._high = self._high0 = rx_high
            self.progress_ns = now_ns
        # else: an older report overtaken by a newer one; its counters are stale
        if now_ns - t0 < self.interval_ns:
            return False
        self._close(now_ns, t0)
        return True

    def _close(self, now_ns: int, t0: int) -> None:
        got = (self._count - self._count0) & _U32
        if got >= _HALF_U32:
            got = 0
        expected = (self._high - self._high0) & _U32
        self.expected = expected
        self.interval_loss = _loss_fraction(got, expected)
        self._sum_got += got
        self._sum_expected += expected
        self._epoch_got += got
        self._epoch_expected += expected
        self.epoch_loss = _loss_fraction(self._epoch_got, self._epoch_expected)
        self.loss_new = self._epoch_expected >= LOSS_EPOCH_PACKETS
        if self.loss_new:
            self.loss = self.epoch_loss
            self._epoch_got = self._epoch_expected = 0
        self.dt_s = (now_ns - t0) * 1e-9
        self.recv_rate_hz = got / self.dt_s
        rtt_min = self._rtt_min.value
        lo = self._rtt_lo_ns
        self.rtt_excess_ns = 0 if rtt_min is None or lo == _NO_SAMPLE else max(0, lo - rtt_min)
        self._rtt_lo_ns = _NO_SAMPLE
        self._count0, self._high0 = self._count, self._high
        self._t0_ns = now_ns


def _loss_fraction(got: int, expected: int) -> float:
    """``1 - got / expected`` clamped to [0, 1] (late packets can make it negative); 0 if nothing was expected."""
    if expected <= 0:
        return 0.0
    return min(1.0, max(0.0, 1.0 - got / expected))


# --------------------------------------------------------------- controllers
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
        """Whether this tick may send; call once per tick.

        Also applies the feedback timeout (module docstring): the rate halves
        when the peer has shown no progress for ``max(feedback_timeout_s,
        3 * srtt)``.

        Parameters
        ----------
        now_ns : int
            Time of the tick, ns (monotonic).

        Returns
        -------
        bool
            True if a packet should be sent at this tick.
        """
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

    Keeps the forward queuing delay near ``target_qdelay_s``: increases the
    rate in proportion to the headroom below the target (RFC 6817's
    ``off_target``, on the rate), decreases it to ``beta`` times the
    received rate when above (draft-ietf-rmcat-gcc-02 section 5.5), and by
    ``loss / 2`` when the loss fraction exceeds ``loss_threshold`` (section 6).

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

    def __init__(
        self,
        *,
        min_rate_hz: float = 100.0,
        max_rate_hz: float = 1000.0,
        target_qdelay_s: float = 0.003,
        gain_hz_per_s: float = 500.0,
        beta: float = 0.85,
        interval_s: float = 0.02,
        loss_threshold: float = 0.1,
        feedback_timeout_s: float = 0.2,
        initial_rate_hz: float | None = None,
    ) -> None:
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
    accepted something new), and is
    multiplied by ``beta`` (0.5, Reno's halving) if it lost anything, at most
    once per interval plus RTT.  It reacts only once the bottleneck buffer
    has overflowed, so it keeps that buffer full on every cycle.

    Parameters
    ----------
    min_rate_hz : float, default 100
        Floor of the rate, packets/s.
    max_rate_hz : float, default 1000
        Ceiling of the rate, packets/s.
    increase_hz_per_s : float, default 500
        Additive increase per second, packets/s^2 (the same slope as
        :class:`DelayBasedRate` at full headroom).
    beta : float, default 0.5
        Multiplicative decrease on loss, in (0, 1).
    interval_s : float, default 0.02
        Shortest feedback interval, s.
    feedback_timeout_s : float, default 0.2
        Shortest time without progress in the peer's reports before the rate halves, s.
    initial_rate_hz : float, optional
        Starting rate, packets/s; the floor by default.

    Raises
    ------
    ConfigError
        If a parameter is out of its range.
    """

    def __init__(
        self,
        *,
        min_rate_hz: float = 100.0,
        max_rate_hz: float = 1000.0,
        increase_hz_per_s: float = 500.0,
        beta: float = 0.5,
        interval_s: float = 0.02,
        feedback_timeout_s: float = 0.2,
        initial_rate_hz: float | None = None,
    ) -> None:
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
