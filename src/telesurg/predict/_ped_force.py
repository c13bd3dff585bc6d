"""PED: prediction from expert demonstrations for the tele-operation streams (paper sections 2.4, 3.1).

The expert model is prior knowledge of how the task unfolds.  At the
receiving end of a stream, PED uses it for two things:

* **Judging each received sample.**  A sample is rendered as-is when it lies
  within ``gate_sigma`` standard deviations of what the expert model predicts
  from the last accepted sample; otherwise it is taken for a transmission error
  and replaced by the prediction.  A large *drop* of the axial force where
  the experts' demonstrations punctured (a breakthrough: the true force falls
  30-60 N within a millisecond) is weighed as a breakthrough against a
  corruption: the layer's rupture-force distribution gives the probability
  that it gives way in this tick, the level breakthroughs fall to gives the
  likelihood of the value, and the rate of samples rejected so far gives the
  corruption prior.  When the breakthrough is the likelier it is rendered in
  its first sample instead of being gated away; otherwise a second sample
  that agrees confirms it.  As in the gated EKF, ``n_confirm``
  consecutive rejected samples that agree with each other are a real change
  (the operator is not the expert) and are accepted.
* **Predicting through gaps.**  The force is predicted by GMR on the model's
  ``force_step`` mixture: ``f_t = f_s + E[f_t - f_s | f_s,z, z_t - z_s, z_s]``
  (eqs. 4-8 with three inputs), where ``s`` is the last accepted sample and
  ``z_t`` the current depth, which the master knows every tick because it is
  its own position (passed as ``aux``).  Conditioning on the last received
  sample fuses the expert model with what this operator and patient did.

The position stream is handled by :class:`PEDPositionPredictor`
(:mod:`telesurg.predict._ped_position`).  Both predictors' rules are written
once, in the compiled ticks of :mod:`telesurg.predict._ped_kernel`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from telesurg._validation import check_name, fraction, integer, non_negative, positive
from telesurg.errors import ConfigError
from telesurg.model import ExpertModel, PackedGMR
from telesurg.model._transition import FORCE_STEP_GIVEN

from ._base import RecordPredictor, check_start

__all__ = ["PEDForcePredictor"]

_DF = ("dfx_N", "dfy_N", "dfz_N")


class PEDForcePredictor(RecordPredictor):
    """PED for the force stream (slave → master), 3 fields ``[fx, fy, fz]`` in newtons.

    Parameters
    ----------
    model : ExpertModel
        A fitted model with a ``force_step`` group.
    gate_sigma : float, default 4.0
        Acceptance gate, in predictive standard deviations per field.
    noise_N : float, default 0.1
        Standard deviation added to the model's predictive spread (sensor
        noise and the receiver's quantisation), newtons.
    n_confirm : int, default 3
        (>= 2) Consecutive rejected samples that agree with their mean within
        ``gate_sigma * noise_N * sqrt(2)`` are accepted as a real change.
    drop_min_N : float, default 5.0
        Smallest fall of ``fz`` treated as a candidate puncture.
    puncture_margin_mm : float, default 3.0
        Smallest half-width in depth of a breakthrough box, and half the depth
        gap that separates two layers' breakthroughs.
    box_coverage : float, default 0.99
        Coverage of a breakthrough box: each side is a normal prediction
        interval for one new breakthrough of the layer from its training
        breakthroughs (see :func:`_puncture_boxes`).
    corruption_range_N : float, default 150.0
        Width of the range a corrupted axial value is taken to be uniform
        over, in the posterior odds of a breakthrough (see ``_breakthrough``).
    revert_window_s : float, default 0.02
        For this long after a drop accepted as a puncture, a sample back at
        the level before the drop is accepted too (the drop was a corrupted
        sample that happened to look like a breakthrough): a false drop then
        costs one sample, not a re-acquisition.
    use_depth : bool, default True
        Read the depth from ``aux``.  False ignores it (the depth stays
        unknown, so the GMR sees no depth travelled): the ablation of what
        the master's knowledge of its own depth adds (``docs/predictors.md``).
    name : str, default "ped"

    Notes
    -----
    ``aux`` at each step is ``[depth_mm]``, the current penetration depth known
    at the receiver; without it the depth is taken as unchanged.  ``cov`` is
    the GMR predictive covariance (eq. 8, law of total covariance) of the
    force at this tick given the last accepted sample, plus ``noise_N**2``;
    after an accepted sample it is ``noise_N**2 I``.

    Attributes
    ----------
    n_received, n_rejected : int
        Axial samples received and rejected since :meth:`reset` (the
        corruption rate the breakthrough test weighs).
    """

    def __init__(
        self,
        model: ExpertModel,
        *,
        gate_sigma: float = 4.0,
        noise_N: float = 0.1,
        n_confirm: int = 3,
        drop_min_N: float = 5.0,
        puncture_margin_mm: float = 3.0,
        revert_window_s: float = 0.02,
        box_coverage: float = 0.99,
        corruption_range_N: float = 150.0,
        use_depth: bool = True,
        name: str = "ped",
    ) -> None:
        self.model = model
        self.gate_sigma = gate_sigma
        self.noise_N = noise_N
        self.n_confirm = n_confirm
        self.drop_min_N = drop_min_N
        self.puncture_margin_mm = puncture_margin_mm
        self.revert_window_s = revert_window_s
        self.box_coverage = box_coverage
        self.corruption_range_N = corruption_range_N
        self.use_depth = use_depth
        self.name = name

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        from . import _ped_kernel as pk

        owner = type(self).__name__
        check_name(owner, self.name)
        gate = positive(owner, "gate_sigma", self.gate_sigma)
        noise = positive(owner, "noise_N", self.noise_N)
        nc = integer(owner, "n_confirm", self.n_confirm, 2)  # 1 would accept every sample
        revert = non_negative(owner, "revert_window_s", self.revert_window_s)
        drop = positive(owner, "drop_min_N", self.drop_min_N)
        margin = positive(owner, "puncture_margin_mm", self.puncture_margin_mm)
        if not isinstance(self.use_depth, bool):
            raise ConfigError(f"{owner}: use_depth must be True or False, got {self.use_depth!r}")
        if not isinstance(self.model, ExpertModel) or "force_step" not in getattr(self.model, "signals_", {}):
            raise ConfigError(f"{owner}: model must be a fitted ExpertModel with a 'force_step' group")
        values, t0 = check_start(owner, y0, t0_s)
        if len(values) != 3:
            raise ConfigError(f"{owner}: the force stream has 3 fields [fx, fy, fz], y0 has {len(values)}")
        cover = fraction(owner, "box_coverage", self.box_coverage)
        corruption_range = positive(owner, "corruption_range_N", self.corruption_range_N)
        self._pack = PackedGMR([self.model.regressor("force_step", given=FORCE_STEP_GIVEN, predict=_DF)])
        self.model.warm_up()
        self._boxes = _puncture_boxes(self.model.punctures_, margin, cover)
        p = breakthrough_params(self._boxes, gate=gate, noise_N=noise, n_confirm=nc, drop_min_N=drop,
                                revert_window_s=revert, corruption_range_N=corruption_range)
        s = np.zeros(pk.force_state_size(nc))
        s[pk.F_F : pk.F_F + 3] = values
        s[pk.F_ALT_UNTIL] = -math.inf
        s[pk.F_T_FZ] = t0
        s[pk.F_OUT : pk.F_OUT + 3] = values
        s[pk.F_ACC : pk.F_ACC + 3] = 1.0
        self._start_record(pk.ped_force_step, s, p, self._pack.buffers, pk.F_OUT, pk.F_ACC)

    def _warm_up(self) -> None:
        self._step_kernel(self._state.copy(), self._params, self._gmr, self._layout, 0.0, math.nan, False,
                          self._rendered.copy())

    @property
    def cov(self) -> np.ndarray:
        from ._ped_kernel import F_GMR, P_NOISE

        s = self._checked()
        noise2 = float(self._params[P_NOISE]) ** 2
        cov = s[F_GMR + 3 : F_GMR + 12].reshape(3, 3) + noise2 * np.eye(3)
        acc = self._accepted_flags != 0.0
        cov[acc, :] = 0.0  # an accepted field is the sample: only the noise
        cov[:, acc] = 0.0
        cov[acc, acc] = noise2
        return cov

    @property
    def n_received(self) -> int:
        from ._ped_kernel import F_NREC

        return int(self._checked()[F_NREC])

    @property
    def n_rejected(self) -> int:
        from ._ped_kernel import F_NREJ

        return int(self._checked()[F_NREJ])

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        values, arrived = self._sample(y)
        depth = math.nan if aux is None or not self.use_depth else float(aux[0])
        self.accepted = self._step_kernel(self._state, self._params, self._gmr, self._layout, float(t_s), depth,
                                          arrived, values) == 3
        return self._rendered.copy()

    def _run_compiled(self, received: np.ndarray, arrived: np.ndarray, t: np.ndarray,
                      aux: np.ndarray | None) -> np.ndarray:
        """The whole stream through the compiled tick, from a copy of the current state.

        Equals calling :meth:`step` for every tick (``received[i]`` where
        ``arrived[i]``, else None; ``aux[i]``); leaves the predictor's state
        as it was.

        Parameters
        ----------
        received : ndarray, shape (n, 3)
            Received samples; read only where ``arrived``.
        arrived : ndarray of bool, shape (n,)
        t : ndarray, shape (n,)
            Tick times, seconds (the first is the ``t0_s`` given to :meth:`reset`).
        aux : ndarray, shape (n,) or (n, k), or None
            The depth (``aux[i, 0]``, or ``aux[i]`` for a 1-D array) known at
            each tick; None, or a non-finite value, leaves the depth unchanged.

        Returns
        -------
        ndarray, shape (n, 3)
            The rendered value at each tick.

        Raises
        ------
        NotFittedError
            If :meth:`reset` was not called first.
        ConfigError
            If the shapes disagree.
        """
        from ._ped_kernel import ped_force_run

        s = self._checked().copy()
        owner = type(self).__name__
        rec = np.ascontiguousarray(received, dtype=np.float64)
        got = np.ascontiguousarray(arrived, dtype=np.bool_)
        times = np.ascontiguousarray(t, dtype=np.float64)
        n = times.shape[0] if times.ndim == 1 else -1
        if n < 0 or rec.shape != (n, 3) or got.shape != (n,):
            raise ConfigError(f"{owner}: expected received (n, 3), arrived (n,) and t (n,), got shapes "
                              f"{rec.shape}, {got.shape} and {times.shape}")
        if aux is None or not self.use_depth:
            depth = np.full(n, np.nan)
        else:
            a = np.asarray(aux, dtype=np.float64)
            if a.shape[:1] != (n,) or a.ndim not in (1, 2) or (a.ndim == 2 and a.shape[1] < 1):
                raise ConfigError(f"{owner}: aux must have shape ({n},) or ({n}, k >= 1), got {a.shape}")
            depth = np.ascontiguousarray(a if a.ndim == 1 else a[:, 0])
        out = np.empty((n, 3))
        gmr, layout = self._pack.buffers
        ped_force_run(s, self._params, gmr, layout, rec, got, times, depth, out)
        return out


def breakthrough_params(boxes: list[_Box], *, gate: float, noise_N: float, n_confirm: int, drop_min_N: float,
                        revert_window_s: float, corruption_range_N: float) -> np.ndarray:
    """The parameter record (``P_*`` of :mod:`telesurg.predict._ped_kernel`) of the breakthrough rule.

    Read by :func:`~telesurg.predict._ped_kernel.judge_axial` in PED's force
    tick and in the gated filter with breakthrough acceptance; ``gate`` and
    ``noise_N`` are the acceptance gate (standard deviations) and the
    sensor's spread (newtons).
    """
    from . import _ped_kernel as pk

    p = np.zeros(pk.P_BOX + pk.BOX * len(boxes))
    p[[pk.P_GATE, pk.P_NOISE, pk.P_NCONF, pk.P_DROP, pk.P_REVERT, pk.P_RANGE]] = (
        gate, noise_N, n_confirm, drop_min_N, revert_window_s, corruption_range_N)
    p[[pk.P_EPS0, pk.P_EPS1, pk.P_MIN_RISE, pk.P_RATE_W, pk.P_NBOX]] = (
        *_EPS_PRIOR, _MIN_RISE_N, _RATE_WEIGHT, len(boxes))
    for k, box in enumerate(boxes):
        p[pk.P_BOX + pk.BOX * k : pk.P_BOX + pk.BOX * (k + 1)] = np.concatenate([box.lo, box.hi, box.centre, box.sd])
    return p


#: Beta prior (rejected, accepted) of the corruption rate of the axial force.
_EPS_PRIOR = (1.0, 49.0)

#: Smallest force rise over a tick used in the rupture hazard, newtons.
_MIN_RISE_N = 1e-3

#: Weight of a new accepted increment in the force-rate average.
_RATE_WEIGHT = 0.05

#: Smallest spread of a breakthrough box in force, newtons.
_MIN_FORCE_SD_N = 1.0

#: Training breakthroughs further than this many robust standard deviations
#: from their layer's median are left out of its box (a mis-detected drop).
_OUTLIER_SD = 5.0


@dataclass(frozen=True)
class _Box:
    """One layer's breakthroughs over ``[depth_mm, force before N, force after N]``."""

    lo: np.ndarray
    hi: np.ndarray
    centre: np.ndarray
    sd: np.ndarray  # predictive standard deviation of one new breakthrough, s * sqrt(1 + 1/n)


def _puncture_boxes(punctures: np.ndarray, margin_mm: float, coverage: float) -> list[_Box]:
    """Boxes over ``[depth, force before, force after]``, one per layer's breakthroughs.

    Each side is a normal prediction interval for one new breakthrough,
    ``mean ± t_{n-1, (1+coverage)/2} · s · sqrt(1 + 1/n)``, from the ``n``
    inlying training breakthroughs of the layer (those within
    :data:`_OUTLIER_SD` robust standard deviations, 1.4826 MAD, of the median),
    and never narrower than ``margin_mm`` in depth or ``3 * _MIN_FORCE_SD_N``
    in force.  (A box of the training points' own spread is too narrow for a
    new breakthrough: ``docs/predictors.md``.)
    """
    from scipy.stats import t as student_t

    if punctures.size == 0:
        return []
    P = punctures[np.argsort(punctures[:, 0])]
    splits = np.flatnonzero(np.diff(P[:, 0]) > 2.0 * margin_mm) + 1
    floor_half = np.array([margin_mm, 3.0 * _MIN_FORCE_SD_N, 3.0 * _MIN_FORCE_SD_N])
    boxes = []
    for cluster in np.split(P, splits):
        med = np.median(cluster, axis=0)
        robust_sd = np.maximum(1.4826 * np.median(np.abs(cluster - med), axis=0), floor_half / 3.0)
        inliers = cluster[np.all(np.abs(cluster - med) <= _OUTLIER_SD * robust_sd, axis=1)]
        n = len(inliers)
        if n >= 2:
            centre = inliers.mean(axis=0)
            sd = np.maximum(inliers.std(axis=0, ddof=1) * math.sqrt(1.0 + 1.0 / n), floor_half / 3.0)
            half = np.maximum(float(student_t.ppf(0.5 + coverage / 2.0, n - 1)) * sd, floor_half)
        else:
            centre, sd, half = med, floor_half / 3.0, floor_half
        boxes.append(_Box(centre - half, centre + half, centre, sd))
    return boxes


