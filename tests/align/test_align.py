"""Alignment: contact, depth, retractions, DTW, deviation, punctures."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg.align import advancing_front, align_demos, band_width, detect_contact, dtw_align
from telesurg.data import Demonstration
from telesurg.errors import ConfigError, DataError

RATE_HZ = 1000.0


def make_demo(demo_id: str, rng: np.random.Generator, *, skin_z_mm: float = 0.0, speed_mm_per_s: float = 8.0,
              puncture_mm: float = 12.0, retract: bool = False, lateral_mm_per_mm=(0.05, -0.02)) -> Demonstration:
    """A piecewise force profile: 0 above the skin, a ramp to a puncture, a drop, friction after."""
    t = np.arange(0.0, 7.0, 1.0 / RATE_HZ)
    z = skin_z_mm - 10.0 + speed_mm_per_s * t
    if retract:  # back off 3 mm around t = 4 s and come back
        bump = np.clip(1.0 - np.abs(t - 4.0) / 0.5, 0.0, None) * 3.0 * 0.5 / 0.5
        z = z - np.minimum(bump * 4.0, speed_mm_per_s * 0.6)
    d = np.clip(z - skin_z_mm, 0.0, None)
    fz = np.where(d < puncture_mm, 4.0 * d, 10.0 + 0.3 * d) * (d > 0)
    fz = fz + rng.normal(0.0, 0.05, t.size)
    force = np.column_stack([rng.normal(0, 0.05, t.size), rng.normal(0, 0.05, t.size), fz])
    pos = np.column_stack([lateral_mm_per_mm[0] * d + 3.0, lateral_mm_per_mm[1] * d - 1.0, z])
    return Demonstration(demo_id, t, pos, force, np.zeros((t.size, 3)))


def test_contact_found_where_force_starts_to_rise() -> None:
    rng = np.random.default_rng(0)
    demo = make_demo("a", rng, skin_z_mm=4.0)
    c = detect_contact(demo.force_N[:, 2])
    true_c = int(np.argmax(demo.position_mm[:, 2] > 4.0))
    # the rise is 4 N/mm at 8 mm/s: 3 noise std (0.15 N) is crossed within ~5 samples of contact
    assert abs(c - true_c) <= 6
    with pytest.raises(DataError, match="never touched"):
        detect_contact(np.zeros(500))


def test_advancing_front_is_strictly_increasing() -> None:
    d = np.array([0.0, 1.0, 2.0, 1.5, 1.8, 2.0, 2.5, 3.0, 2.9, 3.1])
    mask = advancing_front(d)
    np.testing.assert_array_equal(mask, [True, True, True, False, False, False, True, True, False, True])
    assert np.all(np.diff(d[mask]) > 0)


def test_retractions_are_handled_and_counted() -> None:
    rng = np.random.default_rng(1)
    demos = [make_demo(str(i), rng, retract=(i == 1)) for i in range(3)]
    al = align_demos(demos)
    r = al.demos[1]
    assert r.profile.n_retraction_samples > 100
    assert al.demos[0].profile.n_retraction_samples < 5
    assert np.all(np.diff(r.depth_mm) > 0)
    assert np.all(np.isfinite(r.force_N))


def test_spatial_alignment_recovers_known_lateral_offsets() -> None:
    """Three insertions with known lateral drifts (mm per mm of depth) and different depth ranges: the
    lateral position relative to the entry point, the mean trajectory over the demos that reach each depth
    and each demo's deviation from it are the known lines."""
    rng = np.random.default_rng(2)
    slopes = np.array([(0.05, -0.02), (0.10, 0.0), (0.0, -0.04)])
    speeds = (8.0, 7.0, 6.0)  # 7 s each: 46, 39 and 32 mm past the skin
    demos = [make_demo(str(i), rng, skin_z_mm=2.0 * i, speed_mm_per_s=v, lateral_mm_per_mm=tuple(s))
             for i, (s, v) in enumerate(zip(slopes, speeds, strict=True))]
    al = align_demos(demos, grid_step_mm=0.5)
    sizes = np.array([a.depth_mm.size for a in al.demos])
    assert sizes[0] > sizes[1] > sizes[2]  # the mean changes where the shallower demos end
    k = np.arange(sizes.max())
    reach = sizes[None, :] > k[:, None]  # (depth index, demo): demo reaches that depth
    mean_slope = (reach @ slopes) / reach.sum(axis=1)[:, None]
    # Tolerance: the contact is found within 6 samples (test above), 0.05 mm of depth at 8 mm/s, which moves
    # a lateral line of slope <= 0.1 mm/mm by <= 0.005 mm; a deviation is the difference of two such.
    np.testing.assert_allclose(al.mean_lateral_mm, mean_slope * al.depth_grid_mm[:, None], atol=0.005)
    for a, s in zip(al.demos, slopes, strict=True):
        d = a.depth_mm[:, None]
        np.testing.assert_allclose(a.lateral_mm, s * d, atol=0.005)
        np.testing.assert_allclose(a.deviation_mm, (s - mean_slope[: d.size]) * d, atol=0.01)
    np.testing.assert_array_equal(al.stacked("deviation")[:, :2], np.vstack([a.deviation_mm for a in al.demos]))


def test_dtw_aligns_time_warped_copies_onto_the_reference() -> None:
    """Copies of one smooth profile under different monotone warps and lengths: every copy warped onto the
    reference coincides with the reference, to within one sample's change of the profile (DTW matches
    samples, it does not interpolate between them); so does the template."""
    def profile(u: np.ndarray) -> np.ndarray:
        return 10.0 * u + 8.0 * np.exp(-0.5 * ((u - 0.6) / 0.08) ** 2) + 3.0 * np.sin(6.0 * u)

    copies = [profile(np.linspace(0.0, 1.0, n) ** a) for n, a in ((300, 0.85), (350, 1.0), (400, 1.2))]
    res = dtw_align(copies, band_fraction=0.1)
    ref = copies[res.reference]
    one_sample = max(float(np.max(np.abs(np.diff(c)))) for c in copies)
    for i, c in enumerate(copies):
        assert res.aligned[i].shape == ref.shape
        assert np.max(np.abs(res.aligned[i] - ref)) <= one_sample, i
        path = res.paths[i]
        assert np.all(np.diff(path, axis=0) >= 0) and tuple(path[0]) == (0, 0)
        assert tuple(path[-1]) == (c.size - 1, ref.size - 1)
    assert np.max(np.abs(res.template - ref)) <= one_sample
    # without warping (each copy stretched linearly onto the reference's length) the copies do not coincide
    stretched = [np.interp(np.linspace(0, 1, ref.size), np.linspace(0, 1, c.size), c) for c in copies]
    assert max(np.max(np.abs(s - ref)) for s in stretched) > 5.0 * one_sample


def test_punctures_detected_at_their_depth() -> None:
    rng = np.random.default_rng(3)
    demos = [make_demo(str(i), rng, puncture_mm=p) for i, p in enumerate((10.0, 12.0, 14.0))]
    al = align_demos(demos)
    for a, p in zip(al.demos, (10.0, 12.0, 14.0), strict=True):
        assert len(a.punctures) == 1
        assert a.punctures[0].depth_mm == pytest.approx(p, abs=0.3)
        assert a.punctures[0].drop_N > 25.0


def test_dtw_recovers_a_shift() -> None:
    x = np.linspace(0, 40, 401)
    base = lambda c: np.exp(-0.5 * ((x - c) / 2.0) ** 2)  # noqa: E731
    profiles = [base(18.0), base(20.0), base(22.0)]
    res = dtw_align(profiles, band_fraction=0.1)
    assert res.reference == 1
    # the peak of profile 0 (index 180) is matched to the reference peak (index 200)
    assert abs(res.reference_index(0, 180) - 200) <= 2
    assert abs(res.reference_index(2, 220) - 200) <= 2
    # aligned profiles peak together; the plain mean would be lower and wider
    assert res.template.max() > 0.95
    assert np.mean(profiles, axis=0).max() < 0.85


def test_band_width_admits_a_path() -> None:
    assert band_width(100, 150, 0.1) == 51
    assert band_width(100, 100, 0.1) == 10
    with pytest.raises(ConfigError, match="band_fraction"):
        dtw_align([np.zeros(5)], band_fraction=0.0)


def test_too_shallow_demo_is_named() -> None:
    rng = np.random.default_rng(4)
    shallow = make_demo("shallow", rng)
    t = shallow.t_s[:1300]  # stops ~3 mm after contact
    d = Demonstration("shallow", t, shallow.position_mm[:1300], shallow.force_N[:1300], shallow.torque_Nm[:1300])
    with pytest.raises(DataError, match="demo shallow.*penetrates only"):
        align_demos([make_demo("ok", rng), d])
