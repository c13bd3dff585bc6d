"""Pre-shared key files: created 0600, never overwritten by accident, refused when exposed."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from telesurg.errors import ConfigError
from telesurg.link._keyfile import generate_keyfile, load_keyfile


def test_generate_then_load(tmp_path: Path) -> None:
    p = generate_keyfile(tmp_path / "k.psk", entropy=lambda n: bytes(range(n)))
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert load_keyfile(p) == bytes(range(32))
    assert [f.name for f in tmp_path.iterdir()] == ["k.psk"]  # no temp file left


def test_mode_0600_even_with_a_permissive_umask(tmp_path: Path) -> None:
    old = os.umask(0)
    try:
        p = generate_keyfile(tmp_path / "k")
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o600


def test_refuses_overwrite_without_force(tmp_path: Path) -> None:
    p = generate_keyfile(tmp_path / "k")
    before = p.read_bytes()
    with pytest.raises(ConfigError, match="--force"):
        generate_keyfile(p)
    assert p.read_bytes() == before
    generate_keyfile(p, force=True)
    assert p.read_bytes() != before


def test_refuses_to_replace_a_non_file(tmp_path: Path) -> None:
    d = tmp_path / "dir"
    d.mkdir()
    with pytest.raises(ConfigError, match="not a regular file"):
        generate_keyfile(d, force=True)
    target = tmp_path / "real"
    target.write_text("keep me")
    link = tmp_path / "link"
    link.symlink_to(target)
    with pytest.raises(ConfigError, match="not a regular file"):
        generate_keyfile(link, force=True)
    assert target.read_text() == "keep me"


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o620, 0o602])
def test_load_refuses_exposed_key(tmp_path: Path, mode: int) -> None:
    p = generate_keyfile(tmp_path / "k")
    p.chmod(mode)
    with pytest.raises(ConfigError, match="chmod 600"):
        load_keyfile(p)


@pytest.mark.parametrize(
    "content",
    [b"", b"telesurg-psk-1 abcd\n", b"telesurg-psk-1 " + b"zz" * 32, b"other-format " + b"00" * 32,
     b"\xff\xfe" * 10, b"telesurg-psk-1 " + b"00" * 200],
)
def test_load_refuses_bad_content(tmp_path: Path, content: bytes) -> None:
    p = tmp_path / "k"
    p.write_bytes(content)
    p.chmod(0o600)
    with pytest.raises(ConfigError, match=str(p)):
        load_keyfile(p)


def test_load_refuses_missing_and_symlink(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="keygen"):
        load_keyfile(tmp_path / "nope")
    p = generate_keyfile(tmp_path / "k")
    link = tmp_path / "l"
    link.symlink_to(p)
    with pytest.raises(ConfigError, match="symlinks"):
        load_keyfile(link)
    with pytest.raises(ConfigError, match="regular"):
        load_keyfile("/dev/null")
