"""``ImpairmentProxy.process_bytes``: the offline model's decisions on opaque datagrams."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.channel import (
    BernoulliLoss,
    ChannelConfig,
    Corruption,
    Delay,
    GilbertElliottLoss,
    ImpairmentProxy,
    Outage,
    impair,
)
from telesurg.errors import ConfigError

FULL = ChannelConfig(
    loss=GilbertElliottLoss(p=0.05, r=0.2, k=0.95, h=0.1),
    outages=(Outage(1.0, 0.3),),
    corruption=Corruption(0.12, "bitflip"),
    delay=Delay(0.02, "normal", 0.003, reorder_p=0.05, duplicate_p=0.05),
)


def _datagrams(n: int, seed: int) -> list[bytes]:
    """Datagrams of 100-120 bytes (the link's sizes), random content."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(100, 121, size=n)
    return [rng.bytes(int(m)) for m in lengths]


def _bits_differing(a: bytes, b: bytes) -> int:
    assert len(a) == len(b)
    x = np.frombuffer(a, np.uint8) ^ np.frombuffer(b, np.uint8)
    return int(np.unpackbits(x).sum())


@pytest.mark.parametrize(
    ("config", "seed"),
    [
        (FULL, 3),
        (ChannelConfig(loss=BernoulliLoss(0.1), corruption=Corruption(0.3, "bitflip")), 4),
        (ChannelConfig(loss=GilbertElliottLoss.from_loss_and_burst(0.1, burst_ms=20),
                       delay=Delay(0.005, "pareto", 0.002, duplicate_p=0.1)), 5),
    ],
)
def test_bytes_face_makes_the_offline_decisions(config: ChannelConfig, seed: int) -> None:
    n, period = 5000, 1e-3
    data = _datagrams(n, seed + 100)
    off = impair(np.zeros((n, 2)), config, np.random.default_rng(seed))
    proxy = ImpairmentProxy(config, np.random.default_rng(seed))
    delivered, corrupted, copies = [], [], 0
    for i, datagram in enumerate(data):
        out = proxy.process_bytes(i * period, datagram)
        if not out:
            continue
        delivered.append(i)
        t, received = out[0]
        assert t == off.deliver_time_s[i]  # bit-identical delivery time
        if received != datagram:
            corrupted.append(i)
            assert _bits_differing(received, datagram) == 1
        if len(out) == 2:
            copies += 1
            assert out[1][1] == received  # the copy carries the same bytes
    s, o = proxy.stats, off.stats
    assert (s.lost, s.corrupted, s.duplicated, s.reordered) == (o.lost, o.corrupted, o.duplicated, o.reordered)
    assert (s.sent, s.delivered, s.lost_random, s.lost_burst, s.lost_outage) == \
        (o.sent, o.delivered, o.lost_random, o.lost_burst, o.lost_outage)
    np.testing.assert_array_equal(delivered, np.flatnonzero(~np.isnan(off.deliver_time_s)))
    np.testing.assert_array_equal(corrupted, np.flatnonzero(off.packet_corrupted))
    assert copies == o.duplicated
    assert s.delivered > 0 and (s.corrupted > 0 or config.corruption.rate == 0)


def test_bytes_face_times_and_copies_match_the_array_face() -> None:
    n = 3000
    data = _datagrams(n, 7)
    by_array = ImpairmentProxy(FULL, np.random.default_rng(8))
    by_bytes = ImpairmentProxy(FULL, np.random.default_rng(8))
    for i, datagram in enumerate(data):
        a = by_array.process(i * 1e-3, i, [1.0, 2.0])
        b = by_bytes.process_bytes(i * 1e-3, datagram)
        assert [t for t, _, _ in a] == [t for t, _ in b]
    assert by_array.stats == by_bytes.stats


def test_flipped_bit_is_uniform_over_every_bit_of_any_length() -> None:
    """Relative position of the flipped bit in 8 equal bins, datagrams of 1 to 200 bytes."""
    n = 8000
    rng = np.random.default_rng(11)
    proxy = ImpairmentProxy(ChannelConfig(corruption=Corruption(1.0, "bitflip")), np.random.default_rng(12))
    position = np.empty(n)
    for i in range(n):
        datagram = bytes(int(rng.integers(1, 201)))
        (_, received), = proxy.process_bytes(i * 1e-3, datagram)
        bits = np.unpackbits(np.frombuffer(received, np.uint8), bitorder="little")
        (bit,) = np.flatnonzero(bits)
        position[i] = (bit + 0.5) / bits.size
    counts = np.histogram(position, bins=8, range=(0.0, 1.0))[0]
    expected = n / 8
    # binomial standard deviation ~ 30; five of them
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected * 7 / 8))
    # one-byte datagrams reach all 8 of their bits
    one = ImpairmentProxy(ChannelConfig(corruption=Corruption(1.0, "bitflip")), np.random.default_rng(13))
    seen = {one.process_bytes(i * 1e-3, b"\x00")[0][1] for i in range(400)}
    assert seen == {bytes([1 << k]) for k in range(8)}


def test_empty_datagram_passes_unchanged_and_is_not_counted_corrupted() -> None:
    proxy = ImpairmentProxy(ChannelConfig(corruption=Corruption(1.0, "bitflip")), np.random.default_rng(0))
    assert proxy.process_bytes(0.0, b"") == [(0.0, b"")]
    assert proxy.stats.corrupted == 0 and proxy.stats.delivered == 1
    assert proxy.process_bytes(0.001, b"\x00")[0][1] != b"\x00"
    assert proxy.stats.corrupted == 1


def test_bytes_face_refuses_noise_mixing_and_decreasing_times() -> None:
    noisy = ImpairmentProxy(ChannelConfig(corruption=Corruption(0.1, "noise")), np.random.default_rng(0))
    with pytest.raises(ConfigError, match="must be 'bitflip', got 'noise'"):
        noisy.process_bytes(0.0, b"abc")
    # noise at rate 0 corrupts nothing, so it is accepted
    quiet = ImpairmentProxy(ChannelConfig(corruption=Corruption(0.0, "noise")), np.random.default_rng(0))
    assert quiet.process_bytes(0.0, b"a") == [(0.0, b"a")]
    mixed = ImpairmentProxy(ChannelConfig(), np.random.default_rng(0))
    mixed.process_bytes(0.0, b"abc")
    with pytest.raises(ConfigError, match="one kind of stream"):
        mixed.process(0.001, 1, [1.0])
    with pytest.raises(ConfigError, match="must not decrease"):
        mixed.process_bytes(-1.0, b"abc")
    arrays = ImpairmentProxy(ChannelConfig(), np.random.default_rng(0))
    arrays.process(0.0, 0, [1.0])
    with pytest.raises(ConfigError, match="one kind of stream"):
        arrays.process_bytes(0.001, b"abc")
