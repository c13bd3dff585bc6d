"""Session logs, writing: :class:`SessionLog` (topics, schemas and durability: :mod:`telesurg.teleop._log`)."""

from __future__ import annotations

import contextlib
import enum
import json
import os
import threading
from collections.abc import Mapping, Sequence
from typing import Any

from numpy.typing import NDArray

from telesurg._clock import Clock, MonotonicClock
from telesurg._validation import integer, positive
from telesurg.errors import ConfigError
from telesurg.teleop._log_live import LiveMirror
from telesurg.teleop._log_schema import (
    _COMMAND,
    _COMPRESSIONS,
    _JOINTS,
    _KINDS,
    _LINK,
    _LOG,
    _LOOP,
    _PREDICTION,
    _RENDERED,
    _SAFETY,
    _SCHEMAS,
    _TF,
    _TIP_POSE,
    _WRENCH,
    LOG_LEVELS,
    SESSION_METADATA,
    Floats,
    FrameTransform,
    PathLike,
    _encode,
    _schema_bytes,
    _state_name,
    _time,
    command_text,
    joints_text,
    pose_text,
    prediction_text,
    rendered_text,
    session_topics,
    wrench_text,
)

__all__ = ["SessionLog"]


class _Fsyncer:
    """Runs ``os.fsync(fd)`` in a helper thread whenever asked, so the caller never waits for the disk."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._wake = threading.Event()
        self._stopping = False
        self.error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name="telesurg-log-fsync", daemon=True)
        self._thread.start()

    def request(self) -> None:
        self._wake.set()

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()  # a request arriving from here on is served by the fsync below or the next
            if self._stopping:
                return
            try:
                os.fsync(self._fd)
            except OSError as exc:
                self.error = exc
                return

    def stop(self) -> None:
        self._stopping = True
        self._wake.set()
        self._thread.join()


class SessionLog:
    """Record one process's session in an MCAP file (module docstring: topics, schemas, durability).

    Parameters
    ----------
    path : str or path-like
        The ``.mcap`` file to create.
    process : {"master", "slave"}
        Which process logs; it names the topics (:func:`session_topics`).
    clock : Clock, default MonotonicClock()
        Gives each message's ``log_time`` and drives the flush timer.
    flush_interval_s : float, default 0.1
        Close the chunk and write it to the OS at least this often (log time):
        the most a SIGKILL can lose.
    chunk_size : int, default 1 MiB
        Also close a chunk once it holds this many (uncompressed) bytes.
    compression : {"lz4", "zstd", "none"}, default "lz4"
        Chunk compression (LZ4: about 4x on these messages, fastest).
    fsync : bool, default True
        ``fsync`` after each flush (in a helper thread) and at close, so a
        power loss also loses at most about ``flush_interval_s``.
    overwrite : bool, default False
        Replace an existing ``path``.  The old file is replaced atomically, once
        the new one has its header: it is never written over in place.
    live : bool, default False
        Also serve every channel live to Foxglove over a WebSocket
        (``foxglove-sdk``'s server; :meth:`publish` ``latch=True`` re-sends a
        topic's last message to a client that subscribes later); see :attr:`live_port`.
    live_host : str, default "127.0.0.1"
    live_port : int, default 8765
        0 picks a free port.

    Raises
    ------
    ConfigError
        If a parameter is invalid, ``path`` exists and ``overwrite`` is False,
        or ``live`` is True and ``foxglove-sdk`` is not installed.
    OSError
        If the file cannot be created (no such directory, no permission).

    Notes
    -----
    The writer methods take the sample time ``t_ns`` (int, ns, on the log's
    clock) and validate nothing beyond what formatting needs: they are meant
    for the 1 kHz loop.  They are thread-safe (one lock).  Writing after
    :meth:`close` raises ``ValueError``, as a closed file does.

    Examples
    --------
    >>> with SessionLog("slave.mcap", process="slave") as log:  # doctest: +SKIP
    ...     log.wrench(t_ns, force_N=(0.0, 0.0, 1.5), torque_Nm=(0.0, 0.0, 0.0), depth_mm=3.2)
    """

    def __init__(
        self,
        path: PathLike,
        *,
        process: str,
        clock: Clock | None = None,
        flush_interval_s: float = 0.1,
        chunk_size: int = 1 << 20,
        compression: str = "lz4",
        fsync: bool = True,
        overwrite: bool = False,
        live: bool = False,
        live_host: str = "127.0.0.1",
        live_port: int = 8765,
    ) -> None:
        topics = session_topics(process)
        flush_interval_s = positive("SessionLog", "flush_interval_s", flush_interval_s)
        chunk_size = integer("SessionLog", "chunk_size", chunk_size, 1)
        if compression not in _COMPRESSIONS:
            raise ConfigError(f"compression must be one of {', '.join(_COMPRESSIONS)}, found {compression!r}")
        file = os.fspath(path)
        if not isinstance(file, str):
            raise TypeError(f"path must be a str or os.PathLike[str], found {type(path).__name__}")
        if os.path.isdir(file):
            raise ConfigError(f"{file}: is a directory, expected a log file path")
        if not overwrite and os.path.lexists(file):
            raise ConfigError(f"{file}: exists; a session log is never overwritten unless asked (overwrite=True)")

        self.path = file
        self.process = process
        self.topics: dict[str, str] = {kind: topic for kind, (topic, _) in topics.items()}
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.flush_interval_s = float(flush_interval_s)
        self._flush_ns = max(1, round(self.flush_interval_s * 1e9))
        self._lock = threading.Lock()
        self._closed = True  # until the file is ready
        self._seq = 0
        self._flushes = 0
        self._modes: dict[str, str] = {}  # mode / frame name -> its JSON string
        self._joint_names: dict[tuple[str, ...], list[str]] = {}
        # Topics added by publish(): topic -> (index in _channels / _live, schema name, schema JSON).
        self._extra: dict[str, tuple[int, str, bytes]] = {}
        self._live: LiveMirror | None = None
        if live:
            self._live = LiveMirror(process, [(topic, schema, LiveMirror.schema_json(_SCHEMAS[schema]))
                                              for topic, schema in topics.values()], live_host, live_port, self.clock)
        try:
            self._open(file, overwrite, chunk_size, compression)
        except BaseException:
            self._stop_live()
            raise
        self._fsyncer = _Fsyncer(self._file.fileno()) if fsync else None
        self._closed = False

    def _open(self, file: str, overwrite: bool, chunk_size: int, compression: str) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        import telesurg

        directory = os.path.dirname(os.path.abspath(file))
        if overwrite:  # write the header beside the target, then rename over it: never a half-written target
            tmp = os.path.join(directory, f".{os.path.basename(file)}.{os.getpid()}.{id(self):x}.tmp")
            fh = open(tmp, "xb")  # noqa: SIM115 - kept open for the log's lifetime
        else:
            try:
                fh = open(file, "xb")  # noqa: SIM115 - kept open for the log's lifetime
            except FileExistsError:
                raise ConfigError(
                    f"{file}: exists; a session log is never overwritten unless asked (overwrite=True)"
                ) from None
            tmp = None
        try:
            comp = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}
            # No per-message index: a chunk holds ~100 ms, and writing the index doubles a flush's cost.
            writer = Writer(fh, chunk_size=chunk_size, compression=comp[compression],
                            index_types=IndexType.CHUNK | IndexType.ATTACHMENT | IndexType.METADATA)
            writer.start(profile="", library=f"telesurg {telesurg.__version__}")
            now = self.clock.now_ns()
            writer.add_metadata(SESSION_METADATA, {
                "process": self.process,
                "flush_interval_s": repr(self.flush_interval_s),
                "clock": type(self.clock).__name__,
                "created_log_time_ns": str(now),
                "telesurg_version": telesurg.__version__,
            })
            schema_ids: dict[str, int] = {}
            self._channels: list[int] = []
            for kind, (template, schema) in _KINDS.items():
                if schema not in schema_ids:
                    data = json.dumps(_SCHEMAS[schema], separators=(",", ":")).encode()
                    schema_ids[schema] = writer.register_schema(schema, "jsonschema", data)
                self._channels.append(writer.register_channel(template.format(p=self.process), "json",
                                                              schema_ids[schema], {"kind": kind}))
            fh.flush()
            os.fsync(fh.fileno())
            if tmp is not None:
                os.replace(tmp, file)
            with contextlib.suppress(OSError):  # make the new directory entry durable (not on every OS)
                dfd = os.open(directory, os.O_RDONLY)
                try:
                    os.fsync(dfd)
                finally:
                    os.close(dfd)
        except BaseException:
            fh.close()
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp if tmp is not None else file)
            raise
        self._file = fh
        self._writer = writer
        self._flush_due = now + self._flush_ns

    def _stop_live(self) -> None:
        if self._live is not None:
            self._live.stop()

    @property
    def live_port(self) -> int | None:
        """Port of the live Foxglove WebSocket server (``ws://host:port``), or None if not live."""
        return None if self._live is None else self._live.port

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def messages_written(self) -> int:
        """Messages logged so far (also each message's MCAP ``sequence`` + 1)."""
        return self._seq

    @property
    def flushes(self) -> int:
        """Chunks flushed to the OS by the timer or :meth:`flush` (not counting size-triggered ones)."""
        return self._flushes

    def __enter__(self) -> SessionLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else f"{self._seq} messages"
        return f"SessionLog({self.path!r}, process={self.process!r}, {state})"

    def _put(self, kind: int, t_ns: int, text: str) -> None:
        data = text.encode()
        now = self.clock.now_ns()
        with self._lock:
            if self._closed:
                raise ValueError(f"write to a closed SessionLog ({self.path})")
            self._writer.add_message(self._channels[kind], now, data, t_ns, self._seq)
            self._seq += 1
            if now >= self._flush_due:
                self._flush_locked(now)
        if self._live is not None:
            self._live.log(kind, data, now)

    def _flush_locked(self, now: int) -> None:
        self._writer.flush()  # closes the chunk and flushes the file object to the OS
        self._flushes += 1
        self._flush_due = now + self._flush_ns
        if self._fsyncer is not None:
            self._fsyncer.request()

    def flush(self) -> None:
        """Close the current chunk and write it to the OS now (and fsync it, if enabled)."""
        with self._lock:
            if not self._closed:
                self._flush_locked(self.clock.now_ns())

    def maybe_flush(self) -> bool:
        """Flush if ``flush_interval_s`` has passed since the last flush; for callers that may go idle.

        Returns
        -------
        bool
            True if it flushed.
        """
        now = self.clock.now_ns()
        with self._lock:
            if self._closed or now < self._flush_due:
                return False
            self._flush_locked(now)
            return True

    def close(self) -> None:
        """Write the summary and footer, fsync and close the file; stop the live server.  Idempotent.

        Raises
        ------
        OSError
            If writing failed, or a background fsync failed.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            fsyncer, self._fsyncer = self._fsyncer, None
            if fsyncer is not None:
                fsyncer.stop()
            self._file.close()
            self._stop_live()
        if fsyncer is not None and fsyncer.error is not None:
            raise fsyncer.error

    def _name_json(self, name: str) -> str:
        """``name`` (a mode, a frame, a stream) as a JSON string, encoded once per name."""
        text = self._modes.get(name)
        if text is None:
            text = self._modes.setdefault(name, json.dumps(str(name)))
        return text

    def command(self, t_ns: int, position_mm: Floats, orientation_wxyz: Floats,
                buttons: int, predicted: bool) -> None:
        """Log a tool-tip command (``telesurg.Command``; ``predicted``: the packet was missing).

        Parameters
        ----------
        t_ns : int
            Sample time, ns (as for every writer).
        position_mm : sequence of float, shape (3,)
        orientation_wxyz : sequence of float, shape (4,)
            Unit quaternion.
        buttons : int
            Button bit mask (bit i set: button i pressed).
        predicted : bool
        """
        self._put(_COMMAND, t_ns, command_text(t_ns, position_mm, orientation_wxyz, buttons, predicted))

    def wrench(self, t_ns: int, force_N: Floats, torque_Nm: Floats, depth_mm: float) -> None:
        """Log the sensed wrench at the tool and the insertion depth (``telesurg.Wrench``).

        ``force_N`` and ``torque_Nm`` (3,): ``fz > 0`` when the tool pushes into the tissue (the CSV contract).
        """
        self._put(_WRENCH, t_ns, wrench_text(t_ns, force_N, torque_Nm, depth_mm))

    def prediction(self, t_ns: int, stream: str, mean: Floats,
                   cov: Sequence[Floats] | NDArray[Any]) -> None:
        """Log a prediction of a ``stream`` (``"force"``): ``mean`` (n,), ``cov`` (n, n) (``telesurg.Prediction``)."""
        self._put(_PREDICTION, t_ns, prediction_text(t_ns, stream, self._name_json(stream), mean, cov))

    def rendered_force(self, t_ns: int, force_N: Floats, mode: str) -> None:
        """Log the force (3,) rendered on the master in ``mode``, e.g. ``"PEDA"`` (``telesurg.RenderedForce``)."""
        self._put(_RENDERED, t_ns, rendered_text(t_ns, force_N, mode, self._name_json(mode)))

    def safety(self, t_ns: int, from_state: str | enum.Enum, to_state: str | enum.Enum, reason: str) -> None:
        """Log a transition of the safety supervisor (``telesurg.SafetyTransition``).

        A state may be a string or an enum member (logged by its name, e.g. ``"FRESH"``).
        """
        self._put(_SAFETY, t_ns, _encode({"timestamp": _time(t_ns), "from_state": _state_name(from_state),
                                          "to_state": _state_name(to_state), "reason": str(reason)}))

    def link(self, t_ns: int, metrics: Mapping[str, Any]) -> None:
        """Log link statistics (``telesurg.LinkMetrics``), e.g. an endpoint's ``stats()``.

        :func:`summarize` reports every numeric entry whose name holds ``loss``
        or ``rtt`` (nested keys joined with dots, e.g. ``rate.loss``, ``rtt_ms.p50``).
        """
        self._put(_LINK, t_ns, _encode({"timestamp": _time(t_ns), "metrics": dict(metrics)}))

    def loop(self, t_ns: int, stats: Mapping[str, Any]) -> None:
        """Log control-loop statistics (``telesurg.LoopStats``), e.g. :meth:`Scheduler.stats`.

        :func:`summarize` reports ``rate_hz``, ``lateness_us``, ``overruns``,
        ``skipped`` and ``ticks`` of the last message.
        """
        self._put(_LOOP, t_ns, _encode({"timestamp": _time(t_ns), "stats": dict(stats)}))

    def tip_pose(self, t_ns: int, position_mm: Floats, orientation_wxyz: Floats,
                 frame_id: str = "port") -> None:
        """Log the tool-tip pose (``foxglove.PoseInFrame``; stored in metres, as Foxglove expects).

        ``position_mm`` (3,) is in ``frame_id`` (:func:`export_demonstration_csv` needs ``"port"``);
        ``orientation_wxyz`` (4,) is stored in Foxglove's (x, y, z, w) order.
        """
        self._put(_TIP_POSE, t_ns, pose_text(t_ns, position_mm, orientation_wxyz, frame_id, self._name_json(frame_id)))

    def joints(self, t_ns: int, names: Sequence[str], positions_rad: Floats) -> None:
        """Log joint positions (``foxglove.JointStates``): radians, metres for a prismatic joint (Foxglove's unit)."""
        key = tuple(names)
        prefixes = self._joint_names.get(key)
        if prefixes is None:
            prefixes = self._joint_names.setdefault(key, [f'{{"name":{json.dumps(str(n))},"position":'
                                                          for n in key])
        self._put(_JOINTS, t_ns, joints_text(t_ns, key, prefixes, positions_rad))

    def frame_transforms(self, t_ns: int, transforms: Sequence[FrameTransform]) -> None:
        """Log :class:`FrameTransform` items on ``/tf`` (``foxglove.FrameTransforms``, metres) for the 3D panel."""
        stamp = _time(t_ns)
        out = []
        for parent, child, translation_mm, rotation_wxyz in transforms:
            x, y, z = (float(v) * 1e-3 for v in translation_mm)
            w, qx, qy, qz = (float(v) for v in rotation_wxyz)
            out.append({"timestamp": stamp, "parent_frame_id": str(parent), "child_frame_id": str(child),
                        "translation": {"x": x, "y": y, "z": z},
                        "rotation": {"x": qx, "y": qy, "z": qz, "w": w}})
        self._put(_TF, t_ns, _encode({"transforms": out}))

    def log(self, t_ns: int, level: str | int, message: str) -> None:
        """Log a text message (``foxglove.Log``), named after the process.

        ``level``: ``"debug"``, ``"info"``, ``"warning"``, ``"error"``, ``"fatal"`` (any case) or Foxglove's 0-5.

        Raises
        ------
        ConfigError
            If ``level`` is not one of those.
        """
        if isinstance(level, str):
            number = LOG_LEVELS.get(level.lower())
        elif isinstance(level, int) and not isinstance(level, bool) and 0 <= level <= 5:
            number = level
        else:
            number = None
        if number is None:
            raise ConfigError(f"log level must be one of {', '.join(LOG_LEVELS)} or 0-5, found {level!r}")
        self._put(_LOG, t_ns, _encode({"timestamp": _time(t_ns), "level": number, "message": str(message),
                                     "name": self.process, "file": "", "line": 0}))

    def publish(self, t_ns: int, topic: str, schema_name: str, schema: Mapping[str, Any],
                message: Mapping[str, Any], *, latch: bool = False) -> None:
        """Log a message on a topic of the caller's (a JSON channel registered on its first message).

        For what the fixed writers do not cover, e.g. ``/robot_description``
        (:func:`telesurg.teleop._foxglove.publish_robot_description`); not for the 1 kHz loop.

        Parameters
        ----------
        t_ns : int
        topic : str
            Must not be one of the log's own topics (:attr:`topics`).
        schema_name : str
            Schema name, e.g. ``"std_msgs/String"``; every message of a topic has the same schema.
        schema : mapping
            JSON Schema of the messages.
        message : mapping
            The message (non-finite numbers become ``null``).
        latch : bool, default False
            Live only: send the topic's last message again to each Foxglove
            client that subscribes later (as a ROS latched topic does).

        Raises
        ------
        ConfigError
            If ``topic`` is one of the log's own, the schema differs from the
            topic's first one, or an argument has the wrong type.
        ValueError
            If the log is closed.
        """
        if not isinstance(topic, str) or not topic:
            raise ConfigError(f"topic must be a non-empty string, found {topic!r}")
        if not isinstance(message, Mapping):
            raise ConfigError(f"message must be a mapping (a JSON object), found {type(message).__name__}")
        entry = self._extra.get(topic)
        if entry is None:
            entry = self._add_channel(topic, schema_name, schema)
        elif (entry[1], entry[2]) != (schema_name, _schema_bytes(schema)):
            raise ConfigError(f"topic {topic}: schema {schema_name!r} differs from the one of its first message "
                              f"({entry[1]!r})")
        text = _encode(dict(message))
        if latch:  # before sending: a client subscribing meanwhile gets it twice rather than never
            if self._live is not None:
                self._live.latch(topic, entry[0], text.encode())
        self._put(entry[0], t_ns, text)

    def _add_channel(self, topic: str, schema_name: str, schema: Mapping[str, Any]) -> tuple[int, str, bytes]:
        if not isinstance(schema_name, str) or not schema_name:
            raise ConfigError(f"schema_name must be a non-empty string, found {schema_name!r}")
        if not isinstance(schema, Mapping):
            raise ConfigError(f"schema must be a mapping (a JSON Schema), found {type(schema).__name__}")
        if topic in self.topics.values():
            raise ConfigError(f"topic {topic} is one of the log's own ({', '.join(self.topics.values())})")
        data = _schema_bytes(schema)
        with self._lock:
            if self._closed:
                raise ValueError(f"write to a closed SessionLog ({self.path})")
            entry = self._extra.get(topic)
            if entry is not None:  # another thread registered it meanwhile
                return entry
            schema_id = self._writer.register_schema(schema_name, "jsonschema", data)
            self._channels.append(self._writer.register_channel(topic, "json", schema_id, {}))
            if self._live is not None:  # same index in both lists
                self._live.add_channel(topic, schema_name, data)
            entry = self._extra[topic] = (len(self._channels) - 1, schema_name, data)
        return entry


