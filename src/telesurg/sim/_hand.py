"""The hand's side of the insertion task, one model for both operators.

The operator of the demonstrations (:class:`telesurg.sim.Operator`, the hand
on the trocar) and the tele-operator at the master
(:class:`telesurg.teleop.Teleoperator`) perceive different things, but they
press, hesitate, feel a pop, arrest, hold and retract alike, and their hands
drift and tremble alike.  That shared part lives here, once:
:class:`InsertionTask` (the states of the task, paper Fig. 2, and the trocar
speed the hand aims at in each: each operator decides *when* to touch, pause
and arrest from what it perceives; the task does the rest) and
:class:`DriftAndTremor` (two slow sinusoids in random directions, zero at the
start, and white noise shaped by a resonance at the tremor frequency).
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from telesurg.sim._technique import OperatorParams

__all__ = ["DriftAndTremor", "InsertionTask", "TaskPhase"]

_BLEND_S = 0.25  # approach-to-press speed blend after contact, s
_TWIST_RAMP_S = 0.3  # twisting fades in after contact and out after the arrest, s
_FINAL_HOLD_S = 0.3  # hold after the retraction, s
_TREMOR_Q = 3.0  # quality factor of the tremor resonance


class TaskPhase(IntEnum):
    """States of the insertion task (``PAUSE``: stopped after a felt pop, the tele-operator only)."""

    APPROACH = 0
    PRESS = 1
    PAUSE = 2
    HOLD = 3
    RETRACT = 4
    FINAL_HOLD = 5
    DONE = 6


class InsertionTask:
    """The task's state machine and the trocar speed the hand aims at (the 1 kHz path: unchecked).

    Approach (A), pressing (B) at the hesitant speed blended in after contact,
    pops on a felt force, arrest and hold (C), an optional small retraction,
    and the twisting technique (fading in after contact, out after the arrest).

    Parameters
    ----------
    technique : OperatorParams
        Validated by the caller.
    pop_drop_N : float
        Smallest sudden drop of the felt force taken for a pop, N (also 40 % of the peak before it).
    dt_s : float
        Step length, s.
    z_ref_mm : float
        Axial reference of the hand at the start, mm.
    hesitation_phase_rad, twist_phase_rad : float
        Drawn by the caller.

    Attributes
    ----------
    phase : TaskPhase
    z_ref : float
        Axial reference of the hand, mm (the caller integrates its speed into it).
    t_contact : float
        When the contact was perceived, s (``inf`` before).
    f_peak : float
        Peak of the felt force since the contact or the last pop, N.
    t_arrest : float
        When the hand arrested, s (``inf`` before).
    """

    def __init__(self, technique: OperatorParams, pop_drop_N: float, dt_s: float, z_ref_mm: float,
                 hesitation_phase_rad: float, twist_phase_rad: float) -> None:
        self.technique = technique
        self.pop_drop_N = float(pop_drop_N)
        self.dt_s = float(dt_s)
        self.hesitation_phase_rad = float(hesitation_phase_rad)
        self.twist_phase_rad = float(twist_phase_rad)
        self.phase = TaskPhase.APPROACH
        self.z_ref = float(z_ref_mm)
        self.t_contact = math.inf
        self.f_peak = 0.0
        self.t_arrest = math.inf
        self._phase_end = math.inf
        self._retract_left = 0.0

    @property
    def done(self) -> bool:
        """The task is over (hold, retraction and final hold done)."""
        return self.phase == TaskPhase.DONE

    def touch(self, t: float, force_N: float) -> None:
        """The contact is perceived at ``t`` with ``force_N`` felt: start pressing."""
        self.t_contact = t
        self.f_peak = force_N
        self.phase = TaskPhase.PRESS

    def press_speed(self, t: float) -> float:
        """The hesitant pressing speed at ``t``, blended from the approach speed after contact, mm/s."""
        p = self.technique
        since = t - self.t_contact
        v = p.press_speed_mm_per_s
        if p.hesitation_amplitude > 0.0:
            v *= 1.0 + p.hesitation_amplitude * math.sin(
                2.0 * math.pi * p.hesitation_frequency_hz * since + self.hesitation_phase_rad
            )
        if since < _BLEND_S:
            a = since / _BLEND_S
            v = (1.0 - a) * p.approach_speed_mm_per_s + a * v
        return v

    def felt_pop(self, force_N: float) -> bool:
        """Track the peak of the felt force; True on a pop (a sudden drop from the peak).

        On a pop the peak is left as it was (the caller reads it, then sets
        :attr:`f_peak` to what is felt now).
        """
        peak = self.f_peak
        if force_N > peak:
            self.f_peak = force_N
            return False
        drop = self.pop_drop_N
        return peak > 2.0 * drop and force_N < peak - max(drop, 0.4 * peak)

    def arrest(self, t: float, z_mm: float) -> None:
        """Stop where the hand is (``z_mm``) and hold."""
        self.z_ref = z_mm
        self.t_arrest = t
        self._phase_end = t + self.technique.hold_s
        self.phase = TaskPhase.HOLD

    def after_arrest(self, t: float, v: float) -> float:
        """Hold, retraction, final hold: the speed ``v`` the caller chose, or these phases' own, mm/s."""
        p = self.technique
        phase = self.phase
        if phase == TaskPhase.HOLD:
            v = 0.0
            if t >= self._phase_end:
                if p.retraction_mm > 0.0:
                    self._retract_left = p.retraction_mm
                    self.phase = phase = TaskPhase.RETRACT
                else:
                    self._phase_end = t + _FINAL_HOLD_S
                    self.phase = phase = TaskPhase.FINAL_HOLD
        if phase == TaskPhase.RETRACT:
            v = -p.retraction_speed_mm_per_s
            self._retract_left -= p.retraction_speed_mm_per_s * self.dt_s
            if self._retract_left <= 0.0:
                v = 0.0
                self._phase_end = t + _FINAL_HOLD_S
                self.phase = phase = TaskPhase.FINAL_HOLD
        if phase == TaskPhase.FINAL_HOLD and t >= self._phase_end:
            self.phase = TaskPhase.DONE
        return v

    def twist(self, t: float) -> tuple[float, float]:
        """The twisting technique at ``t``: wrist roll (rad, 0 at the contact) and its rate (rad/s).

        Fades in over 0.3 s after the contact and out over 0.3 s after the arrest.
        """
        p = self.technique
        tc = self.t_contact
        if tc < t and p.twist_amplitude_rad > 0.0:
            gate = min(1.0, (t - tc) / _TWIST_RAMP_S)
            if t > self.t_arrest:
                gate = min(gate, max(0.0, 1.0 - (t - self.t_arrest) / _TWIST_RAMP_S))
            if gate > 0.0:
                w = 2.0 * math.pi * p.twist_frequency_hz
                arg = w * (t - tc) + self.twist_phase_rad
                roll = gate * p.twist_amplitude_rad * (math.sin(arg) - math.sin(self.twist_phase_rad))
                return roll, gate * p.twist_amplitude_rad * w * math.cos(arg)
        return 0.0, 0.0


class DriftAndTremor:
    """The hand's slow lateral drift and its tremor, drawn in blocks of ``n`` steps.

    Parameters
    ----------
    technique : OperatorParams
    rng : numpy.random.Generator
        Draws the drift's frequency and directions here, the tremor in :meth:`tremor`.
    n : int
        Steps of tremor per :meth:`tremor` block.
    dt_s : float
        Step length, s.
    """

    def __init__(self, technique: OperatorParams, rng: np.random.Generator, n: int, dt_s: float) -> None:
        p = technique
        self.technique = technique
        self._rng = rng
        self.n = int(n)
        # Drift: two slow components in random directions, zero at the start.
        self.drift_f2_hz = p.drift_frequency_hz * float(rng.uniform(1.5, 2.5))
        self.drift_angles = tuple(float(a) for a in rng.uniform(0.0, 2.0 * math.pi, size=4))
        # Tremor: white noise shaped in frequency by a resonance at the tremor frequency
        # (Lorentzian of half-width f/(2Q)), scaled to the tremor's RMS.
        freq_hz = np.fft.rfftfreq(n, dt_s)
        half_width = p.tremor_frequency_hz / (2.0 * _TREMOR_Q)
        gain = 1.0 / (1.0 + ((freq_hz - p.tremor_frequency_hz) / half_width) ** 2)
        weights = np.full(gain.size, 2.0)
        weights[0] = 1.0
        if n % 2 == 0:
            weights[-1] = 1.0
        rms = math.sqrt(float(np.sum(weights * gain**2)) / n)  # RMS of the shaped unit noise
        self._gain = gain * ((p.tremor_amplitude_mm / math.sqrt(2.0)) / rms if rms > 0 else 0.0)

    def tremor(self) -> NDArray[np.float64]:
        """The next block of tremor, (n, 3), mm (x, y, z)."""
        n = self.n
        return np.fft.irfft(np.fft.rfft(self._rng.standard_normal((n, 3)), axis=0) * self._gain[:, None], n=n, axis=0)

    def lateral(self, t_s: NDArray[np.floating[Any]],
                tremor: NDArray[np.floating[Any]]) -> tuple[list[float], list[float]]:
        """Drift at the times ``t_s`` (m,) plus the lateral ``tremor`` (m, >= 2): ``x`` and ``y``, mm."""
        p = self.technique
        ph1, ph2, dir1, dir2 = self.drift_angles
        c1 = np.sin(2.0 * math.pi * p.drift_frequency_hz * t_s + ph1) - math.sin(ph1)
        c2 = 0.5 * (np.sin(2.0 * math.pi * self.drift_f2_hz * t_s + ph2) - math.sin(ph2))
        scale = p.drift_amplitude_mm / 1.5
        x = (scale * (math.cos(dir1) * c1 + math.cos(dir2) * c2) + tremor[:, 0]).tolist()
        y = (scale * (math.sin(dir1) * c1 + math.sin(dir2) * c2) + tremor[:, 1]).tolist()
        return x, y
