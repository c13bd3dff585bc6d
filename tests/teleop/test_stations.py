"""The master and slave stations and the simulated devices, one tick at a time.

The chain is checked against the kinematics package's own functions (the
oracle), the coupling against the wire's codec, and the predictors, events and
safety inputs against what the stations' docstrings promise.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from telesurg.data import write_csv
from telesurg.errors import ConfigError
from telesurg.haptics import FeedbackMode, HapticRenderer, PEDAssistance
from telesurg.kinematics import (
    SLAVE_READY_Q,
    DampedLeastSquaresIK,
    MasterSlaveMapping,
    load_master,
    load_slave,
    mapping_secondary_weights,
    master_q_from_stylus_pose,
)
from telesurg.link import Button, Command, MsgType, SafetyState, State, Status
from telesurg.link._wire import decode_body, encode_body
from telesurg.model import ExpertModel
from telesurg.predict import LinearPredictor, PEDForcePredictor
from telesurg.sim import (
    NANO25_FORCE_RESOLUTION_N,
    NANO25_TORQUE_RESOLUTION_NM,
    LayeredTissue,
    generate_demonstrations,
    sample_tissue,
)
from telesurg.teleop._devices import ReplayMaster, SimulatedMaster, SimulatedSlave
from telesurg.teleop._operator import Teleoperator, sample_teleoperator
from telesurg.teleop._stations import MasterStation, SlaveStation

DT = 1e-3
MAPPING = MasterSlaveMapping()


class Stylus:
    """A master device held still at a given pose (mm); records the forces it is sent and what it was shown."""

    def __init__(self, pose_mm: np.ndarray) -> None:
        self.pose = np.array(pose_mm, dtype=np.float64)
        self.forces: list[list[float]] = []
        self.seen: list[tuple[float, ...]] = []

    def measured_cp(self) -> np.ndarray:
        return self.pose

    def servo_cf(self, force_N: np.ndarray) -> None:
        self.forces.append(force_N.tolist())

    def observe(self, *seen: float) -> None:
        self.seen.append(seen)


class WithoutVelocity:
    """A master device that reports no velocity (as a Phantom without ``measured_cv``)."""

    def __init__(self, device: SimulatedMaster) -> None:
        self.device = device

    def measured_cp(self) -> np.ndarray:
        return self.device.measured_cp()

    def servo_cf(self, force_N: np.ndarray) -> None:
        self.device.servo_cf(force_N)

    def observe(self, *seen: float) -> None:
        self.device.observe(*seen)


def stylus_pose_mm(q_master: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stylus pose (4x4, mm) of master joints, with its position (m) and rotation."""
    p, r = load_master().fk(q_master)
    pose = np.eye(4)
    pose[:3, :3] = r
    pose[:3, 3] = 1e3 * p
    return pose, p, r


def home_pose_at_tip_mm(z_mm: float) -> np.ndarray:
    """The stylus at its home orientation where it maps to the trocar tip at ``(0, 0, z_mm)`` in the port."""
    pose, _, _ = stylus_pose_mm(np.zeros(6))
    hand = (np.array([0.0, 0.0, z_mm]) - 1e3 * MAPPING.reference_tip_in_port_m) / MAPPING.motion_scale
    pose[:3, 3] = 1e3 * MAPPING.master_reference_m + MAPPING.master2port.T @ hand
    return pose


def state(fz: float = 0.0, x: float = 0.0, y: float = 0.0, depth: float = -10.0, status: int = 1) -> State:
    return State(0.0, 0.0, fz, 0.0, 0.0, 0.0, x, y, depth, 0.0, int(SafetyState.FRESH), status)


@pytest.fixture(scope="module")
def ik() -> DampedLeastSquaresIK:
    slave = load_slave()
    return DampedLeastSquaresIK(slave, rest_q=SLAVE_READY_Q, secondary_weights=mapping_secondary_weights(slave))


@pytest.fixture(scope="module")
def arm() -> SimulatedSlave:
    return SimulatedSlave(mapping=MAPPING)


@pytest.fixture()
def slave(arm: SimulatedSlave, ik: DampedLeastSquaresIK) -> SlaveStation:
    return SlaveStation(arm, ik, mapping=MAPPING)


def master_joints(rng: np.random.Generator) -> np.ndarray:
    """Master joints around the home pose, within the PHANToM's workspace."""
    return np.array([*rng.uniform(-0.3, 0.3, 3), *rng.uniform(-0.5, 0.5, 3)])


def engaged(slave: SlaveStation, arm: SimulatedSlave, command: Command, seed: int = 0) -> State:
    arm.reset(LayeredTissue(sample_tissue(np.random.default_rng(seed))), slave.start_q(command))
    return slave.reset(command, 0.0)


# ------------------------------------------------------------------------------ the chain
def test_master_command_is_the_mapped_stylus_pose() -> None:
    """COMMAND = section 2.5's tool-tip pose in the port frame (mm, quaternion) and the master's wrist roll."""
    rng = np.random.default_rng(3)
    for _ in range(30):
        q = master_joints(rng)
        pose, p, r = stylus_pose_mm(q)
        master = MasterStation(Stylus(pose), HapticRenderer("NA"), mapping=MAPPING)
        cmd = master.reset()
        tip_port, rot_port = MAPPING.tool_in_port_from_master(p, r)
        np.testing.assert_allclose(cmd.position_mm, 1e3 * tip_port, atol=1e-9)
        w, x, y, z = cmd.orientation_wxyz
        assert w >= 0.0 and math.isclose(w * w + x * x + y * y + z * z, 1.0, abs_tol=1e-14)
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(rot, rot_port, atol=1e-12)
        assert cmd.roll_rad == pytest.approx(master_q_from_stylus_pose(p, r)[5], abs=1e-12)
        assert cmd.buttons == Button.ENABLE and master.reachable


def test_slave_derives_its_ik_targets_from_the_command_alone(slave: SlaveStation, ik: DampedLeastSquaresIK) -> None:
    """Primary target = the mapped pose in the slave base; null-space target = the master's wrist angles."""
    rng = np.random.default_rng(4)
    for _ in range(30):
        q = master_joints(rng)
        pose, p, r = stylus_pose_mm(q)
        cmd = MasterStation(Stylus(pose), HapticRenderer("NA"), mapping=MAPPING).reset()
        position, rotation, q_sec = slave.targets(cmd)
        p_ref, r_ref = MAPPING.tool_in_slave_base_from_master(p, r)
        np.testing.assert_allclose(position, p_ref, atol=1e-12)
        np.testing.assert_allclose(rotation, r_ref, atol=1e-12)
        np.testing.assert_allclose(q_sec, MAPPING.slave_secondary_target(q, ik.rest_q), atol=1e-9)


def test_messages_cross_the_float32_wire(slave: SlaveStation, arm: SimulatedSlave) -> None:
    """What the stations send is valid on the wire; float32 moves the slave's targets by its resolution only."""
    pose, _, _ = stylus_pose_mm(np.array([0.1, -0.2, 0.15, 0.3, -0.2, 0.4]))
    cmd = MasterStation(Stylus(pose), HapticRenderer("NA"), mapping=MAPPING).reset()
    got = decode_body(MsgType.COMMAND, encode_body(MsgType.COMMAND, cmd))
    assert isinstance(got, Command) and got.buttons == cmd.buttons
    # float32 keeps ~6e-8 relative: ~4e-9 m on the port-frame millimetres, ~1e-7 on the quaternion
    for a, b, tol in zip(slave.targets(cmd), slave.targets(got), (1e-8, 1e-6, 1e-5), strict=True):
        np.testing.assert_allclose(a, b, atol=tol)
    st = engaged(slave, arm, cmd)
    through = st._replace(status=st.status | int(Status.IN_CAVITY))
    back = decode_body(MsgType.STATE, encode_body(MsgType.STATE, through))
    assert isinstance(back, State) and back.status & Status.IN_CAVITY and back.status & Status.SENSOR_OK


# ------------------------------------------------------------------------------ master side
def test_master_sees_contact_and_breakthrough_in_the_states() -> None:
    pose, _, _ = stylus_pose_mm(np.zeros(6))
    dev = Stylus(pose)
    master = MasterStation(dev, HapticRenderer("HA"), mapping=MAPPING, feedback_latency_s=0.002)
    master.reset()
    master.tick(0.010, state(fz=0.0, x=0.3, y=0.1, depth=-1.0))
    assert master.contact_time_s is None and master.entry_mm is None
    master.tick(0.011, state(fz=0.4, x=1.5, y=-0.5, depth=0.1))
    assert master.contact_time_s == pytest.approx(0.009) and master.entry_mm == (1.5, -0.5)
    master.tick(0.012, state(fz=3.0, x=2.0, y=-0.5, depth=4.0))
    assert master.breakthrough_time_s is None
    master.tick(0.013, state(fz=1.0, x=2.0, y=-1.0, depth=30.0, status=1 | int(Status.IN_CAVITY)))
    assert master.breakthrough_time_s == pytest.approx(0.011)
    # What the operator was shown each tick: the tip, the entry point, when contact and breakthrough happened.
    t, x, y, ex, ey, tc, tt = dev.seen[0]
    assert (t, x, y, tc, tt) == (0.010, 0.3, 0.1, math.inf, math.inf) and math.isnan(ex) and math.isnan(ey)
    assert dev.seen[-1] == pytest.approx((0.013, 2.0, -1.0, 1.5, -0.5, 0.009, 0.011))
    # HA renders the reaction of the received force, scaled; the device gets it in its own axes.
    fs = master.renderer.scaling.force_scale
    assert master.rendered.force_N[2] == pytest.approx(-fs * 1.0)
    np.testing.assert_allclose(dev.forces[-1], MAPPING.master2port.T @ master.rendered.force_N, atol=1e-15)
    # a contact threshold ignores small forces
    quiet = MasterStation(Stylus(pose), HapticRenderer("HA"), mapping=MAPPING, contact_force_N=1.0)
    quiet.reset()
    quiet.tick(0.0, state(fz=0.5, depth=0.1))
    assert quiet.contact_time_s is None
    quiet.tick(0.001, state(fz=1.5, depth=0.3))
    assert quiet.contact_time_s == 0.001


def test_master_holds_a_missing_state_without_a_predictor() -> None:
    pose, _, _ = stylus_pose_mm(np.zeros(6))
    master = MasterStation(Stylus(pose), HapticRenderer("HA"), mapping=MAPPING)
    master.reset()
    master.tick(0.0, state(fz=12.0, depth=5.0))
    before = master.rendered.force_N.copy()
    assert not master.force_predicted
    master.tick(0.001, None)
    assert master.force_predicted
    np.testing.assert_array_equal(master.rendered.force_N, before)


def test_force_predictor_fills_missing_and_rejected_states(expert_model: ExpertModel) -> None:
    pose = home_pose_at_tip_mm(5.0)  # the master's own depth: 5 - 2 mm below the contact
    master = MasterStation(Stylus(pose), HapticRenderer("HA"), mapping=MAPPING,
                           force_predictor=PEDForcePredictor(expert_model))
    master.reset()
    fs = master.renderer.scaling.force_scale
    for k in range(50):  # contact, then a steady 5 N: accepted, rendered as received
        master.tick(k * DT, state(fz=5.0 if k else 0.5, depth=2.0))
    assert not master.force_predicted and master.rendered.force_N[2] == pytest.approx(-fs * 5.0)
    master.tick(0.050, state(fz=55.0, depth=2.0))  # a gross error in one sample: rejected
    assert master.force_predicted and master.rendered.force_N[2] == pytest.approx(-fs * 5.0, abs=fs * 1.0)
    master.tick(0.051, None)  # nothing arrived: predicted
    assert master.force_predicted and master.rendered.force_N[2] == pytest.approx(-fs * 5.0, abs=fs * 1.0)
    master.tick(0.052, state(fz=5.0, depth=2.0))
    assert not master.force_predicted


def test_master_differentiates_the_pose_of_a_device_without_velocity(expert_model: ExpertModel) -> None:
    """The renderer's damping (PEDA) needs the master's velocity: from the pose, it is the same as reported."""
    who = sample_teleoperator(np.random.default_rng(8))
    renderer = HapticRenderer("PEDA", assistance=PEDAssistance(expert_model))
    commands = []
    for wrap in (False, True):
        hand = SimulatedMaster(mapping=MAPPING)
        op = Teleoperator(who, MAPPING.motion_scale)
        op.reset(np.random.default_rng(9), DT, 2000, (0.0, 0.0, 10.0))
        hand.reset(op, (0.0, 0.0, 10.0))
        master = MasterStation(WithoutVelocity(hand) if wrap else hand, renderer, mapping=MAPPING)
        master.reset()
        commands.append([master.tick(k * DT, state(depth=-8.0)).position_mm for k in range(1500)])
    a, b = np.array(commands)
    assert np.ptp(a[:, 2]) > 5.0  # the hand moved
    np.testing.assert_allclose(a, b, atol=1e-6)


# ------------------------------------------------------------------------------ slave side
@cache
def _home_command() -> Command:
    return MasterStation(Stylus(home_pose_at_tip_mm(-20.0)), HapticRenderer("NA"), mapping=MAPPING).reset()


def _command_at(z_mm: float, buttons: int = int(Button.ENABLE)) -> Command:
    """The command of the stylus at home orientation, the trocar tip at ``(0, 0, z_mm)``."""
    return _home_command()._replace(z_mm=z_mm, buttons=buttons)


def test_slave_follows_and_reports_its_state(slave: SlaveStation, arm: SimulatedSlave) -> None:
    cmd = _command_at(-15.0)
    st = engaged(slave, arm, cmd)
    assert st.depth_mm == pytest.approx(-15.0, abs=0.02) and st.tracking_error_mm < 0.02
    assert st.safety_state == SafetyState.FRESH and st.status == Status.SENSOR_OK
    for k in range(300):
        st = slave.tick(k * DT, _command_at(-15.0 + 0.01 * k))
    assert st.depth_mm == pytest.approx(-15.0 + 0.01 * 299, abs=0.02) and slave.ik_converged
    assert st.fz_N == 0.0  # still in free air


def test_position_predictor_extrapolates_through_a_gap(slave: SlaveStation, arm: SimulatedSlave,
                                                       ik: DampedLeastSquaresIK) -> None:
    depths = {}
    for name, predictor in (("hold", None), ("linear", LinearPredictor())):
        station = SlaveStation(arm, ik, mapping=MAPPING, position_predictor=predictor)
        engaged(station, arm, _command_at(-15.0))
        for k in range(100):  # 10 mm/s
            station.tick(k * DT, _command_at(-15.0 + 0.01 * k))
        for k in range(100, 120):  # 20 ms without a command
            st = station.tick(k * DT, None)
            assert st.safety_state == SafetyState.PREDICTING and st.status & Status.COMMAND_PREDICTED
        depths[name] = st.depth_mm
        st = station.tick(0.120, _command_at(-15.0 + 1.2))
        assert st.safety_state == SafetyState.FRESH and not st.status & Status.COMMAND_PREDICTED
    assert depths["hold"] == pytest.approx(-15.0 + 0.99, abs=0.02)
    assert depths["linear"] == pytest.approx(-15.0 + 1.19, abs=0.02)


def test_estop_and_buttons_hold_the_arm(slave: SlaveStation, arm: SimulatedSlave) -> None:
    engaged(slave, arm, _command_at(-15.0))
    q = arm.measured_js().copy()
    st = slave.tick(0.0, _command_at(-10.0, buttons=0))  # not enabled
    np.testing.assert_array_equal(arm.measured_js(), q)
    st = slave.tick(0.001, _command_at(-10.0, buttons=int(Button.ENABLE | Button.CLUTCH)))  # clutched
    np.testing.assert_array_equal(arm.measured_js(), q)
    st = slave.tick(0.002, _command_at(-14.9), estop=True)
    assert st.safety_state == SafetyState.FAULT
    st = slave.tick(0.003, _command_at(-14.8))
    np.testing.assert_array_equal(arm.measured_js(), q)  # latched
    assert st.safety_state == SafetyState.FAULT
    st = slave.reset(_command_at(-15.0))
    assert st.safety_state == SafetyState.FRESH


def test_constructors_check_their_arguments(arm: SimulatedSlave, ik: DampedLeastSquaresIK) -> None:
    with pytest.raises(ConfigError):
        MasterStation(object(), HapticRenderer("NA"))  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        MasterStation(Stylus(np.eye(4)), "HA")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        MasterStation(Stylus(np.eye(4)), HapticRenderer("NA"), feedback_latency_s=-1.0)
    with pytest.raises(ConfigError):
        MasterStation(Stylus(np.eye(4)), HapticRenderer("NA"), force_predictor=3)
    with pytest.raises(ConfigError):
        SlaveStation(Stylus(np.eye(4)), ik)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        SlaveStation(arm, None)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ devices
def test_simulated_sensor_reads_the_tissue_exactly_or_as_a_nano25(arm: SimulatedSlave, slave: SlaveStation) -> None:
    engaged(slave, arm, _command_at(-15.0))
    q = arm.measured_js().copy()
    arm.servo_jp(q)
    assert np.all(arm.measured_cf() == 0.0)  # free air, no noise
    arm.reset(LayeredTissue(sample_tissue(np.random.default_rng(1))), q, noise_rng=np.random.default_rng(2))
    n = 5000
    reads = np.empty((n, 6))
    for i in range(n):
        arm.servo_jp(q)
        reads[i] = arm.measured_cf()
    res = np.array([*NANO25_FORCE_RESOLUTION_N, *NANO25_TORQUE_RESOLUTION_NM])
    counts = reads / res
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)  # quantised to the resolution
    # one count of Gaussian noise, then rounding: sd sqrt(1 + 1/12) counts (Sheppard), mean 0
    sd = np.std(counts, axis=0)
    assert np.all(np.abs(sd - math.sqrt(1 + 1 / 12)) < 4 * sd / math.sqrt(2 * n))
    assert np.all(np.abs(np.mean(counts, axis=0)) < 4 * sd / math.sqrt(n))


def test_simulated_slave_servo_cp_reaches_the_pose(arm: SimulatedSlave, slave: SlaveStation) -> None:
    engaged(slave, arm, _command_at(-15.0))
    target = arm.measured_cp().copy()
    target[2, 3] -= 0.002
    for _ in range(3):
        arm.servo_cp(target)
    np.testing.assert_allclose(arm.measured_cp()[:3, 3], target[:3, 3], atol=1e-5)
    with pytest.raises(ConfigError):
        arm.servo_cp(np.eye(3))


def test_replay_master_sends_the_recorded_trajectory(tmp_path: Path) -> None:
    demo = generate_demonstrations(1, np.random.default_rng(5))[0]
    path = tmp_path / "demo.csv"
    write_csv([demo], path)
    replay = ReplayMaster.from_csv(str(path))
    master = MasterStation(replay, HapticRenderer("HA"), mapping=MAPPING)
    first = master.reset()
    np.testing.assert_allclose(first.position_mm, demo.position_mm[0], atol=1e-9)
    t = demo.t_s - demo.t_s[0]
    sent = [master.tick(k * DT, state(fz=2.0, depth=1.0)).position_mm for k in range(replay.n_samples - 1)]
    assert replay.done
    grid = DT * np.arange(1, replay.n_samples)
    expected = np.stack([np.interp(grid, t, demo.position_mm[:, i]) for i in range(3)], axis=1)
    np.testing.assert_allclose(sent, expected, atol=1e-9)
    assert replay.felt_force_N[2] == pytest.approx(-master.renderer.scaling.force_scale * 2.0)
    with pytest.raises(ConfigError):
        ReplayMaster.from_csv(str(path), demo="no such demo")


def test_simulated_devices_need_a_reset() -> None:
    with pytest.raises(ConfigError):
        SimulatedSlave(mapping=MAPPING).servo_jp(np.array(SLAVE_READY_Q))
    with pytest.raises(ConfigError):
        SimulatedMaster(mapping=MAPPING).servo_cf(np.zeros(3))
    with pytest.raises(ConfigError):
        SimulatedMaster(mapping=MAPPING).reset("someone", (0.0, 0.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        ReplayMaster("demo")  # type: ignore[arg-type]
    assert FeedbackMode("NA") is FeedbackMode.NA


def test_slave_with_the_supervisor_walks_the_safety_ladder(arm: SimulatedSlave, ik: DampedLeastSquaresIK) -> None:
    """Lost commands: PREDICTING, HOLD after 50 ms, RETRACT after 500 ms; the link's return latches FAULT
    until a re-arm at the tip; the arm never goes deeper while the link is down."""
    from telesurg.teleop import Supervisor, SupervisorParams

    sup = Supervisor(SupervisorParams())
    station = SlaveStation(arm, ik, mapping=MAPPING, supervisor=sup)
    cmd = _command_at(-15.0)
    st = engaged(station, arm, cmd)
    assert st.safety_state == SafetyState.IDLE
    states = []
    k = 0
    for _ in range(20):  # fresh commands
        k += 1
        states.append(station.tick(k * DT, cmd).safety_state)
    assert states[-1] == SafetyState.FRESH
    z_before = station.tick((k := k + 1) * DT, cmd).depth_mm
    seen = {}
    for _ in range(600):  # the link is down for 0.6 s
        k += 1
        st = station.tick(k * DT, None)
        seen.setdefault(SafetyState(st.safety_state), k)
        assert st.depth_mm <= z_before + 0.05  # never deeper than where the link was lost
    last_fresh = 21
    assert seen[SafetyState.PREDICTING] - last_fresh <= 3
    assert 49 <= seen[SafetyState.HOLD] - last_fresh <= 53
    assert 499 <= seen[SafetyState.RETRACT] - last_fresh <= 503
    k += 1
    assert station.tick(k * DT, cmd).safety_state == SafetyState.FAULT  # the link came back: latched
    for _ in range(50):
        k += 1
        assert station.tick(k * DT, cmd).safety_state == SafetyState.FAULT
    tip = station.tick((k := k + 1) * DT, cmd)
    at_tip = cmd._replace(x_mm=tip.x_mm, y_mm=tip.y_mm, z_mm=tip.depth_mm)
    for _ in range(150):  # a fresh link for 0.1 s, then the REARM edge with the command at the tip
        k += 1
        station.tick(k * DT, at_tip)
    k += 1
    st = station.tick(k * DT, at_tip._replace(buttons=int(Button.ENABLE | Button.REARM)))
    assert st.safety_state == SafetyState.FRESH
    assert [t.reason for t in sup.transitions][-1] == "rearm"
