"""An ablation of PED: the gated filter with PED's breakthrough acceptance, and no GMR.

PED's force predictor does two things the gated filter does not: it predicts
through gaps by GMR on the expert model, and it renders a breakthrough in its
first sample when the drop lies where the training demonstrations punctured
(the layers' boxes, :func:`~telesurg.predict._ped_force._puncture_boxes`).
:class:`GatedBreakthroughPredictor` keeps the second and drops the first: the
tuned gated filter tracks the force, and an axial sample it gates away is
judged by PED's very rule (:func:`telesurg.predict._ped_kernel.judge_axial`).
What PED gains over it is what the mixtures add (``docs/predictors.md``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from telesurg._validation import fraction, non_negative, positive
from telesurg.errors import ConfigError
from telesurg.model import ExpertModel

from ._base import wrong_length
from ._gated import GatedKalmanPredictor
from ._ped_force import _puncture_boxes, breakthrough_params

__all__ = ["GatedBreakthroughPredictor"]

_NO_SAMPLE = np.full(3, np.nan)


class GatedBreakthroughPredictor(GatedKalmanPredictor):
    """:class:`GatedKalmanPredictor` of the force stream whose axial gate also passes the experts' breakthroughs.

    Parameters
    ----------
    expert : ExpertModel
        A fitted model; only its training breakthroughs (``punctures_``) are
        used, never its mixtures.
    drop_min_N, puncture_margin_mm, box_coverage, corruption_range_N, revert_window_s
        The breakthrough rule's settings, as for :class:`PEDForcePredictor`.
    model, q, r, gate, n_confirm, agree, gap_after_s, gap_q_scale, reinit_scale, tau_s, init_var
        The filter, as for :class:`GatedKalmanPredictor`; its ``gate`` and
        the axial ``sqrt(r)`` are the rule's gate and noise.
    name : str, default "ekf_gated_bt"

    Notes
    -----
    ``aux`` at each step is ``[depth_mm]`` (NaN, or no ``aux``: unchanged).
    The stream has 3 fields ``[fx, fy, fz]``; ``cov`` is the filter's.
    """

    def __init__(
        self,
        expert: ExpertModel | None = None,
        *,
        drop_min_N: float = 5.0,
        puncture_margin_mm: float = 3.0,
        box_coverage: float = 0.99,
        corruption_range_N: float = 150.0,
        revert_window_s: float = 0.02,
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
        name: str = "ekf_gated_bt",
    ) -> None:
        super().__init__(model=model, q=q, r=r, gate=gate, n_confirm=n_confirm, agree=agree,
                         gap_after_s=gap_after_s, gap_q_scale=gap_q_scale, reinit_scale=reinit_scale, tau_s=tau_s,
                         init_var=init_var, name=name)
        self.expert = expert
        self.drop_min_N = drop_min_N
        self.puncture_margin_mm = puncture_margin_mm
        self.box_coverage = box_coverage
        self.corruption_range_N = corruption_range_N
        self.revert_window_s = revert_window_s

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        from . import _kalman_kernel as kk
        from . import _ped_kernel as pk

        owner = type(self).__name__
        if not isinstance(self.expert, ExpertModel) or not hasattr(self.expert, "punctures_"):
            raise ConfigError(f"{owner}: expert must be a fitted ExpertModel (its training breakthroughs are used)")
        if np.size(y0) != 3:
            raise ConfigError(f"{owner}: the force stream has 3 fields [fx, fy, fz], y0 has {np.size(y0)}")
        drop = positive(owner, "drop_min_N", self.drop_min_N)
        margin = positive(owner, "puncture_margin_mm", self.puncture_margin_mm)
        cover = fraction(owner, "box_coverage", self.box_coverage)
        corruption_range = positive(owner, "corruption_range_N", self.corruption_range_N)
        revert = non_negative(owner, "revert_window_s", self.revert_window_s)
        super().reset(y0, t0_s)
        hdr, lanes = self._checked_state()
        boxes = _puncture_boxes(self.expert.punctures_, margin, cover)
        self._bparams = breakthrough_params(
            boxes, gate=math.sqrt(lanes[2, kk.L_G2]), noise_N=math.sqrt(lanes[2, kk.L_R]), n_confirm=int(hdr[kk.H_NC]),
            drop_min_N=drop, revert_window_s=revert, corruption_range_N=corruption_range)
        s = np.zeros(pk.B_SIZE)
        s[pk.B_ALT_FZ + 1] = -math.inf
        s[pk.B_T_FZ] = float(t0_s)
        s[pk.B_OUT : pk.B_OUT + 3] = np.asarray(y0, dtype=np.float64)
        s[pk.B_ACC : pk.B_ACC + 3] = 1.0
        self._bstate = s
        # compile (or load from numba's cache) at start-up, on copies
        pk.gated_breakthrough_step(s.copy(), self._bparams, hdr.copy(), lanes.copy(), 0.0, math.nan, False,
                                   _NO_SAMPLE)

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        from . import _ped_kernel as pk

        hdr, lanes = self._checked_state()
        if y is None:
            values, arrived = _NO_SAMPLE, False
        else:
            values = np.ascontiguousarray(y, dtype=np.float64)
            if values.shape != (3,):
                raise wrong_length(type(self).__name__, values.size, 3)
            arrived = True
        depth = math.nan if aux is None else float(aux[0])
        n = pk.gated_breakthrough_step(self._bstate, self._bparams, hdr, lanes, float(t_s), depth, arrived, values)
        self.accepted = n == 3
        return self._bstate[pk.B_OUT : pk.B_OUT + 3].copy()

    def _batch_key(self) -> None:  # type: ignore[override]
        return None  # coupled to the depth: run through _run_compiled

    def _run_compiled(self, received: np.ndarray, arrived: np.ndarray, t: np.ndarray,
                      aux: np.ndarray | None) -> np.ndarray:
        """The whole stream through the compiled tick, from copies of the state (equals :meth:`step` per tick)."""
        from . import _ped_kernel as pk

        hdr, lanes = self._checked_state()
        n = len(t)
        depth = np.full(n, np.nan) if aux is None else np.asarray(aux, dtype=np.float64).reshape(n, -1)[:, 0]
        out = np.empty((n, 3))
        pk.gated_breakthrough_run(self._bstate.copy(), self._bparams, hdr.copy(), lanes.copy(),
                                  np.ascontiguousarray(received, dtype=np.float64),
                                  np.ascontiguousarray(arrived, dtype=np.bool_),
                                  np.ascontiguousarray(t, dtype=np.float64), np.ascontiguousarray(depth), out)
        return out
