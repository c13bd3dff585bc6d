"""Scaling of the slave's wrench into the master's range, and saturation to the device limits.

The slave's force/torque sensor reads up to ~75 N during a trocar insertion
(the paper's porcine peaks: 59.6-73.1 N, section 3.1); the PHANToM Premium 1.5
renders at most 8.5 N and 0.188 N m.  Force reflection therefore scales the
slave's wrench linearly, ``F_master = s_f F_slave`` with
``s_f = peak_force / slave_force_range`` (8.5 / 75 = 0.113 by default), so the
whole insertion profile, peaks included, stays inside the device's range, and
the sum of reflection and assistance is then saturated to the peak limits
(vector norm: the direction of the rendered force is kept).

Torques: the torques of an insertion stay below ~0.3 N m about the tip
(twisting friction at the 66 N peak ~0.14 N m; a 20 N lateral load on a
10 mm lever 0.2 N m), so 0.5 N m maps onto the gimbal's 0.188 N m.

The ~1.4 N continuous limit is thermal (seconds of sustained force), not a
per-sample bound, and is not enforced here; the peak limits are.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from telesurg._validation import non_negative, positive
from telesurg.errors import ConfigError
from telesurg.kinematics import PHANTOM_PREMIUM_1_5, HapticDeviceLimits

__all__ = ["ForceScaling", "saturate_norm"]


@dataclass(frozen=True)
class ForceScaling:
    """Linear scaling of the slave wrench into the master's range, and the master's limits.

    Parameters
    ----------
    slave_force_range_N : float, default 75.0
        Slave force mapped onto the device's peak force, N (> 0).
    slave_torque_range_Nm : float, default 0.5
        Slave torque mapped onto the device's peak torque, N m (> 0).
    device : HapticDeviceLimits, default PHANTOM_PREMIUM_1_5
        The master's limits (8.5 N and 0.188 N m peak).

    Examples
    --------
    >>> s = ForceScaling()
    >>> round(s.force_scale, 4)
    0.1133
    """

    slave_force_range_N: float = 75.0
    slave_torque_range_Nm: float = 0.5
    device: HapticDeviceLimits = field(default=PHANTOM_PREMIUM_1_5)

    def __post_init__(self) -> None:
        for name in ("slave_force_range_N", "slave_torque_range_Nm"):
            positive("ForceScaling", name, getattr(self, name))
        if not isinstance(self.device, HapticDeviceLimits):
            raise ConfigError(f"ForceScaling.device must be a HapticDeviceLimits, found {type(self.device).__name__}")
        for name in ("peak_force_N", "peak_torque_Nm"):
            positive("ForceScaling.device", name, getattr(self.device, name))

    @property
    def force_scale(self) -> float:
        """Master newtons per slave newton, ``peak_force_N / slave_force_range_N``."""
        return float(self.device.peak_force_N) / float(self.slave_force_range_N)

    @property
    def torque_scale(self) -> float:
        """Master N m per slave N m, ``peak_torque_Nm / slave_torque_range_Nm``."""
        return float(self.device.peak_torque_Nm) / float(self.slave_torque_range_Nm)

    @property
    def peak_force_N(self) -> float:
        """The device's peak force, N."""
        return float(self.device.peak_force_N)

    @property
    def peak_torque_Nm(self) -> float:
        """The device's peak torque, N m."""
        return float(self.device.peak_torque_Nm)


def saturate_norm(vector: ArrayLike, limit: float) -> NDArray[np.float64]:
    """``vector`` scaled down (direction kept) so that its Euclidean norm is at most ``limit``.

    Parameters
    ----------
    vector : array_like, shape (3,)
    limit : float
        Largest norm allowed (>= 0).

    Returns
    -------
    ndarray, shape (3,)
        A new array.

    Raises
    ------
    ConfigError
        On a non-finite vector of the wrong shape or a negative limit.
    """
    v = np.array(vector, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ConfigError(f"vector must be 3 finite numbers, found {vector!r}")
    limit = non_negative("saturate_norm", "limit", limit)
    norm = float(np.linalg.norm(v))
    if norm > limit:
        v *= float(limit) / norm
    return v
