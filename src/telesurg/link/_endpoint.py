"""``Endpoint``: one end of the link (bind, handshake, send, drain, statistics).

Non-blocking throughout, so a 1 kHz loop calls :meth:`Endpoint.poll` and
:meth:`Endpoint.send` once per tick and never waits; the handshake advances
inside :meth:`~Endpoint.poll`.  Every datagram that is not accepted is counted
by its :class:`~telesurg.link.Drop` reason and never acted on; nothing a peer
sends can raise out of :meth:`~Endpoint.poll`.  The socket (``sendto``,
``recvfrom`` raising :class:`BlockingIOError` when empty, ``close``) and the
clock are injected, so the logic is tested on a simulated clock and an
in-memory socket.
"""

from __future__ import annotations

import secrets
import socket
from collections import deque
from collections.abc import Callable
from typing import Any, Literal, NamedTuple, Protocol

import numpy as np

from telesurg._clock import Clock, MonotonicClock
from telesurg.errors import ConfigError

from ._congestion import QueueDelayEstimator, RateController
from ._crypto import Initiator, Responder, SessionCipher
from ._wire import (
    DROP_GROUPS,
    HANDSHAKE_TYPES,
    U32,
    Command,
    Drop,
    Flag,
    Header,
    MsgType,
    PacketRejected,
    Reasoned,
    State,
    decode_body,
    encode_body,
    saturate_u32,
    unpack_header,
)

__all__ = ["Endpoint", "Received", "UdpSocket"]

Role = Literal["master", "slave"]
Body = Command | State | Reasoned | None

#: Receive buffer: larger datagrams are truncated by the kernel and then rejected.
_RECV_BYTES = 2048
# plain ints in the hot path (enum arithmetic and construction cost ~1 µs a call)
_ECHO, _REPORT = int(Flag.ECHO), int(Flag.REPORT)
_ECHO_REPORT = _ECHO | _REPORT
_HELLO = int(MsgType.HELLO)


class UdpSocket(Protocol):
    """What an endpoint needs of a socket."""

    def sendto(self, data: bytes, address: Any, /) -> int: ...

    def recvfrom(self, bufsize: int, /) -> tuple[bytes, Any]: ...

    def close(self) -> None: ...


class Received(NamedTuple):
    """One accepted data packet."""

    type: int
    """:class:`MsgType` (``COMMAND``, ``STATE``, ``HEARTBEAT``, ``ESTOP`` or ``BYE``)."""
    body: Body
    seq: int
    send_time_ns: int
    """On the peer's clock."""
    recv_time_ns: int
    """On this end's clock."""
    stale: bool
    """Older than a packet already accepted (reordered): never newer information."""


class Endpoint:
    """One end of the tele-operation link.

    Parameters
    ----------
    sock : UdpSocket
        A bound, non-blocking UDP socket (see :meth:`open`).
    role : {"master", "slave"}
        The master initiates the handshake; the slave answers it.
    psk : bytes
        The 32-byte pre-shared key (:func:`~telesurg.link.load_keyfile`).
    peer : address, optional
        The master's peer (the slave, or the proxy in front of it); required
        for the master, ignored by the slave (it answers whoever authenticates).
    clock : Clock, default MonotonicClock()
    controller : RateController, optional
        Paces :meth:`send` (``paced=True``); ``None`` sends every call.
    entropy : callable, default :func:`secrets.token_bytes`
    handshake_retry_s : float, default 0.1
        The master re-sends a fresh ``HELLO`` this often until a ``WELCOME`` authenticates.
    session_timeout_s : float, default 1.0
        The master starts a new handshake when nothing has authenticated
        from the slave for this long (a restarted slave); its current
        session stays usable until a ``WELCOME`` answers.
    handshakes_per_s : float, default 20
        The slave's handshake rate limit.
    window : int, default 1024
    accept_stale : bool, default False
        Deliver authentic packets older than one already accepted (flagged
        ``stale``); by default they are dropped as ``STALE``: a held-back
        command must never move the arm after a newer one.
    max_drain : int, default 256
        Datagrams read per :meth:`poll` at most, so a flood cannot stall the
        loop (the rest wait in the socket buffer or are dropped by the kernel).
    rtt_samples : int, default 65536
        RTT samples kept for the percentiles in :meth:`stats`.
    """

    def __init__(
        self,
        sock: UdpSocket,
        *,
        role: Role,
        psk: bytes,
        peer: Any = None,
        clock: Clock | None = None,
        controller: RateController | None = None,
        entropy: Callable[[int], bytes] = secrets.token_bytes,
        handshake_retry_s: float = 0.1,
        session_timeout_s: float = 1.0,
        handshakes_per_s: float = 20.0,
        window: int = 1024,
        accept_stale: bool = False,
        max_drain: int = 256,
        rtt_samples: int = 65536,
    ) -> None:
        if role not in ("master", "slave"):
            raise ConfigError(f"role must be 'master' or 'slave', found {role!r}")
        if role == "master" and peer is None:
            raise ConfigError("the master needs a peer address to connect to")
        if not handshake_retry_s > 0:
            raise ConfigError(f"handshake_retry_s must be > 0, found {handshake_retry_s!r}")
        if not (isinstance(max_drain, int) and max_drain >= 1):
            raise ConfigError(f"max_drain must be an integer >= 1, found {max_drain!r}")
        self.role: Role = role
        self.sock = sock
        self.peer = peer
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.controller = controller
        self._initiator = Initiator(psk, entropy=entropy) if role == "master" else None
        self._responder = Responder(psk, entropy=entropy, max_per_s=handshakes_per_s) if role == "slave" else None
        if not session_timeout_s > 0:
            raise ConfigError(f"session_timeout_s must be > 0, found {session_timeout_s!r}")
        self._retry_ns = int(handshake_retry_s * 1e9)
        self._timeout_ns = int(session_timeout_s * 1e9)
        self._last_rx_ns: int | None = None
        self._window = window
        self._accept_stale = bool(accept_stale)
        self._max_drain = max_drain
        self._session: SessionCipher | None = None
        self._pending: SessionCipher | None = None
        self._last_hello_ns: int | None = None
        self._reset_peer_state()
        self._drops = dict.fromkeys(Drop, 0)
        self._accepted = dict.fromkeys((int(t) for t in MsgType), 0)
        self._sent = dict.fromkeys((int(t) for t in MsgType), 0)
        self._paced_out = 0
        self._send_errors = 0
        self._recv_errors = 0
        self._sessions = 0
        self._rtt_ns: deque[int] = deque(maxlen=rtt_samples)
        self.last_drop: PacketRejected | None = None

    @classmethod
    def open(cls, bind: tuple[str, int] = ("127.0.0.1", 0), **kwargs: Any) -> Endpoint:
        """Bind a non-blocking UDP socket to ``bind`` and make an endpoint on it."""
        family = socket.AF_INET6 if ":" in bind[0] else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind(bind)
        except OSError:
            sock.close()
            raise
        return cls(sock, **kwargs)

    @property
    def local_address(self) -> Any:
        """The bound address (``getsockname()``)."""
        return self.sock.getsockname()  # type: ignore[attr-defined]

    @property
    def established(self) -> bool:
        """A session is confirmed (data can be sent and is accepted)."""
        return self._session is not None

    def since_last_rx_s(self) -> float | None:
        """Seconds since a packet last authenticated from the peer (None if never)."""
        if self._last_rx_ns is None:
            return None
        return (self.clock.now_ns() - self._last_rx_ns) * 1e-9

    @property
    def session_id(self) -> int:
        """The current session's id (0 if none)."""
        return self._session.session_id if self._session is not None else 0

    def close(self) -> None:
        """Close the socket (send ``BYE`` first if you want the peer to know)."""
        self.sock.close()

    def __enter__(self) -> Endpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _reset_peer_state(self) -> None:
        self._peer_send_ns = 0
        self._peer_recv_ns: int | None = None
        self._rx_count = 0
        self._qdelay = QueueDelayEstimator()

    def poll(self) -> list[Received]:
        """Read every pending datagram (up to ``max_drain``) and return the accepted data packets.

        Handshake messages are handled here; rejected datagrams are counted
        (:meth:`stats`) and the last rejection kept in ``last_drop``.  The
        master (re)sends its ``HELLO`` from here while no session exists.
        """
        now = self.clock.now_ns()
        if self._initiator is not None and (
            self._session is None or self._last_rx_ns is None or now - self._last_rx_ns >= self._timeout_ns
        ) and (self._last_hello_ns is None or now - self._last_hello_ns >= self._retry_ns):
            self._last_hello_ns = now
            self._transmit(self._initiator.hello(now), MsgType.HELLO)
        out: list[Received] = []
        clock = self.clock
        for _ in range(self._max_drain):
            try:
                datagram, addr = self.sock.recvfrom(_RECV_BYTES)
            except BlockingIOError:
                break
            except OSError:  # e.g. ICMP port unreachable reported on a later call
                self._recv_errors += 1
                continue
            # stamp each datagram when it is read: a stall inside this loop must not
            # make a packet look received before it was sent (one such sample would
            # set the queuing-delay estimator's base delay too low for a minute)
            now = clock.now_ns()
            try:
                got = self._handle(datagram, addr, now)
            except PacketRejected as exc:
                self._drops[exc.reason] += 1
                self.last_drop = exc
                continue
            if got is not None:
                out.append(got)
        return out

    def _handle(self, datagram: bytes, addr: Any, now: int) -> Received | None:
        header = unpack_header(datagram)
        mtype = header.type
        if mtype in HANDSHAKE_TYPES:
            self._handshake(datagram, header, addr, now)
            return None
        session = self._session
        if session is None or header.session_id != session.session_id:
            pending = self._pending
            if pending is None or header.session_id != pending.session_id:
                raise PacketRejected(Drop.SESSION, f"unknown session id {header.session_id:#x}")
            session = pending
        if addr != session.peer:
            raise PacketRejected(Drop.SOURCE, f"session {header.session_id:#x} belongs to {session.peer}, "
                                              f"datagram from {addr}")
        plain, stale = session.open(datagram, header)
        if session is self._pending:  # key confirmation: the new session replaces the old one
            self._session, self._pending = session, None
            self._sessions += 1
            self._reset_peer_state()
        self._rx_count = (self._rx_count + 1) & U32
        self._last_rx_ns = now
        self._on_timing(header, now)
        body = decode_body(mtype, plain)
        if stale and not self._accept_stale:
            raise PacketRejected(Drop.STALE, f"sequence {header.seq} is older than one already accepted")
        self._accepted[mtype] += 1
        return Received(mtype, body, header.seq, header.send_time_ns, now, stale)

    def _on_timing(self, header: Header, now: int) -> None:
        if header.seq >= (self._session.window.highest if self._session else 0):
            self._peer_send_ns = header.send_time_ns
            self._peer_recv_ns = now
        self._qdelay.on_packet(now, header.send_time_ns)
        rtt = None
        if header.flags & _ECHO:
            rtt = now - header.echo_time_ns - 1000 * header.echo_hold_us
            if rtt >= 0:
                self._rtt_ns.append(rtt)
            else:
                rtt = None
        if self.controller is not None and header.flags & _REPORT:
            self.controller.on_feedback(now, rtt, header.rx_count, header.rx_highest_seq32,
                                        header.rx_qdelay_us * 1000)

    def _handshake(self, datagram: bytes, header: Header, addr: Any, now: int) -> None:
        if header.type == _HELLO:
            if self._responder is None:
                raise PacketRejected(Drop.UNEXPECTED, "the master does not answer HELLO")
            welcome, pending = self._responder.on_hello(datagram, header, addr, now, window=self._window)
            self._pending = pending
            self._transmit(welcome, MsgType.WELCOME, addr)
            self._accepted[_HELLO] += 1
            return
        if self._initiator is None:
            raise PacketRejected(Drop.UNEXPECTED, "the slave does not take WELCOME")
        if addr != self.peer:
            raise PacketRejected(Drop.SOURCE, f"WELCOME from {addr}, expected the peer {self.peer}")
        self._session = self._initiator.on_welcome(datagram, header, addr, window=self._window)
        self._last_rx_ns = now
        self._sessions += 1
        self._reset_peer_state()
        self._accepted[int(MsgType.WELCOME)] += 1

    def _transmit(self, datagram: bytes, mtype: int, addr: Any = None) -> bool:
        try:
            self.sock.sendto(datagram, self.peer if addr is None else addr)
        except OSError:  # a full buffer or an unreachable peer: a loss, not a crash
            self._send_errors += 1
            return False
        self._sent[mtype] += 1
        return True

    def send(self, mtype: int, body: Body = None, *, paced: bool = True) -> bool:
        """Seal and send one data message.

        Parameters
        ----------
        mtype : MsgType
            ``COMMAND``, ``STATE``, ``HEARTBEAT``, ``ESTOP`` or ``BYE``.
        body : Command, State, Reasoned or None
            The body for the type.
        paced : bool, default True
            Ask the rate controller whether this tick may send (the receiver's
            predictors fill the ticks in between); ``ESTOP``/``BYE`` should
            pass ``paced=False``.

        Returns
        -------
        bool
            Whether a datagram left: False with no session, when paced out,
            or on a socket error (counted).

        Raises
        ------
        ProtocolError
            If ``body`` does not fit ``mtype`` (a bug of the caller).
        """
        session = self._session
        if session is None or mtype in HANDSHAKE_TYPES:
            return False
        now = self.clock.now_ns()
        if paced and self.controller is not None and not self.controller.due(now):
            self._paced_out += 1
            return False
        plain = encode_body(mtype, body)
        flags = 0
        echo = hold = 0
        if self._peer_recv_ns is not None:
            flags = _ECHO_REPORT
            echo = self._peer_send_ns
            hold = saturate_u32((now - self._peer_recv_ns) // 1000)
        datagram = session.seal(mtype, flags, plain, now, echo, hold, self._rx_count,
                                session.window.highest & U32, self._qdelay.qdelay_us_u32())
        addr = self.peer if self.role == "master" else session.peer
        return self._transmit(datagram, mtype, addr)

    def rtt_percentiles_ms(self) -> dict[str, float | None]:
        """RTT p50/p99 (ms) over the samples kept; None without samples."""
        if not self._rtt_ns:
            return {"p50": None, "p99": None}
        r = np.fromiter(self._rtt_ns, dtype=np.float64) * 1e-6
        return {"p50": float(np.percentile(r, 50)), "p99": float(np.percentile(r, 99))}

    def snapshot(self) -> dict[str, Any]:
        """Cheap live metrics (a log or a view once a second; :meth:`stats` sorts every RTT sample).

        ``accepted``, ``dropped`` (by group), ``sent``, ``paced_out``, the latest
        ``rtt_ms`` (None without a sample), ``qdelay_ms``, ``since_rx_s`` and the
        rate controller's ``rate`` metrics.
        """
        drops = self._drops
        last = self._rtt_ns[-1] * 1e-6 if self._rtt_ns else None
        return {
            "established": self.established,
            "accepted": sum(v for k, v in self._accepted.items() if k not in HANDSHAKE_TYPES),
            "dropped": {group: sum(drops[r] for r in reasons) for group, reasons in DROP_GROUPS.items()},
            "sent": sum(self._sent.values()),
            "paced_out": self._paced_out,
            "rtt_ms": last,
            "qdelay_ms": self._qdelay.qdelay_ns * 1e-6,
            "since_rx_s": self.since_last_rx_s(),
            "rate": self.controller.metrics() if self.controller is not None else None,
        }

    def stats(self) -> dict[str, Any]:
        """Counts and link metrics, JSON-ready.

        ``dropped`` groups the reasons as the runtime reports them (``auth``,
        ``replay``, ``malformed``, ``source``, ``session``); ``dropped_by_reason``
        has every :class:`Drop` code.
        """
        drops = self._drops
        return {
            "role": self.role,
            "established": self.established,
            "sessions": self._sessions,
            "accepted": sum(v for k, v in self._accepted.items() if k not in HANDSHAKE_TYPES),
            "accepted_by_type": {MsgType(k).name.lower(): v for k, v in self._accepted.items()},
            "dropped": {group: sum(drops[r] for r in reasons) for group, reasons in DROP_GROUPS.items()},
            "dropped_by_reason": {k.name.lower(): v for k, v in drops.items()},
            "sent": sum(self._sent.values()),
            "sent_by_type": {MsgType(k).name.lower(): v for k, v in self._sent.items()},
            "paced_out": self._paced_out,
            "send_errors": self._send_errors,
            "recv_errors": self._recv_errors,
            "rtt_ms": self.rtt_percentiles_ms(),
            "qdelay_ms": self._qdelay.qdelay_ns * 1e-6,
            "rate": self.controller.metrics() if self.controller is not None else None,
        }
