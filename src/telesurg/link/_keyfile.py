"""The pre-shared key file: one line ``telesurg-psk-1 <64 hex digits>`` (32 random bytes), mode 0600."""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from collections.abc import Callable
from pathlib import Path

from telesurg.errors import ConfigError

__all__ = ["generate_keyfile", "load_keyfile"]

_PREFIX = "telesurg-psk-1 "
_KEY_BYTES = 32
_MAX_FILE_BYTES = 256


def generate_keyfile(path: str | os.PathLike[str], *, force: bool = False,
                     entropy: Callable[[int], bytes] = secrets.token_bytes) -> Path:
    """Write a new pre-shared key to ``path`` with mode 0600, atomically.

    Parameters
    ----------
    path : path-like
    force : bool, default False
        Replace an existing key file (only a regular file is ever replaced).
    entropy : callable, default :func:`secrets.token_bytes`
        Source of the key bytes (tests inject a fixed one).

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ConfigError
        If the file exists and ``force`` is false, or it is not a regular file.
    """
    target = Path(path)
    if target.is_symlink() or (target.exists() and not target.is_file()):
        raise ConfigError(f"{target}: exists and is not a regular file; refusing to replace it")
    if target.exists() and not force:
        raise ConfigError(f"{target}: a key file already exists (use --force to replace it)")
    key = entropy(_KEY_BYTES)
    if len(key) != _KEY_BYTES:
        raise ConfigError(f"entropy gave {len(key)} bytes, expected {_KEY_BYTES}")
    directory = target.parent if str(target.parent) else Path(".")
    tmp = directory / f".{target.name}.{secrets.token_hex(6)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.fchmod(fd, 0o600)
        with open(fd, "w", encoding="ascii") as fh:
            fh.write(f"{_PREFIX}{key.hex()}\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return target


def load_keyfile(path: str | os.PathLike[str]) -> bytes:
    """Read a pre-shared key written by :func:`generate_keyfile`.

    Raises
    ------
    ConfigError
        If the file is missing, not a regular file, readable or writable by
        group or others, too long, or not of the form ``telesurg-psk-1 <hex>``.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such key file (make one with `telesurg keygen {p}`)") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot open the key file ({exc.strerror}; symlinks are refused)") from None
    with open(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{p}: expected a regular key file, found another kind of file")
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise ConfigError(
                f"{p}: key file has mode {mode:04o}, readable or writable by others; "
                f"expected 0600 (chmod 600 {p})"
            )
        raw = fh.read(_MAX_FILE_BYTES + 1)
    if len(raw) > _MAX_FILE_BYTES:
        raise ConfigError(f"{p}: expected a one-line key file, found more than {_MAX_FILE_BYTES} bytes")
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: expected ASCII text '{_PREFIX.strip()} <hex>', found binary data") from None
    hexpart = text[len(_PREFIX):] if text.startswith(_PREFIX) else None
    try:
        key = bytes.fromhex(hexpart) if hexpart is not None else b""
    except ValueError:
        key = b""
    if len(key) != _KEY_BYTES:
        raise ConfigError(
            f"{p}: expected '{_PREFIX.strip()}' and {2 * _KEY_BYTES} hex digits, found {len(text)} characters "
            "of another form"
        )
    return key
