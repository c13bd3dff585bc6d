"""Endpoint logic on an in-memory network and a simulated clock."""

from __future__ import annotations

import pytest

from telesurg._clock import SimClock
from telesurg.errors import ConfigError
from telesurg.link._endpoint import Endpoint
from telesurg.link._wire import Button, Command, Drop, MsgType, Reasoned, State

from .conftest import FakeNet

PSK = bytes(range(32))
M_ADDR, S_ADDR = ("127.0.0.1", 5001), ("127.0.0.1", 5002)
MS = 1_000_000


def cmd(z: float = 1.0) -> Command:
    return Command(0.0, 0.0, z, 1.0, 0.0, 0.0, 0.0, 0.0, int(Button.ENABLE))


def state(f: float = 1.0) -> State:
    return State(0.0, 0.0, f, 0.0, 0.0, 0.0, 0.5, 0.25, 3.0, 0.125, 1, 1)


def pair(net: FakeNet, clock: SimClock, **kw: object) -> tuple[Endpoint, Endpoint]:
    slave = Endpoint(net.socket(S_ADDR), role="slave", psk=PSK, clock=clock, **kw)  # type: ignore[arg-type]
    master = Endpoint(net.socket(M_ADDR), role="master", psk=PSK, peer=S_ADDR, clock=clock, **kw)  # type: ignore[arg-type]
    return master, slave


def connect(master: Endpoint, slave: Endpoint) -> None:
    master.poll()  # HELLO
    slave.poll()  # WELCOME
    master.poll()
    assert master.established
    assert master.send(MsgType.COMMAND, cmd())
    got = slave.poll()
    assert slave.established and [r.type for r in got] == [MsgType.COMMAND]


def test_one_round_trip_handshake_then_both_ways(net: FakeNet) -> None:
    clock = SimClock()
    master, slave = pair(net, clock)
    assert not master.send(MsgType.COMMAND, cmd())  # nothing before a session
    connect(master, slave)
    assert master.session_id == slave.session_id != 0
    assert slave.send(MsgType.STATE, state(2.5))
    (r,) = master.poll()
    assert r.type == MsgType.STATE and r.body == state(2.5) and not r.stale
    hs = [d[3] for d, _, _ in net.log[:2]]
    assert hs == [MsgType.HELLO, MsgType.WELCOME]


def test_hello_retried_on_the_clock(net: FakeNet) -> None:
    clock = SimClock()
    master, slave = pair(net, clock)
    net.tap = lambda d, s, t: []  # everything lost
    master.poll()
    clock.advance(99 * MS)
    master.poll()
    assert len(net.log) == 1
    clock.advance(1 * MS)
    master.poll()
    assert len(net.log) == 2
    assert net.log[0][0][56:88] != net.log[1][0][56:88]  # a fresh nonce each time
    net.tap = None
    clock.advance(100 * MS)
    connect(master, slave)


def test_rtt_without_synchronised_clocks(net: FakeNet) -> None:
    clock = SimClock(10**12)
    master, slave = pair(net, clock)
    connect(master, slave)
    clock.advance(MS)
    master.send(MsgType.COMMAND, cmd())  # t0
    clock.advance(300_000)
    slave.poll()  # received at t0 + 0.3 ms
    clock.advance(200_000)
    slave.send(MsgType.STATE, state())  # held 0.2 ms
    clock.advance(500_000)
    master.poll()  # back at t0 + 1.0 ms
    rtt = master.stats()["rtt_ms"]
    assert rtt["p50"] == pytest.approx(0.8, abs=1e-3)


def test_restarted_slave_gets_a_new_session(net: FakeNet) -> None:
    clock = SimClock()
    master, slave = pair(net, clock)
    connect(master, slave)
    old_id = master.session_id
    del net.inboxes[S_ADDR]
    slave2 = Endpoint(net.socket(S_ADDR), role="slave", psk=PSK, clock=clock)
    for _ in range(999):
        clock.advance(MS)
        master.send(MsgType.COMMAND, cmd())
        assert slave2.poll() == []
        master.poll()
    assert slave2.stats()["dropped_by_reason"]["session"] == 999
    for _ in range(5):
        clock.advance(MS)
        master.poll()
        slave2.poll()
        master.poll()
        master.send(MsgType.COMMAND, cmd())
        slave2.poll()
    assert master.session_id == slave2.session_id != old_id
    assert slave2.established


def test_new_hello_does_not_take_the_session_until_confirmed(net: FakeNet) -> None:
    clock = SimClock()
    master, slave = pair(net, clock)
    connect(master, slave)
    sid = slave.session_id
    # another master holding the key (a restarted one) handshakes from another port
    other = Endpoint(net.socket(("127.0.0.1", 5003)), role="master", psk=PSK, peer=S_ADDR, clock=clock)
    other.poll()
    slave.poll()
    assert slave.session_id == sid  # pending only
    master.send(MsgType.COMMAND, cmd(2.0))
    assert [r.body for r in slave.poll()] == [cmd(2.0)]  # the old session still works
    other.poll()
    other.send(MsgType.COMMAND, cmd(3.0))
    assert [r.body for r in slave.poll()] == [cmd(3.0)]  # confirmed: the new one takes over
    assert slave.session_id == other.session_id != sid
    master.send(MsgType.COMMAND, cmd(4.0))
    assert slave.poll() == []
    assert slave.stats()["dropped"]["session"] == 1


def test_pacing_with_a_controller(net: FakeNet) -> None:
    class Half:
        rate_hz = 500.0
        n = 0

        def due(self, now_ns: int) -> bool:
            self.n += 1
            return self.n % 2 == 0

        def on_feedback(self, *a: object) -> None: ...

        def metrics(self) -> dict[str, float]:
            return {"rate_hz": 500.0}

    clock = SimClock()
    master, slave = pair(net, clock)
    connect(master, slave)
    master.controller = Half()  # type: ignore[assignment]
    sent = sum(master.send(MsgType.COMMAND, cmd()) for _ in range(100))
    assert sent == 50 and master.stats()["paced_out"] == 50
    assert master.send(MsgType.ESTOP, Reasoned(3), paced=False)
    got = slave.poll()
    assert len(got) == 51 and got[-1].body == Reasoned(3)


def test_drop_groups_and_nothing_escapes(net: FakeNet) -> None:
    clock = SimClock()
    master, slave = pair(net, clock)
    connect(master, slave)
    evil = net.socket(("127.0.0.1", 6666))
    for junk in (b"", b"x" * 10, b"TS" + b"\x00" * 60, b"\xff" * 5000):
        evil.sendto(junk, S_ADDR)
    master.send(MsgType.COMMAND, cmd())
    captured = net.log[-1][0]
    evil.sendto(captured, S_ADDR)  # a captured genuine packet from the wrong address
    got = slave.poll()
    assert len(got) == 1
    d = slave.stats()["dropped"]
    assert d == {"auth": 0, "replay": 0, "malformed": 3, "source": 1, "session": 1}  # version 0 counts as session
    assert slave.last_drop is not None and slave.last_drop.reason == Drop.SOURCE


def test_master_refuses_hello_slave_refuses_welcome(net: FakeNet) -> None:
    clock = SimClock()
    master, slave = pair(net, clock)
    master.poll()
    hello = net.log[0][0]
    slave.poll()
    welcome = net.log[1][0]
    master.poll()
    net.socket(("127.0.0.1", 7)).sendto(hello, M_ADDR)
    net.socket(("127.0.0.1", 8)).sendto(welcome, S_ADDR)
    master.poll()
    slave.poll()
    assert master.stats()["dropped_by_reason"]["unexpected"] == 1
    assert slave.stats()["dropped_by_reason"]["unexpected"] == 1


def test_bad_parameters() -> None:
    net = FakeNet()
    with pytest.raises(ConfigError, match="peer"):
        Endpoint(net.socket(M_ADDR), role="master", psk=PSK)
    with pytest.raises(ConfigError, match="role"):
        Endpoint(net.socket(M_ADDR), role="boss", psk=PSK)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="32 bytes"):
        Endpoint(net.socket(M_ADDR), role="slave", psk=b"x")


@pytest.mark.parametrize("accept_stale", [False, True])
def test_held_back_packet_is_stale(net: FakeNet, accept_stale: bool) -> None:
    clock = SimClock()
    master, slave = pair(net, clock, accept_stale=accept_stale)
    connect(master, slave)
    held: list[bytes] = []
    net.tap = lambda d, s, t: (held.append(d), [])[1] if not held else [d]
    master.send(MsgType.COMMAND, cmd(1.0))  # held back by the tap
    master.send(MsgType.COMMAND, cmd(2.0))
    assert [r.body for r in slave.poll()] == [cmd(2.0)]
    net.tap = None
    net.socket(("127.0.0.1", 1)).sendto(b"", S_ADDR)  # keep the inbox API honest
    net.inboxes[S_ADDR].append((held[0], M_ADDR))  # the held packet, from the genuine source
    got = slave.poll()
    if accept_stale:
        assert [(r.body, r.stale) for r in got] == [(cmd(1.0), True)]
    else:
        assert got == []
        assert slave.stats()["dropped_by_reason"]["stale"] == 1
        assert slave.stats()["dropped"]["replay"] == 1


def test_each_datagram_stamped_when_read(net: FakeNet) -> None:
    """A stall inside poll must not make a packet look received before it was sent."""
    clock = SimClock()
    master, slave = pair(net, clock)
    connect(master, slave)
    sock = slave.sock
    real = sock.recvfrom
    calls = {"n": 0}

    def stalled_recvfrom(bufsize: int):  # noqa: ANN202
        calls["n"] += 1
        if calls["n"] == 1:  # the process stalls 7 ms after poll() started; meanwhile the master sends
            clock.advance(7 * MS)
            master.send(MsgType.COMMAND, cmd(9.0))
        return real(bufsize)

    sock.recvfrom = stalled_recvfrom  # type: ignore[method-assign]
    (r,) = slave.poll()
    assert r.recv_time_ns - r.send_time_ns >= 0
