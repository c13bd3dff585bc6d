"""The online face: one packet at a time, for the runtime's UDP impairment proxy.

:class:`ImpairmentProxy` decides the fate of each packet as it is sent and
returns the deliveries with their scheduled times (arrays of fields with
:meth:`~ImpairmentProxy.process`, opaque datagrams with
:meth:`~ImpairmentProxy.process_bytes`); :class:`TickReceiver` models
the 1 kHz receiver.  Fed the same stream with a generator in the same state,
they reproduce :func:`impair` exactly (same draws, same order, same float
operations), and ``proxy.stats + receiver.stats == impair(...).stats``.
"""

from __future__ import annotations

import heapq
from bisect import bisect_right, insort
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from telesurg._validation import check_rng, choice
from telesurg.errors import ConfigError

from ._config import STALE_POLICIES, ChannelConfig
from ._corrupt import flip_float32_bits
from ._loss import BernoulliLoss, GilbertElliottLoss, ge_next_bad, in_outage
from ._plan import BLOCK_PACKETS, draw_block, field_index
from ._stats import ChannelStats
from ._time import TIME_TOL_S

__all__ = ["ImpairmentProxy", "ReceivedTick", "TickReceiver"]

Delivery = tuple[float, int, np.ndarray]
"""``(deliver_time_s, seq, payload)``."""


class ImpairmentProxy:
    """Per-packet impairment with the model and random draws of :func:`impair`.

    Parameters
    ----------
    config : ChannelConfig
        The impairment.
    rng : numpy.random.Generator
        Source of every random draw; packet ``j`` (the ``j``-th call of
        :meth:`process` or :meth:`process_bytes`) uses row ``j`` of the plan,
        whatever its ``seq``.

    Notes
    -----
    Send times must not decrease.  One proxy impairs one kind of stream: arrays
    of fields (:meth:`process`, the payload length fixed by the first packet) or
    opaque datagrams (:meth:`process_bytes`, any length).  Both decide loss,
    corruption, delay and duplication with the same code on the same draws.
    Draws are made in blocks of 4096 packets (about 0.3 ms each), so the
    per-packet path only indexes precomputed lists.
    """

    def __init__(self, config: ChannelConfig, rng: np.random.Generator) -> None:
        if not isinstance(config, ChannelConfig):
            raise ConfigError(f"config must be a ChannelConfig, got {type(config).__name__}")
        check_rng(type(self).__name__, rng)
        self.config = config
        self.rng = rng
        self._kind: str | None = None  # "fields" or "bytes", fixed by the first packet
        self._n_fields: int | None = None
        self._scale: list[float] = []
        self._block: dict[str, list] = {}
        self._pos = BLOCK_PACKETS
        self._bad = False
        self._last_send_s = -np.inf
        self._pending: list[float] = []  # delivery times that may still be overtaken
        self._counts = dict(sent=0, delivered=0, lost_random=0, lost_burst=0, lost_outage=0,
                            corrupted=0, duplicated=0, reordered=0)

    def _next_block(self) -> None:
        plan = draw_block(self.rng, self.config)
        block = {name: value.tolist() for name, value in plan._asdict().items()}
        if self._n_fields is not None:
            block["field"] = field_index(plan.u_field, self._n_fields).tolist()
        self._block = block
        self._pos = 0

    def _check_send_time(self, send_time_s: float) -> float:
        t = float(send_time_s)
        if not t >= self._last_send_s:
            raise ConfigError(
                f"send_time_s must not decrease: got {send_time_s!r} after {self._last_send_s!r}"
            )
        return t

    def _check_kind(self, kind: str) -> None:
        if self._kind is None:
            self._kind = kind
        elif self._kind != kind:
            used = "process" if self._kind == "fields" else "process_bytes"
            raise ConfigError(
                f"this ImpairmentProxy impairs one kind of stream and was first used with "
                f"{used}(); use a separate proxy for {'datagrams' if kind == 'bytes' else 'arrays'}"
            )

    def _fate(self, t: float, corruptible: bool) -> tuple[int, bool, float, float | None] | None:
        """Decide the fate of the next packet, sent at ``t``, and count it.

        The one rule behind :meth:`process` and :meth:`process_bytes`: the loss
        chain, outages, whether the packet is corrupted, its delivery time (with
        reordering counted against deliveries still in flight) and its duplicate.

        Parameters
        ----------
        t : float
            Send time, seconds, already checked not to decrease.
        corruptible : bool
            Whether the packet has anything to corrupt (False only for an empty
            datagram, which is never counted as corrupted).

        Returns
        -------
        None if the packet is lost, else ``(row, corrupt, deliver_time_s, dup_time_s)``
        with ``row`` its row in the current block and ``dup_time_s`` None unless it
        is duplicated.
        """
        self._last_send_s = t
        if self._pos == BLOCK_PACKETS:
            self._next_block()
        j, b = self._pos, self._block
        self._pos += 1
        counts = self._counts
        first = counts["sent"] == 0
        counts["sent"] += 1

        # loss (the Gilbert-Elliott chain steps on every packet, lost or not)
        config, loss = self.config, self.config.loss
        lost_cause = None
        u_deliver = b["u_deliver"][j]
        if isinstance(loss, GilbertElliottLoss):
            u_state = b["u_state"][j]
            self._bad = (u_state < loss.stationary_bad) if first else \
                ge_next_bad(self._bad, u_state, loss)
            if self._bad and not u_deliver < loss.h:
                lost_cause = "lost_burst"
            elif not self._bad and not u_deliver < loss.k:
                lost_cause = "lost_random"
        elif isinstance(loss, BernoulliLoss) and u_deliver < loss.p:
            lost_cause = "lost_random"
        if config.outages and in_outage(t, config.outages):
            lost_cause = "lost_outage"
        if lost_cause is not None:
            counts[lost_cause] += 1
            return None
        counts["delivered"] += 1

        corrupt = corruptible and b["corrupt"][j]
        if corrupt:
            counts["corrupted"] += 1

        # delay; reordering counted against deliveries still in flight
        deliver = t + b["delay_s"][j]
        pending = self._pending
        k = bisect_right(pending, deliver + TIME_TOL_S)
        counts["reordered"] += len(pending) - k
        del pending[k:]
        del pending[: bisect_right(pending, t + TIME_TOL_S)]  # can no longer be overtaken
        insort(pending, deliver)
        dup = None
        if b["duplicate"][j]:
            counts["duplicated"] += 1
            dup = t + b["dup_delay_s"][j]
        return j, corrupt, deliver, dup

    def process(self, send_time_s: float, seq: int, payload: ArrayLike) -> list[Delivery]:
        """Impair one packet.

        Parameters
        ----------
        send_time_s : float
            Send time, seconds (non-decreasing from call to call).
        seq : int
            Sequence number, passed through unchanged.
        payload : array_like, shape (d,)
            The packet's fields.

        Returns
        -------
        list of (deliver_time_s, seq, payload)
            Empty if lost; one delivery; or two if duplicated (original first).
            Payloads are fresh float64 arrays (the corrupted one where corrupted).
        """
        t = self._check_send_time(send_time_s)
        x = np.array(payload, dtype=np.float64)
        if self._n_fields is None:
            if x.ndim != 1 or x.size < 1:
                raise ConfigError(f"payload must be a 1-D array of fields, got shape {x.shape}")
            self._check_kind("fields")
            self._scale = self.config.corruption.scale_for(x.size).tolist()
            self._n_fields = x.size
        elif x.shape != (self._n_fields,):
            raise ConfigError(
                f"payload has shape {x.shape}, expected ({self._n_fields},) as fixed by the "
                f"first packet"
            )
        fate = self._fate(t, True)
        if fate is None:
            return []
        j, corrupt, deliver, dup = fate
        if corrupt:  # one field
            b = self._block
            f = b["field"][j]
            if self.config.corruption.mode == "bitflip":
                bit = np.array([b["bit"][j]], dtype=np.int8)
                x[f] = flip_float32_bits(x[f : f + 1], bit)[0]
            else:
                x[f] = float(x[f]) + b["signed_mag"][j] * self._scale[f]
        out: list[Delivery] = [(deliver, seq, x)]
        if dup is not None:
            out.append((dup, seq, x.copy()))
        return out

    def process_bytes(self, send_time_s: float, data: bytes) -> list[tuple[float, bytes]]:
        """Impair one opaque datagram (the runtime's UDP impairment proxy).

        The same decisions, from the same draws in the same order, as
        :meth:`process`, and the same counts in :attr:`stats`; only the
        corruption differs: one bit of the datagram is flipped, bit
        ``floor(u_field * 8 * len(data))`` (clipped to the last bit) counted from
        the least significant bit of byte 0, so every bit of a datagram of any
        length is equally likely.

        Parameters
        ----------
        send_time_s : float
            Send time, seconds (non-decreasing from call to call).
        data : bytes
            The datagram, any length; an empty one is never corrupted (there is
            no bit to flip) nor counted as corrupted.

        Returns
        -------
        list of (deliver_time_s, bytes)
            Empty if lost; one delivery; or two if duplicated (original first,
            the copy carrying the same bytes).

        Raises
        ------
        ConfigError
            If the send time decreases, the proxy was used with :meth:`process`,
            or the configuration corrupts with ``mode="noise"`` (an additive error
            has no meaning on opaque bytes).
        """
        t = self._check_send_time(send_time_s)
        if self._kind != "bytes":
            self._check_kind("bytes")
            corruption = self.config.corruption
            if corruption.rate > 0.0 and corruption.mode != "bitflip":
                self._kind = None
                raise ConfigError(
                    f"process_bytes corrupts opaque datagrams by flipping one bit: the "
                    f"corruption mode must be 'bitflip', got {corruption.mode!r}"
                )
        n_bits = 8 * len(data)
        fate = self._fate(t, n_bits > 0)
        if fate is None:
            return []
        j, corrupt, deliver, dup = fate
        out = data if type(data) is bytes else bytes(data)
        if corrupt:
            # floor(u * n) clipped to n - 1: the scalar form of _plan.field_index
            bit = min(int(self._block["u_field"][j] * n_bits), n_bits - 1)
            flipped = bytearray(out)
            flipped[bit >> 3] ^= 1 << (bit & 7)
            out = bytes(flipped)
        if dup is None:
            return [(deliver, out)]
        return [(deliver, out), (dup, out)]

    @property
    def stats(self) -> ChannelStats:
        """Channel-side counts so far (receiver fields are zero; add ``TickReceiver.stats``)."""
        c = self._counts
        bitflip = self.config.corruption.mode == "bitflip"
        return ChannelStats(
            sent=c["sent"], delivered=c["delivered"], lost_random=c["lost_random"],
            lost_burst=c["lost_burst"], lost_outage=c["lost_outage"],
            corrupted_bitflip=c["corrupted"] if bitflip else 0,
            corrupted_noise=0 if bitflip else c["corrupted"],
            duplicated=c["duplicated"], reordered=c["reordered"],
        )


class ReceivedTick(NamedTuple):
    """What :meth:`TickReceiver.tick` returns for one receive tick."""

    arrived: bool
    """A packet was accepted at this tick."""
    seq: int
    """Its sequence number, -1 if none."""
    payload: np.ndarray | None
    """Its payload, None if none."""
    stale: bool
    """It is older than a packet received at an earlier tick (``"deliver"`` policy)."""


class TickReceiver:
    """Receiver ticked at a fixed rate, keeping only the newest packet of each tick.

    At each tick it takes every pending delivery with ``deliver_time_s <=
    now_s + 1 ns``, sorts them by sequence number and, with ``m`` the largest
    sequence number seen at earlier ticks, classifies each as a *duplicate*
    (same seq as the previous one of this tick, or equal to ``m``; always
    dropped), *stale* (below ``m``) or *fresh*.  It shows the newest fresh
    packet (``stale_policy="drop"``) or the newest non-duplicate one, flagged
    if stale (``"deliver"``); the others are counted as superseded.

    Parameters
    ----------
    stale_policy : {"drop", "deliver"}, default "drop"
    """

    def __init__(self, *, stale_policy: str = "drop") -> None:
        self.stale_policy = choice("TickReceiver", "stale_policy", stale_policy, STALE_POLICIES)
        self._heap: list[tuple[float, int, int, np.ndarray]] = []
        self._counter = 0
        self._max_seq = -1
        self._counts = dict(received=0, stale=0, duplicates_dropped=0, superseded=0)

    def push(self, deliver_time_s: float, seq: int, payload: np.ndarray) -> None:
        """Queue one delivery (as returned by :meth:`ImpairmentProxy.process`)."""
        heapq.heappush(self._heap, (float(deliver_time_s), self._counter, int(seq), payload))
        self._counter += 1

    def tick(self, now_s: float) -> ReceivedTick:
        """Receive everything delivered by ``now_s`` and return what is shown."""
        heap, limit = self._heap, now_s + TIME_TOL_S
        batch = []
        while heap and heap[0][0] <= limit:
            _, _, seq, payload = heapq.heappop(heap)
            batch.append((seq, payload))
        if not batch:
            return ReceivedTick(False, -1, None, False)
        batch.sort(key=lambda item: item[0])
        before, prev, drop = self._max_seq, None, self.stale_policy == "drop"
        counts = self._counts
        counts["received"] += len(batch)
        shown = None
        n_candidates = 0
        for seq, payload in batch:
            if seq == prev or seq == before:
                counts["duplicates_dropped"] += 1
            elif seq < before:
                counts["stale"] += 1
                if not drop:
                    shown, n_candidates = (seq, payload, True), n_candidates + 1
            else:
                shown, n_candidates = (seq, payload, False), n_candidates + 1
            prev = seq
        self._max_seq = max(before, batch[-1][0])
        if shown is None:
            return ReceivedTick(False, -1, None, False)
        counts["superseded"] += n_candidates - 1
        return ReceivedTick(True, shown[0], shown[1], shown[2])

    @property
    def stats(self) -> ChannelStats:
        """Receiver-side counts; ``in_flight`` is the number of deliveries still queued."""
        return ChannelStats(in_flight=len(self._heap), **self._counts)
