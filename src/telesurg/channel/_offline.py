"""The offline face: impair a whole ``(n, d)`` stream at once, vectorised."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from telesurg._validation import check_rng
from telesurg.errors import ConfigError

from ._config import ChannelConfig
from ._corrupt import flip_float32_bits
from ._loss import BernoulliLoss, GilbertElliottLoss, ge_bad_states, outage_mask
from ._plan import draw_plan, field_index
from ._stats import ChannelStats
from ._time import TIME_TOL_S, tick_index

__all__ = ["ImpairedStream", "impair"]


@dataclass(frozen=True)
class ImpairedStream:
    """What the receiver saw at each receive tick, plus ground truth for scoring.

    Row ``i`` is receive tick ``i`` at ``start_time_s + i * period_s`` (the same
    grid as the sends).  At each tick the receiver takes every packet whose
    delivery time is ``<=`` the tick time and keeps the newest one (largest
    sequence number) that is newer than everything received at earlier ticks;
    see :class:`TickReceiver` for the exact rule (the online face).

    Attributes
    ----------
    received : ndarray, shape (n, d)
        Payload of the packet accepted at tick ``i``; a NaN row where nothing new
        arrived.  Use :meth:`held` for the newest payload received so far.
    arrived : ndarray of bool, shape (n,)
        A packet was accepted at tick ``i``.
    seq_at_tick : ndarray of int64, shape (n,)
        Sequence number (index of the sent sample) of that packet; -1 where
        nothing arrived.  Without delay ``seq_at_tick[i] == i`` wherever arrived.
    corrupted : ndarray of bool, shape (n,)
        Ground truth for scoring only: the packet accepted at tick ``i`` carries
        a corrupted payload.
    stale : ndarray of bool, shape (n,)
        The packet accepted at tick ``i`` is older than one received before
        (only with ``stale_policy="deliver"``; always False with ``"drop"``).
    deliver_time_s : ndarray, shape (n,)
        Per *sent* packet: its delivery time (seconds, send clock), NaN if lost.
    packet_corrupted : ndarray of bool, shape (n,)
        Per *sent* packet: it was delivered corrupted.
    stats : ChannelStats
        Channel and receiver counts.
    """

    received: np.ndarray
    arrived: np.ndarray
    seq_at_tick: np.ndarray
    corrupted: np.ndarray
    stale: np.ndarray
    deliver_time_s: np.ndarray
    packet_corrupted: np.ndarray
    stats: ChannelStats

    def held(self) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order hold of the reception: the newest accepted payload at each tick.

        Returns
        -------
        values : ndarray, shape (n, d)
            Payload accepted at or before tick ``i`` most recently; NaN before the first.
        seq : ndarray of int64, shape (n,)
            Its sequence number; -1 before the first.
        """
        n = self.arrived.shape[0]
        last = np.maximum.accumulate(np.where(self.arrived, np.arange(n), -1))
        values = np.where((last >= 0)[:, None], self.received[np.maximum(last, 0)], np.nan)
        seq = np.where(last >= 0, self.seq_at_tick[np.maximum(last, 0)], -1)
        return values, seq


def impair(
    stream: ArrayLike,
    config: ChannelConfig,
    rng: np.random.Generator,
    *,
    start_time_s: float = 0.0,
) -> ImpairedStream:
    """Send a whole stream through the impaired channel and tick the receiver.

    Parameters
    ----------
    stream : array_like, shape (n, d)
        Packet ``i`` (sequence number ``i``) is row ``i``, sent at
        ``start_time_s + i * config.period_s``; e.g. positions in mm (d = 3) or
        a wrench in N and N m (d = 6).
    config : ChannelConfig
        The impairment.
    rng : numpy.random.Generator
        Source of every random draw (consumed in the order documented in
        ``telesurg.channel._plan``; :class:`ImpairmentProxy` with a generator in
        the same state reproduces this result packet by packet).
    start_time_s : float, default 0.0
        Send time of packet 0 and time of receive tick 0.

    Returns
    -------
    ImpairedStream
        One row per receive tick ``0 .. n-1``; deliveries after the last tick
        are counted in ``stats.in_flight``.

    Raises
    ------
    ConfigError
        If ``stream`` is not a 2-D numeric array with at least one column,
        ``config`` is not a ChannelConfig, ``rng`` is not a Generator, or the
        noise scale does not match the number of fields.
    """
    if not isinstance(config, ChannelConfig):
        raise ConfigError(f"config must be a ChannelConfig, got {type(config).__name__}")
    check_rng("impair", rng)
    try:
        x = np.array(stream, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"stream must be a numeric (n, d) array: {exc}") from exc
    if x.ndim != 2 or x.shape[1] < 1:
        raise ConfigError(
            f"stream must be a 2-D (n_packets, n_fields) array with n_fields >= 1, "
            f"got shape {x.shape}"
        )
    start = float(start_time_s)
    if not np.isfinite(start):
        raise ConfigError(f"start_time_s must be finite, got {start_time_s!r}")
    n, d = x.shape
    scale = config.corruption.scale_for(d)
    period = config.period_s
    plan = draw_plan(rng, config, n)
    send_time_s = start + np.arange(n) * period

    # --- loss --------------------------------------------------------------------
    out = outage_mask(send_time_s, config.outages)
    lost_random = np.zeros(n, bool)
    lost_burst = np.zeros(n, bool)
    loss = config.loss
    if isinstance(loss, BernoulliLoss):
        lost_random = plan.u_deliver < loss.p
    elif isinstance(loss, GilbertElliottLoss):
        bad = ge_bad_states(plan.u_state, loss)
        lost_burst = bad & ~(plan.u_deliver < loss.h)
        lost_random = ~bad & ~(plan.u_deliver < loss.k)
    lost_random &= ~out
    lost_burst &= ~out
    delivered = ~(out | lost_random | lost_burst)

    # --- corruption --------------------------------------------------------------
    payload = x  # np.array above made a private copy
    corrupt = delivered & plan.corrupt
    rows = np.flatnonzero(corrupt)
    cols = field_index(plan.u_field[rows], d)
    if config.corruption.mode == "bitflip":
        payload[rows, cols] = flip_float32_bits(payload[rows, cols], plan.bit[rows])
    else:
        payload[rows, cols] = payload[rows, cols] + plan.signed_mag[rows] * scale[cols]

    # --- delay, reordering, duplication ------------------------------------------
    sent_idx = np.flatnonzero(delivered)
    deliver = send_time_s[sent_idx] + plan.delay_s[sent_idx]
    deliver_time_s = np.full(n, np.nan)
    deliver_time_s[sent_idx] = deliver
    reordered = 0
    if deliver.size > 1:
        later_min = np.minimum.accumulate(deliver[::-1])[::-1][1:]
        reordered = int(np.count_nonzero(deliver[:-1] > later_min + TIME_TOL_S))
    dup_idx = sent_idx[plan.duplicate[sent_idx]]
    arr_seq = np.concatenate([sent_idx, dup_idx])
    arr_time = np.concatenate([deliver, send_time_s[dup_idx] + plan.dup_delay_s[dup_idx]])

    # --- receiver ----------------------------------------------------------------
    rx = _receive(arr_seq, arr_time, n, start, period, config.stale_policy, _zero_delay(config))
    shown_tick, shown_seq, shown_stale, counts = rx
    identity = np.arange(n)
    if np.array_equal(shown_seq, identity) and np.array_equal(shown_tick, identity):
        received = payload  # every tick shows its own packet
    else:
        received = np.full((n, d), np.nan)
        received[shown_tick] = payload[shown_seq]
    arrived = np.zeros(n, bool)
    arrived[shown_tick] = True
    seq_at_tick = np.full(n, -1, np.int64)
    seq_at_tick[shown_tick] = shown_seq
    corrupted = np.zeros(n, bool)
    corrupted[shown_tick] = corrupt[shown_seq]
    stale = np.zeros(n, bool)
    stale[shown_tick] = shown_stale

    n_corrupt = int(rows.size)
    stats = ChannelStats(
        sent=n,
        delivered=int(sent_idx.size),
        lost_random=int(np.count_nonzero(lost_random)),
        lost_burst=int(np.count_nonzero(lost_burst)),
        lost_outage=int(np.count_nonzero(out)),
        corrupted_bitflip=n_corrupt if config.corruption.mode == "bitflip" else 0,
        corrupted_noise=n_corrupt if config.corruption.mode == "noise" else 0,
        duplicated=int(dup_idx.size),
        reordered=reordered,
        **counts,
    )
    return ImpairedStream(
        received=received, arrived=arrived, seq_at_tick=seq_at_tick, corrupted=corrupted,
        stale=stale, deliver_time_s=deliver_time_s, packet_corrupted=corrupt, stats=stats,
    )


def _zero_delay(config: ChannelConfig) -> bool:
    """Whether every delivery happens at its send time (no delay, hold or copies)."""
    delay = config.delay
    return (
        delay.delay_s == 0.0
        and (delay.jitter == "none" or delay.jitter_s == 0.0)
        and (delay.reorder_p == 0.0 or delay.reorder_hold_s == 0.0)
        and delay.duplicate_p == 0.0
    )


def _receive(
    seq: np.ndarray,
    time_s: np.ndarray,
    n: int,
    start: float,
    period: float,
    policy: str,
    zero_delay: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, int]]:
    """Vectorised tick receiver (the same rule as ``TickReceiver.tick``).

    Arrivals are grouped by receive tick and sorted by sequence number inside a
    tick.  With ``m`` the largest sequence number of all arrivals at earlier
    ticks, an arrival is a duplicate if it repeats the previous arrival of its
    tick or equals ``m``; otherwise stale if below ``m``; otherwise fresh.  The
    candidates of a tick are the fresh arrivals (``"drop"``) or all
    non-duplicates (``"deliver"``); the one with the largest sequence number is
    shown, the rest are superseded.
    """
    empty = np.zeros(0, np.int64)
    if n == 0:
        counts = dict(received=0, stale=0, duplicates_dropped=0, superseded=0,
                      in_flight=int(seq.size))
        return empty, empty, np.zeros(0, bool), counts
    if zero_delay:
        # delivered at the send time start + seq * period, i.e. exactly at tick seq
        in_flight, s, tk = 0, seq, seq
    else:
        last_tick_s = start + (n - 1) * period
        within = time_s <= last_tick_s + TIME_TOL_S
        in_flight = int(seq.size - np.count_nonzero(within))
        s = seq[within]
        tk = tick_index(time_s[within], start, period)
        key = tk * n + s
        if key.size > 1 and np.any(key[1:] < key[:-1]):
            order = np.argsort(key, kind="stable")
            tk, s = tk[order], s[order]
    m = s.size
    if m > 1 and np.all(tk[1:] > tk[:-1]) and np.all(s[1:] > s[:-1]):
        # one arrival per tick, in order: every arrival is fresh and shown
        counts = dict(received=m, stale=0, duplicates_dropped=0, superseded=0,
                      in_flight=in_flight)
        return tk, s, np.zeros(m, bool), counts
    if m == 0:
        counts = dict(received=0, stale=0, duplicates_dropped=0, superseded=0,
                      in_flight=in_flight)
        return empty, empty, np.zeros(0, bool), counts
    boundary = tk[1:] != tk[:-1]
    group = np.concatenate([[0], np.cumsum(boundary)])
    group_max = s[np.concatenate([boundary, [True]])]
    running_max = np.maximum.accumulate(group_max)
    before = np.concatenate([[-1], running_max[:-1]])[group]
    repeat = np.concatenate([[False], ~boundary & (s[1:] == s[:-1])])
    dup = repeat | (s == before)
    stale = ~dup & (s < before)
    candidate = (~dup & ~stale) if policy == "drop" else ~dup
    ci = np.flatnonzero(candidate)
    cg = group[ci]
    shown = ci[np.concatenate([cg[1:] != cg[:-1], [True]])] if ci.size else empty
    counts = dict(
        received=m,
        stale=int(np.count_nonzero(stale)),
        duplicates_dropped=int(np.count_nonzero(dup)),
        superseded=int(ci.size - shown.size),
        in_flight=in_flight,
    )
    return tk[shown], s[shown], stale[shown], counts
