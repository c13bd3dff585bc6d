"""Fuzz the link's receive path: random and mutated datagrams through decode + authentication.

A master and a slave :class:`~telesurg.link.Endpoint` hold a real session on
an in-memory network.  Genuine datagrams of every type (``HELLO``,
``WELCOME``, ``COMMAND``, ``STATE``, ``HEARTBEAT``, ``ESTOP``, ``BYE``) are
recorded, delivered once (so that an unchanged copy can only be a replay), and
then the receivers are fed:

* random byte strings of random length (0–300 bytes);
* truncations and extensions of genuine datagrams;
* 1–8 random bit flips; random bytes overwritten;
* every header field overwritten, one at a time, with a random or boundary
  value (magic, version, type, flags, length, session id, sequence number —
  including the next one and a far-leading one —, send time, echo fields,
  receiver report);
* the body of one type under the header of another.

It checks that no exception escapes :meth:`Endpoint.poll` and that not one
fuzzed datagram is accepted, and prints the count, the wall time and the drop
reasons.

Run: ``python benchmarks/fuzz_link.py [--count 1000000] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import json
import random
import struct
import time
from collections import deque
from typing import Any

from telesurg._clock import SimClock
from telesurg.link import Button, Command, Endpoint, MsgType, Reasoned, State

PSK = bytes(range(32))
M_ADDR, S_ADDR = ("127.0.0.1", 5001), ("127.0.0.1", 5002)

#: Header fields as (offset, struct format) for the field-overwrite mutation.
HEADER_FIELDS = [(0, "!2s"), (2, "!B"), (3, "!B"), (4, "!H"), (6, "!H"), (8, "!Q"), (16, "!Q"), (24, "!Q"),
                 (32, "!Q"), (40, "!I"), (44, "!I"), (48, "!I"), (52, "!I")]


class _Sock:
    """A minimal in-memory datagram socket (the harness feeds its inbox directly)."""

    def __init__(self, addr: tuple[str, int], net: dict[tuple[str, int], deque]) -> None:
        self.addr, self.net = addr, net
        net[addr] = deque()
        self.sent: list[bytes] = []

    def sendto(self, data: bytes, addr: Any) -> int:
        self.sent.append(bytes(data))
        self.net[tuple(addr)].append((bytes(data), self.addr))
        return len(data)

    def recvfrom(self, bufsize: int) -> tuple[bytes, Any]:
        box = self.net[self.addr]
        if not box:
            raise BlockingIOError
        data, src = box.popleft()
        return data[:bufsize], src

    def close(self) -> None:
        pass


def _session() -> tuple[Endpoint, Endpoint, dict, SimClock, dict[str, list[bytes]]]:
    net: dict[tuple[str, int], deque] = {}
    clock = SimClock(10**12)
    ms, ss = _Sock(M_ADDR, net), _Sock(S_ADDR, net)
    slave = Endpoint(ss, role="slave", psk=PSK, clock=clock, handshakes_per_s=1e9)
    # no re-handshake during the run: every HELLO the slave sees after this is a fuzzed one
    master = Endpoint(ms, role="master", psk=PSK, peer=S_ADDR, clock=clock, session_timeout_s=1e6)
    master.poll()
    slave.poll()
    master.poll()
    genuine: dict[str, list[bytes]] = {"to_slave": [ms.sent[0]], "to_master": [ss.sent[0]]}
    cmd = Command(1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0, 0.5, int(Button.ENABLE))
    st = State(0.1, 0.2, 5.0, 0.0, 0.0, 0.01, 0.5, -0.25, 12.0, 0.3, 1, 1)
    for _ in range(8):
        clock.advance(1_000_000)
        master.send(MsgType.COMMAND, cmd)
        master.send(MsgType.HEARTBEAT)
        slave.poll()
        slave.send(MsgType.STATE, st)
        slave.send(MsgType.HEARTBEAT)
        master.poll()
    master.send(MsgType.ESTOP, Reasoned(1), paced=False)
    master.send(MsgType.BYE, Reasoned(2), paced=False)
    slave.poll()
    slave.send(MsgType.ESTOP, Reasoned(3), paced=False)
    slave.send(MsgType.BYE, Reasoned(4), paced=False)
    master.poll()
    genuine["to_slave"] += ms.sent[1:]
    genuine["to_master"] += ss.sent[1:]
    return master, slave, net, clock, genuine


def _mutate(d: bytes, rng: random.Random, pool: list[bytes], next_seq: int) -> bytes:
    kind = rng.randrange(8)
    if kind == 0:
        return rng.randbytes(rng.randrange(301))
    if kind == 1:
        return d[: rng.randrange(len(d))]
    if kind == 2:
        return d + rng.randbytes(rng.randrange(1, 64))
    b = bytearray(d)
    if kind == 3:
        for _ in range(rng.randrange(1, 9)):
            bit = rng.randrange(8 * len(b))
            b[bit // 8] ^= 1 << (bit % 8)
    elif kind == 4:
        for _ in range(rng.randrange(1, 5)):
            b[rng.randrange(len(b))] = rng.randrange(256)
    elif kind in (5, 6):
        off, fmt = HEADER_FIELDS[rng.randrange(len(HEADER_FIELDS))]
        size = struct.calcsize(fmt)
        if fmt == "!2s":
            b[off : off + 2] = rng.randbytes(2)
        else:
            top = (1 << (8 * size)) - 1
            choices = [0, 1, top, rng.randrange(top + 1)]
            if off == 16:
                choices += [next_seq, next_seq + 1, 10**15]
            b[off : off + size] = struct.pack(fmt, rng.choice(choices))
    else:
        other = rng.choice(pool)
        b = bytearray(d[:56] + other[56:])
    return bytes(b)


def run(count: int = 1_000_000, seed: int = 0) -> dict[str, Any]:
    """Feed ``count`` fuzzed datagrams (half to each end); return counts and timing.

    Raises
    ------
    AssertionError
        If any fuzzed datagram is accepted (an exception escaping ``poll``
        propagates as itself).
    """
    rng = random.Random(seed)
    master, slave, net, clock, genuine = _session()
    pool = genuine["to_slave"] + genuine["to_master"]
    base = {"slave": slave.stats()["accepted"], "master": master.stats()["accepted"]}
    hello_base = slave.stats()["accepted_by_type"]["hello"]
    t0 = time.perf_counter()
    batch = 256
    done = 0
    srcs = [M_ADDR, S_ADDR, ("127.0.0.1", 9999)]
    while done < count:
        n = min(batch, count - done)
        for _ in range(n):
            to_slave = rng.random() < 0.5
            d = rng.choice(genuine["to_slave"] if to_slave else genuine["to_master"])
            ep = slave if to_slave else master
            fuzzed = _mutate(d, rng, pool, ep._session.window.highest + 1 if ep._session else 1)
            src = rng.choice(srcs) if rng.random() < 0.2 else (M_ADDR if to_slave else S_ADDR)
            net[S_ADDR if to_slave else M_ADDR].append((fuzzed, src))
        clock.advance(1_000_000)
        got = slave.poll() + master.poll()
        if got:
            raise AssertionError(f"{len(got)} fuzzed datagrams accepted: {got[:3]}")
        done += n
    wall = time.perf_counter() - t0
    s, m = slave.stats(), master.stats()
    accepted = s["accepted"] - base["slave"] + m["accepted"] - base["master"]
    hellos = s["accepted_by_type"]["hello"] - hello_base
    if accepted or hellos:
        raise AssertionError(f"accepted {accepted} fuzzed data packets and {hellos} HELLOs")
    reasons: dict[str, int] = {}
    for st in (s, m):
        for k, v in st["dropped_by_reason"].items():
            reasons[k] = reasons.get(k, 0) + v
    return {"count": count, "accepted": accepted, "wall_s": wall, "us_per_datagram": wall / count * 1e6,
            "dropped_by_reason": reasons, "seed": seed}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    print(json.dumps(run(a.count, a.seed), indent=1))


if __name__ == "__main__":
    main()
