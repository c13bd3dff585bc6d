"""A 1 kHz tick scheduler on the monotonic clock: sleep, then spin the last stretch.

Deadlines lie on the absolute grid ``t0 + k * period`` so that drift cannot
accumulate.  Each tick sleeps until ``spin`` before its deadline (``time.sleep``
overshoots) and spins the rest.  A tick that wakes a whole period or more late
skips the slots it missed — counted, never run as a catch-up burst — and
rejoins the grid (measurements: ``docs/teleop.md``, Timing).  The clock and
the sleep are injected, so the skip policy and the statistics are tested on a
simulated clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from telesurg._clock import Clock, MonotonicClock
from telesurg.errors import ConfigError

__all__ = ["Scheduler", "Tick"]

#: Lateness above which a tick counts as an overrun, ns.
OVERRUN_NS = 1_000_000


class Tick(NamedTuple):
    """One tick of the scheduler."""

    slot: int
    """Slot on the grid (``deadline = t0 + slot * period``); skipped slots are not returned."""
    deadline_ns: int
    lateness_ns: int
    """Wake time minus deadline, ns (>= 0 up to the clock's resolution)."""
    skipped: int
    """Slots skipped just before this one."""


class Scheduler:
    """Ticks on an absolute grid with sleep-then-spin waiting.

    Parameters
    ----------
    period_s : float, default 1e-3
    spin_s : float, default 2e-4
        Spin this long before each deadline (after sleeping); 0 sleeps only.
    clock : Clock, default MonotonicClock()
    sleep : callable, default :func:`time.sleep`
        ``sleep(seconds)``; a simulated clock's advance in tests.
    history : int, default 600_000
        Lateness samples kept for the percentiles (10 minutes at 1 kHz).
    """

    def __init__(self, period_s: float = 1e-3, *, spin_s: float = 2e-4, clock: Clock | None = None,
                 sleep: Callable[[float], Any] = time.sleep, history: int = 600_000) -> None:
        if not period_s > 0:
            raise ConfigError(f"period_s must be > 0, found {period_s!r}")
        if not 0 <= spin_s < period_s:
            raise ConfigError(f"spin_s must be in [0, period_s), found {spin_s!r}")
        self.period_ns = int(round(period_s * 1e9))
        self.spin_ns = int(round(spin_s * 1e9))
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self._sleep = sleep
        self._late = np.zeros(int(history), dtype=np.int64)
        self._n = 0
        self._t0: int | None = None
        self._k = -1
        self.skipped = 0
        self.overruns = 0

    def start(self, t0_ns: int | None = None) -> int:
        """Start a new grid at ``t0_ns`` (default: now) and new statistics; return the origin (the first tick)."""
        t0 = self._t0 = self.clock.now_ns() if t0_ns is None else int(t0_ns)
        self._k = -1
        self._n = 0
        self.skipped = 0
        self.overruns = 0
        return t0

    def wait(self) -> Tick:
        """Wait for the next slot's deadline and return the tick."""
        t0 = self._t0 if self._t0 is not None else self.start()
        period = self.period_ns
        k = self._k + 1
        deadline = t0 + k * period
        now = self.clock.now_ns()
        skipped = 0
        if now - deadline >= period:  # woke a whole period (or more) late: skip, never burst
            skipped = (now - deadline) // period
            k += skipped
            deadline += skipped * period
            self.skipped += skipped
        else:
            remaining = deadline - now - self.spin_ns
            if remaining > 0:
                self._sleep(remaining * 1e-9)
            now = self.clock.now_ns()
            while now < deadline:
                now = self.clock.now_ns()
        self._k = k
        late = now - deadline
        if late > OVERRUN_NS:
            self.overruns += 1
        self._late[self._n % self._late.size] = late
        self._n += 1
        return Tick(k, deadline, late, skipped)

    @property
    def next_deadline_ns(self) -> int | None:
        """Deadline of the next slot on the grid (None before :meth:`start`)."""
        return None if self._t0 is None else self._t0 + (self._k + 1) * self.period_ns

    @property
    def ticks(self) -> int:
        """Ticks run so far."""
        return self._n

    def recent(self, n: int = 1000) -> dict[str, Any]:
        """Cheap live statistics (for a log or a view once a second): ticks, overruns, skipped so far and the
        lateness p50/p99/max (µs) of the last ``n`` ticks."""
        m = min(self._n, self._late.size, max(1, int(n)))
        late: dict[str, float | None] = {"p50": None, "p99": None, "max": None}
        if self._n:
            i = self._n % self._late.size
            w = self._late[max(0, i - m) : i] if i >= m else np.concatenate((self._late[i - m :], self._late[:i]))
            p50, p99 = np.percentile(w, (50, 99)) * 1e-3
            late = {"p50": float(p50), "p99": float(p99), "max": float(w.max()) * 1e-3}
        return {"ticks": self._n, "overruns": self.overruns, "skipped": self.skipped, "lateness_us": late}

    def stats(self) -> dict[str, Any]:
        """Rate (ticks run / elapsed grid time), lateness p50/p99/max (µs), overruns, skipped slots."""
        n = min(self._n, self._late.size)
        late = self._late[:n] * 1e-3
        span_slots = self._k + 1
        rate = self._n / (span_slots * self.period_ns * 1e-9) if span_slots > 0 else 0.0
        return {
            "ticks": self._n,
            "rate_hz": rate,
            "lateness_us": {
                "p50": float(np.percentile(late, 50)) if n else None,
                "p99": float(np.percentile(late, 99)) if n else None,
                "max": float(late.max()) if n else None,
            },
            "overruns": self.overruns,
            "skipped": self.skipped,
        }
