"""The stations' devices behind small interfaces (CRTK names, as the dVRK's), and simulated ones.

A station talks to its hardware only through these methods, so the same
station code drives the simulated arm and hand of the study and, live, a
PHANToM (``pyopenhaptics``) or the real slave.  Names follow the
Collaborative Robotics Toolkit (CRTK, used by the dVRK): ``measured_*``
reads, ``servo_*`` commands one servo period; ``_cp`` Cartesian pose, ``_cv``
Cartesian velocity (twist), ``_cf`` Cartesian force (wrench), ``_jp``/``_js``
joint positions / joint state.  Every Cartesian value is in the device's own
base frame (the master's: the PHANToM's base frame of
``telesurg.kinematics``); the stations apply the master/slave mapping
(section 2.5) and the port frame.  Units: the slave arm's are SI (m, rad,
N, N m: its URDF's); the master's positions are millimetres, as the
OpenHaptics HD API and :class:`~telesurg.teleop.PhantomMaster` report them.

Returned arrays are the device's own buffers, valid until its next
``servo_*`` call (no copies on the 1 kHz path); copy them to keep them.
The simulated devices are :class:`SimulatedSlave`, :class:`SimulatedMaster`
and :class:`ReplayMaster`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from telesurg._validation import check_rng, positive
from telesurg.errors import ConfigError
from telesurg.sim import NANO25_FORCE_RESOLUTION_N, NANO25_TORQUE_RESOLUTION_NM, LayeredTissue, TissueParams

if TYPE_CHECKING:  # heavy imports (numba, pinocchio) are deferred to construction
    from telesurg.data import Demonstration
    from telesurg.kinematics import MasterSlaveMapping, RobotModel
    from telesurg.teleop._operator import Teleoperator, TeleoperatorParams

__all__ = [
    "MasterDevice",
    "ReplayMaster",
    "SeesTheSite",
    "SimulatedMaster",
    "SimulatedSlave",
    "SlaveDevice",
]

#: Sensing range of the Nano25's SI-125-3 calibration: Fx, Fy, Fz (N), then the torques (N m).
NANO25_RANGE: tuple[float, ...] = (125.0, 125.0, 500.0, 3.0, 3.0, 3.0)
_NOISE_BLOCK = 4096  # sensor noise drawn this many ticks at a time


@runtime_checkable
class SlaveDevice(Protocol):
    """The slave arm with its force/torque sensor (CRTK names)."""

    def measured_js(self) -> NDArray[np.float64]:
        """Joint positions, rad (n,)."""
        ...

    def measured_cp(self) -> NDArray[np.float64]:
        """Tool-tip pose in the arm's base frame, (4, 4), m."""
        ...

    def measured_cf(self) -> NDArray[np.float64]:
        """Sensed wrench ``(fx, fy, fz, tx, ty, tz)``: the tool's load on the tissue in the port's axes
        (the device turns its sensor frame into them), N and N m."""
        ...

    def servo_jp(self, q: NDArray[np.float64]) -> None:
        """Drive the joints to ``q`` (n,) for the next servo period."""
        ...

    def servo_cp(self, pose: NDArray[np.float64]) -> None:
        """Drive the tool tip to ``pose`` (4, 4; base frame, m) (the device's own Cartesian controller)."""
        ...


@runtime_checkable
class MasterDevice(Protocol):
    """The haptic master the operator holds (CRTK names).

    A device that also has ``measured_cv() -> (6,)`` (the stylus twist in the
    base frame: mm/s, then rad/s) gives the station its velocity; otherwise
    the station differentiates the pose.
    """

    def measured_cp(self) -> NDArray[np.float64]:
        """Stylus pose (gimbal centre and orientation) in the device's base frame, (4, 4), mm."""
        ...

    def servo_cf(self, force_N: NDArray[np.float64]) -> None:
        """Render ``force_N`` (3,; base frame) on the operator's hand for the next servo period."""
        ...


@runtime_checkable
class SeesTheSite(Protocol):
    """A simulated operator's eyes: what the video of the insertion site shows, once per tick.

    A live operator looks at the screen; the master station calls this, with
    what it derived from the slave's ``STATE``, only on devices that have it.
    """

    def observe(self, t_s: float, tip_x_mm: float, tip_y_mm: float, entry_x_mm: float, entry_y_mm: float,
                contact_time_s: float, breakthrough_time_s: float) -> None:
        """The tip's lateral position (port frame, mm), the skin entry point (NaN before contact),
        and when contact and breakthrough happened (``inf`` until they have)."""
        ...


def mapping_or_default(mapping: MasterSlaveMapping | None) -> MasterSlaveMapping:
    """``mapping``, checked, or ``MasterSlaveMapping()`` if None (the devices' and the stations' default)."""
    from telesurg.kinematics import MasterSlaveMapping

    m = MasterSlaveMapping() if mapping is None else mapping
    if not isinstance(m, MasterSlaveMapping):
        raise ConfigError(f"mapping must be a MasterSlaveMapping, found {type(m).__name__}")
    return m


def hand_from_tip_mm(mapping: MasterSlaveMapping, tip_in_port_mm: ArrayLike) -> NDArray[np.float64]:
    """Hand displacement (master mm, port axes) that maps to a trocar-tip position (port frame, mm).

    The inverse of section 2.5's translation mapping about its reference: the
    tip minus the reference tip, divided by the motion scale.
    """
    ref_mm = 1e3 * np.asarray(mapping.reference_tip_in_port_m, dtype=np.float64)
    return (np.asarray(tip_in_port_mm, dtype=np.float64) - ref_mm) / mapping.motion_scale


def start_operator(params: TeleoperatorParams, mapping: MasterSlaveMapping, rng: np.random.Generator, dt_s: float,
                   n_steps: int) -> tuple[Teleoperator, NDArray[np.float64]]:
    """A simulated operator for one trial (its draws from ``rng``), reset with the tip at its start height
    above the entry point (port ``(0, 0, start_z_mm)``), and where its hand starts.

    Returns
    -------
    operator : Teleoperator
    hand_mm : ndarray, shape (3,)
        The hand's start (master mm, port axes), for :meth:`SimulatedMaster.reset`.
    """
    from telesurg.teleop._operator import Teleoperator

    op = Teleoperator(params, mapping.motion_scale)
    h0 = hand_from_tip_mm(mapping, np.array([0.0, 0.0, op.start_z_mm]))
    op.reset(rng, dt_s, n_steps, (float(h0[0]), float(h0[1]), float(h0[2])))
    return op, h0


# ================================================================================ slave
class SimulatedSlave:
    """The 8-DOF slave arm, the patient's abdominal wall and the Nano25 sensor, stepped at 1 kHz.

    Parameters
    ----------
    robot : RobotModel, default load_slave()
    mapping : MasterSlaveMapping, default MasterSlaveMapping()
        Where the port (the patient's insertion frame, in which the tissue
        lives) is in the arm's base frame.
    dt_s : float, default 1e-3
        Servo period, s.

    Notes
    -----
    A stiff position servo: the trocar tip is the forward kinematics of the
    joints, the tool's roll rate drives the tissue's twisting friction, and
    the tissue advances one period per :meth:`servo_jp`.  The sensor reads the
    tissue's wrench exactly, or with the Nano25's noise (one count, Gaussian),
    resolution and range when :meth:`reset` is given a generator.
    """

    def __init__(self, *, robot: RobotModel | None = None, mapping: MasterSlaveMapping | None = None,
                 dt_s: float = 1e-3) -> None:
        import pinocchio as pin

        from telesurg.kinematics import SLAVE_READY_Q, RobotModel, load_slave
        from telesurg.teleop import _chain

        self.robot = load_slave() if robot is None else robot
        if not isinstance(self.robot, RobotModel):
            raise ConfigError(f"robot must be a RobotModel, found {type(self.robot).__name__}")
        self.mapping = mapping_or_default(mapping)
        self.dt_s = positive(type(self).__name__, "dt_s", dt_s)
        self._geo = _chain.geometry(self.mapping)
        self._pm = self.robot.pinocchio_model
        self._pd = self._pm.createData()
        self._fid = self._pm.getFrameId(self.robot.tool_frame)
        self._fk = pin.forwardKinematics
        self._upd = pin.updateFramePlacement
        self._tip_kernel = _chain.tip_in_port
        self._q = np.array(SLAVE_READY_Q, dtype=np.float64)
        self._tip = np.zeros(4)
        self._wrench = np.zeros(6)
        self._tissue: LayeredTissue | None = None
        self._pose = np.eye(4)
        self._roll = 0.0
        self._rng: np.random.Generator | None = None
        self._res = np.array([*NANO25_FORCE_RESOLUTION_N, *NANO25_TORQUE_RESOLUTION_NM])
        self._noise = np.zeros((0, 6))
        self._i_noise = 0
        self._ik: Any = None
        self._place()  # compile now, on the pose type pinocchio returns

    def reset(self, tissue: LayeredTissue | TissueParams, q: ArrayLike, *,
              noise_rng: np.random.Generator | None = None) -> None:
        """A new patient, the arm placed at ``q`` (not moved through the tissue), the sensor at zero.

        Parameters
        ----------
        tissue : LayeredTissue or TissueParams
            The abdominal wall (a ``LayeredTissue`` is used as it is: :attr:`tissue`).
        q : array_like, shape (n,)
            Joints to start from (within the limits).
        noise_rng : numpy.random.Generator, optional
            Source of the sensor's noise; without it the reading is exact.
        """
        if isinstance(tissue, TissueParams):
            tissue = LayeredTissue(tissue)
        if not isinstance(tissue, LayeredTissue):
            raise ConfigError(f"tissue must be a LayeredTissue or TissueParams, found {type(tissue).__name__}")
        if noise_rng is not None:
            check_rng("SimulatedSlave.reset (noise_rng)", noise_rng)
        self._q = np.array(self.robot.check_q(q, within_limits=True), dtype=np.float64)
        self._tissue = tissue
        self._rng = noise_rng
        self._i_noise = _NOISE_BLOCK
        self._noise = np.zeros((0, 6))
        self._wrench[:] = 0.0
        self._place()
        self._roll = float(self._tip[3])

    def _place(self) -> None:
        self._fk(self._pm, self._pd, self._q)
        self._pose = self._upd(self._pm, self._pd, self._fid).homogeneous
        self._tip_kernel(self._pose, self._geo, self._tip)

    @property
    def tissue(self) -> LayeredTissue:
        """The abdominal wall of this trial."""
        if self._tissue is None:
            raise ConfigError("SimulatedSlave: call reset(tissue, q) first")
        return self._tissue

    @property
    def in_cavity(self) -> bool:
        """The trocar is through the wall (the last layer is cut through): what the endoscope shows."""
        return self._tissue is not None and self._tissue.penetrated

    # ------------------------------------------------------------------ CRTK
    def measured_js(self) -> NDArray[np.float64]:
        """Joint positions, rad (8,)."""
        return self._q

    def measured_cp(self) -> NDArray[np.float64]:
        """Tool-tip pose in the slave base, (4, 4), m."""
        return self._pose

    def measured_cf(self) -> NDArray[np.float64]:
        """The sensor's wrench (tool on tissue; port axes), N and N m (6,)."""
        return self._wrench

    def servo_jp(self, q: NDArray[np.float64]) -> None:
        """Joints to ``q`` (the position servo is stiff), then one period of the tissue and the sensor.

        Unchecked (the 1 kHz path): ``q`` must be (8,) float64 within the limits (as the IK returns it).
        """
        tissue = self._tissue
        if tissue is None:
            raise ConfigError("SimulatedSlave: call reset(tissue, q) first")
        self._q = q
        self._place()
        x, y, z, roll = self._tip.tolist()
        droll = roll - self._roll
        if droll > math.pi:
            droll -= 2.0 * math.pi
        elif droll < -math.pi:
            droll += 2.0 * math.pi
        self._roll = roll
        dt = self.dt_s
        w = tissue.step_unchecked(x, y, z, droll / dt, dt)
        if self._rng is None:
            self._wrench[:] = w
        else:
            self._sense(w)

    def servo_cp(self, pose: NDArray[np.float64]) -> None:
        """Tool tip to ``pose`` (4, 4; base frame, m): the arm's own DLS IK from the present joints, then
        :meth:`servo_jp`."""
        from telesurg.kinematics import SLAVE_READY_Q, DampedLeastSquaresIK

        if self._ik is None:
            self._ik = DampedLeastSquaresIK(self.robot, rest_q=SLAVE_READY_Q)
        p = np.asarray(pose, dtype=np.float64)
        if p.shape != (4, 4):
            raise ConfigError(f"pose must be a (4, 4) transform, found shape {p.shape}")
        res = self._ik.solve(p[:3, 3], p[:3, :3], self._q)
        self.servo_jp(res.q)

    def _sense(self, w: tuple[float, ...]) -> None:
        """The Nano25: one count of Gaussian noise, quantisation to the resolution, the range."""
        if self._i_noise >= self._noise.shape[0]:
            self._noise = self._rng.standard_normal((_NOISE_BLOCK, 6)) * self._res  # type: ignore[union-attr]
            self._i_noise = 0
        v = (np.asarray(w) + self._noise[self._i_noise]) / self._res
        self._i_noise += 1
        np.clip(np.round(v) * self._res, _NEG_RANGE, _POS_RANGE, out=self._wrench)


_POS_RANGE = np.array(NANO25_RANGE)
_NEG_RANGE = -_POS_RANGE


# ================================================================================ master
class SimulatedMaster:
    """The simulated operator's hand on the PHANToM's stylus.

    Parameters
    ----------
    mapping : MasterSlaveMapping, default MasterSlaveMapping()
        The master reference and the port's axes.
    dt_s : float, default 1e-3
        Servo period, s.

    Notes
    -----
    Hand and stylus are one mass on the impedance of the
    :class:`~telesurg.teleop.Teleoperator`; the rendered force adds to its
    dynamics, integrated semi-implicitly (damping implicit) each
    :meth:`servo_cf`.  The hand's state is the operator model's (mm of master
    motion from the reference, port axes); the stylus pose is the reference
    plus that displacement, turned by the operator's roll.
    """

    def __init__(self, *, mapping: MasterSlaveMapping | None = None, dt_s: float = 1e-3) -> None:
        from telesurg.teleop import _chain

        self.mapping = mapping_or_default(mapping)
        self.dt_s = positive(type(self).__name__, "dt_s", dt_s)
        m = self.mapping
        self._m2p_rows = [[float(v) for v in row] for row in m.master2port]
        self._geo = _chain.geometry(m)
        self.home_rotation = _chain.home_rotation()
        self._state_kernel = _chain.stylus_state
        self._pose = np.eye(4)
        self._twist = np.zeros(6)
        self._op: Teleoperator | None = None
        self._state_kernel(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self._geo, self._pose, self._twist)  # compile

    def reset(self, operator: Teleoperator, hand_mm: ArrayLike) -> None:
        """Start a trial: ``operator`` (already reset) holds the stylus at ``hand_mm`` (3,), the hand's
        displacement from the master reference (mm of master motion, port axes)."""
        from telesurg.teleop._operator import Teleoperator

        if not isinstance(operator, Teleoperator):
            raise ConfigError(f"operator must be a Teleoperator, found {type(operator).__name__}")
        h = np.array(hand_mm, dtype=np.float64)
        if h.shape != (3,) or not np.all(np.isfinite(h)):
            raise ConfigError(f"hand_mm must be 3 finite numbers, found {hand_mm!r}")
        self._op = operator
        op = operator
        k_lat, k_ax = op.hand_stiffness_N_per_mm
        b_lat, b_ax = op.hand_damping_N_s_per_mm
        cgain = 1000.0 * self.dt_s / op.mass_kg
        self._imp = (k_lat, k_ax, b_ax, cgain, 1.0 + cgain * b_lat, 1.0 + cgain * b_ax)
        self._hx, self._hy, self._hz = (float(v) for v in h)
        self._vx = self._vy = self._vz = 0.0
        self._roll = self._roll_rate = 0.0
        self._t = -self.dt_s
        self._seen: tuple[float, ...] = (0.0, 0.0, math.nan, math.nan, math.inf, math.inf)
        self._observed = False
        self._felt = (0.0, 0.0, 0.0)
        self._step = op.step_unchecked
        self._update()

    @property
    def operator(self) -> Teleoperator:
        """The operator of this trial."""
        if self._op is None:
            raise ConfigError("SimulatedMaster: call reset(operator, hand_mm) first")
        return self._op

    @property
    def done(self) -> bool:
        """The operator has finished the task."""
        return self._op is not None and self._op.done

    @property
    def hand_mm(self) -> tuple[float, float, float]:
        """The hand's displacement from the master reference, mm in port axes."""
        return (self._hx, self._hy, self._hz)

    @property
    def felt_force_N(self) -> tuple[float, float, float]:
        """The force last rendered on the hand, N in port axes."""
        return self._felt

    def _update(self) -> None:
        self._state_kernel(self._hx, self._hy, self._hz, self._vx, self._vy, self._vz, self._roll, self._roll_rate,
                           self._geo, self._pose, self._twist)

    def observe(self, t_s: float, tip_x_mm: float, tip_y_mm: float, entry_x_mm: float, entry_y_mm: float,
                contact_time_s: float, breakthrough_time_s: float) -> None:
        """What the operator sees this tick (see :class:`SeesTheSite`); ``t_s`` is the operator's clock."""
        self._t = t_s
        self._seen = (tip_x_mm, tip_y_mm, entry_x_mm, entry_y_mm, contact_time_s, breakthrough_time_s)
        self._observed = True

    def measured_cp(self) -> NDArray[np.float64]:
        """Stylus pose in the PHANToM's base frame, (4, 4), mm."""
        return self._pose

    def measured_cv(self) -> NDArray[np.float64]:
        """Stylus twist in the base frame, (6,): mm/s and rad/s."""
        return self._twist

    def servo_cf(self, force_N: NDArray[np.float64]) -> None:
        """The hand feels ``force_N`` (3,; base frame) for one period: the operator steps, the hand moves.

        Unchecked (the 1 kHz path).  Without an :meth:`observe` since the last call the operator's clock
        advances by one period and the view is unchanged.
        """
        op = self._op
        if op is None:
            raise ConfigError("SimulatedMaster: call reset(operator, hand_mm) first")
        if not self._observed:
            self._t += self.dt_s
        self._observed = False
        w0, w1, w2 = force_N.tolist()
        m = self._m2p_rows
        fx = m[0][0] * w0 + m[0][1] * w1 + m[0][2] * w2
        fy = m[1][0] * w0 + m[1][1] * w1 + m[1][2] * w2
        fz = m[2][0] * w0 + m[2][1] * w1 + m[2][2] * w2
        self._felt = (fx, fy, fz)
        tip_x, tip_y, ex, ey, tc, tt = self._seen
        hx, hy, hz = self._hx, self._hy, self._hz
        xr, yr, zr, vzr, self._roll, self._roll_rate = self._step(self._t, fx, fy, fz, tip_x, tip_y, ex, ey, tc, tt,
                                                                  hz)
        k_lat, k_ax, b_ax, cgain, den_lat, den_ax = self._imp
        dt = self.dt_s
        self._vx = vx = (self._vx + cgain * (k_lat * (xr - hx) + fx)) / den_lat
        self._vy = vy = (self._vy + cgain * (k_lat * (yr - hy) + fy)) / den_lat
        self._vz = vz = (self._vz + cgain * (k_ax * (zr - hz) + b_ax * vzr + fz)) / den_ax
        self._hx = hx + dt * vx
        self._hy = hy + dt * vy
        self._hz = hz + dt * vz
        self._update()


class ReplayMaster:
    """A recorded demonstration replayed as the hand's trajectory at the master.

    Parameters
    ----------
    demo : Demonstration
        Its tool-tip positions (port frame, mm) are the trocar's path; the
        hand follows them scaled back by the motion scale (interpolated at the
        servo period), the stylus at its home orientation.
    mapping : MasterSlaveMapping, optional
    dt_s : float, default 1e-3

    Notes
    -----
    Kinematic: the rendered force is recorded (:attr:`felt_force_N`), it does
    not move the hand.  Each :meth:`servo_cf` advances one period.
    """

    def __init__(self, demo: Demonstration, *, mapping: MasterSlaveMapping | None = None,
                 dt_s: float = 1e-3) -> None:
        from telesurg.data import Demonstration
        from telesurg.teleop import _chain

        if not isinstance(demo, Demonstration):
            raise ConfigError(f"demo must be a Demonstration, found {type(demo).__name__}")
        self.demo = demo
        self.mapping = mapping_or_default(mapping)
        self.dt_s = positive(type(self).__name__, "dt_s", dt_s)
        m = self.mapping
        t = np.asarray(demo.t_s, dtype=np.float64)
        grid = t[0] + self.dt_s * np.arange(int(math.floor((t[-1] - t[0]) / self.dt_s)) + 1)
        tip = np.stack([np.interp(grid, t, demo.position_mm[:, i]) for i in range(3)], axis=1)
        # tip = ms m2p (p - p_ref) + ref_tip (mm)  =>  p = p_ref + m2p^T (tip - ref_tip) / ms
        ref_mm = 1e3 * m.reference_tip_in_port_m
        p = 1e3 * m.master_reference_m + ((tip - ref_mm) / m.motion_scale) @ m.master2port
        self._p = np.ascontiguousarray(p)
        v = np.gradient(p, self.dt_s, axis=0) if len(p) > 1 else np.zeros_like(p)
        self._v = np.ascontiguousarray(v)
        self._pose = np.eye(4)
        self._pose[:3, :3] = _chain.home_rotation()
        self._twist = np.zeros(6)
        self.reset()

    @classmethod
    def from_csv(cls, path: str, demo: str | int | None = None, *, mapping: MasterSlaveMapping | None = None,
                 dt_s: float = 1e-3) -> ReplayMaster:
        """Replay demonstration ``demo`` (its id; default the first) of a demonstration CSV
        (:func:`telesurg.data.read_csv`)."""
        from telesurg.data import read_csv

        demos = read_csv(path)
        if demo is None:
            chosen = demos[0]
        else:
            found = [d for d in demos if str(d.demo_id) == str(demo)]
            if not found:
                raise ConfigError(f"{path}: no demonstration {demo!r}; found {[d.demo_id for d in demos]}")
            chosen = found[0]
        return cls(chosen, mapping=mapping, dt_s=dt_s)

    def reset(self) -> None:
        """Back to the first sample."""
        self._k = 0
        self.felt_force_N = (0.0, 0.0, 0.0)
        self._set(0)

    def _set(self, k: int) -> None:
        self._pose[:3, 3] = self._p[k]
        self._twist[:3] = self._v[k]

    @property
    def n_samples(self) -> int:
        """Servo periods in the replay."""
        return int(self._p.shape[0])

    @property
    def done(self) -> bool:
        """The replay has reached its last sample."""
        return self._k >= self._p.shape[0] - 1

    def measured_cp(self) -> NDArray[np.float64]:
        """Stylus pose in the PHANToM's base frame, (4, 4), mm."""
        return self._pose

    def measured_cv(self) -> NDArray[np.float64]:
        """Stylus twist, (6,): mm/s and rad/s (no rotation)."""
        return self._twist

    def servo_cf(self, force_N: NDArray[np.float64]) -> None:
        """Record the rendered force (port axes) and advance one period."""
        w = np.asarray(force_N, dtype=np.float64).reshape(3)
        self.felt_force_N = tuple(float(v) for v in self.mapping.master2port @ w)  # type: ignore[assignment]
        if self._k < self._p.shape[0] - 1:
            self._k += 1
            self._set(self._k)
