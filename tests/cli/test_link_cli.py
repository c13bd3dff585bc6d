"""``telesurg netem`` and ``telesurg flood``: the contract scripts rely on, through real processes on loopback."""

from __future__ import annotations

import inspect
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

import telesurg
from telesurg.cli._link_cli import netem
from telesurg.link._netem import DEFAULT_OUTAGE_AT_S, DEFAULT_QUEUE_BYTES

from .conftest import run as _run

READY = re.compile(r"listening on (\S+):(\d+),")


def _env() -> dict[str, str]:
    """The child imports the same telesurg as this test, installed or not."""
    src = str(Path(telesurg.__file__).resolve().parents[1])
    env = dict(os.environ)
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


class Cli:
    """``telesurg ARGS`` in a child process; stderr read line by line on a thread."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", "from telesurg.cli import main; main()", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line)
            self.lines.put(line)

    def ready_port(self, timeout_s: float = 30.0) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            m = READY.search(line)
            if m:
                return int(m.group(2))
        raise AssertionError(f"no ready line; stderr: {''.join(self.stderr)!r}")

    def finish(self, timeout_s: float = 15.0) -> tuple[int, str, str]:
        assert self.proc.stdout is not None
        code = self.proc.wait(timeout=timeout_s)
        out = self.proc.stdout.read()
        self._reader.join(timeout=2.0)
        return code, out, "".join(self.stderr)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5.0)
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None:
                pipe.close()


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(3.0)
    return s


@pytest.fixture
def sockets() -> Iterator[tuple[socket.socket, socket.socket]]:
    """(master, slave) on 127.0.0.1."""
    made = (_udp(), _udp())
    try:
        yield made
    finally:
        for s in made:
            s.close()


@pytest.fixture
def cli_procs() -> Iterator[list[Cli]]:
    made: list[Cli] = []
    try:
        yield made
    finally:
        for c in made:
            c.kill()


def test_netem_relays_both_ways_and_prints_json_at_exit(sockets, cli_procs) -> None:
    master, slave = sockets
    cli = Cli("netem", "--listen", "127.0.0.1:0", "--forward", f"127.0.0.1:{slave.getsockname()[1]}",
              "--delay-ms", "2", "--duration-s", "1", "--json")
    cli_procs.append(cli)
    port = cli.ready_port()
    for i in range(5):
        master.sendto(b"cmd%d" % i, ("127.0.0.1", port))
        data, relay = slave.recvfrom(2048)
        assert data == b"cmd%d" % i
        slave.sendto(b"state%d" % i, relay)
        data, source = master.recvfrom(2048)
        assert data == b"state%d" % i and source == ("127.0.0.1", port)
    code, out, err = cli.finish()
    assert code == 0, err
    stats = json.loads(out)  # stdout is the JSON object alone
    for direction in ("to_slave", "to_master"):
        s = stats[direction]
        assert (s["in"], s["out"], s["lost"], s["corrupted"], s["queue_drops"]) == (5, 5, 0, 0, 0)
    assert stats["listen"] == f"127.0.0.1:{port}"
    assert "Traceback" not in err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_netem_stops_cleanly_on_a_signal(sig: signal.Signals, sockets, cli_procs) -> None:
    _, slave = sockets
    cli = Cli("netem", "--listen", "127.0.0.1:0", "--forward", f"127.0.0.1:{slave.getsockname()[1]}",
              "--loss", "0.5", "--capacity-bps", "125000", "--json")
    cli_procs.append(cli)
    cli.ready_port()
    t0 = time.monotonic()
    cli.proc.send_signal(sig)
    code, out, err = cli.finish(timeout_s=5.0)
    assert code == 0 and time.monotonic() - t0 < 3.0
    assert "Traceback" not in err and "Aborted" not in err
    stats = json.loads(out)
    assert stats["to_slave"]["in"] == 0 and stats["queues"]["to_slave"]["capacity_Bps"] == 125000


def test_netem_human_output_goes_to_stderr(sockets, cli_procs) -> None:
    _, slave = sockets
    cli = Cli("netem", "--listen", "127.0.0.1:0", "--forward", f"localhost:{slave.getsockname()[1]}",
              "--duration-s", "0.2")
    cli_procs.append(cli)
    cli.ready_port()
    code, out, err = cli.finish()
    assert code == 0 and out == ""
    assert "to_slave: in 0, out 0" in err and "cross traffic: in 0" in err


def test_flood_command_sends_to_localhost(cli_procs) -> None:
    rx = _udp()
    try:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        cli = Cli("flood", "--target", f"localhost:{rx.getsockname()[1]}", "--rate-pps", "200",
                  "--size-bytes", "32", "--duration-s", "0.25", "--json")
        cli_procs.append(cli)
        code, out, err = cli.finish()
        assert code == 0, err
        result = json.loads(out)
        assert 45 <= result["sent"] <= 50 and result["bytes"] == 32 * result["sent"]
        assert result["target"] == f"localhost:{rx.getsockname()[1]}"
        rx.settimeout(0.5)
        got = 0
        while got < result["sent"]:
            assert len(rx.recv(2048)) == 32
            got += 1
    finally:
        rx.close()




@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["flood", "--target", "8.8.8.8:53", "--rate-pps", "10", "--size-bytes", "10", "--duration-s", "1"],
         "refusing target '8.8.8.8'"),
        (["flood", "--target", "192.168.1.1:9", "--rate-pps", "10", "--size-bytes", "10", "--duration-s", "1"],
         "only loopback addresses"),
        (["flood", "--target", "10.0.0.1:9", "--rate-pps", "10", "--size-bytes", "10", "--duration-s", "1", "--json"],
         "found 10.0.0.1"),
        (["flood", "--target", "127.0.0.1:9", "--rate-pps", "1e6", "--size-bytes", "10", "--duration-s", "1"],
         "rate_pps must be in (0, 200000]"),
        (["flood", "--target", "[bold]x:9", "--rate-pps", "10", "--size-bytes", "10", "--duration-s", "1"],
         "found '[bold]x:9'"),  # printed literally, not eaten as markup
        (["netem", "--listen", "nowhere", "--forward", "127.0.0.1:9"], "--listen: expected HOST:PORT"),
        (["netem", "--listen", "127.0.0.1:0", "--forward", "127.0.0.1:0"], "--forward: expected a port in 1-65535"),
        (["netem", "--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9", "--capacity-bps", "0"],
         "--capacity-bps: expected a number in (0, inf), found 0"),
        (["netem", "--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9", "--loss", "1.5"], "--loss: expected"),
        (["netem", "--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9", "--bottleneck", "up"],
         "--bottleneck: expected both, to_slave or to_master"),
        (["netem", "--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9", "--duration-s", "-1"],
         "--duration-s: expected"),
    ],
)
def test_bad_input_is_one_error_line_and_exit_2(argv, message, capsys, monkeypatch) -> None:
    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("a socket was created for refused input")

    monkeypatch.setattr(socket, "socket", forbidden)
    code, out, err = _run(argv, capsys, monkeypatch)
    assert code == 2 and out == ""
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], err


def test_cli_defaults_are_the_library_defaults() -> None:
    params = inspect.signature(netem).parameters
    assert params["outage_at_s"].default == DEFAULT_OUTAGE_AT_S
    assert params["queue_bytes"].default == DEFAULT_QUEUE_BYTES
