"""The Phantom adapter's logic against a stand-in of the pyOpenHaptics API (no device, no SDK)."""

from __future__ import annotations

import types

import numpy as np
import pytest

from telesurg.errors import ConfigError
from telesurg.teleop._phantom import PhantomMaster


class FakeSDK:
    """The three parts of pyOpenHaptics the adapter uses; the test runs the servo ticks."""

    def __init__(self) -> None:
        self.transform = [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [10.0, -20.0, 30.0, 1.0]]  # column-major
        self.forces: list[list[float]] = []
        self.callback = None
        self.closed = False
        sdk = self

        class HD:
            @staticmethod
            def get_transform():  # noqa: ANN205
                return sdk.transform

            @staticmethod
            def get_joints():  # noqa: ANN205
                return (0.1, 0.2, 0.3)

            @staticmethod
            def get_gimbals():  # noqa: ANN205
                return (0.4, 0.5, 0.6)

            @staticmethod
            def get_buttons() -> int:
                return 1

            @staticmethod
            def set_force(f: list[float]) -> None:
                sdk.forces.append(list(f))

        class Device:
            def __init__(self, callback, device_name: str, scheduler_type: str) -> None:  # noqa: ANN001
                sdk.callback = callback

            def close(self) -> None:
                sdk.closed = True

        self.module = types.SimpleNamespace(hd=HD, hd_callback=lambda f: f, HapticDevice=Device)

    def servo(self) -> None:
        assert self.callback is not None
        self.callback()


def make(**kw):  # noqa: ANN003, ANN201
    sdk = FakeSDK()
    clock = {"t": 0}
    dev = PhantomMaster(sdk=sdk.module, clock_ns=lambda: clock["t"], **kw)  # type: ignore[arg-type]
    return dev, sdk, clock


def test_pose_joints_buttons_from_the_servo_thread() -> None:
    dev, sdk, _ = make()
    with pytest.raises(ConfigError, match="not reported"):
        dev.measured_cp()
    sdk.servo()
    pose = dev.measured_cp()
    assert np.allclose(pose[:3, 3], (10.0, -20.0, 30.0)) and np.allclose(pose[:3, :3], np.eye(3))
    assert np.allclose(dev.measured_js(), (0.1, 0.2, 0.3, 0.4, 0.5, 0.6))
    assert dev.buttons == 1


def test_force_clamped_in_device_frame_and_never_nan() -> None:
    rot = np.eye(4)
    rot[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # device x is master y
    dev, sdk, _ = make(device_to_master=rot, max_force_N=5.0)
    dev.servo_cf([0.0, 3.0, 0.0])
    sdk.servo()
    assert np.allclose(sdk.forces[-1], (3.0, 0.0, 0.0))
    dev.servo_cf([30.0, 40.0, 0.0])
    sdk.servo()
    assert np.linalg.norm(sdk.forces[-1]) == pytest.approx(5.0)
    dev.servo_cf([np.nan, 1.0, 0.0])
    sdk.servo()
    assert sdk.forces[-1] == [0.0, 0.0, 0.0]


def test_stale_force_is_zeroed_and_close_zeroes() -> None:
    dev, sdk, clock = make(stale_force_s=0.05)
    dev.servo_cf([1.0, 0.0, 0.0])
    clock["t"] = 40_000_000
    sdk.servo()
    assert sdk.forces[-1] == [1.0, 0.0, 0.0]
    clock["t"] = 60_000_000  # the station stalled: no refresh for 60 ms
    sdk.servo()
    assert sdk.forces[-1] == [0.0, 0.0, 0.0] and dev.forces_zeroed_stale == 1
    dev.servo_cf([1.0, 0.0, 0.0])
    dev.close()
    sdk.servo()
    assert sdk.forces[-1] == [0.0, 0.0, 0.0] and sdk.closed


def test_missing_sdk_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match=r"telesurg\[phantom\]"):
        PhantomMaster()


@pytest.mark.parametrize("kw", [{"max_force_N": 0.0}, {"max_force_N": float("nan")}, {"stale_force_s": 0.0},
                                {"device_to_master": np.ones((4, 4))}])
def test_bad_parameters(kw: dict) -> None:
    sdk = FakeSDK()
    with pytest.raises(ConfigError):
        PhantomMaster(sdk=sdk.module, **kw)  # type: ignore[arg-type]
