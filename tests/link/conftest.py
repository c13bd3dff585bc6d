"""An in-memory datagram network for the link's logic tests (no sockets, no wall clock)."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

import pytest

Address = tuple[str, int]
Tap = Callable[[bytes, Address, Address], list[bytes]]


class FakeNet:
    """Datagrams are delivered at once, in order; ``tap`` may drop, alter or copy them."""

    def __init__(self) -> None:
        self.inboxes: dict[Address, deque[tuple[bytes, Address]]] = {}
        self.tap: Tap | None = None
        self.log: list[tuple[bytes, Address, Address]] = []

    def socket(self, addr: Address) -> FakeSocket:
        self.inboxes[addr] = deque()
        return FakeSocket(self, addr)

    def deliver(self, data: bytes, src: Address, dst: Address) -> None:
        self.log.append((data, src, dst))
        out = [data] if self.tap is None else self.tap(data, src, dst)
        box = self.inboxes.get(dst)
        if box is not None:
            box.extend((d, src) for d in out)


class FakeSocket:
    def __init__(self, net: FakeNet, addr: Address) -> None:
        self.net, self.addr, self.closed = net, addr, False

    def sendto(self, data: bytes, addr: Any) -> int:
        self.net.deliver(bytes(data), self.addr, tuple(addr))
        return len(data)

    def recvfrom(self, bufsize: int) -> tuple[bytes, Address]:
        box = self.net.inboxes[self.addr]
        if not box:
            raise BlockingIOError
        data, src = box.popleft()
        return data[:bufsize], src

    def getsockname(self) -> Address:
        return self.addr

    def close(self) -> None:
        self.closed = True


@pytest.fixture
def net() -> FakeNet:
    return FakeNet()
