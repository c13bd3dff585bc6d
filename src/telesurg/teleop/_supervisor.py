"""The slave's safety supervisor: a latched state machine between the link and the arm.

Every slave tick (1 kHz) calls :meth:`Supervisor.step` with what happened (the
tool-tip command that arrived, or ``None``; the master's ESTOP and REARM bits;
the arm's measured tip, depth, force and joint status) and gets back what the
arm may do this tick (:class:`SupervisorOutput`).  The states are the wire's
:class:`telesurg.link.SafetyState`.  It implements the degradation ladder
(fresh → predicted → hold → safe stop) with dVRK-style latched faults,
independently of the link's checks (an authenticated command may still be
wrong: Alemzadeh et al. 2016).

Frame and units
---------------
The tool tip in the port frame, mm: ``z`` is the trocar (insertion) axis,
positive into the patient, the skin at ``z = 0``.  The limits and the retract
stop use the *measured* ``depth_mm``; every *target* is a port-frame
position, so the depth wall is the plane ``z = depth_limit_mm`` (the paper's
45 mm maximum permissible depth, section 3.2).  Retraction moves along ``-z``.

States and transitions
----------------------
``gap`` is the time since the last *accepted* command (rejected commands are
missing).  Thresholds are compared on integer nanoseconds:

==============  ==============  ========================================  ================================
from            to              when                                      reason
==============  ==============  ========================================  ================================
IDLE            FRESH           first accepted command, within            ``"first command"``
                                ``rearm_tolerance_mm`` of the tip
FRESH           PREDICTING      no command, ``gap >= fresh_s``            ``"command stale"``
FRESH, PRED.    HOLD            no command, ``gap > hold_after_s``        ``"prediction horizon exceeded"``
FRESH … HOLD    RETRACT         no command, ``gap > retract_after_s``     ``"link lost"``
PRED., HOLD     FRESH           accepted command (HOLD: within            ``"fresh command"``
                                ``resume_tolerance_mm`` of the hold)
HOLD            FAULT           accepted command farther than             ``"command jump after hold"``
                                ``resume_tolerance_mm`` from the hold
RETRACT         FAULT           accepted command                          ``"link returned after retract"``
any but FAULT   FAULT           ESTOP from either side                    ``"estop"``
any but FAULT   FAULT           ``joints_ok`` false                       ``"joint limit"``
any but FAULT   FAULT           ``|force_N| > force_limit_N``             ``"force limit"``
any but FAULT   FAULT           measured tip outside the workspace box    ``"workspace"``
any but FAULT   FAULT           ``depth_mm > depth_limit_mm +             ``"depth limit"``
                                depth_margin_mm``
FAULT           FAULT           the motion changes inside FAULT (below)   ``"estop"``, ``"joint limit"``,
                                                                          ``"force limit"``,
                                                                          ``"workspace"``, ``"depth limit"``
FAULT           FRESH           REARM rising edge, and safe (below)       ``"rearm"``
FRESH … HOLD    IDLE            ``bye`` (a BYE, or a clean local stop)    ``"bye"``
==============  ==============  ========================================  ================================

Nothing else changes the state: FAULT is left only by ``"rearm"``, RETRACT
only to FAULT.  ``Transition.detail`` carries the numbers (gap, force,
distance, …).  A tick may skip rungs (a 60 ms stall goes FRESH → HOLD); the
reason names the rung reached.  With the defaults on a 1 ms grid and the last
command at ``t``: FRESH through ``t + 1 ms`` (one lost packet is bridged),
PREDICTING from ``t + 2 ms`` through ``t + 50 ms``, HOLD from ``t + 51 ms``
through ``t + 500 ms``, RETRACT from ``t + 501 ms``.  Limits are checked in
every state, before anything else, NaN counting as a violation; of several
at once the reason is the first of estop, joint limit, force limit,
workspace, depth limit, and the detail lists them all.

What the arm does (``target_mm``)
---------------------------------
* FRESH: the last accepted command, wall-clamped, reached through a rate
  limiter of ``max_speed_mm_per_s`` from the previous target, so every entry
  into FRESH (engage, resume, re-arm, the end of a prediction) is continuous:
  the tolerances bound how far the command may be, the limiter how fast the
  arm gets there.  A tick with no command but ``gap < fresh_s`` repeats the
  last command.
* PREDICTING: ``None`` and ``use_prediction``; ``horizon_s`` is the gap.  The
  station must pass its prediction through :meth:`Supervisor.guard_prediction`
  (clamped to the wall and the box, rate-limited like a command); a tick
  whose prediction was not guarded makes the next origin the measured tip.
* HOLD: the last setpoint (guarded prediction or command; the measured tip
  if unknown), captured at entry.
* RETRACT: each tick, from the measured tip, ``retract_speed_mm_per_s · dt``
  along ``-z``, never past ``retract_to_depth_mm``; there the tip is captured
  and held.  Working from the tip, a tool held back by tissue is never
  pulled harder than one step ahead of where it is.
* IDLE (after :meth:`reset` or a BYE): the measured tip at entry, in the
  patient or not: IDLE never moves the arm.
* FAULT: *hold where the arm is* for estop, joint, force, workspace faults
  and a command jump after hold (dVRK powers off; holding is the safe choice
  for a trocar in tissue).  For the depth limit alone, *retract to the wall*
  (``depth_limit_mm``), then hold.  A fault entered from RETRACT *keeps
  retracting* to ``retract_to_depth_mm``: a link that flickers back must not
  leave the tool half-way with nobody in control (re-arming stops it).
  Inside FAULT, a new estop, joint, force or workspace violation stops any
  retraction for good, and a depth excursion while holding but not stopped
  starts a retraction to the wall (each a FAULT → FAULT transition).  The
  link ladder does not apply in FAULT.

Depth: a command beyond the wall is clamped to it and counted in
``clamped_commands``; only the *measured* depth faults, beyond
``depth_limit_mm + depth_margin_mm`` (tracking error at the wall must not
fault).  No commanded, guarded or retract target is deeper than the wall or
the measured tip.

Command validity: a command with a non-finite coordinate (``"non-finite"``),
outside the workspace box after the wall clamp (``"workspace"``), or whose
step from the previous accepted command implies a speed above
``max_speed_mm_per_s`` (``"speed"``; raw commands compared, so a surgeon
pushing past the wall is not rejected) is rejected, counted in
``rejected_commands`` and treated as missing.  The first command of a session
must lie within ``rearm_tolerance_mm`` of the measured tip (``"far from
tip"``).  A BYE ends the command stream (ignored in RETRACT and FAULT).  The
clutch needs nothing here: the master keeps sending the frozen target.

Re-arm (FAULT → FRESH): :mod:`telesurg.teleop._supervisor_faults`.

Cost: a few µs of plain-float arithmetic per step, no allocation beyond the
output tuple (the target is a read-only view of a buffer the next step
overwrites: copy it to keep it).
"""
from __future__ import annotations

import math
from collections import deque
from math import isfinite, sqrt
from typing import Any

import numpy as np

from telesurg.errors import ConfigError, SafetyError
from telesurg.link import SafetyState
from telesurg.teleop._supervisor_faults import LatchedFaults
from telesurg.teleop._supervisor_params import (
    _FOLLOW,
    _PREDICT,
    _STAY,
    _WITHDRAW,
    SupervisorOutput,
    SupervisorParams,
    Transition,
)

__all__ = ["Supervisor", "SupervisorOutput", "SupervisorParams", "Transition"]

_IDLE = SafetyState.IDLE
_FRESH = SafetyState.FRESH
_PREDICTING = SafetyState.PREDICTING
_HOLD = SafetyState.HOLD
_RETRACT = SafetyState.RETRACT
_FAULT = SafetyState.FAULT


#: Rejection reasons of commands (keys of ``rejected_commands``).
_REJECT_REASONS = ("non-finite", "workspace", "speed", "far from tip")
#: Limit reasons in priority order (FAULT reasons and re-arm refusals).
_LIMIT_REASONS = ("estop", "joint limit", "force limit", "workspace", "depth limit")
_REFUSAL_REASONS = (*_LIMIT_REASONS, "link not fresh", "command far from tip")
_PREDICTION_FIXES = ("non-finite", "clamped", "rate limited")
_INF = math.inf
_new_output = tuple.__new__  # SupervisorOutput without the NamedTuple's keyword handling (the 1 kHz path)


class Supervisor(LatchedFaults):
    """The slave's safety supervisor (see the module docstring for every rule).

    Parameters
    ----------
    params : SupervisorParams, default SupervisorParams()
    history : int, default 100_000
        Transitions kept in :attr:`transitions`; :attr:`transition_count` counts them all.

    Attributes
    ----------
    state : SafetyState
    rejected_commands, rearm_refusals : dict[str, int]
        Rejected commands and refused re-arm requests by reason.
    last_rearm_refusal : str
        Detail of the last refusal (``""`` if none).
    clamped_commands : int
        Accepted commands clamped to the depth wall.
    prediction_fixes : dict[str, int]
        Guarded predictions that were non-finite, clamped (wall or box) or rate limited.

    Examples
    --------
    >>> import numpy as np
    >>> sup = Supervisor()
    >>> sup.reset(0)
    >>> tip, f = np.array([0.0, 0.0, 10.0]), np.zeros(3)
    >>> out = sup.step(1_000_000, tip, rearm=False, estop=False, tip_mm=tip, depth_mm=10.0,
    ...                force_N=f, joints_ok=True)
    >>> out.state.name, out.transition.reason
    ('FRESH', 'first command')
    """

    # (The state the fault paths write is in LatchedFaults.__slots__: _x, _y, _z, _mode, _stopped,
    # _rearm_prev, _goal_mm, last_rearm_refusal.)
    __slots__ = (
        "params", "state", "ticks", "transition_count", "rejected_commands", "rearm_refusals",
        "clamped_commands", "prediction_fixes",
        "_fresh_ns", "_hold_ns", "_retract_ns", "_rearm_fresh_ns", "_rearm_gap_ns", "_wall", "_fault_depth",
        "_force2", "_vmax",
        "_vret", "_rearm2", "_lo", "_hi", "_box", "_buf", "_out", "_transitions", "_time_in_state",
        "_t_prev_ns", "_dt_s", "_known", "_ox", "_oy", "_oz",
        "_have_cmd", "_rx", "_ry", "_rz", "_cx", "_cy", "_cz", "_t_cmd_ns", "_streak_ns", "_streak_broken",
    )  # fmt: skip

    def __init__(self, params: SupervisorParams | None = None, *, history: int = 100_000) -> None:
        p = SupervisorParams() if params is None else params
        if not isinstance(p, SupervisorParams):
            raise ConfigError(f"params must be a SupervisorParams, found {type(p).__name__}")
        if isinstance(history, bool) or not isinstance(history, int) or history < 1:
            raise ConfigError(f"history must be an int >= 1, found {history!r}")
        self.params = p
        self._fresh_ns = int(round(p.fresh_s * 1e9))
        self._hold_ns = int(round(p.hold_after_s * 1e9))
        self._retract_ns = int(round(p.retract_after_s * 1e9))
        self._rearm_fresh_ns = int(round(p.rearm_fresh_s * 1e9))
        self._rearm_gap_ns = int(round(p.rearm_gap_s * 1e9))
        self._wall = p.depth_limit_mm
        self._fault_depth = p.depth_limit_mm + p.depth_margin_mm
        self._force2 = p.force_limit_N * p.force_limit_N
        self._vmax = p.max_speed_mm_per_s
        self._vret = p.retract_speed_mm_per_s
        self._rearm2 = p.rearm_tolerance_mm * p.rearm_tolerance_mm
        self._lo = p.workspace_min_mm
        self._hi = p.workspace_max_mm
        self._box = (*p.workspace_min_mm, *p.workspace_max_mm)
        self._buf = np.zeros(3)
        self._out = self._buf.view()
        self._out.flags.writeable = False
        self._transitions: deque[Transition] = deque(maxlen=history)
        self._clear()

    # -- state ---------------------------------------------------------------------------------

    def _clear(self) -> None:
        self.state: SafetyState = _IDLE
        self._mode = _STAY
        self._t_prev_ns: int | None = None
        self._dt_s = 0.0
        # The last setpoint (the hold pose in HOLD/IDLE/FAULT-hold); _known is False until the
        # first tick captures the tip, and after a PREDICTING tick whose prediction was not guarded.
        self._x = self._y = self._z = 0.0
        self._known = False
        self._ox = self._oy = self._oz = 0.0  # origin of this PREDICTING tick's guard
        self._goal_mm = 0.0  # depth a withdrawal stops at
        self._stopped = False  # FAULT: no more automatic motion until re-arm
        # The command stream: last accepted raw command (speed check), its wall-clamped value
        # (the FOLLOW goal), its time, and the start of the current fresh streak (broken by any
        # tick whose last command is fresh_s old or more: the ticks the ladder calls stale).
        self._have_cmd = False
        self._rx = self._ry = self._rz = 0.0
        self._cx = self._cy = self._cz = 0.0
        self._t_cmd_ns = 0
        self._streak_ns = 0
        self._streak_broken = False
        self._rearm_prev = True
        self._transitions.clear()
        self.transition_count = 0
        self.ticks = 0
        self.rejected_commands = dict.fromkeys(_REJECT_REASONS, 0)
        self.rearm_refusals = dict.fromkeys(_REFUSAL_REASONS, 0)
        self.last_rearm_refusal = ""
        self.clamped_commands = 0
        self.prediction_fixes = dict.fromkeys(_PREDICTION_FIXES, 0)
        self._time_in_state = [0.0] * len(SafetyState)

    def reset(self, t_ns: int) -> None:
        """Start a session at ``t_ns`` in IDLE (counters and transitions cleared); the first step's tip is held.

        Raises
        ------
        SafetyError
            In FAULT: a latched fault is left only through a re-arm (after a power cycle, make a new supervisor).
        """
        if self.state is _FAULT:
            raise SafetyError("reset() refused in FAULT: a latched fault is cleared only by a re-arm from the master")
        self._clear()
        self._t_prev_ns = int(t_ns)

    @property
    def transitions(self) -> list[Transition]:
        """The most recent transitions (up to ``history``), oldest first."""
        return list(self._transitions)

    def time_in_state_s(self) -> dict[str, float]:
        """Time spent in each state since :meth:`reset`, s (each interval to the state it began in)."""
        return {s.name: self._time_in_state[s] for s in SafetyState}

    def _go(self, t_ns: int, to: SafetyState, reason: str, detail: str = "") -> Transition:
        tr = Transition(t_ns * 1e-9, self.state, to, reason, detail)
        self._transitions.append(tr)
        self.transition_count += 1
        self.state = to
        return tr

    # -- the tick ------------------------------------------------------------------------------

    def step(self, t_ns: int, command: np.ndarray | None, *, rearm: bool, estop: bool, tip_mm: np.ndarray,
             depth_mm: float, force_N: np.ndarray, joints_ok: bool, bye: bool = False) -> SupervisorOutput:
        """Advance one tick.

        Parameters
        ----------
        t_ns : int
            Time of the tick, ns (never earlier than the previous tick).
        command : ndarray of shape (3,) or None
            Tool-tip command in the port frame, mm, that arrived this tick
            (authenticated and decoded by the link), or ``None``.
        rearm : bool
            The REARM button bit of ``command`` (ignored without a command).
        estop : bool
            ESTOP from either side (a master ESTOP packet or the slave's own).
        tip_mm : ndarray of shape (3,)
            Measured tool tip, port frame, mm.
        depth_mm : float
            Measured insertion depth, mm.
        force_N : ndarray of shape (3,)
            Measured force at the tool, N.
        joints_ok : bool
            All joints within their limits.
        bye : bool, default False
            The master said BYE (or the slave stops cleanly).

        Returns
        -------
        SupervisorOutput

        Raises
        ------
        SafetyError
            Before :meth:`reset`, or if time went backwards.
        """
        tp = self._t_prev_ns
        if tp is None or t_ns < tp:
            raise SafetyError(
                "call reset(t_ns) before step()" if tp is None else f"time went backwards: t_ns={t_ns} < previous {tp}"
            )
        dt = (t_ns - tp) * 1e-9
        self._t_prev_ns = t_ns
        self._dt_s = dt
        state = self.state
        self._time_in_state[state] += dt
        self.ticks += 1
        tx, ty, tz = tip_mm.tolist()
        if not self._known:
            self._x, self._y, self._z = tx, ty, tz
            self._known = True
        new, edge = self._take_command(t_ns, command, rearm, state, tx, ty, tz)
        stop_cause = self._stop_cause(estop, joints_ok, force_N, tx, ty, tz)
        too_deep = not depth_mm <= self._fault_depth
        tr = self._transition(t_ns, state, new, edge, bye, stop_cause, too_deep, tip_mm, depth_mm, force_N,
                              joints_ok)
        return self._setpoint(t_ns, dt, depth_mm, tx, ty, tz, tr)

    def _take_command(self, t_ns: int, command: np.ndarray | None, rearm: bool, state: SafetyState, tx: float,
                      ty: float, tz: float) -> tuple[bool, bool]:
        """Step 1 of a tick: is there a valid command?  Returns (accepted, re-arm edge)."""
        x0, y0, z0, x1, y1, z1 = self._box
        new = False
        have_cmd = self._have_cmd
        if command is not None:
            cx, cy, cz = command.tolist()
            why = None
            if not (isfinite(cx) and isfinite(cy) and isfinite(cz)):
                why = "non-finite"
            else:
                wall = self._wall
                gz = cz if cz <= wall else wall
                if not (x0 <= cx <= x1 and y0 <= cy <= y1 and z0 <= gz <= z1):
                    why = "workspace"
                elif have_cmd:
                    reach = self._vmax * (t_ns - self._t_cmd_ns) * 1e-9
                    dx, dy, dz = cx - self._rx, cy - self._ry, cz - self._rz
                    if dx * dx + dy * dy + dz * dz > reach * reach:
                        why = "speed"
                elif state is _IDLE:
                    dx, dy, dz = cx - tx, cy - ty, gz - tz
                    if dx * dx + dy * dy + dz * dz > self._rearm2:
                        why = "far from tip"
            if why is None:
                new = True
                if not have_cmd or self._streak_broken:
                    self._streak_ns = t_ns
                    self._streak_broken = False
                self._have_cmd = have_cmd = True
                self._t_cmd_ns = t_ns
                self._rx, self._ry, self._rz = cx, cy, cz
                self._cx, self._cy, self._cz = cx, cy, gz
                if gz != cz:
                    self.clamped_commands += 1
            else:
                self.rejected_commands[why] += 1
        if not new and have_cmd and t_ns - self._t_cmd_ns >= self._rearm_gap_ns:
            self._streak_broken = True  # a gap of rearm_gap_s without a command ends the fresh streak
        edge = False
        if new:
            edge = rearm and not self._rearm_prev
            self._rearm_prev = rearm
        return new, edge

    def _stop_cause(self, estop: bool, joints_ok: bool, force_N: np.ndarray, tx: float, ty: float,
                    tz: float) -> str | None:
        """Step 2: the limits on the measurements (written so that NaN is a violation); the first one broken."""
        x0, y0, z0, x1, y1, z1 = self._box
        fx, fy, fz = force_N.tolist()
        if estop:
            return "estop"
        if not joints_ok:
            return "joint limit"
        if not fx * fx + fy * fy + fz * fz <= self._force2:
            return "force limit"
        if not (x0 <= tx <= x1 and y0 <= ty <= y1 and z0 <= tz <= z1):
            return "workspace"
        return None

    def _transition(self, t_ns: int, state: SafetyState, new: bool, edge: bool, bye: bool, stop_cause: str | None,
                    too_deep: bool, tip_mm: np.ndarray, depth_mm: float, force_N: np.ndarray,
                    joints_ok: bool) -> Transition | None:
        """Step 3: the state machine (module docstring); the transition taken, if any."""
        if state is _FAULT:
            return self._fault_tick(t_ns, edge, stop_cause, too_deep, tip_mm, depth_mm, force_N, joints_ok)
        if stop_cause is not None or too_deep:
            return self._enter_fault(t_ns, stop_cause, too_deep, tip_mm, depth_mm, force_N, joints_ok)
        tr = None
        if state is _FRESH or state is _PREDICTING or state is _HOLD:
            if bye:
                tr = self._go(t_ns, _IDLE, "bye")
                self._x, self._y, self._z = tip_mm.tolist()
                self._mode = _STAY
                self._have_cmd = False
            elif new:
                if state is not _FRESH:
                    tx, ty, tz = tip_mm.tolist()
                    tr = self._resume(t_ns, state, tx, ty, tz)
            else:
                tr = self._ladder(t_ns, state)
        elif state is _RETRACT:
            if new:
                tr = self._go(t_ns, _FAULT, "link returned after retract")
                self._stopped = False
                self._rearm_prev = True
        elif new and not bye:  # IDLE
            tr = self._go(t_ns, _FRESH, "first command")
            self._mode = _FOLLOW
        return tr

    def _setpoint(self, t_ns: int, dt: float, depth_mm: float, tx: float, ty: float, tz: float,
                  tr: Transition | None) -> SupervisorOutput:
        """Step 4: the target of this tick's mode (follow, predict, stay, withdraw) and the output."""
        mode = self._mode
        horizon = (t_ns - self._t_cmd_ns) * 1e-9 if self._have_cmd else _INF
        if mode == _FOLLOW:
            x, y, z = self._x, self._y, self._z
            dx, dy, dz = self._cx - x, self._cy - y, self._cz - z
            d2 = dx * dx + dy * dy + dz * dz
            reach = self._vmax * dt
            if d2 <= reach * reach:
                x, y, z = self._cx, self._cy, self._cz
            else:
                k = reach / sqrt(d2)
                x, y, z = x + k * dx, y + k * dy, z + k * dz
            self._x, self._y, self._z = x, y, z
        elif mode == _PREDICT:
            self._ox, self._oy, self._oz = self._x, self._y, self._z
            self._known = False
            return _new_output(SupervisorOutput, (self.state, None, True, horizon, tr))
        elif mode == _WITHDRAW:
            left = depth_mm - self._goal_mm
            if left <= 0.0:
                x, y, z = tx, ty, tz
                self._mode = _STAY
            else:
                reach = self._vret * dt
                x, y, z = tx, ty, tz - (reach if reach < left else left)
            self._x, self._y, self._z = x, y, z
        else:
            x, y, z = self._x, self._y, self._z
        buf = self._buf
        buf[0] = x
        buf[1] = y
        buf[2] = z
        return _new_output(SupervisorOutput, (self.state, self._out, False, horizon, tr))

    def _resume(self, t_ns: int, state: SafetyState, tx: float, ty: float, tz: float) -> Transition:
        """An accepted command in PREDICTING or HOLD: back to FRESH, or FAULT on a jump after HOLD."""
        if state is _HOLD:
            dx, dy, dz = self._cx - self._x, self._cy - self._y, self._cz - self._z
            d = sqrt(dx * dx + dy * dy + dz * dz)
            if not d <= self.params.resume_tolerance_mm:
                detail = (
                    f"command {d:.3f} mm from the hold pose > resume_tolerance_mm {self.params.resume_tolerance_mm}"
                )
                return self._enter_stop(t_ns, "command jump after hold", detail, tx, ty, tz)
        self._mode = _FOLLOW
        return self._go(t_ns, _FRESH, "fresh command")

    def _ladder(self, t_ns: int, state: SafetyState) -> Transition | None:
        """No command in FRESH, PREDICTING or HOLD: the rung the gap has reached."""
        gap = t_ns - self._t_cmd_ns
        if gap < self._fresh_ns:
            return None  # FRESH: repeat the last command
        if gap <= self._hold_ns:
            if state is _PREDICTING:
                return None
            self._mode = _PREDICT
            return self._go(t_ns, _PREDICTING, "command stale", f"gap {gap * 1e-6:.3f} ms")
        if gap <= self._retract_ns:
            if state is _HOLD:
                return None
            self._mode = _STAY
            return self._go(t_ns, _HOLD, "prediction horizon exceeded", f"gap {gap * 1e-6:.3f} ms")
        self._mode = _WITHDRAW
        self._goal_mm = self.params.retract_to_depth_mm
        return self._go(t_ns, _RETRACT, "link lost", f"gap {gap * 1e-6:.3f} ms")

    def guard_prediction(self, prediction_mm: np.ndarray) -> np.ndarray:
        """Bound this PREDICTING tick's prediction; the result is the setpoint the arm may use.

        Clamped to the depth wall and the workspace box, then limited to
        ``max_speed_mm_per_s`` from the previous setpoint (a non-finite one
        holds it); a second call in the same tick starts from the same origin.

        Parameters
        ----------
        prediction_mm : ndarray of shape (3,)
            The station's predicted tool tip, port frame, mm.

        Returns
        -------
        ndarray of shape (3,)
            Read-only view, overwritten by the next call or step.

        Raises
        ------
        SafetyError
            If the last step did not return ``use_prediction``.
        """
        if self._mode != _PREDICT:
            raise SafetyError(
                f"guard_prediction() is only valid after a PREDICTING step, the state is {self.state.name}"
            )
        ox, oy, oz = self._ox, self._oy, self._oz
        px, py, pz = prediction_mm.tolist()
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
            self.prediction_fixes["non-finite"] += 1
            px, py, pz = ox, oy, oz
        else:
            x0, y0, z0, x1, y1, _ = self._box
            z1 = self._wall  # the box's top is validated to lie at or beyond the wall
            qx = x0 if px < x0 else x1 if px > x1 else px
            qy = y0 if py < y0 else y1 if py > y1 else py
            qz = z0 if pz < z0 else z1 if pz > z1 else pz
            if qx != px or qy != py or qz != pz:
                self.prediction_fixes["clamped"] += 1
                px, py, pz = qx, qy, qz
            dx, dy, dz = px - ox, py - oy, pz - oz
            d2 = dx * dx + dy * dy + dz * dz
            reach = self._vmax * self._dt_s
            if d2 > reach * reach:
                self.prediction_fixes["rate limited"] += 1
                k = reach / math.sqrt(d2)
                px, py, pz = ox + k * dx, oy + k * dy, oz + k * dz
        self._x, self._y, self._z = px, py, pz
        self._known = True
        buf = self._buf
        buf[0] = px
        buf[1] = py
        buf[2] = pz
        return self._out

    # -- reporting -----------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Parameters, state, counters and transitions as JSON-ready values."""
        return {
            "params": self.params.to_dict(),
            "state": self.state.name,
            "ticks": self.ticks,
            "time_in_state_s": self.time_in_state_s(),
            "rejected_commands": dict(self.rejected_commands),
            "clamped_commands": self.clamped_commands,
            "prediction_fixes": dict(self.prediction_fixes),
            "rearm_refusals": dict(self.rearm_refusals),
            "last_rearm_refusal": self.last_rearm_refusal,
            "transition_count": self.transition_count,
            "transitions": [
                {"t_s": t.t_s, "from": t.from_state.name, "to": t.to_state.name, "reason": t.reason, "detail": t.detail}
                for t in self._transitions
            ],
        }
