"""Session logs, what a message is: the topics, their JSON Schemas and the JSON encoding.

The kinds of message, their topics and schemas are tabulated in
:mod:`telesurg.teleop._log`.  The 1 kHz messages have fixed formatters
(``_*_FMT``), each with the dict it must equal (``_*_dict``), used when a
number is not finite (JSON has no NaN: ``null``) and as the tests' oracle.
"""

from __future__ import annotations

import enum
import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from telesurg.errors import ConfigError

__all__ = ["FrameTransform", "session_topics"]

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


def command_text(t_ns: int, position_mm: Floats, orientation_wxyz: Floats, buttons: int, predicted: bool) -> str:
    """The JSON of a ``telesurg.Command`` (:meth:`SessionLog.command`)."""
    x, y, z = position_mm.tolist() if isinstance(position_mm, np.ndarray) else position_mm
    w, qx, qy, qz = orientation_wxyz.tolist() if isinstance(orientation_wxyz, np.ndarray) else orientation_wxyz
    sec, nsec = divmod(t_ns, _NS)
    text = _COMMAND_FMT % (sec, nsec, float(x), float(y), float(z), float(w), float(qx), float(qy),
                           float(qz), buttons, "true" if predicted else "false")
    if _nonfinite(text):
        text = _encode(_command_dict(t_ns, position_mm, orientation_wxyz, buttons, predicted))
    return text


def wrench_text(t_ns: int, force_N: Floats, torque_Nm: Floats, depth_mm: float) -> str:
    """The JSON of a ``telesurg.Wrench`` (:meth:`SessionLog.wrench`)."""
    fx, fy, fz = force_N.tolist() if isinstance(force_N, np.ndarray) else force_N
    tx, ty, tz = torque_Nm.tolist() if isinstance(torque_Nm, np.ndarray) else torque_Nm
    sec, nsec = divmod(t_ns, _NS)
    text = _WRENCH_FMT % (sec, nsec, float(fx), float(fy), float(fz), float(tx), float(ty), float(tz),
                          float(depth_mm))
    if _nonfinite(text):
        text = _encode(_wrench_dict(t_ns, force_N, torque_Nm, depth_mm))
    return text


def prediction_text(t_ns: int, stream: str, stream_json: str, mean: Floats,
                    cov: Sequence[Floats] | NDArray[Any]) -> str:
    """The JSON of a ``telesurg.Prediction`` (:meth:`SessionLog.prediction`; ``stream_json``: ``stream`` as JSON)."""
    rows = cov.tolist() if isinstance(cov, np.ndarray) else cov
    sec, nsec = divmod(t_ns, _NS)
    text = _PREDICTION_FMT % (sec, nsec, stream_json, _numbers(mean), "],[".join([_numbers(r) for r in rows]))
    if _nonfinite(text):
        text = _encode({"timestamp": _time(t_ns), "stream": str(stream), "mean": _floats(mean),
                        "cov": [_floats(r) for r in rows]})
    return text


def rendered_text(t_ns: int, force_N: Floats, mode: str, mode_json: str) -> str:
    """The JSON of a ``telesurg.RenderedForce`` (:meth:`SessionLog.rendered_force`; ``mode_json``: ``mode`` as JSON)."""
    fx, fy, fz = force_N.tolist() if isinstance(force_N, np.ndarray) else force_N
    sec, nsec = divmod(t_ns, _NS)
    text = _RENDERED_FMT % (sec, nsec, float(fx), float(fy), float(fz), mode_json)
    if _nonfinite(text):
        text = _encode(_rendered_dict(t_ns, force_N, mode))
    return text


def pose_text(t_ns: int, position_mm: Floats, orientation_wxyz: Floats, frame_id: str, frame_json: str) -> str:
    """The JSON of a ``foxglove.PoseInFrame``, metres (:meth:`SessionLog.tip_pose`; ``frame_json``: as JSON)."""
    x, y, z = position_mm.tolist() if isinstance(position_mm, np.ndarray) else position_mm
    w, qx, qy, qz = orientation_wxyz.tolist() if isinstance(orientation_wxyz, np.ndarray) else orientation_wxyz
    sec, nsec = divmod(t_ns, _NS)
    text = _POSE_FMT % (sec, nsec, frame_json, float(x) * 1e-3, float(y) * 1e-3, float(z) * 1e-3,
                        float(qx), float(qy), float(qz), float(w))
    if _nonfinite(text):
        text = _encode(_pose_dict(t_ns, position_mm, orientation_wxyz, frame_id))
    return text


def joints_text(t_ns: int, names: tuple[str, ...], prefixes: list[str], positions_rad: Floats) -> str:
    """The JSON of a ``foxglove.JointStates`` (:meth:`SessionLog.joints`; ``prefixes``: each joint's
    ``{"name":...,"position":`` text); ValueError if the numbers of names and positions differ."""
    values = [repr(float(v)) for v in (positions_rad.tolist() if isinstance(positions_rad, np.ndarray)
                                       else positions_rad)]
    if len(values) != len(prefixes):
        raise ValueError(f"joints: {len(prefixes)} names but {len(values)} positions")
    sec, nsec = divmod(t_ns, _NS)
    body = ",".join(p + v + "}" for p, v in zip(prefixes, values, strict=True))
    text = _JOINTS_FMT % (sec, nsec, body)
    if _nonfinite(text):
        text = _encode({"timestamp": _time(t_ns), "joints": [
            {"name": str(n), "position": float(v)} for n, v in zip(names, positions_rad, strict=True)]})
    return text


class FrameTransform(NamedTuple):
    """Pose of ``child`` in ``parent``, for :meth:`SessionLog.frame_transforms` (millimetres)."""

    parent: str
    child: str
    translation_mm: Floats
    """Origin of ``child`` in ``parent``, mm, shape (3,)."""
    rotation_wxyz: Floats
    """Orientation of ``child`` in ``parent``, unit quaternion (w, x, y, z)."""


