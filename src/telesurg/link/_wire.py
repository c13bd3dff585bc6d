"""The wire format: a fixed 56-byte header, then a fixed body per message type (``docs/link.md``).

Pure functions, no sockets, no keys.  Every integer is big-endian (network
order); every float is IEEE-754 float32, as Experiment 1's ``bitflip`` model
assumes.  The header travels in clear, authenticated as the AEAD's associated
data; data bodies travel encrypted, followed by a 16-byte Poly1305 tag;
handshake bodies travel in clear and end in a 32-byte HMAC-SHA256
(:mod:`telesurg.link._crypto`).

Header (56 bytes)
-----------------
======  ====  ==================  ==================================================
offset  size  field               meaning
======  ====  ==================  ==================================================
0       2     magic               ``b"TS"``
2       1     version             :data:`VERSION` (1)
3       1     type                :class:`MsgType`
4       2     flags               :class:`Flag` bits; unknown bits are malformed
6       2     body_len            bytes after the header (tag or MAC included)
8       8     session_id          0 in ``HELLO``; chosen by the slave in ``WELCOME``
16      8     seq                 per session and direction, from 1, +1 per packet
24      8     send_time_ns        sender's monotonic clock
32      8     echo_time_ns        the peer's last ``send_time_ns`` received
40      4     echo_hold_us        µs since that packet was received (saturating)
44      4     rx_count            the peer's packets accepted so far (mod 2**32)
48      4     rx_highest_seq32    low 32 bits of the highest peer seq accepted
52      4     rx_qdelay_us        this end's queuing-delay estimate of the peer's
                                  packets (one-way, LEDBAT style), µs (saturating)
======  ====  ==================  ==================================================

RTT without synchronised clocks (as NTP and BTP do): the receiver of a packet
whose ``ECHO`` flag is set computes ``now - echo_time_ns - 1000 * echo_hold_us``
on its own clock.  ``REPORT`` marks the three ``rx_*`` fields as valid.

Bodies (plaintext): ``COMMAND`` (master → slave, 36 bytes) and ``STATE``
(slave → master, 48 bytes) are the float32 fields of :class:`Command` and
:class:`State` in order, then their u32 fields; ``HEARTBEAT`` is empty;
``ESTOP`` and ``BYE`` carry ``reason`` (u32, < 65536); ``HELLO`` and
``WELCOME`` (96 bytes, clear) a 32-byte nonce, a 32-byte X25519 public key and
a 32-byte HMAC-SHA256.

Decoding checks everything that can be checked (length, magic, version, type,
flags, body length for the type, and after authentication every field: finite
floats within :data:`MAX_ABS`, a unit quaternion, known bits and states) and
raises :class:`PacketRejected` with a :class:`Drop` reason code.
"""

from __future__ import annotations

import math
import struct
from enum import IntEnum, IntFlag
from typing import NamedTuple

from telesurg.errors import ProtocolError

__all__ = [
    "BODY_LEN",
    "Button",
    "Command",
    "Drop",
    "DROP_GROUPS",
    "Flag",
    "HEADER_LEN",
    "Header",
    "MAGIC",
    "MAX_ABS",
    "MsgType",
    "PacketRejected",
    "Reason",
    "SafetyState",
    "State",
    "Status",
    "TAG_LEN",
    "VERSION",
    "decode_body",
    "encode_body",
    "pack_header",
    "pack_header_fields",
    "unpack_header",
]

MAGIC = b"TS"
VERSION = 1
HEADER_LEN = 56
TAG_LEN = 16
MAC_LEN = 32
NONCE_LEN = 32
KEY_LEN = 32
#: Largest magnitude any float field may carry (mm, N, N·m, rad): beyond it the
#: value is not a measurement but a fault, and the packet is malformed.
MAX_ABS = 1.0e6
#: Largest norm error of the orientation quaternion (float32 keeps ~1e-7).
QUAT_TOL = 1.0e-4

U32 = 0xFFFFFFFF

_HEADER = struct.Struct("!2sBBHHQQQQIIII")


class MsgType(IntEnum):
    """Message types (header offset 3)."""

    HELLO = 1
    WELCOME = 2
    COMMAND = 16
    STATE = 17
    HEARTBEAT = 18
    ESTOP = 19
    BYE = 20


class Flag(IntFlag):
    """Header flags (offset 4)."""

    ECHO = 1
    """``echo_time_ns``/``echo_hold_us`` are valid."""
    REPORT = 2
    """``rx_count``/``rx_highest_seq32``/``rx_qdelay_us`` are valid."""


KNOWN_FLAGS = int(Flag.ECHO | Flag.REPORT)


class Button(IntFlag):
    """The operator's buttons in a ``COMMAND``."""

    ENABLE = 1
    """The operator holds the device: the slave may follow."""
    CLUTCH = 2
    """Clutch pressed: the master moves without moving the slave."""
    REARM = 4
    """Explicit re-arm request after a latched fault."""


KNOWN_BUTTONS = int(Button.ENABLE | Button.CLUTCH | Button.REARM)


class SafetyState(IntEnum):
    """The slave's safety state in a ``STATE`` (the supervisor's states)."""

    IDLE = 0
    FRESH = 1
    PREDICTING = 2
    HOLD = 3
    RETRACT = 4
    FAULT = 5


class Status(IntFlag):
    """Status bits of a ``STATE``."""

    SENSOR_OK = 1
    AT_DEPTH_LIMIT = 2
    AT_FORCE_LIMIT = 4
    COMMAND_PREDICTED = 8
    IN_CAVITY = 16
    """The tool tip is through the wall, in the cavity (what the endoscope shows)."""


KNOWN_STATUS = int(Status.SENSOR_OK | Status.AT_DEPTH_LIMIT | Status.AT_FORCE_LIMIT | Status.COMMAND_PREDICTED
                   | Status.IN_CAVITY)


class Drop(IntEnum):
    """Why a received datagram was dropped (every one is counted, none acted on)."""

    TRUNCATED = 1
    """Shorter than a header."""
    MAGIC = 2
    VERSION = 3
    TYPE = 4
    FLAGS = 5
    LENGTH = 6
    """Body length disagrees with the datagram or the type."""
    SESSION = 7
    """Unknown session id (not the current or pending session)."""
    AUTH = 8
    """Tag or MAC does not verify."""
    REPLAY = 9
    """Duplicate, replayed or older than the anti-replay window."""
    MALFORMED = 10
    """Authentic, but a field is out of contract (non-finite, not a unit quaternion, …)."""
    SOURCE = 11
    """From an address other than the session's peer."""
    UNEXPECTED = 12
    """A valid message this end does not take in its present state."""
    RATE = 13
    """A handshake over the rate limit."""
    STALE = 14
    """Authentic, but older than a packet already accepted (a reordered or held-back packet)."""


#: Reason codes grouped as the runtime's JSON reports them.
DROP_GROUPS: dict[str, tuple[Drop, ...]] = {
    "auth": (Drop.AUTH,),
    "replay": (Drop.REPLAY, Drop.STALE),
    "malformed": (Drop.TRUNCATED, Drop.MAGIC, Drop.TYPE, Drop.FLAGS, Drop.LENGTH, Drop.MALFORMED),
    "source": (Drop.SOURCE,),
    "session": (Drop.SESSION, Drop.VERSION, Drop.UNEXPECTED, Drop.RATE),
}

Reason = Drop


class PacketRejected(ProtocolError):
    """A datagram was rejected; ``reason`` says why.

    Parameters
    ----------
    reason : Drop
    detail : str
        What was expected and what was found.
    """

    def __init__(self, reason: Drop, detail: str) -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason.name.lower()}: {detail}")


class Header(NamedTuple):
    """The 56-byte header, decoded (see the module table)."""

    type: int
    flags: int
    body_len: int
    session_id: int
    seq: int
    send_time_ns: int
    echo_time_ns: int = 0
    echo_hold_us: int = 0
    rx_count: int = 0
    rx_highest_seq32: int = 0
    rx_qdelay_us: int = 0


_new_header = tuple.__new__  # a NamedTuple from a tuple of the right length, without _make's checks


class Command(NamedTuple):
    """``COMMAND`` body: tool-tip pose in the port frame (unit quaternion), the wrist roll, the :class:`Button` bits."""

    x_mm: float
    y_mm: float
    z_mm: float
    qw: float
    qx: float
    qy: float
    qz: float
    roll_rad: float
    buttons: int

    @property
    def position_mm(self) -> tuple[float, float, float]:
        return (self.x_mm, self.y_mm, self.z_mm)

    @property
    def orientation_wxyz(self) -> tuple[float, float, float, float]:
        return (self.qw, self.qx, self.qy, self.qz)


class State(NamedTuple):
    """``STATE`` body: sensed wrench, the tip (port frame), tracking error, :class:`SafetyState` and :class:`Status`."""

    fx_N: float
    fy_N: float
    fz_N: float
    tx_Nm: float
    ty_Nm: float
    tz_Nm: float
    x_mm: float
    y_mm: float
    depth_mm: float
    tracking_error_mm: float
    safety_state: int
    status: int

    @property
    def force_N(self) -> tuple[float, float, float]:
        return (self.fx_N, self.fy_N, self.fz_N)

    @property
    def torque_Nm(self) -> tuple[float, float, float]:
        return (self.tx_Nm, self.ty_Nm, self.tz_Nm)

    @property
    def tip_mm(self) -> tuple[float, float, float]:
        """Tool-tip position in the port frame (``depth_mm`` is its ``z``)."""
        return (self.x_mm, self.y_mm, self.depth_mm)


class Reasoned(NamedTuple):
    """``ESTOP`` / ``BYE`` body."""

    reason: int


class Handshake(NamedTuple):
    """``HELLO`` / ``WELCOME`` body (clear): nonce, X25519 public key, MAC."""

    nonce: bytes
    public_key: bytes
    mac: bytes


_COMMAND = struct.Struct("!8fI")
_STATE = struct.Struct("!10fII")
_REASON = struct.Struct("!I")
_HANDSHAKE_BODY = NONCE_LEN + KEY_LEN + MAC_LEN

#: Plaintext body length of each type.
PLAIN_LEN: dict[int, int] = {
    MsgType.HELLO: _HANDSHAKE_BODY,
    MsgType.WELCOME: _HANDSHAKE_BODY,
    MsgType.COMMAND: _COMMAND.size,
    MsgType.STATE: _STATE.size,
    MsgType.HEARTBEAT: 0,
    MsgType.ESTOP: _REASON.size,
    MsgType.BYE: _REASON.size,
}
HANDSHAKE_TYPES = frozenset((int(MsgType.HELLO), int(MsgType.WELCOME)))
#: Body length on the wire of each type (data bodies carry a tag).
BODY_LEN: dict[int, int] = {
    t: n if t in HANDSHAKE_TYPES else n + TAG_LEN for t, n in PLAIN_LEN.items()
}


def pack_header(h: Header) -> bytes:
    """The 56 header bytes of ``h`` (fields assumed in range: the sender's own values)."""
    return _HEADER.pack(MAGIC, VERSION, *h)


def pack_header_fields(
    mtype: int, flags: int, body_len: int, session_id: int, seq: int, send_time_ns: int, echo_time_ns: int,
    echo_hold_us: int, rx_count: int, rx_highest_seq32: int, rx_qdelay_us: int,
) -> bytes:
    """:func:`pack_header` from the fields themselves (the sending hot path: no tuple built)."""
    return _HEADER.pack(MAGIC, VERSION, mtype, flags, body_len, session_id, seq, send_time_ns, echo_time_ns,
                        echo_hold_us, rx_count, rx_highest_seq32, rx_qdelay_us)


def unpack_header(datagram: bytes) -> Header:
    """Decode and check the header of a received datagram.

    Checks length, magic, version, type, flags and that ``body_len`` matches
    both the datagram and the type.  Says nothing about authenticity.

    Raises
    ------
    PacketRejected
        ``TRUNCATED``, ``MAGIC``, ``VERSION``, ``TYPE``, ``FLAGS`` or ``LENGTH``.
    """
    n = len(datagram)
    if n < HEADER_LEN:
        raise PacketRejected(Drop.TRUNCATED, f"expected at least {HEADER_LEN} bytes, found {n}")
    (magic, version, mtype, flags, body_len, session_id, seq, send_ns, echo_ns, hold_us,
     rx_count, rx_high, rx_q) = _HEADER.unpack_from(datagram)
    if magic != MAGIC:
        raise PacketRejected(Drop.MAGIC, f"expected magic {MAGIC!r}, found {magic!r}")
    if version != VERSION:
        raise PacketRejected(Drop.VERSION, f"expected version {VERSION}, found {version}")
    expected = BODY_LEN.get(mtype)
    if expected is None:
        raise PacketRejected(Drop.TYPE, f"unknown message type {mtype}")
    if flags & ~KNOWN_FLAGS:
        raise PacketRejected(Drop.FLAGS, f"unknown flag bits 0x{flags & ~KNOWN_FLAGS:04x}")
    if body_len != n - HEADER_LEN or body_len != expected:
        raise PacketRejected(
            Drop.LENGTH,
            f"{MsgType(mtype).name} expects a {expected}-byte body, header says {body_len}, "
            f"datagram has {n - HEADER_LEN}",
        )
    return _new_header(Header, (mtype, flags, body_len, session_id, seq, send_ns, echo_ns, hold_us, rx_count,
                                rx_high, rx_q))


def encode_body(mtype: int, body: Command | State | Reasoned | None) -> bytes:
    """Plaintext body of a data message (``COMMAND``, ``STATE``, ``HEARTBEAT``, ``ESTOP``, ``BYE``).

    Raises
    ------
    ProtocolError
        If the body does not fit its type (the sender's own bug: never sent).
    """
    try:
        if mtype == MsgType.COMMAND and isinstance(body, Command):
            return _COMMAND.pack(*body)
        if mtype == MsgType.STATE and isinstance(body, State):
            return _STATE.pack(*body)
        if mtype == MsgType.HEARTBEAT and body is None:
            return b""
        if mtype in (MsgType.ESTOP, MsgType.BYE) and isinstance(body, Reasoned):
            return _REASON.pack(body.reason)
    except struct.error as exc:
        raise ProtocolError(f"cannot encode {MsgType(mtype).name}: {exc}") from None
    raise ProtocolError(f"message type {mtype} cannot carry a {type(body).__name__} body")


def _float_error(values: tuple, names: tuple[str, ...]) -> None:
    """Raise for the first float field that is not finite with ``|x| <= MAX_ABS`` (the slow path)."""
    for name, v in zip(names, values, strict=False):
        if not -MAX_ABS <= v <= MAX_ABS:  # also false for NaN
            raise PacketRejected(Drop.MALFORMED, f"{name} must be finite and |x| <= {MAX_ABS:g}, found {v!r}")


def _in_range(values: tuple) -> bool:
    """Every value finite and within ``MAX_ABS`` (three C calls: ``NaN != NaN`` catches NaN)."""
    total = sum(values)
    return total == total and -MAX_ABS <= min(values) and max(values) <= MAX_ABS


_T_COMMAND, _T_STATE, _T_HEARTBEAT = int(MsgType.COMMAND), int(MsgType.STATE), int(MsgType.HEARTBEAT)
_T_REASONED = (int(MsgType.ESTOP), int(MsgType.BYE))


def decode_body(mtype: int, plain: bytes) -> Command | State | Reasoned | None:
    """Decode and check an authenticated data body (plaintext, tag removed).

    Raises
    ------
    PacketRejected
        ``LENGTH`` or ``MALFORMED``, saying which field and what was found.
    """
    try:
        if mtype == _T_COMMAND:
            values = _COMMAND.unpack(plain)
            if not _in_range(values):  # the buttons (<= 7 when valid) ride along
                _float_error(values, Command._fields)
            _, _, _, w, x, y, z, _, buttons = values
            norm2 = w * w + x * x + y * y + z * z
            if not abs(norm2 - 1.0) <= 2.0 * QUAT_TOL:
                raise PacketRejected(Drop.MALFORMED,
                                     f"orientation must be a unit quaternion, norm {math.sqrt(norm2)!r}")
            if buttons & ~KNOWN_BUTTONS:
                raise PacketRejected(Drop.MALFORMED, f"unknown button bits 0x{buttons & ~KNOWN_BUTTONS:x}")
            return _new_header(Command, values)
        if mtype == _T_STATE:
            values = _STATE.unpack(plain)
            floats = values[:10]
            if not _in_range(floats):
                _float_error(floats, State._fields)
            safety, status = values[10], values[11]
            if safety > SafetyState.FAULT:
                raise PacketRejected(Drop.MALFORMED, f"unknown safety state {safety}")
            if status & ~KNOWN_STATUS:
                raise PacketRejected(Drop.MALFORMED, f"unknown status bits 0x{status & ~KNOWN_STATUS:x}")
            return _new_header(State, values)
        if mtype == _T_HEARTBEAT:
            if plain:
                raise PacketRejected(Drop.LENGTH, f"HEARTBEAT has no body, found {len(plain)} bytes")
            return None
        if mtype in _T_REASONED:
            (reason,) = _REASON.unpack(plain)
            if reason > 0xFFFF:
                raise PacketRejected(Drop.MALFORMED, f"reason code must be < 65536, found {reason}")
            return Reasoned(reason)
    except struct.error:
        raise PacketRejected(Drop.LENGTH, f"body of {len(plain)} bytes for type {mtype}") from None
    raise PacketRejected(Drop.TYPE, f"type {mtype} has no data body")


def split_handshake(body: bytes) -> Handshake:
    """Split a clear ``HELLO``/``WELCOME`` body (length already checked)."""
    return Handshake(body[:NONCE_LEN], body[NONCE_LEN : NONCE_LEN + KEY_LEN], body[NONCE_LEN + KEY_LEN :])


def saturate_u32(x: int) -> int:
    """``x`` clipped to [0, 2**32 - 1] (for the µs fields)."""
    return 0 if x < 0 else (U32 if x > U32 else x)
