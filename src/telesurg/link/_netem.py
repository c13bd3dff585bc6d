"""``NetemProxy``: a UDP relay between master and slave that applies the channel model live.

The proxy listens on one address.  The first peer that sends to it is latched
as the *master*; its datagrams leave through a second socket towards the
*slave* (the ``forward`` address), and what the slave sends back to that socket
is relayed to the master.  Datagrams reaching the listening socket from any
other source are *cross traffic*: they take their place in the to-slave
bottleneck queue (so they cost the tele-operation flow real queueing delay and
queue drops) and are then discarded.

Each direction is, in order: the direction's :class:`Bottleneck` (if any) gives
the departure time; the direction's :class:`~telesurg.channel.ImpairmentProxy`
decides loss, corruption (one bit flipped), delay and duplication with
``send_time_s`` = that departure, in seconds since the proxy started; the
datagram is sent at its scheduled time.  Without a bottleneck the departure is
the arrival, so a stream sent at 1 kHz meets exactly the offline
:func:`~telesurg.channel.impair` model with the same seed
(``NetemConfig.generators``).

The loop sleeps in :func:`select.select` (microsecond timeouts; ``selectors``
and epoll round up to whole milliseconds) until a socket is readable or the
next delivery falls due, drains every readable socket, and sends everything
due: no fixed-rate tick, so an idle proxy costs nothing.
"""

from __future__ import annotations

import heapq
import ipaddress
import math
import select
import socket
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from numbers import Integral, Real
from typing import Any

import numpy as np

from telesurg._clock import Clock, MonotonicClock
from telesurg.channel import (
    BernoulliLoss,
    ChannelConfig,
    Corruption,
    Delay,
    GilbertElliottLoss,
    ImpairmentProxy,
    LossModel,
    Outage,
)
from telesurg.errors import ConfigError

from ._bottleneck import IP_UDP_OVERHEAD_BYTES, Bottleneck

__all__ = ["NetemConfig", "NetemProxy"]

DIRECTIONS = ("to_slave", "to_master")
"""The two directions, in the order of ``NetemConfig.generators``."""

MAX_DATAGRAM_BYTES = 65507
"""Largest UDP payload over IPv4; larger datagrams (possible over IPv6) are dropped and counted."""

DEFAULT_QUEUE_BYTES = 65536
"""Default bottleneck queue, bytes (64 KiB: about 0.44 s of a 1 kHz stream of 120-byte datagrams)."""

DEFAULT_OUTAGE_AT_S = 5.0
"""Default start of ``--outage-ms``, seconds after the proxy starts: past start-up and the handshake."""

_RECV_BUFFER_BYTES = 65536  # any UDP datagram fits (IPv6: at most 65527 bytes)
_SOCKET_BUFFER_BYTES = 1 << 20  # kernel socket buffers asked for (capped by net.core.*mem_max)
_DRAIN_BATCH = 256  # datagrams read from one socket before the due deliveries are sent
_IDLE_WAIT_NS = 1_000_000_000  # longest single wait of run() without a deadline
_LATENESS_BIN_NS = 10_000  # lateness histogram: 10 us bins ...
_LATENESS_BINS = 2000  # ... up to 20 ms, then one overflow bin
_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30


@dataclass(frozen=True)
class NetemConfig:
    """What :class:`NetemProxy` does to each direction.

    Parameters
    ----------
    to_slave, to_master : ChannelConfig, default no impairment
        Impairment of each direction (corruption must be ``"bitflip"``: datagrams
        are opaque bytes).
    capacity_Bps : float or None, default None
        Bottleneck capacity, bytes per second (IP + UDP headers included, see
        ``overhead_bytes``); None or ``inf`` for no bottleneck.
    queue_bytes : int, default 65536
        Drop-tail queue of each bottleneck, bytes on the wire.
    seed : int, default 0
        Seed of all the randomness (``numpy.random.SeedSequence(seed)``, one
        spawned generator per direction).
    bottleneck_on : tuple of {"to_slave", "to_master"}, default both
        Directions that have a bottleneck, each its own queue of ``capacity_Bps``
        and ``queue_bytes``; cross traffic joins the to-slave queue.
    overhead_bytes : int, default 28
        Header bytes added to each datagram on the bottleneck (IPv4 + UDP).
    """

    to_slave: ChannelConfig = field(default_factory=ChannelConfig)
    to_master: ChannelConfig = field(default_factory=ChannelConfig)
    capacity_Bps: float | None = None
    queue_bytes: int = DEFAULT_QUEUE_BYTES
    seed: int = 0
    bottleneck_on: tuple[str, ...] = DIRECTIONS
    overhead_bytes: int = IP_UDP_OVERHEAD_BYTES

    def __post_init__(self) -> None:
        owner = "NetemConfig"
        for name in DIRECTIONS:
            cfg = getattr(self, name)
            if not isinstance(cfg, ChannelConfig):
                raise ConfigError(f"{owner}: {name} must be a ChannelConfig, got {type(cfg).__name__}")
            if cfg.corruption.rate > 0.0 and cfg.corruption.mode != "bitflip":
                raise ConfigError(
                    f"{owner}: {name} corrupts datagrams by flipping one bit; the corruption mode "
                    f"must be 'bitflip', got {cfg.corruption.mode!r}"
                )
        Bottleneck(self.capacity_Bps, self.queue_bytes, self.overhead_bytes)  # validates the three
        if isinstance(self.seed, bool) or not isinstance(self.seed, Integral) or self.seed < 0:
            raise ConfigError(f"{owner}: seed must be an integer >= 0, got {self.seed!r}")
        on = (self.bottleneck_on,) if isinstance(self.bottleneck_on, str) else tuple(self.bottleneck_on)
        unknown = [d for d in on if d not in DIRECTIONS]
        if unknown:
            raise ConfigError(
                f"{owner}: bottleneck_on must list directions among {DIRECTIONS}, got {self.bottleneck_on!r}"
            )
        object.__setattr__(self, "bottleneck_on", tuple(d for d in DIRECTIONS if d in on))

    @classmethod
    def from_options(cls, loss: float = 0.0, burst_ms: float | None = None, outage_ms: float | None = None,
                     outage_at_s: float = DEFAULT_OUTAGE_AT_S, delay_ms: float = 0.0, jitter_ms: float = 0.0,
                     error: float = 0.0, capacity_bps: float | None = None, queue_bytes: int = DEFAULT_QUEUE_BYTES,
                     seed: int = 0, *, bottleneck_on: tuple[str, ...] = DIRECTIONS) -> NetemConfig:
        """The same impairment both ways, from the ``telesurg netem`` options.

        Parameters
        ----------
        loss : float, default 0
            Loss rate in [0, 1].
        burst_ms : float, optional
            Mean loss burst, ms: Gilbert-Elliott loss
            (``GilbertElliottLoss.from_loss_and_burst(loss, burst_ms=burst_ms)``)
            instead of independent (Bernoulli) loss.
        outage_ms : float, optional
            One outage of this length, ms (> 0), starting ``outage_at_s``.
        outage_at_s : float, default 5.0
            Start of the outage, seconds after the proxy starts (>= 0).
        delay_ms, jitter_ms : float, default 0
            One-way delay and the standard deviation of its normal jitter, ms (>= 0).
        error : float, default 0
            Fraction of delivered datagrams with one bit flipped, in [0, 1].
        capacity_bps : float, optional
            Bottleneck capacity in **bytes** per second (> 0; headers included);
            None or ``inf`` for none.
        queue_bytes : int, default 65536
            Bottleneck queue, bytes (>= 1).
        seed : int, default 0
        bottleneck_on : tuple of str, default both directions
            Directions with a bottleneck.

        Raises
        ------
        ConfigError
            Saying which option was wrong, what was expected and what was found.
        """
        p = _number("--loss", loss, 0.0, closed=True, high=1.0)
        burst = None if burst_ms is None else _number("--burst-ms", burst_ms, 0.0, closed=False)
        model: LossModel | None = None
        if burst is not None and p > 0.0:
            try:
                model = GilbertElliottLoss.from_loss_and_burst(p, burst_ms=burst)
            except ConfigError as exc:
                raise ConfigError(f"--loss {p:g} with --burst-ms {burst:g}: {exc}") from exc
        elif p > 0.0:
            model = BernoulliLoss(p)
        outages: tuple[Outage, ...] = ()
        if outage_ms is not None:
            length = _number("--outage-ms", outage_ms, 0.0, closed=False)
            start = _number("--outage-at-s", outage_at_s, 0.0, closed=True)
            outages = (Outage(start, length / 1e3),)
        delay = Delay(
            _number("--delay-ms", delay_ms, 0.0, closed=True) / 1e3,
            "normal",
            _number("--jitter-ms", jitter_ms, 0.0, closed=True) / 1e3,
        )
        corruption = Corruption(_number("--error", error, 0.0, closed=True, high=1.0), "bitflip")
        capacity = None
        if capacity_bps is not None:
            capacity = _number("--capacity-bps", capacity_bps, 0.0, closed=False, finite=False)
        if isinstance(queue_bytes, bool) or not isinstance(queue_bytes, Integral) or queue_bytes < 1:
            raise ConfigError(f"--queue-bytes: expected an integer >= 1, found {queue_bytes!r}")
        if isinstance(seed, bool) or not isinstance(seed, Integral) or seed < 0:
            raise ConfigError(f"--seed: expected an integer >= 0, found {seed!r}")
        channel = ChannelConfig(loss=model, outages=outages, corruption=corruption, delay=delay)
        return cls(to_slave=channel, to_master=channel, capacity_Bps=capacity, queue_bytes=int(queue_bytes),
                   seed=int(seed), bottleneck_on=bottleneck_on)

    def generators(self) -> dict[str, np.random.Generator]:
        """Independent generators ``{"to_slave": g, "to_master": g}`` spawned from ``SeedSequence(seed)``.

        ``impair(stream, config.to_slave, config.generators()["to_slave"])`` is the
        offline twin of the proxy's to-slave direction.
        """
        children = np.random.SeedSequence(self.seed).spawn(len(DIRECTIONS))
        return {name: np.random.default_rng(child) for name, child in zip(DIRECTIONS, children, strict=True)}


def _number(flag: str, value: object, low: float, *, closed: bool, high: float | None = None,
            finite: bool = True) -> float:
    """``value`` as a float in ``[low, high]`` (``(low, high]`` unless ``closed``), or ConfigError naming ``flag``."""
    interval = f"{'[' if closed else '('}{low:g}, {'inf)' if high is None else f'{high:g}]'}"
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ConfigError(f"{flag}: expected a number in {interval}, found {value!r}")
    x = float(value)
    ok = (x >= low if closed else x > low) and (high is None or x <= high)
    if math.isnan(x) or not ok or (finite and math.isinf(x)):
        raise ConfigError(f"{flag}: expected a number in {interval}, found {value!r}")
    return x


class _Lateness:
    """Histogram of how late deliveries were sent after their scheduled time."""

    __slots__ = ("bins", "count", "sum_ns", "max_ns")

    def __init__(self) -> None:
        self.bins = [0] * (_LATENESS_BINS + 1)
        self.count = 0
        self.sum_ns = 0
        self.max_ns = 0

    def add(self, late_ns: int) -> None:
        self.bins[min(late_ns // _LATENESS_BIN_NS, _LATENESS_BINS)] += 1
        self.count += 1
        self.sum_ns += late_ns
        if late_ns > self.max_ns:
            self.max_ns = late_ns

    def summary(self) -> dict[str, float | None]:
        """Mean, max and the 50th/99th percentiles (upper edge of their 10 us bin), microseconds."""
        if self.count == 0:
            return {"mean": None, "p50": None, "p99": None, "max": None}
        cumulative = np.cumsum(self.bins)
        edge_us = _LATENESS_BIN_NS / 1e3

        def quantile(q: float) -> float:
            k = int(np.searchsorted(cumulative, q * self.count))
            return (k + 1) * edge_us if k < _LATENESS_BINS else self.max_ns / 1e3

        return {"mean": self.sum_ns / self.count / 1e3, "p50": quantile(0.5), "p99": quantile(0.99),
                "max": self.max_ns / 1e3}


class _Direction:
    """One direction of the relay: its bottleneck, its impairment and its counts."""

    def __init__(self, name: str, channel: ChannelConfig, rng: np.random.Generator,
                 bottleneck: Bottleneck | None) -> None:
        self.name = name
        self.impairment = ImpairmentProxy(channel, rng)
        self.bottleneck = bottleneck
        self.lateness = _Lateness()
        self.counts = {"in": 0, "in_bytes": 0, "out": 0, "out_bytes": 0, "queue_drops": 0, "oversize": 0,
                       "send_errors": 0, "pending": 0}

    def stats(self) -> dict[str, Any]:
        c = self.counts
        channel = self.impairment.stats
        return {
            "in": c["in"], "out": c["out"], "lost": channel.lost, "corrupted": channel.corrupted,
            "queue_drops": c["queue_drops"], "duplicated": channel.duplicated,
            "reordered": channel.reordered, "delivered": channel.delivered,
            "lost_random": channel.lost_random, "lost_burst": channel.lost_burst,
            "lost_outage": channel.lost_outage, "oversize": c["oversize"],
            "send_errors": c["send_errors"], "pending": c["pending"],
            "in_bytes": c["in_bytes"], "out_bytes": c["out_bytes"],
            "lateness_us": self.lateness.summary(),
        }


Address = tuple[Any, ...]


class NetemProxy:
    """A live UDP impairment relay between a master and a slave.

    Parameters
    ----------
    listen : (host, port)
        Address to bind; port 0 takes an ephemeral port (see :attr:`listen_address`).
        The master sends here.
    forward : (host, port)
        The slave's address; port 1-65535.
    config : NetemConfig, optional
        Impairment, bottleneck and seed; default: a transparent relay.
    clock : Clock, optional
        Time source (default :class:`~telesurg._clock.MonotonicClock`); the proxy's
        time origin (the send clock of the channel model, outages included) is
        the clock at the first :meth:`run` or :meth:`poll`.

    Raises
    ------
    ConfigError
        If an address is malformed, cannot be resolved or cannot be bound.

    Notes
    -----
    The sockets are bound when the proxy is made; :meth:`close` (or ``with``)
    releases them.  One thread runs :meth:`run` (or :meth:`poll`);
    :meth:`stop` and :meth:`stats` may be called from any thread.  Datagrams
    still scheduled when :meth:`run` returns stay scheduled (counted as
    ``pending``) and go out if it runs again.  Nothing a peer sends stops the
    loop: oversized datagrams and socket errors are counted and skipped.

    Examples
    --------
    >>> with NetemProxy(("127.0.0.1", 0), ("127.0.0.1", 9), NetemConfig.from_options(loss=0.1)) as proxy:
    ...     proxy.run(duration_s=0.01)
    ...     proxy.stats()["to_slave"]["in"]
    0
    """

    def __init__(self, listen: tuple[str, int], forward: tuple[str, int], config: NetemConfig | None = None,
                 *, clock: Clock | None = None) -> None:
        config = NetemConfig() if config is None else config
        if not isinstance(config, NetemConfig):
            raise ConfigError(f"config must be a NetemConfig, got {type(config).__name__}")
        if clock is not None and not isinstance(clock, Clock):
            raise ConfigError(f"clock must have now_ns() (a telesurg Clock), got {type(clock).__name__}")
        self.config = config
        self._clock: Clock = MonotonicClock() if clock is None else clock
        listen_ai = _resolve("listen", listen, allow_zero_port=True)
        forward_ai = _resolve("forward", forward, allow_zero_port=False)
        self._forward: Address = forward_ai[4]
        self._sockets: list[socket.socket] = []
        try:
            self._listen = self._bind(listen_ai[0], listen_ai[4], "listen")
            local = "::1" if forward_ai[0] == socket.AF_INET6 else "127.0.0.1"
            relay_host = local if _is_loopback(forward_ai[4][0]) else ""
            relay_addr = (relay_host, 0, 0, 0) if forward_ai[0] == socket.AF_INET6 else (relay_host, 0)
            self._relay = self._bind(forward_ai[0], relay_addr, "the relay socket towards --forward")
            self._wake_r, self._wake_w = socket.socketpair()
            self._sockets += [self._wake_r, self._wake_w]
            self._wake_r.setblocking(False)
            self._wake_w.setblocking(False)
        except BaseException:
            self.close()
            raise
        rngs = config.generators()
        self._dirs = [
            _Direction(name, getattr(config, name), rngs[name],
                       Bottleneck(config.capacity_Bps, config.queue_bytes, config.overhead_bytes)
                       if name in config.bottleneck_on and config.capacity_Bps not in (None, math.inf) else None)
            for name in DIRECTIONS
        ]
        self._to_slave, self._to_master = self._dirs
        self._cross = {"in": 0, "in_bytes": 0, "queue_drops": 0, "oversize": 0}
        self._other = {"recv_errors": 0, "no_master": 0, "foreign": 0}
        self._buf = bytearray(_RECV_BUFFER_BYTES)
        self._view = memoryview(self._buf)
        self._heap: list[tuple[int, int, int, bytes]] = []  # (deliver_ns, order, direction, datagram)
        self._order = 0
        self._master: Address | None = None
        self._master_addr: Address = ()  # the same, typed for sendto
        self._t0_ns = 0
        self._started = False
        self._stopping = False
        self._running = threading.Lock()
        self._rlist = [self._listen, self._relay, self._wake_r]

    def _bind(self, family: int, addr: Address, what: str) -> socket.socket:
        sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sockets.append(sock)
        for option in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            try:
                sock.setsockopt(socket.SOL_SOCKET, option, _SOCKET_BUFFER_BYTES)
            except OSError:  # a smaller buffer still works
                pass
        try:
            sock.bind(addr)
        except OSError as exc:
            raise ConfigError(f"cannot bind {what} to {_fmt(addr)}: {exc.strerror or exc}") from exc
        sock.setblocking(False)
        return sock

    # -------------------------------------------------------------- public surface
    @property
    def listen_address(self) -> tuple[str, int]:
        """The bound listening address ``(host, port)`` (the actual port when 0 was asked)."""
        host, port = self._listen.getsockname()[:2]
        return host, port

    @property
    def relay_address(self) -> tuple[str, int]:
        """The address the slave sees the master's datagrams come from."""
        host, port = self._relay.getsockname()[:2]
        return host, port

    @property
    def forward_address(self) -> tuple[str, int]:
        """The slave's address, resolved."""
        return self._forward[0], self._forward[1]

    @property
    def master(self) -> tuple[str, int] | None:
        """The latched master's address, None before its first datagram."""
        return None if self._master is None else (self._master[0], self._master[1])

    def run(self, duration_s: float | None = None) -> None:
        """Relay until ``duration_s`` has passed (on the proxy's clock) or :meth:`stop` is called.

        Parameters
        ----------
        duration_s : float, optional
            How long to run, seconds (>= 0); None runs until :meth:`stop`.

        Raises
        ------
        ConfigError
            If ``duration_s`` is negative or not a number, or the proxy is closed
            or already running in another thread.
        """
        if duration_s is not None:
            duration_s = _number("duration_s", duration_s, 0.0, closed=True, finite=True)
        if not self._running.acquire(blocking=False):
            raise ConfigError("this NetemProxy is already running")
        try:
            self._check_open()
            clock = self._clock
            start = clock.now_ns()
            if not self._started:
                self._t0_ns, self._started = start, True
            end = None if duration_s is None else start + round(duration_s * 1e9)
            with _fine_timer_slack():
                while not self._stopping:
                    if end is None:
                        self._wake(_IDLE_WAIT_NS)
                        continue
                    left = end - clock.now_ns()
                    if left <= 0:
                        break
                    self._wake(left)
        finally:
            self._stopping = False
            self._running.release()

    def poll(self, timeout_s: float = 0.0) -> int:
        """One wake of the loop: wait up to ``timeout_s`` (less if a delivery falls due), read, send what is due.

        For callers that drive the proxy themselves (tests on a simulated clock).

        Returns
        -------
        int
            Datagrams sent.
        """
        timeout_s = _number("timeout_s", timeout_s, 0.0, closed=True)
        self._check_open()
        if not self._started:
            self._t0_ns, self._started = self._clock.now_ns(), True
        return self._wake(round(timeout_s * 1e9))

    def stop(self) -> None:
        """Make the running :meth:`run` return (or the next one, if none is running); thread-safe."""
        self._stopping = True
        try:
            self._wake_w.send(b"\0")
        except OSError:  # the wake-up pipe is full (a wake is pending anyway) or closed
            pass

    def stats(self) -> dict[str, Any]:
        """Counts per direction, cross traffic and queues (a JSON-ready snapshot).

        Returns
        -------
        dict
            ``{"to_slave": {...}, "to_master": {...}, "cross": {...}, "queues": {...}, ...}``.
            Each direction has ``in`` (datagrams received), ``out`` (sent, copies
            included), ``lost``, ``corrupted``, ``queue_drops``, ``duplicated``,
            ``reordered``, ``delivered``, the loss causes, ``oversize`` (larger
            than 65507 bytes, dropped), ``send_errors``, ``pending`` (still
            scheduled), bytes in and out and ``lateness_us`` (send time after
            the scheduled time: mean, p50, p99, max).  ``cross`` has ``in``,
            ``in_bytes``, ``queue_drops`` and ``oversize``; ``queues`` has each
            bottleneck's counts (None without one); ``to_master`` adds
            ``no_master`` (datagrams from the slave before a master was latched)
            and ``foreign`` (datagrams to the relay socket from elsewhere).
        """
        out: dict[str, Any] = {d.name: d.stats() for d in self._dirs}
        out["to_master"]["no_master"] = self._other["no_master"]
        out["to_master"]["foreign"] = self._other["foreign"]
        c = self._cross
        out["cross"] = dict(c)
        out["queues"] = {d.name: None if d.bottleneck is None else d.bottleneck.counts() for d in self._dirs}
        out["recv_errors"] = self._other["recv_errors"]
        out["master"] = None if self._master is None else _fmt(self._master)
        out["elapsed_s"] = 0.0 if not self._started else (self._clock.now_ns() - self._t0_ns) / 1e9
        return out

    def close(self) -> None:
        """Close every socket (idempotent)."""
        for sock in self._sockets:
            sock.close()

    def __enter__(self) -> NetemProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -------------------------------------------------------------- the loop
    def _check_open(self) -> None:
        if self._listen.fileno() < 0:
            raise ConfigError("this NetemProxy is closed")

    def _wake(self, wait_ns: int) -> int:
        """Wait for readiness or the next delivery (at most ``wait_ns``), drain, send what is due."""
        heap = self._heap
        if heap:
            wait_ns = min(wait_ns, heap[0][0] - self._clock.now_ns())
        try:
            readable = select.select(self._rlist, [], [], wait_ns / 1e9 if wait_ns > 0 else 0.0)[0]
        except (OSError, ValueError):  # closed under us by another thread
            self._stopping = True
            return 0
        for sock in readable:
            if sock is self._listen:
                self._drain_listen()
            elif sock is self._relay:
                self._drain_relay()
            else:
                self._drain_wake()
        return self._send_due()

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except OSError:  # BlockingIOError: drained
            pass

    def _received(self, sock: socket.socket) -> Iterator[tuple[int, Address, int]]:
        """Up to ``_DRAIN_BATCH`` datagrams of ``sock``, each read into the shared buffer: (size, source, ns)."""
        buf, clock = self._buf, self._clock
        for _ in range(_DRAIN_BATCH):
            try:
                n, addr = sock.recvfrom_into(buf)
            except BlockingIOError:
                return
            except OSError:
                self._other["recv_errors"] += 1
                return
            yield n, addr, clock.now_ns()

    def _drain_listen(self) -> None:
        view, to_slave = self._view, self._to_slave
        for n, addr, now in self._received(self._listen):
            if self._master is None:
                self._master = self._master_addr = addr
            if addr == self._master:
                self._admit(to_slave, now, view, n)
            else:
                self._admit_cross(now, n)

    def _drain_relay(self) -> None:
        view, forward, to_master = self._view, self._forward, self._to_master
        for n, addr, now in self._received(self._relay):
            if addr[0] != forward[0] or addr[1] != forward[1]:
                self._other["foreign"] += 1
            elif self._master is None:
                self._other["no_master"] += 1
            else:
                self._admit(to_master, now, view, n)

    def _admit(self, d: _Direction, now_ns: int, view: memoryview, n: int) -> None:
        counts = d.counts
        counts["in"] += 1
        counts["in_bytes"] += n
        if n > MAX_DATAGRAM_BYTES:
            counts["oversize"] += 1
            return
        t0 = self._t0_ns
        depart_s = (now_ns - t0) / 1e9
        if d.bottleneck is not None:
            departure = d.bottleneck.offer(depart_s, n)
            if departure is None:
                counts["queue_drops"] += 1
                return
            depart_s = departure
        index = 0 if d is self._to_slave else 1
        for deliver_s, datagram in d.impairment.process_bytes(depart_s, bytes(view[:n])):
            heapq.heappush(self._heap, (t0 + round(deliver_s * 1e9), self._order, index, datagram))
            self._order += 1
            counts["pending"] += 1

    def _admit_cross(self, now_ns: int, n: int) -> None:
        c = self._cross
        c["in"] += 1
        c["in_bytes"] += n
        if n > MAX_DATAGRAM_BYTES:
            c["oversize"] += 1
            return
        link = self._to_slave.bottleneck
        if link is not None:
            if link.offer((now_ns - self._t0_ns) / 1e9, n) is None:
                c["queue_drops"] += 1

    def _send_due(self) -> int:
        heap, clock, dirs = self._heap, self._clock, self._dirs
        sent = 0
        now = clock.now_ns()
        while heap and heap[0][0] <= now:
            deliver_ns, _, index, datagram = heapq.heappop(heap)
            d = dirs[index]
            counts = d.counts
            d.lateness.add(now - deliver_ns)
            if index == 0:
                sock, addr = self._relay, self._forward
            else:
                sock, addr = self._listen, self._master_addr
            try:
                sock.sendto(datagram, addr)
            except OSError:  # full send buffer, unreachable, too big: count and go on
                counts["send_errors"] += 1
            else:
                counts["out"] += 1
                counts["out_bytes"] += len(datagram)
                sent += 1
            counts["pending"] -= 1  # after the send is counted: pending == 0 means settled
            now = clock.now_ns()
        return sent


def _resolve(what: str, address: object, *, allow_zero_port: bool) -> tuple[Any, ...]:
    """First ``getaddrinfo`` result of ``(host, port)`` for UDP, or ConfigError."""
    if (not isinstance(address, tuple | list) or len(address) != 2 or not isinstance(address[0], str)
            or isinstance(address[1], bool) or not isinstance(address[1], Integral)):
        raise ConfigError(f"{what}: expected a (host, port) pair, found {address!r}")
    host, port = address[0], int(address[1])
    low = 0 if allow_zero_port else 1
    if not low <= port <= 65535:
        raise ConfigError(f"{what}: expected a port in {low}-65535, found {port}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(f"{what}: cannot resolve host {host!r}: {exc}") from exc
    for info in infos:
        if info[0] in (socket.AF_INET, socket.AF_INET6):
            return info
    raise ConfigError(f"{what}: host {host!r} has no IPv4 or IPv6 address")


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.split("%")[0]).is_loopback
    except ValueError:
        return False


def _fmt(addr: Address) -> str:
    host, port = addr[0], addr[1]
    return f"[{host}]:{port}" if ":" in str(host) else f"{host}:{port}"


@contextmanager
def _fine_timer_slack(slack_ns: int = 1000) -> Iterator[None]:
    """Lower the calling thread's timer slack (Linux, default 50 us) while relaying.

    ``select`` then wakes within microseconds of its timeout instead of up to
    50 us late; the previous slack is restored on exit.  Elsewhere, or if
    ``prctl`` is unavailable, nothing changes.
    """
    old = None
    prctl: Any = None
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            prctl = ctypes.CDLL(None, use_errno=True).prctl
            zero = ctypes.c_ulong(0)
            current = prctl(_PR_GET_TIMERSLACK, zero, zero, zero, zero)
            if current > 0 and prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), zero, zero, zero) == 0:
                old = current
        except (OSError, AttributeError):
            old = None
    try:
        yield
    finally:
        if old is not None:
            import ctypes

            zero = ctypes.c_ulong(0)
            prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(old), zero, zero, zero)
