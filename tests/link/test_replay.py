"""Anti-replay window (RFC 6479): new accepted once, duplicates and too-old rejected."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from telesurg.errors import ConfigError
from telesurg.link._replay import ReplayWindow


def test_in_order_then_duplicates() -> None:
    w = ReplayWindow(128)
    for s in range(1, 1000):
        assert w.check(s)
        w.update(s)
        assert not w.check(s)
    assert w.highest == 999
    assert not w.check(0) and not w.check(-5)


def test_reordered_within_window_accepted_once() -> None:
    w = ReplayWindow(1024)
    for s in (10, 5, 9, 1000, 7, 6):
        assert w.check(s)
        w.update(s)
    for s in (10, 5, 9, 1000, 7, 6):
        assert not w.check(s)
    assert w.check(8)


def test_too_old_rejected() -> None:
    w = ReplayWindow(64)
    w.update(1000)
    assert not w.check(1000 - 64)
    assert w.check(1000 - 63)


def test_big_jump_clears_ring() -> None:
    w = ReplayWindow(128)
    for s in range(1, 200):
        w.update(s)
    w.update(10_000)
    # everything between 10_000 - 128 and 10_000 was never seen
    assert all(w.check(s) for s in range(10_000 - 127, 10_000))


@given(st.lists(st.integers(1, 3000), max_size=400), st.sampled_from([64, 128, 1024]))
def test_matches_a_set_model(seqs: list[int], size: int) -> None:
    """Against the obvious model: accepted iff never accepted and within the guaranteed window."""
    w = ReplayWindow(size)
    seen: set[int] = set()
    top = 0
    for s in seqs:
        expected = s not in seen and s > top - size
        assert w.check(s) == expected, (s, top)
        if expected:
            w.update(s)
            seen.add(s)
            top = max(top, s)


@pytest.mark.parametrize("bad", [0, 63, 100, -64, 64.0])
def test_bad_window(bad: object) -> None:
    with pytest.raises(ConfigError, match="multiple of 64"):
        ReplayWindow(bad)  # type: ignore[arg-type]


def test_random_walk_never_accepts_twice() -> None:
    rng = np.random.default_rng(6479)
    w = ReplayWindow(256)
    accepted: set[int] = set()
    for s in (np.cumsum(rng.integers(-50, 60, size=20_000)) + 100).tolist():
        if w.check(s):
            assert s not in accepted
            accepted.add(s)
            w.update(s)
