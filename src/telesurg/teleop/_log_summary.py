"""Session logs, what a session did: :func:`summarize`, :func:`compare_sessions` (a master's log against
its slave's) and :func:`export_demonstration_csv` (a slave's log as training data)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from telesurg.errors import DataError

if TYPE_CHECKING:
    from telesurg.data import Demonstration
from telesurg.teleop._log_reader import TopicLog, read_session
from telesurg.teleop._log_schema import PathLike, _finite, session_topics

__all__ = ["compare_sessions", "export_demonstration_csv", "summarize"]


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
    min_samples, contact_force_N : int, float, default 200, 1.0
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
    p_tip = _tip_mm(tip)[tip_order]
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
