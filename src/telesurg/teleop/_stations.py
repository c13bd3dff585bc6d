"""The master and slave stations: one ``tick`` each, the same code in the simulated study and live.

A station's tick takes what arrived from the other end this tick (the wire's
:class:`~telesurg.link.State` at the master, :class:`~telesurg.link.Command`
at the slave, or ``None`` when nothing arrived) and returns what to send.
Nothing else crosses between them: in the study the in-process channel of
:class:`~telesurg.teleop.ClosedLoop` joins the two with fixed delays, live the
link joins them across processes with exactly these messages.

Master tick (section 2.5, 2.6)::

    STATE (or None) ──► force predictor (optional) ──► contact / breakthrough seen
    ──► device.measured_cp (and _cv) ──► master motion ──► HapticRenderer.pack_input
    ──► render (NA / HA / PEDA, passivity guard) ──► device.servo_cf ──► device.measured_cp
    ──► PHANToM joints, mapping ──► COMMAND

Slave tick (section 2.5, eqs. 9-12)::

    COMMAND (or None) ──► position predictor (optional) ──► IK targets: tool pose
    and the null-space wrist target, both from the command ──► DLS IK
    ──► device.servo_jp ──► measured_cp, measured_cf ──► STATE

What each end derives from the message
--------------------------------------
* The slave's null-space target (the paper's wrist joint mapping: slave
  ``theta5..7`` = master ``theta3..5``) comes from the command alone: the
  command's pose mapped back to the stylus pose (the inverse of section
  2.5's mapping), the PHANToM's closed-form joints of it for pitch and yaw,
  and the command's ``roll_rad`` (the master's wrist roll joint) for roll.
* The master's visual and haptic context comes from the received state:
  skin contact is the first state whose axial force exceeds
  ``contact_force_N`` (0 N: the tissue's own definition of contact), the
  entry point is that state's tip ``(x_mm, y_mm)``, the tool is in the
  tissue while ``depth_mm > 0`` after contact, and the breakthrough is the
  first state with the ``Status.IN_CAVITY`` bit.  Events are dated
  ``feedback_latency_s`` before the tick that receives them (when the slave
  sensed them).
* Breakthrough cannot be derived from the wrench (the fascia's pop and the
  peritoneum's look alike at the master, which is why the operator model
  waits for the video), so the slave reports what its endoscope shows.

Predictors (optional) follow :class:`telesurg.predict.Predictor`: every tick
the station steps them with the received value (or ``None``) and renders
what they return, which is the received value whenever they accept it.  The
force predictor gets the master's own depth (its commanded tip ``z`` below
the contact) as ``aux``; the position predictor the slave's
``[z_contact_mm, fz_N]`` (its own sensed force).  Without a predictor a
missing message holds the last one.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from telesurg._validation import non_negative, positive
from telesurg.errors import ConfigError
from telesurg.link import Button, Command, SafetyState, State, Status
from telesurg.teleop._devices import MasterDevice, SeesTheSite, SlaveDevice, mapping_or_default

if TYPE_CHECKING:  # heavy imports (numba, pinocchio) are deferred to construction
    from telesurg.haptics import HapticRenderer, OutputViews
    from telesurg.kinematics import DampedLeastSquaresIK, MasterSlaveMapping

__all__ = ["MasterStation", "SlaveStation"]

_new = tuple.__new__
_INF = math.inf
_NAN = math.nan
_ENABLE = int(Button.ENABLE)
_REARM = int(Button.REARM)
_CLUTCH = int(Button.CLUTCH)
_SENSOR_OK = int(Status.SENSOR_OK)
_PREDICTED = int(Status.COMMAND_PREDICTED)
_IN_CAVITY = int(Status.IN_CAVITY)
_FRESH, _PREDICTING, _FAULT = int(SafetyState.FRESH), int(SafetyState.PREDICTING), int(SafetyState.FAULT)


def _predict3(pred: Any, t_s: float, fresh: bool, buf: NDArray[np.float64], a: float, b: float, c: float,
              aux: NDArray[np.float64]) -> list[float]:
    """Step a predictor with the received ``(a, b, c)`` (through ``buf``), or None when nothing fresh arrived."""
    if fresh:
        buf[0] = a
        buf[1] = b
        buf[2] = c
        return pred.step(t_s, buf, aux).tolist()  # type: ignore[no-any-return]
    return pred.step(t_s, None, aux).tolist()  # type: ignore[no-any-return]


def _check_predictor(name: str, p: Any) -> Any:
    if p is not None and not (callable(getattr(p, "reset", None)) and callable(getattr(p, "step", None))):
        raise ConfigError(f"{name} must follow telesurg.predict.Predictor (reset, step), found {type(p).__name__}")
    return p


# ================================================================================ master
class MasterStation:
    """The master end: render the slave's state on the operator's hand, send the mapped pose.

    Parameters
    ----------
    device : MasterDevice
        Its velocity is ``measured_cv`` if it has one, else the difference of
        its poses over ``dt_s``; one with ``observe``
        (:class:`~telesurg.teleop.SeesTheSite`) is shown the site each tick.
    renderer : HapticRenderer
        Reset by :meth:`reset`.
    mapping : MasterSlaveMapping, default MasterSlaveMapping()
        Section 2.5's mapping; the slave must use the same.
    force_predictor : Predictor, optional
        Fills the slave's force ``[fx, fy, fz]`` when a ``STATE`` is missing
        or rejected (e.g. :class:`telesurg.predict.PEDForcePredictor`).
    feedback_latency_s : float, default 0
        How long before its arrival a state was sensed (the in-process
        channel's delay; live, the link's one-way delay estimate): contact and
        breakthrough are dated that much earlier.
    contact_force_N : float, default 0
        Axial force above which a state shows skin contact.
    dt_s : float, default 1e-3
        Tick, s (for the velocity of a device without ``measured_cv``).
    fade_after_s : float, optional
        Link-loss fade (the live runtime): once no ``STATE`` has arrived for
        longer than this, the force on the hand fades linearly to zero over
        ``fade_s``, and back in at the same rate when states return, so the
        hand never feels a step from the link.  None (the simulated study): no fade.
    fade_s : float, default 0.015
        Duration of a full fade (out or in).

    Attributes
    ----------
    reachable : bool
        After a tick: the stylus was within the PHANToM's reach.
    force_predicted : bool
        After a tick: the rendered force is not the received one.
    estop_received : bool
        The peer has sent an ESTOP (latched until :meth:`reset`).
    feedback_gain : float
        After a tick: the link fade's gain on the force (1 without a fade).
    feedback_N : tuple of float
        After a tick: the slave force the renderer was given (received, or the predictor's), N.
    """

    def __init__(self, device: MasterDevice, renderer: HapticRenderer, *, mapping: MasterSlaveMapping | None = None,
                 force_predictor: Any = None, feedback_latency_s: float = 0.0, contact_force_N: float = 0.0,
                 dt_s: float = 1e-3, fade_after_s: float | None = None, fade_s: float = 0.015) -> None:
        from telesurg.haptics import MOTION_SIZE, HapticRenderer
        from telesurg.kinematics import PHANTOM_L1_M, PHANTOM_L2_M, master_q_from_stylus_pose_into
        from telesurg.teleop import _chain

        if not isinstance(device, MasterDevice):
            raise ConfigError(f"device must be a MasterDevice (measured_cp, servo_cf), found {type(device).__name__}")
        if not isinstance(renderer, HapticRenderer):
            raise ConfigError(f"renderer must be a HapticRenderer, found {type(renderer).__name__}")
        self.device = device
        self.renderer = renderer
        self.mapping = mapping_or_default(mapping)
        self.force_predictor = _check_predictor("force_predictor", force_predictor)
        self.feedback_latency_s = non_negative("MasterStation", "feedback_latency_s", feedback_latency_s)
        self.contact_force_N = non_negative("MasterStation", "contact_force_N", contact_force_N)
        self.dt_s = positive("MasterStation", "dt_s", dt_s)
        if fade_after_s is not None:
            fade_after_s = non_negative("MasterStation", "fade_after_s", fade_after_s)
        self.fade_after_s = fade_after_s
        fade = non_negative("MasterStation", "fade_s", fade_s)
        if fade == 0.0:
            raise ConfigError("MasterStation: fade_s must be > 0 (a zero-length fade is a force step)")
        self.fade_s = fade
        self._geo = _chain.geometry(self.mapping)
        self._differentiate = not callable(getattr(type(device), "measured_cv", None))
        self._no_twist = np.zeros(6)
        self._sees = isinstance(device, SeesTheSite)
        self._has_done = hasattr(type(device), "done")
        self._inp = renderer.input_buffer()
        self._out = renderer.output_buffer()
        self._rendered = renderer.output_views(self._out)
        self._motion = np.zeros(MOTION_SIZE)
        self._force = np.zeros(3)
        self._cmd = np.zeros(14)
        self._fbuf = np.zeros(3)
        self._aux = np.zeros(1)
        self._command_kernel = _chain.command_from_stylus
        self._master_ik = master_q_from_stylus_pose_into
        self._links = (PHANTOM_L1_M, PHANTOM_L2_M)
        self._cmd_q = self._cmd[8:14]  # the master joints, which the command's roll is read from
        self._motion_kernel = _chain.master_motion
        self._pack = renderer.pack_input
        self._to_device = _chain.device_from_port
        for differentiate in (False, True):  # compile
            self._motion_kernel(np.eye(4), np.zeros(6), differentiate, self.dt_s, self._geo, self._motion)
        self._to_device(self._rendered.force_N, self._geo, self._force)
        self._master_ik(np.eye(4), 1e-3, PHANTOM_L1_M, PHANTOM_L2_M, self._cmd_q)
        self._command_kernel(np.eye(4), self._geo, self._cmd)
        self._clear()

    def _clear(self) -> None:
        self._last: State = _new(State, (0.0,) * 10 + (0, 0))
        self._t_contact = _INF
        self._t_through = _INF
        self._ex = self._ey = _NAN
        self._z_contact = _NAN
        self._cmd_z = _NAN
        self.reachable = True
        self.force_predicted = False
        self.estop_received = False
        self.feedback_gain = 1.0
        self.feedback_N = (0.0, 0.0, 0.0)
        self._t_fresh = _NAN

    def reset(self, t0_s: float = 0.0) -> Command:
        """Start a trial (or a session) at ``t0_s``: nothing seen yet; returns the command of the device's pose now."""
        self._clear()
        self.renderer.reset()
        self._out[:] = 0.0
        # The device's pose now (a device at rest: zero velocity), so that a differentiated velocity starts at 0.
        self._motion_kernel(self.device.measured_cp(), self._no_twist, False, self.dt_s, self._geo, self._motion)
        self._pack(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self._motion, self._inp)
        if self.force_predictor is not None:
            self.force_predictor.reset(np.zeros(3), float(t0_s))
        return self._command()

    # ------------------------------------------------------------------ what was seen
    @property
    def contact_time_s(self) -> float | None:
        """When the skin contact was sensed at the slave (None before)."""
        return None if self._t_contact == _INF else self._t_contact

    @property
    def breakthrough_time_s(self) -> float | None:
        """When the trocar went through (None before)."""
        return None if self._t_through == _INF else self._t_through

    @property
    def entry_mm(self) -> tuple[float, float] | None:
        """Skin entry point (port frame, mm) as the master saw it (None before contact)."""
        return None if self._ex != self._ex else (self._ex, self._ey)

    @property
    def rendered(self) -> OutputViews:
        """The renderer's output of the last tick (views of a buffer the next tick overwrites)."""
        return self._rendered

    @property
    def device_force_N(self) -> NDArray[np.float64]:
        """The force sent to the device by the last tick (device frame, N, after the link fade); a buffer."""
        return self._force

    @property
    def done(self) -> bool:
        """The device says the task is over (a simulated operator or a replay); False otherwise."""
        return bool(self.device.done) if self._has_done else False  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ the tick
    def tick(self, t_s: float, received: State | None, *, estop: bool = False) -> Command:
        """One master tick: the state that arrived (or None) in, the command to send out (see the module notes).

        Unchecked (the 1 kHz path): ``received`` is a decoded, validated ``State``.
        """
        if estop:
            self.estop_received = True
        if received is None:
            st = self._last
            fresh = False
        else:
            st = self._last = received
            fresh = True
            self._t_fresh = t_s
        fx, fy, fz, tx, ty, tz, x, y, d, _, _, status = st
        pred = self.force_predictor
        if pred is not None:
            aux = self._aux
            aux[0] = self._cmd_z - self._z_contact  # the master's own depth (NaN before contact: unchanged)
            fx, fy, fz = _predict3(pred, t_s, fresh, self._fbuf, fx, fy, fz, aux)
            self.force_predicted = not pred.accepted
        else:
            self.force_predicted = not fresh
        self.feedback_N = (fx, fy, fz)
        if fresh:
            if self._t_contact == _INF and fz > self.contact_force_N:
                self._t_contact = t_s - self.feedback_latency_s
                self._ex = x
                self._ey = y
                self._z_contact = d
            if self._t_through == _INF and status & _IN_CAVITY:
                self._t_through = t_s - self.feedback_latency_s
        ex = self._ex
        ey = self._ey
        dev = self.device
        geo = self._geo
        inp = self._inp
        diff = self._differentiate
        twist = self._no_twist if diff else dev.measured_cv()  # type: ignore[attr-defined]
        motion = self._motion
        self._motion_kernel(dev.measured_cp(), twist, diff, self.dt_s, geo, motion)
        if ex == ex:
            self._pack(fx, fy, fz, tx, ty, tz, d, x - ex, y - ey, 1.0 if d > 0.0 else 0.0, motion, inp)
        else:
            self._pack(fx, fy, fz, tx, ty, tz, d, 0.0, 0.0, 0.0, motion, inp)
        self.renderer.render_into(inp, self._out)
        self._to_device(self._rendered.force_N, geo, self._force)
        if self.fade_after_s is not None:
            self._fade(t_s)
        if self._sees:
            dev.observe(t_s, x, y, ex, ey, self._t_contact, self._t_through)  # type: ignore[attr-defined]
        dev.servo_cf(self._force)
        return self._command()

    def _fade(self, t_s: float) -> None:
        """The link-loss fade: move the gain toward 0 (states missing too long) or 1 at ``dt / fade_s`` a tick."""
        t_fresh = self._t_fresh
        lost = not t_fresh == t_fresh or t_s - t_fresh > self.fade_after_s  # type: ignore[operator]
        g = self.feedback_gain
        step = self.dt_s / self.fade_s
        g = g - step if lost else min(1.0, g + step)
        if g < 0.5 * step:  # snap the rounding residue of the last step to an exact zero
            g = 0.0
        self.feedback_gain = g
        if g < 1.0:
            self._force *= g

    def _command(self) -> Command:
        c = self._cmd
        pose = self.device.measured_cp()
        l1, l2 = self._links
        self.reachable = self._master_ik(pose, 1e-3, l1, l2, self._cmd_q) == 0
        self._command_kernel(pose, self._geo, c)
        x, y, z, qw, qx, qy, qz, roll = c[:8].tolist()
        self._cmd_z = z
        return _new(Command, (x, y, z, qw, qx, qy, qz, roll, _ENABLE))


# ================================================================================ slave
class SlaveStation:
    """The slave end: follow the received command with the DLS IK, send the sensed state.

    Parameters
    ----------
    device : SlaveDevice
        The arm and its sensor; one with ``in_cavity`` (a simulated tissue)
        sets ``Status.IN_CAVITY`` once the tip is through.
    ik : DampedLeastSquaresIK
        The slave's IK (eqs. 9-12), warm-started each tick; its ``rest_q`` is
        the null-space target of the joints the wrist mapping leaves free
        (weights: :func:`telesurg.kinematics.mapping_secondary_weights`).
    mapping : MasterSlaveMapping, default MasterSlaveMapping()
        The master's mapping.
    position_predictor : Predictor, optional
        Fills the commanded tip position ``[x, y, z]`` when a ``COMMAND`` is
        missing or rejected (e.g. :class:`telesurg.predict.PEDPositionPredictor`).
    contact_force_N : float, default 0
        Axial force above which the slave takes the tip to be on the skin (the
        ``z_contact`` of the position predictor's ``aux``).
    start_ik : DampedLeastSquaresIK, optional
        Solver of :meth:`start_q` (more iterations); default ``ik``.
    supervisor : Supervisor, optional
        The live runtime's safety ladder: each tick it is given the accepted
        command (or nothing) with the measured tip and force, the arm servos
        to the target it allows and ``safety_state`` is its state.  Without
        one (the study) an ESTOP latches a hold and the state is FRESH,
        PREDICTING or FAULT.

    Attributes
    ----------
    ik_converged : bool
        After a tick: the IK reached its tolerances.
    command_predicted : bool
        After a tick: the followed position is not the received one.
    followed_mm : tuple of float
        After a tick: the tip position the arm was servoed to (port frame, mm): the
        command, the prediction, or the supervisor's hold or retract target.
    """

    def __init__(self, device: SlaveDevice, ik: DampedLeastSquaresIK, *, mapping: MasterSlaveMapping | None = None,
                 position_predictor: Any = None, contact_force_N: float = 0.0,
                 start_ik: DampedLeastSquaresIK | None = None, supervisor: Any = None) -> None:
        from telesurg.kinematics import (
            PHANTOM_L1_M,
            PHANTOM_L2_M,
            DampedLeastSquaresIK,
            master_q_from_stylus_pose_into,
        )
        from telesurg.teleop import _chain

        if not isinstance(device, SlaveDevice):
            raise ConfigError(f"device must be a SlaveDevice (measured_js, measured_cp, measured_cf, servo_jp, "
                              f"servo_cp), found {type(device).__name__}")
        for name, solver in (("ik", ik), ("start_ik", ik if start_ik is None else start_ik)):
            if not isinstance(solver, DampedLeastSquaresIK):
                raise ConfigError(f"{name} must be a DampedLeastSquaresIK, found {type(solver).__name__}")
        self.device = device
        self.ik = ik
        self.start_ik = ik if start_ik is None else start_ik
        self.mapping = mapping_or_default(mapping)
        self.position_predictor = _check_predictor("position_predictor", position_predictor)
        self.contact_force_N = non_negative("SlaveStation", "contact_force_N", contact_force_N)
        from telesurg.teleop._supervisor import Supervisor

        if supervisor is not None and not isinstance(supervisor, Supervisor):
            raise ConfigError(f"supervisor must be a Supervisor, found {type(supervisor).__name__}")
        self.supervisor = supervisor
        self._sbuf = np.zeros(3)
        self._tip_mm = np.zeros(3)
        self._force_N = np.zeros(3)
        self._safety = _FRESH
        self._geo = _chain.geometry(self.mapping)
        self._cavity = hasattr(type(device), "in_cavity")
        self._target = _chain.slave_target
        self._tip_kernel = _chain.tip_in_port
        self._solve = ik.solve_unchecked
        # One buffer for the target kernel's outputs; the IK takes views of it.
        self._tbuf = np.zeros(_chain.N_TARGET)
        self._tgt_p = self._tbuf[_chain.T_POSITION : _chain.T_POSITION + 3]
        self._tgt_r = self._tbuf[_chain.T_ROTATION : _chain.T_ROTATION + 9].reshape(3, 3)
        self._q_sec = self._tbuf[_chain.T_SECONDARY : _chain.T_SECONDARY + 8]
        self._master_pose = self._tbuf[_chain.T_MASTER_POSE : _chain.T_MASTER_POSE + 12].reshape(3, 4)
        self._q_master = self._tbuf[_chain.T_MASTER_Q : _chain.T_MASTER_Q + 6]
        self._master_ik = master_q_from_stylus_pose_into
        self._links = (PHANTOM_L1_M, PHANTOM_L2_M)
        if ik.rest_q.shape != (8,):
            raise ConfigError(f"ik must solve for the 8-DOF slave, found {ik.rest_q.shape[0]} joints")
        self._q_sec[:] = ik.rest_q
        self._tip = np.zeros(4)
        self._pbuf = np.zeros(3)
        self._aux = np.zeros(2)
        self._q = np.array(ik.rest_q, dtype=np.float64)
        self._targets(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)  # compile
        self._tip_kernel(np.eye(4), self._geo, self._tip)
        self._last: Command = _new(Command, (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0))
        self._z_contact = _NAN
        self._fz = 0.0
        self._fault = False
        self.ik_converged = True
        self.command_predicted = False
        self.followed_mm = (0.0, 0.0, 0.0)

    def _targets(self, x: float, y: float, z: float, qw: float, qx: float, qy: float, qz: float, roll: float) -> bool:
        """The IK's targets of a command into the buffer (module notes); False if out of the PHANToM's reach."""
        self._target(x, y, z, qw, qx, qy, qz, self._geo, self._tbuf)
        l1, l2 = self._links
        qm = self._q_master
        ok = self._master_ik(self._master_pose, 1.0, l1, l2, qm) == 0
        qs = self._q_sec
        qs[5] = qm[3]
        qs[6] = qm[4]
        qs[7] = roll
        return ok

    def targets(self, command: Command) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The IK's targets for ``command``: tool position (3,) and rotation (3, 3) in the slave base, and
        the null-space joint target (n,) (checked helper; copies)."""
        c = np.array(command[:8], dtype=np.float64)
        if c.shape != (8,) or not np.all(np.isfinite(c)):
            raise ConfigError(f"command must carry 8 finite floats, found {command!r}")
        self._targets(*c.tolist())
        return self._tgt_p.copy(), self._tgt_r.copy(), self._q_sec.copy()

    def start_q(self, command: Command, iterations: int = 20) -> NDArray[np.float64]:
        """Joints that put the tool on ``command``, solved from the IK's rest pose (the arm's engage pose)."""
        p, r, q_sec = self.targets(command)
        q = np.array(self.ik.rest_q, dtype=np.float64)
        for _ in range(iterations):
            res = self.start_ik.solve_unchecked(p, r, q, q_sec)
            q = res.q
            if res.converged:
                break
        return q

    def reset(self, command: Command, t0_s: float = 0.0) -> State:
        """Start following from ``command`` (the arm already at the device's joints); returns the state now."""
        self._last = command
        self._q = np.array(self.device.measured_js(), dtype=np.float64)
        self._z_contact = _NAN
        self._fault = False
        self.ik_converged = True
        self.command_predicted = False
        if self.position_predictor is not None:
            self.position_predictor.reset(np.array(command[:3], dtype=np.float64), float(t0_s))
        self._fz = float(self.device.measured_cf()[2])
        state = self._state(command[0], command[1], command[2], False)
        if self.supervisor is not None:
            self.supervisor.reset(int(round(t0_s * 1e9)))
            self._safety = int(self.supervisor.state)
            state = state._replace(safety_state=self._safety)
        return state

    @property
    def last_command(self) -> Command:
        """The last command received (the orientation and buttons the arm follows)."""
        return self._last

    @property
    def done(self) -> bool:
        """The slave never ends a trial by itself."""
        return False

    def tick(self, t_s: float, received: Command | None, *, estop: bool = False) -> State:
        """One slave tick: the command that arrived (or None) in, the state to send out (see the module notes).

        An ESTOP latches a fault (the arm holds still) until :meth:`reset`;
        without ``Button.ENABLE`` or with ``Button.CLUTCH`` the arm holds.
        Unchecked (the 1 kHz path): ``received`` is a decoded, validated ``Command``.
        """
        if estop:
            self._fault = True
        if received is None:
            cmd = self._last
            fresh = False
        else:
            cmd = self._last = received
            fresh = True
        x, y, z, qw, qx, qy, qz, roll, buttons = cmd
        predicted = not fresh
        pred = self.position_predictor
        if pred is not None:
            aux = self._aux
            aux[0] = self._z_contact
            aux[1] = self._fz
            x, y, z = _predict3(pred, t_s, fresh, self._pbuf, x, y, z, aux)
            predicted = not pred.accepted
        self.command_predicted = predicted
        sup = self.supervisor
        if sup is not None:  # the safety ladder decides where the arm may go (teleop._supervisor)
            sb = self._sbuf
            sb[0] = x
            sb[1] = y
            sb[2] = z
            out = sup.step(int(round(t_s * 1e9)), None if predicted else sb,
                           rearm=fresh and bool(buttons & _REARM), estop=estop, tip_mm=self._tip_mm,
                           depth_mm=float(self._tip_mm[2]), force_N=self._force_N, joints_ok=True)
            target = out.target_mm
            if target is None:  # PREDICTING: the prediction, bounded by the supervisor
                target = sup.guard_prediction(sb)
            x, y, z = target.tolist()
            self._safety = int(out.state)
            buttons = _ENABLE  # the supervisor's target is servoed in every state (a hold is a target)
        if not self._fault and buttons & _ENABLE and not buttons & _CLUTCH:
            self._targets(x, y, z, qw, qx, qy, qz, roll)
            res = self._solve(self._tgt_p, self._tgt_r, self._q, self._q_sec)
            self._q = res.q
            self.ik_converged = res.converged
        self.device.servo_jp(self._q)
        self.followed_mm = (x, y, z)
        return self._state(x, y, z, predicted)

    def _state(self, x: float, y: float, z: float, predicted: bool) -> State:
        dev = self.device
        tip = self._tip
        self._tip_kernel(dev.measured_cp(), self._geo, tip)
        px, py, pz, _ = tip.tolist()
        fx, fy, fz, mx, my, mz = dev.measured_cf().tolist()
        self._fz = fz
        tm, fm = self._tip_mm, self._force_N
        tm[0] = px
        tm[1] = py
        tm[2] = pz
        fm[0] = fx
        fm[1] = fy
        fm[2] = fz
        if self._z_contact != self._z_contact and fz > self.contact_force_N:
            self._z_contact = pz
        dx = x - px
        dy = y - py
        dz = z - pz
        status = _SENSOR_OK
        if predicted:
            status |= _PREDICTED
        if self._cavity and dev.in_cavity:  # type: ignore[attr-defined]
            status |= _IN_CAVITY
        if self.supervisor is not None:
            safety = self._safety
        else:
            safety = _FAULT if self._fault else (_PREDICTING if predicted else _FRESH)
        return _new(State, (fx, fy, fz, mx, my, mz, px, py, pz, math.sqrt(dx * dx + dy * dy + dz * dz), safety,
                            status))
