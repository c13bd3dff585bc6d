"""Public surface and leaf-package contract of telesurg.channel."""

from __future__ import annotations

import subprocess
import sys
import types

import telesurg.channel as channel


def test_all_lists_exactly_the_public_names() -> None:
    public = {
        name
        for name, value in vars(channel).items()
        if not name.startswith("_") and not isinstance(value, types.ModuleType)
    }
    assert set(channel.__all__) == public
    assert len(channel.__all__) == len(set(channel.__all__))


def test_leaf_package_imports_nothing_else_of_telesurg() -> None:
    code = (
        "import sys, telesurg.channel\n"
        "mods = sorted(m for m in sys.modules if m.startswith('telesurg'))\n"
        "bad = [m for m in mods if not (m in ('telesurg', 'telesurg.errors', 'telesurg._validation')"
        " or m.startswith('telesurg.channel'))]\n"
        "print(bad, 'matplotlib' in sys.modules, 'scipy' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[] False False"
