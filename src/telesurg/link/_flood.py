"""``flood``: bounded UDP background traffic to a loopback address, for congestion tests.

It only ever sends to this machine (a target outside 127.0.0.0/8 and ::1 is
refused before any socket exists), for at most an hour, at no more than
200,000 datagrams per second.
"""

from __future__ import annotations

import ipaddress
import math
import socket
import time
from collections.abc import Callable
from numbers import Integral, Real
from typing import Any

from telesurg._clock import Clock, MonotonicClock
from telesurg.errors import ConfigError

__all__ = ["flood"]

MAX_DURATION_S = 3600.0
MAX_RATE_PPS = 200_000.0
MAX_SIZE_BYTES = 65507
MAX_CATCH_UP = 16
"""Most datagrams sent back to back to catch up after a late wake; older slots are skipped."""


def flood(target: tuple[str, int], rate_pps: float, size_bytes: int, duration_s: float, *, on_s: float | None = None,
          off_s: float | None = None, clock: Clock | None = None,
          sleep: Callable[[float], Any] | None = None) -> dict[str, float | int]:
    """Send ``size_bytes`` datagrams to a loopback ``target`` at ``rate_pps`` for ``duration_s``.

    Datagram ``k`` is due at ``k / rate_pps`` seconds after the start (an
    absolute schedule, so pacing errors do not accumulate); after a late wake
    at most 16 overdue datagrams go out back to back and older slots are
    skipped (counted), so there is no catch-up burst.  With ``on_s`` and
    ``off_s`` the source alternates: on for ``on_s`` (starting on), silent for
    ``off_s``, the slots of the silent periods not sent.

    Parameters
    ----------
    target : (host, port)
        Where to send: a loopback address (127.0.0.0/8, ::1) or a name that
        resolves only to loopback addresses (``localhost``); port 1-65535.
    rate_pps : float
        Datagrams per second while on, in (0, 200000].
    size_bytes : int
        UDP payload of each datagram, 1-65507 bytes (zeros).
    duration_s : float
        Total time, seconds, in (0, 3600].
    on_s, off_s : float, optional
        On/off pattern, seconds (> 0 each); give both or neither.
    clock : Clock, default MonotonicClock()
    sleep : callable, default :func:`time.sleep`
        Inject with ``clock`` to run on simulated time.

    Returns
    -------
    dict
        ``{"sent", "bytes", "duration_s", "rate_pps", "skipped", "errors"}``:
        datagrams sent, their payload bytes, the time taken, the achieved rate
        (sent / duration_s), slots skipped after late wakes and send errors
        (counted, never raised).

    Raises
    ------
    ConfigError
        If the target is not loopback (or does not resolve), or a bound is
        exceeded; nothing is sent then.
    """
    rate = _bounded("rate_pps", rate_pps, MAX_RATE_PPS)
    duration = _bounded("duration_s", duration_s, MAX_DURATION_S)
    if isinstance(size_bytes, bool) or not isinstance(size_bytes, Integral) or not 1 <= size_bytes <= MAX_SIZE_BYTES:
        raise ConfigError(f"flood: size_bytes must be an integer in 1-{MAX_SIZE_BYTES}, got {size_bytes!r}")
    if (on_s is None) != (off_s is None):
        raise ConfigError(f"flood: give both on_s and off_s or neither, got on_s={on_s!r}, off_s={off_s!r}")
    cycle_ns: tuple[int, int] | None = None
    if on_s is not None and off_s is not None:
        on = _bounded("on_s", on_s, MAX_DURATION_S)
        off = _bounded("off_s", off_s, MAX_DURATION_S)
        cycle_ns = (round(on * 1e9), round((on + off) * 1e9))
    family, address = loopback_target(target)
    clock = MonotonicClock() if clock is None else clock
    sleep = time.sleep if sleep is None else sleep

    payload = bytes(int(size_bytes))
    period_ns = 1e9 / rate
    sent = skipped = errors = 0
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        start = clock.now_ns()
        end = start + round(duration * 1e9)

        def slot_ns(k: int) -> int:
            """Integer due time of slot ``k`` (so a sleep to it always reaches it)."""
            return start + math.ceil(k * period_ns - 1e-3)

        k = 0  # next slot
        while True:
            now = clock.now_ns()
            if now >= end:
                break
            if cycle_ns is not None and (now - start) % cycle_ns[1] >= cycle_ns[0]:
                # a silent period: go to the first slot of the next on period
                resume = now + cycle_ns[1] - (now - start) % cycle_ns[1]
                if resume >= end:
                    break
                k = max(k, math.floor((resume - start) / period_ns) - 1)
                while slot_ns(k) < resume:
                    k += 1
                sleep((resume - now) / 1e9)
                continue
            overdue = math.floor((now - start) / period_ns) + 1 - k  # about how many slots are due
            if overdue > MAX_CATCH_UP:
                skipped += overdue - MAX_CATCH_UP
                k += overdue - MAX_CATCH_UP
            while (due := slot_ns(k)) <= now and due < end:
                try:
                    sock.sendto(payload, address)
                    sent += 1
                except OSError:  # e.g. ENOBUFS: count and go on
                    errors += 1
                k += 1
            next_ns = slot_ns(k)
            if next_ns >= end:
                break
            wait_ns = next_ns - clock.now_ns()
            if wait_ns > 0:
                sleep(wait_ns / 1e9)
        left_ns = end - clock.now_ns()
        if left_ns > 0:  # the source lasts its whole duration, silent after its last slot
            sleep(left_ns / 1e9)
        took = (clock.now_ns() - start) / 1e9
    return {"sent": sent, "bytes": sent * int(size_bytes), "duration_s": took,
            "rate_pps": sent / took if took > 0 else 0.0, "skipped": skipped, "errors": errors}


def loopback_target(target: object) -> tuple[int, tuple[Any, ...]]:
    """Resolve ``(host, port)`` and require every address to be loopback.

    Returns
    -------
    (family, sockaddr)
        Of the first resolved address.

    Raises
    ------
    ConfigError
        If the target is malformed, does not resolve, or any of its addresses
        is outside 127.0.0.0/8 and ::1.
    """
    if (not isinstance(target, tuple | list) or len(target) != 2 or not isinstance(target[0], str)
            or isinstance(target[1], bool) or not isinstance(target[1], Integral)):
        raise ConfigError(f"flood: target must be a (host, port) pair, got {target!r}")
    host, port = target[0], int(target[1])
    if not 1 <= port <= 65535:
        raise ConfigError(f"flood: target port must be in 1-65535, got {port}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(f"flood: cannot resolve target host {host!r}: {exc}") from exc
    usable = [info for info in infos if info[0] in (socket.AF_INET, socket.AF_INET6)]
    outside = sorted({str(info[4][0]) for info in usable if not _loopback(str(info[4][0]))})
    if not usable or outside:
        found = ", ".join(outside) if outside else "no IPv4/IPv6 address"
        raise ConfigError(
            f"flood: refusing target {host!r}: only loopback addresses (127.0.0.0/8, ::1) may be flooded, "
            f"found {found}"
        )
    return usable[0][0], usable[0][4]


def _loopback(addr: str) -> bool:
    try:
        ip = ipaddress.ip_address(addr.split("%")[0])
    except ValueError:
        return False
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        return ip.ipv4_mapped.is_loopback
    return ip.is_loopback


def _bounded(name: str, value: object, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ConfigError(f"flood: {name} must be a number in (0, {high:g}], got {value!r}")
    x = float(value)
    if not 0.0 < x <= high:  # NaN fails too
        raise ConfigError(f"flood: {name} must be in (0, {high:g}], got {value!r}")
    return x
