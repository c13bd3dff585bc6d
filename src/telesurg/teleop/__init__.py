"""Tele-operation runtime: stations, devices, supervisor, scheduler and logs (being built)."""

from ._scheduler import Scheduler, Tick

__all__ = ["Scheduler", "Tick"]
