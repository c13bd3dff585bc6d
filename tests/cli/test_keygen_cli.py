"""``telesurg keygen``: a 0600 key, never overwritten without --force."""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest

from telesurg.link import load_keyfile

from .conftest import run


def test_keygen(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    key = tmp_path / "link.key"
    code, out, _ = run(["keygen", str(key), "--json"], capsys, monkeypatch)
    assert code == 0
    assert json.loads(out) == {"keyfile": str(key), "mode": "0600"}
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    first = load_keyfile(key)
    code, out, err = run(["keygen", str(key)], capsys, monkeypatch)
    assert code == 2 and out == "" and "--force" in err and err.startswith("error:")
    assert load_keyfile(key) == first
    code, _, _ = run(["keygen", str(key), "--force"], capsys, monkeypatch)
    assert code == 0 and load_keyfile(key) != first


def test_keygen_names_shown_literally(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    key = tmp_path / "k[red]x[bold].key"
    code, _, err = run(["keygen", str(key)], capsys, monkeypatch)
    assert code == 0 and "k[red]x[bold].key" in err
    missing = tmp_path / "no[/x]dir" / "k.key"
    code, _, err = run(["keygen", str(missing)], capsys, monkeypatch)
    assert code == 2 and "no[/x]dir" in err and err.startswith("error:")
