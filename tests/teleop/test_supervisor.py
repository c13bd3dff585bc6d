"""The safety supervisor on simulated time: every transition, its reason and its tick, and invariants.

The rig is a perfect position servo: the measured tip becomes the target the
supervisor (or the guarded prediction) issued, and the measured depth is the
tip's z unless a test overrides it.  Ticks are 1 ms apart from t = 1 ms (the
supervisor is reset at t = 0).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from telesurg.errors import ConfigError, SafetyError
from telesurg.link import SafetyState
from telesurg.teleop._supervisor import Supervisor, SupervisorOutput, SupervisorParams, Transition

MS = 1_000_000
S = SafetyState
START_MM = (0.0, 0.0, 10.0)


class Rig:
    """A supervisor driving a perfect servo, one 1 ms tick per call."""

    def __init__(self, tip_mm: tuple[float, float, float] = START_MM, *, history: int = 100_000, **params: Any) -> None:
        self.sup = Supervisor(SupervisorParams(**params), history=history)
        self.t = 0
        self.sup.reset(0)
        self.tip = np.array(tip_mm, dtype=float)
        self.force = np.zeros(3)
        self.joints_ok = True
        self.depth: float | None = None  # None: the tip's z
        self.follow = True
        self.last: SupervisorOutput | None = None

    def tick(
        self,
        cmd: Any = None,
        *,
        rearm: bool = False,
        estop: bool = False,
        bye: bool = False,
        predict: Any = None,
        dt_ns: int = MS,
    ) -> SupervisorOutput:
        self.t += dt_ns
        out = self.sup.step(
            self.t,
            None if cmd is None else np.asarray(cmd, dtype=float),
            rearm=rearm,
            estop=estop,
            tip_mm=self.tip,
            depth_mm=float(self.tip[2]) if self.depth is None else self.depth,
            force_N=self.force,
            joints_ok=self.joints_ok,
            bye=bye,
        )
        target = out.target_mm
        if out.use_prediction and predict is not None:
            target = self.sup.guard_prediction(np.asarray(predict, dtype=float))
        if target is not None and self.follow:
            self.tip = target.copy()
        self.last = out
        return out

    def hold_still(self, n: int, **kw: Any) -> SupervisorOutput:
        """``n`` ticks commanding the tip where it is."""
        out = self.last
        for _ in range(n):
            out = self.tick(self.tip.copy(), **kw)
        assert out is not None
        return out

    def silent(self, n: int) -> SupervisorOutput:
        out = self.last
        for _ in range(n):
            out = self.tick()
        assert out is not None
        return out

    def engaged(self) -> Rig:
        out = self.tick(self.tip.copy())
        assert out.state is S.FRESH
        return self

    def reasons(self) -> list[tuple[SafetyState, SafetyState, str]]:
        return [(t.from_state, t.to_state, t.reason) for t in self.sup.transitions]


def ms(tr: Transition) -> int:
    """A transition's tick, ms (exact on the 1 ms grid)."""
    return round(tr.t_s * 1e3)


# -- parameters ------------------------------------------------------------------------------------


def test_default_parameters() -> None:
    p = SupervisorParams()
    assert (p.fresh_s, p.hold_after_s, p.retract_after_s) == (0.002, 0.050, 0.5)
    assert (p.retract_speed_mm_per_s, p.retract_to_depth_mm) == (5.0, 0.0)
    assert (p.depth_limit_mm, p.depth_margin_mm, p.force_limit_N, p.max_speed_mm_per_s) == (45.0, 1.0, 80.0, 100.0)
    assert (p.resume_tolerance_mm, p.rearm_tolerance_mm, p.rearm_fresh_s) == (2.0, 2.0, 0.1)
    assert json.loads(json.dumps(p.to_dict())) == p.to_dict()


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"fresh_s": 0.0}, "fresh_s"),
        ({"fresh_s": float("nan")}, "fresh_s"),
        ({"hold_after_s": "0.05"}, "hold_after_s"),
        ({"hold_after_s": True}, "hold_after_s"),
        ({"hold_after_s": 0.001}, "fresh_s < hold_after_s"),
        ({"retract_after_s": 0.05}, "hold_after_s < retract_after_s"),
        ({"retract_speed_mm_per_s": -5.0}, "retract_speed_mm_per_s"),
        ({"depth_limit_mm": 0.0}, "depth_limit_mm"),
        ({"depth_margin_mm": -1.0}, "depth_margin_mm"),
        ({"force_limit_N": float("inf")}, "force_limit_N"),
        ({"max_speed_mm_per_s": 0.0}, "max_speed_mm_per_s"),
        ({"resume_tolerance_mm": 0.0}, "resume_tolerance_mm"),
        ({"rearm_tolerance_mm": -2.0}, "rearm_tolerance_mm"),
        ({"rearm_fresh_s": -0.1}, "rearm_fresh_s"),
        ({"retract_to_depth_mm": 45.0}, "retract_to_depth_mm"),
        ({"retract_to_depth_mm": -200.0}, "retract_to_depth_mm"),
        ({"workspace_min_mm": (0.0, 0.0)}, "workspace_min_mm"),
        ({"workspace_min_mm": 3.0}, "workspace_min_mm"),
        ({"workspace_max_mm": (50.0, float("nan"), 50.0)}, "workspace_max_mm[1]"),
        ({"workspace_min_mm": (60.0, -50.0, -100.0)}, "workspace_min_mm[0]"),
        ({"workspace_max_mm": (50.0, 50.0, 40.0)}, "workspace_max_mm[2] must be >= depth_limit_mm"),
    ],
)
def test_invalid_parameters_name_the_field(kw: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        SupervisorParams(**kw)


def test_supervisor_arguments_are_checked() -> None:
    with pytest.raises(ConfigError, match="SupervisorParams"):
        Supervisor({"fresh_s": 0.002})  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="history"):
        Supervisor(history=0)


def test_workspace_given_as_integers_is_stored_as_floats() -> None:
    p = SupervisorParams(workspace_min_mm=(-10, -10, -20))
    assert p.workspace_min_mm == (-10.0, -10.0, -20.0)
    assert all(type(v) is float for v in p.workspace_min_mm)


# -- calling contract ----------------------------------------------------------------------------


def test_step_needs_reset_and_time_never_goes_back() -> None:
    sup = Supervisor()
    z = np.zeros(3)
    kw: dict[str, Any] = {"rearm": False, "estop": False, "tip_mm": z, "depth_mm": 0.0, "force_N": z, "joints_ok": True}
    with pytest.raises(SafetyError, match="reset"):
        sup.step(0, None, **kw)
    sup.reset(10 * MS)
    sup.step(10 * MS, None, **kw)  # the reset's own instant is a valid first tick
    sup.step(10 * MS, None, **kw)  # a repeated instant is not an error (dt = 0: nothing moves)
    with pytest.raises(SafetyError, match="backwards"):
        sup.step(9 * MS, None, **kw)


def test_target_is_read_only_and_copied_by_the_caller() -> None:
    rig = Rig().engaged()
    out = rig.tick(rig.tip + [0.0, 0.0, 0.05])
    assert out.target_mm is not None
    with pytest.raises(ValueError, match="read-only"):
        out.target_mm[0] = 1.0


# -- IDLE and engaging -------------------------------------------------------------------------------


def test_idle_holds_the_tip_and_has_no_ladder() -> None:
    rig = Rig()
    for _ in range(1000):  # a second without commands: nothing happens before the first command
        out = rig.tick()
        assert out.state is S.IDLE and not out.use_prediction and out.transition is None
        assert out.target_mm is not None and out.target_mm.tolist() == list(START_MM)
        assert out.horizon_s == math.inf
    assert rig.sup.transitions == []


def test_first_command_engages_only_near_the_tip() -> None:
    rig = Rig()
    out = rig.tick([0.0, 0.0, 12.5])  # 2.5 mm from the tip > rearm_tolerance_mm
    assert out.state is S.IDLE and rig.sup.rejected_commands["far from tip"] == 1
    out = rig.tick([0.0, 1.5, 11.0])  # 1.8 mm: engage, then the limiter takes the arm there at 100 mm/s
    assert out.state is S.FRESH and out.transition is not None
    tr = out.transition
    assert (tr.from_state, tr.to_state, tr.reason) == (S.IDLE, S.FRESH, "first command")
    assert ms(out.transition) == 2 and out.horizon_s == 0.0
    assert np.linalg.norm(rig.tip - START_MM) == pytest.approx(0.1)
    for _ in range(17):  # 1.803 mm at 0.1 mm per tick: 19 ticks
        out = rig.tick([0.0, 1.5, 11.0])
        assert rig.tip.tolist() != [0.0, 1.5, 11.0]
    rig.tick([0.0, 1.5, 11.0])
    assert rig.tip.tolist() == [0.0, 1.5, 11.0]


# -- the ladder, tick by tick --------------------------------------------------------------------------


def test_ladder_timing_on_the_tick_grid() -> None:
    rig = Rig().engaged()  # last (and first) command at t = 1 ms
    seen = {}
    for k in range(2, 520):
        out = rig.tick()
        seen[k] = out
        assert out.horizon_s == pytest.approx((k - 1) * 1e-3, abs=1e-12)
    assert seen[2].state is S.FRESH and seen[2].target_mm is not None  # one lost packet: the last command
    assert all(seen[k].state is S.PREDICTING for k in range(3, 52))
    assert all(seen[k].use_prediction and seen[k].target_mm is None for k in range(3, 52))
    assert all(seen[k].state is S.HOLD for k in range(52, 502))
    assert all(seen[k].state is S.RETRACT for k in range(502, 520))
    trs = rig.sup.transitions
    assert [(t.from_state, t.to_state, t.reason, ms(t)) for t in trs] == [
        (S.IDLE, S.FRESH, "first command", 1),
        (S.FRESH, S.PREDICTING, "command stale", 3),  # gap 2 ms = fresh_s
        (S.PREDICTING, S.HOLD, "prediction horizon exceeded", 52),  # gap 51 ms > hold_after_s
        (S.HOLD, S.RETRACT, "link lost", 502),  # gap 501 ms > retract_after_s
    ]
    assert trs[1].detail == "gap 2.000 ms"


def test_fresh_s_of_one_tick_predicts_every_lost_packet() -> None:
    rig = Rig(fresh_s=0.001).engaged()
    assert rig.tick().state is S.PREDICTING


def test_a_stall_skips_rungs() -> None:
    rig = Rig().engaged()
    out = rig.tick(dt_ns=60 * MS)
    assert (out.state, out.transition and out.transition.reason) == (S.HOLD, "prediction horizon exceeded")
    out = rig.tick(dt_ns=600 * MS)
    assert (out.state, out.transition and out.transition.reason) == (S.RETRACT, "link lost")


@pytest.mark.parametrize("gap_ms", [1, 2, 3, 10, 25, 50])
def test_gaps_up_to_the_horizon_never_reach_hold(gap_ms: int) -> None:
    rig = Rig().engaged()
    states = set()
    for _ in range(20):
        states |= {rig.tick(dt_ns=gap_ms * MS).state}  # a command after every gap of gap_ms
        states |= {rig.tick(rig.tip.copy()).state}
    assert states <= {S.FRESH, S.PREDICTING}
    assert all(t.to_state in (S.FRESH, S.PREDICTING) for t in rig.sup.transitions)


def test_random_stalls_up_to_25_ms_never_reach_hold() -> None:
    rng = np.random.default_rng(20260417)
    rig = Rig().engaged()
    for _ in range(300):
        for _ in range(int(rng.integers(1, 26))):  # 1..25 lost ticks
            out = rig.tick(predict=rig.tip + rng.normal(0, 0.01, 3))
            assert out.state in (S.FRESH, S.PREDICTING)
        out = rig.tick(rig.tip + rng.normal(0, 0.01, 3))
        assert out.state is S.FRESH
    assert {t.to_state for t in rig.sup.transitions} == {S.FRESH, S.PREDICTING}


# -- prediction --------------------------------------------------------------------------------------


def test_prediction_is_clamped_rate_limited_and_the_link_returns_to_fresh() -> None:
    rig = Rig(tip_mm=(0.0, 0.0, 44.9)).engaged()
    rig.tick()
    out = rig.tick(predict=[0.0, 0.0, 44.95])  # PREDICTING: a small predicted step is taken as is
    assert out.state is S.PREDICTING and rig.tip.tolist() == [0.0, 0.0, 44.95]
    rig.tick(predict=[0.0, 0.0, 60.0])  # beyond the wall (and the box): clamped to the wall
    assert rig.tip.tolist() == [0.0, 0.0, 45.0]
    rig.tick(predict=[10.0, 0.0, 45.0])  # a 10 mm jump: 0.1 mm per tick at most
    assert rig.tip.tolist() == pytest.approx([0.1, 0.0, 45.0])
    rig.tick(predict=[np.nan, 0.0, 45.0])  # non-finite: hold the previous setpoint
    assert rig.tip.tolist() == pytest.approx([0.1, 0.0, 45.0])
    fixes = rig.sup.prediction_fixes
    assert (fixes["clamped"], fixes["rate limited"], fixes["non-finite"]) == (1, 1, 1)
    out = rig.tick([0.1, 0.0, 45.0])
    assert (out.state, out.transition and out.transition.reason) == (S.FRESH, "fresh command")
    assert out.transition is not None and out.transition.from_state is S.PREDICTING


def test_guarding_twice_bounds_from_the_same_origin() -> None:
    rig = Rig().engaged()
    rig.tick()
    rig.tick()
    a = rig.sup.guard_prediction(np.array([5.0, 0.0, 10.0])).copy()
    b = rig.sup.guard_prediction(np.array([5.0, 0.0, 10.0])).copy()
    assert a.tolist() == b.tolist() == pytest.approx([0.1, 0.0, 10.0])


def test_guard_prediction_outside_predicting_is_an_error() -> None:
    rig = Rig().engaged()
    with pytest.raises(SafetyError, match="PREDICTING"):
        rig.sup.guard_prediction(np.zeros(3))


def test_an_unguarded_prediction_makes_the_tip_the_origin() -> None:
    rig = Rig().engaged()
    rig.tick()
    rig.tick()  # PREDICTING, the station does not guard: the arm goes where the predictor says
    rig.tip = rig.tip + [0.0, 0.0, 0.5]
    out = rig.silent(49)
    assert out.state is S.HOLD  # the hold pose is the measured tip, not the stale last command
    assert out.target_mm is not None and out.target_mm.tolist() == [0.0, 0.0, 10.5]


# -- HOLD and resuming -------------------------------------------------------------------------------


def _in_hold(**params: Any) -> Rig:
    rig = Rig(**params).engaged()
    for _ in range(50):
        rig.tick(predict=rig.tip + [0.0, 0.0, 0.02])  # a prediction moving in at 20 mm/s
    out = rig.tick()
    assert out.state is S.HOLD
    return rig


def test_hold_is_zero_velocity_at_the_last_setpoint() -> None:
    rig = _in_hold()
    hold = rig.tip.copy()
    assert hold[2] == pytest.approx(10.0 + 49 * 0.02)  # the last guarded prediction
    for _ in range(100):
        out = rig.tick()
        assert out.target_mm is not None and out.target_mm.tolist() == hold.tolist()


def test_hold_resumes_to_fresh_within_tolerance() -> None:
    rig = _in_hold()
    out = rig.tick(rig.tip + [0.0, 1.0, 1.5])  # 1.8 mm from the hold pose
    assert out.state is S.FRESH and out.transition is not None
    assert (out.transition.from_state, out.transition.reason) == (S.HOLD, "fresh command")


def test_hold_with_a_jump_faults() -> None:
    rig = _in_hold()
    here = rig.tip.copy()
    out = rig.tick(here + [0.0, 0.0, 2.5])  # passes the speed check (52 ms gap) but jumps 2.5 mm
    assert out.state is S.FAULT and out.transition is not None
    assert (out.transition.from_state, out.transition.reason) == (S.HOLD, "command jump after hold")
    assert "2.500 mm" in out.transition.detail
    assert out.target_mm is not None and out.target_mm.tolist() == here.tolist()  # it never jumps


# -- RETRACT -----------------------------------------------------------------------------------------


def test_retract_at_the_bounded_speed_to_the_skin_then_stays() -> None:
    rig = Rig(tip_mm=(3.0, -2.0, 1.0)).engaged()
    out = rig.silent(500)
    assert out.state is S.HOLD
    zs = [rig.tip[2]]
    for _ in range(300):
        out = rig.tick()
        assert out.state is S.RETRACT and out.target_mm is not None
        zs.append(rig.tip[2])
    assert rig.sup.transitions[-1].reason == "link lost" and ms(rig.sup.transitions[-1]) == 502
    steps = -np.diff(zs)
    moving = steps > 0
    n_moving = int(np.sum(moving))
    # 1 mm at 5 mm/s: 200 steps of 5 µm (a last partial step if rounding leaves a sliver), never faster
    assert np.all(steps <= 0.005 + 1e-12) and np.all(steps >= 0.0)
    assert 200 <= n_moving <= 201 and np.all(moving[:n_moving])
    assert rig.tip.tolist() == [3.0, -2.0, 0.0]  # the x, y of the tip; exactly at the skin, not past it


def test_retract_to_a_configured_depth_stops_there() -> None:
    rig = Rig(tip_mm=(0.0, 0.0, 0.5), retract_to_depth_mm=-0.5, retract_speed_mm_per_s=10.0).engaged()
    rig.silent(501)
    rig.silent(200)
    assert rig.tip[2] == pytest.approx(-0.5)


def test_link_back_after_retract_latches_fault_and_keeps_retracting() -> None:
    rig = Rig(tip_mm=(0.0, 0.0, 5.0)).engaged()
    rig.silent(510)
    assert rig.last is not None and rig.last.state is S.RETRACT
    z0 = rig.tip[2]
    out = rig.tick(rig.tip.copy(), rearm=True)  # the link comes back, REARM already held
    assert out.state is S.FAULT and out.transition is not None
    assert (out.transition.from_state, out.transition.reason) == (S.RETRACT, "link returned after retract")
    for _ in range(300):  # fresh commands at the tip, REARM held: no resumption, and still withdrawing
        out = rig.tick(rig.tip.copy(), rearm=True)
        assert out.state is S.FAULT
    assert rig.tip[2] == pytest.approx(z0 - 301 * 0.005)
    assert rig.sup.rearm_refusals == dict.fromkeys(rig.sup.rearm_refusals, 0)  # a held bit is no request
    rig.tick(rig.tip.copy())  # release ...
    out = rig.tick(rig.tip.copy(), rearm=True)  # ... and press: fresh for 0.3 s, at the tip
    assert (out.state, out.transition and out.transition.reason) == (S.FRESH, "rearm")


def test_bye_during_retract_is_ignored() -> None:
    rig = Rig().engaged()
    rig.silent(505)
    out = rig.tick(bye=True)
    assert out.state is S.RETRACT and out.transition is None


# -- FAULT causes ------------------------------------------------------------------------------------


def _at(rig: Rig, state: SafetyState) -> Rig:
    rig.engaged()
    n = {S.FRESH: 0, S.PREDICTING: 2, S.HOLD: 60, S.RETRACT: 505}[state]
    out = rig.silent(n) if n else rig.last
    assert out is not None and out.state is state
    return rig


@pytest.mark.parametrize("state", [S.IDLE, S.FRESH, S.PREDICTING, S.HOLD, S.RETRACT])
def test_estop_from_any_state_latches_fault_holding_the_tip(state: SafetyState) -> None:
    rig = Rig(tip_mm=(1.0, 2.0, 30.0))
    if state is not S.IDLE:
        _at(rig, state)
    here = rig.tip.copy()
    out = rig.tick(estop=True)
    assert out.state is S.FAULT and out.transition is not None
    assert (out.transition.from_state, out.transition.reason) == (state, "estop")
    for _ in range(700):  # held: no ladder, no retraction, whatever the link does
        out = rig.tick()
        assert out.state is S.FAULT and out.target_mm is not None and out.target_mm.tolist() == here.tolist()


def test_estop_with_a_command_in_the_same_tick() -> None:
    rig = Rig().engaged()
    out = rig.tick(rig.tip + [0.0, 0.0, 0.05], estop=True)
    assert out.state is S.FAULT and out.transition is not None and out.transition.reason == "estop"


def test_depth_limit_with_margin_then_retract_to_the_wall() -> None:
    rig = Rig(tip_mm=(0.0, 0.0, 44.0)).engaged()
    rig.follow = False
    rig.depth = 45.9  # within the margin: tracking error at the wall is not a fault
    assert rig.tick(rig.tip.copy()).state is S.FRESH
    rig.depth = 46.2
    rig.tip = np.array([0.0, 0.0, 46.2])
    out = rig.tick()
    assert out.state is S.FAULT and out.transition is not None and out.transition.reason == "depth limit"
    assert "46.200 mm > depth_limit_mm 45.0 + depth_margin_mm 1.0" in out.transition.detail
    rig.follow, rig.depth = True, None
    assert out.target_mm is not None and out.target_mm[2] == pytest.approx(46.2 - 0.005)
    for _ in range(400):
        out = rig.tick()
        assert out.state is S.FAULT
    assert rig.tip[2] == pytest.approx(45.0)  # 1.2 mm at 5 mm/s = 240 ticks, then held at the wall


def test_depth_exactly_at_limit_plus_margin_is_not_a_fault() -> None:
    rig = Rig().engaged()
    rig.depth = 46.0
    assert rig.tick(rig.tip.copy()).state is S.FRESH


@pytest.mark.parametrize(
    ("force", "faults"),
    [((80.0, 0.0, 0.0), False), ((0.0, 0.0, -80.01), True), ((50.0, 50.0, 30.0), False), ((60.0, 60.0, 0.0), True)],
)
def test_force_limit_is_on_the_norm(force: tuple[float, float, float], faults: bool) -> None:
    rig = Rig().engaged()
    rig.force = np.array(force)
    out = rig.tick(rig.tip.copy())
    assert (out.state is S.FAULT) is faults
    if faults:
        assert out.transition is not None and out.transition.reason == "force limit"
        assert "force_limit_N 80.0" in out.transition.detail


def test_joint_fault() -> None:
    rig = Rig().engaged()
    rig.joints_ok = False
    out = rig.tick(rig.tip.copy())
    assert out.state is S.FAULT and out.transition is not None and out.transition.reason == "joint limit"


def test_tip_outside_the_workspace_faults() -> None:
    rig = Rig().engaged()
    rig.follow = False
    rig.tip = np.array([50.5, 0.0, 10.0])
    out = rig.tick()
    assert out.state is S.FAULT and out.transition is not None and out.transition.reason == "workspace"
    assert out.target_mm is not None and out.target_mm.tolist() == [50.5, 0.0, 10.0]


@pytest.mark.parametrize("what", ["depth", "force", "tip"])
def test_non_finite_measurements_fault(what: str) -> None:
    rig = Rig().engaged()
    rig.follow = False
    if what == "depth":
        rig.depth = float("nan")
    elif what == "force":
        rig.force = np.array([0.0, np.nan, 0.0])
    else:
        rig.tip = np.array([0.0, 0.0, np.nan])
    assert rig.tick(rig.tip.copy()).state is S.FAULT


def test_simultaneous_causes_name_the_first_and_list_all() -> None:
    rig = Rig().engaged()
    rig.joints_ok = False
    rig.force = np.array([0.0, 0.0, 90.0])
    rig.depth = 50.0
    out = rig.tick()
    assert out.transition is not None and out.transition.reason == "joint limit"
    assert "joint" in out.transition.detail and "90.00 N" in out.transition.detail and "50.000" in out.transition.detail


# -- inside FAULT ------------------------------------------------------------------------------------


def test_estop_stops_a_fault_retraction() -> None:
    rig = Rig(tip_mm=(0.0, 0.0, 5.0)).engaged()
    rig.silent(510)
    rig.tick(rig.tip.copy())  # FAULT, still withdrawing
    rig.hold_still(10)
    out = rig.tick(estop=True)
    assert out.transition is not None
    assert (out.transition.from_state, out.transition.to_state, out.transition.reason) == (S.FAULT, S.FAULT, "estop")
    here = rig.tip.copy()
    rig.silent(100)
    assert rig.tip.tolist() == here.tolist()
    assert rig.hold_still(5).transition is None  # one record per change, not per tick


def test_a_stopped_fault_never_starts_moving_by_itself() -> None:
    rig = Rig(tip_mm=(0.0, 0.0, 44.0)).engaged()
    rig.force = np.array([0.0, 0.0, 85.0])
    assert rig.tick().state is S.FAULT
    rig.force = np.zeros(3)
    rig.depth = 48.0  # pushed deeper while stopped
    for _ in range(50):
        out = rig.tick()
        assert out.target_mm is not None and out.target_mm.tolist() == [0.0, 0.0, 44.0]
    assert [t.reason for t in rig.sup.transitions] == ["first command", "force limit"]


def test_a_depth_excursion_after_a_finished_retraction_retracts_again() -> None:
    rig = Rig(tip_mm=(0.0, 0.0, 44.0)).engaged()
    rig.depth = 46.5
    assert rig.tick().state is S.FAULT
    rig.depth = None
    rig.silent(50)  # one step out, then the measured 43.995 mm is within the wall: held
    here = rig.tip.copy()
    assert here[2] == pytest.approx(44.0 - 0.005)
    rig.depth = 47.0
    out = rig.tick()
    assert out.transition is not None and (out.transition.to_state, out.transition.reason) == (S.FAULT, "depth limit")
    assert rig.tip[2] == pytest.approx(44.0 - 0.010)


# -- re-arming ---------------------------------------------------------------------------------------


def _faulted() -> Rig:
    """ESTOP at 2 ms; the link has been fresh since the first command at 1 ms."""
    rig = Rig(tip_mm=(0.0, 0.0, 20.0)).engaged()
    assert rig.tick(estop=True).state is S.FAULT
    return rig


def test_rearm_refused_while_the_link_is_not_fresh_long_enough() -> None:
    rig = _faulted()
    rig.hold_still(97)  # commands at 3 .. 99 ms
    out = rig.tick(rig.tip.copy(), rearm=True)  # at 100 ms: fresh for 99 ms
    assert out.state is S.FAULT and rig.sup.rearm_refusals["link not fresh"] == 1
    assert rig.sup.last_rearm_refusal.startswith("link not fresh: fresh for 0.099 s")
    rig.tick(rig.tip.copy())
    out = rig.tick(rig.tip.copy(), rearm=True)  # at 102 ms: fresh for 101 ms
    assert (out.state, out.transition and out.transition.reason) == (S.FRESH, "rearm")
    assert out.transition is not None and out.transition.from_state is S.FAULT and ms(out.transition) == 102


def test_rearm_at_exactly_rearm_fresh_s() -> None:
    rig = _faulted()
    rig.hold_still(98)
    out = rig.tick(rig.tip.copy(), rearm=True)  # at 101 ms: fresh for 100 ms
    assert out.state is S.FRESH


def test_a_gap_restarts_the_fresh_streak() -> None:
    rig = _faulted()
    rig.hold_still(150)
    rig.silent(10)  # ten silent ticks: the last one sees a 10 ms gap >= rearm_gap_s
    rig.hold_still(50)
    out = rig.tick(rig.tip.copy(), rearm=True)
    assert out.state is S.FAULT and rig.sup.rearm_refusals["link not fresh"] == 1


@pytest.mark.parametrize(("lost", "rearmed"), [(1, True), (9, True), (10, False)])
def test_gaps_under_rearm_gap_keep_the_streak_longer_ones_break_it(lost: int, rearmed: bool) -> None:
    rig = _faulted()
    for _ in range(30):  # at the defaults (rearm_gap_s 10 ms) nine lost ticks keep the streak, ten break it
        rig.hold_still(3)
        rig.silent(lost)
    rig.hold_still(3)
    assert (rig.tick(rig.tip.copy(), rearm=True).state is S.FRESH) is rearmed


@pytest.mark.parametrize(
    ("setup", "reason"),
    [
        ({"estop": True}, "estop"),
        ({"force": (0.0, 0.0, 81.0)}, "force limit"),
        ({"joints_ok": False}, "joint limit"),
        ({"depth": 45.5}, "depth limit"),  # within the margin, but re-arming needs the depth inside the wall
        ({"tip_moved": (0.0, 0.0, 2.1)}, "command far from tip"),  # the tip was pushed; the command did not follow
    ],
)
def test_rearm_refused_while_unsafe(setup: dict[str, Any], reason: str) -> None:
    rig = _faulted()
    rig.hold_still(120)
    base = rig.tip.copy()
    rig.follow = False
    if "force" in setup:
        rig.force = np.array(setup["force"])
    if "joints_ok" in setup:
        rig.joints_ok = setup["joints_ok"]
    if "depth" in setup:
        rig.depth = setup["depth"]
    rig.tip = base + np.array(setup.get("tip_moved", (0.0, 0.0, 0.0)))
    out = rig.tick(base, rearm=True, estop=setup.get("estop", False))
    assert out.state is S.FAULT and rig.sup.rearm_refusals[reason] == 1
    assert sum(rig.sup.rearm_refusals.values()) == 1
    assert rig.sup.last_rearm_refusal.startswith(reason)
    # once safe, the master's command drifts 1.9 mm away (the arm holds); a new press re-arms
    # and the arm goes to the command without a jump
    rig.force, rig.joints_ok, rig.depth, rig.follow, rig.tip = np.zeros(3), True, None, True, base.copy()
    for k in range(1, 21):
        out = rig.tick(base + [0.0, 0.0, 0.095 * k])
        assert out.state is S.FAULT and rig.tip.tolist() == base.tolist()
    assert rig.sup.rejected_commands["speed"] == 0
    out = rig.tick(base + [0.0, 0.0, 1.9], rearm=True)
    assert (out.state, out.transition and out.transition.reason) == (S.FRESH, "rearm")
    assert rig.tip[2] == pytest.approx(20.1)  # 0.1 mm toward the command: rate-limited
    for _ in range(30):
        out = rig.tick(base + [0.0, 0.0, 1.9])
    assert rig.tip[2] == pytest.approx(21.9)


def test_a_held_rearm_bit_is_not_a_request() -> None:
    rig = _faulted()
    for _ in range(300):
        out = rig.tick(rig.tip.copy(), rearm=True)
        assert out.state is S.FAULT
    assert sum(rig.sup.rearm_refusals.values()) == 0


def test_rearm_without_a_command_or_with_a_rejected_command_does_nothing() -> None:
    rig = _faulted()
    rig.hold_still(150)
    rig.tick(rearm=True)  # no command: no bit
    out = rig.tick(rig.tip + [0.0, 0.0, 5.0], rearm=True)  # a speed-rejected command is missing
    assert out.state is S.FAULT and rig.sup.rejected_commands["speed"] == 1


def test_reset_cannot_clear_a_latched_fault() -> None:
    rig = _faulted()
    with pytest.raises(SafetyError, match="re-arm"):
        rig.sup.reset(rig.t + MS)
    assert rig.sup.state is S.FAULT


# -- command validity --------------------------------------------------------------------------------


def test_speed_jump_is_rejected_and_treated_as_missing() -> None:
    rig = Rig().engaged()
    here = rig.tip.copy()
    out = rig.tick(here + [0.0, 0.0, 0.099])  # 99 mm/s: accepted
    assert out.state is S.FRESH and rig.sup.rejected_commands["speed"] == 0
    out = rig.tick(here + [0.0, 0.0, 0.2])  # 101 mm/s: rejected, and missing
    assert out.state is S.FRESH and rig.sup.rejected_commands["speed"] == 1
    out = rig.tick(here + [0.0, 0.0, 5.0])  # 4.9 mm in 2 ms
    assert rig.sup.rejected_commands["speed"] == 2
    assert out.state is S.PREDICTING and out.horizon_s == pytest.approx(0.002)  # no accepted command for 2 ms
    out = rig.tick(here + [0.0, 0.0, 0.349])  # 0.25 mm in 3 ms since the last accepted: 83 mm/s
    assert out.state is S.FRESH and out.transition is not None and out.transition.reason == "fresh command"


def test_commands_outside_the_workspace_or_not_finite_are_rejected() -> None:
    rig = Rig().engaged()
    rig.tick([50.05, 0.0, 10.0])
    rig.tick([0.0, 0.0, -100.05])
    rig.tick([0.0, np.inf, 10.0])
    out = rig.tick([np.nan, 0.0, 10.0])
    assert out.state is S.PREDICTING
    assert rig.sup.rejected_commands == {"non-finite": 2, "workspace": 2, "speed": 0, "far from tip": 0}


def test_commands_beyond_the_wall_are_clamped_not_rejected() -> None:
    rig = Rig(tip_mm=(0.0, 0.0, 44.9)).engaged()
    zs = []
    cmds = [44.9 + 0.09 * k for k in range(1, 101)]  # the surgeon pushes on at 90 mm/s to 53.9 mm
    for z in cmds:
        out = rig.tick([0.0, 0.0, z])
        assert out.state is S.FRESH
        zs.append(rig.tip[2])
    assert max(zs) == 45.0 and zs[-1] == 45.0
    assert rig.sup.clamped_commands == sum(z > 45.0 for z in cmds) == 99
    assert rig.sup.rejected_commands["speed"] == 0  # the raw stream is checked, not the clamped one
    rig.depth = 45.8  # tracking error at the wall, within the margin
    assert rig.tick([0.0, 0.0, cmds[-1]]).state is S.FRESH
    rig.tick([0.0, 0.0, 44.0])  # a raw jump of 9.9 mm back out is still a jump
    assert rig.sup.rejected_commands["speed"] == 1


def test_a_command_beyond_the_box_depth_is_clamped_at_the_wall_and_accepted() -> None:
    rig = Rig(tip_mm=(0.0, 0.0, 44.99), workspace_max_mm=(50.0, 50.0, 45.0)).engaged()
    rig.tick([0.0, 0.0, 45.05])
    assert rig.tip[2] == 45.0 and rig.sup.rejected_commands["workspace"] == 0


# -- BYE ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("state", [S.FRESH, S.PREDICTING, S.HOLD])
def test_bye_goes_idle_and_the_next_session_engages_afresh(state: SafetyState) -> None:
    rig = _at(Rig(), state)
    out = rig.tick(bye=True)
    assert out.state is S.IDLE and out.transition is not None
    assert (out.transition.from_state, out.transition.reason) == (state, "bye")
    assert out.horizon_s == math.inf
    rig.silent(1000)
    out = rig.tick(rig.tip + [0.0, 0.0, 1.0])  # no speed check against the old stream; near the tip
    assert (out.state, out.transition and out.transition.reason) == (S.FRESH, "first command")


def test_bye_in_idle_does_not_engage() -> None:
    rig = Rig()
    out = rig.tick(rig.tip.copy(), bye=True)
    assert out.state is S.IDLE and out.transition is None


def test_bye_in_fault_keeps_the_fault() -> None:
    rig = _faulted()
    assert rig.tick(rig.tip.copy(), bye=True).state is S.FAULT


# -- reporting ---------------------------------------------------------------------------------------


def test_to_dict_is_json_and_counts_time_per_state() -> None:
    rig = Rig().engaged()
    rig.silent(600)
    rig.tick(rig.tip.copy())
    d = rig.sup.to_dict()
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    assert d["state"] == "FAULT" and d["ticks"] == 602 and d["transition_count"] == 5
    assert [t["to"] for t in d["transitions"]] == ["FRESH", "PREDICTING", "HOLD", "RETRACT", "FAULT"]
    tis = d["time_in_state_s"]
    assert tis["IDLE"] == pytest.approx(0.001) and tis["FRESH"] == pytest.approx(0.002)
    assert tis["PREDICTING"] == pytest.approx(0.049) and tis["HOLD"] == pytest.approx(0.450)
    assert tis["RETRACT"] == pytest.approx(0.100) and tis["FAULT"] == 0.0


def test_history_keeps_the_most_recent_transitions() -> None:
    rig = Rig(history=2).engaged()
    for _ in range(5):  # FRESH -> PREDICTING -> FRESH, five times
        rig.silent(2)
        rig.hold_still(1)
    assert rig.sup.transition_count == 11
    assert [(t.to_state, ms(t)) for t in rig.sup.transitions] == [(S.PREDICTING, 15), (S.FRESH, 16)]


# -- invariants over random sessions -----------------------------------------------------------------


def _session(seed: int, loss: float, outage: float, wild: float, fault: float, rearm: float) -> tuple[Supervisor, int]:
    """A random session against a perfect servo; checks the invariants at every tick.

    Returns the supervisor and the number of ticks whose target was at the wall.

    The link alternates between a good regime (no loss, no erroneous commands) and a bad one
    (``loss`` and ``wild`` per tick, stalls of 30 ms), switching with probability 0.005 a tick;
    outages of up to 0.8 s start with probability ``outage`` a tick; force, depth, joint and
    ESTOP faults occur with probability about ``fault`` a tick; REARM is pressed with
    probability ``rearm`` a tick, and the master re-aligns its command with the slave's tip
    now and then (as it does after a fault).
    """
    rng = np.random.default_rng(seed)
    p = SupervisorParams()
    sup = Supervisor(p)
    t = 0
    sup.reset(t)
    tip = np.array([0.0, 0.0, 38.0])  # near the wall, which the operator pushes through now and then
    op = tip.copy()  # the operator's intended command
    vmax = max(p.max_speed_mm_per_s, p.retract_speed_mm_per_s)
    state = S.IDLE
    silent = 0
    bad = False
    at_wall = 0
    z = np.zeros(3)
    for _ in range(1500):
        if rng.random() < 0.005:
            bad = not bad
        u = rng.random()
        dt = 0 if u < 0.005 else 2 * MS if u < 0.015 else 30 * MS if bad and u < 0.03 else MS  # repeats, skips
        t += dt
        if silent == 0 and rng.random() < outage:
            silent = int(rng.integers(1, 800))
        if rng.random() < 0.01:  # the master re-aligns with the slave
            op = tip + rng.normal(0, 0.5, 3)
        op = op + rng.normal(0, 0.04, 3)  # ~70 mm/s: some steps exceed the limit
        if rng.random() < 0.005:
            op[2] += 5.0  # push toward and beyond the wall
        cmd: np.ndarray | None = op.copy()
        if bad and rng.random() < wild:
            cmd = op + rng.normal(0, 30, 3)  # an erroneous (or malicious) command
        if bad and rng.random() < wild / 4:
            cmd = np.array([np.nan, 0.0, 0.0])
        if silent > 0 or (bad and rng.random() < loss):
            cmd = None
            silent = max(silent - 1, 0)
        force = rng.normal(0, 90, 3) if rng.random() < fault else z
        depth = float(tip[2]) + (3.0 if rng.random() < fault else 0.0)  # sensor excursions beyond the margin
        out = sup.step(
            t,
            cmd,
            rearm=bool(rng.random() < rearm),
            estop=bool(rng.random() < fault / 5),
            tip_mm=tip,
            depth_mm=depth,
            force_N=force,
            joints_ok=bool(rng.random() >= fault / 5),
            bye=bool(rng.random() < 0.001),
        )
        target = out.target_mm
        if out.use_prediction:
            assert target is None
            target = sup.guard_prediction(op + rng.normal(0, 1.0, 3))
        assert target is not None
        tr = out.transition
        if tr is not None:
            assert tr.from_state is state and tr.to_state is out.state
            if state is S.FAULT and tr.to_state is not S.FAULT:
                assert tr.reason == "rearm"
        else:
            assert out.state is state
        if state is S.FAULT and out.state is not S.FAULT:
            assert tr is not None and tr.reason == "rearm"
        state = out.state
        assert target[2] <= p.depth_limit_mm
        assert np.linalg.norm(target - tip) <= vmax * dt * 1e-9 + 1e-9
        at_wall += target[2] == p.depth_limit_mm
        tip = target.copy()
    return sup, at_wall


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    loss=st.sampled_from([0.0, 0.1, 0.5]),
    outage=st.sampled_from([0.0, 0.003, 0.01]),
    wild=st.sampled_from([0.0, 0.02]),
    fault=st.sampled_from([0.0, 0.001, 0.003]),
    rearm=st.sampled_from([0.0, 0.05, 0.5]),
)
def test_targets_never_too_fast_never_beyond_the_wall_and_fault_left_only_by_rearm(
    seed: int, loss: float, outage: float, wild: float, fault: float, rearm: float
) -> None:
    _session(seed, loss, outage, wild, fault, rearm)


def test_the_random_sessions_reach_every_state_and_rearm() -> None:
    """The property above is not vacuous: such sessions reach every state, reject commands and re-arm."""
    states: set[str] = set()
    reasons: set[str] = set()
    at_wall = clamped = fixed = 0
    for seed in range(8):
        sup, n = _session(seed, 0.1, 0.003, 0.02, 0.001, 0.3)
        d = sup.to_dict()
        states |= {t["to"] for t in d["transitions"]}
        reasons |= {t["reason"] for t in d["transitions"]}
        assert d["rejected_commands"]["speed"] > 0
        at_wall += n
        clamped += d["clamped_commands"]
        fixed += d["prediction_fixes"]["clamped"]
    assert at_wall > 0 and clamped > 0 and fixed > 0
    assert states == {s.name for s in SafetyState}
    assert {"rearm", "link returned after retract", "command stale", "fresh command", "bye"} <= reasons
