"""The live runtime under faults: processes killed, the link stalled, the slave attacked.

Three launches of the real processes (``python -m telesurg slave / netem /
master`` on loopback), each shared by the tests that read it:

* **stall, then the slave killed** (the simulated expert, ``netem --outage-ms
  25``): the slave bridges the 25 ms stall by prediction (never HOLD) and the
  force on the hand does not jump when states return; then the slave is
  SIGKILLed while the expert presses on the skin: the master's force fades
  to zero, and the killed slave's log is readable up to the kill.
* **the proxy killed** (a replayed hand that approaches the skin, then holds
  still above it): SIGKILL ``netem``, restart it on the same port, re-arm
  from the master (SIGUSR1).  The hand is held still because a re-arm needs
  the command within ``rearm_tolerance_mm`` (2 mm) of the tip: a simulated
  expert keeps pressing on during the loss while the arm holds or retracts,
  and its re-arm would rightly be refused (``command far from tip``).  A
  request refused because the link is not yet fresh enough (``link not
  fresh``) is repeated until the slave reports it left FAULT.
* **the master killed, then attacks** (the expert, through a recording relay
  in this process): SIGKILL the master, then send the slave replays,
  bit-flipped, truncated and forged copies of what the master sent, and random
  bytes, from the relay's address and from a fresh socket, in HOLD and in
  RETRACT.

Timing bounds
-------------
The supervisor decides on the tick grid (``t = slot * 1 ms``): HOLD on the
first tick whose gap since the last accepted command exceeds
``hold_after_s`` (50 ms), i.e. 51 ticks later; RETRACT likewise after
``retract_after_s`` (500 ms).  The log stamps a tick's messages with
CLOCK_MONOTONIC *after* the tick, i.e. grid time + that tick's lateness + its
cost, so in log time

    transition - last command = threshold + 1 tick
                                + (lateness + cost of the transition's tick, + skipped slots)
                                - (lateness + cost of the last command's tick).

A tick wakes less than a period late (later slots are skipped), but it is
logged after the IK, so a preemption inside it delays its stamp by any
amount; the tick of the last command is at the kill, when the dying process
takes CPU (its stamp was up to 2.6 ms late here).  Only the upper bound is a
safety property, and preempting the last command's tick makes the measured
interval shorter, so :data:`EARLY_SLACK_MS` is generous (10 ms: the
log-time floor only rules out a gross error); that HOLD comes no earlier
than the threshold is checked exactly on the grid, with the gap of the
transition's ``detail`` (the supervisor's own tick time, in the process's
JSON).  :data:`HOLD_LATE_MS` allows 4 ms of lateness and preemption to the
HOLD tick: HOLD is logged 41-55 ms after the last accepted command.  RETRACT
gets :data:`RETRACT_LATE_MS` (491-520 ms): in HOLD the arm already stands still, so
a retraction starting a few ms late endangers nothing, whereas a late HOLD
would let the arm follow a prediction past its horizon.

The master's link fade starts on the first tick more than ``fade_after_s``
(30 ms) after the last state and reaches zero ``fade_s`` (15 ms) later: zero
force 45 ms after the last state (the rounding residue of the 15th decrement
is snapped to zero); the last state left the slave before the kill, so
the force must be zero (below :data:`ZERO_FORCE_N`) within
:data:`ZERO_FORCE_MS` (50 ms) of the kill.  The killed slave's log loses at
most ``LIVE_FLUSH_S`` (90 ms) of unflushed chunk plus the deferred writer's
lag: its last message is within :data:`LOST_LOG_MS` (100 ms) of the kill.

Run ``pytest -s`` to see the measured figures (one ``measured:`` line each).
"""

from __future__ import annotations

import math
import re
import signal
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from telesurg.link import MsgType, generate_keyfile
from telesurg.link._wire import BODY_LEN, pack_header, unpack_header
from telesurg.teleop import SessionRecord, SupervisorParams, default_model_path, load_default_model, read_session

from ._live_procs import (
    ProcGroup,
    RecordingRelay,
    SafetyEvent,
    accepted_command_ns,
    free_udp_port,
    host_port,
    last_accepted_command_ns,
    read_status,
    safety_events,
    wait_until,
    write_still_hand_csv,
)

pytestmark = pytest.mark.slow

_MS = 1_000_000
_PARAMS = SupervisorParams()
HOLD_MS = _PARAMS.hold_after_s * 1e3
RETRACT_MS = _PARAMS.retract_after_s * 1e3
TICK_MS = 1.0
#: How late (ms) the tick of the last accepted command may have been logged after its slot (see the notes).
EARLY_SLACK_MS = 10.0
#: How late (ms) the HOLD tick may be logged after its slot (lateness, cost, a skipped slot).
HOLD_LATE_MS = 4.0
#: The same for RETRACT (see the module notes for why it is looser).
RETRACT_LATE_MS = 19.0
#: The master's force is "zero" below this (N): the fade's gain is 2e-16 one tick before exact 0.
ZERO_FORCE_N = 1e-9
#: Zero force on the hand at most this long after the slave's death (ms).
ZERO_FORCE_MS = 50.0
#: A SIGKILLed log keeps everything up to this long before the kill (ms).
LOST_LOG_MS = 100.0
#: The stall netem makes, and when (s after netem starts: the expert is on the skin by then).
OUTAGE_MS = 25.0
OUTAGE_AT_S = 4.5
#: Force on the hand (N, the master's status) at which the slave is killed: the expert is pressing.
KILL_FORCE_N = 1.0
#: The slave's log must show contact (force > 1 N) this long before the kill (ms; it loses up to 100 ms).
CONTACT_WINDOW_MS = 250.0
#: Seed of the attack datagrams.
ATTACK_SEED = 20240617
#: How long a scenario may wait for anything (s); the file stays far below.
WAIT_S = 30.0
#: Re-arm requests (SIGUSR1) are repeated this often until the slave reports it left FAULT.
REARM_EVERY_S = 0.35


def _measured(name: str, **figures: Any) -> None:
    """Print one line of measured figures (visible with ``pytest -s``)."""
    text = ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in figures.items())
    print(f"measured: {name}: {text}")


def _ms(ns: int | float) -> float:
    return float(ns) / _MS


def _gap_ms(detail: str) -> float:
    m = re.fullmatch(r"gap ([0-9.]+) ms", detail)
    assert m is not None, f"expected the transition detail 'gap X ms', found {detail!r}"
    return float(m.group(1))


# ============================================================================ launches
@pytest.fixture(scope="module")
def common_args(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    """The key and the model every slave and master gets (the model fitted once, here, before any child)."""
    load_default_model()
    key = generate_keyfile(tmp_path_factory.mktemp("key") / "live.key")
    return ["--key", str(key), "--model", str(default_model_path())]


def _pressing(status_path: Path, after_s: float) -> bool:
    """The master's status says the expert presses (force on the hand above :data:`KILL_FORCE_N`) after ``after_s``."""
    st = read_status(status_path)
    return st is not None and (st.get("t_s") or 0.0) >= after_s and (st.get("force_N") or 0.0) > KILL_FORCE_N


def _trial_time_reached(status_path: Path, t_s: float) -> bool:
    st = read_status(status_path)
    return st is not None and (st.get("t_s") or 0.0) >= t_s


def _reported_safety(status_path: Path) -> str | None:
    """The slave's state as the master last saw it (its status file, refreshed once a second)."""
    st = read_status(status_path)
    return None if st is None else st.get("safety")


# ---------------------------------------------------------------- stall, then the slave killed
@dataclass(frozen=True)
class StallRun:
    """Slave, netem (one stall), expert master; the slave SIGKILLed while the expert presses."""

    slave: SessionRecord
    master: SessionRecord
    kill_ns: int
    master_json: dict[str, Any]
    netem_json: dict[str, Any]


@pytest.fixture(scope="module")
def stall_run(common_args: list[str], tmp_path_factory: pytest.TempPathFactory) -> StallRun:
    """Netem stalls the link 25 ms at 4.5 s; the slave is SIGKILLed once the force on the hand exceeds 1 N."""
    work = tmp_path_factory.mktemp("stall")
    group = ProcGroup(work, common_args)
    status = work / "master.status"
    try:
        netem_addr = f"127.0.0.1:{free_udp_port()}"
        slave = group.slave("slave")
        master = group.master(netem_addr, "master", "--operator", "expert", "--duration-s", "30",
                              "--status-file", str(status))
        slave_addr = slave.wait_ready()
        master.wait_ready()  # its HELLOs go unanswered until netem is up (the master waits 10 s)
        netem = group.netem(netem_addr, slave_addr, "netem", "--outage-ms", f"{OUTAGE_MS:g}",
                            "--outage-at-s", f"{OUTAGE_AT_S:g}")
        assert netem.wait_ready() == netem_addr
        # past the stall (trial time lags netem's clock by the handshake, < 0.2 s) and pressing on the skin
        wait_until(lambda: _pressing(status, OUTAGE_AT_S + 0.3), WAIT_S, "the expert pressing after the stall",
                   watch=(slave, master, netem))
        kill_ns = slave.kill()
        time.sleep(0.3)  # the master fades the force out meanwhile
        master_json = master.stop()
        netem_json = netem.stop()
    finally:
        group.close()
    return StallRun(read_session(work / "slave.mcap"), read_session(work / "master.mcap"), kill_ns, master_json,
                    netem_json)


# ---------------------------------------------------------------- the proxy killed and restarted
@dataclass(frozen=True)
class ProxyKillRun:
    """Slave, netem, a still replayed hand; netem SIGKILLed, restarted on its port; re-armed from the master."""

    slave: SessionRecord
    slave_json: dict[str, Any]
    master_json: dict[str, Any]
    kill_ns: int
    restarted_ns: int
    rearm_requests_ns: list[int]


@pytest.fixture(scope="module")
def proxy_run(common_args: list[str], tmp_path_factory: pytest.TempPathFactory) -> ProxyKillRun:
    """Netem SIGKILLed with the hand at rest, restarted in RETRACT, then re-arm requests until the slave re-arms."""
    work = tmp_path_factory.mktemp("proxy")
    hand = work / "still_hand.csv"
    # from 12 mm above the skin to 6 mm above it in 1 s, then still (the arm never touches the patient)
    write_still_hand_csv(hand, z_start_mm=-12.0, z_hold_mm=-6.0, move_s=1.0, total_s=60.0)
    group = ProcGroup(work, common_args)
    status = work / "master.status"
    try:
        netem_addr = f"127.0.0.1:{free_udp_port()}"
        slave = group.slave("slave")
        master = group.master(netem_addr, "master", "--operator", str(hand), "--duration-s", "60",
                              "--status-file", str(status))
        slave_addr = slave.wait_ready()
        master.wait_ready()
        netem = group.netem(netem_addr, slave_addr, "netem")
        assert netem.wait_ready() == netem_addr
        wait_until(lambda: _trial_time_reached(status, 1.2), WAIT_S, "the hand at rest", watch=(slave, master))
        kill_ns = netem.kill()
        time.sleep((RETRACT_MS + 100.0) * 1e-3)  # the slave is in RETRACT now
        netem2 = group.netem(netem_addr, slave_addr, "netem2")
        assert netem2.wait_ready() == netem_addr, "netem did not get its port back"
        restarted_ns = time.monotonic_ns()
        # the master sees FAULT once its HELLO has made a new session through the new netem
        wait_until(lambda: _reported_safety(status) == "FAULT", WAIT_S, "the slave reporting FAULT",
                   watch=(slave, master, netem2))
        requests: list[int] = []
        t_end = time.monotonic() + WAIT_S
        while _reported_safety(status) not in ("FRESH", "PREDICTING"):
            # A refused request ("link not fresh": the master's rate controller is still ramping up after the
            # outage, so commands arrive less often than fresh_s) needs a new rising edge: the bit is held 200
            # ticks, so a request every 350 ms is one edge each.
            assert time.monotonic() < t_end, f"no re-arm after {len(requests)} requests"
            requests.append(time.monotonic_ns())
            master.send(signal.SIGUSR1)
            time.sleep(REARM_EVERY_S)
        master_json = master.stop()
        slave_json = slave.stop(grace_s=3.0)  # it stops on the master's BYE
        netem2.stop()
    finally:
        group.close()
    return ProxyKillRun(read_session(work / "slave.mcap"), slave_json, master_json, kill_ns, restarted_ns, requests)


# ---------------------------------------------------------------- the master killed, then attacks
@dataclass(frozen=True)
class Attack:
    """One datagram sent to the slave after the master's death."""

    kind: str
    data: bytes
    from_relay: bool
    """Sent from the relay's socket (the source the slave knows as the master's) or from a fresh socket."""


@dataclass(frozen=True)
class MasterKillRun:
    """Slave, recording relay, expert master; the master SIGKILLed, then the slave attacked."""

    slave: SessionRecord
    slave_json: dict[str, Any]
    kill_ns: int
    last_forwarded_ns: int
    """When the relay forwarded the master's last datagram."""
    forwarded_data: int
    """Data datagrams (not handshakes) the relay forwarded from the master."""
    phases_ns: list[tuple[int, int]]
    """First and last send time of the attacks in HOLD, then in RETRACT."""
    sent: dict[tuple[str, bool], int]
    """Attack datagrams sent, by (kind, from the relay's socket)."""


def _flip_bit(data: bytes, bit: int) -> bytes:
    b = bytearray(data)
    b[bit // 8] ^= 1 << (bit % 8)
    return bytes(b)


def _attacks(recorded: list[bytes], rng: np.random.Generator) -> list[Attack]:
    """Replays, bit flips, truncations, random bytes and forged tags, built from what the master sent.

    The forged datagrams carry a header the slave cannot tell from a real one
    (the live session id, a sequence number above any accepted, the right
    type, flags and length) and a random body and tag.
    """
    data = [d for d in recorded if d[3] >= int(MsgType.COMMAND)]
    heads = [unpack_header(d) for d in data]
    session = heads[-1].session_id
    live = [(d, h) for d, h in zip(data, heads, strict=True) if h.session_id == session]
    hellos = [d for d in recorded if d[3] == int(MsgType.HELLO)]
    top = max(h.seq for _, h in live)
    out: list[Attack] = [Attack("hello replay", d, True) for d in hellos[:5]]
    picks = [live[i] for i in rng.choice(len(live), size=min(300, len(live)), replace=False)]
    for k, (d, _) in enumerate(picks[:200]):
        out.append(Attack("replay", d, k % 4 != 0))
    for d, _ in picks[200:300]:
        out.append(Attack("bit flip", _flip_bit(d, int(rng.integers(len(d) * 8))), True))
    for k, (d, _) in enumerate(picks[:100]):
        out.append(Attack("truncated", d[: int(rng.integers(len(d)))], k % 2 == 0))
    for k in range(100):
        out.append(Attack("random", rng.bytes(int(rng.integers(1, 160))), k % 2 == 0))
    body_len = BODY_LEN[int(MsgType.COMMAND)]
    for k in range(75):
        h = live[-1][1]._replace(seq=top + 1 + k, type=int(MsgType.COMMAND), body_len=body_len)
        out.append(Attack("forged tag", pack_header(h) + rng.bytes(body_len), k % 3 != 0))
    return out


def _send_phase(attacks: list[Attack], relay: RecordingRelay, fresh: socket.socket, slave_addr: tuple[str, int],
                sent: dict[tuple[str, bool], int]) -> tuple[int, int]:
    """Send ``attacks`` in bursts of 25 (the slave drains 256 a tick); return the first and last send times."""
    t0 = time.monotonic_ns()
    for k, a in enumerate(attacks):
        if a.from_relay:
            relay.send_upstream(a.data)
        else:
            fresh.sendto(a.data, slave_addr)
        sent[(a.kind, a.from_relay)] = sent.get((a.kind, a.from_relay), 0) + 1
        if k % 25 == 24:
            time.sleep(0.002)
    return t0, time.monotonic_ns()


def _sleep_until_ns(t_ns: int) -> None:
    left = (t_ns - time.monotonic_ns()) * 1e-9
    if left > 0:
        time.sleep(left)


@pytest.fixture(scope="module")
def master_kill_run(common_args: list[str], tmp_path_factory: pytest.TempPathFactory) -> MasterKillRun:
    """The master SIGKILLed 2.5 s into the trial; attacks at +100 ms (HOLD) and +650 ms (RETRACT)."""
    work = tmp_path_factory.mktemp("attack")
    group = ProcGroup(work, common_args)
    status = work / "master.status"
    fresh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        fresh.bind(("127.0.0.1", 0))
        relay = group.relay()
        slave = group.slave("slave")
        master = group.master(relay.listen_address, "master", "--operator", "expert", "--duration-s", "30",
                              "--status-file", str(status))
        slave_addr = slave.wait_ready()
        relay.set_forward(slave_addr)
        master.wait_ready()
        wait_until(lambda: _trial_time_reached(status, 2.5), WAIT_S, "the expert on the skin",
                   watch=(slave, master))
        kill_ns = master.kill()
        time.sleep(0.02)  # what the master sent before it died has reached the relay
        recorded = relay.recorded()
        attacks = _attacks([d.data for d in recorded], np.random.default_rng(ATTACK_SEED))
        half = len(attacks) // 2
        to = host_port(slave_addr)
        sent: dict[tuple[str, bool], int] = {}
        _sleep_until_ns(kill_ns + 100 * _MS)  # in HOLD
        phases = [_send_phase(attacks[:half], relay, fresh, to, sent)]
        _sleep_until_ns(kill_ns + int((RETRACT_MS + 150.0) * _MS))  # in RETRACT
        phases.append(_send_phase(attacks[half:], relay, fresh, to, sent))
        _sleep_until_ns(kill_ns + int((RETRACT_MS + 600.0) * _MS))
        slave_json = slave.stop()
    finally:
        fresh.close()
        group.close()
    return MasterKillRun(read_session(work / "slave.mcap"), slave_json, kill_ns, recorded[-1].t_ns,
                         sum(1 for d in recorded if d.data[3] >= int(MsgType.COMMAND)), phases, sent)


# ============================================================================ checks
def _ladder_after(events: list[SafetyEvent], t_ns: int) -> list[SafetyEvent]:
    """Transitions after ``t_ns`` without the FRESH ⇄ PREDICTING flicker."""
    flicker = {("FRESH", "PREDICTING"), ("PREDICTING", "FRESH")}
    return [e for e in events if e.t_ns > t_ns and (e.from_state, e.to_state) not in flicker]


def _hold_and_retract(rec: SessionRecord, summary: list[dict[str, Any]], kill_ns: int, what: str
                      ) -> tuple[float, float, float]:
    """Check HOLD and RETRACT against the last accepted command; return (last - kill, HOLD, RETRACT) in ms."""
    events = safety_events(rec)
    ladder = _ladder_after(events, kill_ns)
    assert [e.to_state for e in ladder[:2]] == ["HOLD", "RETRACT"], f"{what}: ladder after the kill {ladder}"
    hold, retract = ladder[0], ladder[1]
    assert (hold.reason, retract.reason) == ("prediction horizon exceeded", "link lost")
    command = rec.of("command")
    assert command is not None
    last = last_accepted_command_ns(command, hold.t_ns)
    assert kill_ns - HOLD_MS * _MS <= last <= kill_ns + EARLY_SLACK_MS * _MS, (
        f"{what}: the last accepted command is {_ms(last - kill_ns):.1f} ms from the kill, expected the link's "
        f"last one, at the kill")
    hold_ms, retract_ms = _ms(hold.t_ns - last), _ms(retract.t_ns - last)
    assert HOLD_MS + TICK_MS - EARLY_SLACK_MS <= hold_ms <= HOLD_MS + TICK_MS + HOLD_LATE_MS, (
        f"{what}: HOLD {hold_ms:.2f} ms after the last accepted command")
    assert RETRACT_MS + TICK_MS - EARLY_SLACK_MS <= retract_ms <= RETRACT_MS + TICK_MS + RETRACT_LATE_MS, (
        f"{what}: RETRACT {retract_ms:.2f} ms after the last accepted command")
    # on the supervisor's own grid: the gap in the transitions' detail (the process's JSON)
    hold_gap = _gap_ms([tr for tr in summary if tr["to"] == "HOLD"][-1]["detail"])
    retract_gap = _gap_ms([tr for tr in summary if tr["to"] == "RETRACT"][-1]["detail"])
    assert HOLD_MS < hold_gap <= HOLD_MS + TICK_MS + HOLD_LATE_MS, summary
    assert RETRACT_MS < retract_gap <= RETRACT_MS + TICK_MS + RETRACT_LATE_MS, summary
    return _ms(last - kill_ns), hold_ms, retract_ms


def _force_norm(topic: Any) -> np.ndarray:
    return np.linalg.norm(topic.column("force_N"), axis=1)


# ---------------------------------------------------------------- 1. the proxy killed
def test_proxy_killed_hold_retract_then_fault_until_rearm(proxy_run: ProxyKillRun) -> None:
    """Proxy SIGKILLed: HOLD, RETRACT on time; restarted: FAULT, latched until the master re-arms."""
    run = proxy_run
    last_ms, hold_ms, retract_ms = _hold_and_retract(run.slave, run.slave_json["safety"], run.kill_ns, "proxy kill")
    ladder = _ladder_after(safety_events(run.slave), run.kill_ns)
    assert [(e.to_state, e.reason) for e in ladder[2:4]] == [
        ("FAULT", "link returned after retract"), ("FRESH", "rearm")], ladder
    fault, rearmed = ladder[2], ladder[3]
    assert ladder[1].t_ns < run.restarted_ns <= fault.t_ns, "FAULT must come with the restarted proxy"
    # FAULT latched: nothing but the re-arm left it, and only after a request was made while the link was back
    assert fault.t_ns < run.rearm_requests_ns[0] <= rearmed.t_ns
    assert not [e for e in safety_events(run.slave) if fault.t_ns < e.t_ns < rearmed.t_ns]
    # ... and the re-arm answers a request: the first command carrying the new REARM edge
    since_request_ms = _ms(rearmed.t_ns - max(r for r in run.rearm_requests_ns if r <= rearmed.t_ns))
    assert since_request_ms <= 50.0, f"re-armed {since_request_ms:.1f} ms after the last request"
    command = run.slave.of("command")
    assert command is not None
    accepted = accepted_command_ns(command)
    in_fault = int(np.count_nonzero((accepted > fault.t_ns) & (accepted < run.rearm_requests_ns[0])))
    assert in_fault >= 20, "the link was back while the slave stayed in FAULT"
    assert run.slave_json["link"]["sessions"] >= 2, "the master made a new session through the new proxy"
    assert run.slave_json["final_state"] in ("IDLE", "FRESH", "PREDICTING")
    _measured("proxy kill", last_command_after_kill_ms=last_ms, hold_ms=hold_ms, retract_ms=retract_ms,
              fault_after_restart_ms=_ms(fault.t_ns - run.restarted_ns),
              commands_accepted_in_fault=in_fault, rearm_requests=len(run.rearm_requests_ns),
              rearm_refusals=run.slave_json["rearm_refusals"],
              rearm_after_first_request_ms=_ms(rearmed.t_ns - run.rearm_requests_ns[0]),
              rearm_after_its_request_ms=since_request_ms,
              source_drops=run.slave_json["link"]["dropped"]["source"])


# ---------------------------------------------------------------- 2. the master killed
def test_master_killed_hold_then_retract(master_kill_run: MasterKillRun) -> None:
    """Master SIGKILLed: HOLD, then RETRACT, on time after the last command the slave accepted."""
    run = master_kill_run
    last_ms, hold_ms, retract_ms = _hold_and_retract(run.slave, run.slave_json["safety"], run.kill_ns,
                                                     "master kill")
    _measured("master kill", last_command_after_kill_ms=last_ms, hold_ms=hold_ms, retract_ms=retract_ms)


# ---------------------------------------------------------------- 3, 4. the slave killed
def test_slave_killed_force_on_the_hand_fades_to_zero(stall_run: StallRun) -> None:
    """Slave SIGKILLed while the expert presses: the force on the hand is zero within 50 ms, and stays zero."""
    run = stall_run
    rendered = run.master.of("rendered_force")
    wrench = run.slave.of("wrench")
    received = run.master.of("wrench")
    assert rendered is not None and wrench is not None and received is not None
    f = _force_norm(rendered)
    t = rendered.t_ns
    before = t < run.kill_ns
    assert before.any() and (t > run.kill_ns + 2 * ZERO_FORCE_MS * _MS).any(), "the master ran on after the kill"
    f_before = float(f[before][-1])
    slave_f = _force_norm(wrench)
    slave_recent = float(slave_f[wrench.t_ns > run.kill_ns - CONTACT_WINDOW_MS * _MS].max())
    assert slave_recent > 1.0, "the slave's wrench shows contact before the kill"
    assert f_before > 0.1, f"the force on the hand before the kill was {f_before:.3f} N"
    after = np.flatnonzero(~before)
    nonzero = after[f[after] > ZERO_FORCE_N]
    assert nonzero.size == 0 or nonzero[-1] + 1 < t.size, "the force on the hand never reached zero"
    t_zero = int(t[after[0] if nonzero.size == 0 else nonzero[-1] + 1])  # zero from here to the end
    zero_ms = _ms(t_zero - run.kill_ns)
    assert zero_ms <= ZERO_FORCE_MS, f"force on the hand zero {zero_ms:.1f} ms after the slave's death"
    last_state_ns = int(received.t_ns[-1])
    assert last_state_ns <= run.kill_ns + EARLY_SLACK_MS * _MS
    exact = after[f[after] == 0.0]
    _measured("slave kill", force_before_N=f_before, slave_force_before_N=slave_recent, zero_after_kill_ms=zero_ms,
              zero_after_last_state_ms=_ms(t_zero - last_state_ns),
              exact_zero_after_kill_ms=_ms(int(t[exact[0]]) - run.kill_ns) if exact.size else math.nan)


def test_killed_slave_log_is_readable_up_to_the_kill(stall_run: StallRun) -> None:
    """The SIGKILLed slave's log opens (incomplete) and reaches to within 100 ms of the kill."""
    rec = stall_run.slave
    assert rec.process == "slave" and not rec.complete and rec.stopped is not None
    last_ns = max(int(tp.t_ns[-1]) for tp in rec.topics.values())
    lost_ms = _ms(stall_run.kill_ns - last_ns)
    assert -2.0 <= lost_ms <= LOST_LOG_MS, f"the log's last message is {lost_ms:.1f} ms before the kill"
    command = rec.of("command")
    assert command is not None and np.all(np.diff(command.t_ns) > 0)
    _measured("killed log", lost_span_ms=lost_ms, messages=sum(rec.message_counts.values()))


# ---------------------------------------------------------------- 5. a 25 ms stall
def test_a_25_ms_stall_is_bridged_without_hold_or_a_force_step(stall_run: StallRun) -> None:
    """A 25 ms stall: PREDICTING only at the slave; at the master the force is held and does not jump on return.

    The bound on the step: no larger than the largest tick-to-tick change of
    the rendered force within 1.5 s of the stall (about 3000 ticks of the same
    contact phase), i.e. the hand feels nothing it does not feel anyway; a
    step above it would be a one-in-3000 event if the return were an ordinary
    tick.  That the force did not drop out during the stall is checked on
    its own (a drop-out to zero could hide under that bound at a light touch).
    """
    run = stall_run
    events = [e for e in safety_events(run.slave) if e.t_ns < run.kill_ns]
    assert {e.to_state for e in events} <= {"FRESH", "PREDICTING"}, events
    # the stall as the slave saw it: the longest gap between accepted commands, and its PREDICTING episode
    command = run.slave.of("command")
    assert command is not None
    acc = accepted_command_ns(command)
    i = int(np.argmax(np.diff(acc)))
    slave_gap_ms = _ms(acc[i + 1] - acc[i])
    assert OUTAGE_MS - 2.0 <= slave_gap_ms < HOLD_MS, f"the slave's longest command gap is {slave_gap_ms:.1f} ms"
    episodes = [(a, b) for a, b in zip(events, events[1:], strict=False)
                if a.to_state == "PREDICTING" and b.from_state == "PREDICTING"]
    longest = max(_ms(b.t_ns - a.t_ns) for a, b in episodes)
    assert OUTAGE_MS - 5.0 <= longest < HOLD_MS, f"longest PREDICTING episode {longest:.1f} ms"
    # the stall as the master saw it: the longest gap between received states
    received = run.master.of("wrench")
    rendered = run.master.of("rendered_force")
    assert received is not None and rendered is not None
    rx = received.t_ns[received.t_ns < run.kill_ns]
    j = int(np.argmax(np.diff(rx)))
    gap_start, back = int(rx[j]), int(rx[j + 1])
    master_gap_ms = _ms(back - gap_start)
    assert OUTAGE_MS - 2.0 <= master_gap_ms < HOLD_MS, f"the master's longest state gap is {master_gap_ms:.1f} ms"
    t, f = rendered.t_ns, rendered.column("force_N")
    k = int(np.searchsorted(t, back))
    assert t[k] == back, "the rendered force is logged in the tick that received the state"
    step = np.linalg.norm(np.diff(f, axis=0), axis=1)  # step[k - 1]: tick k - 1 -> k
    at_return = float(step[k - 1])
    after_return = float(step[k - 1 : k + 10].max())
    # tick-to-tick changes elsewhere in the same contact phase (±1.5 s), stall and return excluded
    window = (t[1:] > gap_start - 1500 * _MS) & (t[1:] < min(back + 1500 * _MS, run.kill_ns))
    window &= (t[1:] < gap_start) | (t[1:] > back + 20 * _MS)
    elsewhere = step[window]
    assert elsewhere.size > 1000
    largest, p99 = float(elsewhere.max()), float(np.percentile(elsewhere, 99))
    f_at = float(np.linalg.norm(f[k]))
    k0 = int(np.searchsorted(t, gap_start))
    norm = np.linalg.norm(f, axis=1)
    f_start, f_gap_min = float(norm[k0]), float(norm[k0:k].min())
    _measured("stall", slave_gap_ms=slave_gap_ms, longest_predicting_ms=longest, master_gap_ms=master_gap_ms,
              force_at_gap_start_N=f_start, min_force_in_gap_N=f_gap_min,
              force_at_return_N=f_at, step_at_return_N=at_return, largest_step_10_ticks_N=after_return,
              largest_step_elsewhere_N=largest, p99_step_elsewhere_N=p99)
    # bridged: the force predictor held the force through the stall (no drop-out; the fade waits 30 ms)
    assert f_gap_min >= 0.5 * f_start, f"the force fell from {f_start:.3f} N to {f_gap_min:.3f} N in the stall"
    assert after_return <= largest, (
        f"force step {after_return:.4f} N when states returned, larger than any tick-to-tick change "
        f"({largest:.4f} N) within 1.5 s of the stall")


# ---------------------------------------------------------------- 6. attacks on the slave
def test_attacks_after_the_master_died_are_dropped_and_never_move_the_arm(master_kill_run: MasterKillRun) -> None:
    """Replayed, flipped, truncated, random and forged datagrams in HOLD and RETRACT: all dropped and counted,
    no FRESH, no command accepted after the master's last."""
    run = master_kill_run
    events = safety_events(run.slave)
    after = [e for e in events if e.t_ns > run.kill_ns]
    (p1_start, p1_end), (p2_start, p2_end) = run.phases_ns
    # a command the master sent just before it died may still land (a tick later); nothing after it makes FRESH
    assert not [e for e in after if e.to_state == "FRESH" and e.t_ns > run.last_forwarded_ns + EARLY_SLACK_MS * _MS
                ], after
    assert [e.to_state for e in _ladder_after(events, run.kill_ns)] == ["HOLD", "RETRACT"]
    assert run.slave_json["final_state"] == "RETRACT"
    hold = next(e for e in after if e.to_state == "HOLD")
    retract = next(e for e in after if e.to_state == "RETRACT")
    assert hold.t_ns < p1_start and p1_end < retract.t_ns < p2_start, "the attacks hit HOLD and RETRACT"
    # no command accepted after the last one the master sent
    command = run.slave.of("command")
    assert command is not None
    accepted = accepted_command_ns(command)
    assert accepted.max() <= run.last_forwarded_ns + EARLY_SLACK_MS * _MS
    assert not np.any(accepted >= p1_start)
    link = run.slave_json["link"]
    assert link["accepted"] <= run.forwarded_data, "no more data packets accepted than the master's own"
    # every attack datagram counted as a drop of its kind (counts only grow: the last snapshot before the attacks
    # is a lower baseline)
    snaps = run.slave.of("link")
    assert snaps is not None
    base = [m["metrics"]["dropped"] for tt, m in zip(snaps.t_ns.tolist(), snaps.messages, strict=True)
            if tt < p1_start][-1]
    grown = {g: link["dropped"][g] - base[g] for g in link["dropped"]}
    n = run.sent
    expect = {
        "replay": n.get(("replay", True), 0),
        "auth": n.get(("forged tag", True), 0),
        "malformed": n.get(("truncated", True), 0) + n.get(("truncated", False), 0),
        "source": n.get(("replay", False), 0) + n.get(("forged tag", False), 0),
    }
    for group, k in expect.items():
        assert k > 0 and grown[group] >= k, f"{group}: {grown[group]} drops for {k} such datagrams ({grown})"
    not_handshake = sum(v for (kind, _), v in n.items() if kind != "hello replay")
    assert sum(grown.values()) >= not_handshake, (grown, n)
    _measured("attacks", sent=sum(n.values()), drops_grown=grown, by_reason=link["dropped_by_reason"],
              accepted=link["accepted"], forwarded_data=run.forwarded_data,
              hold_to_attack_ms=_ms(p1_start - hold.t_ns))
