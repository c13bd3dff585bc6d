"""Master: the 6-DOF PHANToM Premium 1.5 haptic device.

Kinematics after Cavusoglu, Feygin & Tendick (2002), "A critical study of the
mechanical and electrical properties of the PHANToM haptic interface and
improvements for high performance control", *Presence* 11(6): link lengths
``l1 = 0.215 m`` and ``l2 = 0.170 m``, three actuated base joints driving a
parallelogram arm, and a 3-joint gimbal at the end of link 2 (joint numbering
of Chowriappa et al., Fig. 5a: ``theta0..theta2`` arm, ``theta3`` pitch,
``theta4`` yaw, ``theta5`` roll).

Frames (see ``urdf/phantom_premium_1_5.urdf`` for the full description):
the base frame is the device frame of Cavusoglu et al. (x to the operator's
right, y up, z towards the operator, origin at the gimbal centre in the home
pose); the tool frame ``stylus`` sits at the gimbal centre with z along the
stylus.  In the home pose (``q = 0``) the stylus points away from the
operator (``-z`` of the base).

The URDF is the serial equivalent of the parallelogram: the third serial
joint is the angle between links 1 and 2, ``theta2 = t3 - t2`` in Cavusoglu's
device angles (``t3`` is link 2's absolute angle from the vertical).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from telesurg.errors import ConfigError
from telesurg.kinematics._master_kernel import (
    MASTER_IK_OK,
    MASTER_IK_ON_AXIS,
    master_q_from_stylus_pose_into,
)
from telesurg.kinematics._pose import check_rotation
from telesurg.kinematics._robot import RobotModel, urdf_xml

__all__ = [
    "MASTER_GIMBAL_BASE_FRAME",
    "MASTER_TOOL_FRAME",
    "MASTER_URDF",
    "PHANTOM_L1_M",
    "PHANTOM_L2_M",
    "PHANTOM_PREMIUM_1_5",
    "HapticDeviceLimits",
    "device_angles_from_master_q",
    "load_master",
    "master_q_from_device_angles",
    "master_q_from_stylus_pose",
]

PHANTOM_L1_M = 0.215
"""Length of link 1 (shoulder to elbow) of the PHANToM Premium 1.5, metres."""
PHANTOM_L2_M = 0.170
"""Length of link 2 (elbow to gimbal centre) of the PHANToM Premium 1.5, metres."""

MASTER_URDF = "phantom_premium_1_5.urdf"
"""File name of the master's URDF in ``telesurg/kinematics/urdf``."""
MASTER_TOOL_FRAME = "stylus"
"""Tool frame of the master: the gimbal centre, z along the stylus."""
MASTER_GIMBAL_BASE_FRAME = "gimbal_base"
"""Gimbal base frame (fixed to link 2 at the gimbal centre)."""


@dataclass(frozen=True)
class HapticDeviceLimits:
    """Output limits of a haptic master.

    Attributes
    ----------
    peak_force_N, continuous_force_N : float
        Force the device can render briefly, and continuously (thermal limit).
    peak_torque_Nm : float
        Maximum torque of the gimbal actuators.
    rate_Hz : float
        Servo rate of the device loop.
    """

    peak_force_N: float
    continuous_force_N: float
    peak_torque_Nm: float
    rate_Hz: float


PHANTOM_PREMIUM_1_5 = HapticDeviceLimits(peak_force_N=8.5, continuous_force_N=1.4, peak_torque_Nm=0.188, rate_Hz=1000.0)
"""Limits of the PHANToM Premium 1.5 6-DOF (8.5 N peak, ~1.4 N continuous,
0.188 N m peak torque, 1 kHz servo loop)."""


def load_master() -> RobotModel:
    """The PHANToM Premium 1.5 (6 joints, tool frame ``stylus``) from the shipped URDF.

    Each call builds a new :class:`RobotModel` (own pinocchio ``Data``).
    """
    return RobotModel.from_urdf_xml(urdf_xml(MASTER_URDF), MASTER_TOOL_FRAME, "phantom_premium_1_5")


def master_q_from_device_angles(theta_device: ArrayLike) -> NDArray:
    """Serial URDF joint angles from the device's own joint angles.

    Parameters
    ----------
    theta_device : array_like, shape (3,) or (6,)
        Cavusoglu's arm angles ``(t1, t2, t3)`` in radians, ``t3`` being the
        absolute angle of link 2 from the vertical, optionally followed by the
        three gimbal angles (unchanged).

    Returns
    -------
    ndarray, same shape
        ``(t1, t2, t3 - t2[, gimbal...])``.
    """
    out = _check_angles(theta_device, "theta_device")
    out[2] = out[2] - out[1]
    return out


def device_angles_from_master_q(q: ArrayLike) -> NDArray:
    """Inverse of :func:`master_q_from_device_angles`: ``(q0, q1, q1 + q2[, ...])``."""
    out = _check_angles(q, "q")
    out[2] = out[2] + out[1]
    return out


def _check_angles(angles: ArrayLike, what: str) -> NDArray:
    arr = np.array(angles, dtype=float)
    if arr.shape not in ((3,), (6,)) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{what} must be 3 or 6 finite angles in radians; found {angles!r}")
    return arr


def master_q_from_stylus_pose(
    position_m: ArrayLike,
    rotation: ArrayLike,
    *,
    l1_m: float = PHANTOM_L1_M,
    l2_m: float = PHANTOM_L2_M,
) -> NDArray:
    """Closed-form inverse kinematics of the master.

    The arm angles follow from the gimbal-centre position (Cavusoglu et al.
    2002; the elbow branch of the real device, link 2 below link 1), the
    gimbal angles from the stylus orientation relative to the gimbal base
    (``Rx(theta3) Ry(theta4) Rz(theta5)``, with ``|theta4| <= 90 deg``).
    Joint limits are not applied: compare with ``load_master().joint_limits``.

    Parameters
    ----------
    position_m : array_like, shape (3,)
        Gimbal centre in the master base frame, metres.
    rotation : array_like, shape (3, 3)
        Stylus frame in the master base frame.
    l1_m, l2_m : float
        Link lengths (defaults: the PHANToM Premium 1.5).

    Returns
    -------
    ndarray, shape (6,)
        Serial joint angles ``theta0..theta5`` in radians.

    Raises
    ------
    ConfigError
        If the position is out of the arm's reach or on the base axis.
    """
    p = np.array(position_m, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ConfigError(f"position_m must be 3 finite numbers; found {position_m!r}")
    pose = np.eye(4)
    pose[:3, :3] = check_rotation(rotation, "rotation")
    pose[:3, 3] = p
    q = np.empty(6)
    status = master_q_from_stylus_pose_into(pose, 1.0, float(l1_m), float(l2_m), q)
    if status == MASTER_IK_ON_AXIS:
        raise ConfigError("the gimbal centre is on the base yaw axis: theta0 is undefined")
    if status != MASTER_IK_OK:
        raise ConfigError(
            f"position {p.tolist()} m is out of the master arm's reach "
            f"({abs(l1_m - l2_m):.3f} to {l1_m + l2_m:.3f} m from the shoulder)"
        )
    return q
