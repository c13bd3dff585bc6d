"""``NetemProxy``: a live relay on 127.0.0.1 that applies the channel model, its bottleneck and cross traffic.

Every socket is on loopback with an ephemeral port; every wait has a timeout;
the proxy runs on a thread that is stopped and joined by the fixture.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from telesurg._clock import SimClock
from telesurg.channel import (
    BernoulliLoss,
    ChannelConfig,
    Corruption,
    Delay,
    GilbertElliottLoss,
    Outage,
    impair,
)
from telesurg.errors import ConfigError
from telesurg.link._flood import flood
from telesurg.link._netem import DEFAULT_OUTAGE_AT_S, NetemConfig, NetemProxy

LOOPBACK = "127.0.0.1"


# ------------------------------------------------------------------------- harness
class Peer:
    """A UDP socket on 127.0.0.1 whose thread records ``(recv_ns, data, source)``."""

    def __init__(self, family: int = socket.AF_INET) -> None:
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.bind(("::1" if family == socket.AF_INET6 else LOOPBACK, 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.settimeout(0.02)
        self.got: list[tuple[int, bytes, tuple]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, source = self.sock.recvfrom(70000)
            except TimeoutError:
                continue
            except OSError:
                return
            self.got.append((time.monotonic_ns(), data, source))

    def wait_for(self, n: int, timeout_s: float = 3.0) -> list[tuple[int, bytes, tuple]]:
        deadline = time.monotonic() + timeout_s
        while len(self.got) < n and time.monotonic() < deadline:
            time.sleep(0.005)
        return list(self.got)

    def quiet_for(self, seconds: float) -> list[tuple[int, bytes, tuple]]:
        time.sleep(seconds)
        return list(self.got)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


@pytest.fixture
def peers() -> Iterator[tuple[Peer, Peer, Peer]]:
    """(master, slave, cross): three loopback sockets."""
    made = [Peer(), Peer(), Peer()]
    try:
        yield made[0], made[1], made[2]
    finally:
        for p in made:
            p.close()


@contextmanager
def running(proxy: NetemProxy) -> Iterator[NetemProxy]:
    """Run ``proxy`` on a thread (bounded to 30 s); stop, join and close it afterwards."""
    thread = threading.Thread(target=proxy.run, kwargs={"duration_s": 30.0}, daemon=True)
    thread.start()
    try:
        yield proxy
    finally:
        proxy.stop()
        thread.join(timeout=2.0)
        proxy.close()
    assert not thread.is_alive()


def _until(condition, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def _datagram(i: int, length: int, rng: np.random.Generator) -> bytes:
    """Index ``i`` three times (a single flipped bit cannot hide it), then random filler."""
    head = struct.pack("<III", i, i, i)
    return head + rng.bytes(length - len(head))


def _index(data: bytes) -> int:
    a, b, c = struct.unpack_from("<III", data)
    return a if a in (b, c) else b


def _send_paced(sock: socket.socket, dest: tuple, datagrams: list[bytes], rate_pps: float) -> list[int]:
    """Send on an absolute schedule; return each datagram's send time, ns."""
    start = time.monotonic_ns()
    times = []
    for k, d in enumerate(datagrams):
        wait = start + round(k * 1e9 / rate_pps) - time.monotonic_ns()
        if wait > 0:
            time.sleep(wait / 1e9)
        times.append(time.monotonic_ns())
        sock.sendto(d, dest)
    return times


def _bits(a: bytes, b: bytes) -> int:
    return int(np.unpackbits(np.frombuffer(a, np.uint8) ^ np.frombuffer(b, np.uint8)).sum())


# ------------------------------------------------------------------------- relay
def test_relays_both_ways_and_latches_the_first_sender_as_master(peers) -> None:
    master, slave, cross = peers
    with running(NetemProxy((LOOPBACK, 0), slave.address)) as proxy:
        master.sock.sendto(b"m1", proxy.listen_address)
        (_, data, source), = slave.wait_for(1)
        assert data == b"m1" and source[:2] == proxy.relay_address
        assert proxy.master == master.address
        cross.sock.sendto(b"x1", proxy.listen_address)  # not the master: cross traffic
        slave.sock.sendto(b"s1", proxy.relay_address)
        assert [d for _, d, _ in master.wait_for(1)] == [b"s1"]
        assert master.got[0][2][:2] == proxy.listen_address
        master.sock.sendto(b"m2", proxy.listen_address)
        assert [d for _, d, _ in slave.wait_for(2)] == [b"m1", b"m2"]
        cross.sock.sendto(b"s-spoof", proxy.relay_address)  # not from the slave: dropped
        assert _until(lambda: proxy.stats()["to_master"]["foreign"] == 1)
        assert cross.quiet_for(0.05) == [] and len(master.got) == 1 and len(slave.got) == 2
        s = proxy.stats()
    assert (s["to_slave"]["in"], s["to_slave"]["out"], s["to_master"]["in"], s["to_master"]["out"]) == (2, 2, 1, 1)
    assert s["cross"]["in"] == 1 and s["cross"]["queue_drops"] == 0
    assert s["master"] == f"{LOOPBACK}:{master.address[1]}"


def test_slave_datagrams_before_any_master_are_counted_not_relayed(peers) -> None:
    master, slave, _ = peers
    with running(NetemProxy((LOOPBACK, 0), slave.address)) as proxy:
        slave.sock.sendto(b"early", proxy.relay_address)
        assert _until(lambda: proxy.stats()["to_master"]["no_master"] == 1)
        assert proxy.master is None


LIVE = ChannelConfig(
    loss=GilbertElliottLoss.from_loss_and_burst(0.1, burst_ms=8),
    corruption=Corruption(0.05, "bitflip"),
    delay=Delay(0.001, duplicate_p=0.05),
)


def _stream_through(proxy: NetemProxy, sender: Peer, dest: tuple, receiver: Peer, direction: str,
                    n: int, seed: int) -> tuple[list[bytes], list]:
    rng = np.random.default_rng(seed)
    sent = [_datagram(i, int(m), rng) for i, m in enumerate(rng.integers(100, 121, size=n))]
    before = len(receiver.got)
    _send_paced(sender.sock, dest, sent, rate_pps=5000)
    assert _until(lambda: proxy.stats()[direction]["in"] == n and proxy.stats()[direction]["pending"] == 0)
    out = proxy.stats()[direction]["out"]
    return sent, receiver.wait_for(before + out)[before:]


@pytest.mark.parametrize("seed", [7])
def test_live_counts_equal_the_offline_model(peers, seed: int) -> None:
    """Same seed, no bottleneck: lost, corrupted and duplicated exactly as ``impair`` both ways."""
    master, slave, _ = peers
    n = 3000
    config = NetemConfig(to_slave=LIVE, to_master=LIVE, seed=seed)
    with running(NetemProxy((LOOPBACK, 0), slave.address, config)) as proxy:
        runs = {"to_slave": _stream_through(proxy, master, proxy.listen_address, slave, "to_slave", n, 1)}
        runs["to_master"] = _stream_through(proxy, slave, proxy.relay_address, master, "to_master", n, 2)
        stats = proxy.stats()
    rngs = np.random.SeedSequence(seed).spawn(2)  # the documented seeding: one child per direction
    for direction, child in zip(("to_slave", "to_master"), rngs, strict=True):
        sent, got = runs[direction]
        off = impair(np.zeros((n, 1)), LIVE, np.random.default_rng(child)).stats
        s = stats[direction]
        assert (s["lost"], s["corrupted"], s["duplicated"]) == (off.lost, off.corrupted, off.duplicated)
        assert s["in"] == n and s["out"] == off.delivered + off.duplicated == len(got)
        assert s["send_errors"] == 0 and s["queue_drops"] == 0
        indices = [_index(d) for _, d, _ in got]
        corrupted = {i for (_, d, _), i in zip(got, indices, strict=True) if d != sent[i]}
        for (_, d, _), i in zip(got, indices, strict=True):
            assert len(d) == len(sent[i]) and _bits(d, sent[i]) in (0, 1)
        assert len(corrupted) == off.corrupted
        assert len(indices) - len(set(indices)) == off.duplicated
        assert off.lost > 100 and off.corrupted > 50 and off.duplicated > 50  # all exercised


def test_live_set_of_delivered_packets_equals_the_offline_one(peers) -> None:
    master, slave, _ = peers
    n, seed = 2000, 11
    cfg = ChannelConfig(loss=BernoulliLoss(0.2))
    with running(NetemProxy((LOOPBACK, 0), slave.address, NetemConfig(to_slave=cfg, seed=seed))) as proxy:
        _, got = _stream_through(proxy, master, proxy.listen_address, slave, "to_slave", n, 3)
    rng = NetemConfig(seed=seed).generators()["to_slave"]
    off = impair(np.zeros((n, 1)), cfg, rng)
    assert sorted(_index(d) for _, d, _ in got) == np.flatnonzero(~np.isnan(off.deliver_time_s)).tolist()


def test_delays_are_honoured_on_the_wall_clock(peers) -> None:
    master, slave, _ = peers
    delay_s = 0.020
    config = NetemConfig.from_options(delay_ms=1e3 * delay_s)
    rng = np.random.default_rng(0)
    sent = [_datagram(i, 100, rng) for i in range(300)]
    with running(NetemProxy((LOOPBACK, 0), slave.address, config)) as proxy:
        times = _send_paced(master.sock, proxy.listen_address, sent, rate_pps=1000)
        got = slave.wait_for(len(sent))
        lateness_us = proxy.stats()["to_slave"]["lateness_us"]
    assert len(got) == len(sent)
    late_s = np.array([t - times[_index(d)] for t, d, _ in got]) / 1e9 - delay_s
    assert late_s.min() >= -0.2e-3  # never early (the send time precedes the proxy's arrival time)
    assert np.median(late_s) < 2e-3
    assert lateness_us["p50"] < 2000 and lateness_us["mean"] >= 0


def test_an_outage_is_timed_from_the_proxy_start(peers) -> None:
    master, slave, _ = peers
    config = NetemConfig(to_slave=ChannelConfig(outages=(Outage(0.25, 0.1),)))
    rng = np.random.default_rng(1)
    sent = [_datagram(i, 100, rng) for i in range(500)]
    with running(NetemProxy((LOOPBACK, 0), slave.address, config)) as proxy:
        _send_paced(master.sock, proxy.listen_address, sent, rate_pps=1000)
        assert _until(lambda: proxy.stats()["to_slave"]["in"] == 500 and proxy.stats()["to_slave"]["pending"] == 0)
        s = proxy.stats()["to_slave"]
    # 100 ms at 1 kHz, give or take the pacing of the sender
    assert 80 <= s["lost_outage"] <= 110 and s["lost"] == s["lost_outage"]
    assert s["out"] == 500 - s["lost_outage"]


# ------------------------------------------------------------------------- bottleneck
def test_bottleneck_under_overload_drops_and_delays_by_about_queue_over_capacity(peers) -> None:
    master, slave, _ = peers
    capacity, queue = 100_000.0, 10_000
    config = NetemConfig(capacity_Bps=capacity, queue_bytes=queue, bottleneck_on=("to_slave",))
    rng = np.random.default_rng(2)
    sent = [_datagram(i, 200, rng) for i in range(800)]  # 228 B on the wire at 2 kHz: 4.6 x capacity
    with running(NetemProxy((LOOPBACK, 0), slave.address, config)) as proxy:
        times = _send_paced(master.sock, proxy.listen_address, sent, rate_pps=2000)
        assert _until(lambda: proxy.stats()["to_slave"]["in"] == 800 and proxy.stats()["to_slave"]["pending"] == 0)
        s = proxy.stats()
        got = slave.wait_for(s["to_slave"]["out"])
    drops = s["to_slave"]["queue_drops"]
    assert drops > 300 and s["to_slave"]["out"] == 800 - drops == len(got)
    q = s["queues"]["to_slave"]
    assert queue - 228 <= q["max_queued_bytes"] <= queue and s["queues"]["to_master"] is None
    # once the queue is full every datagram waits about queue / capacity = 100 ms
    delays = np.array([t - times[_index(d)] for t, d, _ in got]) / 1e9
    steady = np.median(delays[len(delays) // 2:])
    assert 0.07 < steady < 0.13
    assert q["max_delay_ms"] <= 1e3 * queue / capacity + 1e-6
    # and the link runs at its capacity
    span = (got[-1][0] - got[0][0]) / 1e9
    assert 0.8 * capacity < 228 * (len(got) - 1) / span < 1.2 * capacity


def test_cross_traffic_shares_the_to_slave_queue(peers) -> None:
    master, slave, cross = peers
    capacity, queue = 100_000.0, 10_000
    config = NetemConfig(capacity_Bps=capacity, queue_bytes=queue)
    rng = np.random.default_rng(3)
    sent = [_datagram(i, 100, rng) for i in range(160)]  # 128 B on the wire at 200 pps: a quarter of capacity
    with running(NetemProxy((LOOPBACK, 0), slave.address, config)) as proxy:
        alone = _send_paced(master.sock, proxy.listen_address, sent[:40], rate_pps=200)
        # 228 B at 1000 pps from another socket: more than twice the capacity on its own
        background = threading.Thread(target=flood, args=(proxy.listen_address, 1000, 200, 0.7), daemon=True)
        background.start()
        shared = _send_paced(master.sock, proxy.listen_address, sent[40:], rate_pps=200)
        background.join(timeout=5.0)
        assert not background.is_alive()
        assert _until(lambda: proxy.stats()["to_slave"]["in"] == 160 and proxy.stats()["to_slave"]["pending"] == 0)
        s = proxy.stats()
        got = slave.wait_for(s["to_slave"]["out"])
    times = alone + shared
    assert all(len(d) == 100 for _, d, _ in got)  # cross traffic is never relayed
    delay = {_index(d): (t - times[_index(d)]) / 1e9 for t, d, _ in got}
    assert np.median([delay[i] for i in range(40) if i in delay]) < 5e-3  # alone: no queue
    under_load = [delay[i] for i in range(80, 160) if i in delay]
    assert np.median(under_load) > 0.05  # sharing a full queue: about queue / capacity
    assert s["cross"]["in"] > 500 and s["cross"]["queue_drops"] > 0 and s["to_slave"]["queue_drops"] > 0
    assert s["queues"]["to_slave"]["offered"] == s["to_slave"]["in"] + s["cross"]["in"]


# ------------------------------------------------------------------------- robustness
def test_garbage_empty_and_largest_datagrams_are_relayed_as_opaque_bytes(peers) -> None:
    master, slave, _ = peers
    rng = np.random.default_rng(4)
    odd = [b"", rng.bytes(65507), b"\xff" * 3, rng.bytes(1)]
    with running(NetemProxy((LOOPBACK, 0), slave.address, NetemConfig.from_options(error=1.0))) as proxy:
        for d in odd:
            master.sock.sendto(d, proxy.listen_address)
        got = [d for _, d, _ in slave.wait_for(len(odd))]
        master.sock.sendto(b"still alive", proxy.listen_address)
        assert len(slave.wait_for(len(odd) + 1)) == len(odd) + 1
    assert got[0] == b""  # nothing to flip
    for a, b in zip(got[1:], odd[1:], strict=True):
        assert _bits(a, b) == 1


def test_an_oversized_datagram_is_counted_and_the_proxy_goes_on(peers) -> None:
    _, slave, _ = peers
    try:
        master6 = Peer(socket.AF_INET6)
    except OSError:
        pytest.skip("no IPv6 loopback here")
    try:
        with running(NetemProxy(("::1", 0), slave.address)) as proxy:
            master6.sock.sendto(bytes(65527), proxy.listen_address)  # fits IPv6, not IPv4
            master6.sock.sendto(b"after", proxy.listen_address)
            assert [d for _, d, _ in slave.wait_for(1)] == [b"after"]
            assert _until(lambda: proxy.stats()["to_slave"]["pending"] == 0)
            s = proxy.stats()["to_slave"]
        assert (s["in"], s["oversize"], s["out"]) == (2, 1, 1)
    finally:
        master6.close()


def test_stop_returns_promptly(peers) -> None:
    _, slave, _ = peers
    with NetemProxy((LOOPBACK, 0), slave.address) as proxy:
        thread = threading.Thread(target=proxy.run, daemon=True)  # no duration: only stop() ends it
        thread.start()
        time.sleep(0.05)
        t0 = time.monotonic()
        proxy.stop()
        thread.join(timeout=2.0)
        assert not thread.is_alive() and time.monotonic() - t0 < 0.2
        # a stop() that comes before run() still ends it at once
        proxy.stop()
        t0 = time.monotonic()
        proxy.run(duration_s=5.0)
        assert time.monotonic() - t0 < 0.2
        t0 = time.monotonic()
        proxy.run(duration_s=0.1)  # and a duration ends it by itself
        assert 0.09 < time.monotonic() - t0 < 0.5


def test_a_simulated_clock_drives_the_schedule(peers) -> None:
    master, slave, _ = peers
    clock = SimClock(5 * 10**9)
    config = NetemConfig.from_options(delay_ms=50)
    with NetemProxy((LOOPBACK, 0), slave.address, config, clock=clock) as proxy:
        master.sock.sendto(b"tick", proxy.listen_address)
        assert proxy.poll(1.0) == 0 and proxy.stats()["to_slave"]["pending"] == 1
        clock.advance(50_000_000 - 1)
        assert proxy.poll(0.0) == 0
        clock.advance(1)
        assert proxy.poll(0.0) == 1
        assert [d for _, d, _ in slave.wait_for(1)] == [b"tick"]
        assert proxy.stats()["to_slave"]["lateness_us"]["max"] == 0.0


# ------------------------------------------------------------------------- configuration
def test_from_options_builds_the_documented_channel() -> None:
    cfg = NetemConfig.from_options(loss=0.1, burst_ms=20, outage_ms=300, delay_ms=20, jitter_ms=2, error=0.01,
                                   capacity_bps=125_000, queue_bytes=5000, seed=9)
    ch = cfg.to_slave
    assert cfg.to_master == ch
    assert ch.loss == GilbertElliottLoss.from_loss_and_burst(0.1, burst_ms=20)
    assert ch.outages == (Outage(DEFAULT_OUTAGE_AT_S, 0.3),)
    assert ch.corruption == Corruption(0.01, "bitflip")
    assert ch.delay == Delay(0.02, "normal", 0.002)
    assert (cfg.capacity_Bps, cfg.queue_bytes, cfg.seed, cfg.bottleneck_on) == \
        (125_000, 5000, 9, ("to_slave", "to_master"))
    plain = NetemConfig.from_options(loss=0.05, outage_ms=100, outage_at_s=1.5)
    assert plain.to_slave.loss == BernoulliLoss(0.05) and plain.to_slave.outages == (Outage(1.5, 0.1),)
    assert plain.capacity_Bps is None
    assert NetemConfig.from_options().to_slave == ChannelConfig(delay=Delay(0.0, "normal", 0.0))
    assert NetemConfig.from_options(capacity_bps=math.inf).capacity_Bps == math.inf


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(loss=1.5), r"--loss: expected a number in \[0, 1\], found 1.5"),
        (dict(loss=0.9, burst_ms=2), "--loss 0.9 with --burst-ms 2"),
        (dict(loss=0.1, burst_ms=0), r"--burst-ms: expected a number in \(0, inf\)"),
        (dict(outage_ms=-1), "--outage-ms: expected"),
        (dict(outage_ms=10, outage_at_s=-1), "--outage-at-s: expected"),
        (dict(delay_ms=-1), "--delay-ms: expected"),
        (dict(jitter_ms=float("nan")), "--jitter-ms: expected"),
        (dict(error=2), "--error: expected"),
        (dict(capacity_bps=0), r"--capacity-bps: expected a number in \(0, inf\), found 0"),
        (dict(queue_bytes=0), "--queue-bytes: expected an integer >= 1, found 0"),
        (dict(seed=-3), "--seed: expected an integer >= 0, found -3"),
        (dict(bottleneck_on=("sideways",)), "bottleneck_on must list directions"),
    ],
)
def test_bad_options_say_what_was_expected_and_found(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        NetemConfig.from_options(**kwargs)


def test_bad_construction_is_refused(peers) -> None:
    _, slave, _ = peers
    with pytest.raises(ConfigError, match="must be 'bitflip'"):
        NetemConfig(to_slave=ChannelConfig(corruption=Corruption(0.1, "noise")))
    with pytest.raises(ConfigError, match="expected a port in 0-65535, found 70000"):
        NetemProxy((LOOPBACK, 70000), slave.address)
    with pytest.raises(ConfigError, match="expected a port in 1-65535, found 0"):
        NetemProxy((LOOPBACK, 0), (LOOPBACK, 0))
    with pytest.raises(ConfigError, match="cannot resolve"):
        NetemProxy(("no-such-host.invalid", 0), slave.address)
    with pytest.raises(ConfigError, match="cannot bind"):
        NetemProxy(slave.address, slave.address)  # the slave's port is taken
    with NetemProxy((LOOPBACK, 0), slave.address) as proxy, pytest.raises(ConfigError, match="duration_s"):
        proxy.run(duration_s=-1)
