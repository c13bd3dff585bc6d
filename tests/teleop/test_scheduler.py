"""The tick scheduler on a simulated clock: grid, skip policy, statistics."""

from __future__ import annotations

import pytest

from telesurg._clock import SimClock
from telesurg.errors import ConfigError
from telesurg.teleop import Scheduler

MS = 1_000_000


class SpinClock(SimClock):
    """A simulated clock that moves 1 us at every read (so a spin loop ends)."""

    def now_ns(self) -> int:
        return self.advance(1_000)


def sim(jitter_ns: int = 0) -> tuple[SimClock, Scheduler]:
    clock = SpinClock()

    def sleep(s: float) -> None:
        clock.advance(int(round(s * 1e9)) + jitter_ns)

    return clock, Scheduler(1e-3, spin_s=2e-4, clock=clock, sleep=sleep)


def test_on_the_grid_and_no_drift() -> None:
    clock, s = sim()
    s.start(0)
    for k in range(1000):
        t = s.wait()
        assert t.slot == k and t.deadline_ns == k * MS and t.skipped == 0
        assert 0 <= t.lateness_ns <= 2_000
        clock.advance(300_000)  # the tick's work
    st = s.stats()
    assert st["rate_hz"] == pytest.approx(1000.0)
    assert st["overruns"] == 0 and st["skipped"] == 0


def test_sleep_overshoot_within_the_spin_is_absorbed() -> None:
    clock, s = sim(jitter_ns=150_000)  # sleep overshoots by 150 us < 200 us of spin
    s.start(0)
    for _ in range(100):
        assert 0 <= s.wait().lateness_ns <= 2_000


def test_a_stall_skips_slots_and_never_bursts() -> None:
    clock, s = sim()
    s.start(0)
    s.wait()
    clock.advance(int(5.5 * MS))  # a 5.5 ms stall inside tick 0
    t = s.wait()
    assert t.skipped == 4 and t.slot == 5 and 0 <= t.lateness_ns - MS // 2 <= 5_000
    nxt = s.wait()
    assert nxt.slot == 6 and nxt.deadline_ns == 6 * MS and 0 <= nxt.lateness_ns <= 2_000
    st = s.stats()
    assert st["skipped"] == 4 and st["ticks"] == 3
    assert st["rate_hz"] == pytest.approx(3 / 7e-3)


def test_late_but_within_a_period_is_an_overrun_only_past_1ms() -> None:
    clock, s = sim()
    s.start(0)
    s.wait()
    clock.advance(int(1.9 * MS))
    t = s.wait()  # tick 1's deadline was 1 ms: woke 0.9 ms late, not skipped
    assert t.skipped == 0 and 0 <= t.lateness_ns - 900_000 <= 5_000
    assert s.overruns == 0


@pytest.mark.parametrize(("period", "spin"), [(0, 0), (1e-3, 1e-3), (1e-3, -1e-6)])
def test_bad_parameters(period: float, spin: float) -> None:
    with pytest.raises(ConfigError):
        Scheduler(period, spin_s=spin)


_LOOP = """
import gc, json, time
import numpy as np
from telesurg.teleop import Scheduler
gc.collect(); gc.freeze()  # as the runtime does after start-up
over = []
for _ in range(300):  # the platform's own jitter: how late a 0.6 ms sleep wakes
    t = time.perf_counter_ns(); time.sleep(6e-4); over.append(time.perf_counter_ns() - t - 600_000)
s = Scheduler(1e-3)
for _ in range(2000):
    s.wait()
st = s.stats()
st["sleep_overshoot_p99_us"] = float(np.percentile(over, 99)) / 1e3
print(json.dumps(st))
"""


@pytest.mark.slow
def test_wall_clock_loose_bounds() -> None:
    """2 s on the wall clock in a fresh process (as the runtime runs), loose bounds only, two retries.

    Rate >= 950 Hz; p99 lateness < 0.5 ms, or, on a VM whose own sleeps already wake later than that
    (p99 overshoot of a 0.6 ms sleep measured in the same process), no worse than that platform jitter:
    the scheduler's spin must absorb the sleep's overshoot, not add to it.
    """
    import json
    import subprocess
    import sys

    st: dict = {}
    for _attempt in range(3):
        out = subprocess.run([sys.executable, "-c", _LOOP], capture_output=True, text=True, timeout=60, check=True)
        st = json.loads(out.stdout)
        bound_us = max(500.0, st["sleep_overshoot_p99_us"])
        if st["rate_hz"] >= 950 and st["lateness_us"]["p99"] < bound_us:
            return
    pytest.fail(f"three attempts below the loose bounds (>= 950 Hz, p99 < {bound_us:.0f} us): last {st}")
