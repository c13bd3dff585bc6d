"""Pieces shared by the command modules: stderr console, ``--json`` option, output."""

from __future__ import annotations

import json
import math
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


def _finite(obj: Any) -> Any:
    """``obj`` with every non-finite float as ``None`` (JSON has no inf or NaN: ``null``, as the results write it)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def emit(obj: dict[str, Any], as_json: bool, human: Callable[[], None]) -> None:
    """Print ``obj`` as one JSON line on stdout with ``--json`` (non-finite numbers as ``null``), else ``human()``."""
    if as_json:
        sys.stdout.write(json.dumps(_finite(obj), allow_nan=False) + "\n")
    else:
        human()
