"""Session logs, live: a :class:`~telesurg.teleop.SessionLog`'s channels served to Foxglove over a WebSocket.

``foxglove-sdk``'s server (an optional extra), one channel per log channel,
in the same order, so a message goes to the channel of the same index.
Foxglove's WebSocket protocol has no latched topics: a client that
subscribes after a once-only message (a robot description) would never get
it, so a latched topic's last message is sent again when a client subscribes.
"""

from __future__ import annotations

import json
import weakref
from collections.abc import Mapping
from typing import Any

from telesurg._clock import Clock
from telesurg.errors import ConfigError

__all__ = ["LiveMirror"]


def _latch_listener(mirror: LiveMirror) -> Any:
    """A Foxglove ``ServerListener`` that re-sends a latched topic's last message when a client subscribes.

    Holds the mirror weakly (the mirror holds the server).
    """
    from foxglove.websocket import ServerListener

    ref = weakref.ref(mirror)

    class _Latch(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            target = ref()
            if target is not None:
                target.resend_latched(channel.topic)

    return _Latch()


class LiveMirror:
    """The live WebSocket server of one log and its channels.

    Parameters
    ----------
    process : str
        Names the server (``"telesurg <process>"``).
    channels : sequence of (str, str, bytes)
        ``(topic, schema name, JSON Schema)`` of the log's channels, in the log's order.
    host : str
    port : int
        0 picks a free port.
    clock : Clock
        Gives the ``log_time`` of a re-sent latched message.

    Raises
    ------
    ConfigError
        If ``foxglove-sdk`` is not installed or ``port`` is not in 0-65535.
    """

    def __init__(self, process: str, channels: list[tuple[str, str, bytes]], host: str, port: int,
                 clock: Clock) -> None:
        try:
            import foxglove
        except ImportError:
            raise ConfigError("live=True (--foxglove) needs the Foxglove SDK: pip install foxglove-sdk") from None
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ConfigError(f"live_port must be an integer in 0-65535, found {port!r}")
        self._foxglove = foxglove
        self._clock = clock
        self._context = foxglove.Context()
        self._channels: list[Any] = []
        self._latched: dict[str, tuple[int, bytes]] = {}  # topic -> (index, last message)
        for topic, schema_name, schema in channels:
            self.add_channel(topic, schema_name, schema)
        self._server: Any = foxglove.start_server(name=f"telesurg {process}", host=host, port=port,
                                                  context=self._context, server_listener=_latch_listener(self))

    @staticmethod
    def schema_json(schema: Mapping[str, Any]) -> bytes:
        """A JSON Schema as the live channel carries it."""
        return json.dumps(schema).encode()

    @property
    def port(self) -> int | None:
        """Port of the server (``ws://host:port``), or None once stopped."""
        return None if self._server is None else int(self._server.port)

    def add_channel(self, topic: str, schema_name: str, schema: bytes) -> None:
        """One more channel (the next index), with its JSON Schema."""
        fox = self._foxglove
        self._channels.append(fox.Channel(topic, message_encoding="json", context=self._context,
                                          schema=fox.Schema(name=schema_name, encoding="jsonschema", data=schema)))

    def log(self, index: int, data: bytes, log_time_ns: int) -> None:
        """Send one message on channel ``index``."""
        self._channels[index].log(data, log_time=log_time_ns)

    def latch(self, topic: str, index: int, data: bytes) -> None:
        """Remember ``data`` as the last message of ``topic`` (channel ``index``), to send to later subscribers."""
        self._latched[topic] = (index, data)

    def resend_latched(self, topic: str) -> None:
        """Send a latched topic's last message again (to the client that just subscribed, and the others)."""
        entry = self._latched.get(topic)
        if entry is not None and self._server is not None:
            self._channels[entry[0]].log(entry[1], log_time=self._clock.now_ns())

    def stop(self) -> None:
        """Stop the server and close the channels.  Idempotent."""
        if self._server is not None:
            self._server.stop()
            self._server = None
        for channel in self._channels:
            channel.close()
        self._channels = []
