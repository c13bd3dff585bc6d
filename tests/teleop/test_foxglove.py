"""The slave arm for Foxglove's 3D panel: link transforms against FK, the port against the station, the URDF, live."""

from __future__ import annotations

import base64
import hashlib
import json
import math
import os
import socket
import struct
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from telesurg._clock import SimClock
from telesurg.errors import ConfigError
from telesurg.kinematics import (
    SLAVE_READY_Q,
    MasterSlaveMapping,
    RobotModel,
    load_master,
    load_slave,
    pose_from_position_rotation,
    urdf_xml,
)
from telesurg.sim import sample_tissue
from telesurg.teleop import _chain
from telesurg.teleop._devices import SimulatedSlave
from telesurg.teleop._foxglove import (
    PORT_FRAME,
    ROBOT_DESCRIPTION_TOPIC,
    ArmFrames,
    arm_frame_transforms,
    publish_robot_description,
    robot_description,
)
from telesurg.teleop._log import FrameTransform, SessionLog, read_session

MS = 1_000_000
SLAVE = load_slave()
# A port that is not the default one (tilted, moved), so that the port transform is really the mapping's.
TILTED = MasterSlaveMapping(port_in_slave_base=pose_from_position_rotation(
    [0.21, -0.03, 0.14], pin.rpy.rpyToMatrix(math.pi - 0.2, 0.1, 0.5 * math.pi + 0.3)))


def attr(element: ET.Element, path: str, name: str) -> str:
    """Attribute ``name`` of the sub-element at ``path`` ("." for ``element`` itself)."""
    found = element.find(path)
    assert found is not None, f"no <{path}> in <{element.tag} name={element.get('name')!r}>"
    value = found.get(name)
    assert value is not None, f"<{path}> has no {name}"
    return value


def numbers(text: str) -> np.ndarray:
    return np.array(text.split(), dtype=float)


def joint_samples(n: int = 6) -> list[np.ndarray]:
    rng = np.random.default_rng(20240611)
    return [np.array(SLAVE_READY_Q), *(SLAVE.random_q(rng, margin=0.05) for _ in range(n))]


def matrix(t: FrameTransform) -> np.ndarray:
    """4x4 of a FrameTransform, metres (the textbook quaternion formula: the oracle, not pinocchio's)."""
    w, x, y, z = t.rotation_wxyz
    assert math.isclose(w * w + x * x + y * y + z * z, 1.0, rel_tol=0, abs_tol=1e-12)
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    return pose_from_position_rotation(np.asarray(t.translation_mm) / 1e3, r)


def in_root(transforms: list[FrameTransform], frame: str) -> np.ndarray:
    """Pose of ``frame`` in the tree's root, composing the transforms up from it."""
    by_child = {t.child: t for t in transforms}
    pose = np.eye(4)
    while frame in by_child:
        t = by_child[frame]
        pose = matrix(t) @ pose
        frame = t.parent
    assert frame == "base", f"chain ends at {frame}, not at the root link"
    return pose


# ---------------------------------------------------------------- transforms
@pytest.mark.parametrize("q", joint_samples(), ids=[f"q{i}" for i in range(7)])
def test_transforms_chain_to_each_links_pose_from_fk(q: np.ndarray) -> None:
    transforms = ArmFrames(SLAVE).transforms(q)
    links = [n for n, f in zip(SLAVE.frame_names, SLAVE.pinocchio_model.frames, strict=True)
             if f.type == pin.FrameType.BODY]
    assert SLAVE.tool_frame in links
    for link in links:
        position_m, rotation = SLAVE.fk(q, link)
        pose = in_root(transforms, link)
        np.testing.assert_allclose(pose[:3, 3], position_m, rtol=0, atol=1e-9, err_msg=link)
        np.testing.assert_allclose(pose[:3, :3], rotation, rtol=0, atol=1e-9, err_msg=link)


def test_one_transform_per_link_parent_link_to_child_link() -> None:
    frames = ArmFrames(SLAVE)
    transforms = frames.transforms(SLAVE_READY_Q)
    urdf = ET.fromstring(urdf_xml("robai_8dof.urdf"))
    edges = {(attr(j, "parent", "link"), attr(j, "child", "link")) for j in urdf.findall("joint")}
    assert {(t.parent, t.child) for t in transforms} == edges | {("base", PORT_FRAME)}
    assert len(transforms) == len(edges) + 1  # each child once: a tree
    assert frames.root == "base" and frames.links == tuple(t.child for t in transforms)
    fixed = {attr(j, "child", "link") for j in urdf.findall("joint") if j.get("type") == "fixed"}
    moved = ArmFrames(SLAVE).transforms(SLAVE.joint_limits.middle)
    for a, b in zip(transforms, moved, strict=True):  # the fixed joints' transforms do not move
        if a.child in fixed or a.child == PORT_FRAME:
            assert a == b


@pytest.mark.parametrize("mapping", [MasterSlaveMapping(), TILTED], ids=["default port", "tilted port"])
def test_port_transform_puts_the_tip_where_the_station_says(mapping: MasterSlaveMapping) -> None:
    """The tip in ``port`` from the tree is the station's tip_in_port (what ``tip_pose`` logs), to 1e-9 mm."""
    arm = SimulatedSlave(robot=load_slave(), mapping=mapping)
    geo = _chain.geometry(mapping)
    frames = ArmFrames(SLAVE, mapping)
    rng = np.random.default_rng(7)
    for q in joint_samples(4):
        arm.reset(sample_tissue(rng), q)
        transforms = frames.transforms(arm.measured_js())
        tip_in_port = np.linalg.inv(in_root(transforms, PORT_FRAME)) @ in_root(transforms, SLAVE.tool_frame)
        station = np.zeros(4)
        _chain.tip_in_port(arm.measured_cp(), geo, station)  # the slave station's kernel: x, y, z mm, roll
        np.testing.assert_allclose(1e3 * tip_in_port[:3, 3], station[:3], rtol=0, atol=1e-9)
        p, r = mapping.tool_in_port_from_slave(*SLAVE.fk(q))
        np.testing.assert_allclose(tip_in_port[:3, 3], p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(tip_in_port[:3, :3], r, rtol=0, atol=1e-9)


def test_arm_frame_transforms_is_the_class_on_checked_input() -> None:
    q = joint_samples(1)[1]
    assert arm_frame_transforms(SLAVE, q, TILTED) == ArmFrames(SLAVE, TILTED).transforms(q)
    assert arm_frame_transforms(SLAVE, q) == ArmFrames(SLAVE, MasterSlaveMapping()).transforms(q)
    with pytest.raises(ConfigError, match="shape"):
        arm_frame_transforms(SLAVE, q[:7])
    with pytest.raises(ConfigError, match="finite"):
        arm_frame_transforms(SLAVE, np.where(np.arange(8) == 3, np.nan, q))
    with pytest.raises(ConfigError, match=r"shape \(8,\)"):
        ArmFrames(SLAVE).transforms(np.zeros(6))
    with pytest.raises(ConfigError, match="RobotModel"):
        ArmFrames("robai_8dof")  # type: ignore[arg-type]


def test_transforms_cost_microseconds() -> None:
    """Cheap enough for 50-100 Hz beside the 1 kHz loop: well under a millisecond a call (tens of µs here)."""
    frames = ArmFrames(SLAVE)
    q = SLAVE_READY_Q.tolist()
    frames.transforms(q)
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(200):
            frames.transforms(q)
        best = min(best, (time.perf_counter() - t0) / 200)
    assert best < 500e-6


# ---------------------------------------------------------------- robot description
def test_description_parses_names_the_frames_and_builds_the_same_arm() -> None:
    text = robot_description(SLAVE, TILTED)
    root = ET.fromstring(text)
    links = {link.get("name") for link in root.findall("link")}
    transforms = ArmFrames(SLAVE, TILTED).transforms(SLAVE_READY_Q)
    assert {t.parent for t in transforms} | {t.child for t in transforms} == links
    assert not list(root.iter("mesh"))  # primitives only: nothing for Foxglove to fetch
    materials = {m.get("name") for m in root.findall("material")}
    assert {m.get("name") for m in root.iter("material") if m.find("color") is None} <= materials
    # Same kinematics: every frame of the arm where the shipped model puts it; the port where the mapping does.
    model = pin.buildModelFromXML(text)
    data = model.createData()
    assert list(model.names)[1:] == list(SLAVE.joint_names)
    for q in joint_samples(3):
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        for name in SLAVE.frame_names:
            position_m, rotation = SLAVE.fk(q, name)
            placement = data.oMf[model.getFrameId(name)]
            np.testing.assert_allclose(placement.translation, position_m, rtol=0, atol=1e-12, err_msg=name)
            np.testing.assert_allclose(placement.rotation, rotation, rtol=0, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(data.oMf[model.getFrameId(PORT_FRAME)].homogeneous, TILTED.port_in_slave_base,
                                   rtol=0, atol=1e-12)
    # A URDF parser accepts the visuals (pinocchio's, through coal): one geometry per <visual>.
    geometry = pin.buildGeomFromUrdfString(model, text, pin.GeometryType.VISUAL)
    assert geometry.ngeoms == len(list(root.iter("visual")))


def test_segments_run_from_the_link_origin_to_the_child_joint_and_housings_along_the_axes() -> None:
    root = ET.fromstring(robot_description(SLAVE))
    joints = {j.get("name"): j for j in root.findall("joint")}
    seen = 0
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            name = str(visual.get("name"))
            xyz = numbers(attr(visual, "origin", "xyz"))
            z_axis = pin.rpy.rpyToMatrix(numbers(attr(visual, "origin", "rpy")))[:, 2]
            if name.endswith("_segment"):
                joint = joints[name.removesuffix("_segment")]
                assert attr(joint, "parent", "link") == link.get("name")
                end = numbers(attr(joint, "origin", "xyz"))
                np.testing.assert_allclose(xyz, end / 2, atol=1e-15)
                np.testing.assert_allclose(z_axis, end / np.linalg.norm(end), atol=1e-15)
                assert float(attr(visual, "geometry/cylinder", "length")) == pytest.approx(np.linalg.norm(end),
                                                                                          abs=1e-15)
                trocar = attr(joint, "child", "link") == SLAVE.tool_frame
                assert float(attr(visual, "geometry/cylinder", "radius")) == (0.0025 if trocar else 0.012)
                seen += 1
            elif name.endswith("_housing"):
                joint = joints[name.removesuffix("_housing")]
                assert attr(joint, "child", "link") == link.get("name")
                np.testing.assert_allclose(z_axis, numbers(attr(joint, "axis", "xyz")), atol=1e-15)
                seen += 1
    assert seen == 9 + 8  # a segment per joint with an offset, a housing per revolute joint


def test_description_of_the_master_and_of_a_given_urdf() -> None:
    master = load_master()
    text = robot_description(master)
    assert ET.fromstring(text).get("name") == "phantom_premium_1_5"
    assert {link.get("name") for link in ET.fromstring(text).findall("link")} >= set(ArmFrames(master).links[:-1])
    assert robot_description(SLAVE, urdf=urdf_xml("robai_8dof.urdf")) == robot_description(SLAVE)
    with pytest.raises(ConfigError, match="does not describe robot"):
        robot_description(SLAVE, urdf=urdf_xml("phantom_premium_1_5.urdf"))
    with pytest.raises(ConfigError, match="cannot parse URDF"):
        robot_description(SLAVE, urdf="<robot name='robai_8dof'>")
    with_port = robot_description(SLAVE, MasterSlaveMapping())
    arm_with_port = RobotModel.from_urdf_xml(with_port, SLAVE.tool_frame)
    with pytest.raises(ConfigError, match="already has a link named 'port'"):
        robot_description(arm_with_port, MasterSlaveMapping(), urdf=with_port)
    with pytest.raises(ConfigError, match="tool_radius_mm must be a positive number"):
        robot_description(SLAVE, tool_radius_mm=0.0)


# ---------------------------------------------------------------- in the session log
def new_log(path: Path, **kw: Any) -> SessionLog:
    return SessionLog(path, process="slave", clock=SimClock(), fsync=False, **kw)


def test_the_log_holds_the_description_and_the_transforms(tmp_path: Path) -> None:
    path = tmp_path / "slave.mcap"
    frames = ArmFrames(SLAVE, TILTED)
    samples = joint_samples(3)
    with new_log(path) as log:
        text = publish_robot_description(log, SLAVE, TILTED, t_ns=0)
        for k, q in enumerate(samples):
            frames.write(log, (k + 1) * 20 * MS, tuple(q.tolist()))
    rec = read_session(path)
    description = rec.get(ROBOT_DESCRIPTION_TOPIC)
    assert description is not None and description.schema == "std_msgs/String"
    assert [m["data"] for m in description.messages] == [text] and text == robot_description(SLAVE, TILTED)
    tf = rec.of("frame_transforms")
    assert tf is not None and tf.t_ns.tolist() == [(k + 1) * 20 * MS for k in range(len(samples))]
    for message, q in zip(tf.messages, samples, strict=True):
        for got, want in zip(message["transforms"], frames.transforms(q), strict=True):
            assert (got["parent_frame_id"], got["child_frame_id"]) == (want.parent, want.child)
            t = got["translation"]
            np.testing.assert_allclose([t["x"], t["y"], t["z"]], np.asarray(want.translation_mm) / 1e3, atol=1e-15)
            r = got["rotation"]
            assert (r["w"], r["x"], r["y"], r["z"]) == tuple(want.rotation_wxyz)


def test_publish_checks_its_topic_and_schema(tmp_path: Path) -> None:
    log = new_log(tmp_path / "p.mcap")
    schema = {"type": "object", "properties": {"n": {"type": "number"}}}
    with pytest.raises(ConfigError, match="one of the log's own"):
        log.publish(1, "/slave/wrench", "x.Y", schema, {"n": 1.0})
    with pytest.raises(ConfigError, match="mapping"):
        log.publish(1, "/extra", "x.Y", schema, [1.0])  # type: ignore[arg-type]
    log.publish(1, "/extra", "x.Y", schema, {"n": math.nan})
    with pytest.raises(ConfigError, match="differs"):
        log.publish(2, "/extra", "x.Z", schema, {"n": 1.0})
    log.publish(3, "/extra", "x.Y", schema, {"n": 2.0})
    log.close()
    with pytest.raises(ValueError, match="closed"):
        log.publish(4, "/extra", "x.Y", schema, {"n": 3.0})
    with pytest.raises(ValueError, match="closed"):
        log.publish(4, "/another", "x.Y", schema, {"n": 3.0})
    extra = read_session(tmp_path / "p.mcap").get("/extra")
    assert extra is not None and extra.t_ns.tolist() == [1, 3]
    np.testing.assert_array_equal(extra.column("n"), [math.nan, 2.0])


# ---------------------------------------------------------------- live (foxglove-sdk's server)
class MiniWebSocket:
    """The client side of RFC 6455, just enough to talk to the Foxglove server on 127.0.0.1.

    No WebSocket client library is installed here (``websockets``,
    ``websocket-client``); this one speaks the handshake, masked text frames
    out and unmasked frames in.  Every read is bounded by the socket timeout.
    """

    def __init__(self, port: int, timeout_s: float = 5.0) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           f"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
        self._buf = b""
        while b"\r\n\r\n" not in self._buf:
            self._fill()
        head, self._buf = self._buf.split(b"\r\n\r\n", 1)
        lines = head.decode().split("\r\n")
        assert lines[0].split()[1] == "101", lines[0]
        headers = {k.strip().lower(): v.strip() for k, v in (h.split(":", 1) for h in lines[1:])}
        accept = base64.b64encode(hashlib.sha1((key + "258EAFA5-E914-47DA-95CA-C5AB0DC85B11").encode()).digest())
        assert headers["sec-websocket-accept"] == accept.decode()

    def _fill(self) -> None:
        chunk = self.sock.recv(1 << 16)
        if not chunk:
            raise ConnectionError("server closed the connection")
        self._buf += chunk

    def _take(self, n: int) -> bytes:
        while len(self._buf) < n:
            self._fill()
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def recv(self) -> tuple[int, bytes]:
        """One frame: (opcode, payload); 1 = text, 2 = binary."""
        b0, b1 = self._take(2)
        assert b0 & 0x80, "fragmented frames are not expected from this server"
        n = b1 & 0x7F
        if n == 126:
            (n,) = struct.unpack(">H", self._take(2))
        elif n == 127:
            (n,) = struct.unpack(">Q", self._take(8))
        return b0 & 0x0F, self._take(n)

    def send(self, obj: dict[str, Any]) -> None:
        data = json.dumps(obj).encode()
        mask = os.urandom(4)
        n = len(data)
        length = bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n)
        self.sock.sendall(bytes([0x81]) + length + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def until(self, want: Any, deadline_s: float = 10.0) -> Any:
        """Read frames until ``want(opcode, payload)`` returns something (not None); bounded in time."""
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            found = want(*self.recv())
            if found is not None:
                return found
        raise TimeoutError("the expected frame did not arrive")

    def close(self) -> None:
        self.sock.close()


def advertised(channels: dict[str, dict[str, Any]], *topics: str) -> Any:
    """A frame handler that gathers advertised channels, done once ``topics`` are all among them."""
    def want(opcode: int, payload: bytes) -> Any:
        if opcode == 1:
            msg = json.loads(payload)
            if msg.get("op") == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        return True if all(t in channels for t in topics) else None
    return want


def message_on(subscription: int) -> Any:
    def want(opcode: int, payload: bytes) -> Any:
        if opcode == 2 and payload[0] == 0x01 and struct.unpack_from("<I", payload, 1)[0] == subscription:
            return json.loads(payload[13:])
        return None
    return want


def test_live_server_advertises_and_latches_the_description(tmp_path: Path) -> None:
    pytest.importorskip("foxglove")
    log = new_log(tmp_path / "live.mcap", live=True, live_host="127.0.0.1", live_port=0)
    frames = ArmFrames(SLAVE)
    clients: list[MiniWebSocket] = []
    try:
        port = log.live_port
        assert port is not None
        early = MiniWebSocket(port)  # connected before the description exists: it is advertised to it later
        clients.append(early)
        info = json.loads(early.recv()[1])
        assert info["op"] == "serverInfo"
        text = publish_robot_description(log, SLAVE, MasterSlaveMapping())
        channels: dict[str, dict[str, Any]] = {}
        early.until(advertised(channels, ROBOT_DESCRIPTION_TOPIC, "/tf", "/slave/tip_pose"))
        assert channels[ROBOT_DESCRIPTION_TOPIC]["schemaName"] == "std_msgs/String"
        assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
        # Subscribing after the one message was sent still gets it (latched), then /tf as it comes.  The
        # server handles a client's requests in order: the description arriving means /tf is subscribed too.
        description_id = channels[ROBOT_DESCRIPTION_TOPIC]["id"]
        early.send({"op": "subscribe", "subscriptions": [{"id": 2, "channelId": channels["/tf"]["id"]}]})
        early.send({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": description_id}]})
        assert early.until(message_on(1)) == {"data": text}
        for k, q in enumerate(joint_samples(2)):
            frames.write(log, k * 20 * MS, q)
        got = early.until(message_on(2))
        assert [t["child_frame_id"] for t in got["transforms"]] == list(frames.links)
        # A client connecting later sees every channel at once, and gets the description on subscribing.
        late = MiniWebSocket(port)
        clients.append(late)
        late_channels: dict[str, dict[str, Any]] = {}
        late.until(advertised(late_channels, ROBOT_DESCRIPTION_TOPIC, "/tf"))
        late.send({"op": "subscribe", "subscriptions": [
            {"id": 5, "channelId": late_channels[ROBOT_DESCRIPTION_TOPIC]["id"]}]})
        assert late.until(message_on(5)) == {"data": text}
    finally:
        for client in clients:
            client.close()
        log.close()
    assert read_session(tmp_path / "live.mcap").get(ROBOT_DESCRIPTION_TOPIC) is not None
