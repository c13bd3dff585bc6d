"""Cost per packet of the link's wire format, next to a bare ``struct`` of the same payload.

Measured in one run, per call (``perf_counter_ns`` around each call, 200,000
calls after a warm-up), median and p99 in µs:

* baseline: ``struct.pack`` / ``struct.unpack`` of the ``COMMAND`` payload
  alone (8 float32 + u32, 36 bytes) — what an unauthenticated UDP teleop
  (Raven II's ITP, sawSocketStreamer) pays;
* encode + seal: body and 56-byte header packed, ChaCha20-Poly1305 sealed
  (:meth:`SessionCipher.seal`);
* open + decode: header checked, anti-replay window, tag verified, body
  decoded and every field validated;
* the whole :meth:`Endpoint.send` and :meth:`Endpoint.poll` of one packet on an
  in-memory socket (pacing off), i.e. what a 1 kHz tick pays per direction.

Ratios are against the bare ``struct`` baseline; the target is seal + open
<= 15 µs median, so a 1 kHz loop spends <= 3 % of its period on the wire format.

Run: ``python benchmarks/bench_link.py [--calls 200000]``.
"""

from __future__ import annotations

import argparse
import json
import struct
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from telesurg._clock import SimClock
from telesurg.link import Button, Command, Endpoint, MsgType
from telesurg.link._crypto import Initiator, Responder
from telesurg.link._wire import decode_body, encode_body, unpack_header

PSK = bytes(range(32))
CMD = Command(1.5, -2.25, 31.0, 0.9238795, 0.0, 0.3826834, 0.0, 0.25, int(Button.ENABLE))


def _time(fn: Callable[[], object], calls: int) -> np.ndarray:
    for _ in range(min(10_000, calls)):
        fn()
    out = np.empty(calls, dtype=np.int64)
    clock = time.perf_counter_ns
    for i in range(calls):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out


def _summary(ns: np.ndarray) -> dict[str, float]:
    return {"median_us": float(np.median(ns)) / 1e3, "p99_us": float(np.percentile(ns, 99)) / 1e3}


class _Sock:
    def __init__(self) -> None:
        self.box: deque[tuple[bytes, Any]] = deque()
        self.peer: _Sock | None = None

    def sendto(self, data: bytes, addr: Any) -> int:
        assert self.peer is not None
        self.peer.box.append((data, ("127.0.0.1", 1)))
        return len(data)

    def recvfrom(self, n: int) -> tuple[bytes, Any]:
        if not self.box:
            raise BlockingIOError
        return self.box.popleft()

    def close(self) -> None:
        pass


def run(calls: int = 200_000) -> dict[str, Any]:
    bare = struct.Struct("!8fI")
    payload = bare.pack(*CMD)
    ini, res = Initiator(PSK), Responder(PSK, max_per_s=1e9)
    hello = ini.hello(1)
    welcome, s_sess = res.on_hello(hello, unpack_header(hello), ("127.0.0.1", 1), 1)
    m_sess = ini.on_welcome(welcome, unpack_header(welcome), ("127.0.0.1", 2), window=1024)
    def seal() -> bytes:
        return m_sess.seal(MsgType.COMMAND, 3, encode_body(MsgType.COMMAND, CMD), 123, 45, 6, 7, 8, 9)

    # one sealed datagram per open call (each sequence number is accepted once)
    sealed = [seal() for _ in range(calls + 10_000)]
    it = iter(sealed)

    def open_() -> object:
        d = next(it)
        h = unpack_header(d)
        plain, _ = s_sess.open(d, h)
        return decode_body(h.type, plain)

    results = {
        "struct_pack": _summary(_time(lambda: bare.pack(*CMD), calls)),
        "struct_unpack": _summary(_time(lambda: bare.unpack(payload), calls)),
        "encode_seal": _summary(_time(seal, calls)),
        "open_decode": _summary(_time(open_, calls)),
    }

    clock = SimClock()
    a, b = _Sock(), _Sock()
    a.peer, b.peer = b, a
    slave = Endpoint(b, role="slave", psk=PSK, clock=clock)
    master = Endpoint(a, role="master", psk=PSK, peer=("127.0.0.1", 1), clock=clock)
    master.poll()  # HELLO
    slave.poll()  # WELCOME
    master.poll()
    if not master.established:
        raise RuntimeError("the benchmark's in-memory handshake did not complete")
    results["endpoint_send"] = _summary(_time(lambda: master.send(MsgType.COMMAND, CMD), calls))
    b.box.clear()

    def send_poll() -> object:
        master.send(MsgType.COMMAND, CMD)
        return slave.poll()

    t_sp = _time(send_poll, calls)
    results["endpoint_send_poll"] = _summary(t_sp)
    base_pack = results["struct_pack"]["median_us"]
    base_unpack = results["struct_unpack"]["median_us"]
    results["ratios"] = {
        "encode_seal_vs_struct_pack": results["encode_seal"]["median_us"] / base_pack,
        "open_decode_vs_struct_unpack": results["open_decode"]["median_us"] / base_unpack,
    }
    seal_open = results["encode_seal"]["median_us"] + results["open_decode"]["median_us"]
    results["seal_plus_open_median_us"] = seal_open
    results["share_of_1kHz_period"] = seal_open / 1000.0
    results["accepted_in_send_poll"] = slave.stats()["accepted"]
    if results["accepted_in_send_poll"] < calls:
        raise RuntimeError("send + poll did not deliver every packet")
    return results


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=200_000)
    r = run(p.parse_args().calls)
    print(json.dumps(r, indent=1))
    print(f"seal + open median {r['seal_plus_open_median_us']:.2f} us "
          f"({100 * r['share_of_1kHz_period']:.2f} % of a 1 kHz period; target <= 15 us, <= 3 %)")


if __name__ == "__main__":
    main()
