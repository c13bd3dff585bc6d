"""The operator's hand inserting the trocar, step by step.

The operator's arm is an impedance: a reference position ``z_ref`` advancing at
a chosen speed pulls the tool (with the hand's mass) through a hand stiffness
``k`` and damping ``b``,

    m * dv/dt = k * (z_ref - z) + b * (v_ref - v) - fz_tissue.

The force stored in the hand spring while the wall resists is what plunges the
tool forward when the peritoneum gives way; the operator arrests the plunge
only after a reaction delay.  The task's states, the twisting, drift and
tremor are :mod:`telesurg.sim._hand`'s.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from telesurg._validation import check_rng, positive
from telesurg.errors import ConfigError
from telesurg.sim._hand import DriftAndTremor, InsertionTask, TaskPhase
from telesurg.sim._technique import OperatorParams

__all__ = ["Operator", "HandCommand"]


class HandCommand(NamedTuple):
    """What the operator's hand does during one step.

    Attributes
    ----------
    z_ref_mm, v_ref_mm_per_s : float
        Axial reference of the hand impedance (position, mm; velocity, mm/s).
    x_ref_mm, y_ref_mm : float
        Lateral reference of the hand (drift plus tremor), mm.
    axial_rate_rad_per_s : float
        Rotation rate of the wrist about the trocar axis, rad/s.
    """

    z_ref_mm: float
    v_ref_mm_per_s: float
    x_ref_mm: float
    y_ref_mm: float
    axial_rate_rad_per_s: float


_BLOCK = 8192  # steps of tremor and drift drawn at a time
_OVERLAP = 256  # steps over which consecutive tremor blocks are cross-faded


class Operator:
    """A hand inserting the trocar, step by step (for a 1 kHz loop).

    Parameters
    ----------
    params : OperatorParams
        Validated here.

    Notes
    -----
    :meth:`reset` draws the realisation (tremor, drift, phases), then
    :meth:`step` runs once per control step.  The hand senses the axial force
    it pushes with and is told when the trocar is in the cavity (the gas
    escaping through the opened cannula), which ends the pressing.
    """

    def __init__(self, params: OperatorParams) -> None:
        if not isinstance(params, OperatorParams):
            raise ConfigError(f"params must be an OperatorParams, found {type(params).__name__}")
        params.validate()
        self.params = params
        self._ready = False

    @property
    def start_z_mm(self) -> float:
        """Tip ``z`` at the start (above the skin), mm."""
        return -float(self.params.start_height_mm)

    @property
    def done(self) -> bool:
        """True when the insertion is finished."""
        return self._ready and self._task.done

    @property
    def contact_time_s(self) -> float | None:
        """When the operator felt the skin, s (None before)."""
        tc = self._task.t_contact if self._ready else math.inf
        return None if tc == math.inf else tc

    def reset(self, rng: np.random.Generator, dt_s: float) -> None:
        """Draw this insertion's phases; go back to state A.

        Parameters
        ----------
        rng : numpy.random.Generator
            Kept: the tremor is drawn from it in blocks of a few seconds as the insertion goes on.
        dt_s : float
            Step length, s (> 0).
        """
        p = self.params
        check_rng("Operator.reset", rng)
        self._dt = positive("Operator.reset", "dt_s", dt_s)
        self._wander = DriftAndTremor(p, rng, _BLOCK + _OVERLAP, self._dt)
        self._tremor_tail: np.ndarray | None = None
        self._block_start = 0
        self._lat_x: list[float] = []
        self._lat_y: list[float] = []
        self._tremor_z: list[float] = []
        self._draw_block()
        twist_phase = float(rng.uniform(0.0, 2.0 * math.pi))
        hes_phase = float(rng.uniform(0.0, 2.0 * math.pi))
        self._task = InsertionTask(p, p.pop_drop_N, self._dt, self.start_z_mm, hes_phase, twist_phase)
        self._k = 0
        self._pop_react_at = math.inf
        self._pause_until = -math.inf
        self._final_at = math.inf
        self._ready = True

    def _draw_block(self) -> None:
        """Lateral and tremor references of the next ``_BLOCK`` steps, cross-faded (cos/sin) over ``_OVERLAP``."""
        tremor = self._wander.tremor()
        if self._tremor_tail is not None:
            theta = (np.arange(_OVERLAP) + 0.5) * (0.5 * math.pi / _OVERLAP)
            tremor[:_OVERLAP] = np.cos(theta)[:, None] * self._tremor_tail + np.sin(theta)[:, None] * tremor[:_OVERLAP]
            self._block_start += _BLOCK
        self._tremor_tail = tremor[_BLOCK:]
        tremor = tremor[:_BLOCK]
        t = (self._block_start + np.arange(_BLOCK)) * self._dt
        self._lat_x, self._lat_y = self._wander.lateral(t, tremor)
        self._tremor_z = tremor[:, 2].tolist()

    def step(self, t_s: float, tip_z_mm: float, force_z_N: float, through: bool) -> HandCommand:
        """The hand's command for the step starting at ``t_s``.

        Parameters
        ----------
        t_s : float
        tip_z_mm : float
        force_z_N : float
            Axial force the tool currently applies to the tissue (felt by the hand).
        through : bool
            Whether the trocar is in the cavity.

        Returns
        -------
        HandCommand
        """
        if not self._ready:
            raise ConfigError("Operator.step called before reset(rng, dt_s)")
        return HandCommand(*self.step_unchecked(t_s, tip_z_mm, force_z_N, through))

    def step_unchecked(self, t: float, z: float, fz: float, through: bool) -> tuple[float, float, float, float, float]:
        """:meth:`step` without checks, returning a plain tuple (the 1 kHz path).

        Pressing ends ``reaction_time_s`` after the trocar is through (the
        arrest); a pop felt while pressing makes the hand pause for
        ``pop_pause_s``, ``reaction_time_s`` after it.
        """
        p = self.params
        k = self._k - self._block_start
        if k >= _BLOCK:
            self._draw_block()
            k -= _BLOCK
        self._k += 1
        task = self._task
        phase = task.phase
        v_ref = 0.0
        if phase == TaskPhase.APPROACH:
            v_ref = p.approach_speed_mm_per_s
            if fz > p.contact_threshold_N:
                task.touch(t, fz)
                phase = TaskPhase.PRESS
        if phase == TaskPhase.PRESS:
            v = task.press_speed(t)
            if task.felt_pop(fz):  # the resistance suddenly gives way
                if self._pop_react_at == math.inf:
                    self._pop_react_at = t + p.reaction_time_s
                task.f_peak = fz
            if through and self._final_at == math.inf:
                self._final_at = t + p.reaction_time_s
            if t >= self._final_at:
                task.arrest(t, z)  # the hand stops where the tool is
            else:
                if t >= self._pop_react_at:
                    self._pop_react_at = math.inf
                    self._pause_until = t + p.pop_pause_s
                v_ref = 0.0 if t < self._pause_until else v
        v_ref = task.after_arrest(t, v_ref)
        task.z_ref += v_ref * self._dt
        _, omega = task.twist(t)
        return task.z_ref + self._tremor_z[k], v_ref, self._lat_x[k], self._lat_y[k], omega
