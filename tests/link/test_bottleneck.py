"""``Bottleneck``: drop-tail FIFO at a stated capacity, exact in virtual time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from telesurg.errors import ConfigError
from telesurg.link._bottleneck import Bottleneck

# 1024 B/s and 128-byte wire datagrams (100 + 28) keep every time a binary fraction: exact floats
C = 1024.0


def test_back_to_back_arrivals_serialise_one_after_the_other() -> None:
    link = Bottleneck(C, queue_bytes=10_000)
    assert [link.offer(0.0, 100) for _ in range(4)] == [0.125, 0.25, 0.375, 0.5]
    assert link.queued_bytes(0.0) == 4 * 128
    assert link.queued_bytes(0.125) == 3 * 128  # a datagram that has left is no longer queued
    assert link.queued_bytes(0.3) == 2 * 128
    assert link.queued_bytes(0.5) == 0
    assert (link.offered, link.passed, link.dropped) == (4, 4, 0)
    assert link.delay_sum_s == 0.125 + 0.25 + 0.375 + 0.5 and link.max_delay_s == 0.5
    assert link.max_queued_bytes == 512


def test_an_idle_link_sends_at_once_and_a_busy_one_after_the_queue() -> None:
    link = Bottleneck(C, queue_bytes=10_000)
    assert link.offer(1.0, 100) == 1.125
    assert link.offer(2.0, 228) == 2.25  # 256 wire bytes, idle link
    assert link.offer(2.0625, 100) == 2.375  # waits for the previous one, then 0.125 s
    assert link.queued_bytes(2.0625) == 256 + 128


def test_drop_tail_when_the_queue_would_overflow() -> None:
    link = Bottleneck(C, queue_bytes=3 * 128)
    out = [link.offer(0.0, 100) for _ in range(5)]
    assert out == [0.125, 0.25, 0.375, None, None]
    assert (link.dropped, link.dropped_bytes, link.passed) == (2, 256, 3)
    assert link.offer(0.125, 100) == 0.5  # one left, one place free
    assert link.offer(0.125, 100) is None
    assert link.queued_bytes(0.125) == 3 * 128
    # a datagram bigger than the room left is dropped even if a smaller one would fit
    assert link.offer(0.25, 200) is None and link.offer(0.25, 100) == 0.625


def test_overhead_is_counted_on_the_wire() -> None:
    link = Bottleneck(C, queue_bytes=10_000, overhead_bytes=0)
    assert link.offer(0.0, 128) == 0.125
    assert Bottleneck(C, 10_000, overhead_bytes=156).offer(0.0, 100) == 0.25
    assert Bottleneck(C, 10_000).offer(0.0, 0) == 28 / C


@pytest.mark.parametrize("capacity", [None, math.inf])
def test_infinite_capacity_is_a_pass_through(capacity: float | None) -> None:
    link = Bottleneck(capacity, queue_bytes=1)
    assert [link.offer(t, 60_000) for t in (0.0, 0.0, 0.5)] == [0.0, 0.0, 0.5]
    assert link.queued_bytes(0.5) == 0 and link.dropped == 0 and link.passed == 3
    assert link.counts()["capacity_Bps"] is None


def test_invariants_under_a_random_overload() -> None:
    """FIFO order, queue never over its limit, delay <= queue/capacity, throughput <= capacity."""
    rng = np.random.default_rng(0)
    capacity, queue = 50_000.0, 4000
    link = Bottleneck(capacity, queue)
    arrivals = np.cumsum(rng.exponential(1 / 1000, size=5000))  # about 130 kB/s offered
    sizes = rng.integers(0, 1400, size=5000)
    last, sent_bytes = -math.inf, 0
    for t, m in zip(arrivals.tolist(), sizes.tolist(), strict=True):
        departure = link.offer(t, m)
        assert link.queued_bytes(t) <= queue
        if departure is None:
            continue
        assert departure >= last and departure >= t
        assert departure - t <= queue / capacity + 1e-12
        last, sent_bytes = departure, sent_bytes + m + 28
    assert link.dropped > 0 and link.max_queued_bytes <= queue
    assert sent_bytes / (last - arrivals[0]) <= capacity * (1 + 1e-9)
    assert sent_bytes / (last - arrivals[0]) > 0.95 * capacity  # and it is kept busy
    counts = link.counts()
    assert counts["offered"] == 5000 and counts["dropped"] == 5000 - link.passed
    mean_ms, max_ms = counts["mean_delay_ms"], counts["max_delay_ms"]
    assert isinstance(mean_ms, float) and isinstance(max_ms, float)
    assert 0 < mean_ms <= max_ms <= 1e3 * queue / capacity + 1e-9


def test_time_must_not_go_backwards() -> None:
    link = Bottleneck(C, 1000)
    link.offer(1.0, 10)
    with pytest.raises(ConfigError, match="arrival_s must not decrease"):
        link.offer(0.5, 10)
    with pytest.raises(ConfigError, match="at_s must not decrease"):
        link.queued_bytes(0.5)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(capacity_Bps=0.0, queue_bytes=100), "capacity_Bps must be > 0"),
        (dict(capacity_Bps=-5, queue_bytes=100), "capacity_Bps must be > 0"),
        (dict(capacity_Bps=math.nan, queue_bytes=100), "capacity_Bps must be > 0"),
        (dict(capacity_Bps="fast", queue_bytes=100), "capacity_Bps must be a number"),
        (dict(capacity_Bps=1e6, queue_bytes=0), "queue_bytes must be >= 1, got 0"),
        (dict(capacity_Bps=1e6, queue_bytes=10.5), "queue_bytes must be an integer"),
        (dict(capacity_Bps=1e6, queue_bytes=100, overhead_bytes=-1), "overhead_bytes must be >= 0"),
    ],
)
def test_bad_parameters_say_what_was_expected(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        Bottleneck(**kwargs)
