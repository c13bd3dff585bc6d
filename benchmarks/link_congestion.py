"""Congestion: the link through ``telesurg netem``'s bottleneck with ``telesurg flood`` competing.

Four processes on loopback, as a tele-operation session would run them: a
slave and a master (each an :class:`~telesurg.link.Endpoint` ticked at 1 kHz
by :class:`~telesurg.teleop.Scheduler`, sending a ``COMMAND`` / ``STATE`` on
every tick its rate controller allows), ``telesurg netem`` between them with
a bottleneck of ``--capacity`` bytes/s and a drop-tail queue of ``--queue``
bytes in each direction, and ``telesurg flood`` sending cross traffic
through the master→slave queue with an on/off pattern (10 s on, 5 s off).

One run per rate controller, the same scenario each time:

* ``fixed`` — no congestion control (every tick sends), the named baseline;
* ``aimd`` — loss-based additive increase, multiplicative decrease;
* ``delay`` — telesurg's delay-based control after BTP (the default);
* and an ``uncongested`` run (``delay``, no flood) for the reference RTT.

Printed (and written to ``OUT/congestion.json``): RTT median and p99 as the
master measures it (echo minus hold time, no clock synchronisation), loss and
queue drops of each direction at the proxy, the delivered-sample fraction
(packets the receiver accepted per 1 kHz tick), the mean rate, and p99 RTT
as a multiple of the uncongested p99; the rate and RTT traces go to
``OUT/congestion.png``.

Run: ``python benchmarks/link_congestion.py [--duration-s 60] [--out link-congestion]``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

PSK = bytes(range(32))
CLI = [sys.executable, "-c", "from telesurg.cli import main; main()"]
FLOOD_ON_S, FLOOD_OFF_S = 10.0, 5.0
FLOOD_START_S = 5.0


def station(role: str, controller: str | None, duration_s: float, peer_port: int | None,
            conn: Any) -> None:  # pragma: no cover - runs in a child process
    """One end: handshake, then 1 kHz ticks of poll + paced send; the results go back on ``conn``."""
    import gc

    from telesurg.link import Button, Command, Endpoint, MsgType, State, make_rate_controller
    from telesurg.teleop import Scheduler

    ctl = make_rate_controller(controller) if controller else None
    kw: dict[str, Any] = {"role": role, "psk": PSK, "controller": ctl}
    if role == "master":
        kw["peer"] = ("127.0.0.1", peer_port)
    ep = Endpoint.open(("127.0.0.1", 0), **kw)
    conn.send(ep.local_address[1])
    body: Any = (Command(0.0, 0.0, 10.0, 1.0, 0.0, 0.0, 0.0, 0.0, int(Button.ENABLE)) if role == "master"
                 else State(0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 10.0, 0.2, 1, 1))
    mtype = MsgType.COMMAND if role == "master" else MsgType.STATE
    want = MsgType.STATE if role == "master" else MsgType.COMMAND
    sched = Scheduler(1e-3, spin_s=2e-4)
    deadline = time.monotonic() + 10.0
    while not ep.established and time.monotonic() < deadline:  # handshake (the slave: until a first command)
        sched.wait()
        ep.poll()
        if ep.established:
            ep.send(mtype, body, paced=False)
    conn.send("ready")
    conn.recv()  # go
    gc.freeze()
    sched = Scheduler(1e-3, spin_s=2e-4)
    n_ticks = int(duration_s * 1000)
    fresh = np.zeros(n_ticks, dtype=bool)
    sent = np.zeros(n_ticks, dtype=bool)
    trace = []
    owd = []  # (receive time, one-way delay + clock offset) of every accepted packet, ns
    t0 = time.monotonic_ns()
    for _ in range(n_ticks):
        tick = sched.wait()
        if tick.slot >= n_ticks:
            break
        got = ep.poll()
        fresh[tick.slot] = any(r.type == want for r in got)
        owd += [(r.recv_time_ns - t0, r.recv_time_ns - r.send_time_ns) for r in got]
        sent[tick.slot] = ep.send(mtype, body)
        if tick.slot % 10 == 0:
            m = ctl.metrics() if ctl is not None else {}
            trace.append(((time.monotonic_ns() - t0) * 1e-9, m.get("rate_hz", 1000.0), m.get("rtt_ms", -1.0),
                          m.get("qdelay_ms", -1.0), m.get("loss", -1.0), m.get("decreases", -1.0),
                          m.get("feedback_timeouts", -1.0), m.get("rtt_min_ms", -1.0)))
    stats = ep.stats()
    stats["rtt_samples_ms"] = (np.fromiter(ep._rtt_ns, dtype=np.float64) * 1e-6).tolist()
    conn.send({"role": role, "stats": stats, "scheduler": sched.stats(), "fresh_fraction": float(fresh.mean()),
               "sent_fraction": float(sent.mean()), "trace": trace, "owd": owd})
    ep.close()


def _start_netem(slave_port: int, capacity: int, queue: int, duration_s: float) -> tuple[subprocess.Popen, int]:
    bottleneck = ["--capacity-bps", str(capacity), "--queue-bytes", str(queue)] if capacity else []
    proc = subprocess.Popen(
        [*CLI, "netem", "--listen", "127.0.0.1:0", "--forward", f"127.0.0.1:{slave_port}", *bottleneck,
         "--duration-s", str(duration_s), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    assert proc.stderr is not None
    line = proc.stderr.readline()
    m = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
    if m is None:
        proc.kill()
        raise RuntimeError(f"netem did not start: {line!r}")
    return proc, int(m.group(1))


def run_one(controller: str, *, flood: bool, duration_s: float, capacity: int, queue: int,
            flood_pps: float, flood_bytes: int) -> dict[str, Any]:
    ctx = mp.get_context("spawn")
    s_parent, s_child = ctx.Pipe()
    m_parent, m_child = ctx.Pipe()
    slave = ctx.Process(target=station, args=("slave", controller, duration_s, None, s_child))
    slave.start()
    slave_port = s_parent.recv()
    netem, netem_port = _start_netem(slave_port, capacity, queue, duration_s + 25)
    master = ctx.Process(target=station, args=("master", controller, duration_s, netem_port, m_child))
    master.start()
    m_parent.recv()
    for conn in (m_parent, s_parent):
        if not conn.poll(15):
            raise RuntimeError("handshake did not complete")
        conn.recv()
    for conn in (s_parent, m_parent):
        conn.send("go")
    flood_proc = None
    if flood:
        time.sleep(FLOOD_START_S)
        flood_proc = subprocess.Popen(
            [*CLI, "flood", "--target", f"127.0.0.1:{netem_port}", "--rate-pps", str(flood_pps),
             "--size-bytes", str(flood_bytes), "--duration-s", str(duration_s - FLOOD_START_S),
             "--on-s", str(FLOOD_ON_S), "--off-s", str(FLOOD_OFF_S), "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    res_m = m_parent.recv()
    res_s = s_parent.recv()
    master.join(10)
    slave.join(10)
    if flood_proc is not None:
        flood_proc.communicate(timeout=30)
    netem.terminate()
    out, _ = netem.communicate(timeout=30)
    net = json.loads(out) if out.strip() else {}
    rtt = np.asarray(res_m["stats"].pop("rtt_samples_ms"))
    res_s["stats"].pop("rtt_samples_ms")
    n = len(rtt)
    steady = rtt[n // 10 : n - n // 20] if n else rtt  # without the start-up ramp and the stop

    def direction(name: str) -> dict[str, Any]:
        d = net.get(name, {})
        inn = max(1, d.get("in", 0))
        return {"in": d.get("in"), "out": d.get("out"), "queue_drops": d.get("queue_drops"),
                "lost_fraction": (d.get("queue_drops", 0) + d.get("lost", 0)) / inn}

    return {
        "controller": controller, "flood": flood,
        "rtt_ms": {"p50": float(np.median(steady)), "p99": float(np.percentile(steady, 99)),
                   "max": float(steady.max())},
        "to_slave": direction("to_slave"), "to_master": direction("to_master"),
        "cross": net.get("cross"),
        # samples delivered per 1 kHz tick (the proxy's output count), and the fraction of ticks that
        # saw a fresh one (lower: a stall of either end delivers two in one tick)
        "delivered_per_tick": {name: net.get(name, {}).get("out", 0) / (duration_s * 1000)
                               for name in ("to_slave", "to_master")},
        "delivered_fraction": {"commands_at_slave": res_s["fresh_fraction"],
                               "states_at_master": res_m["fresh_fraction"]},
        "sent_fraction": {"master": res_m["sent_fraction"], "slave": res_s["sent_fraction"]},
        "mean_rate_hz": {"master": 1000 * res_m["sent_fraction"], "slave": 1000 * res_s["sent_fraction"]},
        "loop": {"master": res_m["scheduler"], "slave": res_s["scheduler"]},
        "trace": {"master": res_m["trace"]},
        "owd_at_slave": res_s["owd"],
    }


def figure(results: list[dict[str, Any]], path: Path, duration_s: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for r in results:
        tr = np.asarray(r["trace"]["master"])
        if tr.size == 0:
            continue
        tr = tr[tr[:, 0] <= duration_s - 1.0]  # the two ends stop a few ms apart: drop the last second
        label = r["controller"] + ("" if r["flood"] else " (no flood)")
        ax1.plot(tr[:, 0], tr[:, 1], label=label, lw=1)
        ok = tr[:, 2] > 0
        ax2.semilogy(tr[ok, 0], tr[ok, 2], label=label, lw=1)
    t = FLOOD_START_S
    while t < duration_s:
        for ax in (ax1, ax2):
            ax.axvspan(t, min(t + FLOOD_ON_S, duration_s), color="0.9", zorder=0)
        t += FLOOD_ON_S + FLOOD_OFF_S
    ax1.set_ylabel("master send rate (packets/s)")
    ax2.set_ylabel("smoothed RTT (ms)")
    ax2.set_xlabel("time (s); grey: flood on")
    ax1.legend(loc="lower right", fontsize=8)
    ax1.set_title("Link through a bottleneck with competing UDP traffic")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration-s", type=float, default=60.0)
    p.add_argument("--capacity", type=int, default=200_000, help="bottleneck, bytes/s")
    p.add_argument("--queue", type=int, default=32_768, help="drop-tail queue, bytes")
    p.add_argument("--flood-pps", type=float, default=400.0)
    p.add_argument("--flood-bytes", type=int, default=272)
    p.add_argument("--controllers", default="fixed,aimd,delay")
    p.add_argument("--out", type=Path, default=Path("link-congestion"))
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    common = dict(capacity=a.capacity, queue=a.queue, flood_pps=a.flood_pps, flood_bytes=a.flood_bytes)
    results = [run_one("delay", flood=False, duration_s=min(a.duration_s, 15.0), **common)]
    for c in a.controllers.split(","):
        results.append(run_one(c, flood=True, duration_s=a.duration_s, **common))
    base_p99 = results[0]["rtt_ms"]["p99"]
    for r in results:
        r["rtt_p99_vs_uncongested"] = r["rtt_ms"]["p99"] / base_p99
    (a.out / "congestion.json").write_text(json.dumps(
        {"scenario": {**common, "duration_s": a.duration_s, "flood_on_s": FLOOD_ON_S, "flood_off_s": FLOOD_OFF_S,
                      "full_queue_delay_ms": 1e3 * a.queue / a.capacity},
         "runs": results}, indent=1))
    figure(results, a.out / "congestion.png", a.duration_s)
    print(f"full-queue delay {1e3 * a.queue / a.capacity:.0f} ms; uncongested RTT p99 {base_p99:.2f} ms")
    print(f"{'run':18s} {'RTT p50':>8s} {'p99':>8s} {'x uncong':>8s} {'loss->S':>8s} {'qdrops':>7s} "
          f"{'deliv S':>8s} {'fresh S':>8s} {'rate M':>7s}")
    for r in results:
        name = r["controller"] + ("" if r["flood"] else " (no flood)")
        print(f"{name:18s} {r['rtt_ms']['p50']:8.2f} {r['rtt_ms']['p99']:8.2f} {r['rtt_p99_vs_uncongested']:8.1f} "
              f"{r['to_slave']['lost_fraction']:8.3f} {r['to_slave']['queue_drops']!s:>7s} "
              f"{r['delivered_per_tick']['to_slave']:8.3f} {r['delivered_fraction']['commands_at_slave']:8.3f} "
              f"{r['mean_rate_hz']['master']:7.0f}")
    print(f"wrote {a.out / 'congestion.json'} and {a.out / 'congestion.png'}")


if __name__ == "__main__":
    main()
