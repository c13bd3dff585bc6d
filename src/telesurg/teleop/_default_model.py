"""The built-in expert model of the live runtime: fitted once on ``telesurg generate``'s defaults, then cached.

So the one-command demo (``telesurg teleop``) needs no files: without
``--model`` master and slave load the model fitted on the default synthetic
demonstrations (15 experts, seed 2013, ``kmax`` 10).  It is fitted on first
use (a few seconds) and written atomically to
``$XDG_CACHE_HOME/telesurg/default-model-<version>-<policy>.json`` (``~/.cache`` by
default); the file carries the model format's SHA-256 checksum and is
validated on every load, and one that fails validation is rebuilt.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from telesurg.errors import ModelFileError

__all__ = ["default_model_path", "load_default_model"]

#: The demonstrations behind the default model (``telesurg generate``'s defaults).
DEFAULT_DEMOS = 15
DEFAULT_SEED = 2013


def default_model_path() -> Path:
    """Where the default model is cached: per telesurg version and model policy (the model's defaults).

    A change of the fitting defaults (e.g. how K is chosen) gives a new file, so an old cache is never
    taken for the current policy's model.
    """
    import hashlib
    import json

    from telesurg import __version__
    from telesurg.model import ExpertModel

    policy = hashlib.sha256(json.dumps(ExpertModel(kmax=10).get_params(), sort_keys=True).encode()).hexdigest()[:8]
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "telesurg" / f"default-model-{__version__}-{policy}.json"


def load_default_model():  # noqa: ANN201 - an ExpertModel (imported lazily)
    """The default expert model: from the cache, or fitted and cached now."""
    from telesurg.model import ExpertModel
    from telesurg.sim import generate_demonstrations

    path = default_model_path()
    if path.is_file():
        try:
            return ExpertModel.load(str(path))
        except ModelFileError:
            pass  # a damaged cache: rebuild it
    model = ExpertModel(kmax=10).fit(generate_demonstrations(DEFAULT_DEMOS, np.random.default_rng(DEFAULT_SEED)))
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(str(path))
    return model
