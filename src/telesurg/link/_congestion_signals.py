"""What the link's rate controllers measure: the feedback every packet carries, the receiver's
queuing-delay estimate, and the pacer that turns a rate into ticks (:mod:`telesurg.link._congestion`).

Signals
-------
Every packet carries the feedback (header fields of :mod:`telesurg.link._wire`),
so it arrives with every packet from the peer and needs no clock
synchronisation: the RTT echo; ``rx_count`` and ``rx_highest_seq32`` (u32,
wrap), whose increments over an interval give the forward loss fraction
``1 - d(rx_count) / d(rx_highest_seq32)`` and the received rate; and
``rx_qdelay_us``, the peer's :class:`QueueDelayEstimator` of the forward
queuing delay.

Queuing-delay estimator (receiver side, RFC 6817 section 2.4.2)
----------------------------------------------------------------
Queuing delay = current - base delay of ``now_ns - peer_send_ns`` (whose
unknown constant clock offset cancels).  RFC 6817 keeps 10 one-minute minima
(BASE_HISTORY); a session on a LAN lasts minutes and a route change should be
learned within a minute, hence 6 s intervals, which also bound the phantom
queuing delay from clock skew (``skew * 60 s`` at most: 60 us at 1 ppm, an
NTP-disciplined ``CLOCK_MONOTONIC``; 3 ms at a free-running 50 ppm crystal,
where ``base_interval_s`` should be shortened).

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
"""

from __future__ import annotations

from collections import deque

from telesurg._validation import positive
from telesurg.errors import ConfigError

__all__ = [
    "BASE_INTERVALS",
    "BASE_INTERVAL_S",
    "CURRENT_FILTER",
    "LOSS_EPOCH_PACKETS",
    "PACER_EARLY_S",
    "QueueDelayEstimator",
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


def _count(owner: str, name: str, value: object) -> int:
    # Not telesurg._validation.integer: the message names both requirements at once ("an integer >= 1").
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{owner}: {name} must be an integer >= 1, got {value!r}")
    return value


def _ns(seconds: float) -> int:
    return round(seconds * 1e9)


class _WindowedMin:
    """Minimum over a history of per-interval minima (RFC 6817 ``update_base_delay``), aligned on the first sample."""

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


class QueueDelayEstimator:
    """Forward queuing delay of the peer's packets from one-way delays (RFC 6817 section 2.4.2).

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
