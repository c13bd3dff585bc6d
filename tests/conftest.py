"""Shared fixtures: synthetic expert demonstrations and a fitted expert model (built once).

Before anything imports numba, the suite points numba's on-disk cache at a
directory named by a hash of every compiled module's source.  Numba keys a
cached kernel on its own file only, so after an edit of a kernel it calls in
another module (e.g. the GMR in PED's ticks) it would load stale machine code;
keyed on all kernel sources, the tests never do.  Set ``NUMBA_CACHE_DIR``
yourself to override, or ``NUMBA_DISABLE_JIT=1`` to run the kernels as Python.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path


def _kernel_cache_dir() -> str:
    src = Path(__file__).resolve().parent.parent / "src" / "telesurg"
    digest = hashlib.sha256()
    for path in sorted(src.rglob("*.py")):
        text = path.read_bytes()
        if b"@njit" in text:
            digest.update(path.relative_to(src).as_posix().encode() + b"\0" + text)
    return str(Path(tempfile.gettempdir()) / f"telesurg-numba-{digest.hexdigest()[:16]}")


os.environ.setdefault("NUMBA_CACHE_DIR", _kernel_cache_dir())

import numpy as np  # noqa: E402 - after the cache directory is set
import pytest  # noqa: E402

from telesurg.data import DemoSet  # noqa: E402
from telesurg.model import ExpertModel  # noqa: E402
from telesurg.sim import generate_demonstrations  # noqa: E402

#: Seed of the training demonstrations used across the suite.
TRAIN_SEED = 20130401
#: Seed of held-out demonstrations (a different draw of patients and operators).
HELD_OUT_SEED = 20130823


@pytest.fixture(scope="session")
def expert_demos() -> DemoSet:
    return generate_demonstrations(15, np.random.default_rng(TRAIN_SEED))


@pytest.fixture(scope="session")
def held_out_demos() -> DemoSet:
    return generate_demonstrations(10, np.random.default_rng(HELD_OUT_SEED))


@pytest.fixture(scope="session")
def expert_model(expert_demos: DemoSet) -> ExpertModel:
    return ExpertModel().fit(expert_demos)
