"""The PED assistance's expert region (section 2.6, eq. 13) and the parameters of its law.

The region is the GMR band ``mean +- n sigma`` of the expert model at the
slave's current depth (``sigma`` from the diagonal of the GMR covariance),
for the tip's lateral deviation from the expert trajectory, the force and the
torque, component by component; ``P_n`` (eq. 13) is the signed distance back
to it (:func:`band_excess`).  :class:`PEDAssistance` queries it at 1 kHz for
the renderer's compiled law (:mod:`telesurg.haptics._renderer`, eqs. 14-15);
:class:`AssistanceParams` holds the law's constants (``K``, ``n``, the depth
wall, ``b``, the force and torque gains, the motion scale).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from telesurg._validation import non_negative, positive
from telesurg.errors import ConfigError
from telesurg.kinematics import DEFAULT_MOTION_SCALE
from telesurg.model import QUERY_SIGNALS, ExpertModel

__all__ = ["AssistanceBand", "AssistanceParams", "PEDAssistance", "band_excess"]


@dataclass(frozen=True)
class AssistanceParams:
    """Parameters of the PED assistance law (eqs. 13-15; see the module docstring).

    Parameters
    ----------
    stiffness_N_per_mm : float, default 0.5
        ``K``: stiffness felt at the master per mm of master motion beyond a
        positional constraint (the paper's 0.5 N/mm).
    n_sigma : float, default 2.0
        Half-width of the expert region in GMR standard deviations.
    max_depth_mm : float, default 45.0
        Depth of the virtual wall (the paper's maximum penetration depth).
    damping_N_s_per_m : float, default 0.5
        ``b`` on the master's velocity (>= 0).
    force_gain : float, default 0.5
        Gain on the slave force excess (N per N), before scaling into the device range.
    torque_gain : float, default 0.5
        Gain on the slave torque excess (N m per N m), before scaling.
    motion_scale : float, default DEFAULT_MOTION_SCALE (0.5)
        Slave mm per master mm of the tele-operation mapping.

    Raises
    ------
    ConfigError
        On a non-finite or out-of-range value.
    """

    stiffness_N_per_mm: float = 0.5
    n_sigma: float = 2.0
    max_depth_mm: float = 45.0
    damping_N_s_per_m: float = 0.5
    force_gain: float = 0.5
    torque_gain: float = 0.5
    motion_scale: float = DEFAULT_MOTION_SCALE

    def __post_init__(self) -> None:
        for name in ("stiffness_N_per_mm", "n_sigma", "damping_N_s_per_m", "force_gain", "torque_gain"):
            non_negative("AssistanceParams", name, getattr(self, name))
        for name in ("max_depth_mm", "motion_scale"):
            positive("AssistanceParams", name, getattr(self, name))


def band_excess(value: ArrayLike, mean: ArrayLike, std: ArrayLike, n_sigma: float) -> NDArray[np.float64]:
    """``P_n`` of eq. 13: signed distance from ``value`` back to the band ``mean +- n_sigma * std``.

    Zero inside the band; ``mean + n sigma - value`` (negative) above it,
    ``mean - n sigma - value`` (positive) below it.

    Parameters
    ----------
    value, mean, std : array_like, same shape
    n_sigma : float

    Returns
    -------
    ndarray

    Examples
    --------
    >>> band_excess([0.5, 3.0, -4.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 2.0).tolist()
    [0.0, -1.0, 2.0]
    """
    v = np.asarray(value, dtype=np.float64)
    m = np.asarray(mean, dtype=np.float64)
    s = np.asarray(std, dtype=np.float64)
    if np.any(s < 0) or not (math.isfinite(n_sigma) and n_sigma >= 0):
        raise ConfigError("std and n_sigma must be >= 0")
    hi = m + n_sigma * s
    lo = m - n_sigma * s
    return np.where(v > hi, hi - v, np.where(v < lo, lo - v, 0.0))


@dataclass(frozen=True)
class AssistanceBand:
    """The expert region at one depth: ``lower``/``upper`` = GMR mean -+ n sigma.

    Attributes are ``(lower, upper)`` pairs: ``force_N`` ((3,), (3,)),
    ``torque_Nm`` ((3,), (3,)), ``deviation_mm`` ((2,), (2,)); ``depth_mm``
    is the depth queried (clipped to the model's range).
    """

    depth_mm: float
    force_N: tuple[NDArray[np.float64], NDArray[np.float64]]
    torque_Nm: tuple[NDArray[np.float64], NDArray[np.float64]]
    deviation_mm: tuple[NDArray[np.float64], NDArray[np.float64]]


class PEDAssistance:
    """The expert model's region, queried at 1 kHz for the assistance law.

    Parameters
    ----------
    model : ExpertModel
        Fitted expert model (force, torque and deviation given depth).
    params : AssistanceParams, default AssistanceParams()

    Notes
    -----
    Depths are clipped to the model's training range ``depth_range_mm_``
    before the query: beyond it the band of the deepest expert sample holds
    (GMR would extrapolate one component's regression line).
    """

    def __init__(self, model: ExpertModel, params: AssistanceParams | None = None) -> None:
        if not isinstance(model, ExpertModel):
            raise ConfigError(f"model must be a fitted ExpertModel, found {type(model).__name__}")
        params = AssistanceParams() if params is None else params
        if not isinstance(params, AssistanceParams):
            raise ConfigError(f"params must be an AssistanceParams, found {type(params).__name__}")
        self.model = model
        self.params = params
        model.warm_up()  # also raises NotFittedError on an unfitted model
        self._buf = np.zeros(model.query_size)
        idx = []
        for signal in QUERY_SIGNALS:
            mean, cov = model.unpack(self._buf, signal)
            idx.append((mean.ctypes.data - self._buf.ctypes.data) // self._buf.itemsize)
            idx.append((cov.ctypes.data - self._buf.ctypes.data) // self._buf.itemsize)
        if tuple(QUERY_SIGNALS) != ("force", "torque", "deviation"):  # pragma: no cover - contract of telesurg.model
            raise ConfigError(f"unexpected query signals {QUERY_SIGNALS}")
        self._idx = np.asarray(idx, dtype=np.int64)
        lo, hi = model.depth_range_mm_
        self.depth_lo_mm = float(lo)
        self.depth_hi_mm = float(hi)

    @property
    def query_buffer(self) -> NDArray[np.float64]:
        """The buffer :meth:`query_unchecked` writes (the last query's GMR means and covariances)."""
        return self._buf

    @property
    def query_offsets(self) -> NDArray[np.int64]:
        """Offsets in :attr:`query_buffer` of the force, torque and deviation mean and covariance, (6,)
        (for the renderer's compiled law)."""
        return self._idx

    def query_unchecked(self, depth_mm: float) -> NDArray[np.float64]:
        """One GMR query at ``depth_mm`` (clipped) into the internal buffer, which is returned."""
        d = depth_mm if depth_mm > self.depth_lo_mm else self.depth_lo_mm
        if d > self.depth_hi_mm:
            d = self.depth_hi_mm
        self.model.query_into(d, self._buf)
        return self._buf

    def band(self, depth_mm: float) -> AssistanceBand:
        """The expert region (mean -+ n sigma) at ``depth_mm``.

        Raises
        ------
        ConfigError
            If the depth is not a finite number.
        """
        d = float(depth_mm)
        if not math.isfinite(d):
            raise ConfigError(f"depth_mm must be finite, found {depth_mm!r}")
        buf = self.query_unchecked(d).copy()
        n = self.params.n_sigma
        out = {}
        for signal in QUERY_SIGNALS:
            mean, cov = self.model.unpack(buf, signal)
            half = n * np.sqrt(np.maximum(np.diag(cov), 0.0))
            out[signal] = (mean - half, mean + half)
        return AssistanceBand(min(max(d, self.depth_lo_mm), self.depth_hi_mm), out["force"], out["torque"],
                              out["deviation"])
