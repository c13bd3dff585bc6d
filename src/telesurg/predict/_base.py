"""The one interface every predictor implements, and its shared validation helpers.

A predictor sits at the receiving end of one impaired stream (positions master
to slave, or the wrench slave to master).  At every receive tick it is told what
arrived -- a sample, or nothing -- and returns the value to render.  The rule
shared by all predictors:

* a received sample that the predictor *accepts* is rendered as-is (the
  receiver does not smooth good data), so with no impairment every predictor
  reproduces the stream exactly;
* the predictor's internal state fills the ticks where nothing arrived or where
  the sample (or one field of it) was rejected.

Everything works per field (per axis): a corrupted packet has one bad field
(see :mod:`telesurg.channel`), so a predictor drops or rejects that field and
keeps the others.

Hot path
--------
``reset`` validates the parameters and the start value once (the start-up of the
1 kHz loop); ``step`` then runs unchecked scalar code except for a length check.
A value is *usable* when it is finite and ``|v| <= MAX_ABS`` (1e100): larger
finite values cannot come out of a float32 wire encoding (max 3.4e38) and are
treated like NaN so that no filter state can overflow.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from numbers import Integral, Real

import numpy as np

from telesurg.errors import ConfigError, NotFittedError

__all__ = ["MAX_ABS", "Predictor"]

#: Largest magnitude a predictor accepts as a value; larger (and non-finite) are dropped.
MAX_ABS = 1e100


class Predictor(ABC):
    """Reconstruct one impaired stream tick by tick.

    Subclasses store their parameters in ``__init__`` (no validation there, as
    in scikit-learn); :meth:`reset` validates them and sets up the state.

    Attributes
    ----------
    name : str
        Short identifier used as a key in result tables (``"hold"``, ``"ekf"`` ...).
    accepted : bool
        After :meth:`step`: a sample arrived and every one of its fields was
        accepted (rendered as-is).  False when nothing arrived or any field was
        dropped (non-finite) or rejected (gated).
    accepted_fields : ndarray of bool, shape (d,)
        After :meth:`step`: which fields of the received sample were accepted.
    cov : ndarray, shape (d, d)
        After :meth:`step`: covariance of the reconstruction error (rendered
        value minus the true signal) under the predictor's own model; each
        predictor documents its exact meaning.  Diagonal for the baselines,
        whose fields are independent.
    """

    name: str = "predictor"
    accepted: bool = False
    _ready: bool = False

    @abstractmethod
    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        """Validate the parameters and start from value ``y0`` at time ``t0_s``.

        Parameters
        ----------
        y0 : ndarray, shape (d,)
            Start value (finite), e.g. the pose both ends agree on at the handshake.
        t0_s : float
            Time of ``y0``, seconds (finite).

        Raises
        ------
        ConfigError
            If a parameter is invalid or ``y0``/``t0_s`` are not finite.
        """

    @abstractmethod
    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        """Feed what arrived at tick time ``t_s`` and return the reconstruction.

        Parameters
        ----------
        t_s : float
            Tick time, seconds; non-decreasing from call to call (a smaller time
            is treated as no time elapsed).  Ticks may be skipped.
        y : ndarray, shape (d,), or None
            The received sample, ``None`` if nothing arrived.  Non-finite fields
            are dropped.
        aux : ndarray or None, default None
            Receiver-side side information (e.g. the master's own depth); the
            baselines ignore it.

        Returns
        -------
        ndarray, shape (d,)
            The value to render at this tick; always finite.

        Raises
        ------
        NotFittedError
            If :meth:`reset` was not called first.
        ConfigError
            If ``y`` has the wrong length.
        """

    @property
    @abstractmethod
    def cov(self) -> np.ndarray:
        """Covariance (d, d) of the last reconstruction (see the class notes)."""

    @property
    @abstractmethod
    def accepted_fields(self) -> np.ndarray:
        """Which fields (d,) of the last received sample were accepted."""

    # --- optional vectorised kernel (used by run_batch and tune) ----------------------
    #
    # A predictor class may run many independent lanes (one field of one stream with
    # one parameter setting each) in one numpy pass whose result equals ``step``'s
    # bit for bit.  After ``reset``, ``_batch_key()`` names the structure shared by
    # lanes that can run together (None: no kernel, run_batch falls back to
    # run_stream), ``_lane_spec(f)`` gives field ``f``'s initial state and numeric
    # parameters as floats, and ``_batch_run(key, specs, values, arrived, t)`` runs
    # them: ``specs`` (L, k), ``values`` (n, L) received values (NaN where nothing
    # arrived), ``arrived`` (n, L) bool, ``t`` (n,) tick times; returns (n, L).

    def _batch_key(self) -> tuple[object, ...] | None:
        return None

    # --- optional compiled whole-stream kernel (used by run_batch for predictors without lanes) ---
    #
    # ``_run_compiled(received, arrived, t, aux)``, called after ``reset(y0, t[0])``, returns
    # the (n, d) reconstruction that calling ``step`` on every tick would give, bit for bit,
    # or None when this configuration has no kernel (run_batch then runs run_stream).

    def _run_compiled(self, received: np.ndarray, arrived: np.ndarray, t: np.ndarray,
                      aux: np.ndarray | None) -> np.ndarray | None:
        return None

    def _lane_spec(self, field: int) -> tuple[float, ...]:
        raise NotImplementedError

    @classmethod
    def _batch_run(
        cls, key: tuple[object, ...], specs: np.ndarray, values: np.ndarray, arrived: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        raise NotImplementedError

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({params})"

    def get_params(self) -> dict[str, object]:
        """The constructor parameters (scikit-learn style)."""
        return {k: getattr(self, k) for k in self._param_names()}

    @classmethod
    def _param_names(cls) -> tuple[str, ...]:
        import inspect

        sig = inspect.signature(cls.__init__)
        return tuple(p for p in sig.parameters if p != "self")


# --- helpers shared by the implementations (start-up only) -----------------------------


def not_ready(owner: str) -> NotFittedError:
    """The error raised by ``step`` before ``reset``."""
    return NotFittedError(f"{owner}: call reset(y0, t0_s) before step()")


def wrong_length(owner: str, got: int, d: int) -> ConfigError:
    """The error raised by ``step`` for a sample of the wrong length."""
    return ConfigError(f"{owner}: sample has {got} fields, expected {d} (the length of y0 at reset)")


def as_values(y: np.ndarray) -> list[float]:
    """A received sample as a list of Python floats (fast for an ndarray)."""
    if isinstance(y, np.ndarray):
        return y.tolist()  # type: ignore[no-any-return]
    return [float(v) for v in y]


def check_start(owner: str, y0: object, t0_s: object) -> tuple[list[float], float]:
    """Validate ``reset``'s arguments; return ``y0`` as floats and ``t0_s``."""
    try:
        arr = np.asarray(y0, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{owner}: y0 must be a numeric (d,) array: {exc}") from exc
    if arr.ndim != 1 or arr.size < 1:
        raise ConfigError(f"{owner}: y0 must be a 1-D array with at least one field, got shape {arr.shape}")
    if not np.all(np.abs(arr) <= MAX_ABS):
        raise ConfigError(f"{owner}: y0 must be finite (|v| <= {MAX_ABS:g}), got {arr.tolist()}")
    t0 = real(owner, "t0_s", t0_s)
    return arr.tolist(), t0


def real(owner: str, name: str, value: object) -> float:
    """``value`` as a finite float, or ConfigError."""
    if isinstance(value, bool) or not isinstance(value, Real | np.floating | np.integer):
        raise ConfigError(f"{owner}: {name} must be a real number, got {value!r} ({type(value).__name__})")
    x = float(value)  # type: ignore[arg-type]
    if not math.isfinite(x):
        raise ConfigError(f"{owner}: {name} must be finite, got {x!r}")
    return x


def positive(owner: str, name: str, value: object) -> float:
    """``value`` as a finite float > 0, or ConfigError."""
    x = real(owner, name, value)
    if x <= 0.0:
        raise ConfigError(f"{owner}: {name} must be > 0, got {x!r}")
    return x


def non_negative(owner: str, name: str, value: object) -> float:
    """``value`` as a finite float >= 0, or ConfigError."""
    x = real(owner, name, value)
    if x < 0.0:
        raise ConfigError(f"{owner}: {name} must be >= 0, got {x!r}")
    return x


def integer(owner: str, name: str, value: object, minimum: int) -> int:
    """``value`` as an int >= ``minimum``, or ConfigError."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ConfigError(f"{owner}: {name} must be an integer, got {value!r} ({type(value).__name__})")
    if int(value) < minimum:
        raise ConfigError(f"{owner}: {name} must be >= {minimum}, got {int(value)}")
    return int(value)


def per_field(owner: str, name: str, value: object, d: int, check: str = "positive") -> list[float]:
    """A scalar or a (d,) sequence as d floats, each checked (``"positive"`` or ``"non_negative"``)."""
    fn = positive if check == "positive" else non_negative
    if isinstance(value, Sequence | np.ndarray) and not isinstance(value, str):
        values = list(value)
        if len(values) != d:
            raise ConfigError(f"{owner}: {name} has {len(values)} values but the stream has {d} fields")
        return [fn(owner, f"{name}[{i}]", v) for i, v in enumerate(values)]
    return [fn(owner, name, value)] * d


def usable(values: np.ndarray) -> np.ndarray:
    """Vectorised ``-MAX_ABS <= v <= MAX_ABS`` (False for NaN and Inf)."""
    return (values >= -MAX_ABS) & (values <= MAX_ABS)


def check_name(owner: str, value: object) -> str:
    """``value`` as a non-empty str, or ConfigError."""
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{owner}: name must be a non-empty string, got {value!r}")
    return value
