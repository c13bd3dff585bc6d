"""A Phantom (Touch, Premium 1.5) as the master device, through ``pyOpenHaptics``.

``pyOpenHaptics`` wraps 3D Systems' OpenHaptics HD API and loads the vendor's
``libHD`` when imported, so it is an optional extra (``pip install
"telesurg[phantom]"``), imported only when a :class:`PhantomMaster` is made.
The HD servo loop runs in the vendor's own 1 kHz thread: its callback (the
only place where HD state may be read and forces set) copies the device's
transform, joints, gimbals and buttons into a snapshot and applies the last
force the station asked for, clamped, or zero once it is stale (a stalled
station must not leave a force on the hand) or the adapter is closed.  The
station's thread reads the snapshot and sets the force with CRTK names.
OpenHaptics reports the stylus transform in mm in the device's base frame
(``HD_CURRENT_TRANSFORM``, column-major 4 × 4) and takes forces in newtons.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from telesurg._validation import positive
from telesurg.errors import ConfigError

__all__ = ["PhantomMaster", "PhantomSnapshot"]

#: Peak force of a PHANToM Premium 1.5 (6-DOF), N.
PREMIUM_15_PEAK_FORCE_N = 8.5


class PhantomSnapshot(NamedTuple):
    """What the servo callback copied at one servo tick."""

    time_ns: int
    pose_in_device: NDArray[np.float64]
    """Stylus pose, 4 × 4 homogeneous, mm, device base frame."""
    joints_rad: tuple[float, float, float]
    gimbals_rad: tuple[float, float, float]
    buttons: int


def _load_sdk(module: ModuleType | None) -> tuple[Any, Any, Any]:
    if module is not None:  # an injected stand-in (tests) with the same three parts
        return module.hd, module.hd_callback, module.HapticDevice
    try:
        hd = importlib.import_module("pyOpenHaptics.hd")
        cb = importlib.import_module("pyOpenHaptics.hd_callback").hd_callback
        dev = importlib.import_module("pyOpenHaptics.hd_device").HapticDevice
    except (ImportError, OSError) as exc:  # OSError: libHD.so not found
        raise ConfigError(
            "the Phantom needs the optional extra and the vendor SDK: pip install \"telesurg[phantom]\" and "
            f"install OpenHaptics so that libHD can be loaded ({exc})"
        ) from None
    return hd, cb, dev


class PhantomMaster:
    """The operator's Phantom behind CRTK-style calls.

    Parameters
    ----------
    device_name : str, default "Default Device"
    device_to_master : array_like, shape (4, 4), optional
        Homogeneous map from the device's base frame to the master frame, mm (default identity).
    max_force_N : float, default 8.5
        Force magnitude clamp, N.
    stale_force_s : float, default 0.05
        Zero the force when :meth:`servo_cf` has not been called for this long.
    sdk : module, optional
        A stand-in for ``pyOpenHaptics`` exposing ``hd``, ``hd_callback`` and
        ``HapticDevice`` (tests); default: the real package.
    clock_ns : callable, default :func:`time.monotonic_ns`
    """

    def __init__(self, device_name: str = "Default Device", *, device_to_master: ArrayLike | None = None,
                 max_force_N: float = PREMIUM_15_PEAK_FORCE_N, stale_force_s: float = 0.05,
                 sdk: ModuleType | None = None, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        max_force_N = positive("PhantomMaster", "max_force_N", max_force_N)
        stale_force_s = positive("PhantomMaster", "stale_force_s", stale_force_s)
        m = np.eye(4) if device_to_master is None else np.asarray(device_to_master, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)) or not np.allclose(m[3], (0, 0, 0, 1)):
            raise ConfigError(f"device_to_master must be a finite 4 x 4 homogeneous transform, found {m!r}")
        self.device_to_master = m
        self.max_force_N = float(max_force_N)
        self._stale_ns = int(stale_force_s * 1e9)
        self._clock = clock_ns
        self._hd, hd_callback, haptic_device = _load_sdk(sdk)
        self._force: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._force_ns = 0
        self._snapshot: PhantomSnapshot | None = None
        self.servo_ticks = 0
        self.forces_zeroed_stale = 0
        self._closed = False

        @hd_callback
        def _servo() -> None:  # the vendor's servo thread, 1 kHz
            self._servo_tick()

        self._callback = _servo  # keep a reference: the SDK holds only a C pointer
        self._device = haptic_device(callback=_servo, device_name=device_name, scheduler_type="async")

    def _servo_tick(self) -> None:
        hd = self._hd
        now = self._clock()
        t = hd.get_transform()
        pose = np.array([[t[c][r] for c in range(4)] for r in range(4)], dtype=np.float64)  # column-major in
        j, g = hd.get_joints(), hd.get_gimbals()
        self._snapshot = PhantomSnapshot(now, pose, (j[0], j[1], j[2]), (g[0], g[1], g[2]), int(hd.get_buttons()))
        force = self._force
        if self._closed or now - self._force_ns > self._stale_ns:
            if force != (0.0, 0.0, 0.0) and not self._closed:
                self.forces_zeroed_stale += 1
            force = (0.0, 0.0, 0.0)
        hd.set_force(list(force))
        self.servo_ticks += 1

    # ----------------------------------------------------------------- CRTK
    def measured_cp(self) -> NDArray[np.float64]:
        """Stylus pose in the master frame, 4 × 4, mm (raises until the first servo tick)."""
        snap = self._snapshot
        if snap is None:
            raise ConfigError("the Phantom has not reported a pose yet (is the servo loop running?)")
        return self.device_to_master @ snap.pose_in_device

    def measured_js(self) -> NDArray[np.float64]:
        """Joint angles (3) then gimbal angles (3), rad."""
        snap = self._snapshot
        if snap is None:
            raise ConfigError("the Phantom has not reported its joints yet")
        return np.array(snap.joints_rad + snap.gimbals_rad)

    @property
    def buttons(self) -> int:
        """The stylus buttons (bit 0: button 1, bit 1: button 2); 0 before the first tick."""
        snap = self._snapshot
        return 0 if snap is None else snap.buttons

    def servo_cf(self, force_N: ArrayLike) -> None:
        """Set the force on the hand, N, in the master frame (clamped to ``max_force_N``).

        Non-finite input sets zero force (never a NaN to the motors).
        """
        f = np.asarray(force_N, dtype=np.float64).reshape(3)
        f_dev = self.device_to_master[:3, :3].T @ f  # a rotation: its inverse is its transpose
        if not np.all(np.isfinite(f_dev)):
            f_dev = np.zeros(3)
        norm = float(np.linalg.norm(f_dev))
        if norm > self.max_force_N:
            f_dev *= self.max_force_N / norm
        self._force = (float(f_dev[0]), float(f_dev[1]), float(f_dev[2]))
        self._force_ns = self._clock()

    def close(self) -> None:
        """Zero the force and stop the device (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._force = (0.0, 0.0, 0.0)
        self._device.close()

    def __enter__(self) -> PhantomMaster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
