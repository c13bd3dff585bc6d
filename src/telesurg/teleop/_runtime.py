"""The live runtime: one station ticked at 1 kHz on one end of the link.

Each tick, in order: wait for the slot (:class:`~telesurg.teleop.Scheduler`),
read every pending datagram (:meth:`~telesurg.link.Endpoint.poll`), take the
newest fresh message of the kind this end consumes (``COMMAND`` at the slave,
``STATE`` at the master; ``None`` when nothing arrived), run the station's
tick, optionally inject a value error into what it sends
(:class:`ValueErrorInjector`), and send it, paced by the rate controller.
``ESTOP`` from the peer is handed to the station; ``BYE`` ends the run.
Stage costs (poll, station, send) are timed per tick for the benchmarks.  The
clock, the sleep, the endpoint and the station are injected, so the loop's
logic runs in tests on a simulated clock and an in-memory network.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from telesurg.channel import ChannelConfig, Corruption, ImpairmentProxy
from telesurg.errors import ConfigError
from telesurg.link import Command, Endpoint, MsgType, Reasoned, State

from ._scheduler import Scheduler

__all__ = ["LinkedStation", "Runtime", "RuntimeConfig", "ValueErrorInjector"]

Message = Command | State
#: Idle work stops this long before the scheduler's spin starts (one log message costs 10-25 µs).
IDLE_MARGIN_S = 100e-6
_ESTOP, _BYE = int(MsgType.ESTOP), int(MsgType.BYE)


class LinkedStation(Protocol):
    """What the runtime needs of a station (master or slave)."""

    def tick(self, t_s: float, received: Any, *, estop: bool = False) -> Message | None:
        """One tick: what arrived (the newest fresh message, or None) in, what to send out."""
        ...

    @property
    def done(self) -> bool:
        """The trial is over (the runtime stops)."""
        ...


#: Float fields that carry the streams Experiment 1 corrupts: the position of a
#: ``COMMAND`` (master → slave), the force of a ``STATE`` (slave → master).
_CORRUPT_FIELDS = {int(MsgType.COMMAND): (0, 3), int(MsgType.STATE): (0, 3)}


class ValueErrorInjector:
    """Experiment 1's corruption model applied to outgoing values at the source (the paper's "error": a
    glitching sensor, an erroneous command; the link drops wire corruption, so these are made before sealing).

    Parameters
    ----------
    rate : float
        Fraction of sent messages with one corrupted value, in [0, 1].
    mode : {"bitflip", "noise"}, default "bitflip"
        ``bitflip`` flips one bit of the float32 value; ``noise`` adds a gross
        error (:class:`~telesurg.channel.Corruption`).
    rng : numpy.random.Generator

    Notes
    -----
    Only the streams of Experiment 1 are corrupted (the commanded position,
    the sensed force): a corrupted orientation would be rejected at the
    receiver as malformed (not a unit quaternion), i.e. become a loss, not a
    value error.
    """

    def __init__(self, rate: float, rng: np.random.Generator, *, mode: str = "bitflip") -> None:
        self._proxy = ImpairmentProxy(ChannelConfig(corruption=Corruption(rate, mode)), rng)
        self._n = 0
        self.injected = 0

    def apply(self, t_s: float, mtype: int, msg: Message) -> Message:
        """``msg`` with at most one of its stream values corrupted."""
        lo, hi = _CORRUPT_FIELDS[mtype]
        values = np.array(msg[lo:hi], dtype=np.float64)
        (delivery,) = self._proxy.process(t_s, self._n, values)
        self._n += 1
        out = delivery[2]
        if np.array_equal(out, values):
            return msg
        self.injected += 1
        return msg._replace(**dict(zip(msg._fields[lo:hi], out.tolist(), strict=True)))  # type: ignore[return-value]


@dataclass(frozen=True)
class RuntimeConfig:
    """How the runtime runs one end.

    Parameters
    ----------
    duration_s : float or None, default None
        Stop after this long (None: until the station is done, a ``BYE`` or :meth:`Runtime.stop`).
    period_s : float, default 1e-3
        Tick period (1 kHz).
    spin_s : float, default 2e-4
        Spin before each deadline after sleeping.
    handshake_timeout_s : float, default 10
        Give up when no session is established by then.
    realtime : bool, default False
        Ask for SCHED_FIFO (priority 50) and pin to ``cpu`` where permitted; carry on without.
    cpu : int or None, default None
        CPU to pin to with ``realtime``.
    """

    duration_s: float | None = None
    period_s: float = 1e-3
    spin_s: float = 2e-4
    handshake_timeout_s: float = 10.0
    realtime: bool = False
    cpu: int | None = None

    def __post_init__(self) -> None:
        if self.duration_s is not None and not self.duration_s > 0:
            raise ConfigError(f"duration_s must be > 0 or None, found {self.duration_s!r}")
        if not self.handshake_timeout_s > 0:
            raise ConfigError(f"handshake_timeout_s must be > 0, found {self.handshake_timeout_s!r}")


def try_realtime(cpu: int | None) -> dict[str, bool]:
    """SCHED_FIFO and CPU affinity where permitted; report what was granted."""
    got = {"sched_fifo": False, "affinity": False}
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {cpu})
            got["affinity"] = True
        except OSError:
            pass
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
            got["sched_fifo"] = True
        except (OSError, AttributeError):
            pass
    return got


class Runtime:
    """Run one station on one end of the link.

    Parameters
    ----------
    endpoint : Endpoint
    station : LinkedStation
    config : RuntimeConfig, default RuntimeConfig()
    injector : ValueErrorInjector, optional
    scheduler : Scheduler, optional
        Default: a wall-clock scheduler from ``config``; tests pass one on a simulated clock.
    on_tick : callable, optional
        ``on_tick(t_s, received, sent)`` after each tick (logging, the live view).
    idle : callable, optional
        ``idle(until_ns)`` after each tick: work that may use the time left
        before the next slot (writing the session log), and must return by
        ``until_ns`` (:data:`IDLE_MARGIN_S` before the scheduler's spin).
    """

    def __init__(self, endpoint: Endpoint, station: LinkedStation, config: RuntimeConfig | None = None, *,
                 injector: ValueErrorInjector | None = None, scheduler: Scheduler | None = None,
                 on_tick: Callable[[float, Any, Any], None] | None = None,
                 idle: Callable[[int], None] | None = None) -> None:
        self.endpoint = endpoint
        self.station = station
        self.config = config if config is not None else RuntimeConfig()
        self.injector = injector
        self.scheduler = scheduler if scheduler is not None else Scheduler(
            self.config.period_s, spin_s=self.config.spin_s, clock=endpoint.clock)
        self.on_tick = on_tick
        self.idle = idle
        self._idle_margin_ns = int(round((self.config.spin_s + IDLE_MARGIN_S) * 1e9))
        self.role = endpoint.role
        self._want = int(MsgType.COMMAND) if self.role == "slave" else int(MsgType.STATE)
        self._send_type = int(MsgType.STATE) if self.role == "slave" else int(MsgType.COMMAND)
        self._stop = False
        self._pending: list = []
        self._n_max: int | None = None
        self.stopped_by: str | None = None
        self.realtime: dict[str, bool] = {}
        self._stage_ns: np.ndarray | None = None
        self._n_ticks = 0
        self.peer_estop = False
        self.peer_bye = False

    def stop(self, reason: str = "stop") -> None:
        """Ask the loop to end after the current tick (safe from a signal handler)."""
        self._stop = True
        if self.stopped_by is None:
            self.stopped_by = reason

    def _handshake(self) -> bool:
        ep, sched = self.endpoint, self.scheduler
        limit_ns = int(self.config.handshake_timeout_s * 1e9)
        t0 = ep.clock.now_ns()
        while not self._stop and ep.clock.now_ns() - t0 < limit_ns:
            sched.wait()
            got = ep.poll()
            if self.role == "master" and ep.established:
                return True
            if self.role == "slave" and ep.established and got:
                self._pending = got
                return True
        return False

    def run(self) -> dict[str, Any]:
        """Handshake, then tick until the duration, the station's end, a ``BYE`` or :meth:`stop`.

        Returns
        -------
        dict
            ``rate_hz``, ``lateness_us`` (p50/p99/max), ``overruns``, ``skipped``,
            ``ticks``, ``stopped_by``, ``link`` (the endpoint's statistics),
            ``stage_us`` (p50/p99 of poll, station and send), ``injected_errors``.
        """
        if self.config.realtime:
            self.realtime = try_realtime(self.config.cpu)
        if not self._handshake():
            if self.stopped_by is None:
                self.stopped_by = "handshake timeout"
            return self._summary()
        self.begin()
        try:
            while self.tick_once():
                pass
        finally:
            self.finish()
        return self._summary()

    def begin(self) -> None:
        """After the handshake: freeze the start-up heap, start the grid and the statistics."""
        gc.collect()
        gc.freeze()  # a full collection of the start-up heap costs 2-7 ms: never inside the loop
        cfg = self.config
        self._n_max = None if cfg.duration_s is None else int(round(cfg.duration_s / cfg.period_s))
        self._stage_ns = np.zeros((self._n_max if self._n_max is not None else 600_000, 3), dtype=np.int64)
        self._n_ticks = 0
        self.scheduler.start()  # a new grid and new statistics: the handshake's ticks do not count

    def tick_once(self) -> bool:
        """Wait for the next slot and run one tick; False when the run is over."""
        if self._stop:
            return False
        tick = self.scheduler.wait()
        if self._n_max is not None and tick.slot >= self._n_max:
            self.stopped_by = self.stopped_by or "duration"
            return False
        ep, clock = self.endpoint, self.endpoint.clock.now_ns
        t_s = tick.slot * self.config.period_s
        a = clock()
        got = ep.poll()
        if self._pending:
            got, self._pending = self._pending + got, []
        want = self._want
        received = None
        estop = False
        for r in got:  # the newest fresh message of the kind this end consumes (stale ones never arrive)
            if r.type == want:
                received = r.body
            elif r.type == _ESTOP:
                estop = self.peer_estop = True
            elif r.type == _BYE:
                self.peer_bye = True
        b = clock()
        out = self.station.tick(t_s, received, estop=estop)
        c = clock()
        if out is not None:
            if self.injector is not None:
                out = self.injector.apply(t_s, self._send_type, out)
            ep.send(self._send_type, out)
        d = clock()
        stage, i = self._stage_ns, self._n_ticks
        if stage is not None and i < stage.shape[0]:
            stage[i] = (b - a, c - b, d - c)
        self._n_ticks = i + 1
        if self.on_tick is not None:
            self.on_tick(t_s, received, out)
        if self.idle is not None:
            nxt = self.scheduler.next_deadline_ns
            if nxt is not None:
                self.idle(nxt - self._idle_margin_ns)
        if self.peer_bye:
            self.stopped_by = self.stopped_by or "peer said BYE"
            return False
        if self.station.done:
            self.stopped_by = self.stopped_by or "trial done"
            return False
        return True

    def finish(self) -> None:
        """End of the run: unfreeze the heap and tell the peer (unless it left first)."""
        gc.unfreeze()
        if not self.peer_bye:  # three copies: one lost BYE must not leave the peer waiting for its timeouts
            for _ in range(3):
                self.endpoint.send(MsgType.BYE, Reasoned(0), paced=False)

    def _summary(self) -> dict[str, Any]:
        s = self.scheduler.stats()
        stage_us: dict[str, Any] = {}
        if self._stage_ns is not None and self._n_ticks:
            st = self._stage_ns[: min(self._n_ticks, self._stage_ns.shape[0])] * 1e-3
            for j, name in enumerate(("poll", "station", "send")):
                stage_us[name] = {"p50": float(np.percentile(st[:, j], 50)),
                                  "p99": float(np.percentile(st[:, j], 99))}
            tot = st.sum(axis=1)
            stage_us["tick"] = {"p50": float(np.percentile(tot, 50)), "p99": float(np.percentile(tot, 99))}
        return {
            "role": self.role,
            "ticks": s["ticks"],
            "rate_hz": s["rate_hz"],
            "lateness_us": s["lateness_us"],
            "overruns": s["overruns"],
            "skipped": s["skipped"],
            "stopped_by": self.stopped_by,
            "link": self.endpoint.stats(),
            "stage_us": stage_us,
            "injected_errors": self.injector.injected if self.injector is not None else 0,
            "realtime": self.realtime,
            "peer_estop": self.peer_estop,
        }
