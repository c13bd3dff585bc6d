"""Master-to-slave mapping (Chowriappa et al., section 2.5).

Two parts:

* **Joint mapping of the wrists** (the paper's joint constraints): master
  roll ``theta5`` -> slave ``theta7``, yaw ``theta4`` -> ``theta6``, pitch
  ``theta3`` -> ``theta5``.  The slave's wrist base frame is built like the
  master's gimbal base (x parallel to the elbow axis, y along the last arm
  link, z along the tool at zero) and both wrists turn ``Rx Ry Rz`` about
  their own axes, so equal wrist angles give equal tool orientations relative
  to the wrist bases.  The slave's extra wrist joint ``theta4`` (forearm roll)
  has no master counterpart; it is left to the redundancy resolution.
* **Pose mapping** with an insertion frame ``port`` at the skin entry point
  (z = insertion axis, positive into the patient, as in the demonstration CSV
  contract).  Master motions relative to a reference point become scaled
  motions relative to the port; the stylus orientation is carried over
  unscaled, rotated by ``master2port``::

      tip_in_port = scale * master2port (p_master - master_reference) + reference_tip_in_port
      R_tool_in_port = master2port R_stylus_in_master

The default alignment maps the master's home pose (stylus horizontal,
pointing away from the operator) to a trocar on the insertion axis 20 mm
above the port, and sends "push the stylus away" to "insert": with
``master2port = Rx(pi)``, master ``-z`` (away) is port ``+z`` (in), master
``+x`` (right) is port ``+x`` and master ``+y`` (up) is port ``-y``.
The slave's IK takes the mapped pose as its primary task, so the tool
orientations are equal whenever the IK converges, and the mapped wrist angles
as its secondary (null-space) task (:meth:`MasterSlaveMapping.slave_secondary_target`,
:func:`mapping_secondary_weights`; use ``rest_q=SLAVE_READY_Q``).  The wrist
angles themselves can match only as far as the arms allow: the master's
gimbal base pitches with its link 2 as the hand moves, the slave's forearm
need not, so the slave's wrist pitch typically differs from the master's by
the difference of those two pitches (10 to 25 deg over an insertion).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from telesurg.errors import ConfigError
from telesurg.kinematics._pose import check_rotation, pose_from_position_rotation
from telesurg.kinematics._robot import RobotModel
from telesurg.kinematics._slave import (
    SLAVE_FOREARM_M,
    SLAVE_SHOULDER_HEIGHT_M,
    SLAVE_TOOL_OFFSET_M,
    SLAVE_UPPER_ARM_M,
    SLAVE_WRIST_FLANGE_M,
)

__all__ = [
    "DEFAULT_MOTION_SCALE",
    "MasterSlaveMapping",
    "default_port_in_slave_base",
    "mapping_secondary_weights",
    "slave_wrist_from_master_wrist",
]

DEFAULT_MOTION_SCALE = 0.5
"""Default motion scale, slave motion / master motion (2:1 master-to-slave).

Surgical tele-manipulators commonly scale 1:1 to 5:1; at 2:1 the
PHANToM's ~19 cm depth of workspace covers the 20 mm approach and the 45 mm
maximum penetration with room to spare, while the operator's tremor is halved.
"""

_MASTER_WRIST = (3, 4, 5)  # pitch, yaw, roll of the master
_SLAVE_WRIST = (5, 6, 7)  # their slave counterparts


def default_port_in_slave_base() -> NDArray:
    """Default insertion frame in the slave base frame (4x4).

    Origin 0.200 m in front of the slave and 0.150 m above its base plane, z
    pointing down (the insertion axis), x along the slave's ``+y`` and y
    along its ``+x``: the orientation of the slave's tool with the wrist at
    zero and the forearm pointing forward, so that the master's home pose
    maps to the slave wrist at zero in a comfortable, non-singular posture
    (:data:`SLAVE_READY_Q`: upper arm vertical, elbow at 90 deg, forearm
    horizontal).  There the wrist centre is 0.283 m from the shoulder, 71 %
    of the arm's reach, which leaves room for the wrist to swing on its
    0.230 m lever around the trocar tip (about +-30 deg of tilt) and for
    70 mm of insertion.
    """
    rotation = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    # Wrist centre where a vertical upper arm and a horizontal forearm put it; the
    # tip hangs 0.230 m below it, and the reference tip is 0.020 m above the port.
    elevation = 0.5 * np.pi
    wrist_x = SLAVE_UPPER_ARM_M * np.cos(elevation) + SLAVE_FOREARM_M
    wrist_z = SLAVE_SHOULDER_HEIGHT_M + SLAVE_UPPER_ARM_M * np.sin(elevation)
    port_z = wrist_z - (SLAVE_WRIST_FLANGE_M + SLAVE_TOOL_OFFSET_M) - 0.020
    return pose_from_position_rotation([wrist_x, 0.0, port_z], rotation)


def slave_wrist_from_master_wrist(q_master: ArrayLike) -> NDArray:
    """The paper's wrist joint mapping: slave ``(theta5, theta6, theta7)`` from the master.

    Parameters
    ----------
    q_master : array_like, shape (6,)
        Master joint angles ``theta0..theta5`` (radians).

    Returns
    -------
    ndarray, shape (3,)
        Slave wrist pitch, yaw, roll = master ``theta3``, ``theta4``, ``theta5``.
    """
    q = np.asarray(q_master, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise ConfigError(f"q_master must be 6 finite angles (radians); found {q_master!r}")
    return q[list(_MASTER_WRIST)].copy()


def mapping_secondary_weights(slave: RobotModel, wrist_weight: float = 1.0) -> NDArray:
    """Secondary-task weights for tele-operation (for :class:`DampedLeastSquaresIK`).

    ``wrist_weight`` on the mapped wrist joints ``theta5..theta7``; joint-limit
    avoidance weights ``1 / range`` on the other joints (including ``theta4``).
    """
    if slave.n_joints != 8:
        raise ConfigError(f"expected the 8-DOF slave; found {slave.n_joints} joints")
    weights = 1.0 / slave.joint_limits.range
    weights[list(_SLAVE_WRIST)] = wrist_weight
    return weights


def _array(value: ArrayLike, shape: tuple[int, ...], what: str) -> NDArray:
    arr = np.array(value, dtype=float)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{what} must be finite with shape {shape}; found {value!r}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class MasterSlaveMapping:
    """Pose and wrist mapping from the master (PHANToM) to the slave (8-DOF arm).

    Parameters
    ----------
    motion_scale : float, default DEFAULT_MOTION_SCALE (0.5)
        Slave displacement per master displacement.
    port_in_slave_base : array_like, shape (4, 4), default default_port_in_slave_base()
        Insertion frame (z = insertion axis into the patient) in the slave base.
    master2port : array_like, shape (3, 3), default Rx(pi)
        Rotation taking master-base coordinates to port coordinates.
    master_reference_m : array_like, shape (3,), default (0, 0, 0)
        Master gimbal centre (master base frame) that maps to
        ``reference_tip_in_port_m``; the default is the master's home pose.
    reference_tip_in_port_m : array_like, shape (3,), default (0, 0, -0.020)
        Trocar tip position (port frame) at the master reference: 20 mm
        above the skin on the insertion axis.

    Raises
    ------
    ConfigError
        On a non-positive scale, a non-rigid transform or non-finite values.
    """

    motion_scale: float = DEFAULT_MOTION_SCALE
    port_in_slave_base: NDArray = field(default_factory=default_port_in_slave_base)
    master2port: NDArray = field(default_factory=lambda: np.diag([1.0, -1.0, -1.0]))
    master_reference_m: NDArray = field(default_factory=lambda: np.zeros(3))
    reference_tip_in_port_m: NDArray = field(default_factory=lambda: np.array([0.0, 0.0, -0.020]))

    def __post_init__(self) -> None:
        # Configuration is validated once here; the mapping methods are hot-path code.
        scale = float(self.motion_scale)
        if not (np.isfinite(scale) and scale > 0.0):
            raise ConfigError(f"motion_scale must be positive; found {self.motion_scale!r}")
        port = _array(self.port_in_slave_base, (4, 4), "port_in_slave_base")
        check_rotation(port[:3, :3], "port_in_slave_base[:3, :3]")
        if not np.allclose(port[3], [0.0, 0.0, 0.0, 1.0]):
            raise ConfigError(f"port_in_slave_base must end in [0, 0, 0, 1]; found {port[3]}")
        m2p = check_rotation(self.master2port, "master2port")
        m2p.setflags(write=False)
        object.__setattr__(self, "motion_scale", scale)
        object.__setattr__(self, "port_in_slave_base", port)
        object.__setattr__(self, "master2port", m2p)
        object.__setattr__(self, "master_reference_m", _array(self.master_reference_m, (3,), "master_reference_m"))
        object.__setattr__(self, "reference_tip_in_port_m",
                           _array(self.reference_tip_in_port_m, (3,), "reference_tip_in_port_m"))

    @property
    def master2slave(self) -> NDArray:
        """Rotation taking master-base coordinates to slave-base coordinates (3, 3)."""
        return self.port_in_slave_base[:3, :3] @ self.master2port

    def tip_in_port_from_master(self, position_m: NDArray) -> NDArray:
        """Trocar-tip target in the port frame (3,) from the master gimbal centre (3,), metres."""
        offset = self.master2port @ (position_m - self.master_reference_m)
        return self.motion_scale * offset + self.reference_tip_in_port_m

    def tool_in_port_from_master(self, position_m: NDArray, rotation: NDArray) -> tuple[NDArray, NDArray]:
        """Slave tool target (position (3,), rotation (3, 3)) in the port frame.

        ``position_m`` and ``rotation`` are the master's stylus pose in its
        base frame (e.g. ``load_master().fk(q_master)``).
        """
        return self.tip_in_port_from_master(position_m), self.master2port @ rotation

    def tool_in_slave_base_from_master(self, position_m: NDArray, rotation: NDArray) -> tuple[NDArray, NDArray]:
        """Slave tool target (position (3,), rotation (3, 3)) in the slave base frame."""
        tip_in_port, rot_in_port = self.tool_in_port_from_master(position_m, rotation)
        port_r = self.port_in_slave_base[:3, :3]
        return port_r @ tip_in_port + self.port_in_slave_base[:3, 3], port_r @ rot_in_port

    def slave_secondary_target(self, q_master: NDArray, rest_q: NDArray) -> NDArray:
        """Secondary-task target (8,) for the slave IK: ``rest_q`` with the mapped wrist.

        ``theta5..theta7`` of the slave are set to the master's ``theta3..theta5``
        (:func:`slave_wrist_from_master_wrist`); the other joints keep ``rest_q``.
        """
        target = np.array(rest_q, dtype=float)
        target[list(_SLAVE_WRIST)] = np.asarray(q_master)[list(_MASTER_WRIST)]
        return target

    def tool_in_port_from_slave(self, position_m: NDArray, rotation: NDArray) -> tuple[NDArray, NDArray]:
        """Slave tool pose (base frame) expressed in the port frame (position (3,), rotation)."""
        port_r = self.port_in_slave_base[:3, :3]
        return port_r.T @ (position_m - self.port_in_slave_base[:3, 3]), port_r.T @ rotation

    def vector_in_master_from_port(self, vector: NDArray) -> NDArray:
        """A free vector (force, torque, velocity; (3,)) from port to master-base coordinates.

        Rotation only: scaling forces into the device's range is the haptics' job.
        """
        return self.master2port.T @ vector

    def vector_in_master_from_slave_base(self, vector: NDArray) -> NDArray:
        """A free vector (3,) from slave-base to master-base coordinates (rotation only)."""
        return self.master2slave.T @ vector
