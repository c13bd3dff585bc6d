"""Helpers of the live fault tests: the ``telesurg`` processes, a recording UDP relay, log queries.

Everything binds to loopback on ephemeral ports, every wait has a timeout and
every process or thread started here is stopped by the owner's ``close`` (the
tests call it from a ``finally`` or a fixture teardown), so a failing test
leaves nothing running.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from telesurg.teleop import SessionRecord, TopicLog

__all__ = [
    "Datagram",
    "LiveProc",
    "ProcGroup",
    "RecordingRelay",
    "SafetyEvent",
    "accepted_command_ns",
    "free_udp_port",
    "host_port",
    "last_accepted_command_ns",
    "read_status",
    "safety_events",
    "wait_until",
    "write_still_hand_csv",
]

#: A child's start-up (imports, the model, the kernels' cache) takes about 4 s here; this bounds a stuck one.
READY_TIMEOUT_S = 60.0
#: Every slave and netem runs at most this long (``--duration-s``): a child orphaned by a killed test run
#: still ends by itself.
CHILD_MAX_S = 120.0
#: How long a child may take to exit after SIGTERM (it closes its log) before it is killed.
EXIT_TIMEOUT_S = 15.0
_POLL_S = 0.01


def wait_until(predicate: Any, timeout_s: float, what: str, *, watch: tuple[LiveProc, ...] = (),
               period_s: float = _POLL_S) -> None:
    """Poll ``predicate()`` every ``period_s`` until it is true.

    Raises
    ------
    AssertionError
        Naming ``what``, after ``timeout_s``, or as soon as a process of ``watch`` has exited.
    """
    t_end = time.monotonic() + timeout_s
    while not predicate():
        for p in watch:
            if not p.alive:
                raise AssertionError(f"{p.name} exited (status {p.proc.returncode}) while waiting for {what}: "
                                     f"{p.tail()}")
        if time.monotonic() >= t_end:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(period_s)


class LiveProc:
    """One ``python -m telesurg ...`` child: stdout (its JSON) and stderr to files, a ready file.

    Parameters
    ----------
    name : str
        Used for the file names in ``workdir``.
    args : list of str
        Arguments after ``python -m telesurg`` (``--ready-file`` and ``--json`` are appended).
    workdir : Path
    """

    def __init__(self, name: str, args: list[str], workdir: Path) -> None:
        self.name = name
        self.ready_path = workdir / f"{name}.ready"
        self.stdout_path = workdir / f"{name}.stdout"
        self.stderr_path = workdir / f"{name}.stderr"
        with contextlib.suppress(FileNotFoundError):
            self.ready_path.unlink()
        self._out: IO[bytes] = open(self.stdout_path, "wb")  # noqa: SIM115 - closed in close()
        self._err: IO[bytes] = open(self.stderr_path, "wb")  # noqa: SIM115 - closed in close()
        cmd = [sys.executable, "-m", "telesurg", *args, "--ready-file", str(self.ready_path), "--json"]
        self.proc = subprocess.Popen(cmd, stdout=self._out, stderr=self._err, stdin=subprocess.DEVNULL)
        self.killed_at_ns: int | None = None
        """``time.monotonic_ns()`` just before the SIGKILL of :meth:`kill`."""

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def tail(self, n: int = 5) -> str:
        """The last lines of the child's stderr (for failure messages)."""
        with contextlib.suppress(OSError):
            lines = self.stderr_path.read_text(errors="replace").strip().splitlines()
            return " | ".join(lines[-n:]) or "(no stderr)"
        return "(no stderr)"

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> str:
        """The ``HOST:PORT`` the child bound, once its ready file is written."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            with contextlib.suppress(FileNotFoundError):
                text = self.ready_path.read_text().strip()
                if text:
                    return text
            if not self.alive:
                raise AssertionError(f"{self.name} exited with status {self.proc.returncode} before it was ready: "
                                     f"{self.tail()}")
            time.sleep(_POLL_S)
        raise AssertionError(f"{self.name} was not ready within {timeout_s:g} s: {self.tail()}")

    def send(self, sig: int) -> None:
        """Send ``sig`` to the child (it must still run)."""
        if not self.alive:
            raise AssertionError(f"{self.name} is not running (status {self.proc.returncode}): {self.tail()}")
        self.proc.send_signal(sig)

    def kill(self) -> int:
        """SIGKILL the child and wait for it; returns (and keeps) the monotonic ns just before the kill."""
        if not self.alive:
            raise AssertionError(f"{self.name} ended before it could be killed (status {self.proc.returncode}): "
                                 f"{self.tail()}")
        self.killed_at_ns = time.monotonic_ns()
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=EXIT_TIMEOUT_S)
        return self.killed_at_ns

    def stop(self, timeout_s: float = EXIT_TIMEOUT_S, *, grace_s: float = 0.0) -> dict[str, Any]:
        """Let the child end by itself for ``grace_s``, then SIGTERM it (it closes its log and prints its JSON);
        wait and return the JSON object."""
        if grace_s > 0:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=grace_s)
        if self.alive:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=EXIT_TIMEOUT_S)
            raise AssertionError(f"{self.name} did not exit within {timeout_s:g} s of SIGTERM: {self.tail()}") from None
        return self.result()

    def result(self) -> dict[str, Any]:
        """The JSON object the child printed on stdout (after it exited)."""
        self._out.flush()
        for line in reversed(self.stdout_path.read_text(errors="replace").splitlines()):
            with contextlib.suppress(json.JSONDecodeError):
                obj = json.loads(line)
                if isinstance(obj, dict):
                    return obj
        raise AssertionError(f"{self.name} printed no JSON object (status {self.proc.returncode}): {self.tail()}")

    def close(self) -> None:
        """Kill the child if it still runs, reap it, close its files (idempotent)."""
        if self.proc.poll() is None:
            self.proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=EXIT_TIMEOUT_S)
        self._out.close()
        self._err.close()


class ProcGroup:
    """The children (and relays) of one scenario, all stopped by :meth:`close`.

    Parameters
    ----------
    workdir : Path
        Where the children's files go.
    common : list of str
        Arguments given to every ``slave`` and ``master`` (the key, the model).
    """

    def __init__(self, workdir: Path, common: list[str]) -> None:
        self.workdir = workdir
        self.common = list(common)
        self.procs: list[LiveProc] = []
        self.relays: list[RecordingRelay] = []

    def start(self, name: str, args: list[str]) -> LiveProc:
        """Start ``python -m telesurg *args`` as ``name``."""
        p = LiveProc(name, args, self.workdir)
        self.procs.append(p)
        return p

    def slave(self, name: str = "slave", *extra: str) -> LiveProc:
        """A slave listening on an ephemeral loopback port, logging to ``<workdir>/<name>.mcap``."""
        return self.start(name, ["slave", "--listen", "127.0.0.1:0", *self.common, "--log",
                                 str(self.workdir / f"{name}.mcap"), "--wait-s", "60", "--duration-s",
                                 f"{CHILD_MAX_S:g}", *extra])

    def master(self, connect: str, name: str = "master", *extra: str) -> LiveProc:
        """A master connecting to ``connect``, logging to ``<workdir>/<name>.mcap`` (give it ``--duration-s``)."""
        return self.start(name, ["master", "--connect", connect, *self.common, "--log",
                                 str(self.workdir / f"{name}.mcap"), *extra])

    def netem(self, listen: str, forward: str, name: str = "netem", *extra: str) -> LiveProc:
        """A ``telesurg netem`` relay from ``listen`` to ``forward`` (both ``HOST:PORT``)."""
        return self.start(name, ["netem", "--listen", listen, "--forward", forward, "--duration-s",
                                 f"{CHILD_MAX_S:g}", *extra])

    def relay(self, **kw: Any) -> RecordingRelay:
        """A started :class:`RecordingRelay` (give it the slave with ``set_forward``)."""
        r = RecordingRelay(**kw)
        self.relays.append(r)
        r.start()
        return r

    def close(self) -> None:
        """Stop every relay and kill every child still running."""
        for r in self.relays:
            r.close()
        for p in self.procs:
            p.close()


def free_udp_port() -> int:
    """A loopback UDP port the kernel hands out as ephemeral (bound to port 0, then released).

    Lets a master be started before the ``netem`` it connects to (both start
    up in parallel, which halves a launch).  Another process could take the
    port in between; on loopback, within a few seconds, that does not happen
    in practice, and ``netem`` would then fail to bind and say so.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def host_port(text: str) -> tuple[str, int]:
    """``("127.0.0.1", 1234)`` from ``"127.0.0.1:1234"``."""
    host, _, port = text.rpartition(":")
    return host, int(port)


@dataclass(frozen=True)
class Datagram:
    """One datagram the relay forwarded from the master to the slave."""

    t_ns: int
    data: bytes


class RecordingRelay:
    """A UDP relay in a thread: master → ``listen`` → (``upstream``) → slave, and back; records master → slave.

    The first address that sends to the listening socket is the master; what
    the slave sends to the upstream socket goes back to it.  The upstream
    socket is the source address the slave sees for the master, which the
    tests reuse to inject datagrams "from the master" (:meth:`send_upstream`).

    Parameters
    ----------
    max_records : int, default 20000
        Datagrams kept (the most recent; 20 s at 1 kHz).
    max_run_s : float, default 120
        The thread stops by itself after this long.
    """

    def __init__(self, *, max_records: int = 20000, max_run_s: float = 120.0) -> None:
        self.forward: tuple[str, int] | None = None
        self.listen_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.upstream_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s in (self.listen_sock, self.upstream_sock):
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        self.to_slave: deque[Datagram] = deque(maxlen=max_records)
        self.counts = {"to_slave": 0, "to_master": 0, "unforwarded": 0, "send_errors": 0}
        self.master: tuple[str, int] | None = None
        self._max_run_s = float(max_run_s)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="recording-relay", daemon=True)

    def set_forward(self, address: str) -> None:
        """Start forwarding to the slave at ``HOST:PORT`` (loopback); until then the master's datagrams are dropped."""
        host, port = host_port(address)
        if host != "127.0.0.1":
            raise ValueError(f"the relay forwards on loopback only, found {address!r}")
        with self._lock:
            self.forward = (host, port)

    @property
    def listen_address(self) -> str:
        host, port = self.listen_sock.getsockname()[:2]
        return f"{host}:{port}"

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        t_end = time.monotonic() + self._max_run_s
        socks = [self.listen_sock, self.upstream_sock]
        while not self._stop.is_set() and time.monotonic() < t_end:
            readable, _, _ = select.select(socks, [], [], 0.05)
            for s in readable:
                self._drain(s)

    def _drain(self, s: socket.socket) -> None:
        for _ in range(256):
            try:
                data, addr = s.recvfrom(4096)
            except BlockingIOError:
                return
            except OSError:  # ICMP unreachable from a dead peer, reported on a later call
                continue
            with self._lock:
                if s is self.listen_sock:
                    if self.master is None:
                        self.master = addr
                    if addr != self.master:
                        continue
                    if self.forward is None:
                        self.counts["unforwarded"] += 1
                        continue
                    self.to_slave.append(Datagram(time.monotonic_ns(), data))
                    self.counts["to_slave"] += 1
                    self._send(self.upstream_sock, data, self.forward)
                elif self.master is not None:
                    self.counts["to_master"] += 1
                    self._send(self.listen_sock, data, self.master)

    def _send(self, s: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            s.sendto(data, addr)
        except OSError:
            self.counts["send_errors"] += 1

    def recorded(self) -> list[Datagram]:
        """A copy of the recorded master → slave datagrams, oldest first."""
        with self._lock:
            return list(self.to_slave)

    def send_upstream(self, data: bytes) -> None:
        """Send ``data`` to the slave from the relay's upstream socket (the address the slave knows as the master)."""
        with self._lock:
            if self.forward is None:
                raise AssertionError("the relay has no slave to send to yet")
            self.upstream_sock.sendto(data, self.forward)

    def close(self) -> None:
        """Stop the thread and close both sockets (idempotent)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self.listen_sock.close()
        self.upstream_sock.close()


def read_status(path: Path) -> dict[str, Any] | None:
    """A child's live status (``--status-file``), or None before the first one (written atomically)."""
    try:
        obj = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    return obj if isinstance(obj, dict) else None


# ----------------------------------------------------------------------------- logs
@dataclass(frozen=True)
class SafetyEvent:
    """One supervisor transition from a slave log."""

    t_ns: int
    from_state: str
    to_state: str
    reason: str


def safety_events(rec: SessionRecord) -> list[SafetyEvent]:
    """Every safety transition of a slave log, in order."""
    topic = rec.of("safety")
    if topic is None:
        return []
    return [SafetyEvent(int(t), m["from_state"], m["to_state"], m["reason"])
            for t, m in zip(topic.t_ns.tolist(), topic.messages, strict=True)]


def accepted_command_ns(command: TopicLog) -> np.ndarray:
    """Sample times of the slave's ``command`` messages that followed a received command (``predicted`` false)."""
    predicted = np.array([bool(m["predicted"]) for m in command.messages])
    return command.t_ns[~predicted]


def last_accepted_command_ns(command: TopicLog, before_ns: int) -> int:
    """The last accepted command's sample time before ``before_ns``."""
    t = accepted_command_ns(command)
    t = t[t < before_ns]
    if t.size == 0:
        raise AssertionError("no accepted command before the given time")
    return int(t[-1])


def write_still_hand_csv(path: Path, *, z_start_mm: float, z_hold_mm: float, move_s: float, total_s: float) -> None:
    """A demonstration CSV whose tool tip moves along the insertion axis, then holds still (a replayed hand).

    The tip goes linearly from ``z_start_mm`` to ``z_hold_mm`` in ``move_s``,
    then stays there until ``total_s``, on the axis (x = y = 0), sampled every 10 ms.
    The CSV's force columns are not replayed (a replay only moves the hand);
    they carry 2 N of axial force so that the file passes the reader's "the
    demonstration touched the tissue" check.
    """
    from telesurg.data import Demonstration, write_csv

    t = np.arange(0.0, total_s + 1e-9, 0.01)
    z = np.where(t < move_s, z_start_mm + (z_hold_mm - z_start_mm) * t / move_s, z_hold_mm)
    pos = np.stack([np.zeros_like(t), np.zeros_like(t), z], axis=1)
    force = np.zeros_like(pos)
    force[:, 2] = 2.0
    write_csv([Demonstration("still", t, pos, force, np.zeros_like(pos))], path)
