"""Measurement models: the ATI Nano25 force/torque sensor and the tool tracker.

Sensor model
------------
White Gaussian noise with standard deviation equal to one count of the
SI-125-3 calibration (1/24 N for Fx and Fy, 1/16 N for Fz, 1/1320 N m for
each torque), then quantisation to that resolution and saturation at the
calibration's range (125 N, 125 N, 500 N, 3 N m).  The recorded noise
therefore has a standard deviation of ``sqrt(1 + 1/12)`` counts, about 1.04
counts (0.043 N, 0.065 N, 7.9e-4 N m).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "NANO25_FORCE_RESOLUTION_N",
    "NANO25_TORQUE_RESOLUTION_NM",
    "POSITION_NOISE_MM",
    "sensor_readings",
]

#: ATI Nano25, SI-125-3 calibration: resolution of (Fx, Fy, Fz), N.
NANO25_FORCE_RESOLUTION_N: tuple[float, float, float] = (1.0 / 24.0, 1.0 / 24.0, 1.0 / 16.0)
#: ATI Nano25, SI-125-3 calibration: resolution of (Tx, Ty, Tz), N m.
NANO25_TORQUE_RESOLUTION_NM: tuple[float, float, float] = (1.0 / 1320.0,) * 3
#: Sensing range of the SI-125-3 calibration: (Fx, Fy, Fz) N and torques N m.
_NANO25_FORCE_RANGE_N = np.array([125.0, 125.0, 500.0])
_NANO25_TORQUE_RANGE_NM = 3.0
#: Standard deviation of the tool-tip position measurement, mm.
POSITION_NOISE_MM: float = 0.02


def sensor_readings(position_mm: NDArray[np.float64], force_N: NDArray[np.float64], torque_Nm: NDArray[np.float64],
                    rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Readings of the tracker and the Nano25 for true signals.

    Parameters
    ----------
    position_mm, force_N, torque_Nm : ndarray, shape (n, 3)
        True tool-tip position, force and torque.
    rng : numpy.random.Generator
        Source of the noise (owned by the caller); drawn in the order force,
        torque, position.

    Returns
    -------
    position_mm, force_N, torque_Nm : ndarray, shape (n, 3)
        Measured signals (new arrays).
    """
    n = force_N.shape[0]
    f_res = np.asarray(NANO25_FORCE_RESOLUTION_N)
    t_res = np.asarray(NANO25_TORQUE_RESOLUTION_NM)
    force = force_N + rng.normal(0.0, 1.0, (n, 3)) * f_res
    force = np.clip(np.round(force / f_res) * f_res, -_NANO25_FORCE_RANGE_N, _NANO25_FORCE_RANGE_N)
    torque = torque_Nm + rng.normal(0.0, 1.0, (n, 3)) * t_res
    torque = np.clip(np.round(torque / t_res) * t_res, -_NANO25_TORQUE_RANGE_NM, _NANO25_TORQUE_RANGE_NM)
    position = position_mm + rng.normal(0.0, POSITION_NOISE_MM, (n, 3))
    return position, force, torque
