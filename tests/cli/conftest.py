"""Running the ``telesurg`` command in-process, as a user's shell would."""

from __future__ import annotations

import sys

import pytest

from telesurg.cli import main


def run(argv: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> tuple[int, str, str]:
    """``telesurg ARGV…``: the exit status, stdout and stderr."""
    monkeypatch.setattr(sys, "argv", ["telesurg", *argv])
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err
