"""Wire format: exact round trips, and every malformed header or body rejected with its reason."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from telesurg.link._wire import (
    BODY_LEN,
    HEADER_LEN,
    MAGIC,
    MAX_ABS,
    TAG_LEN,
    VERSION,
    Command,
    Drop,
    Flag,
    Header,
    MsgType,
    PacketRejected,
    Reasoned,
    SafetyState,
    State,
    decode_body,
    encode_body,
    pack_header,
    unpack_header,
)

u8 = st.integers(0, 2**8 - 1)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
f32 = st.floats(-MAX_ABS, MAX_ABS, width=32, allow_nan=False, allow_infinity=False)


def f32_exact(x: float) -> float:
    return float(np.float32(x))


@st.composite
def unit_quaternions(draw: st.DrawFn) -> tuple[float, float, float, float]:
    v = draw(st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4))
    n = math.sqrt(sum(x * x for x in v))
    if n < 0.1:
        return (1.0, 0.0, 0.0, 0.0)
    return tuple(f32_exact(x / n) for x in v)  # type: ignore[return-value]


commands = st.builds(
    lambda p, q, roll, b: Command(*p, *q, roll, b),
    st.tuples(f32, f32, f32), unit_quaternions(), f32, st.integers(0, 7),
)
states = st.builds(
    lambda w, xy, d, e, s, status: State(*w, *xy, d, e, s, status),
    st.tuples(f32, f32, f32, f32, f32, f32), st.tuples(f32, f32), f32, f32, st.sampled_from(list(SafetyState)),
    st.integers(0, 31),
)
data_types = [MsgType.COMMAND, MsgType.STATE, MsgType.HEARTBEAT, MsgType.ESTOP, MsgType.BYE]


@given(commands)
def test_command_round_trip_exact(cmd: Command) -> None:
    assert decode_body(MsgType.COMMAND, encode_body(MsgType.COMMAND, cmd)) == cmd


@given(states)
def test_state_round_trip_exact(s: State) -> None:
    assert decode_body(MsgType.STATE, encode_body(MsgType.STATE, s)) == s


@given(st.integers(0, 0xFFFF), st.sampled_from([MsgType.ESTOP, MsgType.BYE]))
def test_reason_round_trip(reason: int, mtype: MsgType) -> None:
    assert decode_body(mtype, encode_body(mtype, Reasoned(reason))) == Reasoned(reason)


def test_heartbeat_is_empty() -> None:
    assert encode_body(MsgType.HEARTBEAT, None) == b""
    assert decode_body(MsgType.HEARTBEAT, b"") is None


@given(st.sampled_from(list(MsgType)), st.integers(0, 3), u64, u64, u64, u64, u32, u32, u32, u32)
def test_header_round_trip_exact(mtype, flags, sid, seq, t, echo, hold, rxc, rxh, rxq) -> None:  # noqa: ANN001
    h = Header(int(mtype), flags, BODY_LEN[mtype], sid, seq, t, echo, hold, rxc, rxh, rxq)
    raw = pack_header(h)
    assert len(raw) == HEADER_LEN
    assert unpack_header(raw + bytes(BODY_LEN[mtype])) == h


def test_layout_offsets() -> None:
    """The documented offsets (DESIGN.md's table) hold."""
    h = Header(MsgType.COMMAND, 3, BODY_LEN[MsgType.COMMAND], 0x0102030405060708, 9, 10, 11, 12, 13, 14, 15)
    raw = pack_header(h)
    assert raw[0:2] == MAGIC and raw[2] == VERSION and raw[3] == MsgType.COMMAND
    assert struct.unpack_from("!H", raw, 4)[0] == 3
    assert struct.unpack_from("!H", raw, 6)[0] == 36 + TAG_LEN
    assert struct.unpack_from("!QQQQ", raw, 8) == (0x0102030405060708, 9, 10, 11)
    assert struct.unpack_from("!IIII", raw, 40) == (12, 13, 14, 15)


def _datagram(mtype: MsgType = MsgType.STATE) -> bytearray:
    h = Header(int(mtype), int(Flag.ECHO), BODY_LEN[mtype], 7, 1, 2)
    return bytearray(pack_header(h) + bytes(BODY_LEN[mtype]))


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda d: d[:10], Drop.TRUNCATED),
        (lambda d: b"", Drop.TRUNCATED),
        (lambda d: b"XS" + d[2:], Drop.MAGIC),
        (lambda d: d[:2] + bytes([2]) + d[3:], Drop.VERSION),
        (lambda d: d[:3] + bytes([99]) + d[4:], Drop.TYPE),
        (lambda d: d[:4] + b"\x00\x04" + d[6:], Drop.FLAGS),
        (lambda d: d[:-1], Drop.LENGTH),
        (lambda d: d + b"\x00", Drop.LENGTH),
        (lambda d: d[:6] + b"\x00\x10" + d[8:], Drop.LENGTH),
        (lambda d: d[:3] + bytes([MsgType.COMMAND]) + d[4:], Drop.LENGTH),  # a STATE body under a COMMAND type
    ],
)
def test_malformed_headers_rejected(mutate, reason: Drop) -> None:  # noqa: ANN001
    with pytest.raises(PacketRejected) as info:
        unpack_header(bytes(mutate(_datagram())))
    assert info.value.reason == reason
    assert info.value.detail  # says what was expected and found


def _cmd(**kw: float) -> Command:
    base = dict(x_mm=1.0, y_mm=2.0, z_mm=3.0, qw=1.0, qx=0.0, qy=0.0, qz=0.0, roll_rad=0.1, buttons=1)
    base.update(kw)
    return Command(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "bad",
    [
        _cmd(x_mm=float("nan")), _cmd(z_mm=float("inf")), _cmd(y_mm=2 * MAX_ABS), _cmd(qw=0.9),
        _cmd(qw=0.0), _cmd(buttons=8), _cmd(roll_rad=float("-inf")),
    ],
)
def test_malformed_command_fields_rejected(bad: Command) -> None:
    plain = struct.pack("!8fI", *bad)
    with pytest.raises(PacketRejected) as info:
        decode_body(MsgType.COMMAND, plain)
    assert info.value.reason == Drop.MALFORMED


@pytest.mark.parametrize(("field", "value"), [(0, float("nan")), (6, 1e9), (9, float("inf")), (10, 6),
                                               (11, 1 << 5)])
def test_malformed_state_fields_rejected(field: int, value: float) -> None:
    v: list[float] = [0.0] * 10 + [1, 1]
    v[field] = value
    plain = struct.pack("!10fII", *v)
    with pytest.raises(PacketRejected) as info:
        decode_body(MsgType.STATE, plain)
    assert info.value.reason == Drop.MALFORMED


def test_reason_out_of_range_rejected() -> None:
    with pytest.raises(PacketRejected) as info:
        decode_body(MsgType.ESTOP, struct.pack("!I", 70000))
    assert info.value.reason == Drop.MALFORMED


def test_encode_rejects_wrong_body_type() -> None:
    from telesurg.errors import ProtocolError

    with pytest.raises(ProtocolError, match="cannot carry"):
        encode_body(MsgType.COMMAND, State(*([0.0] * 10), 0, 0))
    with pytest.raises(ProtocolError, match="cannot encode"):
        encode_body(MsgType.COMMAND, _cmd(buttons=-1))


def test_float32_on_the_wire() -> None:
    """A float64 value is carried as the nearest float32."""
    cmd = _cmd(x_mm=0.1)
    got = decode_body(MsgType.COMMAND, encode_body(MsgType.COMMAND, cmd))
    assert isinstance(got, Command)
    assert got.x_mm == f32_exact(0.1) != 0.1
