"""``telesurg log summary|export``: what a session log (MCAP) says, and its demonstration CSV.

Registered on the main app by :func:`register_log_commands`.  Bad input raises
:class:`~telesurg.errors.DataError` / ``ConfigError``, which the app's
``main()`` turns into one ``error: …`` line and exit status 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from telesurg.cli._common import JsonOpt, emit, err_console

__all__ = ["log_app", "register_log_commands"]

_err = err_console

log_app = typer.Typer(
    name="log",
    help="Session logs (MCAP, one per process): summary and demonstration export.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

LogArg = Annotated[Path, typer.Argument(help="A session log (.mcap) written by the master or the slave.")]


def _say(text: str) -> None:
    _err.print(text, markup=False, highlight=False, soft_wrap=True)


def _g(x: Any, unit: str = "") -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:.4g}{unit}"
    return f"{x}{unit}"


def _print_summary(s: dict[str, Any]) -> None:
    state = "closed cleanly" if s["complete"] else f"not closed: {s['stopped']}"
    _say(f"{s['file']}: {s['process'] or 'unknown'} log, {s['duration_s']:.3f} s, "
         f"{s['messages']} messages ({state})")
    for topic, n in s["message_counts"].items():
        _say(f"  {topic}: {n}")
    loop = s.get("loop")
    if loop:
        late = loop.get("lateness_us") or {}
        late_text = ", ".join(f"{k} {_g(v, ' µs')}" for k, v in late.items()) if isinstance(late, dict) else _g(late)
        _say(f"loop: {_g(loop.get('rate_hz'), ' Hz')}, lateness {late_text or '–'}, "
             f"overruns {_g(loop.get('overruns'))}, skipped {_g(loop.get('skipped'))}")
    link = s.get("link")
    if link:
        parts = [f"{k} last {_g(v['last'])} max {_g(v['max'])}" for k, v in link.items() if isinstance(v, dict)]
        _say(f"link: {'; '.join(parts) if parts else 'no loss/RTT metrics'}")
    safety = s.get("safety")
    if safety:
        _say(f"safety: {len(safety['transitions'])} transitions, final state {safety['final_state']}")
        for tr in safety["transitions"]:
            _say(f"  {tr['t_s']:.3f} s  {tr['from_state']} -> {tr['to_state']}  ({tr['reason']})")
        _say("  time in state: " + ", ".join(f"{k} {v:.3f} s" for k, v in safety["time_in_state_s"].items()))
    _say(f"tracking RMS {_g(s.get('tracking_rms_mm'), ' mm')}, peak force {_g(s.get('peak_force_N'), ' N')}, "
         f"peak rendered force {_g(s.get('peak_rendered_force_N'), ' N')}, "
         f"max depth {_g(s.get('max_depth_mm'), ' mm')}")


@log_app.command("summary")
def summary(file: LogArg, as_json: JsonOpt = False) -> None:
    """What a session did: duration, messages per topic, loop and link, safety, tracking, force, depth."""
    from telesurg.teleop._log import summarize

    s = summarize(file)
    emit(s, as_json, lambda: _print_summary(s))


@log_app.command("export")
def export(
    file: LogArg,
    out: Annotated[Path, typer.Argument(help="Demonstration CSV to write (atomically).")],
    demo_id: Annotated[str, typer.Option("--demo-id", help="The CSV's demo column.")] = "session",
    as_json: JsonOpt = False,
) -> None:
    """A slave's log as one demonstration CSV (tip pose resampled onto the wrench times)."""
    from telesurg.teleop._log import export_demonstration_csv

    demo = export_demonstration_csv(file, out, demo_id)
    res = {"file": str(file), "out": str(out), "demo": demo.demo_id, "n_samples": demo.n_samples,
           "duration_s": demo.duration_s, "peak_fz_N": float(demo.force_N[:, 2].max())}
    emit(res, as_json, lambda: _say(f"{out}: demo {demo.demo_id!r}, {demo.n_samples} samples, "
                                    f"{demo.duration_s:.3f} s, peak fz {res['peak_fz_N']:.3g} N (from {file})"))


def register_log_commands(app: typer.Typer) -> None:
    """Add ``log summary`` and ``log export`` to the ``telesurg`` app."""
    app.add_typer(log_app, name="log")
