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

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import numpy as np

from telesurg._validation import real
from telesurg.errors import ConfigError, NotFittedError

__all__ = ["MAX_ABS", "LanePredictor", "Predictor", "RecordPredictor"]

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

    # --- compiled whole-stream paths (used by run_batch and tune) ----------------------------
    #
    # A predictor whose fields are independent lanes (LanePredictor) names, after ``reset``,
    # the kernel its lanes share (``_batch_key()``), gives each field's state row
    # (``_lane_spec(f)``) and runs many rows at once (``_batch_run``), through the same
    # compiled tick ``step`` calls.  A predictor with coupled fields (PED) instead runs a
    # whole stream at once (``_run_compiled``).  None: run_batch runs ``step`` tick by tick.

    def _batch_key(self) -> tuple[object, ...] | None:
        return None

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


def usable(values: np.ndarray) -> np.ndarray:
    """Vectorised ``-MAX_ABS <= v <= MAX_ABS`` (False for NaN and Inf)."""
    return (values >= -MAX_ABS) & (values <= MAX_ABS)


#: A compiled step: ``(header, lanes, t_s, sample, out) -> number of fields accepted``.
StepKernel = Callable[[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray], int]


class LanePredictor(Predictor):
    """A predictor whose state is a header row and one lane row per field, advanced by a compiled tick.

    Subclasses build the state in ``reset`` and hand it to :meth:`_start`
    with their compiled step (``(header, lanes, t_s, sample, out) -> number
    of fields accepted``); :meth:`step` is then the same for all of them: one
    call of the compiled step.  ``run_batch`` runs the same tick over many
    lanes (:meth:`_batch_run`), so the two paths cannot drift apart.
    """

    _hdr: np.ndarray
    _lanes: np.ndarray

    def _start(self, kernel: StepKernel, hdr: np.ndarray, lanes: np.ndarray) -> None:
        self._kernel = kernel
        self._hdr = np.ascontiguousarray(hdr, dtype=np.float64)
        self._lanes = np.ascontiguousarray(lanes, dtype=np.float64)
        self._d = self._lanes.shape[0]
        self._out = np.empty(self._d)
        self._none = np.full(self._d, np.nan)
        # compile (or load from numba's cache) now, on copies: start-up work, not the first tick's
        kernel(self._hdr.copy(), self._lanes.copy(), 0.0, self._none, self._out)
        self.accepted = False
        self._ready = True

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        if y is None:
            values = self._none
        else:
            values = np.ascontiguousarray(y, dtype=np.float64)
            if values.shape != (self._d,):
                raise wrong_length(type(self).__name__, values.size, self._d)
        self.accepted = self._kernel(self._hdr, self._lanes, float(t_s), values, self._out) == self._d
        return self._out.copy()

    def _checked_state(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._ready:
            raise not_ready(type(self).__name__)
        return self._hdr, self._lanes

    def _lane_spec(self, field: int) -> tuple[float, ...]:
        return tuple(self._lanes[field].tolist())

    @staticmethod
    def _as_lanes(specs: np.ndarray, values: np.ndarray, arrived: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
        """Kernel inputs from ``_batch_run``'s: lane rows, values (L, n) with NaN where nothing arrived, output."""
        lanes = np.ascontiguousarray(specs, dtype=np.float64)
        vals = np.ascontiguousarray(np.where(arrived, values, np.nan).T)
        return lanes, vals, np.empty_like(vals)


class RecordPredictor(Predictor):
    """A predictor of the 3 fields of a stream whose state is one float64 record (PED's predictors).

    Subclasses build the record in ``reset`` and hand it to :meth:`_start_record`
    with their parameters, their packed GMRs and where the tick writes the
    rendered values and the accepted flags; their ``step`` converts the sample
    with :meth:`_sample` and makes one call of their compiled step.
    """

    _state: np.ndarray

    def _start_record(self, kernel: Callable[..., int], state: np.ndarray, params: np.ndarray,
                      buffers: tuple[np.ndarray, np.ndarray], out_at: int, acc_at: int) -> None:
        self._step_kernel = kernel
        self._state = state
        self._params = params
        self._gmr, self._layout = buffers
        self._rendered = state[out_at : out_at + 3]  # views: what the tick writes
        self._accepted_flags = state[acc_at : acc_at + 3]
        self._warm_up()  # compile (or load from numba's cache) at start-up, not in the first tick
        self.accepted = True
        self._ready = True

    def _warm_up(self) -> None:
        """One call of the compiled step on copies of the state (subclasses know its arguments)."""
        raise NotImplementedError

    def _checked(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        return self._state

    def _sample(self, y: np.ndarray | None) -> tuple[np.ndarray, bool]:
        """``(values, arrived)``: ``y`` as a contiguous (3,) float64 array, NaN when nothing arrived."""
        if not self._ready:
            raise not_ready(type(self).__name__)
        if y is None:
            return _NO_SAMPLE, False
        values = np.ascontiguousarray(y, dtype=np.float64)
        if values.shape != (3,):
            raise wrong_length(type(self).__name__, values.size, 3)
        return values, True

    @property
    def accepted_fields(self) -> np.ndarray:
        self._checked()
        return self._accepted_flags != 0.0


_NO_SAMPLE = np.full(3, np.nan)  # read-only use: the ticks never write their input
