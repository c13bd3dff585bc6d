"""Clocks for real-time code: monotonic wall time, or a simulated clock for tests.

Real-time code (the link's endpoints, the netem proxy, the 1 kHz loops) takes a
clock object instead of calling :func:`time.monotonic_ns` itself, so the same
code runs on wall time in the runtime and on a simulated clock in tests.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

__all__ = ["Clock", "MonotonicClock", "SimClock"]


@runtime_checkable
class Clock(Protocol):
    """A monotonic clock in integer nanoseconds."""

    def now_ns(self) -> int:
        """Current time, ns (monotonic, arbitrary origin)."""
        ...


class MonotonicClock:
    """``CLOCK_MONOTONIC`` through :func:`time.monotonic_ns`."""

    __slots__ = ()

    def now_ns(self) -> int:
        return time.monotonic_ns()


class SimClock:
    """A clock that moves only when told to (tests, offline simulation).

    Parameters
    ----------
    start_ns : int, default 0
        Initial time, ns.
    """

    __slots__ = ("_t",)

    def __init__(self, start_ns: int = 0) -> None:
        self._t = int(start_ns)

    def now_ns(self) -> int:
        return self._t

    def advance(self, dt_ns: int) -> int:
        """Move forward by ``dt_ns`` (>= 0) and return the new time."""
        if dt_ns < 0:
            raise ValueError(f"a clock cannot go backwards: dt_ns={dt_ns}")
        self._t += int(dt_ns)
        return self._t

    def set(self, t_ns: int) -> None:
        """Jump to ``t_ns`` (not earlier than now)."""
        if t_ns < self._t:
            raise ValueError(f"a clock cannot go backwards: {t_ns} < {self._t}")
        self._t = int(t_ns)
