"""Kinematics of the master (PHANToM Premium 1.5) and the slave (8-DOF "RobAi" arm).

Both arms are URDF files shipped in ``telesurg/kinematics/urdf`` and loaded
with pinocchio, which supplies forward kinematics and frame Jacobians.  On top:
the paper's master/slave mapping (section 2.5: wrist joint mapping, scaled
motions relative to an insertion frame at the port) and its damped
least-squares inverse kinematics with a null-space task (eqs. 9-12).

Example
-------
>>> import numpy as np
>>> from telesurg.kinematics import (
...     SLAVE_READY_Q, DampedLeastSquaresIK, MasterSlaveMapping, load_master,
...     load_slave, mapping_secondary_weights)
>>> master, slave = load_master(), load_slave()
>>> mapping = MasterSlaveMapping()
>>> ik = DampedLeastSquaresIK(
...     slave, rest_q=SLAVE_READY_Q, secondary_weights=mapping_secondary_weights(slave))
>>> q_master = np.zeros(6)
>>> target = mapping.tool_in_slave_base_from_master(*master.fk(q_master))
>>> q_c = mapping.slave_secondary_target(q_master, ik.rest_q)
>>> result = ik.solve(*target, q0=ik.rest_q, q_secondary=q_c)
>>> result.converged
True

This package is a leaf: it imports nothing of telesurg but ``telesurg.errors``.
"""

from telesurg.kinematics._ik import DampedLeastSquaresIK, IKResult
from telesurg.kinematics._mapping import (
    DEFAULT_MOTION_SCALE,
    MasterSlaveMapping,
    default_port_in_slave_base,
    mapping_secondary_weights,
    slave_wrist_from_master_wrist,
)
from telesurg.kinematics._master import (
    MASTER_GIMBAL_BASE_FRAME,
    MASTER_TOOL_FRAME,
    MASTER_URDF,
    PHANTOM_L1_M,
    PHANTOM_L2_M,
    PHANTOM_PREMIUM_1_5,
    HapticDeviceLimits,
    device_angles_from_master_q,
    load_master,
    master_q_from_device_angles,
    master_q_from_stylus_pose,
)
from telesurg.kinematics._master_kernel import (
    MASTER_IK_OK,
    MASTER_IK_ON_AXIS,
    MASTER_IK_OUT_OF_REACH,
    master_q_from_stylus_pose_into,
)
from telesurg.kinematics._pose import (
    check_rotation,
    invert_pose,
    orientation_error,
    pose_from_position_rotation,
    position_rotation_from_pose,
    rotation_angle,
    rotation_x,
    rotation_y,
    rotation_z,
)
from telesurg.kinematics._robot import JointLimits, RobotModel, urdf_xml
from telesurg.kinematics._slave import (
    SLAVE_ARM_JOINTS,
    SLAVE_FLANGE_FRAME,
    SLAVE_FOREARM_M,
    SLAVE_FT_SENSOR_FRAME,
    SLAVE_REACH_M,
    SLAVE_READY_Q,
    SLAVE_SHOULDER_HEIGHT_M,
    SLAVE_TOOL_FRAME,
    SLAVE_TOOL_OFFSET_M,
    SLAVE_UPPER_ARM_M,
    SLAVE_URDF,
    SLAVE_WRIST_BASE_FRAME,
    SLAVE_WRIST_FLANGE_M,
    SLAVE_WRIST_JOINTS,
    load_slave,
    slave_stretched_q,
)

__all__ = [
    # robot models
    "JointLimits",
    "RobotModel",
    "urdf_xml",
    # master
    "HapticDeviceLimits",
    "MASTER_GIMBAL_BASE_FRAME",
    "MASTER_TOOL_FRAME",
    "MASTER_URDF",
    "PHANTOM_L1_M",
    "PHANTOM_L2_M",
    "PHANTOM_PREMIUM_1_5",
    "device_angles_from_master_q",
    "load_master",
    "master_q_from_device_angles",
    "master_q_from_stylus_pose",
    "MASTER_IK_OK",
    "MASTER_IK_ON_AXIS",
    "MASTER_IK_OUT_OF_REACH",
    "master_q_from_stylus_pose_into",
    # slave
    "SLAVE_ARM_JOINTS",
    "SLAVE_FLANGE_FRAME",
    "SLAVE_FOREARM_M",
    "SLAVE_FT_SENSOR_FRAME",
    "SLAVE_READY_Q",
    "SLAVE_REACH_M",
    "SLAVE_SHOULDER_HEIGHT_M",
    "SLAVE_TOOL_FRAME",
    "SLAVE_TOOL_OFFSET_M",
    "SLAVE_UPPER_ARM_M",
    "SLAVE_URDF",
    "SLAVE_WRIST_BASE_FRAME",
    "SLAVE_WRIST_FLANGE_M",
    "SLAVE_WRIST_JOINTS",
    "load_slave",
    "slave_stretched_q",
    # mapping
    "DEFAULT_MOTION_SCALE",
    "MasterSlaveMapping",
    "default_port_in_slave_base",
    "mapping_secondary_weights",
    "slave_wrist_from_master_wrist",
    # inverse kinematics
    "DampedLeastSquaresIK",
    "IKResult",
    # pose helpers
    "check_rotation",
    "invert_pose",
    "orientation_error",
    "pose_from_position_rotation",
    "position_rotation_from_pose",
    "rotation_angle",
    "rotation_x",
    "rotation_y",
    "rotation_z",
]
