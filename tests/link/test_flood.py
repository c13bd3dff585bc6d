"""``flood``: loopback only (refused before any socket exists), bounded, paced on an absolute schedule."""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from telesurg._clock import SimClock
from telesurg.errors import ConfigError
from telesurg.link._flood import MAX_CATCH_UP, flood, loopback_target


class _Receiver:
    """A UDP socket on 127.0.0.1 counting what arrives, on a thread that stops by itself."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.settimeout(0.05)
        self.count = 0
        self.sizes: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(70000)
            except TimeoutError:
                continue
            self.count += 1
            self.sizes.add(len(data))

    def settle(self, expected: int, timeout_s: float = 2.0) -> int:
        """Wait until ``expected`` datagrams arrived (or the timeout), then stop."""
        deadline = threading.Event()
        for _ in range(int(timeout_s / 0.01)):
            if self.count >= expected:
                break
            deadline.wait(0.01)
        self._stop.set()
        self._thread.join(timeout=1.0)
        return self.count

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


@pytest.fixture
def receiver() -> Iterator[_Receiver]:
    rx = _Receiver()
    try:
        yield rx
    finally:
        rx.close()


def _sim() -> tuple[SimClock, Callable[[float], Any]]:
    clock = SimClock(10**12)
    return clock, lambda s: clock.advance(round(s * 1e9))


@pytest.fixture
def no_sockets(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any attempt to create a socket fails the test: refusal must come first."""

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("a socket was created for a refused target")

    monkeypatch.setattr(socket, "socket", forbidden)


@pytest.mark.parametrize("host", ["10.0.0.1", "192.168.1.1", "8.8.8.8", "172.16.0.1", "0.0.0.0", "::", "2001:db8::1",
                                  "::ffff:8.8.8.8", "fe80::1"])
def test_refuses_every_address_outside_loopback(host: str, no_sockets: None) -> None:
    with pytest.raises(ConfigError, match="only loopback addresses"):
        flood((host, 9), 10, 10, 0.1)


def test_refuses_names_that_resolve_outside_loopback(monkeypatch: pytest.MonkeyPatch, no_sockets: None) -> None:
    answers = {
        "example.com": ["93.184.216.34"],
        "mixed.test": ["127.0.0.1", "10.1.2.3"],  # one loopback address is not enough
    }

    def fake_getaddrinfo(host: str, port: int, *args: object, **kwargs: object) -> list[tuple]:
        return [(socket.AF_INET, socket.SOCK_DGRAM, 17, "", (a, port)) for a in answers[host]]

    monkeypatch.setattr(socket, "getaddrinfo", fake_getaddrinfo)
    with pytest.raises(ConfigError, match=r"refusing target 'example.com'.*found 93.184.216.34"):
        flood(("example.com", 9), 10, 10, 0.1)
    with pytest.raises(ConfigError, match="found 10.1.2.3"):
        flood(("mixed.test", 9), 10, 10, 0.1)


def test_unresolvable_name_is_refused(no_sockets: None) -> None:
    with pytest.raises(ConfigError, match="cannot resolve target host"):
        flood(("no-such-host.invalid", 9), 10, 10, 0.1)


def test_loopback_targets_are_accepted() -> None:
    assert loopback_target(("127.0.0.1", 9))[1] == ("127.0.0.1", 9)
    assert loopback_target(("127.3.2.1", 9))[1] == ("127.3.2.1", 9)
    assert loopback_target(("localhost", 9))[1][0] in ("127.0.0.1", "::1")
    assert loopback_target(("::1", 9))[1][0] == "::1"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(duration_s=3601), r"duration_s must be in \(0, 3600\]"),
        (dict(duration_s=0), "duration_s must be in"),
        (dict(rate_pps=200_001), r"rate_pps must be in \(0, 200000\]"),
        (dict(rate_pps=float("nan")), "rate_pps must be in"),
        (dict(size_bytes=0), "size_bytes must be an integer in 1-65507, got 0"),
        (dict(size_bytes=65508), "size_bytes must be an integer in 1-65507"),
        (dict(on_s=0.1), "give both on_s and off_s"),
        (dict(on_s=0.1, off_s=0), "off_s must be in"),
        (dict(target=("127.0.0.1", 0)), "port must be in 1-65535"),
        (dict(target="127.0.0.1:9"), r"target must be a \(host, port\) pair"),
    ],
)
def test_bounds(kwargs: dict, message: str, no_sockets: None) -> None:
    args = dict(target=("127.0.0.1", 9), rate_pps=10, size_bytes=10, duration_s=0.1) | kwargs
    with pytest.raises(ConfigError, match=message):
        flood(**args)


def test_paced_exactly_on_a_simulated_clock(receiver: _Receiver) -> None:
    clock, sleep = _sim()
    out = flood(("127.0.0.1", receiver.port), 1000, 100, 1.0, clock=clock, sleep=sleep)
    assert out == {"sent": 1000, "bytes": 100_000, "duration_s": 1.0, "rate_pps": 1000.0, "skipped": 0, "errors": 0}
    clock, sleep = _sim()
    odd = flood(("127.0.0.1", receiver.port), 3000, 10, 0.5, clock=clock, sleep=sleep)  # non-integer period
    assert odd["sent"] == 1500
    assert receiver.settle(2500) == 2500 and receiver.sizes == {100, 10}


def test_on_off_pattern(receiver: _Receiver) -> None:
    clock, sleep = _sim()
    out = flood(("127.0.0.1", receiver.port), 1000, 10, 1.0, on_s=0.1, off_s=0.15, clock=clock, sleep=sleep)
    # on in [0, 0.1), [0.25, 0.35), [0.5, 0.6), [0.75, 0.85): 4 x 100 slots
    assert out["sent"] == 400 and out["duration_s"] == 1.0
    assert receiver.settle(400) == 400


def test_no_catch_up_burst_after_a_late_wake(receiver: _Receiver) -> None:
    clock = SimClock(0)
    stalls = [0.050]  # the first sleep oversleeps by 50 ms

    def sleep(s: float) -> None:
        clock.advance(round((s + (stalls.pop() if stalls else 0.0)) * 1e9))

    out = flood(("127.0.0.1", receiver.port), 1000, 10, 1.0, clock=clock, sleep=sleep)
    # woken at 51 ms: slots 1-51 are due; 16 go out back to back, the 35 older ones are skipped
    assert out["skipped"] == 51 - MAX_CATCH_UP
    assert out["sent"] == 1000 - out["skipped"]


def test_real_time_flood_to_localhost(receiver: _Receiver) -> None:
    out = flood(("localhost", receiver.port), 2000, 64, 0.25)
    assert 0.24 <= out["duration_s"] <= 0.5
    assert 0.9 * 500 <= out["sent"] <= 500 and out["sent"] + out["skipped"] >= 490
    assert out["bytes"] == 64 * out["sent"] and out["errors"] == 0
    assert receiver.settle(int(out["sent"])) == out["sent"]
