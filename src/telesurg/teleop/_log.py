"""Session logs: one MCAP file per process, Foxglove schemas, at most 100 ms lost to a SIGKILL.

The master and the slave each write one log, on one time base: a message's
MCAP ``log_time`` is the process clock (``CLOCK_MONOTONIC`` in ns) when it was
logged; its ``publish_time`` and its ``timestamp`` field are the sample's own
time ``t_ns``.  Every message is JSON; a channel's schema is a JSON Schema.
Foxglove's well-known schemas are used where one exists, so the file opens in
Foxglove with working 3D, plot and log panels:

====================  =======================  =============================
kind (writer method)  topic (``p`` = process)  schema
====================  =======================  =============================
``command``           ``/p/command``           ``telesurg.Command``
``wrench``            ``/p/wrench``            ``telesurg.Wrench``
``prediction``        ``/p/prediction``        ``telesurg.Prediction``
``rendered_force``    ``/p/rendered_force``    ``telesurg.RenderedForce``
``safety``            ``/p/safety``            ``telesurg.SafetyTransition``
``link``              ``/p/link/metrics``      ``telesurg.LinkMetrics``
``loop``              ``/p/loop/stats``        ``telesurg.LoopStats``
``tip_pose``          ``/p/tip_pose``          ``foxglove.PoseInFrame``
``joints``            ``/p/joint_states``      ``foxglove.JointStates``
``frame_transforms``  ``/tf``                  ``foxglove.FrameTransforms``
``log``               ``/p/log``               ``foxglove.Log``
====================  =======================  =============================

Every topic but ``/tf`` carries the process name, so the two logs of one
session can be opened together in Foxglove (it merges files) without their
link or loop statistics landing on one topic.  :meth:`SessionLog.publish`
adds a topic of the caller's (the slave's ``/robot_description``).  Lengths
are millimetres in the telesurg schemas and metres in Foxglove's (converted
on write and on read).

Durability
----------
Messages are gathered into MCAP chunks (LZ4).  At the first write at least
``flush_interval_s`` of log time after the last flush, the chunk is closed
and written to the operating system, so a process killed with SIGKILL loses
at most the messages of the last ``flush_interval_s`` (provided it keeps
logging, as the 1 kHz loop does; an idle caller can call
:meth:`SessionLog.maybe_flush`).  ``fsync`` (which survives power loss, and
takes 1-10 ms here) runs after each flush in a helper thread, so the loop
never waits for the disk.  A file that was never closed has no summary or
footer; :func:`read_session` reads it linearly and returns every message up
to the last complete chunk.

JSON cannot hold NaN or infinities: a non-finite number is written as
``null`` and read back as NaN.
"""

from __future__ import annotations

import contextlib
import enum
import json
import math
import os
import stat
import struct
import threading
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import IO, TYPE_CHECKING, Any, NamedTuple, cast

import numpy as np
from numpy.typing import NDArray

from telesurg._clock import Clock, MonotonicClock
from telesurg.errors import ConfigError, DataError

if TYPE_CHECKING:
    from telesurg.data import Demonstration

__all__ = [
    "FrameTransform",
    "SessionLog",
    "SessionRecord",
    "TopicLog",
    "compare_sessions",
    "export_demonstration_csv",
    "read_session",
    "session_topics",
    "summarize",
]

PathLike = str | os.PathLike[str]
#: A vector argument: a sequence of numbers or a 1-D numpy array.
Floats = Sequence[float] | NDArray[Any]

_NS = 1_000_000_000
PROCESSES: tuple[str, ...] = ("master", "slave")
#: Name of the MCAP metadata record describing the session.
SESSION_METADATA = "telesurg.session"
#: Foxglove log levels (``foxglove.LogLevel``).
LOG_LEVELS: dict[str, int] = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
_COMPRESSIONS = ("lz4", "zstd", "none")


# ---------------------------------------------------------------------------
# schemas

def _obj(title: str, description: str, properties: dict[str, Any], required: Sequence[str] | None = None,
         ) -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "object", "properties": properties,
                              "required": list(properties if required is None else required)}
    if title:
        schema = {"title": title, "description": description, **schema}
    return schema


_TIME = {
    "type": "object", "title": "time", "description": "Sample time (CLOCK_MONOTONIC of the logging process)",
    "properties": {"sec": {"type": "integer", "minimum": 0},
                   "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
    "required": ["sec", "nsec"],
}
_NUM = {"type": ["number", "null"]}


def _vec(n: int | None, description: str) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array", "items": _NUM, "description": description}
    if n is not None:
        out |= {"minItems": n, "maxItems": n}
    return out


def _fox_xyz(title: str, description: str, names: str) -> dict[str, Any]:
    return _obj(title, description, {k: {"type": "number"} for k in names})


_FOX_VECTOR3 = _fox_xyz("foxglove.Vector3", "Position or translation, metres", "xyz")
_FOX_QUATERNION = _fox_xyz("foxglove.Quaternion", "Orientation (x, y, z, w)", "xyzw")

_SCHEMAS: dict[str, dict[str, Any]] = {
    "telesurg.Command": _obj("telesurg.Command", "Tool-tip command (as the master sent it, or the slave applied it)", {
        "timestamp": _TIME,
        "position_mm": _vec(3, "Commanded tip position, mm"),
        "orientation_wxyz": _vec(4, "Commanded tip orientation, unit quaternion (w, x, y, z)"),
        "buttons": {"type": "integer", "minimum": 0, "description": "Button bit mask (bit i: button i pressed)"},
        "predicted": {"type": "boolean", "description": "True if the slave predicted this command (packet missing)"},
    }),
    "telesurg.Wrench": _obj("telesurg.Wrench", "Sensed wrench at the tool and insertion depth", {
        "timestamp": _TIME,
        "force_N": _vec(3, "Force at the tool, N (fz > 0 pushing into the tissue)"),
        "torque_Nm": _vec(3, "Torque at the tool, N m"),
        "depth_mm": {**_NUM, "description": "Insertion depth, mm"},
    }),
    "telesurg.Prediction": _obj("telesurg.Prediction", "A predicted signal: mean and covariance", {
        "timestamp": _TIME,
        "stream": {"type": "string", "description": "Predicted stream, e.g. position or force"},
        "mean": _vec(None, "Predicted mean, shape (n,)"),
        "cov": {"type": "array", "items": _vec(None, "row"), "description": "Covariance, shape (n, n)"},
    }),
    "telesurg.RenderedForce": _obj("telesurg.RenderedForce", "Force rendered on the master device", {
        "timestamp": _TIME,
        "force_N": _vec(3, "Rendered force, N"),
        "mode": {"type": "string", "description": "Rendering mode"},
    }),
    "telesurg.SafetyTransition": _obj("telesurg.SafetyTransition", "A transition of the safety supervisor", {
        "timestamp": _TIME,
        "from_state": {"type": "string"},
        "to_state": {"type": "string"},
        "reason": {"type": "string"},
    }),
    "telesurg.LinkMetrics": _obj("telesurg.LinkMetrics", "Link statistics (loss, RTT, rate, counts)", {
        "timestamp": _TIME,
        "metrics": {"type": "object", "description": "As reported by the link endpoint"},
    }),
    "telesurg.LoopStats": _obj("telesurg.LoopStats", "Control-loop statistics (rate, lateness, overruns)", {
        "timestamp": _TIME,
        "stats": {"type": "object", "description": "As reported by the scheduler"},
    }),
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", "A timestamped pose in a named frame", {
        "timestamp": _TIME,
        "frame_id": {"type": "string", "description": "Frame of reference of the pose"},
        "pose": _obj("foxglove.Pose", "Pose in 3D space", {"position": _FOX_VECTOR3, "orientation": _FOX_QUATERNION}),
    }),
    "foxglove.JointStates": _obj("foxglove.JointStates", "The state of a set of joints at a given time", {
        "timestamp": _TIME,
        "joints": {"type": "array", "items": _obj("foxglove.JointState", "One joint", {
            "name": {"type": "string"},
            "position": {"type": "number", "description": "Radians (revolute) or metres (prismatic)"},
        }, required=["name"])},
    }),
    "foxglove.FrameTransforms": _obj("foxglove.FrameTransforms", "An array of FrameTransform messages", {
        "transforms": {"type": "array", "items": _obj("foxglove.FrameTransform",
                                                      "Pose of a child frame in its parent frame", {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _FOX_VECTOR3,
            "rotation": _FOX_QUATERNION,
        })},
    }),
    "foxglove.Log": _obj("foxglove.Log", "A log message", {
        "timestamp": _TIME,
        "level": {"title": "foxglove.LogLevel", "oneOf": [{"title": k.upper(), "const": v}
                                                          for k, v in LOG_LEVELS.items()]},
        "message": {"type": "string"},
        "name": {"type": "string", "description": "Process name"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    }),
}

# kind -> (topic template, schema name); the order is the channel order in the file.
_KINDS: dict[str, tuple[str, str]] = {
    "command": ("/{p}/command", "telesurg.Command"),
    "wrench": ("/{p}/wrench", "telesurg.Wrench"),
    "prediction": ("/{p}/prediction", "telesurg.Prediction"),
    "rendered_force": ("/{p}/rendered_force", "telesurg.RenderedForce"),
    "safety": ("/{p}/safety", "telesurg.SafetyTransition"),
    "link": ("/{p}/link/metrics", "telesurg.LinkMetrics"),
    "loop": ("/{p}/loop/stats", "telesurg.LoopStats"),
    "tip_pose": ("/{p}/tip_pose", "foxglove.PoseInFrame"),
    "joints": ("/{p}/joint_states", "foxglove.JointStates"),
    "frame_transforms": ("/tf", "foxglove.FrameTransforms"),
    "log": ("/{p}/log", "foxglove.Log"),
}
# Index of each kind's channel in SessionLog._channels (the order of _KINDS).
(_COMMAND, _WRENCH, _PREDICTION, _RENDERED, _SAFETY, _LINK, _LOOP, _TIP_POSE, _JOINTS, _TF, _LOG) = range(len(_KINDS))


def session_topics(process: str) -> dict[str, tuple[str, str]]:
    """Topic and schema name of each kind of message a ``process`` logs.

    Parameters
    ----------
    process : {"master", "slave"}

    Returns
    -------
    dict of str to (str, str)
        ``kind -> (topic, schema name)``, e.g. ``"wrench" -> ("/slave/wrench", "telesurg.Wrench")``.

    Raises
    ------
    ConfigError
        If ``process`` is not ``"master"`` or ``"slave"``.
    """
    if process not in PROCESSES:
        raise ConfigError(f"process must be 'master' or 'slave', found {process!r}")
    return {kind: (topic.format(p=process), schema) for kind, (topic, schema) in _KINDS.items()}


# ---------------------------------------------------------------------------
# encoding

def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray | np.generic):
        return obj.tolist()
    raise TypeError(f"cannot log a {type(obj).__name__} as JSON: expected numbers, strings, lists and dicts")


_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"), default=_default)


def _finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    return obj


def _encode(obj: Any) -> str:
    try:
        return _ENCODER.encode(obj)
    except ValueError:  # a NaN or an infinity
        return _ENCODER.encode(_finite(obj))


def _schema_bytes(schema: Mapping[str, Any]) -> bytes:
    """A JSON Schema as the bytes stored in the file (compact JSON)."""
    try:
        return json.dumps(dict(schema), separators=(",", ":"), allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"schema must be JSON-serialisable: {exc}") from None


def _time(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(t_ns), _NS)
    return {"sec": sec, "nsec": nsec}


# Fixed formatters of the 1 kHz messages.  Each has the dict it must equal
# (``_*_dict``), used when a number is not finite and as the tests' oracle.
_COMMAND_FMT = ('{"timestamp":{"sec":%d,"nsec":%d},"position_mm":[%r,%r,%r],'
                '"orientation_wxyz":[%r,%r,%r,%r],"buttons":%d,"predicted":%s}')
_WRENCH_FMT = ('{"timestamp":{"sec":%d,"nsec":%d},"force_N":[%r,%r,%r],"torque_Nm":[%r,%r,%r],'
               '"depth_mm":%r}')
_RENDERED_FMT = '{"timestamp":{"sec":%d,"nsec":%d},"force_N":[%r,%r,%r],"mode":%s}'
_POSE_FMT = ('{"timestamp":{"sec":%d,"nsec":%d},"frame_id":%s,"pose":{"position":{"x":%r,"y":%r,"z":%r},'
             '"orientation":{"x":%r,"y":%r,"z":%r,"w":%r}}}')


def _command_dict(t_ns: int, position_mm: Floats, orientation_wxyz: Floats, buttons: int,
                  predicted: bool) -> dict[str, Any]:
    return {"timestamp": _time(t_ns), "position_mm": [float(v) for v in position_mm],
            "orientation_wxyz": [float(v) for v in orientation_wxyz], "buttons": int(buttons),
            "predicted": bool(predicted)}


def _wrench_dict(t_ns: int, force_N: Floats, torque_Nm: Floats, depth_mm: float,
                 ) -> dict[str, Any]:
    return {"timestamp": _time(t_ns), "force_N": [float(v) for v in force_N],
            "torque_Nm": [float(v) for v in torque_Nm], "depth_mm": float(depth_mm)}


def _rendered_dict(t_ns: int, force_N: Floats, mode: str) -> dict[str, Any]:
    return {"timestamp": _time(t_ns), "force_N": [float(v) for v in force_N], "mode": str(mode)}


def _pose_dict(t_ns: int, position_mm: Floats, orientation_wxyz: Floats, frame_id: str,
               ) -> dict[str, Any]:
    x, y, z = (float(v) * 1e-3 for v in position_mm)
    w, qx, qy, qz = (float(v) for v in orientation_wxyz)
    return {"timestamp": _time(t_ns), "frame_id": str(frame_id),
            "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": w}}}


_JOINTS_FMT = '{"timestamp":{"sec":%d,"nsec":%d},"joints":[%s]}'
_PREDICTION_FMT = '{"timestamp":{"sec":%d,"nsec":%d},"stream":%s,"mean":[%s],"cov":[[%s]]}'


def _floats(values: Any) -> list[float]:
    """A 1-D array-like as a list of Python floats."""
    return [float(v) for v in (values.tolist() if isinstance(values, np.ndarray) else values)]


def _numbers(values: Any) -> str:
    """A 1-D array-like as JSON numbers joined by commas (non-finite ones as 'nan'/'inf': caller checks)."""
    return ",".join([repr(v) for v in _floats(values)])


def _state_name(state: str | enum.Enum) -> str:
    return state.name if isinstance(state, enum.Enum) else str(state)


def _nonfinite(text: str) -> bool:
    """True if ``text`` (a formatted message) may hold a NaN or an infinity (repr 'nan', 'inf')."""
    return "nan" in text or "inf" in text


class FrameTransform(NamedTuple):
    """Pose of ``child`` in ``parent``, for :meth:`SessionLog.frame_transforms` (millimetres)."""

    parent: str
    child: str
    translation_mm: Floats
    """Origin of ``child`` in ``parent``, mm, shape (3,)."""
    rotation_wxyz: Floats
    """Orientation of ``child`` in ``parent``, unit quaternion (w, x, y, z)."""


# ---------------------------------------------------------------------------
# writing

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


def _latch_listener(log: SessionLog) -> Any:
    """A Foxglove ``ServerListener`` that re-sends a latched topic's last message when a client subscribes.

    Foxglove's WebSocket protocol has no latched topics: a client that
    subscribes after a once-only message (a robot description) would never
    get it.  Holds the log weakly (the log holds the server).
    """
    from foxglove.websocket import ServerListener

    ref = weakref.ref(log)

    class _Latch(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            target = ref()
            if target is not None:
                target._resend_latched(channel.topic)

    return _Latch()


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
        if not (isinstance(flush_interval_s, int | float) and 0 < flush_interval_s < math.inf):
            raise ConfigError(f"flush_interval_s must be a number > 0 (seconds), found {flush_interval_s!r}")
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise ConfigError(f"chunk_size must be an integer >= 1 (bytes), found {chunk_size!r}")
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
        self._latched: dict[str, tuple[int, bytes]] = {}  # topic -> (index, last message) to re-send live
        self._server: Any = None
        self._context: Any = None
        self._live: list[Any] | None = None
        if live:
            self._start_live(topics, live_host, live_port)
        try:
            self._open(file, overwrite, chunk_size, compression)
        except BaseException:
            self._stop_live()
            raise
        self._fsyncer = _Fsyncer(self._file.fileno()) if fsync else None
        self._closed = False

    # ------------------------------------------------------------ set-up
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

    def _start_live(self, topics: dict[str, tuple[str, str]], host: str, port: int) -> None:
        try:
            import foxglove
        except ImportError:
            raise ConfigError("live=True (--foxglove) needs the Foxglove SDK: pip install foxglove-sdk") from None
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ConfigError(f"live_port must be an integer in 0-65535, found {port!r}")
        context = foxglove.Context()
        self._context = context
        self._live = [
            foxglove.Channel(topic, message_encoding="json", context=context,
                             schema=foxglove.Schema(name=schema, encoding="jsonschema",
                                                    data=json.dumps(_SCHEMAS[schema]).encode()))
            for topic, schema in topics.values()
        ]
        self._server = foxglove.start_server(name=f"telesurg {self.process}", host=host, port=port,
                                             context=context, server_listener=_latch_listener(self))

    def _resend_latched(self, topic: str) -> None:
        """Send a latched topic's last message again (to the client that just subscribed, and the others)."""
        entry = self._latched.get(topic)
        live = self._live
        if entry is not None and live is not None:
            live[entry[0]].log(entry[1], log_time=self.clock.now_ns())

    def _stop_live(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None
        if self._live is not None:
            for channel in self._live:
                channel.close()
            self._live = None

    # ------------------------------------------------------------ state
    @property
    def live_port(self) -> int | None:
        """Port of the live Foxglove WebSocket server (``ws://host:port``), or None if not live."""
        return None if self._server is None else int(self._server.port)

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

    # ------------------------------------------------------------ core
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
            self._live[kind].log(data, log_time=now)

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

    # ------------------------------------------------------------ writers
    def command(self, t_ns: int, position_mm: Floats, orientation_wxyz: Floats,
                buttons: int, predicted: bool) -> None:
        """Log a tool-tip command (``telesurg.Command``).

        Parameters
        ----------
        t_ns : int
            Sample time, ns.
        position_mm : sequence of float, shape (3,)
        orientation_wxyz : sequence of float, shape (4,)
            Unit quaternion (w, x, y, z).
        buttons : int
            Button bit mask (bit i set: button i pressed).
        predicted : bool
            True if the slave predicted this command (the packet was missing).
        """
        x, y, z = position_mm.tolist() if isinstance(position_mm, np.ndarray) else position_mm
        w, qx, qy, qz = orientation_wxyz.tolist() if isinstance(orientation_wxyz, np.ndarray) else orientation_wxyz
        sec, nsec = divmod(t_ns, _NS)
        text = _COMMAND_FMT % (sec, nsec, float(x), float(y), float(z), float(w), float(qx), float(qy),
                               float(qz), buttons, "true" if predicted else "false")
        if _nonfinite(text):
            text = _encode(_command_dict(t_ns, position_mm, orientation_wxyz, buttons, predicted))
        self._put(_COMMAND, t_ns, text)

    def wrench(self, t_ns: int, force_N: Floats, torque_Nm: Floats, depth_mm: float) -> None:
        """Log the sensed wrench at the tool and the insertion depth (``telesurg.Wrench``).

        Parameters
        ----------
        t_ns : int
        force_N : sequence of float, shape (3,)
            Newtons, ``fz > 0`` when the tool pushes into the tissue (the CSV contract).
        torque_Nm : sequence of float, shape (3,)
        depth_mm : float
        """
        fx, fy, fz = force_N.tolist() if isinstance(force_N, np.ndarray) else force_N
        tx, ty, tz = torque_Nm.tolist() if isinstance(torque_Nm, np.ndarray) else torque_Nm
        sec, nsec = divmod(t_ns, _NS)
        text = _WRENCH_FMT % (sec, nsec, float(fx), float(fy), float(fz), float(tx), float(ty), float(tz),
                              float(depth_mm))
        if _nonfinite(text):
            text = _encode(_wrench_dict(t_ns, force_N, torque_Nm, depth_mm))
        self._put(_WRENCH, t_ns, text)

    def prediction(self, t_ns: int, stream: str, mean: Floats,
                   cov: Sequence[Floats] | NDArray[Any]) -> None:
        """Log a prediction with its covariance (``telesurg.Prediction``).

        Parameters
        ----------
        t_ns : int
        stream : str
            What is predicted, e.g. ``"position"`` or ``"force"``.
        mean : array-like, shape (n,)
        cov : array-like, shape (n, n)
        """
        stream_json = self._modes.get(stream)
        if stream_json is None:
            stream_json = self._modes.setdefault(stream, json.dumps(str(stream)))
        rows = cov.tolist() if isinstance(cov, np.ndarray) else cov
        sec, nsec = divmod(t_ns, _NS)
        text = _PREDICTION_FMT % (sec, nsec, stream_json, _numbers(mean), "],[".join([_numbers(r) for r in rows]))
        if _nonfinite(text):
            text = _encode({"timestamp": _time(t_ns), "stream": str(stream), "mean": _floats(mean),
                            "cov": [_floats(r) for r in rows]})
        self._put(_PREDICTION, t_ns, text)

    def rendered_force(self, t_ns: int, force_N: Floats, mode: str) -> None:
        """Log the force rendered on the master device (``telesurg.RenderedForce``).

        Parameters
        ----------
        t_ns : int
        force_N : sequence of float, shape (3,)
        mode : str
            Rendering mode (e.g. ``"sensed"``, ``"predicted"``, ``"assist"``).
        """
        mode_json = self._modes.get(mode)
        if mode_json is None:
            mode_json = self._modes.setdefault(mode, json.dumps(str(mode)))
        fx, fy, fz = force_N.tolist() if isinstance(force_N, np.ndarray) else force_N
        sec, nsec = divmod(t_ns, _NS)
        text = _RENDERED_FMT % (sec, nsec, float(fx), float(fy), float(fz), mode_json)
        if _nonfinite(text):
            text = _encode(_rendered_dict(t_ns, force_N, mode))
        self._put(_RENDERED, t_ns, text)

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

        Parameters
        ----------
        t_ns : int
        position_mm : sequence of float, shape (3,)
            Tip position in ``frame_id``, mm.
        orientation_wxyz : sequence of float, shape (4,)
            Unit quaternion (w, x, y, z); stored in Foxglove's (x, y, z, w) order.
        frame_id : str, default "port"
            The frame; :func:`export_demonstration_csv` needs ``"port"``.
        """
        frame_json = self._modes.get(frame_id)
        if frame_json is None:
            frame_json = self._modes.setdefault(frame_id, json.dumps(str(frame_id)))
        x, y, z = position_mm.tolist() if isinstance(position_mm, np.ndarray) else position_mm
        w, qx, qy, qz = orientation_wxyz.tolist() if isinstance(orientation_wxyz, np.ndarray) else orientation_wxyz
        sec, nsec = divmod(t_ns, _NS)
        text = _POSE_FMT % (sec, nsec, frame_json, float(x) * 1e-3, float(y) * 1e-3, float(z) * 1e-3,
                            float(qx), float(qy), float(qz), float(w))
        if _nonfinite(text):
            text = _encode(_pose_dict(t_ns, position_mm, orientation_wxyz, frame_id))
        self._put(_TIP_POSE, t_ns, text)

    def joints(self, t_ns: int, names: Sequence[str], positions_rad: Floats) -> None:
        """Log joint positions (``foxglove.JointStates``).

        Parameters
        ----------
        t_ns : int
        names : sequence of str, shape (n,)
        positions_rad : sequence of float, shape (n,)
            Radians for a revolute joint; metres for a prismatic one (Foxglove's unit).
        """
        key = tuple(names)
        prefixes = self._joint_names.get(key)
        if prefixes is None:
            prefixes = self._joint_names.setdefault(key, [f'{{"name":{json.dumps(str(n))},"position":'
                                                          for n in key])
        values = [repr(float(v)) for v in (positions_rad.tolist() if isinstance(positions_rad, np.ndarray)
                                           else positions_rad)]
        if len(values) != len(prefixes):
            raise ValueError(f"joints: {len(prefixes)} names but {len(values)} positions")
        sec, nsec = divmod(t_ns, _NS)
        body = ",".join(p + v + "}" for p, v in zip(prefixes, values, strict=True))
        text = _JOINTS_FMT % (sec, nsec, body)
        if _nonfinite(text):
            text = _encode({"timestamp": _time(t_ns), "joints": [
                {"name": str(n), "position": float(v)} for n, v in zip(key, positions_rad, strict=True)]})
        self._put(_JOINTS, t_ns, text)

    def frame_transforms(self, t_ns: int, transforms: Sequence[FrameTransform]) -> None:
        """Log frame transforms on ``/tf`` (``foxglove.FrameTransforms``, metres) for Foxglove's 3D panel.

        Parameters
        ----------
        t_ns : int
        transforms : sequence of FrameTransform
            ``(parent, child, translation_mm, rotation_wxyz)`` each.
        """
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

        Parameters
        ----------
        t_ns : int
        level : str or int
            ``"debug"``, ``"info"``, ``"warning"``, ``"error"``, ``"fatal"`` (any
            case), or Foxglove's number 0-5.
        message : str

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

        For what the fixed writers do not cover, e.g. the robot description
        Foxglove's 3D panel reads from ``/robot_description``
        (:func:`telesurg.teleop._foxglove.publish_robot_description`).  Not
        meant for the 1 kHz loop: the message is a dict encoded with ``json``.

        Parameters
        ----------
        t_ns : int
            Sample time, ns (the message's ``publish_time``).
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
            self._latched[topic] = (entry[0], text.encode())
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
                import foxglove

                self._live.append(foxglove.Channel(topic, message_encoding="json", context=self._context,
                                                   schema=foxglove.Schema(name=schema_name, encoding="jsonschema",
                                                                          data=data)))
            entry = self._extra[topic] = (len(self._channels) - 1, schema_name, data)
        return entry


# ---------------------------------------------------------------------------
# reading

@dataclass(frozen=True, eq=False)
class TopicLog:
    """The messages of one topic, in file order.

    Attributes
    ----------
    topic, schema : str
        Topic and schema name (e.g. ``"/slave/wrench"``, ``"telesurg.Wrench"``).
    log_time_ns : ndarray of int64, shape (n,)
        When each message was logged (the process clock), ns.
    t_ns : ndarray of int64, shape (n,)
        Each message's own sample time (MCAP ``publish_time``), ns.
    raw : tuple of bytes, shape (n,)
        The JSON of each message.
    """

    topic: str
    schema: str
    log_time_ns: NDArray[np.int64]
    t_ns: NDArray[np.int64]
    raw: tuple[bytes, ...] = field(repr=False)

    def __len__(self) -> int:
        return len(self.raw)

    @cached_property
    def messages(self) -> list[Any]:
        """Each message decoded from JSON (decoded once, on first use)."""
        out = []
        for k, data in enumerate(self.raw):
            try:
                out.append(json.loads(data))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise DataError(f"topic {self.topic}: message {k} is not valid JSON ({exc})") from None
        return out

    def column(self, path: str) -> NDArray[np.float64]:
        """One numeric field of every message, as floats (``null`` -> NaN).

        Parameters
        ----------
        path : str
            Field names joined with dots, e.g. ``"force_N"`` (gives shape (n, 3))
            or ``"pose.position.x"`` (shape (n,)).

        Raises
        ------
        DataError
            If a message lacks the field or it is not numeric or of a varying length.
        """
        keys = path.split(".")
        values = []
        for k, msg in enumerate(self.messages):
            value = msg
            for key in keys:
                if not isinstance(value, dict) or key not in value:
                    raise DataError(f"topic {self.topic}: message {k} has no field {path!r}")
                value = value[key]
            values.append(value)
        try:
            return np.array(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise DataError(f"topic {self.topic}: field {path!r} is not numeric with one shape") from None


@dataclass(frozen=True, eq=False)
class SessionRecord:
    """What :func:`read_session` found in a log.

    Attributes
    ----------
    path : str
    process : str or None
        ``"master"`` or ``"slave"``; None for an MCAP file not written by :class:`SessionLog`.
    metadata : dict of str to str
        The ``telesurg.session`` metadata record (process, flush interval, clock, version).
    complete : bool
        True if the file ends with its footer (closed cleanly).  False if the
        writer was killed or the file was cut: the messages are those up to
        the last complete chunk.
    stopped : str or None
        Why reading stopped early (with the byte offset), when ``complete`` is False.
    topics : dict of str to TopicLog
        Every topic that has at least one message, by name.
    """

    path: str
    process: str | None
    metadata: Mapping[str, str]
    complete: bool
    stopped: str | None
    topics: Mapping[str, TopicLog]

    def get(self, topic: str) -> TopicLog | None:
        """The topic's messages, or None if it has none."""
        return self.topics.get(topic)

    def of(self, kind: str) -> TopicLog | None:
        """The messages of one kind (``"wrench"``, ``"tip_pose"``…) of this log's process, or None."""
        if self.process is None or kind not in _KINDS:
            return None
        return self.topics.get(_KINDS[kind][0].format(p=self.process))

    @property
    def message_counts(self) -> dict[str, int]:
        return {name: len(t) for name, t in self.topics.items()}

    @property
    def span_ns(self) -> tuple[int, int] | None:
        """First and last ``log_time`` over every message, or None without messages."""
        if not self.topics:
            return None
        return (min(int(t.log_time_ns[0]) for t in self.topics.values()),
                max(int(t.log_time_ns[-1]) for t in self.topics.values()))


def _truncation_errors() -> tuple[type[BaseException], ...]:
    """Exceptions the mcap reader raises on a cut or damaged record."""
    from mcap.exceptions import McapError

    errors: list[type[BaseException]] = [McapError, struct.error, ValueError, EOFError]
    with contextlib.suppress(ImportError):
        import zstandard

        errors.append(zstandard.ZstdError)
    with contextlib.suppress(ImportError):  # lz4.frame raises RuntimeError on a cut frame
        import lz4.frame  # noqa: F401

        errors.append(RuntimeError)
    return tuple(errors)


class _CappedReader:
    """A binary file whose ``read(n)`` never asks for more than what is left of it.

    A damaged length field inside a record would otherwise make the mcap
    reader allocate that many bytes.
    """

    def __init__(self, raw: Any, size: int) -> None:
        self._raw = raw
        self._pos = 0
        self._size = size

    def read(self, n: int = -1) -> bytes:
        data: bytes = self._raw.read(self._size - self._pos if n < 0 else min(n, self._size - self._pos))
        self._pos += len(data)
        return data

    def tell(self) -> int:
        return self._pos


def read_session(path: PathLike) -> SessionRecord:
    """Read a session log, also one whose writer was killed (no summary, no footer).

    The file is read linearly (the mcap package's stream reader, CRCs checked):
    a cut or damaged chunk ends the reading, and everything before it is kept.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    SessionRecord

    Raises
    ------
    DataError
        If the file does not exist, is empty, is not MCAP, or ends before the
        end of its header.
    """
    from mcap.exceptions import EndOfFile, InvalidMagic
    from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    file = os.fspath(path)
    try:
        st = os.stat(file)
    except FileNotFoundError:
        raise DataError("no such file: expected a session log (.mcap)", file=file) from None
    except OSError as exc:
        raise DataError(f"cannot open file: {exc.strerror or exc}", file=file) from None
    if stat.S_ISDIR(st.st_mode):
        raise DataError("is a directory, expected a session log (.mcap)", file=file)
    if st.st_size == 0:
        raise DataError("file is empty, expected a session log (MCAP)", file=file)
    truncation = _truncation_errors()
    header_errors: tuple[type[BaseException], ...] = (*truncation, StopIteration)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    by_channel: dict[int, tuple[list[int], list[int], list[bytes]]] = {}
    metadata: dict[str, str] = {}
    complete = False
    stopped = None
    try:
        fh = open(file, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise DataError(f"cannot open file: {exc.strerror or exc}", file=file) from None
    with fh:
        capped = _CappedReader(fh, st.st_size)
        limit = max(st.st_size, 1 << 16)
        records = StreamReader(cast(IO[bytes], capped), validate_crcs=True, record_size_limit=limit).records
        try:
            header = next(records)
        except InvalidMagic:
            raise DataError("not an MCAP file (its first bytes are not the MCAP magic)", file=file) from None
        except header_errors:
            if st.st_size < 8:
                raise DataError(f"not an MCAP file (only {st.st_size} bytes)", file=file) from None
            raise DataError("truncated MCAP file: it ends inside its header", file=file) from None
        if not isinstance(header, Header):
            raise DataError(f"not an MCAP session log: expected a header record, found {type(header).__name__}",
                            file=file)
        try:
            for record in records:
                if isinstance(record, Message):
                    lists = by_channel.get(record.channel_id)
                    if lists is None:
                        if record.channel_id not in channels:
                            raise ValueError(f"message on unknown channel {record.channel_id}")
                        lists = by_channel[record.channel_id] = ([], [], [])
                    lists[0].append(record.log_time)
                    lists[1].append(record.publish_time)
                    lists[2].append(record.data)
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
                elif isinstance(record, Metadata) and record.name == SESSION_METADATA:
                    metadata = dict(record.metadata)
                elif isinstance(record, Footer):
                    complete = True
        except EndOfFile:
            stopped = f"the file ends at byte {capped.tell()} without the MCAP footer (the writer did not close it)"
        except truncation as exc:
            stopped = f"a cut or damaged record near byte {capped.tell()} of {st.st_size} ({exc})"
    topics: dict[str, TopicLog] = {}
    for cid, (log_times, pub_times, raw) in by_channel.items():
        topic, schema = channels[cid]
        if topic in topics:  # two channels on one topic: keep them together, in log-time order
            old = topics[topic]
            log_times = [*old.log_time_ns.tolist(), *log_times]
            pub_times = [*old.t_ns.tolist(), *pub_times]
            raw = [*old.raw, *raw]
            order = np.argsort(np.asarray(log_times), kind="stable")
            log_times = [log_times[i] for i in order]
            pub_times = [pub_times[i] for i in order]
            raw = [raw[i] for i in order]
        topics[topic] = TopicLog(topic, schema, np.asarray(log_times, dtype=np.int64),
                                 np.asarray(pub_times, dtype=np.int64), tuple(raw))
    process = metadata.get("process")
    return SessionRecord(file, process if process in PROCESSES else None, metadata, complete,
                         None if complete else stopped, topics)


# ---------------------------------------------------------------------------
# summary

def _flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for k, v in obj.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: obj}


def _number(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        return None
    return float(x)


def _nanmax(values: NDArray[np.float64]) -> float | None:
    """Largest finite value, or None if there is none."""
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else None


def _safety_summary(topic: TopicLog, start_ns: int, end_ns: int) -> dict[str, Any]:
    msgs = topic.messages
    order = np.argsort(topic.t_ns, kind="stable")
    transitions = []
    time_in: dict[str, float] = {}
    state = None
    since = start_ns
    for i in order:
        m, t = msgs[i], int(topic.t_ns[i])
        transitions.append({"t_s": (t - start_ns) / 1e9, "from_state": m.get("from_state"),
                            "to_state": m.get("to_state"), "reason": m.get("reason")})
        if state is None:
            state = m.get("from_state")
        t_c = min(max(t, since), end_ns)
        time_in[str(state)] = time_in.get(str(state), 0.0) + (t_c - since) / 1e9
        state, since = m.get("to_state"), t_c
    time_in[str(state)] = time_in.get(str(state), 0.0) + max(0, end_ns - since) / 1e9
    return {"transitions": transitions, "time_in_state_s": time_in, "final_state": state}


def _rms_against_latest(t_ref: NDArray[np.int64], v_ref: NDArray[np.float64], t: NDArray[np.int64],
                        v: NDArray[np.float64]) -> float | None:
    """RMS norm of ``v`` minus the latest ``v_ref`` sample at or before each ``t`` (None if none precedes)."""
    order = np.argsort(t_ref, kind="stable")
    k = np.searchsorted(t_ref[order], t, side="right") - 1
    ok = k >= 0
    if not ok.any():
        return None
    err = v[ok] - v_ref[order][k[ok]]
    return float(np.sqrt(np.nanmean(np.sum(err * err, axis=1))))


def _tip_mm(tip: TopicLog) -> NDArray[np.float64]:
    return np.column_stack([tip.column(f"pose.position.{a}") for a in "xyz"]) * 1e3


def _tracking_rms_mm(command: TopicLog, tip: TopicLog) -> float | None:
    """RMS distance between the tip and the latest command at or before each tip sample, mm."""
    return _rms_against_latest(command.t_ns, command.column("position_mm"), tip.t_ns, _tip_mm(tip))


def compare_sessions(master_path: PathLike, slave_path: PathLike) -> dict[str, Any]:
    """What the operator asked for against what the patient got: one session's master and slave logs.

    Both logs are on one time base (``CLOCK_MONOTONIC`` of one machine), so each
    sample is compared with the latest sample of the other end at or before it.

    Returns
    -------
    dict
        ``tracking_rms_mm``: the slave's measured tip against the master's
        latest command (network delay, prediction, supervisor and IK lag
        together); ``prediction_rms_mm``: the position the slave followed
        (received, predicted or the supervisor's) against the master's latest
        command; ``force_rms_N``: the force the master rendered from
        (received or predicted) against the slave's latest sensed force.
        Entries are None when a log lacks the topics.

    Raises
    ------
    DataError
        As for :func:`read_session`, or if the logs are not a master's and a slave's.
    """
    m, s = read_session(master_path), read_session(slave_path)
    if m.process != "master" or s.process != "slave":
        raise DataError(f"expected a master's and a slave's log, found {m.process!r} ({m.path}) and "
                        f"{s.process!r} ({s.path})")
    out: dict[str, Any] = {"tracking_rms_mm": None, "prediction_rms_mm": None, "force_rms_N": None}
    m_cmd, s_tip, s_cmd = m.of("command"), s.of("tip_pose"), s.of("command")
    if m_cmd is not None and s_tip is not None:
        out["tracking_rms_mm"] = _tracking_rms_mm(m_cmd, s_tip)
    if m_cmd is not None and s_cmd is not None:
        out["prediction_rms_mm"] = _rms_against_latest(m_cmd.t_ns, m_cmd.column("position_mm"), s_cmd.t_ns,
                                                       s_cmd.column("position_mm"))
    m_force, s_wrench = m.of("prediction"), s.of("wrench")
    if m_force is not None and s_wrench is not None:
        keep = np.array([msg.get("stream") == "force" for msg in m_force.messages], dtype=bool)
        if keep.any():
            out["force_rms_N"] = _rms_against_latest(s_wrench.t_ns, s_wrench.column("force_N"),
                                                     m_force.t_ns[keep], m_force.column("mean")[keep])
    return _finite(out)  # type: ignore[no-any-return]


def summarize(path: PathLike) -> dict[str, Any]:
    """What a session did, JSON-ready.

    Returns
    -------
    dict
        ``file``, ``process``, ``complete``, ``stopped``; ``duration_s`` (first
        to last ``log_time``); ``messages`` and ``message_counts`` per topic;
        ``loop`` (the last loop statistics: ``rate_hz``, ``lateness_us``,
        ``overruns``, ``skipped``, ``ticks``); ``link`` (``last``, ``mean`` and
        ``max`` of each numeric link metric whose dotted name holds ``loss`` or ``rtt``,
        negative values, used as "no sample yet", left out); ``safety``
        (``transitions`` with ``t_s`` from the session start, ``time_in_state_s``
        up to the last message, ``final_state``); ``tracking_rms_mm`` (tip pose
        against the latest command at or before it; both in the port frame);
        ``peak_force_N`` (largest sensed force norm), ``peak_rendered_force_N``
        and ``max_depth_mm``.  An entry is None when its topics were not logged.

    Raises
    ------
    DataError
        As for :func:`read_session`.
    """
    rec = read_session(path)
    span = rec.span_ns
    start_ns, end_ns = span if span is not None else (0, 0)
    out: dict[str, Any] = {
        "file": rec.path, "process": rec.process, "complete": rec.complete, "stopped": rec.stopped,
        "duration_s": (end_ns - start_ns) / 1e9,
        "messages": sum(rec.message_counts.values()), "message_counts": rec.message_counts,
        "loop": None, "link": None, "safety": None, "tracking_rms_mm": None,
        "peak_force_N": None, "peak_rendered_force_N": None, "max_depth_mm": None,
    }
    loop = rec.of("loop")
    if loop is not None:
        last = loop.messages[-1].get("stats", {})
        out["loop"] = {"messages": len(loop),
                       **{k: last[k] for k in ("rate_hz", "lateness_us", "overruns", "skipped", "ticks") if k in last}}
    link = rec.of("link")
    if link is not None:
        series: dict[str, list[float]] = {}
        for m in link.messages:
            for key, value in _flatten(m.get("metrics", {})).items():
                x = _number(value)
                if ("loss" in key or "rtt" in key) and x is not None and x >= 0:
                    series.setdefault(key, []).append(x)
        out["link"] = {"messages": len(link), **{k: {"last": v[-1], "mean": float(np.mean(v)), "max": max(v)}
                                                 for k, v in series.items()}}
    safety = rec.of("safety")
    if safety is not None:
        out["safety"] = _safety_summary(safety, start_ns, end_ns)
    command, tip = rec.of("command"), rec.of("tip_pose")
    if command is not None and tip is not None:
        out["tracking_rms_mm"] = _tracking_rms_mm(command, tip)
    wrench = rec.of("wrench")
    if wrench is not None:
        out["peak_force_N"] = _nanmax(np.linalg.norm(wrench.column("force_N"), axis=1))
        out["max_depth_mm"] = _nanmax(wrench.column("depth_mm"))
    rendered = rec.of("rendered_force")
    if rendered is not None:
        out["peak_rendered_force_N"] = _nanmax(np.linalg.norm(rendered.column("force_N"), axis=1))
    return _finite(out)  # type: ignore[no-any-return]


# ---------------------------------------------------------------------------
# export

def export_demonstration_csv(path_mcap: PathLike, out_csv: PathLike, demo_id: str = "session", *,
                             min_samples: int = 200, contact_force_N: float = 1.0) -> Demonstration:
    """Write a slave log as one demonstration in the CSV contract (``demo,t_s,x_mm,…,tz_Nm``).

    Each sensed wrench sample (``/slave/wrench``) becomes a row; the tip
    position (``/slave/tip_pose``, port frame, converted to mm) is linearly
    interpolated onto its time.  Wrench samples outside the span of the tip
    poses are left out; a repeated wrench time keeps the first sample.
    ``t_s`` counts from the first row.  The file is written atomically by
    :func:`telesurg.data.write_csv` and passes :func:`telesurg.data.read_csv`
    with the same ``min_samples`` and ``contact_force_N``.

    A session in which the tool never touched the tissue (``max fz_N <
    contact_force_N``) is not a demonstration: it raises ``DataError``
    ("demo never touches the tissue …") and writes nothing.  Pass
    ``contact_force_N=-math.inf`` to export it anyway (``read_csv`` then needs
    the same setting).

    Parameters
    ----------
    path_mcap : str or path-like
        A slave's session log (a killed one is fine: what was flushed is used).
    out_csv : str or path-like
    demo_id : str, default "session"
    min_samples : int, default 200
    contact_force_N : float, default 1.0
        As for :func:`telesurg.data.read_csv`.

    Returns
    -------
    Demonstration
        What was written.

    Raises
    ------
    DataError
        If the log is unreadable, lacks the slave's tip pose or wrench, the
        tip poses are not in the port frame, or the demonstration fails the
        CSV contract's checks (too short, non-finite, no tissue contact).
        Nothing is written.
    """
    from telesurg.data import Demonstration, write_csv
    from telesurg.data._validate import check_read_parameters, validate_demonstration

    n_min, f_min = check_read_parameters(min_samples, contact_force_N)
    rec = read_session(path_mcap)
    topics = session_topics("slave")
    tip, wrench = rec.get(topics["tip_pose"][0]), rec.get(topics["wrench"][0])
    if tip is None or wrench is None:
        missing = [name for name, t in ((topics["tip_pose"][0], tip), (topics["wrench"][0], wrench)) if t is None]
        raise DataError(
            f"expected the slave's tip pose and wrench, found no {' and no '.join(missing)} messages "
            f"(this log's process: {rec.process or 'unknown'})", file=rec.path)
    frames = {m.get("frame_id") for m in tip.messages}
    if frames != {"port"}:
        raise DataError(f"expected tip poses in the 'port' frame, found frames {sorted(map(str, frames))}",
                        file=rec.path)
    t_tip = tip.t_ns
    tip_order = np.argsort(t_tip, kind="stable")
    t_tip = t_tip[tip_order]
    p_tip = (np.column_stack([tip.column(f"pose.position.{a}") for a in "xyz"]) * 1e3)[tip_order]
    t_tip, first = np.unique(t_tip, return_index=True)
    p_tip = p_tip[first]

    t_w, first_w = np.unique(wrench.t_ns, return_index=True)  # sorted, first sample of a repeated time
    force = wrench.column("force_N")[first_w]
    torque = wrench.column("torque_Nm")[first_w]
    keep = (t_w >= t_tip[0]) & (t_w <= t_tip[-1])
    t_w, force, torque = t_w[keep], force[keep], torque[keep]
    if t_w.size == 0:
        raise DataError("no wrench sample lies within the span of the tip poses", file=rec.path, demo=demo_id)
    t_rel = (t_w - t_w[0]).astype(np.float64)
    t_tip_rel = (t_tip - t_w[0]).astype(np.float64)
    position = np.column_stack([np.interp(t_rel, t_tip_rel, p_tip[:, j]) for j in range(3)])
    demo = Demonstration(demo_id, t_s=t_rel / 1e9, position_mm=position, force_N=force, torque_Nm=torque)
    validate_demonstration(demo, min_samples=n_min, contact_force_N=f_min, file=rec.path)
    write_csv([demo], out_csv)
    return demo
