"""The fuzz harness (``benchmarks/fuzz_link.py``) at a test size: nothing escapes, nothing is accepted."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

HARNESS = Path(__file__).resolve().parents[2] / "benchmarks" / "fuzz_link.py"


def _harness():  # noqa: ANN202
    spec = importlib.util.spec_from_file_location("fuzz_link", HARNESS)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_fuzzed_datagrams_never_accepted() -> None:
    result = _harness().run(count=50_000, seed=20_150_416)
    assert result["accepted"] == 0
    reasons = result["dropped_by_reason"]
    assert sum(reasons.values()) >= 50_000  # every datagram was seen and dropped for a reason
    # the mutations reach every layer: parsing, session lookup, source, anti-replay and authentication
    for reason in ("truncated", "magic", "length", "session", "source", "replay", "auth"):
        assert reasons[reason] > 0, reason
