"""Running one live session as a process: signals, the ready file, the status thread, the result.

:func:`run_session` is what ``telesurg slave`` and ``telesurg master`` do
after parsing their arguments: tick the session on its endpoint until the
trial ends, the duration passes, the peer says ``BYE`` or a signal arrives
(SIGINT, SIGTERM: the loop stops after the current tick, tells the peer and
closes the log; SIGUSR1 at the master: a re-arm request), and return one
JSON-ready dict.  A status thread publishes the session's live status four
times a second -- to a rich view on a terminal, and/or atomically to a status
file (how ``telesurg teleop`` shows both processes) -- so nothing slow runs
in the 1 kHz thread.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from telesurg._atomic import atomic_open
from telesurg.link import Endpoint
from telesurg.teleop._runtime import Runtime, RuntimeConfig, ValueErrorInjector

__all__ = ["format_address", "run_session", "write_ready_file"]

#: Seconds between live-status updates.
STATUS_PERIOD_S = 0.25


def format_address(address: Any) -> str:
    """``HOST:PORT`` (``[v6]:PORT`` for IPv6) of a socket address."""
    host, port = address[0], address[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def write_ready_file(path: str | os.PathLike[str] | None, address: Any) -> None:
    """Write the bound ``HOST:PORT`` atomically to ``path`` (how a launcher learns an ephemeral port)."""
    if path is not None:
        with atomic_open(path, "w") as fh:
            fh.write(format_address(address) + "\n")


def _replace_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` beside ``path`` and rename it over (no fsync: a status file is ephemeral)."""
    tmp = f"{os.fspath(path)}.{os.getpid()}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _handler(fn: Callable[[], None]) -> Callable[[int, Any], None]:
    """A signal handler that calls ``fn()``."""
    def handle(_signum: int, _frame: Any) -> None:
        fn()

    return handle


@contextlib.contextmanager
def _signals(stop: Callable[[], None], rearm: Callable[[], None] | None) -> Iterator[None]:
    """SIGINT and SIGTERM call ``stop``, SIGUSR1 ``rearm``; the old handlers come back after (main thread only)."""
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        wanted: list[tuple[int, Callable[[], None]]] = [(signal.SIGINT, stop), (signal.SIGTERM, stop)]
        if rearm is not None and hasattr(signal, "SIGUSR1"):
            wanted.append((signal.SIGUSR1, rearm))
        for sig, fn in wanted:
            previous[sig] = signal.signal(sig, _handler(fn))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class _StatusThread:
    """Publishes ``session.status`` every :data:`STATUS_PERIOD_S` to a file and/or a view callback."""

    def __init__(self, session: Any, status_file: str | os.PathLike[str] | None,
                 view: Callable[[dict[str, Any]], None] | None) -> None:
        self._session = session
        self._file = status_file
        self._view = view
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="telesurg-status", daemon=True)

    def __enter__(self) -> _StatusThread:
        if self._file is not None or self._view is not None:
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._publish()
        close = getattr(self._view, "close", None)
        if close is not None:
            close()

    def _publish(self) -> None:
        status = self._session.status
        if self._file is not None:
            with contextlib.suppress(OSError, TypeError, ValueError):
                _replace_text(self._file, json.dumps(status, default=str))
        if self._view is not None:
            self._view(status)

    def _run(self) -> None:
        while not self._stop.wait(STATUS_PERIOD_S):
            self._publish()


def run_session(session: Any, endpoint: Endpoint, config: RuntimeConfig, *, injector: ValueErrorInjector | None = None,
                status_file: str | os.PathLike[str] | None = None, view: Callable[[dict[str, Any]], None] | None = None,
                on_start: Callable[[Runtime], None] | None = None) -> dict[str, Any]:
    """Run ``session`` (a :class:`SlaveSession` or :class:`MasterSession`) on ``endpoint`` until it ends.

    Parameters
    ----------
    session
        The live session (a :class:`~telesurg.teleop.LinkedStation` with ``attach``, ``close``,
        ``summary`` and ``status``).
    endpoint : Endpoint
        Bound (the slave) or pointed at the peer (the master); closed here.
    config : RuntimeConfig
    injector : ValueErrorInjector, optional
        Value errors injected into what this end sends (``--inject-error``).
    status_file : path, optional
        Where the status thread writes the live status (JSON, atomically).
    view : callable, optional
        Called with the live status from the status thread (a terminal view).
    on_start : callable, optional
        Called with the runtime before it runs (tests).

    Returns
    -------
    dict
        The runtime's summary (``rate_hz``, ``lateness_us``, ``overruns``, ``link``, ``stage_us``, …),
        ``duration_s``, ``cpu_s`` and ``cpu_fraction`` (process CPU time over the wall time of the
        run, handshake included), and the session's summary (``safety``, …).
    """
    runtime = Runtime(endpoint, session, config, injector=injector, idle=getattr(session, "idle", None))
    session.attach(runtime)
    if on_start is not None:
        on_start(runtime)
    rearm = getattr(session, "request_rearm", None)
    cpu0, wall0 = time.process_time(), time.monotonic()
    try:
        with _signals(lambda: runtime.stop("signal"), rearm), _StatusThread(session, status_file, view):
            result = runtime.run()
    finally:
        session.close()
        endpoint.close()
    result["duration_s"] = result["ticks"] * config.period_s
    wall = time.monotonic() - wall0
    result["cpu_s"] = time.process_time() - cpu0
    result["cpu_fraction"] = result["cpu_s"] / wall if wall > 0 else None  # of one core, handshake included
    result.update(session.summary())
    return result
