"""The runtime's built-in model: fitted once, cached, validated, rebuilt when damaged."""

from __future__ import annotations

from pathlib import Path

import pytest

from telesurg.teleop import _default_model as dm


@pytest.mark.slow
def test_fitted_once_then_cached(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(dm, "DEFAULT_DEMOS", 5)  # a small fit for the test
    path = dm.default_model_path()
    assert path.parent.parent == tmp_path and not path.exists()
    first = dm.load_default_model()
    assert path.is_file()
    stamp = path.stat().st_mtime_ns
    second = dm.load_default_model()
    assert path.stat().st_mtime_ns == stamp  # loaded, not refitted
    assert second.query(20.0).force_N[0] == pytest.approx(first.query(20.0).force_N[0])
    path.write_text("{ damaged")
    third = dm.load_default_model()
    assert third.query(20.0).force_N[0] == pytest.approx(first.query(20.0).force_N[0])
