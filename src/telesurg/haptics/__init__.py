"""Haptic feedback at the master: force reflection, PED assistance (eqs. 13-15), scaling,
saturation to the device's limits and a time-domain passivity guard.

The three conditions of the paper's study (section 3.2), ``NA``, ``HA`` and
``PEDA``, and the law: :mod:`telesurg.haptics._renderer`.

Example
-------
>>> from telesurg.haptics import HapticRenderer
>>> out = HapticRenderer("NA").render([0, 0, 30.0], [0, 0, 0], 20.0, [0, 0], True, [0, 0, 1.0])
>>> out.force_N.tolist()
[0.0, 0.0, 0.0]
"""

from telesurg.haptics._expert_region import AssistanceBand, AssistanceParams, PEDAssistance, band_excess
from telesurg.haptics._passivity import TimeDomainPassivity
from telesurg.haptics._renderer import (
    FLAG_DEPTH_WALL,
    FLAG_DEVIATION_BAND,
    FLAG_FORCE_BAND,
    FLAG_FORCE_SATURATED,
    FLAG_PASSIVITY_FORCE,
    FLAG_PASSIVITY_TORQUE,
    FLAG_TORQUE_BAND,
    FLAG_TORQUE_SATURATED,
    MOTION_SIZE,
    FeedbackMode,
    HapticOutput,
    HapticRenderer,
    OutputViews,
)
from telesurg.haptics._scaling import ForceScaling, saturate_norm

__all__ = [
    "FLAG_DEPTH_WALL",
    "FLAG_DEVIATION_BAND",
    "FLAG_FORCE_BAND",
    "FLAG_FORCE_SATURATED",
    "FLAG_PASSIVITY_FORCE",
    "FLAG_PASSIVITY_TORQUE",
    "FLAG_TORQUE_BAND",
    "FLAG_TORQUE_SATURATED",
    "MOTION_SIZE",
    "AssistanceBand",
    "AssistanceParams",
    "FeedbackMode",
    "ForceScaling",
    "HapticOutput",
    "HapticRenderer",
    "OutputViews",
    "PEDAssistance",
    "TimeDomainPassivity",
    "band_excess",
    "saturate_norm",
]
