"""Sender rate control: queuing-delay estimator, pacer, loss accounting, and a simulated bottleneck.

Everything runs on simulated integer-nanosecond time.  The behavioural tests
drive each controller through a small packet-level model of one bottleneck
(:class:`Scenario`, :func:`simulate`): a drop-tail FIFO shared with
constant-rate cross traffic; the receiver runs the real
:class:`QueueDelayEstimator` and reports back with the wire's fields over a
fixed reverse delay.  The bounds are derived from the scenario (the delay
of a full buffer, the target, the capacity left to the link), not from a
previous run.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import pytest

from telesurg.errors import ConfigError
from telesurg.link._congestion import (
    PACER_EARLY_S,
    AimdRate,
    DelayBasedRate,
    FixedRate,
    QueueDelayEstimator,
    RateController,
    make_rate_controller,
)

MS = 1_000_000
S = 1_000_000_000
U32 = 0xFFFF_FFFF


# ----------------------------------------------------------------- estimator
def test_estimator_removes_a_constant_clock_offset() -> None:
    for offset_ns in (0, 987_654_321_000, -5 * S):
        est = QueueDelayEstimator()
        for k in range(2000):
            t = k * MS
            est.on_packet(t + 3 * MS, t + offset_ns)  # 3 ms path, no queue
        assert est.qdelay_ns == 0
        assert est.qdelay_us_u32() == 0


def test_estimator_measures_a_queue_ramp() -> None:
    est = QueueDelayEstimator(current_filter=4)
    offset = 77 * S
    for k in range(1000):  # empty queue: base 2 ms
        est.on_packet(k * MS + 2 * MS, k * MS + offset)
    seen = []
    for k in range(1000, 1100):  # the queue grows by 0.1 ms per packet
        q = (k - 999) * 100_000
        est.on_packet(k * MS + 2 * MS + q, k * MS + offset)
        seen.append((q, est.qdelay_ns))
    # the current filter is the minimum of the last 4 samples: it lags a rising ramp by 3 samples
    for i, (_, got) in enumerate(seen):
        assert got == (0 if i < 3 else seen[i - 3][0])
    assert seen[-1][1] == 9_700_000
    assert est.qdelay_us_u32() == 9700


def test_estimator_filters_positive_jitter() -> None:
    est = QueueDelayEstimator()
    for k in range(400):  # every 4th packet waits an extra 0.9 ms (a late poll)
        est.on_packet(k * MS + 2 * MS + (900_000 if k % 4 == 0 else 0), k * MS)
        assert est.qdelay_ns == 0


def test_estimator_base_follows_a_route_change_after_its_history() -> None:
    interval_s, intervals = 6.0, 10
    est = QueueDelayEstimator(base_interval_s=interval_s, base_intervals=intervals)
    period = 10 * MS
    t = 0
    while t < 30 * S:  # 2 ms path
        est.on_packet(t + 2 * MS, t)
        t += period
    change = t
    readings = []
    while t < change + 80 * S:  # the route becomes 5 ms longer
        est.on_packet(t + 7 * MS, t)
        readings.append((t - change, est.qdelay_ns))
        t += period
    window_ns = int(intervals * interval_s * S)
    # once the current filter has only new samples and until the old minimum leaves the history,
    # the longer route reads as queuing delay ...
    assert all(q == 5 * MS for dt, q in readings if 4 * period <= dt < window_ns - int(interval_s * S))
    # ... and after at most the whole history it does not
    assert all(q == 0 for dt, q in readings if dt >= window_ns)


def test_estimator_base_follows_a_shorter_route_at_once() -> None:
    est = QueueDelayEstimator()
    for k in range(1000):
        est.on_packet(k * MS + 9 * MS, k * MS)
    for k in range(1000, 1010):
        est.on_packet(k * MS + 4 * MS, k * MS)
        assert est.qdelay_ns == 0


def test_estimator_before_any_packet_and_saturation() -> None:
    est = QueueDelayEstimator()
    assert est.qdelay_ns == 0 and est.qdelay_us_u32() == 0
    est.on_packet(0, 0)
    for k in range(1, 5):  # 10 000 s of "queue" within the history: beyond the u32 of microseconds
        est.on_packet(k * MS, k * MS - 10_000 * S)
    assert est.qdelay_ns == 10_000 * S
    assert est.qdelay_us_u32() == U32


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"base_interval_s": 0.0}, "base_interval_s must be > 0, got 0.0"),
        ({"base_interval_s": float("nan")}, "base_interval_s must be finite"),
        ({"base_intervals": 0}, "base_intervals must be an integer >= 1, got 0"),
        ({"current_filter": 2.5}, "current_filter must be an integer >= 1, got 2.5"),
        ({"current_filter": True}, "current_filter must be an integer >= 1, got True"),
    ],
)
def test_estimator_validates_parameters(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        QueueDelayEstimator(**kwargs)


# --------------------------------------------------------------------- pacer
def _ticks(ctrl: RateController, n: int, start_ns: int = 0, tick_ns: int = MS) -> list[int]:
    return [k for k in range(n) if ctrl.due(start_ns + k * tick_ns)]


def _expected_sends(rate_hz: float, n: int) -> int:
    """Sends over ``n`` 1 ms ticks: the first tick, then one per period, each up to PACER_EARLY_S early."""
    return 1 + math.floor(((n - 1) * 1e-3 + PACER_EARLY_S) * rate_hz)


@pytest.mark.parametrize("rate_hz", [100.0, 250.0, 300.0, 400.0, 730.0, 1000.0])
def test_pacer_count_and_even_spread(rate_hz: float) -> None:
    n = 10_000
    sent = _ticks(FixedRate(max_rate_hz=rate_hz), n)
    assert len(sent) == _expected_sends(rate_hz, n)
    period_ticks = 1000.0 / rate_hz
    gaps = set(np.diff(sent).tolist())
    assert gaps <= {math.floor(period_ticks), math.ceil(period_ticks)}


def test_pacer_sends_on_forty_percent_of_ticks_at_400_hz() -> None:
    sent = _ticks(FixedRate(max_rate_hz=400.0), 1000)
    assert len(sent) == 400
    assert set(np.diff(sent).tolist()) == {2, 3}


def test_pacer_does_not_burst_after_a_pause() -> None:
    ctrl = FixedRate(max_rate_hz=400.0)
    before = _ticks(ctrl, 100)
    after = _ticks(ctrl, 100, start_ns=2 * S)  # the caller was away for ~1.9 s
    assert after[0] == 0  # the first tick after the pause sends ...
    assert set(np.diff(after).tolist()) == {2, 3}  # ... and the spacing resumes: no catch-up burst
    assert len(after) == len(before)


def test_pacer_tolerates_early_ticks_at_the_tick_rate() -> None:
    ctrl = FixedRate(max_rate_hz=1000.0)
    rng = np.random.default_rng(3)
    # the ticks jitter by +-0.12 ms around the 1 ms grid: no two differ from it by more than PACER_EARLY_S
    jitter = rng.integers(-120_000, 120_000, size=5000)
    sent = [ctrl.due(k * MS + int(j)) for k, j in enumerate(jitter)]
    assert all(sent)


def test_pacer_paces_a_controller_at_its_rate() -> None:
    ctrl = DelayBasedRate(min_rate_hz=200.0, max_rate_hz=1000.0)  # no feedback: stays at the floor
    assert ctrl.rate_hz == 200.0
    assert len(_ticks(ctrl, 1000)) == _expected_sends(200.0, 1000)
    assert ctrl.rate_hz == 200.0


# ------------------------------------------------------- loss from counters
def _fed(ctrl: RateController, reports: list[tuple[int, int, int]], rtt_ns: int | None = None,
         qdelay_ns: int = 0) -> RateController:
    for t, count, high in reports:
        ctrl.on_feedback(t, rtt_ns, count & U32, high & U32, qdelay_ns)
    return ctrl


def test_loss_and_received_rate_from_counter_deltas_across_the_u32_wrap() -> None:
    count0, high0 = U32 - 9, U32 - 49  # both counters wrap within the interval
    ctrl = _fed(AimdRate(), [(0, count0, high0), (20 * MS, count0 + 90, high0 + 100)])
    m = ctrl.metrics()
    assert m["loss"] == pytest.approx(0.1)
    assert m["loss_total"] == pytest.approx(0.1)
    assert m["recv_rate_hz"] == pytest.approx(90 / 0.020)


def test_loss_is_clamped_when_late_packets_are_counted() -> None:
    # 10 packets counted in this interval had been expected in the previous one (reordering)
    ctrl = _fed(AimdRate(), [(0, 100, 200), (20 * MS, 150, 240), (40 * MS, 200, 280)])
    assert ctrl.metrics()["loss"] == 0.0
    # and an interval in which nothing new arrived reports no loss
    _fed(ctrl, [(60 * MS, 200, 280)])
    assert ctrl.metrics()["loss"] == 0.0


def test_a_report_overtaken_by_a_newer_one_is_ignored() -> None:
    reports = [(0, 1000, 1000), (10 * MS, 1050, 1050), (15 * MS, 1040, 1040), (20 * MS, 1090, 1100)]
    m = _fed(AimdRate(), reports).metrics()
    assert m["loss"] == pytest.approx(0.1)


def test_a_restart_of_the_peer_counters_takes_a_new_baseline() -> None:
    # the peer's counters restart (a new session: sequence numbers from 1 again)
    reports = [(0, 4000, 5000), (20 * MS, 4100, 5100), (30 * MS, 3, 3), (40 * MS, 23, 23)]
    ctrl = _fed(AimdRate(initial_rate_hz=500.0), reports)
    assert ctrl.metrics()["loss"] == 0.0
    assert ctrl.rate_hz > 500.0


# --------------------------------------------------------------- control laws
def _steady(
    ctrl: RateController, t0_ms: int, t1_ms: int, got_per_ms: float, expected_per_ms: float,
    qdelay_ns: int = 0, rtt_ns: int | None = None, base: tuple[float, float] = (0.0, 0.0),
) -> tuple[float, float]:
    """Feed one report per ms with counters growing at the given rates; return the counters' end values."""
    got, expected = base
    for t in range(t0_ms, t1_ms + 1):
        ctrl.on_feedback(t * MS, rtt_ns, int(got) & U32, int(expected) & U32, qdelay_ns)
        got += got_per_ms
        expected += expected_per_ms
    return got, expected


@pytest.mark.parametrize("headroom", [1.0, 0.5, 0.0])
def test_delay_based_increase_is_proportional_to_the_headroom(headroom: float) -> None:
    target_s, gain = 0.004, 500.0
    ctrl = DelayBasedRate(target_qdelay_s=target_s, gain_hz_per_s=gain)
    _steady(ctrl, 0, 1000, 1.0, 1.0, qdelay_ns=round((1.0 - headroom) * target_s * 1e9))
    # 50 intervals of 20 ms closed in the second after the first report
    assert ctrl.rate_hz == pytest.approx(100.0 + gain * 1.0 * headroom)


def test_delay_based_backs_off_to_beta_times_the_received_rate_and_holds() -> None:
    beta, target_s = 0.85, 0.003
    ctrl = DelayBasedRate(initial_rate_hz=800.0, beta=beta, target_qdelay_s=target_s)
    rtt = 30 * MS  # feedback intervals of max(20 ms, srtt) = 30 ms; a hold of interval + srtt = 60 ms
    over = round(2 * target_s * 1e9)
    end = _steady(ctrl, 0, 30, 0.5, 0.5, qdelay_ns=over, rtt_ns=rtt)
    assert ctrl.rate_hz == pytest.approx(beta * 500.0)
    end = _steady(ctrl, 31, 60, 0.2, 0.2, qdelay_ns=over, rtt_ns=rtt, base=end)
    assert ctrl.rate_hz == pytest.approx(beta * 500.0)  # held: the last decrease has not been seen yet
    _steady(ctrl, 61, 90, 0.2, 0.2, qdelay_ns=over, rtt_ns=rtt, base=end)
    assert ctrl.rate_hz == pytest.approx(max(100.0, beta * 200.0))
    assert ctrl.metrics()["decreases"] == 2.0


def test_delay_based_backs_off_on_rtt_growth_without_a_queue_report() -> None:
    target_s = 0.003
    ctrl = DelayBasedRate(initial_rate_hz=800.0, target_qdelay_s=target_s)
    end = _steady(ctrl, 0, 100, 0.8, 0.8, rtt_ns=2 * MS)
    before = ctrl.rate_hz
    # the RTT grows by three targets: one is allowed to the reverse direction, two are over
    _steady(ctrl, 101, 121, 0.8, 0.8, rtt_ns=2 * MS + round(3 * target_s * 1e9), base=end)
    assert ctrl.rate_hz == pytest.approx(0.85 * 800.0)
    assert ctrl.rate_hz < before


@pytest.mark.parametrize(("loss", "factor"), [(0.2, 0.9), (0.5, 0.75)])
def test_delay_based_backs_off_on_loss_above_the_threshold(loss: float, factor: float) -> None:
    ctrl = DelayBasedRate(initial_rate_hz=800.0, loss_threshold=0.1)
    _steady(ctrl, 0, 20, 1.0 - loss, 1.0)
    assert ctrl.rate_hz == pytest.approx(800.0 * factor)


def test_delay_based_measures_loss_over_epochs_of_enough_packets() -> None:
    # at 150 packets/s a 20 ms interval holds 3 packets: one loss in it is not a 33 % loss fraction
    ctrl = DelayBasedRate(initial_rate_hz=150.0, loss_threshold=0.1)
    reports = [(0, 0, 0), (20 * MS, 2, 3), (40 * MS, 5, 6), (60 * MS, 8, 9), (80 * MS, 11, 12)]
    _fed(ctrl, reports)
    m = ctrl.metrics()
    assert m["loss"] == pytest.approx(1 / 12)  # the epoch closed with the 12th expected packet
    assert m["decreases"] == 0.0 and ctrl.rate_hz == 150.0  # below the threshold: held, not decreased
    _fed(ctrl, [(100 * MS, 12, 15), (120 * MS, 13, 18), (140 * MS, 14, 21), (160 * MS, 17, 24)])
    assert ctrl.metrics()["loss"] == pytest.approx(6 / 12)
    assert ctrl.rate_hz == pytest.approx(150.0 * (1 - 0.5 * 6 / 12))


def test_delay_based_holds_in_the_loss_band() -> None:
    ctrl = DelayBasedRate(initial_rate_hz=500.0, loss_threshold=0.1)
    _steady(ctrl, 0, 200, 19.0, 20.0)  # 5 %: above 10 % / 5, below 10 %
    assert ctrl.rate_hz == 500.0


def test_aimd_halves_on_loss_and_increases_additively() -> None:
    ctrl = AimdRate(initial_rate_hz=600.0, increase_hz_per_s=200.0, beta=0.5)
    end = _steady(ctrl, 0, 20, 0.99, 1.0)  # any loss
    assert ctrl.rate_hz == pytest.approx(300.0)
    _steady(ctrl, 21, 521, 1.0, 1.0, base=end)  # no loss for 0.5 s
    assert ctrl.rate_hz == pytest.approx(300.0 + 200.0 * 0.5, abs=200.0 * 0.020)


def test_rates_stay_within_their_range() -> None:
    for ctrl in (DelayBasedRate(min_rate_hz=150.0, max_rate_hz=600.0), AimdRate(min_rate_hz=150.0, max_rate_hz=600.0)):
        end = _steady(ctrl, 0, 5000, 1.0, 1.0)
        assert ctrl.rate_hz == 600.0
        _steady(ctrl, 5001, 10000, 0.1, 1.0, qdelay_ns=50 * MS, base=end)
        assert ctrl.rate_hz == 150.0


def test_fixed_rate_ignores_feedback() -> None:
    ctrl = FixedRate(max_rate_hz=800.0)
    _steady(ctrl, 0, 1000, 0.1, 1.0, qdelay_ns=50 * MS, rtt_ns=40 * MS)
    assert ctrl.rate_hz == 800.0
    assert len(_ticks(ctrl, 1000, start_ns=5 * S)) == _expected_sends(800.0, 1000)
    assert ctrl.metrics()["loss"] == pytest.approx(0.9)


# ---------------------------------------------------------------- timeouts
@pytest.mark.parametrize("cls", [DelayBasedRate, AimdRate])
def test_no_feedback_backs_off_to_the_floor_and_keeps_sending(cls: type) -> None:
    ctrl = cls(initial_rate_hz=1000.0, min_rate_hz=100.0, feedback_timeout_s=0.2)
    sent = _ticks(ctrl, 3000)
    assert ctrl.rate_hz == 100.0
    assert ctrl.metrics()["feedback_timeouts"] >= 4  # 1000 -> 500 -> 250 -> 125 -> 100
    last_second = [k for k in sent if k >= 2000]
    assert len(last_second) == pytest.approx(100, abs=1)  # the floor keeps the link alive


def test_the_first_timeout_comes_after_feedback_timeout_s() -> None:
    ctrl = DelayBasedRate(initial_rate_hz=800.0, feedback_timeout_s=0.2)
    _ticks(ctrl, 200)  # ticks 0..199 ms
    assert ctrl.rate_hz == 800.0
    _ticks(ctrl, 2, start_ns=200 * MS)
    assert ctrl.rate_hz == 400.0


def test_reports_that_show_no_progress_time_out() -> None:
    # the reverse direction works, the forward one does not: the peer's counters freeze
    ctrl = DelayBasedRate(initial_rate_hz=800.0)
    for t in range(0, 1000):
        ctrl.on_feedback(t * MS, 2 * MS, 500, 500, 0)
        ctrl.due(t * MS)
    assert ctrl.rate_hz == 100.0  # 800 halved at 0.2 s and every 0.2 s after, no increase in between
    assert ctrl.metrics()["feedback_timeouts"] >= 3


def test_the_timeout_scales_with_the_rtt() -> None:
    ctrl = AimdRate(initial_rate_hz=800.0, feedback_timeout_s=0.2)
    ctrl.on_feedback(0, 150 * MS, 1, 1, 0)  # srtt 150 ms: the timeout is 450 ms
    ctrl.due(0)
    _ticks(ctrl, 450)
    assert ctrl.rate_hz == 800.0
    _ticks(ctrl, 2, start_ns=450 * MS)
    assert ctrl.rate_hz == 400.0


# ------------------------------------------------------ interface, factory
@pytest.mark.parametrize("name", ["delay", "aimd", "fixed"])
def test_factory_builds_rate_controllers_with_json_ready_metrics(name: str) -> None:
    ctrl = make_rate_controller(name, max_rate_hz=900.0)
    assert isinstance(ctrl, RateController)
    m = ctrl.metrics()
    assert {"rate_hz", "rtt_ms", "rtt_min_ms", "loss", "qdelay_ms"} <= set(m)
    assert all(type(v) is float for v in m.values())
    assert m["rtt_ms"] == m["rtt_min_ms"] == -1.0  # not measured yet
    json.dumps(m, allow_nan=False)
    _steady(ctrl, 0, 100, 1.0, 1.0, qdelay_ns=1_500_000, rtt_ns=4 * MS)
    m = ctrl.metrics()
    assert m["rtt_ms"] == m["rtt_min_ms"] == 4.0
    assert m["qdelay_ms"] == 1.5
    json.dumps(m, allow_nan=False)


def test_factory_passes_parameters() -> None:
    ctrl = make_rate_controller("delay", min_rate_hz=50.0, target_qdelay_s=0.005)
    assert isinstance(ctrl, DelayBasedRate) and ctrl.rate_hz == 50.0
    assert make_rate_controller("fixed").rate_hz == 1000.0


def test_factory_rejects_unknown_names_and_parameters() -> None:
    with pytest.raises(ConfigError, match=r"must be one of 'delay', 'aimd', 'fixed', got 'bbr'"):
        make_rate_controller("bbr")
    unknown = r"'fixed': unknown parameter\(s\) 'min_rate_hz'; expected some of 'max_rate_hz'"
    with pytest.raises(ConfigError, match=unknown):
        make_rate_controller("fixed", min_rate_hz=10.0)


@pytest.mark.parametrize(
    ("cls", "kwargs", "match"),
    [
        (DelayBasedRate, {"min_rate_hz": 0.0}, "DelayBasedRate: min_rate_hz must be > 0, got 0.0"),
        (DelayBasedRate, {"max_rate_hz": float("inf")}, "max_rate_hz must be finite, got inf"),
        (DelayBasedRate, {"min_rate_hz": 500.0, "max_rate_hz": 400.0},
         r"min_rate_hz must be <= max_rate_hz, got 500.0 > 400.0"),
        (DelayBasedRate, {"target_qdelay_s": -0.001}, "target_qdelay_s must be > 0, got -0.001"),
        (DelayBasedRate, {"target_qdelay_s": "3ms"}, r"target_qdelay_s must be a real number, got '3ms' \(str\)"),
        (DelayBasedRate, {"beta": 1.0}, r"beta must be in \(0, 1\), got 1.0"),
        (DelayBasedRate, {"loss_threshold": 0.0}, r"loss_threshold must be in \(0, 1\), got 0.0"),
        (DelayBasedRate, {"gain_hz_per_s": 0}, "gain_hz_per_s must be > 0, got 0.0"),
        (DelayBasedRate, {"interval_s": None}, "interval_s must be a real number, got None"),
        (DelayBasedRate, {"initial_rate_hz": 50.0},
         r"initial_rate_hz must be in \[min_rate_hz, max_rate_hz\] = \[100.0, 1000.0\], got 50.0"),
        (AimdRate, {"beta": 0.0}, r"AimdRate: beta must be in \(0, 1\), got 0.0"),
        (AimdRate, {"increase_hz_per_s": -1.0}, "increase_hz_per_s must be > 0, got -1.0"),
        (AimdRate, {"feedback_timeout_s": 0.0}, "feedback_timeout_s must be > 0, got 0.0"),
        (FixedRate, {"max_rate_hz": True}, r"FixedRate: max_rate_hz must be a real number, got True \(bool\)"),
    ],
)
def test_controllers_validate_parameters(cls: type, kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        cls(**kwargs)


# --------------------------------------------------------- simulated bottleneck
#: The sender's and the receiver's clocks are offset from the simulation's (no synchronisation).
SENDER_CLOCK_NS = 1_234_567_890_123
RECEIVER_CLOCK_NS = -987_654_321


@dataclass(frozen=True)
class Scenario:
    """One bottleneck: a drop-tail FIFO shared with constant-rate cross traffic.

    Defaults: 400 kB/s and a 40 kB buffer (a full buffer is 100 ms), 250-byte
    packets for both flows (equal sizes: drop-tail treats both alike), 300 kB/s
    of cross traffic, which leaves 400 packets/s to the link; 2 ms each way.
    """

    capacity_bytes_per_s: int = 400_000
    queue_bytes: int = 40_000
    packet_bytes: int = 250
    cross_bytes_per_s: float = 300_000.0
    forward_ns: int = 2 * MS
    reverse_ns: int = 2 * MS
    duration_s: float = 25.0
    warmup_s: float = 5.0
    report_hz: float = 1000.0
    #: (time_s, cross_bytes_per_s): the cross traffic changes rate at time_s
    cross_step: tuple[float, float] | None = None
    #: probability that a packet of the link is lost after the bottleneck (random, not congestion)
    random_loss: float = 0.0

    @property
    def available_hz(self) -> float:
        """Packets/s left to the link by the cross traffic (after any step)."""
        cross = self.cross_step[1] if self.cross_step else self.cross_bytes_per_s
        return (self.capacity_bytes_per_s - cross) / self.packet_bytes

    @property
    def full_queue_s(self) -> float:
        """Queuing delay of a full buffer, s."""
        return self.queue_bytes / self.capacity_bytes_per_s


@dataclass
class SimResult:
    """Forward statistics of the link's packets sent after the warm-up."""

    qdelay_s: np.ndarray  # queuing delay of each delivered packet, s
    send_s: np.ndarray  # its send time, s
    sent: int
    lost: int
    delivered_hz: float
    metrics: dict[str, float]

    @property
    def loss(self) -> float:
        return self.lost / self.sent


def simulate(ctrl: RateController, sc: Scenario, rng: np.random.Generator) -> SimResult:
    """Run ``ctrl`` as the sender over the bottleneck ``sc`` with a 1 ms tick.

    The FIFO is kept as the time its server becomes idle (``busy_until``):
    the backlog a packet meets is ``(busy_until - t) * capacity``; it is
    dropped if it does not fit in the buffer, else it leaves once the bytes
    ahead of it and its own are served.  Cross packets arrive at a constant
    rate, each with a uniform jitter of up to half their spacing (so the
    phases of the two flows do not lock).  The receiver sees a packet at the
    first tick at or after its arrival, as an endpoint polling once per tick,
    and reports every ``1000 / report_hz`` ticks with the wire's fields.
    """
    ns_per_byte = 1e9 / sc.capacity_bytes_per_s
    service_ns = sc.packet_bytes * ns_per_byte
    cross_gap_ns = sc.packet_bytes * 1e9 / sc.cross_bytes_per_s
    step_ns = int(sc.cross_step[0] * S) if sc.cross_step else None
    n_ticks = int(sc.duration_s * 1000)
    warmup_ns = int(sc.warmup_s * S)
    busy_until = 0.0
    next_cross = 0.0  # nominal time of the next cross packet; it arrives up to half a gap later
    cross_at = rng.uniform(0.0, 0.5 * cross_gap_ns)
    in_flight: deque[tuple[float, int, int]] = deque()  # (arrival_ns, seq, send_ns)
    reports: deque[tuple[int, tuple[int, int, int, int, int]]] = deque()
    est = QueueDelayEstimator()
    rx_count = rx_high = 0
    echo_ns = recv_ns = 0
    seq = sent = lost = delivered = 0
    qdelays: list[float] = []
    send_times: list[float] = []
    report_every = round(1000 / sc.report_hz)

    def enqueue(t: float) -> float | None:
        nonlocal busy_until
        if (max(0.0, busy_until - t) / ns_per_byte) + sc.packet_bytes > sc.queue_bytes:
            return None
        busy_until = max(busy_until, t) + service_ns
        return busy_until

    for k in range(n_ticks):
        now = k * MS
        if step_ns is not None and now == step_ns:
            cross_gap_ns = sc.packet_bytes * 1e9 / sc.cross_step[1]  # type: ignore[index]
        while cross_at <= now:
            enqueue(cross_at)
            next_cross += cross_gap_ns
            cross_at = next_cross + rng.uniform(0.0, 0.5 * cross_gap_ns)
        while reports and reports[0][0] <= now:  # reports due at the sender
            _, (echo, hold_us, cnt, high, q_us) = reports.popleft()
            t_sender = now + SENDER_CLOCK_NS
            ctrl.on_feedback(t_sender, t_sender - echo - 1000 * hold_us, cnt, high, 1000 * q_us)
        if ctrl.due(now + SENDER_CLOCK_NS):
            seq += 1
            done = enqueue(float(now))
            if done is not None and sc.random_loss and rng.random() < sc.random_loss:
                done = None
            counted = now >= warmup_ns
            sent += counted
            if done is None:
                lost += counted
            else:
                in_flight.append((done + sc.forward_ns, seq, now))
                if counted:
                    qdelays.append((done - service_ns - now) * 1e-9)
                    send_times.append(now * 1e-9)
        while in_flight and in_flight[0][0] <= now:  # the receiver polls
            _, s, t_send = in_flight.popleft()
            rx_count = (rx_count + 1) & U32
            rx_high = max(rx_high, s) & U32
            est.on_packet(now + RECEIVER_CLOCK_NS, t_send + SENDER_CLOCK_NS)
            echo_ns, recv_ns = t_send + SENDER_CLOCK_NS, now
            delivered += t_send >= warmup_ns
        if rx_count and k % report_every == 0:
            hold_us = (now - recv_ns) // 1000
            reports.append((now + sc.reverse_ns, (echo_ns, hold_us, rx_count, rx_high, est.qdelay_us_u32())))
    delivered_hz = delivered / (sc.duration_s - sc.warmup_s)
    return SimResult(np.asarray(qdelays), np.asarray(send_times), sent, lost, delivered_hz, ctrl.metrics())


#: One tick: the receiver's poll quantises every one-way delay and RTT to it.
TICK_S = 1e-3
#: Seed of the cross traffic's jitter.
SIM_SEED = 20090901


@pytest.fixture(scope="module")
def base_runs() -> dict[str, SimResult]:
    sc = Scenario()
    return {name: simulate(make_rate_controller(name), sc, np.random.default_rng(SIM_SEED))
            for name in ("delay", "aimd", "fixed")}


def _p(r: SimResult, q: float) -> float:
    return float(np.percentile(r.qdelay_s, q))


def _short_queue_s(target_s: float) -> float:
    """Bound of the delay-based controller's queuing delay p99.

    The readings are quantised to a tick, so the reading first exceeds the
    target when the queue is up to a tick above it; the queue then grows for
    one detection delay (an interval and an RTT), by at most about one
    target, before the decrease takes effect; and the receiver's poll adds
    up to a tick to what it measures.
    """
    return 2 * target_s + 2 * TICK_S


def _assert_delay_based_kept_the_queue_short(r: SimResult, sc: Scenario, target_s: float) -> None:
    assert _p(r, 99) <= _short_queue_s(target_s)
    # far from a full buffer, so nothing can have been dropped
    assert r.qdelay_s.max() < 0.5 * sc.full_queue_s
    assert r.lost == 0


def test_delay_based_keeps_the_queue_near_its_target_without_loss(base_runs: dict[str, SimResult]) -> None:
    sc, r = Scenario(), base_runs["delay"]
    _assert_delay_based_kept_the_queue_short(r, sc, target_s=0.003)
    # the rate saws between beta = 0.85 of the link's share and the share: most of it is used
    assert r.delivered_hz >= 0.8 * sc.available_hz
    assert r.delivered_hz <= 1.05 * sc.available_hz  # and it does not crowd out the cross traffic
    m = r.metrics
    assert m["loss_total"] < 1e-3
    # RTT: both propagation delays, the forward packet's service time, and up to a tick of poll on each side
    rtt_floor_ms = (sc.forward_ns + sc.reverse_ns) * 1e-6
    assert rtt_floor_ms <= m["rtt_min_ms"] <= rtt_floor_ms + 2 * TICK_S * 1e3
    assert m["feedback_timeouts"] == 0


def test_aimd_fills_the_buffer_and_loses(base_runs: dict[str, SimResult]) -> None:
    sc, r = Scenario(), base_runs["aimd"]
    # it decreases only on loss, that is once the buffer is full: the queue spends its time near full
    assert _p(r, 99) >= 0.9 * sc.full_queue_s
    assert _p(r, 50) >= 0.5 * sc.full_queue_s
    assert r.lost > 0
    assert _p(r, 99) >= 10 * _p(base_runs["delay"], 99)


def test_fixed_rate_keeps_the_buffer_full_and_loses_its_overload(base_runs: dict[str, SimResult]) -> None:
    sc, r = Scenario(), base_runs["fixed"]
    offered_bytes_per_s = sc.cross_bytes_per_s + 1000.0 * sc.packet_bytes
    assert offered_bytes_per_s > sc.capacity_bytes_per_s  # the scenario overloads the bottleneck
    assert _p(r, 50) >= 0.9 * sc.full_queue_s
    # drop-tail sheds the overload, 1 - capacity / offered, from both flows alike (equal packet sizes);
    # half of it leaves room for the phases of the two flows
    assert r.loss >= 0.5 * (1.0 - sc.capacity_bytes_per_s / offered_bytes_per_s)


def test_delay_based_with_reports_at_the_floor_rate() -> None:
    # the peer's own controller may send (and so report) at only 100 Hz
    sc = Scenario(report_hz=100.0)
    r = simulate(DelayBasedRate(), sc, np.random.default_rng(SIM_SEED))
    _assert_delay_based_kept_the_queue_short(r, sc, target_s=0.003)
    assert r.delivered_hz >= 0.8 * sc.available_hz


def test_delay_based_follows_a_step_in_the_cross_traffic() -> None:
    # at 15 s the cross traffic grows from 300 to 360 kB/s: the link's share drops from 400 to 160 packets/s
    target_s, beta, interval_s = 0.003, 0.85, 0.02
    sc = Scenario(cross_step=(15.0, 360_000.0))
    r = simulate(DelayBasedRate(target_qdelay_s=target_s, beta=beta, interval_s=interval_s), sc,
                 np.random.default_rng(SIM_SEED))
    assert r.lost == 0
    step_s = sc.cross_step[0]  # type: ignore[index]
    before_hz = (sc.capacity_bytes_per_s - sc.cross_bytes_per_s) / sc.packet_bytes
    # transient: from at most 10 % over the old share, each decrease (to beta times the received rate,
    # which is no more than the rate) comes within two intervals and an RTT of the last; the rate in
    # excess of the new share fills the queue until the decreases have brought it under
    rtt_s = (sc.forward_ns + sc.reverse_ns) * 1e-9 + 2 * TICK_S
    stage_s = 2 * interval_s + rtt_s
    rate_hz, excess_packets = 1.1 * before_hz, 0.0
    while rate_hz > sc.available_hz:
        excess_packets += (rate_hz - sc.available_hz) * stage_s
        rate_hz *= beta
    peak_s = target_s + TICK_S + excess_packets * sc.packet_bytes / sc.capacity_bytes_per_s
    assert peak_s < 0.5 * sc.full_queue_s  # the bound means something in this scenario
    assert r.qdelay_s.max() <= peak_s
    # settled: the last 5 s are held as before the step
    late = r.qdelay_s[r.send_s >= sc.duration_s - 5.0]
    assert float(np.percentile(late, 99)) <= _short_queue_s(target_s)
    mean_share_hz = ((step_s - sc.warmup_s) * before_hz + (sc.duration_s - step_s) * sc.available_hz) / (
        sc.duration_s - sc.warmup_s)
    assert r.delivered_hz >= 0.8 * mean_share_hz


def test_delay_based_does_not_take_random_loss_for_congestion() -> None:
    # a free link (1 MB/s, 50 kB/s of cross traffic) that loses 1 % of the link's packets at random
    p, threshold = 0.01, 0.1
    sc = Scenario(capacity_bytes_per_s=1_000_000, cross_bytes_per_s=50_000.0, random_loss=p)
    assert sc.available_hz > 1000.0
    delay = simulate(DelayBasedRate(loss_threshold=threshold), sc, np.random.default_rng(SIM_SEED))
    # an epoch of 20 packets exceeds 10 % loss only with 3 losses or more: probability ~1e-3
    epoch = 20
    p_decrease = 1.0 - sum(math.comb(epoch, j) * p**j * (1 - p) ** (epoch - j) for j in range(3))
    assert p_decrease < 2e-3
    assert delay.delivered_hz >= 0.95 * 1000.0 * (1 - p)
    # AIMD halves on every interval with a loss, 1 - 0.99**20 = 18 % of them
    aimd = simulate(AimdRate(), sc, np.random.default_rng(SIM_SEED))
    assert aimd.delivered_hz <= 0.5 * 1000.0
