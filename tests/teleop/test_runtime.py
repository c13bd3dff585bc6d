"""The live runtime's loop on a simulated clock and an in-memory network."""

from __future__ import annotations

import numpy as np
import pytest

from telesurg._clock import SimClock
from telesurg.link import Button, Command, Endpoint, MsgType, Reasoned, State
from telesurg.teleop import Scheduler
from telesurg.teleop._runtime import Runtime, RuntimeConfig, ValueErrorInjector

from ..link.conftest import FakeNet

PSK = bytes(range(32))
M_ADDR, S_ADDR = ("127.0.0.1", 5001), ("127.0.0.1", 5002)


class SpinClock(SimClock):
    def now_ns(self) -> int:
        return self.advance(1_000)


def sim_scheduler(clock: SimClock) -> Scheduler:
    return Scheduler(1e-3, spin_s=2e-4, clock=clock, sleep=lambda s: clock.advance(int(s * 1e9)))


class MasterEcho:
    """Sends z = tick time in ms; records what comes back."""

    def __init__(self, n: int) -> None:
        self.n, self.i, self.got = n, 0, []

    def tick(self, t_s: float, received, *, estop: bool = False):  # noqa: ANN001, ANN201
        self.i += 1
        if received is not None:
            self.got.append(received)
        return Command(0.0, 0.0, 1000.0 * t_s, 1.0, 0.0, 0.0, 0.0, 0.0, int(Button.ENABLE))

    @property
    def done(self) -> bool:
        return self.i >= self.n


class SlaveEcho:
    def __init__(self) -> None:
        self.got, self.estops = [], 0

    def tick(self, t_s: float, received, *, estop: bool = False):  # noqa: ANN001, ANN201
        self.estops += estop
        if received is not None:
            self.got.append(received)
        z = received.z_mm if received is not None else 0.0
        return State(0.0, 0.0, 1.0 + z, 0.0, 0.0, 0.0, 0.0, 0.0, z, 0.0, 1, 1)

    done = False


def test_master_and_slave_in_lockstep_over_the_link() -> None:
    """Both runtimes in one simulated world, one tick each in turn on a shared clock."""
    net = FakeNet()
    clock = SpinClock()
    slave_ep = Endpoint(net.socket(S_ADDR), role="slave", psk=PSK, clock=clock)
    master_ep = Endpoint(net.socket(M_ADDR), role="master", psk=PSK, peer=S_ADDR, clock=clock)
    master, slave = MasterEcho(200), SlaveEcho()
    rm = Runtime(master_ep, master, scheduler=sim_scheduler(clock))
    rs = Runtime(slave_ep, slave, scheduler=sim_scheduler(clock))
    master_ep.poll()
    slave_ep.poll()
    master_ep.poll()
    assert master_ep.established
    rm.begin()
    rs.begin()
    going = {"m": True, "s": True}
    for _ in range(1000):
        if going["m"]:
            going["m"] = rm.tick_once()
            if not going["m"]:
                rm.finish()
        if going["s"]:
            going["s"] = rs.tick_once()
            if not going["s"]:
                rs.finish()
        if not any(going.values()):
            break
    m, s = rm._summary(), rs._summary()
    assert m["stopped_by"] == "trial done" and s["stopped_by"] == "peer said BYE"
    assert m["ticks"] == 200
    assert len(slave.got) >= 190 and len(master.got) >= 190
    zs = [c.z_mm for c in slave.got]
    assert zs == sorted(zs)  # never an older command after a newer one
    assert s["link"]["dropped"]["malformed"] == 0
    assert set(s["stage_us"]) == {"poll", "station", "send", "tick"}


def test_value_errors_injected_at_the_source() -> None:
    rng = np.random.default_rng(12)
    inj = ValueErrorInjector(0.12, rng)
    cmd = Command(1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1)
    outs = [inj.apply(k * 1e-3, int(MsgType.COMMAND), cmd) for k in range(5000)]
    changed = [o for o in outs if o != cmd]
    assert len(changed) == inj.injected
    # binomial(5000, 0.12): 600 +- 23; a bit flip can leave a value unchanged only if it is... never (one bit differs)
    assert abs(inj.injected - 600) < 5 * 23
    for o in changed:
        assert o[3:] == cmd[3:]  # orientation and buttons never touched
        assert sum(a != b for a, b in zip(o[:3], cmd[:3], strict=True)) == 1


def test_handshake_timeout() -> None:
    net = FakeNet()
    clock = SpinClock()
    ep = Endpoint(net.socket(M_ADDR), role="master", psk=PSK, peer=S_ADDR, clock=clock)
    r = Runtime(ep, MasterEcho(10), RuntimeConfig(handshake_timeout_s=0.05), scheduler=sim_scheduler(clock))
    s = r.run()
    assert s["stopped_by"] == "handshake timeout" and s["ticks"] <= 60


@pytest.mark.parametrize("bad", [0.0, -1.0])
def test_config_validated(bad: float) -> None:
    from telesurg.errors import ConfigError

    with pytest.raises(ConfigError):
        RuntimeConfig(duration_s=bad)


def test_estop_reaches_the_station() -> None:
    net = FakeNet()
    clock = SpinClock()
    slave_ep = Endpoint(net.socket(S_ADDR), role="slave", psk=PSK, clock=clock)
    master_ep = Endpoint(net.socket(M_ADDR), role="master", psk=PSK, peer=S_ADDR, clock=clock)
    master_ep.poll()
    slave_ep.poll()
    master_ep.poll()
    master_ep.send(MsgType.COMMAND, Command(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1))
    master_ep.send(MsgType.ESTOP, Reasoned(7), paced=False)
    slave = SlaveEcho()
    sent = {"n": 0}

    def on_tick(t: float, rec: object, out: object) -> None:
        sent["n"] += 1
        if sent["n"] == 5:
            master_ep.send(MsgType.BYE, Reasoned(0), paced=False)

    r = Runtime(slave_ep, slave, RuntimeConfig(duration_s=1.0), scheduler=sim_scheduler(clock), on_tick=on_tick)
    s = r.run()
    assert slave.estops == 1 and s["peer_estop"]
    assert s["stopped_by"] == "peer said BYE"
