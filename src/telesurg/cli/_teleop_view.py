"""The live terminal view of the tele-operation processes (rich): rate, RTT, loss, safety state, depth, force.

Drawn from the status thread (four times a second), never from the 1 kHz loop.
"""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

__all__ = ["StatusLine", "status_table"]

_COLUMNS = ("process", "t s", "rate Hz", "late p99 us", "overruns", "rtt ms", "loss", "safety", "depth mm",
            "force N")


def _num(value: Any, fmt: str) -> str:
    return "-" if not isinstance(value, int | float) else format(value, fmt)


def status_row(status: dict[str, Any]) -> list[str]:
    """One table row of a process's live status (``SlaveSession.status`` / ``MasterSession.status``)."""
    loop = status.get("loop") or {}
    link = status.get("link") or {}
    late = (loop.get("lateness_us") or {}).get("p99")
    t = status.get("t_s") or 0.0
    ticks = loop.get("ticks")
    rate = ticks / t if isinstance(ticks, int) and t > 0 else None
    return [str(status.get("role", "?")), _num(t, ".1f"), _num(rate, ".0f"), _num(late, ".0f"),
            _num(loop.get("overruns"), "d"), _num(link.get("rtt_ms"), ".2f"), _num(status.get("loss"), ".1%"),
            str(status.get("safety", "-")), _num(status.get("depth_mm"), ".1f"), _num(status.get("force_N"), ".1f")]


def status_table(statuses: list[dict[str, Any]]) -> Table:
    """The view's table: one row per process."""
    table = Table(*_COLUMNS, title="telesurg tele-operation", title_justify="left")
    for s in statuses:
        table.add_row(*status_row(s))
    return table


class StatusLine:
    """A status-thread view callback: a rich :class:`~rich.live.Live` table of one or more processes."""

    def __init__(self, console: Console) -> None:
        self._console = console
        self._live: Live | None = None

    def __call__(self, status: dict[str, Any] | list[dict[str, Any]]) -> None:
        statuses = status if isinstance(status, list) else [status]
        table = status_table(statuses)
        if self._live is None:
            self._live = Live(table, console=self._console, auto_refresh=False)
            self._live.start()
        self._live.update(table, refresh=True)

    def close(self) -> None:
        """Leave the last table on the terminal."""
        if self._live is not None:
            self._live.stop()
            self._live = None
