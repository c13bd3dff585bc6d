"""Security of the link: a one-round-trip PSK + X25519 handshake and per-packet AEAD.

Every primitive comes from ``cryptography`` (HKDF-SHA256, HMAC-SHA256, X25519,
ChaCha20-Poly1305); nothing here is home-made but the composition, which
follows the pattern of WireGuard and Noise ``NNpsk0`` in one round trip:

1. The master sends ``HELLO``: a fresh 32-byte nonce ``n_m``, a fresh X25519
   public key ``e_m`` and ``HMAC(K_mac, header || n_m || e_m)``, where
   ``K_mac = HKDF(PSK, info="telesurg/1 handshake")``.  The MAC proves the
   master holds the PSK.
2. The slave checks the MAC, drops a nonce it has seen (an exact replay) and
   answers ``WELCOME`` with a new random session id (in its header), its own
   ``n_s``, ``e_s`` and ``HMAC(K_mac, HELLO || header || n_s || e_s)``: proof
   that it holds the PSK, bound to this very ``HELLO``.
3. Both derive ``k_m2s || k_s2m = HKDF(IKM = PSK || X25519(e, E), salt = n_m || n_s,
   info = "telesurg/1 session" || session_id || e_m || e_s)``.  Fresh nonces and
   ephemeral keys make every session's keys new, so a recorded session cannot
   be replayed into a new one; the ephemeral exchange gives forward secrecy, so
   a stolen PSK does not decrypt old sessions.

The slave keeps its current session until the master's first data packet
under the new keys authenticates (key confirmation), so a replayed or forged
``HELLO`` cannot take a running session away.

Data packets are sealed with ChaCha20-Poly1305 under the direction's key, the
56-byte header as associated data, and the 96-bit nonce ``direction (u32) ||
seq (u64)``: sequence numbers only increase within a session and every
session has fresh keys, so a (key, nonce) pair is never reused.
"""

from __future__ import annotations

import secrets
import struct
from collections import OrderedDict
from collections.abc import Callable

from cryptography.exceptions import InvalidSignature, InvalidTag
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives import hmac as _hmac
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from telesurg.errors import ConfigError

from ._replay import ReplayWindow
from ._wire import (
    BODY_LEN,
    HEADER_LEN,
    KEY_LEN,
    MAC_LEN,
    NONCE_LEN,
    TAG_LEN,
    Drop,
    Header,
    MsgType,
    PacketRejected,
    pack_header,
    pack_header_fields,
    split_handshake,
)

__all__ = ["Initiator", "Responder", "SessionCipher", "mac_key"]

Entropy = Callable[[int], bytes]

#: Direction codes in the AEAD nonce.
MASTER_TO_SLAVE = 0
SLAVE_TO_MASTER = 1

_NONCE = struct.Struct("!IQ")
_SESSION_ID = struct.Struct("!Q")
_PSK_LEN = 32


def _check_psk(psk: bytes) -> bytes:
    if not isinstance(psk, bytes | bytearray):
        raise ConfigError(f"the pre-shared key must be {_PSK_LEN} bytes, found a {type(psk).__name__}")
    if len(psk) != _PSK_LEN:
        raise ConfigError(f"the pre-shared key must be {_PSK_LEN} bytes, found {len(psk)}")
    return bytes(psk)


def mac_key(psk: bytes) -> bytes:
    """``K_mac``: the handshake MAC key derived from the PSK (HKDF-SHA256)."""
    return HKDF(algorithm=hashes.SHA256(), length=32, salt=None, info=b"telesurg/1 handshake").derive(
        _check_psk(psk)
    )


def _mac(key: bytes, data: bytes) -> bytes:
    h = _hmac.HMAC(key, hashes.SHA256())
    h.update(data)
    return h.finalize()


def _mac_ok(key: bytes, data: bytes, tag: bytes) -> bool:
    h = _hmac.HMAC(key, hashes.SHA256())
    h.update(data)
    try:
        h.verify(tag)  # constant time
    except InvalidSignature:
        return False
    return True


def _session_keys(
    psk: bytes, shared: bytes, n_m: bytes, n_s: bytes, e_m: bytes, e_s: bytes, session_id: int
) -> tuple[bytes, bytes]:
    okm = HKDF(
        algorithm=hashes.SHA256(), length=2 * KEY_LEN, salt=n_m + n_s,
        info=b"telesurg/1 session" + _SESSION_ID.pack(session_id) + e_m + e_s,
    ).derive(psk + shared)
    return okm[:KEY_LEN], okm[KEY_LEN:]


def _ephemeral(entropy: Entropy) -> tuple[X25519PrivateKey, bytes]:
    private = X25519PrivateKey.from_private_bytes(entropy(KEY_LEN))
    return private, private.public_key().public_bytes_raw()


def _handshake_header(mtype: MsgType, session_id: int, now_ns: int, echo_ns: int = 0) -> bytes:
    return pack_header(Header(int(mtype), 0, BODY_LEN[mtype], session_id, 0, now_ns, echo_ns))


class SessionCipher:
    """Seal and open the data packets of one session, with its anti-replay window.

    Parameters
    ----------
    session_id : int
    send_key, recv_key : bytes
        32-byte ChaCha20-Poly1305 keys of the two directions.
    send_direction : int
        ``MASTER_TO_SLAVE`` (0) for the master, ``SLAVE_TO_MASTER`` (1) for the slave.
    peer : tuple
        The peer's socket address; data from any other address is dropped.
    window : int, default 1024
    """

    __slots__ = ("session_id", "peer", "seq", "window", "_send", "_recv", "_send_dir", "_recv_dir")

    def __init__(
        self, session_id: int, send_key: bytes, recv_key: bytes, send_direction: int,
        peer: tuple, *, window: int = 1024,
    ) -> None:
        self.session_id = session_id
        self.peer = peer
        self.seq = 0
        self.window = ReplayWindow(window)
        self._send = ChaCha20Poly1305(send_key)
        self._recv = ChaCha20Poly1305(recv_key)
        self._send_dir = send_direction
        self._recv_dir = 1 - send_direction

    def seal(
        self, mtype: int, flags: int, plain: bytes, send_time_ns: int, echo_time_ns: int = 0,
        echo_hold_us: int = 0, rx_count: int = 0, rx_highest_seq32: int = 0, rx_qdelay_us: int = 0,
    ) -> bytes:
        """Seal one data message under the next sequence number; return the datagram.

        The header fields are those of :class:`~telesurg.link.Header` (the
        session id, sequence number and body length are filled in here).
        """
        seq = self.seq = self.seq + 1
        head = pack_header_fields(
            mtype, flags, len(plain) + TAG_LEN, self.session_id, seq, send_time_ns, echo_time_ns,
            echo_hold_us, rx_count, rx_highest_seq32, rx_qdelay_us,
        )
        return head + self._send.encrypt(_NONCE.pack(self._send_dir, seq), plain, head)

    def open(self, datagram: bytes, header: Header) -> tuple[bytes, bool]:
        """Authenticate and decrypt a data datagram whose header has been checked.

        Returns
        -------
        plain : bytes
            The body.
        stale : bool
            Its sequence number is below the highest accepted (a reordered packet).

        Raises
        ------
        PacketRejected
            ``REPLAY`` (seen, or older than the window: checked before the
            tag, so cheaply) or ``AUTH`` (the tag does not verify).
        """
        seq = header.seq
        if not self.window.check(seq):
            raise PacketRejected(Drop.REPLAY, f"sequence {seq} already accepted or older than the window "
                                              f"(highest {self.window.highest})")
        try:
            plain = self._recv.decrypt(_NONCE.pack(self._recv_dir, seq), datagram[HEADER_LEN:],
                                       datagram[:HEADER_LEN])
        except InvalidTag:
            raise PacketRejected(Drop.AUTH, "authentication tag does not verify") from None
        stale = seq < self.window.highest
        self.window.update(seq)
        return plain, stale


class Initiator:
    """The master's side of the handshake.

    Parameters
    ----------
    psk : bytes
        The 32-byte pre-shared key.
    entropy : callable, default :func:`secrets.token_bytes`
    """

    def __init__(self, psk: bytes, *, entropy: Entropy = secrets.token_bytes) -> None:
        self._psk = _check_psk(psk)
        self._mac_key = mac_key(self._psk)
        self._entropy = entropy
        self._pending: tuple[bytes, bytes, bytes, X25519PrivateKey] | None = None

    def hello(self, now_ns: int) -> bytes:
        """A new ``HELLO`` (fresh nonce and ephemeral key; forgets any earlier one)."""
        nonce = self._entropy(NONCE_LEN)
        private, public = _ephemeral(self._entropy)
        head = _handshake_header(MsgType.HELLO, 0, now_ns)
        signed = head + nonce + public
        datagram = signed + _mac(self._mac_key, signed)
        self._pending = (datagram, nonce, public, private)
        return datagram

    def on_welcome(self, datagram: bytes, header: Header, peer: tuple, *, window: int = 1024) -> SessionCipher:
        """Check a ``WELCOME`` and derive the session.

        Raises
        ------
        PacketRejected
            ``UNEXPECTED`` (no ``HELLO`` pending), ``SESSION`` (session id 0)
            or ``AUTH`` (the MAC does not verify against the pending ``HELLO``).
        """
        if self._pending is None:
            raise PacketRejected(Drop.UNEXPECTED, "WELCOME without a pending HELLO")
        hello, n_m, e_m, private = self._pending
        if header.session_id == 0:
            raise PacketRejected(Drop.SESSION, "WELCOME must carry a non-zero session id")
        body = split_handshake(datagram[HEADER_LEN:])
        if not _mac_ok(self._mac_key, hello + datagram[: HEADER_LEN + NONCE_LEN + KEY_LEN], body.mac):
            raise PacketRejected(Drop.AUTH, "WELCOME MAC does not verify (wrong key, or not an answer "
                                            "to this HELLO)")
        try:
            shared = private.exchange(X25519PublicKey.from_public_bytes(body.public_key))
        except ValueError:
            raise PacketRejected(Drop.MALFORMED, "WELCOME carries a degenerate X25519 key") from None
        k_m2s, k_s2m = _session_keys(self._psk, shared, n_m, body.nonce, e_m, body.public_key,
                                     header.session_id)
        self._pending = None
        return SessionCipher(header.session_id, k_m2s, k_s2m, MASTER_TO_SLAVE, peer, window=window)


class Responder:
    """The slave's side of the handshake.

    Parameters
    ----------
    psk : bytes
    entropy : callable, default :func:`secrets.token_bytes`
    max_per_s : float, default 20
        Handshakes answered per second at most (a token bucket of the same
        depth); more are dropped as ``RATE``.
    remember : int, default 4096
        ``HELLO`` nonces remembered to drop exact replays.
    """

    def __init__(
        self, psk: bytes, *, entropy: Entropy = secrets.token_bytes, max_per_s: float = 20.0,
        remember: int = 4096,
    ) -> None:
        if not max_per_s > 0:
            raise ConfigError(f"max_per_s must be > 0, found {max_per_s!r}")
        self._psk = _check_psk(psk)
        self._mac_key = mac_key(self._psk)
        self._entropy = entropy
        self._rate = float(max_per_s)
        self._tokens = float(max_per_s)
        self._last_ns: int | None = None
        self._seen: OrderedDict[bytes, None] = OrderedDict()
        self._remember = int(remember)

    def _take_token(self, now_ns: int) -> bool:
        if self._last_ns is not None:
            self._tokens = min(self._rate, self._tokens + (now_ns - self._last_ns) * 1e-9 * self._rate)
        self._last_ns = now_ns
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True

    def on_hello(
        self, datagram: bytes, header: Header, peer: tuple, now_ns: int, *, window: int = 1024
    ) -> tuple[bytes, SessionCipher]:
        """Check a ``HELLO``; return the ``WELCOME`` to send and the pending session.

        Raises
        ------
        PacketRejected
            ``SESSION`` (non-zero session id), ``AUTH`` (MAC), ``REPLAY`` (a
            nonce already seen) or ``RATE`` (over the handshake rate).
        """
        if header.session_id != 0:
            raise PacketRejected(Drop.SESSION, f"HELLO must carry session id 0, found {header.session_id}")
        signed_len = HEADER_LEN + NONCE_LEN + KEY_LEN
        body = split_handshake(datagram[HEADER_LEN:])
        if len(body.mac) != MAC_LEN or not _mac_ok(self._mac_key, datagram[:signed_len], body.mac):
            raise PacketRejected(Drop.AUTH, "HELLO MAC does not verify (the sender lacks the pre-shared key)")
        if body.nonce in self._seen:
            raise PacketRejected(Drop.REPLAY, "HELLO nonce already seen (a replayed handshake)")
        if not self._take_token(now_ns):
            raise PacketRejected(Drop.RATE, f"more than {self._rate:g} handshakes per second")
        self._seen[body.nonce] = None
        if len(self._seen) > self._remember:
            self._seen.popitem(last=False)
        try:
            peer_key = X25519PublicKey.from_public_bytes(body.public_key)
            private, public = _ephemeral(self._entropy)
            shared = private.exchange(peer_key)
        except ValueError:
            raise PacketRejected(Drop.MALFORMED, "HELLO carries a degenerate X25519 key") from None
        session_id = 0
        while session_id == 0:
            (session_id,) = _SESSION_ID.unpack(self._entropy(8))
        nonce = self._entropy(NONCE_LEN)
        head = _handshake_header(MsgType.WELCOME, session_id, now_ns, header.send_time_ns)
        signed = head + nonce + public
        welcome = signed + _mac(self._mac_key, datagram + signed)
        k_m2s, k_s2m = _session_keys(self._psk, shared, body.nonce, nonce, body.public_key, public, session_id)
        return welcome, SessionCipher(session_id, k_s2m, k_m2s, SLAVE_TO_MASTER, peer, window=window)
