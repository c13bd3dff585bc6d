"""``telesurg netem`` and ``telesurg flood`` (placeholder while they are built)."""

from __future__ import annotations

import typer

__all__ = ["register_link_commands"]


def register_link_commands(app: typer.Typer) -> None:
    """Add the link's commands to ``app``."""
