"""The parameter and argument checks every package shares.

Each check returns the value in its working type or raises
:class:`~telesurg.errors.ConfigError` with a message that names the owner
(the class or function being configured) and the parameter, and says what
was expected and what was found, e.g. ``"KalmanPredictor: q must be > 0, got
-1.0"``.  An empty ``owner`` leaves the prefix out.

These run at start-up (a constructor, ``reset``, a CLI argument), never in a
1 kHz tick: hot paths validate once and then call unchecked internals.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from numbers import Integral, Real

import numpy as np

from telesurg.errors import ConfigError

__all__ = [
    "at_least",
    "check_mapping",
    "check_name",
    "check_rng",
    "choice",
    "fraction",
    "integer",
    "non_negative",
    "per_field",
    "positive",
    "probability",
    "real",
]


def _at(owner: str) -> str:
    return f"{owner}: " if owner else ""


def real(owner: str, name: str, value: object) -> float:
    """``value`` as a finite float (a bool is not a number here)."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ConfigError(f"{_at(owner)}{name} must be a real number, got {value!r} ({type(value).__name__})")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f"{_at(owner)}{name} must be finite, got {x!r}")
    return x


def positive(owner: str, name: str, value: object) -> float:
    """``value`` as a finite float > 0."""
    x = real(owner, name, value)
    if x <= 0.0:
        raise ConfigError(f"{_at(owner)}{name} must be > 0, got {x!r}")
    return x


def non_negative(owner: str, name: str, value: object) -> float:
    """``value`` as a finite float >= 0."""
    x = real(owner, name, value)
    if x < 0.0:
        raise ConfigError(f"{_at(owner)}{name} must be >= 0, got {x!r}")
    return x


def at_least(owner: str, name: str, value: object, minimum: float) -> float:
    """``value`` as a finite float >= ``minimum``."""
    x = real(owner, name, value)
    if x < minimum:
        raise ConfigError(f"{_at(owner)}{name} must be >= {minimum:g}, got {x!r}")
    return x


def probability(owner: str, name: str, value: object) -> float:
    """``value`` as a float in the closed interval [0, 1]."""
    x = real(owner, name, value)
    if not 0.0 <= x <= 1.0:
        raise ConfigError(f"{_at(owner)}{name} must be a probability in [0, 1], got {x!r}")
    return x


def fraction(owner: str, name: str, value: object) -> float:
    """``value`` as a float in the open interval (0, 1)."""
    x = real(owner, name, value)
    if not 0.0 < x < 1.0:
        raise ConfigError(f"{_at(owner)}{name} must be in (0, 1), got {x!r}")
    return x


def integer(owner: str, name: str, value: object, minimum: int) -> int:
    """``value`` as an int >= ``minimum`` (a bool or a float is not an integer here)."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ConfigError(f"{_at(owner)}{name} must be an integer, got {value!r} ({type(value).__name__})")
    if int(value) < minimum:
        raise ConfigError(f"{_at(owner)}{name} must be >= {minimum}, got {int(value)}")
    return int(value)


def per_field(owner: str, name: str, value: object, d: int, check: str = "positive") -> list[float]:
    """A scalar or a (d,) sequence as ``d`` floats, each ``"positive"`` or ``"non_negative"``."""
    fn = positive if check == "positive" else non_negative
    if isinstance(value, Sequence | np.ndarray) and not isinstance(value, str):
        values = list(value)
        if len(values) != d:
            raise ConfigError(f"{_at(owner)}{name} has {len(values)} values but the stream has {d} fields")
        return [fn(owner, f"{name}[{i}]", v) for i, v in enumerate(values)]
    return [fn(owner, name, value)] * d


def choice(owner: str, name: str, value: object, choices: Collection[str]) -> str:
    """``value`` if it is one of ``choices``."""
    if not isinstance(value, str) or value not in choices:
        expected = ", ".join(repr(c) for c in choices)
        raise ConfigError(f"{_at(owner)}{name} must be one of {expected}, got {value!r}")
    return value


def check_name(owner: str, value: object) -> str:
    """``value`` as a non-empty str (a predictor's or a signal's name)."""
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{_at(owner)}name must be a non-empty string, got {value!r}")
    return value


def check_mapping(owner: str, data: object, allowed: Collection[str]) -> Mapping[str, object]:
    """``data`` if it is a mapping whose keys are all in ``allowed``."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{_at(owner)}expected a mapping (dict), got {type(data).__name__}")
    unknown = sorted(str(k) for k in data if k not in allowed)
    if unknown:
        raise ConfigError(
            f"{_at(owner)}unknown key(s) {', '.join(map(repr, unknown))}; "
            f"expected some of {', '.join(map(repr, sorted(allowed)))}"
        )
    return data


def check_rng(owner: str, rng: object) -> np.random.Generator:
    """``rng`` if it is a :class:`numpy.random.Generator` (randomness is always injected)."""
    if not isinstance(rng, np.random.Generator):
        raise ConfigError(
            f"{_at(owner)}rng must be a numpy.random.Generator (e.g. np.random.default_rng(seed)), "
            f"got {type(rng).__name__}"
        )
    return rng
