"""Hostile input (issue 15): the writer never replaces what it must not; text prints literally; JSON never fails."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from telesurg._atomic import atomic_open, writable_target
from telesurg.cli._app import main


def _write(path: Path, text: str = "new\n", **kw) -> None:  # noqa: ANN003
    with atomic_open(path, "w", **kw) as fh:
        fh.write(text)


def test_a_symlink_is_followed_to_its_file_and_stays_a_link(tmp_path: Path) -> None:
    target = tmp_path / "real.json"
    target.write_text("old\n")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    _write(link)
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text() == "new\n"


def test_a_fifo_is_refused_and_left_alone(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(OSError, match="not a regular file"):
        _write(fifo)
    assert fifo.is_fifo()
    assert [p.name for p in tmp_path.iterdir()] == ["pipe"]  # no temporary file left


def test_a_link_to_a_fifo_is_refused_too(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    link = tmp_path / "out.json"
    link.symlink_to(fifo)
    with pytest.raises(OSError, match="not a regular file"):
        _write(link)
    assert link.is_symlink() and fifo.is_fifo()


def test_a_device_is_refused_without_touching_it() -> None:
    with pytest.raises(OSError, match="not a regular file"):
        writable_target("/dev/null")
    assert Path("/dev/null").is_char_device()


def test_a_directory_is_refused(tmp_path: Path) -> None:
    with pytest.raises(IsADirectoryError):
        _write(tmp_path)


def test_an_input_is_never_an_output(tmp_path: Path) -> None:
    data = tmp_path / "demos.csv"
    data.write_text("keep\n")
    alias = tmp_path / "alias.csv"
    alias.symlink_to(data)
    for out in (data, alias):
        with pytest.raises(OSError, match="also an input"):
            _write(out, inputs=[data])
    assert data.read_text() == "keep\n"


def test_fit_refuses_to_overwrite_its_demonstrations(tmp_path: Path, monkeypatch, capsys) -> None:  # noqa: ANN001
    data = tmp_path / "X.csv"
    data.write_text("demo,t_s\n")
    before = data.read_bytes()
    monkeypatch.setattr("sys.argv", ["telesurg", "fit", str(data), "-o", str(data)])
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "also an input" in err[0]
    assert data.read_bytes() == before


def test_user_text_prints_literally(tmp_path: Path, monkeypatch, capsys) -> None:  # noqa: ANN001
    """File names and values are not read as console markup (issue 15, class 3)."""
    name = str(tmp_path / "nope[/x].csv")
    monkeypatch.setattr("sys.argv", ["telesurg", "fit", name, "-o", str(tmp_path / "m.json")])
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and name in err[0]
    assert not (tmp_path / "m.json").exists()


def test_json_output_never_fails_on_a_non_finite_number(tmp_path: Path, monkeypatch, capsys) -> None:  # noqa: ANN001
    """``predict --depth 1e308 --json``: non-finite results are ``null``, not a traceback (issue 15, class 4)."""
    import json

    from telesurg.cli._common import emit

    emit({"a": [1.0, float("inf")], "b": {"c": float("nan")}, "d": (2.0,)}, True, lambda: None)
    assert json.loads(capsys.readouterr().out) == {"a": [1.0, None], "b": {"c": None}, "d": [2.0]}
