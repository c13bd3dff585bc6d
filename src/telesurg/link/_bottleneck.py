"""``Bottleneck``: a link of stated capacity behind a drop-tail FIFO queue, in virtual time.

No timers: the caller offers each datagram with its arrival time and gets back
the time it leaves the link (or None when the queue is full), so the same
arithmetic serves a live relay (arrival = the clock when the datagram was read)
and an offline simulation.

Model
-----
A datagram of ``size_bytes`` occupies ``w = size_bytes + overhead_bytes`` on the
wire (IPv4 + UDP headers by default).  It starts serialising when it arrives or
when the datagram before it has left, whichever is later, and leaves ``w /
capacity_Bps`` seconds after that.  The queue holds every accepted datagram
that has not left yet, the one being serialised included, counted whole; an
arrival that would make the queued bytes exceed ``queue_bytes`` is dropped
(drop-tail).  So no datagram waits longer than ``queue_bytes / capacity_Bps``
from arrival to departure.  With infinite capacity the link is a pass-through:
every datagram leaves when it arrives and nothing is ever dropped.
"""

from __future__ import annotations

import math
from collections import deque
from numbers import Integral, Real

from telesurg.errors import ConfigError

__all__ = ["Bottleneck"]

#: IPv4 (20 bytes) + UDP (8 bytes) headers of a datagram on the wire.
IP_UDP_OVERHEAD_BYTES = 28


class Bottleneck:
    """A drop-tail FIFO queue in front of a link of ``capacity_Bps`` bytes per second.

    Parameters
    ----------
    capacity_Bps : float or None
        Link capacity, bytes per second (> 0), headers included; None or
        ``math.inf`` makes a pass-through.
    queue_bytes : int
        Queue limit, bytes on the wire (>= 1), the datagram being serialised
        included.
    overhead_bytes : int, default 28
        Bytes added to each datagram's size on the wire (IPv4 + UDP headers), >= 0.

    Notes
    -----
    Times passed to :meth:`offer` and :meth:`queued_bytes` must not decrease.

    Examples
    --------
    >>> link = Bottleneck(capacity_Bps=1024.0, queue_bytes=256)
    >>> link.offer(0.0, 100), link.offer(0.0, 100), link.offer(0.0, 100)
    (0.125, 0.25, None)
    >>> link.queued_bytes(0.125), link.dropped
    (128, 1)
    """

    def __init__(
        self, capacity_Bps: float | None, queue_bytes: int, overhead_bytes: int = IP_UDP_OVERHEAD_BYTES
    ) -> None:
        self.capacity_Bps = _capacity(capacity_Bps)
        self.queue_bytes = _whole("queue_bytes", queue_bytes, 1)
        self.overhead_bytes = _whole("overhead_bytes", overhead_bytes, 0)
        self._infinite = math.isinf(self.capacity_Bps)
        self._queue: deque[tuple[float, int]] = deque()  # (departure_s, wire_bytes), in order
        self._queued = 0
        self._last_departure_s = -math.inf
        self._now_s = -math.inf
        self.offered = 0
        """Datagrams offered."""
        self.offered_bytes = 0
        """Their wire bytes."""
        self.dropped = 0
        """Datagrams dropped because the queue was full."""
        self.dropped_bytes = 0
        """Their wire bytes."""
        self.max_queued_bytes = 0
        """Largest queue seen just after an accepted arrival, bytes."""
        self.delay_sum_s = 0.0
        """Sum over accepted datagrams of departure - arrival, seconds."""
        self.max_delay_s = 0.0
        """Largest departure - arrival, seconds."""

    @property
    def passed(self) -> int:
        """Datagrams accepted (each leaves at the time :meth:`offer` returned)."""
        return self.offered - self.dropped

    def _advance(self, at_s: float, what: str) -> None:
        if not at_s >= self._now_s:
            raise ConfigError(f"Bottleneck: {what} must not decrease, got {at_s!r} after {self._now_s!r}")
        self._now_s = at_s
        queue = self._queue
        while queue and queue[0][0] <= at_s:
            self._queued -= queue.popleft()[1]

    def offer(self, arrival_s: float, size_bytes: int) -> float | None:
        """Offer one datagram to the link.

        Parameters
        ----------
        arrival_s : float
            Arrival time, seconds (not earlier than the previous call's).
        size_bytes : int
            Datagram size without the overhead, bytes (>= 0).

        Returns
        -------
        float or None
            Departure time, seconds: serialisation at capacity after everything
            queued; None if the datagram does not fit in the queue (dropped).
        """
        self.offered += 1
        wire = size_bytes + self.overhead_bytes
        self.offered_bytes += wire
        self._advance(arrival_s, "arrival_s")
        if self._infinite:
            return arrival_s
        if self._queued + wire > self.queue_bytes:
            self.dropped += 1
            self.dropped_bytes += wire
            return None
        start = arrival_s if arrival_s > self._last_departure_s else self._last_departure_s
        departure = start + wire / self.capacity_Bps
        self._last_departure_s = departure
        self._queue.append((departure, wire))
        self._queued += wire
        if self._queued > self.max_queued_bytes:
            self.max_queued_bytes = self._queued
        delay = departure - arrival_s
        self.delay_sum_s += delay
        if delay > self.max_delay_s:
            self.max_delay_s = delay
        return departure

    def queued_bytes(self, at_s: float) -> int:
        """Wire bytes in the queue at ``at_s`` (datagrams that have not left by then).

        ``at_s`` must not be earlier than the last time given to this link.
        """
        self._advance(float(at_s), "at_s")
        return self._queued

    def counts(self) -> dict[str, float | int | None]:
        """JSON-ready counters: offered, passed, dropped, bytes, queue and delay figures.

        ``capacity_Bps`` is None for a pass-through; delays are in milliseconds.
        """
        passed = self.passed
        return {
            "capacity_Bps": None if self._infinite else self.capacity_Bps,
            "queue_bytes": self.queue_bytes,
            "offered": self.offered,
            "offered_bytes": self.offered_bytes,
            "passed": passed,
            "dropped": self.dropped,
            "dropped_bytes": self.dropped_bytes,
            "max_queued_bytes": self.max_queued_bytes,
            "mean_delay_ms": 1e3 * self.delay_sum_s / passed if passed else None,
            "max_delay_ms": 1e3 * self.max_delay_s,
        }


def _capacity(value: object) -> float:
    if value is None:
        return math.inf
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ConfigError(f"Bottleneck: capacity_Bps must be a number of bytes/s or None, got {value!r}")
    x = float(value)
    if math.isnan(x) or x <= 0.0:
        raise ConfigError(f"Bottleneck: capacity_Bps must be > 0 bytes/s (or None/inf for no limit), got {value!r}")
    return x


def _whole(name: str, value: object, lowest: int) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ConfigError(f"Bottleneck: {name} must be an integer >= {lowest}, got {value!r}")
    if value < lowest:
        raise ConfigError(f"Bottleneck: {name} must be >= {lowest}, got {value!r}")
    return int(value)
