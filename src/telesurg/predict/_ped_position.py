"""PED for the position stream (master -> slave): the gated filter plus the expert's plunge.

See :class:`PEDPositionPredictor`; its rules are the compiled tick
:func:`telesurg.predict._ped_kernel.ped_position_tick`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from telesurg._validation import check_name, non_negative, positive
from telesurg.errors import ConfigError
from telesurg.model import ExpertModel, PackedGMR

from ._base import RecordPredictor, check_start
from ._gated import GatedKalmanPredictor

__all__ = ["PEDPositionPredictor"]

#: A fall of the slave's axial force of at least this much within BREAKTHROUGH_WINDOW ticks is a
#: breakthrough (as :func:`telesurg.align.detect_punctures`: 8 N within 5 ms).
BREAKTHROUGH_DROP_N = 8.0
BREAKTHROUGH_WINDOW = 5
#: How long after a breakthrough the expert's plunge-and-arrest drives the gap prediction, seconds.
PLUNGE_S = 0.5
#: Time constant of the check that the operator moves like the experts, seconds.
CONSISTENCY_WINDOW_S = 0.2
#: Largest mean velocity residual, in expert predictive standard deviations, still "like the experts".
CONSISTENCY_SD = 1.0


class PEDPositionPredictor(RecordPredictor):
    """PED for the position stream (master → slave), 3 fields ``[x, y, z]`` in millimetres.

    A gated constant-velocity Kalman filter (:class:`GatedKalmanPredictor`,
    the same strong baseline, with the same parameters) judges each sample
    and tracks the operator; in a gap, or when the ``z`` sample is rejected,
    the insertion is extrapolated with a velocity that fuses the filter's
    estimate of this operator's velocity, ``v_m`` with variance ``P_vv``, and
    the expert's velocity given what the trocar feels now and the predicted
    depth, ``v_e = E[v | fz, depth]`` with variance ``s_e^2`` from the model's
    ``velocity_force`` GMR (eqs. 4-8 with two inputs)::

        v = (v_m / P_vv + v_e / s_e^2) / (1 / P_vv + 1 / s_e^2)

    integrated tick by tick.  The slave measures its own axial force locally
    (no network), so when a layer gives way it knows at once that the expert
    would now plunge and then arrest -- the motion a constant-velocity filter
    cannot foresee and whose samples its gate rejects.  The expert term acts
    only in the :data:`PLUNGE_S` after such a breakthrough (a fall of the
    sensed force of :data:`BREAKTHROUGH_DROP_N` within
    :data:`BREAKTHROUGH_WINDOW` ticks): elsewhere the expert's velocity is a
    population mean, a worse guess of where this operator's hand is going
    than the operator's own recent velocity.  It acts only while this
    operator has lately moved like the experts (:attr:`consistent`: the mean
    of ``v_m - v_e`` over the last ~0.2 s, :data:`CONSISTENCY_WINDOW_S`,
    within :data:`CONSISTENCY_SD` predictive standard deviation), a guard
    against gross mismatch only, since the experts' velocity spread near a
    breakthrough is wide.  And never beyond the depths the experts reached
    (``depth_range_mm_``), where the GMR would extrapolate (a novice through
    the wall at 50 mm with no force is not plunging as an expert at 35 mm
    would).  Why each condition is there, with the measurements: ``docs/predictors.md``.  Without the force
    (``aux`` of length 1) the depth-only ``velocity`` GMR is used.  The
    lateral fields are the filter's: the deviation model describes the
    expert's spread about the mean trajectory, not where this operator is
    heading.

    Parameters
    ----------
    model : ExpertModel
    filter_params : mapping, optional
        Keyword arguments of the inner :class:`GatedKalmanPredictor` (e.g. the
        values tuned for the gated baseline, so the two differ only by the
        expert term); its ``name`` is ignored.
    plunge_s : float, default PLUNGE_S
        How long after a sensed breakthrough the expert term may act, seconds.
    consistency_sd : float, default CONSISTENCY_SD
        Largest mean velocity residual, in expert predictive standard
        deviations, for which the operator still moves "like the experts".
    consistency_window_s : float, default CONSISTENCY_WINDOW_S
        Time constant of that check's averages, seconds.
    expert_weight : float, default 1.0
        Multiplies the expert's precision ``1 / s_e^2`` (0 gives the gated filter).
    name : str, default "ped"

    Notes
    -----
    ``aux`` is ``[z_contact_mm, fz_N]``: the ``z`` of skin contact that the
    slave found with its own force sensor (depth = z - z_contact) and the
    axial force it measures now; without ``aux`` the expert term is off.
    """

    def __init__(
        self,
        model: ExpertModel,
        *,
        filter_params: Mapping[str, Any] | None = None,
        expert_weight: float = 1.0,
        plunge_s: float = PLUNGE_S,
        consistency_sd: float = CONSISTENCY_SD,
        consistency_window_s: float = CONSISTENCY_WINDOW_S,
        name: str = "ped",
    ) -> None:
        self.model = model
        self.filter_params = filter_params
        self.expert_weight = expert_weight
        self.plunge_s = plunge_s
        self.consistency_sd = consistency_sd
        self.consistency_window_s = consistency_window_s
        self.name = name

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        from . import _ped_kernel as pk

        owner = type(self).__name__
        check_name(owner, self.name)
        groups = getattr(self.model, "signals_", {})
        if not isinstance(self.model, ExpertModel) or not {"velocity", "velocity_force"} <= set(groups):
            raise ConfigError(
                f"{owner}: model must be a fitted ExpertModel with 'velocity' and 'velocity_force' groups"
            )
        w = float(self.expert_weight)
        if not (math.isfinite(w) and w >= 0):
            raise ConfigError(f"{owner}: expert_weight must be a finite number >= 0, got {self.expert_weight!r}")
        plunge = non_negative(owner, "plunge_s", self.plunge_s)
        cons_sd = positive(owner, "consistency_sd", self.consistency_sd)
        cons_window = positive(owner, "consistency_window_s", self.consistency_window_s)
        values, t0 = check_start(owner, y0, t0_s)
        if len(values) != 3:
            raise ConfigError(f"{owner}: the position stream has 3 fields [x, y, z], y0 has {len(values)}")
        params = {k: v for k, v in dict(self.filter_params or {}).items() if k != "name"}
        try:
            kf = GatedKalmanPredictor(**params, name=self.name)
        except TypeError as exc:
            raise ConfigError(f"{owner}: bad filter_params {sorted(params)}: {exc}") from None
        kf.reset(y0, t0)
        self._filter = kf  # its state arrays are advanced by this predictor's tick; its diagnostics read them
        self._hdr, self._lanes = kf.compiled_state()
        self._pack = PackedGMR([self.model.regressor("velocity"),
                                self.model.regressor("velocity_force", given=("fz_N", "depth_mm"))],
                               shared_inputs=False)
        self.model.warm_up()
        lo_mm, hi_mm = self.model.depth_range_mm_
        p = np.zeros(pk.V_SIZE)
        p[[pk.V_WEIGHT, pk.V_DEPTH_LO, pk.V_DEPTH_HI, pk.V_DROP, pk.V_WINDOW, pk.V_PLUNGE, pk.V_CONS_SD,
           pk.V_CONS_ALPHA]] = (w, lo_mm, hi_mm, BREAKTHROUGH_DROP_N, BREAKTHROUGH_WINDOW, plunge, cons_sd,
                                1.0 - math.exp(-1e-3 / cons_window))  # per 1 kHz tick
        s = np.zeros(pk.position_state_size(BREAKTHROUGH_WINDOW))
        s[pk.Q_ZPRED] = values[2]
        s[pk.Q_T] = t0
        s[pk.Q_TBREAK] = -math.inf
        s[pk.Q_OUT : pk.Q_OUT + 3] = values
        s[pk.Q_ACC : pk.Q_ACC + 3] = 1.0
        self._start_record(pk.ped_position_step, s, p, self._pack.buffers, pk.Q_OUT, pk.Q_ACC)

    def _warm_up(self) -> None:
        self._step_kernel(self._state.copy(), self._params, self._hdr.copy(), self._lanes.copy(), self._gmr,
                          self._layout, 0.0, np.full(3, np.nan), False, math.nan, math.nan)

    @property
    def cov(self) -> np.ndarray:
        self._checked()
        return self._filter.cov

    @property
    def consistent(self) -> bool:
        """Has this operator lately moved like the experts (the guard of the expert term)?

        The exponential averages over :data:`CONSISTENCY_WINDOW_S` of the
        residual ``v_m - E[v | fz, depth]`` at accepted samples and of the
        expert's predictive variance: True while the mean residual is within
        :data:`CONSISTENCY_SD` predictive standard deviations.
        """
        from ._ped_kernel import is_consistent

        return bool(is_consistent(self._checked(), self._params))

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        values, _ = self._sample(y)
        contact = fz = math.nan
        if aux is not None:
            contact = float(aux[0])
            if len(aux) > 1:
                fz = float(aux[1])
        n = self._step_kernel(self._state, self._params, self._hdr, self._lanes, self._gmr, self._layout, float(t_s),
                              values, aux is not None, contact, fz)
        self.accepted = n == 3
        return self._rendered.copy()

    def _run_compiled(self, received: np.ndarray, arrived: np.ndarray, t: np.ndarray,
                      aux: np.ndarray | None) -> np.ndarray:
        """The whole stream through the compiled tick, from a copy of the current state.

        Equals calling :meth:`step` for every tick (``received[i]`` where
        ``arrived[i]``, else None; ``aux[i]``); leaves the predictor's state as it was.
        """
        from ._ped_kernel import ped_position_run

        s = self._checked().copy()
        n = len(t)
        cols = np.full((n, 2), np.nan)
        if aux is not None:
            a = np.asarray(aux, dtype=np.float64).reshape(n, -1)
            cols[:, : min(2, a.shape[1])] = a[:, :2]
        out = np.empty((n, 3))
        gmr, layout = self._pack.buffers
        ped_position_run(s, self._params, self._hdr.copy(), self._lanes.copy(), gmr, layout,
                         np.ascontiguousarray(received, dtype=np.float64),
                         np.ascontiguousarray(arrived, dtype=np.bool_), np.ascontiguousarray(t, dtype=np.float64),
                         np.ascontiguousarray(cols[:, 0]), np.ascontiguousarray(cols[:, 1]), aux is not None, out)
        return out

