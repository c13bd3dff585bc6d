"""The safety supervisor's latched faults and their re-arm (the rare paths of :class:`Supervisor`).

:class:`LatchedFaults` is a mixin on the :class:`~telesurg.teleop.Supervisor`'s
state, kept apart because these paths run only when something went wrong;
what the arm does in FAULT is in :mod:`telesurg.teleop._supervisor`.

Re-arm: FAULT is left only to FRESH, on a *rising edge* of the REARM bit in
an accepted command (a bit held at fault entry, or stuck, must be released
first, so a re-arm is always a new, explicit request), and only if

* the link has been fresh for at least ``rearm_fresh_s``: measured from the
  first accepted command after the last tick that saw its latest command
  ``rearm_gap_s`` old or more (10 ms at the defaults: up to nine lost ticks in
  a row, a scheduler stall or commands paced below 1 kHz do not break the
  streak; a gap of ten ticks does);
* no ESTOP is asserted and no limit is violated (the depth here without the
  margin: it must be within the wall);
* the (clamped) command is within ``rearm_tolerance_mm`` of the measured tip.

A refused request is counted in ``rearm_refusals`` by reason (``"estop"``,
the limit reasons, ``"link not fresh"``, ``"command far from tip"``, checked
in that order), described in ``last_rearm_refusal``, and leaves the fault
latched.  :meth:`Supervisor.reset` refuses to clear a latched fault.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from telesurg.link import SafetyState
from telesurg.teleop._supervisor_params import _FOLLOW, _STAY, _WITHDRAW

if TYPE_CHECKING:
    from telesurg.teleop._supervisor_params import SupervisorParams, Transition

__all__ = ["LatchedFaults"]

_FRESH = SafetyState.FRESH
_FAULT = SafetyState.FAULT


class LatchedFaults:
    """FAULT entry, the ticks inside FAULT and the re-arm; mixed into :class:`~telesurg.teleop.Supervisor`."""

    # The state these paths write (slots of every Supervisor).
    __slots__ = ("_x", "_y", "_z", "_mode", "_stopped", "_rearm_prev", "_goal_mm", "last_rearm_refusal")
    _x: float
    _y: float
    _z: float
    _mode: int
    _stopped: bool
    _rearm_prev: bool
    _goal_mm: float
    last_rearm_refusal: str

    if TYPE_CHECKING:  # the rest of the Supervisor's state they read
        params: SupervisorParams
        rearm_refusals: dict[str, int]
        _cx: float
        _cy: float
        _cz: float
        _wall: float
        _lo: tuple[float, float, float]
        _hi: tuple[float, float, float]
        _streak_ns: int
        _rearm_fresh_ns: int

        def _go(self, t_ns: int, to: SafetyState, reason: str, detail: str = "") -> Transition: ...

    def _detail(self, stop_cause: str | None, too_deep: bool, tip_mm: np.ndarray, depth_mm: float, force_N: np.ndarray,
                joints_ok: bool) -> str:
        p = self.params
        parts = []
        if stop_cause == "estop":
            parts.append("ESTOP")
        if not joints_ok:
            parts.append("a joint outside its limits")
        f = float(np.linalg.norm(force_N))
        if not f <= p.force_limit_N:
            parts.append(f"|force| {f:.2f} N > force_limit_N {p.force_limit_N}")
        t = [float(v) for v in tip_mm]
        if not all(lo <= v <= hi for lo, v, hi in zip(self._lo, t, self._hi, strict=True)):
            parts.append(f"tip ({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}) mm outside the workspace box")
        if too_deep:
            parts.append(
                f"depth {depth_mm:.3f} mm > depth_limit_mm {p.depth_limit_mm} + depth_margin_mm {p.depth_margin_mm}"
            )
        return "; ".join(parts)

    def _enter_stop(self, t_ns: int, reason: str, detail: str, tx: float, ty: float, tz: float) -> Transition:
        tr = self._go(t_ns, _FAULT, reason, detail)
        self._x, self._y, self._z = tx, ty, tz
        self._mode = _STAY
        self._stopped = True
        self._rearm_prev = True
        return tr

    def _enter_fault(
        self, t_ns: int, stop_cause: str | None, too_deep: bool, tip_mm: np.ndarray, depth_mm: float,
        force_N: np.ndarray, joints_ok: bool,
    ) -> Transition:  # fmt: skip
        detail = self._detail(stop_cause, too_deep, tip_mm, depth_mm, force_N, joints_ok)
        if stop_cause is not None:
            tx, ty, tz = tip_mm.tolist()
            return self._enter_stop(t_ns, stop_cause, detail, tx, ty, tz)
        tr = self._go(t_ns, _FAULT, "depth limit", detail)
        self._stopped = False
        self._rearm_prev = True
        if not (self._mode == _WITHDRAW and self._goal_mm <= self._wall):
            self._mode = _WITHDRAW
            self._goal_mm = self._wall
        return tr

    def _fault_tick(
        self, t_ns: int, edge: bool, stop_cause: str | None, too_deep: bool, tip_mm: np.ndarray,
        depth_mm: float, force_N: np.ndarray, joints_ok: bool,
    ) -> Transition | None:  # fmt: skip
        tr = None
        if stop_cause is not None and not self._stopped:
            detail = self._detail(stop_cause, too_deep, tip_mm, depth_mm, force_N, joints_ok)
            tx, ty, tz = tip_mm.tolist()
            tr = self._enter_stop(t_ns, stop_cause, detail, tx, ty, tz)
        elif too_deep and not self._stopped and self._mode != _WITHDRAW:
            detail = self._detail(stop_cause, too_deep, tip_mm, depth_mm, force_N, joints_ok)
            tr = self._go(t_ns, _FAULT, "depth limit", detail)
            self._mode = _WITHDRAW
            self._goal_mm = self._wall
        if not edge:
            return tr
        p = self.params
        refusal, detail = None, ""
        if stop_cause is not None or not depth_mm <= p.depth_limit_mm:
            refusal = stop_cause if stop_cause is not None else "depth limit"
            detail = self._detail(stop_cause, not depth_mm <= p.depth_limit_mm, tip_mm, depth_mm, force_N, joints_ok)
        elif t_ns - self._streak_ns < self._rearm_fresh_ns:
            refusal = "link not fresh"
            detail = f"fresh for {(t_ns - self._streak_ns) * 1e-9:.3f} s < rearm_fresh_s {p.rearm_fresh_s}"
        else:
            tx, ty, tz = tip_mm.tolist()
            d = math.sqrt((self._cx - tx) ** 2 + (self._cy - ty) ** 2 + (self._cz - tz) ** 2)
            if d > p.rearm_tolerance_mm:
                refusal = "command far from tip"
                detail = f"command {d:.3f} mm from the tip > rearm_tolerance_mm {p.rearm_tolerance_mm}"
        if refusal is not None:
            self.rearm_refusals[refusal] += 1
            self.last_rearm_refusal = f"{refusal}: {detail}"
            return tr
        self._stopped = False
        self._mode = _FOLLOW
        return self._go(t_ns, _FRESH, "rearm")
