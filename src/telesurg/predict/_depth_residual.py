"""A depth-aware predictor without the expert model: the gated filter on the residual of a depth regression.

An ablation of PED (issue 12, ``docs/predictors.md``): the force at the master
depends mostly on the depth the master knows, so a filter that subtracts a
plain regression of force on depth, ``g(z)``, and tracks only the residual
``f - g(z)`` knows as much about *where* the force changes as PED's mixtures
do, without a Gaussian mixture or its regression.  ``g`` is a smoothing spline
of the training demonstrations' force on depth (:func:`fit_depth_regression`),
tabulated on a depth grid and read by linear interpolation; the residual runs
through :class:`GatedKalmanPredictor` unchanged (the same compiled tick).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from telesurg.errors import ConfigError, DataError

from ._gated import GatedKalmanPredictor

__all__ = ["DepthResidualPredictor", "fit_depth_regression"]

#: Depth spacing of the regression's table, millimetres.
TABLE_STEP_MM = 0.25


def fit_depth_regression(
    depths_mm: Sequence[ArrayLike], values: Sequence[ArrayLike], *, step_mm: float = TABLE_STEP_MM
) -> tuple[list[float], list[list[float]]]:
    """A smoothing-spline regression of each field on depth, tabulated every ``step_mm``.

    The samples of all streams are averaged in depth bins of ``step_mm``
    (after skin contact, depth >= 0), then each field is smoothed by
    :func:`scipy.interpolate.make_smoothing_spline` with the bins' counts as
    weights and the smoothing chosen by generalised cross-validation (no
    parameter to tune).

    Parameters
    ----------
    depths_mm : sequence of array_like, each (n_i,)
        Depth at each sample of each training stream (NaN: unknown, skipped).
    values : sequence of array_like, each (n_i, d)
        The stream's values (e.g. the wrench, newtons).

    Returns
    -------
    depth_grid_mm : list of float
        Increasing bin centres.
    table : list of list of float
        ``table[i][j]``: field ``j`` of the regression at ``depth_grid_mm[i]``.

    Raises
    ------
    DataError
        If fewer than 5 depth bins hold samples.
    """
    from scipy.interpolate import make_smoothing_spline

    if len(depths_mm) != len(values) or not depths_mm:
        raise ConfigError("fit_depth_regression: give one depth array per value array (at least one)")
    z = np.concatenate([np.asarray(d, dtype=np.float64).ravel() for d in depths_mm])
    y = np.concatenate([np.asarray(v, dtype=np.float64).reshape(len(np.ravel(d)), -1)
                        for d, v in zip(depths_mm, values, strict=True)])
    keep = np.isfinite(z) & (z >= 0.0) & np.all(np.isfinite(y), axis=1)
    z, y = z[keep], y[keep]
    bins = np.floor(z / step_mm).astype(np.int64)
    occupied, inverse, counts = np.unique(bins, return_inverse=True, return_counts=True)
    if occupied.size < 5:
        raise DataError(f"fit_depth_regression: need samples in at least 5 depth bins of {step_mm} mm, "
                        f"found {occupied.size}")
    means = np.zeros((occupied.size, y.shape[1]))
    np.add.at(means, inverse, y)
    means /= counts[:, None]
    centres = (occupied + 0.5) * step_mm
    table = np.column_stack([make_smoothing_spline(centres, means[:, j], w=counts.astype(np.float64))(centres)
                             for j in range(y.shape[1])])
    return centres.tolist(), table.tolist()


class DepthResidualPredictor(GatedKalmanPredictor):
    """:class:`GatedKalmanPredictor` on ``y - g(z)``, rendering ``g(z) +`` its reconstruction.

    Parameters
    ----------
    depth_grid_mm : sequence of float
        Increasing depths of the regression's table (:func:`fit_depth_regression`).
    table : sequence of sequence of float, shape (len(depth_grid_mm), d)
        ``g`` at those depths; linear in between, constant beyond the ends.
    model, q, r, gate, n_confirm, agree, gap_after_s, gap_q_scale, reinit_scale, tau_s, init_var
        The filter of the residual, as for :class:`GatedKalmanPredictor`.
    name : str, default "depth_gated"

    Notes
    -----
    ``aux`` at each step is ``[depth_mm]``, the depth known at the receiver
    (NaN, or no ``aux``: unchanged; 0 before the first).  ``cov`` is the
    filter's: ``g`` adds no uncertainty of its own.
    """

    def __init__(
        self,
        depth_grid_mm: Sequence[float] = (0.0, 1.0),
        table: Sequence[Sequence[float]] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        model: str = "cv",
        q: float | Sequence[float] = 1e3,
        r: float | Sequence[float] = 1e-2,
        gate: float = 4.0,
        n_confirm: int = 3,
        agree: float = 4.0,
        gap_after_s: float = 0.005,
        gap_q_scale: float = 10.0,
        reinit_scale: float = 100.0,
        tau_s: float | None = None,
        init_var: Sequence[float] | None = None,
        name: str = "depth_gated",
    ) -> None:
        super().__init__(model=model, q=q, r=r, gate=gate, n_confirm=n_confirm, agree=agree,
                         gap_after_s=gap_after_s, gap_q_scale=gap_q_scale, reinit_scale=reinit_scale, tau_s=tau_s,
                         init_var=init_var, name=name)
        self.depth_grid_mm = depth_grid_mm
        self.table = table

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        owner = type(self).__name__
        grid = np.asarray(self.depth_grid_mm, dtype=np.float64)
        tab = np.asarray(self.table, dtype=np.float64)
        if grid.ndim != 1 or grid.size < 2 or not np.all(np.isfinite(grid)) or not np.all(np.diff(grid) > 0):
            raise ConfigError(f"{owner}: depth_grid_mm must be >= 2 finite, increasing depths, got {grid.size}")
        d = np.size(y0)
        if tab.shape != (grid.size, d) or not np.all(np.isfinite(tab)):
            raise ConfigError(f"{owner}: table must be finite with shape ({grid.size}, {d}), got {tab.shape}")
        self._grid, self._tab = grid, tab
        self._z = 0.0
        start = np.asarray(y0, dtype=np.float64)
        super().reset(start - self._baseline(np.array([0.0]))[0], t0_s)

    def _baseline(self, z_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """``g`` at each depth, shape (n, d)."""
        return np.column_stack([np.interp(z_mm, self._grid, self._tab[:, j]) for j in range(self._tab.shape[1])])

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        if aux is not None and math.isfinite(float(aux[0])):
            self._z = float(aux[0])
        base = self._baseline(np.array([self._z]))[0]
        residual = None if y is None else np.asarray(y, dtype=np.float64) - base
        return super().step(t_s, residual) + base

    def _batch_key(self) -> None:  # type: ignore[override]
        return None  # each stream has its own baseline: run through _run_compiled

    def _run_compiled(self, received: np.ndarray, arrived: np.ndarray, t: np.ndarray,
                      aux: np.ndarray | None) -> np.ndarray:
        """The whole stream through the filter's compiled lanes (equals :meth:`step` tick by tick)."""
        n, d = received.shape
        z = np.full(n, np.nan) if aux is None else np.asarray(aux, dtype=np.float64).reshape(n, -1)[:, 0].copy()
        known = np.isfinite(z)
        idx = np.where(known, np.arange(n), -1)
        np.maximum.accumulate(idx, out=idx)  # the last known depth at or before each tick
        z = np.where(idx >= 0, z[np.maximum(idx, 0)], self._z)
        base = self._baseline(z)
        lanes = self._checked_state()[1]
        specs = np.array([lanes[f].tolist() for f in range(d)])
        key = super()._batch_key()
        got = np.repeat(np.asarray(arrived, dtype=bool)[:, None], d, axis=1)
        return type(self)._batch_run(key, specs, received - base, got, t) + base
