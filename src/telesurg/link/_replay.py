"""Sliding anti-replay window, after RFC 6479 (IPsec anti-replay without bit shifting).

A ring of ``n`` 64-bit blocks; the window covers at least ``(n - 1) * 64``
sequence numbers below the highest accepted.  Advancing the window clears the
blocks it passes instead of shifting a bitmap, so an update costs O(1) in the
common case (the next sequence number) and at most ``n`` block writes.

The check runs *before* authentication (cheap rejection of duplicates and old
packets) and the update only *after* it, so a forged packet cannot move the
window (RFC 6479, section 2; RFC 4303, section 3.4.3).
"""

from __future__ import annotations

from telesurg.errors import ConfigError

__all__ = ["ReplayWindow"]

_BLOCK_BITS = 64
_BLOCK_SHIFT = 6
_BIT_MASK = 63


class ReplayWindow:
    """Which sequence numbers have been accepted, within a sliding window.

    Parameters
    ----------
    window : int, default 1024
        Sequence numbers kept below the highest accepted one; a multiple of 64,
        >= 64.  At 1 kHz, 1024 is about a second of reordering.

    Notes
    -----
    Sequence numbers start at 1; 0 is never accepted.
    """

    __slots__ = ("window", "_ring", "_n", "_top")

    def __init__(self, window: int = 1024) -> None:
        if not isinstance(window, int) or window < _BLOCK_BITS or window % _BLOCK_BITS:
            raise ConfigError(f"window must be a multiple of 64 and >= 64, found {window!r}")
        self.window = window
        self._n = window // _BLOCK_BITS + 1  # one redundant block (RFC 6479)
        self._ring = [0] * self._n
        self._top = 0

    @property
    def highest(self) -> int:
        """Highest accepted sequence number (0 before any)."""
        return self._top

    def check(self, seq: int) -> bool:
        """Whether ``seq`` is new and within the window (does not record it)."""
        if seq <= 0:
            return False
        if seq > self._top:
            return True
        if seq + self.window <= self._top:
            return False
        return not (self._ring[(seq >> _BLOCK_SHIFT) % self._n] >> (seq & _BIT_MASK)) & 1

    def update(self, seq: int) -> None:
        """Record ``seq`` as accepted (after it authenticated; call :meth:`check` first)."""
        ring, n = self._ring, self._n
        if seq > self._top:
            cur = self._top >> _BLOCK_SHIFT
            new = seq >> _BLOCK_SHIFT
            for i in range(min(new - cur, n)):
                ring[(cur + 1 + i) % n] = 0
            self._top = seq
        ring[(seq >> _BLOCK_SHIFT) % n] |= 1 << (seq & _BIT_MASK)
