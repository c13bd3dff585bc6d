"""The model file: versioned, human-readable JSON, validated on load (DESIGN.md, "Model file").

No pickle: the file holds only numbers, strings and lists.  A SHA-256 of the
canonical JSON of the content detects truncation and accidental edits (it is
a checksum, not a signature).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from telesurg._atomic import atomic_open
from telesurg.errors import ConfigError, ModelFileError
from telesurg.model._expert import DEPTH_DIM, ExpertModel, SignalModel
from telesurg.model._mixture import GaussianMixture

__all__ = ["FORMAT", "VERSION", "model_checksum", "save_model", "load_model", "model_to_dict", "model_from_dict"]

FORMAT = "telesurg-expert-model"
VERSION = 1
#: Largest model file read (bytes): a model of 10 groups x 10 components is ~100 kB.
MAX_BYTES = 64 * 1024 * 1024


def _canonical(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def model_checksum(body: dict[str, Any]) -> str:
    """SHA-256 (hex) of the canonical JSON of a model object without its ``sha256`` key."""
    return hashlib.sha256(_canonical({k: v for k, v in body.items() if k != "sha256"})).hexdigest()


def model_to_dict(model: ExpertModel) -> dict[str, Any]:
    """The JSON object of a fitted model, with its checksum."""
    from telesurg import __version__

    model._check_fitted()
    body: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "telesurg_version": __version__,
        "preprocessing": model.get_params(),
        "source": {**model.source_, "n_demos": model.n_demos_},
        "depth_range_mm": list(model.depth_range_mm_),
        "punctures": {
            "columns": ["depth_mm", "force_before_N", "force_after_N"],
            "rows": model.punctures_.tolist(),
        },
        "template_force_N": model.template_force_N_.tolist(),
        "signals": {
            name: {**s.mixture.to_dict(), "k": s.k, "bic": list(s.bic), "n_samples": s.n_samples,
                   **({} if s.n_effective is None else {"n_effective": s.n_effective})}
            for name, s in model.signals_.items()
        },
    }
    body["sha256"] = model_checksum(body)
    return body


def save_model(model: ExpertModel, path: str | Path) -> None:
    """Write ``model`` to ``path`` as JSON, atomically (nothing half-written)."""
    text = json.dumps(model_to_dict(model), indent=1, allow_nan=False)
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.write("\n")


def _need(obj: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in obj:
        raise ModelFileError(f"{where}: missing key {key!r}")
    value = obj[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ModelFileError(f"{where}: {key!r} must be {names}, found {type(value).__name__}")
    return value


def _floats(value: Any, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ModelFileError(f"{where}: expected numbers, found {str(value)[:60]}") from None
    if not np.all(np.isfinite(arr)):
        raise ModelFileError(f"{where}: expected finite numbers")
    return arr


def _punctures(obj: dict[str, Any], err: Any) -> np.ndarray:
    rows = _floats(_need(obj, "rows", list, "punctures"), "punctures rows")
    if rows.size == 0:
        return np.zeros((0, 3))
    if rows.ndim != 2 or rows.shape[1] != 3:
        raise err(f"punctures rows must be [depth_mm, force_before_N, force_after_N], found shape {rows.shape}")
    return rows


def model_from_dict(obj: Any, *, file: str | None = None) -> ExpertModel:
    """Validate a model file's JSON object and build the model.

    Raises
    ------
    ModelFileError
        Naming what is wrong: format, version, checksum, a missing key, a
        signal whose weights, means or covariances are inconsistent.
    """

    def err(msg: str) -> ModelFileError:
        return ModelFileError(msg, file=file)

    if not isinstance(obj, dict):
        raise err(f"expected a JSON object, found {type(obj).__name__}")
    if obj.get("format") != FORMAT:
        raise err(f"not a telesurg model file: 'format' is {obj.get('format')!r}, expected {FORMAT!r}")
    version = obj.get("version")
    if version != VERSION:
        raise err(f"model file version {version!r} is not supported: this telesurg reads version {VERSION}")
    stored = obj.get("sha256")
    if not isinstance(stored, str):
        raise err("missing 'sha256' checksum")
    try:
        actual = model_checksum(obj)
    except (TypeError, ValueError):
        raise err("content is not plain JSON data") from None
    if actual != stored:
        raise err("checksum mismatch: the file was modified or damaged after it was written")
    try:
        params = _need(obj, "preprocessing", dict, "model")
        model = ExpertModel(**{k: params[k] for k in ExpertModel().get_params() if k in params})
        signals_obj = _need(obj, "signals", dict, "model")
        signals = {}
        for name, s in signals_obj.items():
            where = f"signal {name!r}"
            if not isinstance(s, dict):
                raise err(f"{where}: expected an object")
            dims = _need(s, "dims", list, where)
            if not dims or dims[-1] != DEPTH_DIM or not all(isinstance(d, str) for d in dims):
                raise err(f"{where}: 'dims' must be names ending with {DEPTH_DIM!r}, found {dims}")
            k = _need(s, "k", int, where)
            weights = _floats(_need(s, "weights", list, where), f"{where} weights")
            if weights.shape != (k,):
                raise err(f"{where}: k is {k} but there are {weights.size} weights")
            bic = _floats(_need(s, "bic", list, where), f"{where} bic")
            if bic.ndim != 1 or not 1 <= k <= max(bic.size, 1):
                raise err(f"{where}: bic must list one value per K tried, and k must be among them")
            try:
                mix = GaussianMixture(
                    weights,
                    _floats(_need(s, "means", list, where), f"{where} means"),
                    _floats(_need(s, "covariances", list, where), f"{where} covariances"),
                    tuple(dims),
                )
            except ConfigError as exc:
                raise err(f"{where}: {exc}") from None
            n_samples = _need(s, "n_samples", int, where)
            # optional (files written before it was saved load without it)
            n_effective = None
            if "n_effective" in s:
                n_effective = float(_need(s, "n_effective", (int, float), where))
                if not (np.isfinite(n_effective) and 1.0 <= n_effective <= max(n_samples, 1)):
                    raise err(f"{where}: n_effective must be in [1, n_samples={n_samples}], found {n_effective}")
            signals[name] = SignalModel(name, mix, k, tuple(float(b) for b in bic), n_samples, n_effective)
        source = _need(obj, "source", dict, "model")
        dr = _floats(_need(obj, "depth_range_mm", list, "model"), "depth_range_mm")
        if dr.shape != (2,) or dr[0] > dr[1]:
            raise err(f"depth_range_mm must be [low, high], found {dr.tolist()}")
        model._set_fitted(
            signals=signals,
            punctures=_punctures(_need(obj, "punctures", dict, "model"), err),
            template_force_N=_floats(_need(obj, "template_force_N", list, "model"), "template_force_N"),
            depth_range_mm=(float(dr[0]), float(dr[1])),
            n_demos=int(source.get("n_demos", 0)),
            source={k: v for k, v in source.items() if k != "n_demos"},
        )
    except ConfigError as exc:
        if isinstance(exc, ModelFileError):
            raise
        raise err(str(exc)) from None
    return model


def load_model(path: str | Path) -> ExpertModel:
    """Read, verify and validate a model file.

    Raises
    ------
    ModelFileError
        If the file is missing, too large, truncated, not JSON, of another
        format or version, fails its checksum, or holds inconsistent parameters.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_BYTES:
            raise ModelFileError(f"file is {size} bytes, larger than the {MAX_BYTES} a model file may be", file=str(p))
        raw = p.read_bytes()
    except OSError as exc:
        raise ModelFileError(f"cannot read model file: {exc.strerror}", file=str(p)) from None
    if not raw.strip():
        raise ModelFileError("file is empty, expected a JSON model", file=str(p))

    def no_constants(name: str) -> float:
        raise ModelFileError(f"non-finite number {name} in the file", file=str(p))

    try:
        obj = json.loads(raw.decode("utf-8"), parse_constant=no_constants)
    except UnicodeDecodeError:
        raise ModelFileError("file is not UTF-8 text", file=str(p)) from None
    except json.JSONDecodeError as exc:
        raise ModelFileError(
            f"truncated or invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}", file=str(p)
        ) from None
    return model_from_dict(obj, file=str(p))
