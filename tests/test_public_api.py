"""Every subpackage lists its public names in ``__all__``; importing telesurg does no work."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

SUBPACKAGES = [
    "telesurg.data", "telesurg.channel", "telesurg.kinematics", "telesurg.predict", "telesurg.align",
    "telesurg.model", "telesurg.sim", "telesurg.report", "telesurg.cli", "telesurg.errors", "telesurg.link",
    "telesurg.teleop",
]


@pytest.mark.parametrize("name", SUBPACKAGES)
def test_all_lists_public_names(name: str) -> None:
    mod = importlib.import_module(name)
    public = {n for n, v in vars(mod).items() if not n.startswith("_") and not isinstance(v, type(sys))}
    public -= {"annotations"}
    assert set(mod.__all__) == public
    for n in mod.__all__:
        assert hasattr(mod, n)


def test_import_is_light() -> None:
    code = (
        "import sys, threading; import telesurg, telesurg.model, telesurg.data, telesurg.align, telesurg.sim;"
        "assert 'matplotlib' not in sys.modules, 'matplotlib imported';"
        "assert 'typer' not in sys.modules, 'typer imported';"
        "assert threading.active_count() == 1, 'threads started'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
