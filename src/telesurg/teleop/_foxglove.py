"""The slave arm in Foxglove's 3D panel: its URDF on ``/robot_description``, its link transforms on ``/tf``.

Foxglove's URDF layer draws each URDF link's visuals in the coordinate frame
named after the link, and takes the pose of each child link in its parent
link from the transform tree (``foxglove.FrameTransforms`` on ``/tf``);
from the URDF alone it knows only the joints' zero-position origins.  So the
slave publishes its robot description once (:func:`robot_description`,
:func:`publish_robot_description`), and at the joint-state rate one transform
per link plus the port frame (:class:`ArmFrames`).

The base link is the root of the tree and the port its child: the tool-tip
poses logged in frame ``port`` (:meth:`SessionLog.tip_pose`) land on the
drawn trocar tip, and with ``base`` as the display frame the scene is upright
(the port's z axis points down, into the patient).  Lengths are millimetres
and rotations unit quaternions ``(w, x, y, z)``, as
:class:`~telesurg.teleop.FrameTransform` takes them.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from telesurg.errors import ConfigError
from telesurg.teleop._log_schema import FrameTransform

if TYPE_CHECKING:
    from telesurg.kinematics import MasterSlaveMapping, RobotModel
    from telesurg.teleop._log_writer import SessionLog

__all__ = [
    "PORT_FRAME",
    "ROBOT_DESCRIPTION_SCHEMA",
    "ROBOT_DESCRIPTION_SCHEMA_NAME",
    "ROBOT_DESCRIPTION_TOPIC",
    "ArmFrames",
    "arm_frame_transforms",
    "publish_robot_description",
    "robot_description",
]

#: Frame of the insertion frame (the tool-tip poses' ``frame_id``).
PORT_FRAME = "port"
#: Where Foxglove's 3D panel looks for a robot description (a topic, or a parameter).
ROBOT_DESCRIPTION_TOPIC = "/robot_description"
#: Schema name Foxglove's URDF layer accepts for a URDF topic (the message's ``data`` is the URDF).
ROBOT_DESCRIPTION_SCHEMA_NAME = "std_msgs/String"
ROBOT_DESCRIPTION_SCHEMA: dict[str, Any] = {
    "title": ROBOT_DESCRIPTION_SCHEMA_NAME,
    "description": "A robot description (URDF XML), as ROS's std_msgs/String on /robot_description",
    "type": "object",
    "properties": {"data": {"type": "string", "description": "URDF XML"}},
    "required": ["data"],
}

# Colours of the primitive visuals (URDF materials, RGBA).
_MATERIALS = {
    "telesurg_link": "0.75 0.78 0.82 1",
    "telesurg_joint": "0.25 0.28 0.33 1",
    "telesurg_trocar": "0.92 0.92 0.95 1",
    "telesurg_port": "0.85 0.2 0.2 0.6",
}


def _xyzquat(placement: Any) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """A pinocchio ``SE3`` as (translation mm, unit quaternion (w, x, y, z))."""
    import pinocchio as pin

    x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(placement).tolist()
    return (1e3 * x, 1e3 * y, 1e3 * z), (qw, qx, qy, qz)


class ArmFrames:
    """The arm's link transforms for Foxglove's 3D panel, with what a call needs precomputed.

    One :class:`FrameTransform` per URDF link but the root, parent link to
    child link (the joint's origin times its motion; constant across fixed
    joints), then ``base -> port``: ``mapping.port_in_slave_base``.

    Parameters
    ----------
    robot : RobotModel
        Only its pinocchio model is used, with a ``Data`` buffer of this object's own.
    mapping : MasterSlaveMapping, default MasterSlaveMapping()
        Gives the port frame.

    Attributes
    ----------
    root : str
        The root link (``"base"`` for the slave): the tree's root frame.
    links : tuple of str
        The child frame of each transform, in order (every link but the root, then ``"port"``).

    Notes
    -----
    Not thread-safe (one ``Data`` buffer): one object per thread.  Each
    transform is ``P^-1 liMi[j] C``: the joint's placement in its parent
    joint after its motion (pinocchio's ``forwardKinematics``), between the
    parent link's placement ``P`` on its joint and the child link's ``C``.
    """

    def __init__(self, robot: RobotModel, mapping: MasterSlaveMapping | None = None) -> None:
        import pinocchio as pin

        from telesurg.kinematics import MasterSlaveMapping, RobotModel

        if not isinstance(robot, RobotModel):
            raise ConfigError(f"robot must be a telesurg.kinematics.RobotModel, found {type(robot).__name__}")
        if mapping is None:
            mapping = MasterSlaveMapping()
        elif not isinstance(mapping, MasterSlaveMapping):
            raise ConfigError(f"mapping must be a MasterSlaveMapping, found {type(mapping).__name__}")
        model = robot.pinocchio_model
        self._model = model
        self._data = model.createData()
        self._n = int(model.nq)
        self._forward = pin.forwardKinematics
        self._to_xyzquat = pin.SE3ToXYZQUAT
        frames = model.frames
        body = pin.FrameType.BODY
        parents = model.parents
        root: str | None = None
        template: list[FrameTransform] = []
        # Moving links: (slot in the output, joint index, parent link, child link, P^-1 or None, C or None).
        moving: list[tuple[int, int, str, str, Any, Any]] = []
        for frame in frames:
            if frame.type != body:
                continue
            parent = _parent_link(frames, frame, body)
            if parent is None:
                if root is not None:
                    raise ConfigError(f"{robot.name}: two root links ({root}, {frame.name}); expected a tree")
                root = frame.name
                continue
            pre = parent.placement.inverse()
            post = frame.placement
            if frame.parentJoint == parent.parentJoint:  # joined by fixed joints: constant
                template.append(FrameTransform(parent.name, frame.name, *_xyzquat(pre * post)))
                continue
            j = int(frame.parentJoint)
            if int(parents[j]) != int(parent.parentJoint):
                raise ConfigError(f"{robot.name}: link {frame.name} moves with joint {model.names[j]}, whose "
                                  f"parent joint does not carry its parent link {parent.name}")
            moving.append((len(template), j, parent.name, frame.name, None if pre.isIdentity() else pre,
                           None if post.isIdentity() else post))
            template.append(FrameTransform(parent.name, frame.name, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
        if root is None:
            raise ConfigError(f"{robot.name}: no root link")
        port = np.asarray(mapping.port_in_slave_base, dtype=np.float64)
        template.append(FrameTransform(root, PORT_FRAME, *_xyzquat(pin.SE3(port[:3, :3], port[:3, 3]))))
        self.root = root
        self.links = tuple(t.child for t in template)
        self._template = template
        self._moving = moving

    def transforms(self, q: ArrayLike) -> list[FrameTransform]:
        """The transforms at joint angles ``q`` (n,), radians (a new list; see the class notes).

        Raises
        ------
        ConfigError
            If ``q`` does not have shape (n,).
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self._n,):
            raise ConfigError(f"q must have shape ({self._n},), found {q.shape}")
        data = self._data
        self._forward(self._model, data, q)
        li_mi = data.liMi
        to_xyzquat = self._to_xyzquat
        out = self._template.copy()
        for slot, j, parent, child, pre, post in self._moving:
            m = li_mi[j]
            if pre is not None:
                m = pre * m
            if post is not None:
                m = m * post
            x, y, z, qx, qy, qz, qw = to_xyzquat(m).tolist()
            out[slot] = FrameTransform(parent, child, (1e3 * x, 1e3 * y, 1e3 * z), (qw, qx, qy, qz))
        return out

    def write(self, log: SessionLog, t_ns: int, q: ArrayLike) -> None:
        """Log :meth:`transforms` of ``q`` on ``/tf`` at ``t_ns`` (for ``DeferredLog.put``: ``q`` must not change)."""
        log.frame_transforms(t_ns, self.transforms(q))


def _parent_link(frames: Any, frame: Any, body: Any) -> Any:
    """The body frame (URDF link) nearest up the frame tree from ``frame``, or None for the root link."""
    i = int(frame.parentFrame)
    while frames[i].type != body:
        up = int(frames[i].parentFrame)
        if up == i:  # the universe frame
            return None
        i = up
    return frames[i]


def arm_frame_transforms(robot: RobotModel, q: ArrayLike, mapping: MasterSlaveMapping | None = None,
                         ) -> list[FrameTransform]:
    """The arm's link transforms and the port frame at ``q``, for ``/tf`` (see :class:`ArmFrames`).

    A one-off call: builds an :class:`ArmFrames` each time (over ten times the
    cost of :meth:`ArmFrames.transforms`); a loop should keep one.

    Parameters
    ----------
    robot : RobotModel
    q : array_like, shape (n,)
        Joint angles, radians (finite).
    mapping : MasterSlaveMapping, default MasterSlaveMapping()

    Returns
    -------
    list of FrameTransform
        Parent link -> child link for every link but the root (mm, (w, x, y, z)), then ``base -> port``.

    Raises
    ------
    ConfigError
        On a wrong shape or a non-finite ``q``.
    """
    frames = ArmFrames(robot, mapping)
    return frames.transforms(robot.check_q(q))


def _vec(values: Any) -> str:
    return " ".join(repr(float(v)) for v in values)


def _floats(text: str | None, default: tuple[float, float, float], what: str) -> tuple[float, float, float]:
    if text is None:
        return default
    try:
        x, y, z = (float(v) for v in text.split())
    except ValueError:
        raise ConfigError(f"URDF: {what} must be three numbers, found {text!r}") from None
    return x, y, z


def _rpy_z_along(d: tuple[float, float, float]) -> tuple[float, float, float]:
    """URDF ``rpy`` of a frame whose z axis is the unit vector ``d`` (``Rz(yaw) Ry(pitch)``, roll 0)."""
    return 0.0, math.atan2(math.hypot(d[0], d[1]), d[2]), math.atan2(d[1], d[0])


def _visual(link: ET.Element, name: str, xyz: Any, rpy: Any, geometry: str, attrs: dict[str, str],
            material: str) -> None:
    visual = ET.SubElement(link, "visual", name=name)
    ET.SubElement(visual, "origin", xyz=_vec(xyz), rpy=_vec(rpy))
    geo = ET.SubElement(visual, "geometry")
    ET.SubElement(geo, geometry, attrs)
    ET.SubElement(visual, "material", name=material)


def _shipped_urdf(robot: RobotModel) -> str:
    """The shipped URDF whose robot name is the model's (the slave's or the master's)."""
    from telesurg.kinematics import MASTER_URDF, SLAVE_URDF, urdf_xml

    name = robot.pinocchio_model.name
    for filename in (SLAVE_URDF, MASTER_URDF):
        text = urdf_xml(filename)
        if ET.fromstring(text).get("name") == name:
            return text
    raise ConfigError(f"no shipped URDF describes robot {name!r} ({SLAVE_URDF}, {MASTER_URDF}): pass urdf=")


def robot_description(robot: RobotModel, mapping: MasterSlaveMapping | None = None, *, urdf: str | None = None,
                      link_radius_mm: float = 12.0, joint_radius_mm: float = 18.0,
                      tool_radius_mm: float = 2.5, port_radius_mm: float = 10.0) -> str:
    """The arm's URDF with primitive visuals, for Foxglove's URDF layer.

    The shipped URDFs hold kinematics only (no ``<visual>``, no meshes), so
    Foxglove would draw nothing but axes.  This adds, to every link without
    a visual of its own: a cylinder from the link's origin to the origin of
    each child joint (the trocar, the segment ending at the tool frame, is
    thinner), a short cylinder along each moving joint's axis, a plate under
    the root link, and -- given ``mapping`` -- a ``port`` link on a fixed
    joint at ``mapping.port_in_slave_base`` with a translucent disc at the
    skin entry point.  Primitives only: nothing for Foxglove to fetch.  A
    link's own visuals are kept as they are (mesh filenames unchanged).  The
    kinematics are not changed: the description builds the same model.

    Parameters
    ----------
    robot : RobotModel
    mapping : MasterSlaveMapping, optional
        Adds the ``port`` link (the frame the tool-tip poses are logged in).
    urdf : str, optional
        The URDF text ``robot`` was built from; default: the shipped URDF of
        that robot name (``robai_8dof.urdf`` for the slave).
    link_radius_mm, joint_radius_mm, tool_radius_mm, port_radius_mm : float
        Radii of the link, joint, trocar and port-disc cylinders, mm.

    Returns
    -------
    str
        URDF XML (UTF-8 declaration, no comments).

    Raises
    ------
    ConfigError
        If the URDF does not parse or does not describe ``robot`` (its links
        and joints), already has a ``port`` link when ``mapping`` is given,
        or a radius is not positive.
    """
    radii = {"link_radius_mm": link_radius_mm, "joint_radius_mm": joint_radius_mm,
             "tool_radius_mm": tool_radius_mm, "port_radius_mm": port_radius_mm}
    for key, value in radii.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < math.inf:
            raise ConfigError(f"{key} must be a positive number (mm), found {value!r}")
    text = _shipped_urdf(robot) if urdf is None else urdf
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ConfigError(f"cannot parse URDF: {exc}") from None
    if root.tag != "robot":
        raise ConfigError(f"URDF: expected a <robot> element, found <{root.tag}>")
    links = {link.get("name"): link for link in root.findall("link")}
    joints = root.findall("joint")
    _check_describes(robot, links, joints)
    bare = {name for name, link in links.items() if link.find("visual") is None}

    for i, (name, rgba) in enumerate(_MATERIALS.items()):
        material = ET.Element("material", name=name)
        ET.SubElement(material, "color", rgba=rgba)
        root.insert(i, material)
    _add_joint_visuals(joints, links, bare, robot.tool_frame, link_radius_mm / 1e3, joint_radius_mm / 1e3,
                       tool_radius_mm / 1e3)
    children = {joint.find("child").get("link") for joint in joints}  # type: ignore[union-attr]
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise ConfigError(f"URDF: expected one root link, found {roots}")
    root_link = str(roots[0])
    if root_link in bare:
        _visual(links[root_link], "base_plate", (0.0, 0.0, -0.005), (0.0, 0.0, 0.0), "box",
                {"size": _vec((12 * link_radius_mm / 1e3, 12 * link_radius_mm / 1e3, 0.010))}, "telesurg_link")
    if mapping is not None:
        _add_port(root, root_link, links, mapping, port_radius_mm / 1e3)
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _add_joint_visuals(joints: list[ET.Element], links: dict[str | None, ET.Element], bare: set[str | None],
                       tool_frame: str, r_link: float, r_joint: float, r_tool: float) -> None:
    """Cylinders on the links without visuals: a segment to each child joint (the trocar thinner), a housing
    along each moving joint's axis (radii in m)."""
    for joint in joints:
        parent = joint.find("parent").get("link")  # type: ignore[union-attr]
        child = joint.find("child").get("link")  # type: ignore[union-attr]
        origin = joint.find("origin")
        xyz = _floats(None if origin is None else origin.get("xyz"), (0.0, 0.0, 0.0), f"joint {joint.get('name')} xyz")
        length = math.sqrt(sum(v * v for v in xyz))
        if parent in bare and length > 1e-6:
            tool = child == tool_frame
            _visual(links[parent], f"{joint.get('name')}_segment", [0.5 * v for v in xyz],
                    _rpy_z_along((xyz[0] / length, xyz[1] / length, xyz[2] / length)), "cylinder",
                    {"radius": repr(r_tool if tool else r_link), "length": repr(length)},
                    "telesurg_trocar" if tool else "telesurg_link")
        if child in bare and joint.get("type") in ("revolute", "continuous", "prismatic"):
            axis_el = joint.find("axis")
            axis = _floats(None if axis_el is None else axis_el.get("xyz"), (1.0, 0.0, 0.0),
                           f"joint {joint.get('name')} axis")
            n = math.sqrt(sum(v * v for v in axis))
            _visual(links[child], f"{joint.get('name')}_housing", (0.0, 0.0, 0.0),
                    _rpy_z_along((axis[0] / n, axis[1] / n, axis[2] / n)), "cylinder",
                    {"radius": repr(r_joint), "length": repr(2.0 * r_joint)}, "telesurg_joint")


def _check_describes(robot: RobotModel, links: dict[str | None, ET.Element], joints: list[ET.Element]) -> None:
    """Raise unless the URDF's links and joints are the model's (its body and joint frames)."""
    import pinocchio as pin

    model = robot.pinocchio_model
    bodies = {f.name for f in model.frames if f.type == pin.FrameType.BODY}
    named = {f.name for f in model.frames if f.type in (pin.FrameType.JOINT, pin.FrameType.FIXED_JOINT)}
    named.discard("universe")
    for joint in joints:
        if joint.find("parent") is None or joint.find("child") is None:
            raise ConfigError(f"URDF: joint {joint.get('name')!r} lacks its parent or child link")
    found_joints = {joint.get("name") for joint in joints}
    if set(links) != bodies or found_joints != named:
        raise ConfigError(
            f"the URDF does not describe robot {robot.name!r}: links {sorted(map(str, links))} against "
            f"{sorted(bodies)}, joints {sorted(map(str, found_joints))} against {sorted(named)}")


def _add_port(root: ET.Element, root_link: str, links: dict[str | None, ET.Element], mapping: MasterSlaveMapping,
              radius_m: float) -> None:
    """A ``port`` link on a fixed joint at the mapping's port frame, with a disc across the insertion axis."""
    import pinocchio as pin

    from telesurg.kinematics import MasterSlaveMapping

    if not isinstance(mapping, MasterSlaveMapping):
        raise ConfigError(f"mapping must be a MasterSlaveMapping, found {type(mapping).__name__}")
    if PORT_FRAME in links:
        raise ConfigError(f"the URDF already has a link named {PORT_FRAME!r}")
    port = np.asarray(mapping.port_in_slave_base, dtype=np.float64)
    link = ET.SubElement(root, "link", name=PORT_FRAME)
    _visual(link, "entry_point", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), "cylinder",
            {"radius": repr(radius_m), "length": "0.001"}, "telesurg_port")
    joint = ET.SubElement(root, "joint", name=f"{PORT_FRAME}_mount", type="fixed")
    ET.SubElement(joint, "parent", link=root_link)
    ET.SubElement(joint, "child", link=PORT_FRAME)
    ET.SubElement(joint, "origin", xyz=_vec(port[:3, 3]), rpy=_vec(pin.rpy.matrixToRpy(port[:3, :3])))


def publish_robot_description(log: SessionLog, robot: RobotModel, mapping: MasterSlaveMapping | None = None, *,
                              t_ns: int | None = None, topic: str = ROBOT_DESCRIPTION_TOPIC) -> str:
    """Log :func:`robot_description` once on ``/robot_description``, latched for live Foxglove clients.

    The message is ``{"data": <URDF>}`` with schema ``std_msgs/String`` (JSON),
    the shape Foxglove's URDF layer reads from a topic; the live server re-sends
    it to each client that subscribes.

    Parameters
    ----------
    log : SessionLog
    robot : RobotModel
    mapping : MasterSlaveMapping, optional
        Adds the ``port`` link.
    t_ns : int, optional
        Sample time; default the log's clock now.
    topic : str, default "/robot_description"

    Returns
    -------
    str
        The URDF published.

    Raises
    ------
    ConfigError
        As for :func:`robot_description` and :meth:`SessionLog.publish`.
    """
    xml = robot_description(robot, mapping)
    log.publish(log.clock.now_ns() if t_ns is None else t_ns, topic, ROBOT_DESCRIPTION_SCHEMA_NAME,
                ROBOT_DESCRIPTION_SCHEMA, {"data": xml}, latch=True)
    return xml
