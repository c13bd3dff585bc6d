"""The hand's task state machine and drift/tremor that the demonstrations' operator and the tele-operator share."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from telesurg.sim import DriftAndTremor, InsertionTask, TaskPhase, sample_expert, sample_novice

DT = 1e-3


def _task(**changes: float) -> InsertionTask:
    technique = dataclasses.replace(sample_novice(np.random.default_rng(4)), **changes)
    return InsertionTask(technique, 1.0, DT, -15.0, 0.3, 1.1)


def test_pressing_starts_at_the_approach_speed_and_blends_into_the_press_speed() -> None:
    task = _task(hesitation_amplitude=0.0)
    task.touch(2.0, 0.6)
    tech = task.technique
    assert task.phase is TaskPhase.PRESS and task.f_peak == 0.6
    assert task.press_speed(2.0) == pytest.approx(tech.approach_speed_mm_per_s)
    assert task.press_speed(2.25) == pytest.approx(tech.press_speed_mm_per_s)
    assert task.press_speed(5.0) == pytest.approx(tech.press_speed_mm_per_s)


def test_a_pop_is_a_drop_of_40_percent_from_a_peak_of_twice_the_threshold() -> None:
    task = _task()
    task.touch(0.0, 0.0)
    assert not any(task.felt_pop(f) for f in (0.5, 1.0, 1.5, 1.9))  # rising: the peak follows
    assert task.f_peak == 1.9
    assert not task.felt_pop(1.5)  # peak below 2 x 1 N: no pop
    assert not task.felt_pop(3.0) and task.f_peak == 3.0
    assert not task.felt_pop(1.9)  # 1.1 N < 40 % of 3 N
    assert task.felt_pop(1.7)  # 1.3 N >= max(1 N, 1.2 N)
    assert task.f_peak == 3.0  # left for the caller to read


def test_arrest_hold_retract_final_hold_done() -> None:
    task = _task(hold_s=0.5, retraction_mm=2.0, retraction_speed_mm_per_s=4.0)
    task.touch(0.0, 0.0)
    task.arrest(1.0, 12.5)
    assert task.phase is TaskPhase.HOLD and task.z_ref == 12.5 and task.t_arrest == 1.0
    phases, speeds = [], []
    for k in range(1, 2000):
        t = 1.0 + k * DT
        speeds.append(task.after_arrest(t, 99.0))
        phases.append(task.phase)
        if task.done:
            break
    assert phases[0] is TaskPhase.HOLD and task.done
    first = {p: phases.index(p) for p in (TaskPhase.RETRACT, TaskPhase.FINAL_HOLD, TaskPhase.DONE)}
    assert first[TaskPhase.RETRACT] == pytest.approx(500, abs=1)  # hold_s
    assert first[TaskPhase.FINAL_HOLD] - first[TaskPhase.RETRACT] == pytest.approx(500, abs=1)  # 2 mm at 4 mm/s
    assert first[TaskPhase.DONE] - first[TaskPhase.FINAL_HOLD] == pytest.approx(300, abs=1)  # 0.3 s
    retracting = [v for v, p in zip(speeds, phases, strict=True) if p is TaskPhase.RETRACT]
    assert set(retracting) == {-4.0}
    assert all(v == 0.0 for v, p in zip(speeds, phases, strict=True) if p is TaskPhase.HOLD)
    assert speeds[first[TaskPhase.FINAL_HOLD]] == 0.0  # the end of the retraction stops the hand
    # In the final hold the callers aim at 0 themselves; the task leaves their speed as it is.
    assert set(speeds[first[TaskPhase.FINAL_HOLD] + 1 :]) == {99.0}


def test_twist_fades_in_after_contact_and_out_after_the_arrest() -> None:
    task = _task(twist_amplitude_rad=0.2, twist_frequency_hz=1.0)
    assert task.twist(1.0) == (0.0, 0.0)  # no contact yet
    task.touch(1.0, 0.0)
    roll, rate = task.twist(1.0 + 1e-6)
    assert abs(roll) < 1e-6 and abs(rate) < 1e-4  # starts from zero
    t = np.arange(1.3, 3.0, DT)  # faded in: the rate is the roll's derivative
    rolls = np.array([task.twist(s)[0] for s in t])
    rates = np.array([task.twist(s)[1] for s in t])
    np.testing.assert_allclose(np.diff(rolls) / DT, 0.5 * (rates[1:] + rates[:-1]), atol=1e-3)
    task.arrest(3.0, 0.0)
    assert task.twist(3.0 + 0.31) == (0.0, 0.0)


def test_drift_starts_at_zero_and_the_tremor_has_the_technique_amplitude() -> None:
    technique = sample_expert(np.random.default_rng(9))
    wander = DriftAndTremor(technique, np.random.default_rng(10), 1 << 16, DT)
    tremor = wander.tremor()
    assert tremor.shape == (1 << 16, 3)
    rms = float(np.sqrt(np.mean(tremor**2)))
    assert rms == pytest.approx(technique.tremor_amplitude_mm / math.sqrt(2.0), rel=0.1)
    x, y = wander.lateral(np.arange(4) * DT, np.zeros((4, 3)))
    assert abs(x[0]) < 1e-12 and abs(y[0]) < 1e-12
    assert max(abs(v) for v in x + y) < 2.0 * technique.drift_amplitude_mm
