"""The master's rendering and the PED assistance (eqs. 13-15): zero inside the expert band, K P_n outside,
the depth wall, limits; the 1 kHz path and the checked one are one arithmetic."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

import telesurg.haptics as haptics
from telesurg.errors import ConfigError
from telesurg.haptics import (
    AssistanceParams,
    FeedbackMode,
    ForceScaling,
    HapticRenderer,
    PEDAssistance,
    band_excess,
)
from telesurg.kinematics import PHANTOM_PREMIUM_1_5

ZERO3 = [0.0, 0.0, 0.0]


def _inside_state(assistance: PEDAssistance, depth_mm: float) -> dict:
    """A slave state exactly on the expert means at ``depth_mm``."""
    buf = assistance.query_unchecked(depth_mm).copy()
    model = assistance.model
    return {
        "force_N": model.unpack(buf, "force")[0].copy(),
        "torque_Nm": model.unpack(buf, "torque")[0].copy(),
        "depth_mm": depth_mm,
        "deviation_mm": model.unpack(buf, "deviation")[0].copy(),
        "in_tissue": True,
        "master_velocity_mm_per_s": ZERO3,
    }


def _peda(assistance: PEDAssistance, **params: float) -> HapticRenderer:
    a = assistance if not params else PEDAssistance(assistance.model, AssistanceParams(**params))
    return HapticRenderer("PEDA", assistance=a)


def test_public_names_are_listed() -> None:
    public = {n for n, v in vars(haptics).items() if not n.startswith("_") and not isinstance(v, type(sys))}
    assert set(haptics.__all__) == public - {"annotations"}


def test_band_excess_is_eq_13() -> None:
    mean = np.array([0.0, 10.0, -5.0])
    std = np.array([1.0, 2.0, 0.5])
    inside = band_excess([1.9, 13.9, -5.9], mean, std, 2.0)
    np.testing.assert_array_equal(inside, 0.0)
    out = band_excess([3.0, 4.0, -4.0], mean, std, 2.0)  # above, below, above
    np.testing.assert_allclose(out, [2.0 - 3.0, 6.0 - 4.0, -4.0 - (-4.0)])
    with pytest.raises(ConfigError):
        band_excess([0.0], [0.0], [-1.0], 2.0)


@pytest.mark.parametrize("depth_mm", [2.0, 12.0, 25.0, 38.0])
def test_assistance_is_zero_inside_the_band(assistance: PEDAssistance, depth_mm: float) -> None:
    state = _inside_state(assistance, depth_mm)
    peda = _peda(assistance).render(**state)
    ha = HapticRenderer("HA").render(**state)
    np.testing.assert_array_equal(peda.assistance_force_N, 0.0)
    np.testing.assert_array_equal(peda.assistance_torque_Nm, 0.0)
    assert not (peda.deviation_band or peda.force_band or peda.torque_band or peda.depth_wall)
    np.testing.assert_allclose(peda.force_N, ha.force_N, atol=1e-15)
    np.testing.assert_allclose(peda.torque_Nm, ha.torque_Nm, atol=1e-15)


def test_assistance_grows_with_k_outside_the_band(assistance: PEDAssistance) -> None:
    depth = 20.0
    band = assistance.band(depth)
    lo, hi = band.deviation_mm
    excess_mm = 0.7
    state = _inside_state(assistance, depth)
    state["deviation_mm"] = np.array([hi[0] + excess_mm, 0.5 * (lo[1] + hi[1])])
    ms = AssistanceParams().motion_scale
    forces = []
    for k in (0.1, 0.25, 0.5):
        out = _peda(assistance, stiffness_N_per_mm=k).render(**state)
        assert out.deviation_band
        # K P_n in master units, pulling back towards the band (-x); nothing along y.
        assert out.assistance_force_N[0] == pytest.approx(-k * excess_mm / ms, rel=1e-9)
        assert out.assistance_force_N[1] == pytest.approx(0.0, abs=1e-12)
        forces.append(out.assistance_force_N[0])
    assert forces[0] > forces[1] > forces[2]  # more negative with K
    # and with the excess
    state["deviation_mm"][0] = hi[0] + 2 * excess_mm
    out = _peda(assistance).render(**state)
    assert out.assistance_force_N[0] == pytest.approx(-0.5 * 2 * excess_mm / ms, rel=1e-9)


def test_force_band_resists_excess_but_never_pulls_into_the_patient(assistance: PEDAssistance) -> None:
    depth = 30.0
    band = assistance.band(depth)
    state = _inside_state(assistance, depth)
    s_f = ForceScaling().force_scale
    state["force_N"][2] = band.force_N[1][2] + 10.0  # 10 N above the band
    out = _peda(assistance).render(**state)
    assert out.force_band
    assert out.assistance_force_N[2] == pytest.approx(-0.5 * s_f * 10.0, rel=1e-9)
    state["force_N"][2] = band.force_N[0][2] - 10.0  # below the band: no pull inwards
    out = _peda(assistance).render(**state)
    assert out.assistance_force_N[2] <= 0.0


def test_depth_wall_acts_beyond_45_mm(assistance: PEDAssistance) -> None:
    renderer = _peda(assistance)
    ms = AssistanceParams().motion_scale
    below = renderer.render(ZERO3, ZERO3, 44.9, [0.0, 0.0], False, ZERO3)
    assert not below.depth_wall and below.assistance_force_N[2] == 0.0
    previous = 0.0
    for depth in (45.5, 46.0, 48.0):
        out = renderer.render(ZERO3, ZERO3, depth, [0.0, 0.0], False, ZERO3)
        assert out.depth_wall
        assert out.assistance_force_N[2] == pytest.approx(-0.5 * (depth - 45.0) / ms, rel=1e-9)
        assert out.force_N[2] < previous  # pushes the hand out, more so deeper
        previous = out.force_N[2]
    ha = HapticRenderer("HA").render(ZERO3, ZERO3, 48.0, [0.0, 0.0], False, ZERO3)
    assert ha.force_N[2] == 0.0  # no wall without PED assistance


def test_output_never_exceeds_the_device_limits(assistance: PEDAssistance) -> None:
    rng = np.random.default_rng(3)
    renderers = [HapticRenderer("HA"), _peda(assistance), _peda(assistance, stiffness_N_per_mm=5.0)]
    limit_f = PHANTOM_PREMIUM_1_5.peak_force_N
    limit_t = PHANTOM_PREMIUM_1_5.peak_torque_Nm
    clipped = 0
    for _ in range(400):
        force = rng.normal(0.0, 60.0, 3)
        torque = rng.normal(0.0, 1.0, 3)
        depth = float(rng.uniform(-10.0, 80.0))
        dev = rng.normal(0.0, 15.0, 2)
        vel = rng.normal(0.0, 100.0, 3)
        for r in renderers:
            out = r.render(force, torque, depth, dev, depth > 0, vel, rng.normal(0.0, 2.0, 3))
            assert np.linalg.norm(out.force_N) <= limit_f * (1 + 1e-12)
            assert np.linalg.norm(out.torque_Nm) <= limit_t * (1 + 1e-12)
            clipped += out.force_saturated
    assert clipped > 0  # the cases did reach the limit


def test_modes_na_renders_nothing_and_ha_reflects_the_scaled_reaction() -> None:
    force = np.array([3.0, -2.0, 40.0])
    torque = np.array([0.01, 0.02, 0.1])
    na = HapticRenderer(FeedbackMode.NA).render(force, torque, 20.0, [5.0, 5.0], True, [0.0, 0.0, 3.0])
    np.testing.assert_array_equal(na.force_N, 0.0)
    np.testing.assert_array_equal(na.torque_Nm, 0.0)
    s = ForceScaling()
    ha = HapticRenderer("HA").render(force, torque, 20.0, [5.0, 5.0], True, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(ha.force_N, -s.force_scale * force)
    np.testing.assert_allclose(ha.torque_Nm, -s.torque_scale * torque)
    assert s.force_scale == pytest.approx(8.5 / 75.0)


def test_damping_opposes_the_master_velocity(assistance: PEDAssistance) -> None:
    out = _peda(assistance).render(ZERO3, ZERO3, -5.0, [0.0, 0.0], False, [0.0, 0.0, 100.0])
    assert out.assistance_force_N[2] == pytest.approx(-0.5 * 0.1)  # b = 0.5 N s/m at 0.1 m/s


def test_invalid_configuration_is_rejected(assistance: PEDAssistance) -> None:
    with pytest.raises(ConfigError):
        HapticRenderer("XA")
    with pytest.raises(ConfigError):
        HapticRenderer("PEDA")  # needs the expert model's region
    with pytest.raises(ConfigError):
        AssistanceParams(stiffness_N_per_mm=-1.0)
    with pytest.raises(ConfigError):
        AssistanceParams(max_depth_mm=math.nan)
    with pytest.raises(ConfigError):
        ForceScaling(slave_force_range_N=0.0)
    with pytest.raises(ConfigError):
        HapticRenderer("HA").render([0.0, 0.0], ZERO3, 1.0, [0.0, 0.0], True, ZERO3)
    with pytest.raises(ConfigError):
        assistance.band(math.inf)


def test_packed_inputs_and_output_views_are_the_checked_render(assistance: PEDAssistance) -> None:
    """The 1 kHz path (pack_input, render_into, output_views) and render() are one arithmetic."""
    rng = np.random.default_rng(3)
    checked, fast = _peda(assistance), _peda(assistance)
    inp, out = fast.input_buffer(), fast.output_buffer()
    views = fast.output_views(out)
    motion = np.zeros(haptics.MOTION_SIZE)
    for _ in range(50):
        f, t, v, w, p, a = (rng.normal(0.0, s, 3) for s in (20.0, 0.1, 50.0, 0.5, 10.0, 0.2))
        depth, dev = float(rng.uniform(-5.0, 50.0)), rng.normal(0.0, 3.0, 2)
        ref = checked.render(f, t, depth, dev, True, v, w, p, a)
        motion[:] = np.concatenate([v, w, p, a])
        fast.pack_input(*f, *t, depth, *dev, 1.0, motion, inp)
        fast.render_into(inp, out)
        np.testing.assert_array_equal(views.force_N, ref.force_N)
        np.testing.assert_array_equal(views.torque_Nm, ref.torque_Nm)
        np.testing.assert_array_equal(views.assistance_force_N, ref.assistance_force_N)
        flags = int(views.flags[0])
        assert bool(flags & haptics.FLAG_DEPTH_WALL) == ref.depth_wall
        assert bool(flags & haptics.FLAG_FORCE_SATURATED) == ref.force_saturated
        passive = haptics.FLAG_PASSIVITY_FORCE | haptics.FLAG_PASSIVITY_TORQUE
        assert bool(flags & passive) == ref.passivity_active
    assert checked.energy_J == fast.energy_J
