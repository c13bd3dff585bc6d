"""Pieces shared by the command modules: stderr console, ``--json`` option, output."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from typing import Annotated, Any

import typer
from rich.console import Console

__all__ = ["JsonOpt", "emit", "err_console", "out_console"]

#: Human-readable messages and progress go to stderr; stdout carries only the JSON object.  No markup and no
#: highlighting: file names, demo ids and values from the data print literally (``nope[/x].csv``).
err_console = Console(stderr=True, markup=False, highlight=False)


def out_console() -> Console:
    """A console on stdout for the human-readable tables, printing text literally (no markup)."""
    return Console(markup=False, highlight=False)

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]


def emit(obj: dict[str, Any], as_json: bool, human: Callable[[], None]) -> None:
    """Print ``obj`` as one JSON line on stdout with ``--json``, else call ``human``."""
    if as_json:
        sys.stdout.write(json.dumps(obj, allow_nan=False) + "\n")
    else:
        human()
