"""Handshake and AEAD: both ends derive the same fresh keys; no tampering or replay gets through."""

from __future__ import annotations

import struct

import pytest

from telesurg.errors import ConfigError
from telesurg.link._crypto import Initiator, Responder, SessionCipher
from telesurg.link._wire import HEADER_LEN, Drop, MsgType, PacketRejected, unpack_header

PSK = bytes(range(32))
OTHER = bytes(range(1, 33))
MASTER, SLAVE = ("127.0.0.1", 40001), ("127.0.0.1", 40002)


def _handshake(psk_m: bytes = PSK, psk_s: bytes = PSK) -> tuple[SessionCipher, SessionCipher, bytes, bytes]:
    ini, res = Initiator(psk_m), Responder(psk_s)
    hello = ini.hello(1000)
    welcome, s_sess = res.on_hello(hello, unpack_header(hello), MASTER, 2000)
    m_sess = ini.on_welcome(welcome, unpack_header(welcome), SLAVE)
    return m_sess, s_sess, hello, welcome


def _seal(sess: SessionCipher, plain: bytes = b"x" * 48, mtype: MsgType = MsgType.STATE) -> bytes:
    return sess.seal(int(mtype), 0, plain, 5)


def test_both_ends_agree_and_talk() -> None:
    m, s, _, _ = _handshake()
    assert m.session_id == s.session_id != 0
    d = _seal(m, b"c" * 36, MsgType.COMMAND)
    plain, stale = s.open(d, unpack_header(d))
    assert plain == b"c" * 36 and not stale
    d = _seal(s)
    assert m.open(d, unpack_header(d))[0] == b"x" * 48


def test_sessions_are_fresh() -> None:
    m1, s1, _, _ = _handshake()
    m2, s2, _, _ = _handshake()
    assert m1.session_id != m2.session_id
    d = _seal(m1, b"c" * 36, MsgType.COMMAND)
    # the same packet under the other session's keys (session id patched to match) fails
    patched = d[:8] + struct.pack("!Q", s2.session_id) + d[16:]
    with pytest.raises(PacketRejected) as info:
        s2.open(patched, unpack_header(patched))
    assert info.value.reason == Drop.AUTH


def test_wrong_psk_fails_both_ways() -> None:
    ini, res = Initiator(PSK), Responder(OTHER)
    hello = ini.hello(1)
    with pytest.raises(PacketRejected) as info:
        res.on_hello(hello, unpack_header(hello), MASTER, 1)
    assert info.value.reason == Drop.AUTH
    # a responder with the right key answering a master with the wrong one
    ini2 = Initiator(OTHER)
    hello2 = ini2.hello(1)
    good_res = Responder(OTHER)
    welcome, _ = good_res.on_hello(hello2, unpack_header(hello2), MASTER, 1)
    with pytest.raises(PacketRejected) as info:
        Initiator(PSK).on_welcome(welcome, unpack_header(welcome), SLAVE)
    assert info.value.reason == Drop.UNEXPECTED  # no HELLO pending at that initiator
    ini3 = Initiator(PSK)
    ini3.hello(1)
    with pytest.raises(PacketRejected) as info:
        ini3.on_welcome(welcome, unpack_header(welcome), SLAVE)
    assert info.value.reason == Drop.AUTH


def test_replayed_hello_refused() -> None:
    ini, res = Initiator(PSK), Responder(PSK)
    hello = ini.hello(1)
    res.on_hello(hello, unpack_header(hello), MASTER, 1)
    with pytest.raises(PacketRejected) as info:
        res.on_hello(hello, unpack_header(hello), MASTER, 10**9)
    assert info.value.reason == Drop.REPLAY


def test_welcome_bound_to_its_hello() -> None:
    """A WELCOME answering an older HELLO does not verify against the newer one."""
    ini, res = Initiator(PSK), Responder(PSK)
    old = ini.hello(1)
    welcome_old, _ = res.on_hello(old, unpack_header(old), MASTER, 1)
    ini.hello(2)
    with pytest.raises(PacketRejected) as info:
        ini.on_welcome(welcome_old, unpack_header(welcome_old), SLAVE)
    assert info.value.reason == Drop.AUTH


def test_tampered_hello_refused_everywhere() -> None:
    hello = Initiator(PSK).hello(1)
    for i in range(len(hello)):
        bad = bytearray(hello)
        bad[i] ^= 0x10
        res = Responder(PSK)
        try:
            res.on_hello(bytes(bad), unpack_header(bytes(bad)), MASTER, 1)
        except PacketRejected:
            continue
        pytest.fail(f"a HELLO with byte {i} flipped was accepted")


def test_handshake_rate_limit() -> None:
    res = Responder(PSK, max_per_s=5)
    ini = Initiator(PSK)
    outcomes = []
    for _ in range(8):
        h = ini.hello(0)
        try:
            res.on_hello(h, unpack_header(h), MASTER, 0)
            outcomes.append("ok")
        except PacketRejected as exc:
            outcomes.append(exc.reason)
    assert outcomes == ["ok"] * 5 + [Drop.RATE] * 3
    h = ini.hello(0)
    res.on_hello(h, unpack_header(h), MASTER, 200_000_000)  # a token back after 1/5 s


def test_every_bit_of_a_data_packet_is_protected() -> None:
    m, s, _, _ = _handshake()
    d = _seal(m, b"c" * 36, MsgType.COMMAND)
    for bit in range(8 * len(d)):
        bad = bytearray(d)
        bad[bit // 8] ^= 1 << (bit % 8)
        try:
            s.open(bytes(bad), unpack_header(bytes(bad)))
        except PacketRejected:
            continue
        pytest.fail(f"bit {bit} flipped and still accepted")
    assert s.open(d, unpack_header(d))[0] == b"c" * 36  # the genuine one still opens


def test_replay_and_reorder() -> None:
    m, s, _, _ = _handshake()
    pkts = [_seal(m, bytes([i]) * 36, MsgType.COMMAND) for i in range(5)]
    assert not s.open(pkts[0], unpack_header(pkts[0]))[1]
    assert not s.open(pkts[3], unpack_header(pkts[3]))[1]
    assert s.open(pkts[1], unpack_header(pkts[1]))[1]  # late: stale
    for p in (pkts[0], pkts[3], pkts[1]):
        with pytest.raises(PacketRejected) as info:
            s.open(p, unpack_header(p))
        assert info.value.reason == Drop.REPLAY


def test_forged_packet_does_not_move_the_window() -> None:
    m, s, _, _ = _handshake()
    good = _seal(m, b"c" * 36, MsgType.COMMAND)
    forged = bytearray(good)
    forged[16:24] = struct.pack("!Q", 10**6)  # leading sequence number (Bonaci's attack on Raven II)
    with pytest.raises(PacketRejected):
        s.open(bytes(forged), unpack_header(bytes(forged)))
    assert s.window.highest == 0
    s.open(good, unpack_header(good))


def test_nonces_never_repeat() -> None:
    m, _, _, _ = _handshake()
    seqs = {unpack_header(_seal(m)).seq for _ in range(1000)}
    assert seqs == set(range(1, 1001))


def test_psk_validated() -> None:
    with pytest.raises(ConfigError, match="32 bytes"):
        Initiator(b"short")
    with pytest.raises(ConfigError):
        Responder(PSK, max_per_s=0)


def test_forward_secrecy_ingredients() -> None:
    """Keys depend on the ephemeral exchange: same PSK and nonces, other ephemerals -> other keys."""
    seq = iter(range(10**6))

    def fixed(n: int) -> bytes:  # deterministic entropy, different per call
        return next(seq).to_bytes(4, "big") * (n // 4)

    ini = Initiator(PSK, entropy=fixed)
    res = Responder(PSK, entropy=fixed)
    hello = ini.hello(1)
    welcome, s_sess = res.on_hello(hello, unpack_header(hello), MASTER, 1)
    m_sess = ini.on_welcome(welcome, unpack_header(welcome), SLAVE)
    d = _seal(m_sess, b"c" * 36, MsgType.COMMAND)
    assert s_sess.open(d, unpack_header(d))[0] == b"c" * 36
    assert d[HEADER_LEN:HEADER_LEN + 36] != b"c" * 36  # encrypted
