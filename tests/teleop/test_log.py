"""Session logs (MCAP): round trips, schemas, durability under SIGKILL, summary, CSV export, bad files."""

from __future__ import annotations

import enum
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import telesurg
from telesurg._clock import SimClock
from telesurg.data import read_csv
from telesurg.errors import ConfigError, DataError
from telesurg.teleop._log import (
    FrameTransform,
    SessionLog,
    export_demonstration_csv,
    read_session,
    session_topics,
    summarize,
)

MS = 1_000_000
S = 1_000_000_000


class State(enum.IntEnum):  # shaped like telesurg.link.SafetyState: logged by name
    IDLE = 0
    FRESH = 1
    HOLD = 3


def new_log(path: Path, process: str = "slave", clock: SimClock | None = None, **kw: Any) -> SessionLog:
    return SessionLog(path, process=process, clock=clock if clock is not None else SimClock(), fsync=False, **kw)


def stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // S, "nsec": t_ns % S}


# ---------------------------------------------------------------- round trip
def write_one_of_each(log: SessionLog, clock: SimClock) -> list[tuple[str, int, int, dict[str, Any]]]:
    """Log every kind once; return (kind, log_time, t_ns, the JSON each must decode to)."""
    expected = []

    def at(kind: str, t_ns: int, body: dict[str, Any]) -> None:
        expected.append((kind, clock.now_ns(), t_ns, body))

    clock.set(10 * MS)
    log.command(9 * MS, np.array([1.5, -2.25, 30.0]), (0.5, 0.5, -0.5, 0.5), 0b101, True)
    at("command", 9 * MS, {"timestamp": stamp(9 * MS), "position_mm": [1.5, -2.25, 30.0],
                           "orientation_wxyz": [0.5, 0.5, -0.5, 0.5], "buttons": 5, "predicted": True})
    clock.advance(MS)
    log.wrench(10 * MS, [0.1, -0.2, 3.5], np.array([1e-3, 0.0, -2e-3]), 12.75)
    at("wrench", 10 * MS, {"timestamp": stamp(10 * MS), "force_N": [0.1, -0.2, 3.5],
                           "torque_Nm": [1e-3, 0.0, -2e-3], "depth_mm": 12.75})
    clock.advance(MS)
    cov = np.array([[1.0, 0.1, 0.0], [0.1, 2.0, 0.0], [0.0, 0.0, 3.0]])
    log.prediction(11 * MS, "force", np.array([0.5, 0.25, 4.0]), cov)
    at("prediction", 11 * MS, {"timestamp": stamp(11 * MS), "stream": "force", "mean": [0.5, 0.25, 4.0],
                               "cov": cov.tolist()})
    clock.advance(MS)
    log.rendered_force(12 * MS, (0.0, 0.0, 2.5), "predicted")
    at("rendered_force", 12 * MS, {"timestamp": stamp(12 * MS), "force_N": [0.0, 0.0, 2.5], "mode": "predicted"})
    clock.advance(MS)
    log.safety(13 * MS, State.FRESH, State.HOLD, "prediction horizon exceeded")
    at("safety", 13 * MS, {"timestamp": stamp(13 * MS), "from_state": "FRESH", "to_state": "HOLD",
                           "reason": "prediction horizon exceeded"})
    clock.advance(MS)
    metrics = {"rtt_ms": {"p50": 1.5, "p99": None}, "rate": {"loss": 0.02}, "established": True}
    log.link(14 * MS, metrics)
    at("link", 14 * MS, {"timestamp": stamp(14 * MS), "metrics": metrics})
    clock.advance(MS)
    stats = {"ticks": 15, "rate_hz": 1000.0, "lateness_us": {"p50": 3.0, "p99": 40.0, "max": 90.0}}
    log.loop(15 * MS, stats)
    at("loop", 15 * MS, {"timestamp": stamp(15 * MS), "stats": stats})
    clock.advance(MS)
    log.tip_pose(16 * MS, (250.0, -125.0, 40.0), (0.5, 0.5, -0.5, 0.5))
    at("tip_pose", 16 * MS, {"timestamp": stamp(16 * MS), "frame_id": "port",
                             "pose": {"position": {"x": 0.25, "y": -0.125, "z": 0.04},
                                      "orientation": {"x": 0.5, "y": -0.5, "z": 0.5, "w": 0.5}}})
    clock.advance(MS)
    log.joints(17 * MS, ["yaw", "pitch", "insertion"], np.array([0.5, -0.25, 0.04]))
    at("joints", 17 * MS, {"timestamp": stamp(17 * MS), "joints": [
        {"name": "yaw", "position": 0.5}, {"name": "pitch", "position": -0.25},
        {"name": "insertion", "position": 0.04}]})
    clock.advance(MS)
    log.frame_transforms(18 * MS, [FrameTransform("world", "port", (0.0, 500.0, 1000.0), (1.0, 0.0, 0.0, 0.0))])
    at("frame_transforms", 18 * MS, {"transforms": [{
        "timestamp": stamp(18 * MS), "parent_frame_id": "world", "child_frame_id": "port",
        "translation": {"x": 0.0, "y": 0.5, "z": 1.0}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}]})
    clock.advance(MS)
    log.log(19 * MS, "warning", "force limit near: 9.5 N [70%]")
    at("log", 19 * MS, {"timestamp": stamp(19 * MS), "level": 3, "message": "force limit near: 9.5 N [70%]",
                        "name": "slave", "file": "", "line": 0})
    return expected


def test_every_message_type_round_trips(tmp_path: Path) -> None:
    clock = SimClock()
    path = tmp_path / "slave.mcap"
    with new_log(path, clock=clock) as log:
        expected = write_one_of_each(log, clock)
        assert log.messages_written == len(expected)
    rec = read_session(path)
    assert rec.complete and rec.stopped is None and rec.process == "slave"
    assert rec.metadata["process"] == "slave" and rec.metadata["telesurg_version"] == telesurg.__version__
    topics = session_topics("slave")
    assert {k for k, *_ in expected} == set(topics)  # every kind is covered
    assert set(rec.topics) == {topic for topic, _ in topics.values()}
    for kind, log_time, t_ns, body in expected:
        topic = rec.of(kind)
        assert topic is not None and topic.topic == topics[kind][0] and topic.schema == topics[kind][1]
        assert topic.messages == [body], kind
        assert topic.log_time_ns.tolist() == [log_time] and topic.t_ns.tolist() == [t_ns]
    assert rec.span_ns == (10 * MS, 20 * MS)


def test_fixed_formatters_equal_the_json_of_the_same_values(tmp_path: Path) -> None:
    """The hot formatters (command, wrench, tip pose, rendered force, joints, prediction) against json."""
    rng = np.random.default_rng(7)
    special = [0.0, -0.0, 5e-324, 1e-300, 1e300, -1.7976931348623157e308, 1, -3, 0.1, 1 / 3]
    n = 300
    values = rng.standard_normal((n, 10)) * 10.0 ** rng.integers(-12, 12, size=(n, 1))
    values[: len(special)] = np.array(special)[:, None]
    clock = SimClock()
    path = tmp_path / "fmt.mcap"
    with new_log(path, clock=clock) as log:
        for k, v in enumerate(values):
            # alternate numpy arrays, tuples of numpy scalars, lists of Python floats / ints
            p = v[:3] if k % 3 == 0 else tuple(v[:3]) if k % 3 == 1 else v[:3].tolist()
            q = v[3:7] if k % 2 else v[3:7].tolist()
            log.command(k, p, q, k, bool(k % 2))
            log.wrench(k, p, v[4:7], v[9])
            log.tip_pose(k, p, q)
            log.rendered_force(k, p, "sensed")
            log.joints(k, ["a", "b", "c"], p)
            log.prediction(k, "position", p, v[:9].reshape(3, 3))
    rec = read_session(path)
    for k, v in enumerate(values):
        f3, q = [float(x) for x in v[:3]], [float(x) for x in v[3:7]]
        ts = stamp(k)
        assert rec.topics["/slave/command"].messages[k] == {
            "timestamp": ts, "position_mm": f3, "orientation_wxyz": q, "buttons": k, "predicted": bool(k % 2)}
        assert rec.topics["/slave/wrench"].messages[k] == {
            "timestamp": ts, "force_N": f3, "torque_Nm": [float(x) for x in v[4:7]], "depth_mm": float(v[9])}
        pose = rec.topics["/slave/tip_pose"].messages[k]["pose"]
        assert [pose["position"][a] for a in "xyz"] == [x * 1e-3 for x in f3]
        assert [pose["orientation"][a] for a in "wxyz"] == q
        assert rec.topics["/slave/rendered_force"].messages[k]["force_N"] == f3
        assert [j["position"] for j in rec.topics["/slave/joint_states"].messages[k]["joints"]] == f3
        assert rec.topics["/slave/prediction"].messages[k] == {
            "timestamp": ts, "stream": "position", "mean": f3, "cov": v[:9].reshape(3, 3).tolist()}


def test_non_finite_numbers_are_null_and_read_back_as_nan(tmp_path: Path) -> None:
    path = tmp_path / "nan.mcap"
    with new_log(path) as log:
        log.wrench(1, (math.nan, math.inf, 1.0), (0.0, -math.inf, 0.0), math.nan)
        log.command(2, np.array([math.nan, 0.0, 1.0]), (1.0, 0.0, 0.0, 0.0), 0, False)
        log.tip_pose(3, (0.0, math.inf, 0.0), (1.0, 0.0, 0.0, 0.0))
        log.joints(4, ["infinity"], [math.nan])  # a name holding "inf" takes the checked path, still right
        log.prediction(5, "force", [math.nan], [[math.inf]])
        log.loop(6, {"rate_hz": math.nan, "ticks": 3})
    rec = read_session(path)
    def strict(constant: str) -> None:
        pytest.fail(f"non-JSON constant {constant} in a message")

    for topic in rec.topics.values():
        for raw in topic.raw:
            json.loads(raw, parse_constant=strict)
    w = rec.topics["/slave/wrench"]
    np.testing.assert_array_equal(w.column("force_N"), [[np.nan, np.nan, 1.0]])
    np.testing.assert_array_equal(w.column("torque_Nm"), [[0.0, np.nan, 0.0]])
    assert np.isnan(w.column("depth_mm")).all()
    assert np.isnan(rec.topics["/slave/command"].column("position_mm")[0, 0])
    assert np.isnan(rec.topics["/slave/tip_pose"].column("pose.position.y")).all()
    assert rec.topics["/slave/joint_states"].messages[0]["joints"] == [{"name": "infinity", "position": None}]
    assert rec.topics["/slave/prediction"].messages[0]["cov"] == [[None]]
    assert rec.topics["/slave/loop/stats"].messages[0]["stats"] == {"rate_hz": None, "ticks": 3}


# ---------------------------------------------------------------- schemas
FOXGLOVE = {"tip_pose": "foxglove.PoseInFrame", "joints": "foxglove.JointStates",
            "frame_transforms": "foxglove.FrameTransforms", "log": "foxglove.Log"}


def test_topics_and_schema_names(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    topics = session_topics("master")
    assert topics["command"] == ("/master/command", "telesurg.Command")
    assert topics["frame_transforms"] == ("/tf", "foxglove.FrameTransforms")
    assert all(schema.startswith("telesurg.") for kind, (_, schema) in topics.items() if kind not in FOXGLOVE)
    assert {kind: topics[kind][1] for kind in FOXGLOVE} == FOXGLOVE
    path = tmp_path / "master.mcap"
    with new_log(path, process="master") as log:
        log.command(1, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0, False)
    with open(path, "rb") as fh:  # a closed log has the summary: the seeking reader uses it
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None and summary.statistics.message_count == 1
    by_topic = {c.topic: (c.message_encoding, summary.schemas[c.schema_id]) for c in summary.channels.values()}
    assert set(by_topic) == {topic for topic, _ in topics.values()}
    for topic, schema_name in topics.values():
        encoding, schema = by_topic[topic]
        assert encoding == "json" and schema.encoding == "jsonschema" and schema.name == schema_name
        assert json.loads(schema.data)["title"] == schema_name


def test_messages_validate_against_their_json_schemas(tmp_path: Path) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    from mcap.reader import make_reader

    clock = SimClock()
    path = tmp_path / "s.mcap"
    with new_log(path, clock=clock) as log:
        write_one_of_each(log, clock)
    with open(path, "rb") as fh:
        seen = set()
        for schema, _channel, message in make_reader(fh).iter_messages():
            assert schema is not None
            document = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(document)
            jsonschema.validate(json.loads(message.data), document)
            seen.add(schema.name)
    assert len(seen) == len(session_topics("slave"))


def test_foxglove_messages_build_the_sdk_types(tmp_path: Path) -> None:
    """Our JSON field names are the Foxglove SDK's: each message constructs the SDK's own type."""
    fox = pytest.importorskip("foxglove.messages")
    clock = SimClock()
    path = tmp_path / "s.mcap"
    with new_log(path, clock=clock) as log:
        write_one_of_each(log, clock)
    rec = read_session(path)

    def ts(d: dict[str, int]) -> Any:
        return fox.Timestamp(d["sec"], d["nsec"])

    def build(kind: str, m: dict[str, Any]) -> Any:
        if kind == "tip_pose":
            return fox.PoseInFrame(timestamp=ts(m["timestamp"]), frame_id=m["frame_id"], pose=fox.Pose(
                position=fox.Vector3(**m["pose"]["position"]), orientation=fox.Quaternion(**m["pose"]["orientation"])))
        if kind == "joints":
            return fox.JointStates(timestamp=ts(m["timestamp"]), joints=[fox.JointState(**j) for j in m["joints"]])
        if kind == "frame_transforms":
            return fox.FrameTransforms(transforms=[fox.FrameTransform(
                timestamp=ts(t["timestamp"]), parent_frame_id=t["parent_frame_id"], child_frame_id=t["child_frame_id"],
                translation=fox.Vector3(**t["translation"]), rotation=fox.Quaternion(**t["rotation"]))
                for t in m["transforms"]])
        levels = {int(getattr(fox.LogLevel, n)): getattr(fox.LogLevel, n)
                  for n in ("Unknown", "Debug", "Info", "Warning", "Error", "Fatal")}
        assert sorted(levels) == list(range(6))
        return fox.Log(timestamp=ts(m["timestamp"]), level=levels[m["level"]], message=m["message"],
                       name=m["name"], file=m["file"], line=m["line"])

    for kind, schema in FOXGLOVE.items():
        topic = rec.of(kind)
        assert topic is not None and topic.schema == schema
        sdk = build(kind, topic.messages[0])
        assert type(sdk).__name__ == schema.split(".")[1] and sdk.encode()


# ---------------------------------------------------------------- durability
def test_flush_every_interval_of_log_time(tmp_path: Path) -> None:
    """While open, the file on disk holds exactly the messages up to the last flush (every 100 ms)."""
    clock = SimClock()
    path = tmp_path / "open.mcap"
    log = new_log(path, clock=clock)
    try:
        for i in range(351):
            clock.set(i * MS)
            log.wrench(i * MS, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), float(i))
            if i in (0, 99, 100, 150, 199, 200, 350):
                rec = read_session(path)
                assert not rec.complete and rec.stopped is not None and "footer" in rec.stopped
                wrench = rec.get("/slave/wrench")
                depth = [] if wrench is None else wrench.column("depth_mm").tolist()
                last_flush = (i // 100) * 100  # the write at 100 ms (and 200, 300) closes the chunk
                assert depth == ([] if i < 100 else list(map(float, range(last_flush + 1)))), i
                # the durability contract: everything logged at least flush_interval_s ago is on disk
                assert all(d in depth for d in range(i - 100 + 1)), i
        assert log.flushes == 3
    finally:
        log.close()
    assert read_session(path).complete


def test_maybe_flush_for_an_idle_logger(tmp_path: Path) -> None:
    clock = SimClock()
    path = tmp_path / "idle.mcap"
    with new_log(path, clock=clock) as log:
        log.wrench(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0)
        clock.set(50 * MS)
        assert not log.maybe_flush() and read_session(path).get("/slave/wrench") is None
        clock.set(100 * MS)
        assert log.maybe_flush() and len(read_session(path).topics["/slave/wrench"]) == 1


_CHILD = r"""
import os, signal, sys, time
from telesurg.teleop._log import SessionLog

class Clock:  # monotonic, remembering the last log time it gave
    last = 0
    def now_ns(self):
        self.last = time.monotonic_ns()
        return self.last

path, run_s = sys.argv[1], float(sys.argv[2])
clock = Clock()
log = SessionLog(path, process="slave", clock=clock)
start = time.monotonic_ns()
i = 0
while True:  # a 1 kHz loop
    t = time.monotonic_ns()
    log.wrench(t, (0.0, 0.0, 2.0), (0.0, 0.0, 0.0), float(i))
    log.command(t, (0.0, 0.0, float(i)), (1.0, 0.0, 0.0, 0.0), 0, False)
    i += 1
    if t - start >= run_s * 1e9:
        break
    time.sleep(max(0.0, (start + i * 1_000_000 - time.monotonic_ns()) * 1e-9))
sys.stdout.write(f"{clock.last} {i}\n")
sys.stdout.flush()
os.kill(os.getpid(), signal.SIGKILL)
"""


def _env() -> dict[str, str]:
    src = str(Path(telesurg.__file__).resolve().parents[1])
    env = dict(os.environ)
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def test_sigkilled_writer_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader

    runs = {tmp_path / f"killed{k}.mcap": run_s for k, run_s in enumerate((0.33, 0.385))}  # two flush phases
    procs = {p: subprocess.Popen([sys.executable, "-c", _CHILD, str(p), str(s)], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True, env=_env()) for p, s in runs.items()}
    for path, proc in procs.items():
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == -signal.SIGKILL, err
        last_log_ns, written = map(int, out.split())
        rec = read_session(path)
        assert not rec.complete and rec.process == "slave"
        wrench, command = rec.topics["/slave/wrench"], rec.topics["/slave/command"]
        kept = len(wrench)
        # a gap-free prefix of what was written, on both topics
        assert wrench.column("depth_mm").tolist() == list(map(float, range(kept)))
        assert command.column("position_mm")[:, 2].tolist() == list(map(float, range(len(command))))
        assert 0 < kept <= written and kept - 1 <= len(command) <= kept
        # everything logged up to 100 ms before the kill is there
        assert kept == written or int(wrench.log_time_ns[-1]) >= last_log_ns - 100 * MS
        # mcap's own non-seeking reader reads the unfinished file too
        got = 0
        with open(path, "rb") as fh:
            with pytest.raises(EndOfFile):
                for _ in NonSeekingReader(fh).iter_messages(log_time_order=False):
                    got += 1
        assert got == kept + len(command)


def test_every_cut_of_a_file_reads_as_a_prefix(tmp_path: Path) -> None:
    clock = SimClock()
    path = tmp_path / "full.mcap"
    with new_log(path, clock=clock, flush_interval_s=0.005) as log:
        for i in range(24):
            clock.set(i * 2 * MS)
            log.wrench(i, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), float(i))
            if i % 3 == 0:
                log.safety(i, "IDLE", "FRESH", f"step {i}")
    data = path.read_bytes()
    full = read_session(path)
    cut_path = tmp_path / "cut.mcap"
    previous = 0
    # every cut in the header and the tail, a random sample in between (all of them take a minute)
    rng = np.random.default_rng(11)
    cuts = {*range(1, 120), *range(len(data) - 60, len(data)), *rng.integers(120, len(data) - 60, 300).tolist()}
    for cut in sorted(cuts):
        cut_path.write_bytes(data[:cut])
        try:
            rec = read_session(cut_path)
        except DataError as exc:
            assert cut < 100 and ("header" in str(exc) or "not an MCAP file" in str(exc)), (cut, exc)
            continue
        n = 0
        for name, topic in rec.topics.items():
            assert topic.raw == full.topics[name].raw[: len(topic)], cut
            n += len(topic)
        assert n >= previous, cut  # more bytes never mean fewer messages
        previous = n
    assert previous == sum(full.message_counts.values())


def test_damaged_bytes_never_crash_the_reader(tmp_path: Path) -> None:
    clock = SimClock()
    path = tmp_path / "full.mcap"
    with new_log(path, clock=clock, flush_interval_s=0.005, compression="none") as log:
        for i in range(30):
            clock.set(i * 2 * MS)
            log.wrench(i, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), float(i))
    data = path.read_bytes()
    written = read_session(path).topics["/slave/wrench"].raw
    rng = np.random.default_rng(3)
    bad = tmp_path / "bad.mcap"
    for _ in range(200):
        d = bytearray(data)
        d[int(rng.integers(len(d)))] ^= 1 << int(rng.integers(8))
        bad.write_bytes(bytes(d))
        try:
            rec = read_session(bad)
        except DataError:
            continue
        wrench = rec.get("/slave/wrench")
        if wrench is not None:  # a damaged chunk fails its CRC: what is kept is what was written
            assert wrench.raw == written[: len(wrench)]


# ---------------------------------------------------------------- files and parameters
def test_refuses_to_overwrite_unless_told(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(ConfigError, match="overwrite=True"):
        new_log(path)
    assert path.read_bytes() == b"precious"
    with new_log(path, overwrite=True) as log:
        log.log(1, "info", "new")
    assert read_session(path).topics["/slave/log"].messages[0]["message"] == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["s.mcap"]  # no temporary file left
    with pytest.raises(ConfigError, match="directory"):
        new_log(tmp_path)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"process": "surgeon"}, "process"), ({"flush_interval_s": 0}, "flush_interval_s"),
     ({"flush_interval_s": math.nan}, "flush_interval_s"), ({"chunk_size": 0}, "chunk_size"),
     ({"compression": "gzip"}, "compression")],
)
def test_bad_parameters(tmp_path: Path, kwargs: dict[str, Any], match: str) -> None:
    args: dict[str, Any] = {"process": "slave", **kwargs}
    with pytest.raises(ConfigError, match=match):
        SessionLog(tmp_path / "x.mcap", **args)
    assert not (tmp_path / "x.mcap").exists()


def test_close_is_idempotent_and_stops_writes_and_the_fsync_thread(tmp_path: Path) -> None:
    log = SessionLog(tmp_path / "s.mcap", process="slave", clock=SimClock())  # fsync on: a helper thread
    assert any(t.name == "telesurg-log-fsync" for t in threading.enumerate())
    log.wrench(1, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0)
    log.flush()
    log.close()
    log.close()
    assert log.closed and not any(t.name == "telesurg-log-fsync" for t in threading.enumerate())
    with pytest.raises(ValueError, match="closed"):
        log.wrench(2, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0)
    with new_log(tmp_path / "t.mcap") as other, pytest.raises(ConfigError, match="level"):
        other.log(1, "loud", "x")


@pytest.mark.parametrize(
    ("content", "match"),
    [(b"", "empty"), (b"\x89MCA", "not an MCAP file"),
     (b"demo,t_s,x_mm,y_mm,z_mm,fx_N,fy_N,fz_N,tx_Nm,ty_Nm,tz_Nm\n", "not an MCAP file"),
     (b"\x89MCAP0\r\n\x01\x20\x00", "header")],
)
def test_bad_files_raise_data_error(tmp_path: Path, content: bytes, match: str) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    for fn in (read_session, summarize):
        with pytest.raises(DataError, match=match) as info:
            fn(path)
        assert str(path) in str(info.value)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no such file"):
        read_session(tmp_path / "nope.mcap")
    with pytest.raises(DataError, match="directory"):
        read_session(tmp_path)


# ---------------------------------------------------------------- summary
def synthetic_session(path: Path) -> None:
    """2 s at 100 Hz with known answers (test_summary_numbers)."""
    clock = SimClock()
    with new_log(path, clock=clock) as log:
        for i in range(201):
            t = i * 10 * MS
            clock.set(t)
            z = 0.1 * i
            log.command(t, (1.0, 2.0, z), (1.0, 0.0, 0.0, 0.0), 0, False)
            log.tip_pose(t, (4.0, 6.0, z), (1.0, 0.0, 0.0, 0.0))  # 3-4-5 off the command: RMS 5 mm
            force = (3.0, 4.0, 12.0) if i == 150 else (0.0, 0.0, min(z, 10.0))
            log.wrench(t, force, (0.0, 0.0, 0.0), z)
            log.rendered_force(t, (0.0, 0.0, 0.5 * min(z, 10.0)), "sensed")
            if i in (50, 120, 150):
                log.safety(t, *{50: (State.IDLE, State.FRESH, "first command"),
                                120: (State.FRESH, State.HOLD, "prediction horizon exceeded"),
                                150: (State.HOLD, State.FRESH, "fresh command")}[i])
            if i % 50 == 0:
                k = i // 50
                log.link(t, {"rtt_ms": {"p50": 1.0 + k, "p99": 3.0}, "sent": 10 * i,
                             "rate": {"loss": [0.0, 0.1, 0.2, 0.1, 0.0][k], "rtt_ms": -1.0 if k == 0 else 2.0 * k}})
            if i in (100, 200):
                log.loop(t, {"ticks": 10 * i, "rate_hz": 999.5 if i == 200 else 1.0, "overruns": i // 100,
                             "skipped": 1, "lateness_us": {"p50": 12.0, "p99": 80.0, "max": 900.0}})


def test_summary_numbers(tmp_path: Path) -> None:
    path = tmp_path / "slave.mcap"
    synthetic_session(path)
    s = summarize(path)
    json.dumps(s, allow_nan=False)
    assert s["process"] == "slave" and s["complete"] and s["stopped"] is None
    assert s["duration_s"] == pytest.approx(2.0)
    assert s["message_counts"] == {"/slave/command": 201, "/slave/tip_pose": 201, "/slave/wrench": 201,
                                   "/slave/rendered_force": 201, "/slave/safety": 3, "/slave/link/metrics": 5,
                                   "/slave/loop/stats": 2}
    assert s["messages"] == 4 * 201 + 3 + 5 + 2
    assert s["loop"] == {"messages": 2, "ticks": 2000, "rate_hz": 999.5, "overruns": 2, "skipped": 1,
                         "lateness_us": {"p50": 12.0, "p99": 80.0, "max": 900.0}}
    link = s["link"]
    assert link["messages"] == 5
    assert link["rate.loss"] == pytest.approx({"last": 0.0, "mean": 0.08, "max": 0.2})
    assert link["rate.rtt_ms"] == pytest.approx({"last": 8.0, "mean": 5.0, "max": 8.0})  # -1 (no sample) left out
    assert link["rtt_ms.p50"] == pytest.approx({"last": 5.0, "mean": 3.0, "max": 5.0})
    assert "sent" not in link
    safety = s["safety"]
    assert [(t["from_state"], t["to_state"]) for t in safety["transitions"]] == [
        ("IDLE", "FRESH"), ("FRESH", "HOLD"), ("HOLD", "FRESH")]
    assert [t["t_s"] for t in safety["transitions"]] == pytest.approx([0.5, 1.2, 1.5])
    assert safety["time_in_state_s"] == pytest.approx({"IDLE": 0.5, "FRESH": 0.7 + 0.5, "HOLD": 0.3})
    assert safety["final_state"] == "FRESH"
    assert s["tracking_rms_mm"] == pytest.approx(5.0, rel=1e-12)
    assert s["peak_force_N"] == pytest.approx(13.0)  # |(3, 4, 12)|
    assert s["peak_rendered_force_N"] == pytest.approx(5.0)
    assert s["max_depth_mm"] == pytest.approx(20.0)


def test_summary_of_a_bare_log(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    new_log(path, process="master").close()
    s = summarize(path)
    assert s["process"] == "master" and s["messages"] == 0 and s["duration_s"] == 0.0
    assert all(s[k] is None for k in ("loop", "link", "safety", "tracking_rms_mm", "peak_force_N", "max_depth_mm"))


# ---------------------------------------------------------------- export
def insertion_log(path: Path, process: str = "slave", peak_fz_N: float = 6.0, frame_id: str = "port") -> dict[
        str, Any]:
    """Tip poses at 500 Hz, wrench at 1 kHz starting 1 ms before the first pose and running 3 ms past the last."""
    clock = SimClock()
    t_pose = np.arange(0, 400 * MS, 2 * MS)
    t_wrench = np.arange(-MS + 5 * S, 403 * MS + 5 * S, MS) - 5 * S
    pos = np.column_stack([np.sin(t_pose / 1e8), np.cos(t_pose / 1e8), t_pose / 1e7])
    fz = peak_fz_N * np.sin(np.pi * (t_wrench - t_wrench[0]) / (t_wrench[-1] - t_wrench[0]))
    force = np.column_stack([0.01 * np.arange(t_wrench.size), -0.02 * np.ones(t_wrench.size), fz])
    torque = np.column_stack([1e-4 * np.arange(t_wrench.size), np.zeros(t_wrench.size), 1e-3 * fz])
    events = sorted([(int(t), 0, k) for k, t in enumerate(t_wrench)] + [(int(t), 1, k) for k, t in enumerate(t_pose)])
    with new_log(path, process=process, clock=clock) as log:
        for t, kind, k in events:
            clock.set(t + 10 * S)
            if kind == 0:
                log.wrench(t + 10 * S, force[k], torque[k], float(pos[min(k // 2, len(pos) - 1), 2]))
            else:
                log.tip_pose(t + 10 * S, pos[k], (1.0, 0.0, 0.0, 0.0), frame_id=frame_id)
    return {"t_pose": t_pose, "pos": pos, "t_wrench": t_wrench, "force": force, "torque": torque}


def test_export_reads_back_as_the_same_samples(tmp_path: Path) -> None:
    src = insertion_log(tmp_path / "slave.mcap")
    out = tmp_path / "demo.csv"
    demo = export_demonstration_csv(tmp_path / "slave.mcap", out, demo_id="s1")
    ds = read_csv(out)
    assert ds.ids == ["s1"]
    back = ds[0]
    keep = (src["t_wrench"] >= 0) & (src["t_wrench"] <= src["t_pose"][-1])  # no extrapolation
    t_w = src["t_wrench"][keep]
    assert back.n_samples == demo.n_samples == int(keep.sum()) == 399
    for name in ("t_s", "position_mm", "force_N", "torque_Nm"):  # the file holds exactly what was returned
        np.testing.assert_array_equal(getattr(back, name), getattr(demo, name))
    np.testing.assert_array_equal(back.t_s, (t_w - t_w[0]) / 1e9)
    np.testing.assert_array_equal(back.force_N, src["force"][keep])
    np.testing.assert_array_equal(back.torque_Nm, src["torque"][keep])
    oracle = np.column_stack([np.interp(t_w, src["t_pose"], src["pos"][:, j]) for j in range(3)])
    np.testing.assert_allclose(back.position_mm, oracle, rtol=0, atol=1e-9)  # mm -> m -> mm


def test_export_of_a_session_without_tissue_contact(tmp_path: Path) -> None:
    insertion_log(tmp_path / "air.mcap", peak_fz_N=0.5)
    out = tmp_path / "air.csv"
    with pytest.raises(DataError, match="never touches the tissue"):
        export_demonstration_csv(tmp_path / "air.mcap", out)
    assert not out.exists()
    demo = export_demonstration_csv(tmp_path / "air.mcap", out, contact_force_N=-math.inf)
    assert read_csv(out, contact_force_N=-math.inf)[0].n_samples == demo.n_samples


def test_export_needs_the_slave_tip_pose_in_the_port_frame(tmp_path: Path) -> None:
    insertion_log(tmp_path / "master.mcap", process="master")
    with pytest.raises(DataError, match=r"/slave/tip_pose.*process: master"):
        export_demonstration_csv(tmp_path / "master.mcap", tmp_path / "x.csv")
    insertion_log(tmp_path / "world.mcap", frame_id="world")
    with pytest.raises(DataError, match="'port' frame"):
        export_demonstration_csv(tmp_path / "world.mcap", tmp_path / "x.csv")
    assert not (tmp_path / "x.csv").exists()


# ---------------------------------------------------------------- live view
def test_live_server_starts_and_stops_on_loopback(tmp_path: Path) -> None:
    pytest.importorskip("foxglove")
    log = new_log(tmp_path / "live.mcap", live=True, live_port=0)
    port = log.live_port
    assert port is not None and port > 0
    with socket.create_connection(("127.0.0.1", port), timeout=5):
        pass
    log.wrench(1, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0)
    log.close()
    assert log.live_port is None
    deadline = time.monotonic() + 5
    while True:  # the port is released once the server has stopped
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
        except ConnectionRefusedError:
            break
        assert time.monotonic() < deadline, "server still listening after close"
        time.sleep(0.05)
    assert read_session(tmp_path / "live.mcap").complete


def test_live_without_the_sdk_says_how_to_install_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove -> ImportError
    with pytest.raises(ConfigError, match="pip install foxglove-sdk"):
        new_log(tmp_path / "live.mcap", live=True)
    assert not (tmp_path / "live.mcap").exists()


def test_topic_column_errors(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    with new_log(path) as log:
        log.safety(1, "IDLE", "FRESH", "first command")
    topic = read_session(path).topics["/slave/safety"]
    with pytest.raises(DataError, match="no field 'depth_mm'"):
        topic.column("depth_mm")
    with pytest.raises(DataError, match="not numeric"):
        topic.column("reason")
