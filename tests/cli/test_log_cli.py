"""``telesurg log summary|export``: JSON contracts, literal file names and one-line errors.

The commands are registered on a fresh typer app (as the lead's ``_app.py`` will
do with :func:`register_log_commands`), run through the real ``main()`` error
handler.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import typer

import telesurg.cli._app as cli_app
from telesurg._clock import SimClock
from telesurg.cli._log_cli import register_log_commands
from telesurg.data import read_csv
from telesurg.teleop._log import SessionLog, summarize

MS = 1_000_000


def write_session(path: Path, peak_fz_N: float = 5.0) -> None:
    """A slave log: 300 ms at 1 kHz of an insertion, one safety transition."""
    clock = SimClock()
    with SessionLog(path, process="slave", clock=clock, fsync=False) as log:
        for i in range(300):
            t = (i + 1) * MS
            clock.set(t)
            fz = peak_fz_N * math.sin(math.pi * i / 299)
            log.command(t, (0.0, 0.0, 0.1 * i), (1.0, 0.0, 0.0, 0.0), 0, False)
            log.tip_pose(t, (0.0, 0.0, 0.1 * i + 0.05), (1.0, 0.0, 0.0, 0.0))
            log.wrench(t, (0.0, 0.0, fz), (0.0, 0.0, 0.0), 0.1 * i)
            if i == 100:
                log.safety(t, "FRESH", "PREDICTING", "command stale")


@pytest.fixture
def run(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]):  # type: ignore[no-untyped-def]
    app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)

    @app.callback()
    def _root() -> None:
        """Test app holding only the log commands."""

    register_log_commands(app)
    monkeypatch.setattr(cli_app, "app", app)

    def invoke(*argv: str) -> tuple[int, str, str]:
        monkeypatch.setattr(sys, "argv", ["telesurg", *argv])
        code = 0
        try:
            cli_app.main()
        except SystemExit as exc:
            code = int(exc.code or 0)
        out, err = capsys.readouterr()
        return code, out, err

    return invoke


def test_summary_json_is_summarize(run, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "slave.mcap"
    write_session(path)
    code, out, _ = run("log", "summary", str(path), "--json")
    assert code == 0
    assert json.loads(out) == summarize(path)
    assert json.loads(out)["tracking_rms_mm"] == pytest.approx(0.05)


def test_summary_prints_file_names_literally(run, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "[bold]run [x].mcap"
    write_session(path)
    code, out, err = run("log", "summary", str(path))
    assert code == 0 and out == ""  # human output goes to stderr
    assert str(path) in err
    assert "FRESH -> PREDICTING" in err and "command stale" in err and "tracking RMS" in err


def test_export_json_and_csv(run, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    path, out_csv = tmp_path / "slave.mcap", tmp_path / "[x] demo.csv"
    write_session(path)
    code, out, _ = run("log", "export", str(path), str(out_csv), "--demo-id", "s7", "--json")
    assert code == 0
    res = json.loads(out)
    assert res["demo"] == "s7" and res["n_samples"] == 300 and res["out"] == str(out_csv)
    demo = read_csv(out_csv)[0]
    assert demo.demo_id == "s7" and demo.n_samples == 300
    np.testing.assert_allclose(demo.position_mm[:, 2], 0.1 * np.arange(300) + 0.05, atol=1e-9)
    code, _, err = run("log", "export", str(path), str(out_csv))
    assert code == 0 and str(out_csv) in err and "300 samples" in err


@pytest.mark.parametrize(
    ("content", "message"), [(b"", "empty"), (b"not a log\n", "not an MCAP file"), (b"\x89MCAP0\r\n\x01", "header")]
)
def test_bad_file_is_one_error_line(run, tmp_path: Path, content: bytes, message: str) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "[red]bad [x].mcap"
    path.write_bytes(content)
    for argv in (("log", "summary", str(path)), ("log", "export", str(path), str(tmp_path / "o.csv"))):
        code, out, err = run(*argv)
        assert code == 2 and out == ""
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and str(path) in lines[0] and message in lines[0]
    assert not (tmp_path / "o.csv").exists()


def test_export_without_contact_is_an_error(run, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "air.mcap"
    write_session(path, peak_fz_N=0.2)
    code, _, err = run("log", "export", str(path), str(tmp_path / "air.csv"))
    assert code == 2 and "never touches the tissue" in err
    assert not (tmp_path / "air.csv").exists()


def test_log_help(run) -> None:  # type: ignore[no-untyped-def]
    code, out, _ = run("log", "--help")
    assert code == 0 and "summary" in out and "export" in out
