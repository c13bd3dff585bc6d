"""The safety supervisor's parameters (:class:`SupervisorParams`) and records (:class:`Transition`,
:class:`SupervisorOutput`); the rules are in :mod:`telesurg.teleop._supervisor`."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numpy as np

from telesurg._validation import non_negative, positive, real
from telesurg.errors import ConfigError
from telesurg.link import SafetyState

__all__ = ["SupervisorOutput", "SupervisorParams", "Transition"]

# The supervisor's motion modes (what the target does), independent of the state's name.
_FOLLOW = 0  # rate-limited toward the last accepted command
_PREDICT = 1  # the station's guarded prediction
_STAY = 2  # the captured pose
_WITHDRAW = 3  # retract along -z toward a goal depth, then stay

class Transition(NamedTuple):
    """One change of state (or of the motion inside FAULT)."""

    t_s: float
    """Time of the tick, s (the caller's clock: ``t_ns * 1e-9``)."""
    from_state: SafetyState
    to_state: SafetyState
    reason: str
    """A fixed string (the module table); tests and logs match on it."""
    detail: str = ""
    """Human-readable numbers behind the reason (e.g. ``"force 83.1 N > 80 N"``)."""


class SupervisorOutput(NamedTuple):
    """What the arm may do this tick."""

    state: SafetyState
    target_mm: np.ndarray | None
    """Setpoint, port frame, mm, shape (3,), read-only and overwritten by the next step;
    ``None`` in PREDICTING (use the prediction, through :meth:`Supervisor.guard_prediction`)."""
    use_prediction: bool
    horizon_s: float
    """Time since the last accepted command, s (``inf`` before the first)."""
    transition: Transition | None


def _vec3(name: str, value: Any) -> tuple[float, float, float]:
    try:
        items = list(value)
    except TypeError:
        raise ConfigError(f"{name} must be 3 numbers (x, y, z) in mm, found {value!r}") from None
    if len(items) != 3:
        raise ConfigError(f"{name} must be 3 numbers (x, y, z) in mm, found {len(items)}: {value!r}")
    x, y, z = (real("SupervisorParams", f"{name}[{i}]", v) for i, v in enumerate(items))
    return (x, y, z)


@dataclass(frozen=True)
class SupervisorParams:
    """Limits and timings of the supervisor (validated at construction).

    Parameters
    ----------
    fresh_s : float, default 0.002
        A command is fresh for this long after it is accepted (``gap < fresh_s``);
        2 ms on a 1 ms grid bridges one lost packet with the last command.
    hold_after_s : float, default 0.050
        Longest prediction horizon: HOLD once ``gap > hold_after_s``.
    retract_after_s : float, default 0.5
        RETRACT once ``gap > retract_after_s``.
    retract_speed_mm_per_s : float, default 5.0
        Speed of every retraction along ``-z``.
    retract_to_depth_mm : float, default 0.0
        Depth a link-loss retraction stops at (0: out of the patient).
    depth_limit_mm : float, default 45.0
        The depth wall (the paper's maximum permissible depth, section 3.2):
        commands are clamped to it.
    depth_margin_mm : float, default 1.0
        FAULT when the measured depth exceeds ``depth_limit_mm`` by more than this.
    force_limit_N : float, default 80.0
        FAULT when the norm of the measured force exceeds it (the paper's
        penetration peaks are 59.6–73.1 N).
    max_speed_mm_per_s : float, default 100.0
        Fastest accepted command stream, and the rate limit of every target.
    workspace_min_mm, workspace_max_mm : (float, float, float)
        Workspace box in the port frame, mm; defaults (-50, -50, -100) and
        (50, 50, 50) are placeholders to set from the arm's calibrated reach.
        The box must contain the wall plane and the retract depth.
    resume_tolerance_mm : float, default 2.0
        HOLD → FRESH only if the command is this close to the hold pose.
    rearm_tolerance_mm : float, default 2.0
        Engage (IDLE) and re-arm (FAULT) only if the command is this close to the tip.
    rearm_fresh_s : float, default 0.1
        Re-arm only after the link has been fresh for this long.
    rearm_gap_s : float, default 0.010
        The longest gap between accepted commands that still counts as a fresh
        link for a re-arm (``fresh_s <= rearm_gap_s <= hold_after_s``): scheduler
        stalls and commands paced below 1 kHz after an outage do not break the
        streak, a real drop-out (50 ms: HOLD) does.

    Raises
    ------
    ConfigError
        A value that is not a finite number, or an inconsistent set (the
        timings must increase, the box must hold the wall, …).
    """

    fresh_s: float = 0.002
    hold_after_s: float = 0.050
    retract_after_s: float = 0.5
    retract_speed_mm_per_s: float = 5.0
    retract_to_depth_mm: float = 0.0
    depth_limit_mm: float = 45.0
    depth_margin_mm: float = 1.0
    force_limit_N: float = 80.0
    max_speed_mm_per_s: float = 100.0
    workspace_min_mm: tuple[float, float, float] = (-50.0, -50.0, -100.0)
    workspace_max_mm: tuple[float, float, float] = (50.0, 50.0, 50.0)
    resume_tolerance_mm: float = 2.0
    rearm_tolerance_mm: float = 2.0
    rearm_fresh_s: float = 0.1
    rearm_gap_s: float = 0.010

    def __post_init__(self) -> None:
        for name in (
            "fresh_s", "hold_after_s", "retract_after_s", "retract_speed_mm_per_s", "retract_to_depth_mm",
            "depth_limit_mm", "depth_margin_mm", "force_limit_N", "max_speed_mm_per_s",
            "resume_tolerance_mm", "rearm_tolerance_mm", "rearm_fresh_s", "rearm_gap_s",
        ):  # fmt: skip
            object.__setattr__(self, name, real("SupervisorParams", name, getattr(self, name)))
        lo = _vec3("workspace_min_mm", self.workspace_min_mm)
        hi = _vec3("workspace_max_mm", self.workspace_max_mm)
        object.__setattr__(self, "workspace_min_mm", lo)
        object.__setattr__(self, "workspace_max_mm", hi)
        for name in (
            "fresh_s", "retract_speed_mm_per_s", "depth_limit_mm", "force_limit_N", "max_speed_mm_per_s",
            "resume_tolerance_mm", "rearm_tolerance_mm",
        ):  # fmt: skip
            positive("SupervisorParams", name, getattr(self, name))
        for name in ("depth_margin_mm", "rearm_fresh_s"):
            non_negative("SupervisorParams", name, getattr(self, name))
        if not self.fresh_s < self.hold_after_s < self.retract_after_s:
            raise ConfigError(
                "timings must satisfy fresh_s < hold_after_s < retract_after_s, found "
                f"{self.fresh_s!r}, {self.hold_after_s!r}, {self.retract_after_s!r}"
            )
        if not self.fresh_s <= self.rearm_gap_s <= self.hold_after_s:
            raise ConfigError(
                f"rearm_gap_s must lie in [fresh_s, hold_after_s] = [{self.fresh_s!r}, {self.hold_after_s!r}], "
                f"found {self.rearm_gap_s!r}"
            )
        for i, axis in enumerate("xyz"):
            if not lo[i] < hi[i]:
                raise ConfigError(
                    f"workspace_min_mm[{i}] ({axis}) must be < workspace_max_mm[{i}], found {lo[i]} >= {hi[i]}"
                )
        if not lo[2] <= self.retract_to_depth_mm < self.depth_limit_mm:
            raise ConfigError(
                "retract_to_depth_mm must lie in [workspace_min_mm[2], depth_limit_mm), found "
                f"{self.retract_to_depth_mm!r} (box from {lo[2]}, wall at {self.depth_limit_mm})"
            )
        if not hi[2] >= self.depth_limit_mm:
            raise ConfigError(
                f"workspace_max_mm[2] must be >= depth_limit_mm (a command clamped to the wall must lie in the box), "
                f"found {hi[2]} < {self.depth_limit_mm}"
            )

    def to_dict(self) -> dict[str, Any]:
        """The parameters as JSON-ready values (the boxes as lists)."""
        d = asdict(self)
        d["workspace_min_mm"] = list(self.workspace_min_mm)
        d["workspace_max_mm"] = list(self.workspace_max_mm)
        return d
