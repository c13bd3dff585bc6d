"""The live sessions in one process: joined tick by tick with no network, on a simulated clock."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from telesurg._clock import SimClock
from telesurg.errors import ConfigError
from telesurg.link import Button, SafetyState
from telesurg.teleop import SessionLog, Transition, compare_sessions, load_default_model, read_session
from telesurg.teleop._live import DeferredLog, MasterSession, SlaveSession, ladder_summary, live_predictor

_MS = 1_000_000


@pytest.fixture(scope="module")
def model():  # noqa: ANN201
    return load_default_model()


def _pair(model, tmp_path: Path | None = None, **master_kw):  # noqa: ANN001, ANN202
    clock = SimClock(1_000 * _MS)
    logs = {}
    if tmp_path is not None:
        logs = {p: SessionLog(tmp_path / f"{p}.mcap", process=p, clock=clock, fsync=False) for p in ("master", "slave")}
    master = MasterSession(model, np.random.default_rng([7, 2]), operator="expert", log=logs.get("master"),
                           clock=clock, **master_kw)
    slave = SlaveSession(model, np.random.default_rng([7, 0]), log=logs.get("slave"), clock=clock)
    return clock, master, slave


def _run(clock: SimClock, master: MasterSession, slave: SlaveSession, n: int, *, k0: int = 0, state=None,
         drop=lambda k: False):  # noqa: ANN001, ANN202
    """Tick master then slave ``n`` times (each gets the other's last message unless ``drop(k)``)."""
    forces = []
    for k in range(k0, k0 + n):
        t = k * 1e-3
        cmd = master.tick(t, None if drop(k) else state)
        forces.append(master.station.device_force_N.copy())
        state = slave.tick(t, None if drop(k) else cmd) or state
        master.idle(0)
        slave.idle(0)
        clock.advance(_MS)
    return state, np.array(forces)


def test_the_slave_waits_for_a_command_then_engages_without_a_jump(model) -> None:  # noqa: ANN001
    clock, master, slave = _pair(model)
    assert slave.tick(0.0, None) is None and not slave.engaged
    cmd = master.tick(0.0, None)
    state = slave.tick(0.0, cmd)
    assert slave.engaged and state is not None
    tr = slave.supervisor.transitions
    assert [(t.from_state, t.to_state, t.reason) for t in tr] == [
        (SafetyState.IDLE, SafetyState.FRESH, "first command")]
    # engaged on the joints that put the tool on the command: the tip is where the master says
    assert np.hypot(state.x_mm - cmd.x_mm, state.y_mm - cmd.y_mm) < 0.05 and abs(state.depth_mm - cmd.z_mm) < 0.05


def test_a_session_pair_follows_and_its_logs_compare(model, tmp_path: Path) -> None:  # noqa: ANN001
    clock, master, slave = _pair(model, tmp_path)
    _run(clock, master, slave, 3000)
    master.close()
    slave.close()
    s = read_session(tmp_path / "slave.mcap")
    assert s.complete and len(s.of("command")) == 3000 and len(s.of("wrench")) == 3000
    assert len(s.of("joints")) == 150  # every 20th tick
    assert len(s.of("frame_transforms")) == 150 and s.get("/robot_description") is not None
    m = read_session(tmp_path / "master.mcap")
    assert len(m.of("command")) == 3000 and len(m.of("rendered_force")) == 3000
    cmp = compare_sessions(tmp_path / "master.mcap", tmp_path / "slave.mcap")
    # the slave follows the command of the same tick through the IK; no loss: no prediction error at all
    assert cmp["prediction_rms_mm"] < 1e-6
    assert cmp["tracking_rms_mm"] < 0.05
    # the master renders what the slave sensed one tick earlier (the master runs first in a tick)
    assert cmp["force_rms_N"] < 0.5
    assert slave.summary()["safety"][0]["reason"] == "first command"


def test_a_lost_link_fades_the_force_out_and_back_in_without_a_step(model) -> None:  # noqa: ANN001
    clock, master, slave = _pair(model)
    state, f = _run(clock, master, slave, 7000)  # the expert is pressing on the skin by 7 s
    before = np.linalg.norm(f[-1])
    assert before > 0.5, "the expert should be in contact by now"
    lost = range(7000, 7100)
    state, f = _run(clock, master, slave, 200, k0=7000, state=state, drop=lambda k: k in lost)
    norm = np.linalg.norm(f, axis=1)
    # full force through 30 ms (the predictor's stretch), zero from 30 + 15 ms on
    assert norm[:29].min() > 0.2 * before
    assert np.all(norm[46:100] == 0.0)
    # back in at dt / fade_s per tick: the largest tick-to-tick change is the fade step of the force
    step = np.abs(np.diff(norm[95:200]))
    assert step.max() <= norm[95:200].max() * (1e-3 / 0.015) + 0.2
    assert master.station.feedback_gain == 1.0
    assert slave.supervisor.state in (SafetyState.HOLD, SafetyState.FAULT, SafetyState.FRESH)


def test_a_rearm_request_holds_the_bit_for_the_given_ticks(model) -> None:  # noqa: ANN001
    _, master, _ = _pair(model)
    master.request_rearm(3)
    bits = [bool(master.tick(k * 1e-3, None).buttons & Button.REARM) for k in range(5)]
    assert bits == [True, True, True, False, False]


def test_ladder_summary_keeps_the_rungs_and_counts_the_flicker() -> None:
    F, P, H = SafetyState.FRESH, SafetyState.PREDICTING, SafetyState.HOLD
    trs = [Transition(0.0, SafetyState.IDLE, F, "first command"), Transition(1.0, F, P, "command stale"),
           Transition(1.004, P, F, "fresh command"), Transition(2.0, F, P, "command stale"),
           Transition(2.049, P, H, "prediction horizon exceeded")]
    out = ladder_summary(trs)
    assert [t["to"] for t in out["safety"]] == ["FRESH", "HOLD"]
    assert out["predicting"]["episodes"] == 2
    assert out["predicting"]["longest_s"] == pytest.approx(0.049)


def test_deferred_log_writes_in_idle_time_and_never_falls_behind_forever(tmp_path: Path) -> None:
    clock = SimClock(0)
    log = SessionLog(tmp_path / "d.mcap", process="slave", clock=clock, fsync=False)
    d = DeferredLog(log, clock, min_per_drain=2)
    for k in range(5):
        d.put(log.wrench, k * _MS, (0.0, 0.0, float(k)), (0.0, 0.0, 0.0), 1.0)
    d.drain(until_ns=-1)  # no idle time left: the minimum only
    assert log.messages_written == 2
    d.drain(until_ns=10**12)
    assert log.messages_written == 5 and d.max_pending == 5
    d.close()
    assert read_session(tmp_path / "d.mcap").of("wrench").column("force_N")[:, 2].tolist() == [0, 1, 2, 3, 4]


def test_live_predictor_names() -> None:
    assert type(live_predictor("position", "ped", load_default_model())).__name__ == "PEDPositionPredictor"
    with pytest.raises(ConfigError, match="--predictor"):
        live_predictor("force", "linear", load_default_model())
    with pytest.raises(ConfigError, match="kind"):
        live_predictor("torque", "hold", load_default_model())
