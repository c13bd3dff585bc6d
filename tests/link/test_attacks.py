"""Attacks on real loopback sockets (after Bonaci et al. 2015 on Raven II): nothing gets through.

The master talks to the slave through a recording relay owned by the test (a
wire tap): the attacker replays, modifies and spoofs what it captured.  Every
socket is on 127.0.0.1 with an ephemeral port, every wait is bounded, and
everything is closed at the end.
"""

from __future__ import annotations

import select
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from telesurg.link import Button, Command, Endpoint, MsgType

PSK = bytes(range(32))
WRONG = bytes(range(100, 132))
CMD = Command(0.0, 0.0, 5.0, 1.0, 0.0, 0.0, 0.0, 0.0, int(Button.ENABLE))


class Tap:
    """A relay between the master and the slave that records what passes."""

    def __init__(self, slave_addr: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.slave_addr = slave_addr
        self.master_addr: tuple[str, int] | None = None
        self.to_slave: list[bytes] = []
        self.to_master: list[bytes] = []

    @property
    def addr(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def pump(self, wait_s: float = 0.02) -> None:
        deadline = time.monotonic() + wait_s
        while True:
            r, _, _ = select.select([self.sock], [], [], max(0.0, deadline - time.monotonic()))
            if not r:
                return
            data, src = self.sock.recvfrom(4096)
            if src == self.slave_addr:
                self.to_master.append(data)
                if self.master_addr is not None:
                    self.sock.sendto(data, self.master_addr)
            else:
                self.master_addr = src
                self.to_slave.append(data)
                self.sock.sendto(data, self.slave_addr)

    def inject(self, data: bytes) -> None:
        """Send ``data`` to the slave from the relay's own (the genuine) source address."""
        self.sock.sendto(data, self.slave_addr)


def settle(*eps: Endpoint, tap: Tap | None = None, rounds: int = 5) -> list:
    got = []
    for _ in range(rounds):
        for ep in eps:
            got += [(ep.role, r) for r in ep.poll()]
        if tap is not None:
            tap.pump(0.005)
        time.sleep(0.002)
    return got


@pytest.fixture
def link() -> Iterator[tuple[Endpoint, Endpoint, Tap]]:
    slave = Endpoint.open(("127.0.0.1", 0), role="slave", psk=PSK)
    tap = Tap(slave.local_address)
    master = Endpoint.open(("127.0.0.1", 0), role="master", psk=PSK, peer=tap.addr)
    try:
        deadline = time.monotonic() + 5.0
        while not slave.established and time.monotonic() < deadline:
            master.poll()
            tap.pump(0.005)
            slave.poll()
            tap.pump(0.005)
            master.poll()
            if master.established:
                master.send(MsgType.COMMAND, CMD)
                tap.pump(0.005)
                slave.poll()
        assert slave.established and master.established
        yield master, slave, tap
    finally:
        master.close()
        slave.close()
        tap.sock.close()


def commands_seen(got: list) -> int:
    return sum(1 for role, r in got if role == "slave" and r.type == MsgType.COMMAND)


def last_command(tap: Tap) -> bytes:
    return next(d for d in reversed(tap.to_slave) if d[3] == MsgType.COMMAND)


def test_replayed_captured_packet_same_session(link: tuple[Endpoint, Endpoint, Tap]) -> None:
    master, slave, tap = link
    captured = last_command(tap)
    for _ in range(20):
        tap.inject(captured)
    assert commands_seen(settle(slave)) == 0
    assert slave.stats()["dropped"]["replay"] == 20


def test_spoofed_source(link: tuple[Endpoint, Endpoint, Tap]) -> None:
    master, slave, tap = link
    master.send(MsgType.COMMAND, CMD)
    # the attacker captured the packet before it was delivered and races it in from its own address
    data, _ = None, None
    deadline = time.monotonic() + 1.0
    while data is None and time.monotonic() < deadline:
        r, _, _ = select.select([tap.sock], [], [], 0.05)
        if r:
            data, _ = tap.sock.recvfrom(4096)
    assert data is not None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as evil:
        evil.bind(("127.0.0.1", 0))
        evil.sendto(data, slave.local_address)
        assert commands_seen(settle(slave)) == 0
    assert slave.stats()["dropped"]["source"] == 1
    tap.inject(data)  # the genuine one, from the genuine path, still gets through
    assert commands_seen(settle(slave)) == 1


@pytest.mark.parametrize("where", ["tag", "payload", "header_seq", "header_time"])
def test_modified_packets(link: tuple[Endpoint, Endpoint, Tap], where: str) -> None:
    master, slave, tap = link
    master.send(MsgType.COMMAND, CMD)
    tap_sock = tap.sock
    deadline = time.monotonic() + 1.0
    data = None
    while data is None and time.monotonic() < deadline:  # intercept: do not forward
        r, _, _ = select.select([tap_sock], [], [], 0.05)
        if r:
            data, _ = tap_sock.recvfrom(4096)
    assert data is not None
    bad = bytearray(data)
    index = {"tag": len(bad) - 1, "payload": 60, "header_seq": 23, "header_time": 31}[where]
    bad[index] ^= 0x01
    tap.inject(bytes(bad))
    assert commands_seen(settle(slave)) == 0
    assert slave.stats()["dropped"]["auth"] == 1


def test_replay_into_a_new_session(link: tuple[Endpoint, Endpoint, Tap]) -> None:
    master, slave, tap = link
    old = last_command(tap)
    master.close()
    master2 = Endpoint.open(("127.0.0.1", 0), role="master", psk=PSK, peer=tap.addr)
    try:
        deadline = time.monotonic() + 5.0
        old_id = slave.session_id
        while slave.session_id == old_id and time.monotonic() < deadline:
            settle(master2, slave, tap=tap, rounds=1)
            if master2.established:
                master2.send(MsgType.COMMAND, CMD)
                tap.pump(0.005)
        assert slave.session_id != old_id
        settle(slave, tap=tap)  # what master2 still had in flight
        tap.inject(old)
        assert commands_seen(settle(slave)) == 0
        assert slave.stats()["dropped"]["session"] >= 1
    finally:
        master2.close()


def test_handshake_with_the_wrong_key() -> None:
    slave = Endpoint.open(("127.0.0.1", 0), role="slave", psk=PSK)
    intruder = Endpoint.open(("127.0.0.1", 0), role="master", psk=WRONG, peer=slave.local_address,
                             handshake_retry_s=0.01)
    try:
        for _ in range(10):
            settle(intruder, slave, rounds=1)
            time.sleep(0.01)
        assert not intruder.established and not slave.established
        assert slave.stats()["dropped"]["auth"] >= 5
        assert slave.stats()["sent"] == 0  # not even a WELCOME goes back
    finally:
        intruder.close()
        slave.close()


@pytest.mark.slow
def test_garbage_flood_does_not_stop_the_receiver(link: tuple[Endpoint, Endpoint, Tap]) -> None:
    """A 1 kHz exchange for 2 s while `telesurg flood` sends garbage at the slave's port."""
    master, slave, _ = link
    # talk directly from now on: a fresh master to the slave, no relay in the way
    direct = Endpoint.open(("127.0.0.1", 0), role="master", psk=PSK, peer=slave.local_address)
    host, port = slave.local_address
    flood = subprocess.Popen(
        [sys.executable, "-c", "from telesurg.cli import main; main()", "flood", "--target", f"{host}:{port}",
         "--rate-pps", "20000", "--size-bytes", "120", "--duration-s", "4", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        time.sleep(0.5)
        sent = received = 0
        t_end = time.monotonic() + 2.0
        next_t = time.monotonic()
        while time.monotonic() < t_end:
            next_t += 1e-3
            got = direct.poll()
            if direct.established and direct.send(MsgType.COMMAND, CMD):
                sent += 1
            received += sum(1 for r in slave.poll() if r.type == MsgType.COMMAND)
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            del got
        received += sum(1 for r in settle(slave) if r[1].type == MsgType.COMMAND)
        out, err = flood.communicate(timeout=10)
    finally:
        if flood.poll() is None:
            flood.kill()
            flood.wait(5)
        direct.close()
    assert flood.returncode == 0, err
    assert sent > 1000  # the loop kept (loosely) its rate
    assert received >= 0.9 * sent
    assert slave.stats()["dropped"]["malformed"] > 1000  # the garbage did arrive and was counted
