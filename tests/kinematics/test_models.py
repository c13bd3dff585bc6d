"""URDF models: joint counts, geometry, FK against independent chains, Jacobians."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from telesurg.errors import ConfigError
from telesurg.kinematics import (
    MASTER_GIMBAL_BASE_FRAME,
    MASTER_IK_OK,
    MASTER_IK_ON_AXIS,
    MASTER_IK_OUT_OF_REACH,
    PHANTOM_L1_M,
    PHANTOM_L2_M,
    PHANTOM_PREMIUM_1_5,
    SLAVE_FLANGE_FRAME,
    SLAVE_REACH_M,
    SLAVE_SHOULDER_HEIGHT_M,
    SLAVE_TOOL_OFFSET_M,
    RobotModel,
    device_angles_from_master_q,
    load_master,
    load_slave,
    master_q_from_device_angles,
    master_q_from_stylus_pose,
    master_q_from_stylus_pose_into,
    rotation_angle,
    rotation_x,
    rotation_y,
    rotation_z,
    slave_stretched_q,
    urdf_xml,
)


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard Denavit-Hartenberg link transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def finite_difference_jacobian(robot: RobotModel, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of FK: linear rows from positions, angular rows from rotations."""
    jac = np.empty((6, robot.n_joints))
    for j in range(robot.n_joints):
        dq = np.zeros(robot.n_joints)
        dq[j] = h
        p_plus, r_plus = robot.fk(q + dq)
        p_minus, r_minus = robot.fk(q - dq)
        jac[:3, j] = (p_plus - p_minus) / (2 * h)
        omega_hat = (r_plus - r_minus) / (2 * h) @ robot.fk(q)[1].T  # dR/dq R^T = [w]x
        jac[3:, j] = [omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]]
    return jac


SHOULDER = np.array([0.0, 0.0, SLAVE_SHOULDER_HEIGHT_M])

# The slave's standard DH table as documented in robai_8dof.urdf: d, a, alpha, offset.
SLAVE_DH = [
    (0.200, 0.0, -90.0, 0.0),
    (0.0, 0.0, 90.0, 90.0),
    (0.200, 0.0, -90.0, 0.0),
    (0.0, 0.0, 90.0, 0.0),
    (0.200, 0.0, -90.0, 0.0),
    (0.0, 0.0, 90.0, 0.0),
    (0.0, 0.0, 90.0, 90.0),
    (0.230, 0.0, 0.0, 0.0),
]


def slave_dh_fk(q: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    for qi, (d, a, alpha, offset) in zip(q, SLAVE_DH, strict=True):
        pose = pose @ dh_transform(qi + np.deg2rad(offset), d, a, np.deg2rad(alpha))
    return pose


def cavusoglu_tip(t1: float, t2: float, t3: float) -> np.ndarray:
    """Gimbal-centre position of the PHANToM from its device angles (Cavusoglu et al. 2002)."""
    l1, l2 = PHANTOM_L1_M, PHANTOM_L2_M
    r = l1 * np.cos(t2) + l2 * np.sin(t3)
    return np.array([-np.sin(t1) * r, l2 - l2 * np.cos(t3) + l1 * np.sin(t2), -l1 + np.cos(t1) * r])


def test_joint_counts_and_names(master: RobotModel, slave: RobotModel) -> None:
    assert master.n_joints == 6
    assert slave.n_joints == 8
    assert master.joint_names == tuple(f"theta{i}" for i in range(6))
    assert slave.joint_names == tuple(f"theta{i}" for i in range(8))
    assert master.tool_frame == "stylus"
    assert slave.tool_frame == "trocar_tip"


def test_joint_limits_are_finite_and_ordered(master: RobotModel, slave: RobotModel) -> None:
    for robot in (master, slave):
        limits = robot.joint_limits
        assert limits.lower.shape == limits.upper.shape == (robot.n_joints,)
        assert np.all(np.isfinite(limits.lower)) and np.all(limits.lower < limits.upper)
    # The slave wrist covers the master gimbal, so mapped wrist angles are feasible.
    m, s = master.joint_limits, slave.joint_limits
    assert np.all(s.lower[5:8] <= m.lower[3:6]) and np.all(s.upper[5:8] >= m.upper[3:6])
    # The stretched pose used for the reach is inside the slave's limits.
    assert s.contains(slave_stretched_q())


def test_device_limits() -> None:
    assert PHANTOM_PREMIUM_1_5.peak_force_N == 8.5
    assert PHANTOM_PREMIUM_1_5.peak_torque_Nm == 0.188
    assert PHANTOM_PREMIUM_1_5.continuous_force_N == 1.4
    assert PHANTOM_PREMIUM_1_5.rate_Hz == 1000.0
    assert PHANTOM_PREMIUM_1_5.continuous_force_N < PHANTOM_PREMIUM_1_5.peak_force_N


def test_slave_reach_is_480_mm(slave: RobotModel) -> None:
    assert SLAVE_REACH_M == pytest.approx(0.480)
    # Stretched in any direction: the flange is exactly 480 mm from the shoulder centre,
    # the trocar tip 150 mm further.
    for yaw, pitch in [(0.0, 0.0), (0.7, -0.4), (-2.0, 1.2)]:
        q = slave_stretched_q(yaw, pitch)
        flange, _ = slave.fk(q, SLAVE_FLANGE_FRAME)
        tip, _ = slave.fk(q)
        assert np.linalg.norm(flange - SHOULDER) == pytest.approx(0.480, abs=1e-12)
        assert np.linalg.norm(tip - SHOULDER) == pytest.approx(0.480 + 0.150, abs=1e-12)
    assert SLAVE_TOOL_OFFSET_M == pytest.approx(0.150)
    # No configuration within the limits reaches further.
    rng = np.random.default_rng(3)
    dists = [
        np.linalg.norm(slave.fk(slave.random_q(rng), SLAVE_FLANGE_FRAME)[0] - SHOULDER)
        for _ in range(2000)
    ]
    assert max(dists) <= 0.480 + 1e-12
    assert max(dists) > 0.45  # and the sampled workspace does approach it


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_slave_fk_matches_dh_chain(slave: RobotModel, seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = np.zeros(8) if seed == 0 else slave.random_q(rng)
    position, rotation = slave.fk(q)
    pose = slave_dh_fk(q)
    np.testing.assert_allclose(position, pose[:3, 3], atol=1e-12)
    np.testing.assert_allclose(rotation, pose[:3, :3], atol=1e-12)


def test_slave_zero_pose(slave: RobotModel) -> None:
    # Arm stretched along +x at shoulder height, trocar hanging down from the wrist.
    position, rotation = slave.fk(np.zeros(8))
    np.testing.assert_allclose(position, [0.400, 0.0, 0.200 - 0.230], atol=1e-12)
    np.testing.assert_allclose(rotation[:, 2], [0.0, 0.0, -1.0], atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_master_fk_matches_cavusoglu(master: RobotModel, seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = np.zeros(6) if seed == 0 else master.random_q(rng)
    t1, t2, t3 = device_angles_from_master_q(q)[:3]
    position, rotation = master.fk(q)
    np.testing.assert_allclose(position, cavusoglu_tip(t1, t2, t3), atol=1e-12)
    # Orientation: base yaw about -y, link 2 pitched by t3 about -x, the gimbal mount
    # Rx(pi), then pitch-yaw-roll about the gimbal's own x, y, z.
    expected = (
        rotation_y(-t1)
        @ rotation_x(-t3)
        @ rotation_x(np.pi)
        @ rotation_x(q[3])
        @ rotation_y(q[4])
        @ rotation_z(q[5])
    )
    np.testing.assert_allclose(rotation, expected, atol=1e-12)


def test_master_home_pose(master: RobotModel) -> None:
    position, rotation = master.fk(np.zeros(6))
    np.testing.assert_allclose(position, 0.0, atol=1e-15)  # origin = gimbal centre at home
    np.testing.assert_allclose(rotation[:, 2], [0.0, 0.0, -1.0], atol=1e-12)  # stylus away


def test_master_device_angle_conversion_round_trips() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        theta = rng.uniform(-1.0, 1.0, 6)
        np.testing.assert_allclose(
            master_q_from_device_angles(device_angles_from_master_q(theta)), theta, atol=1e-15
        )
    assert master_q_from_device_angles([0.1, 0.2, 0.5]) == pytest.approx([0.1, 0.2, 0.3])
    with pytest.raises(ConfigError):
        master_q_from_device_angles([0.0, 1.0])


def test_master_closed_form_ik_round_trips(master: RobotModel) -> None:
    rng = np.random.default_rng(11)
    for _ in range(200):
        q = master.random_q(rng)
        position, rotation = master.fk(q)
        np.testing.assert_allclose(master_q_from_stylus_pose(position, rotation), q, atol=1e-9)


def _textbook_master_ik(p: np.ndarray, rot: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Cavusoglu et al. (2002) with rotation matrices: the oracle of the compiled closed form."""
    x, y, z = p[0], p[1] - l2, p[2] + l1
    r = np.hypot(x, z)
    theta0 = np.arctan2(-x, z)
    beta = -np.arccos((r * r + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2))
    theta1 = np.arctan2(y, r) - np.arctan2(l2 * np.sin(beta), l1 + l2 * np.cos(beta))
    theta2 = beta + 0.5 * np.pi
    gimbal_base = rotation_y(-theta0) @ rotation_x(-(theta1 + theta2)) @ rotation_x(np.pi)
    g = gimbal_base.T @ rot  # = Rx(theta3) Ry(theta4) Rz(theta5)
    return np.array([theta0, theta1, theta2, np.arctan2(-g[1, 2], g[2, 2]), np.arcsin(g[0, 2]),
                     np.arctan2(-g[0, 1], g[0, 0])])


def test_compiled_master_ik_is_the_textbook_closed_form(master: RobotModel) -> None:
    """The one compiled arithmetic (checked function, the stations' chain) against the matrix form."""
    rng = np.random.default_rng(12)
    q = np.empty(6)
    for _ in range(200):
        position, rotation = master.fk(master.random_q(rng))
        expected = _textbook_master_ik(position, rotation, PHANTOM_L1_M, PHANTOM_L2_M)
        pose_mm = np.eye(4)
        pose_mm[:3, :3] = rotation
        pose_mm[:3, 3] = 1e3 * position
        assert master_q_from_stylus_pose_into(pose_mm, 1e-3, PHANTOM_L1_M, PHANTOM_L2_M, q) == MASTER_IK_OK
        np.testing.assert_allclose(q, expected, atol=1e-12)
        pose_m = np.eye(4)
        pose_m[:3, :3] = rotation
        pose_m[:3, 3] = position
        master_q_from_stylus_pose_into(pose_m, 1.0, PHANTOM_L1_M, PHANTOM_L2_M, q)
        np.testing.assert_array_equal(master_q_from_stylus_pose(position, rotation), q)  # the same arithmetic


def test_master_closed_form_ik_rejects_unreachable_positions() -> None:
    with pytest.raises(ConfigError, match="reach"):
        master_q_from_stylus_pose([0.0, 0.17, 0.5], np.eye(3))
    with pytest.raises(ConfigError, match="axis"):
        master_q_from_stylus_pose([0.0, 0.1, -PHANTOM_L1_M], np.eye(3))
    q = np.empty(6)
    far = np.eye(4)
    far[:3, 3] = [0.0, 0.17, 0.5]
    assert master_q_from_stylus_pose_into(far, 1.0, PHANTOM_L1_M, PHANTOM_L2_M, q) == MASTER_IK_OUT_OF_REACH
    assert np.all(np.isfinite(q))  # the nearest reachable elbow angle
    on_axis = np.eye(4)
    on_axis[:3, 3] = [0.0, 0.1, -PHANTOM_L1_M]
    assert master_q_from_stylus_pose_into(on_axis, 1.0, PHANTOM_L1_M, PHANTOM_L2_M, q) == MASTER_IK_ON_AXIS


def test_master_workspace_contains_the_documented_box(master: RobotModel) -> None:
    """0.8 of the data-sheet 38 x 27 x 19 cm box, centred (0, 75, -25) mm, stylus at home."""
    _, r_home = master.fk(np.zeros(6))
    centre = np.array([0.0, 0.075, -0.025])
    half = 0.8 * np.array([0.381, 0.267, 0.191]) / 2
    limits = master.joint_limits
    grid = np.linspace(-1.0, 1.0, 5)
    for u in itertools.product(grid, grid, grid):
        q = master_q_from_stylus_pose(centre + half * np.array(u), r_home)
        assert np.all(q[:3] >= limits.lower[:3] - 1e-9), u
        assert np.all(q[:3] <= limits.upper[:3] + 1e-9), u


def test_master_gimbal_base_frame(master: RobotModel) -> None:
    rng = np.random.default_rng(2)
    q = master.random_q(rng)
    gimbal_position, gimbal_rotation = master.fk(q, MASTER_GIMBAL_BASE_FRAME)
    position, rotation = master.fk(q)
    np.testing.assert_allclose(gimbal_position, position, atol=1e-15)  # gimbal axes intersect
    np.testing.assert_allclose(
        gimbal_rotation.T @ rotation,
        rotation_x(q[3]) @ rotation_y(q[4]) @ rotation_z(q[5]),
        atol=1e-12,
    )


@pytest.mark.parametrize("robot_name", ["master", "slave"])
def test_jacobian_matches_finite_differences(robot_name: str, request) -> None:
    robot: RobotModel = request.getfixturevalue(robot_name)
    rng = np.random.default_rng(8)
    for _ in range(5):
        q = robot.random_q(rng)
        np.testing.assert_allclose(
            robot.jacobian(q), finite_difference_jacobian(robot, q), atol=1e-8
        )


def test_urdf_loading_does_not_depend_on_the_working_directory(
    tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert load_slave().n_joints == 8
    assert load_master().n_joints == 6
    assert "<robot" in urdf_xml("robai_8dof.urdf")


def test_unknown_urdf_and_bad_inputs_raise_config_error(slave: RobotModel) -> None:
    with pytest.raises(ConfigError, match="robai_8dof.urdf"):
        urdf_xml("nope.urdf")
    with pytest.raises(ConfigError, match="shape"):
        slave.fk(np.zeros(7))
    with pytest.raises(ConfigError, match="finite"):
        slave.jacobian([0.0] * 7 + [np.nan])
    with pytest.raises(ConfigError, match="frame"):
        slave.fk(np.zeros(8), "no_such_frame")
    with pytest.raises(ConfigError, match="outside the joint limits"):
        slave.check_q(np.full(8, 3.1), within_limits=True)
    with pytest.raises(ConfigError, match="tool frame"):
        RobotModel.from_urdf_xml(urdf_xml("robai_8dof.urdf"), "no_such_frame")
    with pytest.raises(ConfigError, match="URDF"):
        RobotModel.from_urdf_xml("<robot", "tool")


def test_pose_helpers_agree_with_fk(slave: RobotModel) -> None:
    from telesurg.kinematics import invert_pose, position_rotation_from_pose

    q = slave.random_q(np.random.default_rng(4))
    pose = slave.pose(q)
    position, rotation = position_rotation_from_pose(pose)
    np.testing.assert_allclose((pose @ invert_pose(pose)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(position, slave.fk(q)[0])
    assert rotation_angle(rotation, rotation) == pytest.approx(0.0, abs=1e-7)
    assert rotation_angle(rotation, rotation @ rotation_z(0.3)) == pytest.approx(0.3)
    assert rotation_angle(np.eye(3), rotation_x(3.0)) == pytest.approx(3.0)
