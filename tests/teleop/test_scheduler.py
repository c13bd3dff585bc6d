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


@pytest.mark.slow
def test_wall_clock_loose_bounds() -> None:
    """2 s on the wall clock: loose bounds only, one retry (a shared 2-core VM stalls at random)."""
    for _attempt in range(2):
        s = Scheduler(1e-3)
        for _ in range(2000):
            s.wait()
        st = s.stats()
        if st["rate_hz"] >= 950 and st["lateness_us"]["p99"] < 500:
            return
    pytest.fail(f"two attempts below the loose bounds (>= 950 Hz, p99 < 500 us): last {st}")
