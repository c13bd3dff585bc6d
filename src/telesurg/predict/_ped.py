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

The position stream is handled by :class:`PEDPositionPredictor`.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from telesurg.errors import ConfigError
from telesurg.model import ExpertModel
from telesurg.model._transition import FORCE_STEP_GIVEN
from telesurg.predict._base import (
    MAX_ABS,
    Predictor,
    as_values,
    check_name,
    check_start,
    integer,
    non_negative,
    not_ready,
    positive,
)

__all__ = ["PEDForcePredictor"]

_DF = ("dfx_N", "dfy_N", "dfz_N")


class PEDForcePredictor(Predictor):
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
    name : str, default "ped"

    Notes
    -----
    ``aux`` at each step is ``[depth_mm]``, the current penetration depth known
    at the receiver; without it the depth is taken as unchanged.  ``cov`` is
    the GMR predictive covariance (eq. 8, law of total covariance) of the
    force at this tick given the last accepted sample, plus ``noise_N**2``;
    after an accepted sample it is ``noise_N**2 I``.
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
        self.name = name

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        owner = type(self).__name__
        check_name(owner, self.name)
        self._gate = positive(owner, "gate_sigma", self.gate_sigma)
        self._noise = positive(owner, "noise_N", self.noise_N)
        self._n_confirm = integer(owner, "n_confirm", self.n_confirm, 2)  # 1 would accept every sample
        self._revert = non_negative(owner, "revert_window_s", self.revert_window_s)
        self._drop = positive(owner, "drop_min_N", self.drop_min_N)
        margin = positive(owner, "puncture_margin_mm", self.puncture_margin_mm)
        if not isinstance(self.model, ExpertModel) or "force_step" not in getattr(self.model, "signals_", {}):
            raise ConfigError(f"{owner}: model must be a fitted ExpertModel with a 'force_step' group")
        values, t0 = check_start(owner, y0, t0_s)
        if len(values) != 3:
            raise ConfigError(f"{owner}: the force stream has 3 fields [fx, fy, fz], y0 has {len(values)}")
        self._reg = self.model.regressor("force_step", given=FORCE_STEP_GIVEN, predict=_DF)
        self.model.warm_up()
        cover = self.box_coverage
        if isinstance(cover, bool) or not isinstance(cover, int | float) or not 0.0 < cover < 1.0:
            raise ConfigError(f"{owner}: box_coverage must be in (0, 1), got {cover!r}")
        self._boxes = _puncture_boxes(self.model.punctures_, margin, float(cover))
        self._x = np.zeros(3)
        self._mean = np.zeros(3)
        self._pcov = np.zeros((3, 3))
        self._f = list(values)  # anchor: last accepted force
        self._z_anchor: float | None = None
        self._z = 0.0
        self._out = np.array(values, dtype=np.float64)
        self._cov_out = np.eye(3) * self._noise**2
        self._acc = np.ones(3, dtype=bool)
        self._pending: list[list[float]] = [[], [], []]
        self._alt_fz = 0.0
        self._alt_until_s = -math.inf
        self._range = positive(owner, "corruption_range_N", self.corruption_range_N)
        self._n_received = 0
        self._n_rejected = 0
        self._rate = 0.0  # recent rate of the accepted axial force, N/s
        self._t_fz = t0
        self._cand: tuple[float, float] | None = None  # (value, tolerance) of a drop that may be confirmed
        self.accepted = True
        self._t = t0
        self._ready = True

    @property
    def cov(self) -> np.ndarray:
        return self._cov_out

    @property
    def accepted_fields(self) -> np.ndarray:
        return self._acc

    def _agree(self, window: list[float]) -> bool:
        m = sum(window) / len(window)
        tol = self._gate * self._noise * math.sqrt(2.0)
        return all(abs(v - m) <= tol for v in window)

    def _breakthrough(self, depth_mm: float, force_before_N: float, fz_N: float,
                      dt_s: float) -> tuple[int, float]:
        """Is a fall of fz from ``force_before_N`` to ``fz_N`` at this depth one of the experts' breakthroughs?

        Returns ``(verdict, tolerance_N)``: ``ACCEPT`` (render it now),
        ``CANDIDATE`` (inside a layer's box but more likely a corruption: accept
        if the next sample agrees within ``tolerance_N``, the predictive sd of
        the layer's after-level) or ``REJECT``.

        Each cluster of training breakthroughs (one per tissue layer; clusters
        are split where sorted depths are more than ``2 * puncture_margin_mm``
        apart) is a box of prediction intervals in depth and force after, and
        a lower bound on the force before.  Inside a box the drop is accepted
        at once when the posterior odds of a breakthrough against a corruption
        are at least one::

            h * N(fz; mu_a, s_a) >= eps * (1 - h) / corruption_range_N

        where ``h`` is the probability that the layer ruptures in this tick,
        given it held up to ``force_before_N`` and its rupture force is
        ``N(mu_b, s_b)`` (the training breakthroughs' force before):
        ``h = [Phi(z + df / s_b) - Phi(z)] / [1 - Phi(z)]``, ``z = (f - mu_b) /
        s_b``, ``df`` the force rise expected over the tick (the recent rate
        of accepted samples); ``N(fz; mu_a, s_a)`` is the density of the
        level the force falls to; ``eps`` is the fraction of received axial
        samples rejected so far (a Beta(1, 49) prior: 2 %); and a corrupted
        value is taken as uniform over ``corruption_range_N``.  Far below a
        layer's usual rupture force a drop is far more likely a corrupted
        sample; near and above it, a breakthrough.
        """
        for box in self._boxes:
            lo, hi = box.lo, box.hi
            # one-sided in the force before: a layer holding more than usual is more likely to rupture
            if not (lo[0] <= depth_mm <= hi[0] and lo[1] <= force_before_N and lo[2] <= fz_N <= hi[2]):
                continue
            if fz_N < -self._gate * self._noise:
                return REJECT, 0.0
            sd_b, sd_a = float(box.sd[1]), float(box.sd[2])
            rise_N = max(self._rate * dt_s, _MIN_RISE_N)
            zb = (force_before_N - float(box.centre[1])) / sd_b
            surv = 0.5 * math.erfc(zb / _SQRT2)
            surv_next = 0.5 * math.erfc((zb + rise_N / sd_b) / _SQRT2)
            h = (surv - surv_next) / surv if surv > 1e-300 else 1.0
            za = (fz_N - float(box.centre[2])) / sd_a
            lik = math.exp(-0.5 * za * za) / (sd_a * math.sqrt(2.0 * math.pi))
            eps = (self._n_rejected + _EPS_PRIOR[0]) / (self._n_received + _EPS_PRIOR[0] + _EPS_PRIOR[1])
            if h * lik >= eps * (1.0 - h) / self._range:
                return ACCEPT, sd_a
            return CANDIDATE, sd_a
        return REJECT, 0.0

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        if aux is not None:
            z = float(aux[0])
            if math.isfinite(z):
                self._z = z
        z = self._z
        if self._z_anchor is None:
            self._z_anchor = z
        f = self._f
        x = self._x
        x[0] = f[2]
        x[1] = z - self._z_anchor
        x[2] = self._z_anchor
        self._reg.predict_into(x, self._mean, self._pcov)
        mean, pcov = self._mean, self._pcov
        noise2 = self._noise * self._noise
        out = self._out
        acc = self._acc
        pred = [f[0] + mean[0], f[1] + mean[1], f[2] + mean[2]]
        if y is None:
            out[0], out[1], out[2] = pred
            acc[:] = False
            self.accepted = False
            self._cov_out = pcov + np.eye(3) * noise2
            return out.copy()
        vals = as_values(y)
        if len(vals) != 3:
            raise ConfigError(f"{type(self).__name__}: sample has {len(vals)} fields, expected 3")
        n_acc = 0
        for j in range(3):
            v = vals[j]
            ok = False
            if -MAX_ABS <= v <= MAX_ABS:
                sd = math.sqrt(pcov[j, j] + noise2)
                ok = abs(v - pred[j]) <= self._gate * sd
                if not ok and j == 2 and f[2] - v >= self._drop:
                    verdict, tol = self._breakthrough(z, f[2], v, t_s - self._t_fz)
                    if verdict == CANDIDATE and self._cand is not None and abs(v - self._cand[0]) <= self._cand[1]:
                        verdict = ACCEPT  # the second sample of a drop inside a layer's box agrees with the first
                    self._cand = (v, tol) if verdict == CANDIDATE else None
                    ok = verdict == ACCEPT
                    if ok:  # keep the level before the drop as the other hypothesis for a while
                        self._alt_fz = f[2]
                        self._alt_until_s = t_s + self._revert
                elif not ok and j == 2 and t_s <= self._alt_until_s and abs(v - self._alt_fz) <= self._gate * sd:
                    # samples resume at the level before an accepted drop: the drop was a corruption
                    ok = True
                    self._alt_until_s = -math.inf
                if not ok:
                    w = self._pending[j]
                    w.append(v)
                    if len(w) > self._n_confirm:
                        del w[0]
                    ok = len(w) == self._n_confirm and self._agree(w)
            if j == 2:
                self._n_received += 1
                if not ok:
                    self._n_rejected += 1
                else:
                    dt = t_s - self._t_fz
                    inc = v - f[2]
                    if dt > 0.0 and abs(inc) < self._drop:
                        self._rate += _RATE_WEIGHT * (inc / dt - self._rate)
                    self._t_fz = t_s
                    self._cand = None
            if ok:
                self._pending[j].clear()
                out[j] = v
                acc[j] = True
                n_acc += 1
            else:
                out[j] = pred[j]
                acc[j] = False
        self.accepted = n_acc == 3
        if n_acc == 3:
            f[0], f[1], f[2] = out[0], out[1], out[2]
            self._z_anchor = z
            self._cov_out = np.eye(3) * noise2
        elif n_acc > 0:
            # the accepted fields re-anchor the prediction; the rejected ones carry their prediction
            f[0], f[1], f[2] = out[0], out[1], out[2]
            self._z_anchor = z
            c = pcov + np.eye(3) * noise2
            for j in range(3):
                if acc[j]:
                    c[j, :] = 0.0
                    c[:, j] = 0.0
                    c[j, j] = noise2
            self._cov_out = c
        else:
            self._cov_out = pcov + np.eye(3) * noise2
        self._t = t_s
        return out.copy()

    def _run_compiled(self, received: np.ndarray, arrived: np.ndarray, t: np.ndarray,
                      aux: np.ndarray | None) -> np.ndarray:
        """The whole stream through the compiled kernel, from the state :meth:`reset` left.

        Equals calling :meth:`step` for every tick (``received[i]`` where
        ``arrived[i]``, else None; ``aux[i]``) bit for bit.  Leaves the
        predictor's step state as reset left it.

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

        Notes
        -----
        The kernel (:func:`telesurg.predict._ped_force_kernel.ped_force_run`)
        starts from the predictor's current step state, which is the state
        :meth:`reset` left unless :meth:`step` was called since.
        """
        if not self._ready:
            raise not_ready(type(self).__name__)
        from telesurg.predict._ped_force_kernel import ped_force_run

        owner = type(self).__name__
        rec = np.ascontiguousarray(received, dtype=np.float64)
        got = np.ascontiguousarray(arrived, dtype=np.bool_)
        times = np.ascontiguousarray(t, dtype=np.float64)
        n = times.shape[0] if times.ndim == 1 else -1
        if n < 0 or rec.shape != (n, 3) or got.shape != (n,):
            raise ConfigError(f"{owner}: expected received (n, 3), arrived (n,) and t (n,), got shapes "
                              f"{rec.shape}, {got.shape} and {times.shape}")
        if aux is None:
            depth = np.full(n, np.nan)
        else:
            a = np.asarray(aux, dtype=np.float64)
            if a.shape[:1] != (n,) or a.ndim not in (1, 2) or (a.ndim == 2 and a.shape[1] < 1):
                raise ConfigError(f"{owner}: aux must have shape ({n},) or ({n}, k >= 1), got {a.shape}")
            depth = np.ascontiguousarray(a if a.ndim == 1 else a[:, 0])
        boxes = self._boxes
        lo, hi, centre, sd = (np.array([getattr(bx, k) for bx in boxes], dtype=np.float64).reshape(-1, 3)
                              for k in ("lo", "hi", "centre", "sd"))
        k_conf = self._n_confirm
        pending = np.zeros((3, k_conf))
        n_pending = np.zeros(3, dtype=np.int64)
        for j, w in enumerate(self._pending):
            pending[j, : len(w)] = w
            n_pending[j] = len(w)
        cand = self._cand
        out = np.empty((n, 3))
        ped_force_run(
            rec, got, times, depth,
            np.array(self._f, dtype=np.float64), float(self._z), self._z_anchor is not None,
            0.0 if self._z_anchor is None else float(self._z_anchor), pending, n_pending,
            float(self._alt_fz), float(self._alt_until_s), int(self._n_received), int(self._n_rejected),
            float(self._rate), float(self._t_fz),
            cand is not None, 0.0 if cand is None else float(cand[0]), 0.0 if cand is None else float(cand[1]),
            self._gate, self._noise, k_conf, self._drop, self._revert, self._range,
            float(_EPS_PRIOR[0]), float(_EPS_PRIOR[1]), float(_MIN_RISE_N), float(_RATE_WEIGHT), float(MAX_ABS),
            sys.version_info >= (3, 12),  # CPython 3.12 made sum() of floats compensated (used by _agree)
            lo, hi, centre, sd,
            *_matrices(self._reg),
            out,
        )
        return out


#: Outcomes of :meth:`PEDForcePredictor._breakthrough`.
REJECT, CANDIDATE, ACCEPT = 0, 1, 2

#: Beta prior (rejected, accepted) of the corruption rate of the axial force.
_EPS_PRIOR = (1.0, 49.0)

#: Smallest force rise over a tick used in the rupture hazard, newtons.
_MIN_RISE_N = 1e-3

#: Weight of a new accepted increment in the force-rate average.
_RATE_WEIGHT = 0.05

_SQRT2 = math.sqrt(2.0)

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
    in force.  A box of the training points' own robust spread is too narrow:
    with 8 breakthroughs per layer it left out a training breakthrough of its
    own layer and the held-out insertion's.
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


class PEDPositionPredictor(Predictor):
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
    than the operator's own recent velocity (measured against the undamped
    filter: with the term always on, 10-11 % higher RMS than the gated
    filter in 200 ms bursts and 500 ms outages on expert trajectories, and
    up to several times higher on a novice's).  And it acts only while this operator has lately moved like
    the experts: the mean of ``v_m - v_e`` over the last ~0.2 s
    (:data:`CONSISTENCY_WINDOW_S`) within :data:`CONSISTENCY_SD` predictive
    standard deviation.  That is a guard against gross mismatch only: the
    experts' velocity spread near a breakthrough is wide, and an operator
    pressing at a tenth of the experts' speed still passes it (measured on the
    test fixtures).  What kept the expert term from hurting the novice
    trajectories of Experiment 1 is the last condition: never beyond the
    depths the experts reached (``depth_range_mm_``), where the GMR would
    extrapolate (a novice through the wall at 50 mm with no force is not
    plunging as an expert at 35 mm would).  Without the force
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
        name: str = "ped",
    ) -> None:
        self.model = model
        self.filter_params = filter_params
        self.expert_weight = expert_weight
        self.name = name

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        from telesurg.predict._gated import GatedKalmanPredictor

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
        self._w = w
        values, t0 = check_start(owner, y0, t0_s)
        if len(values) != 3:
            raise ConfigError(f"{owner}: the position stream has 3 fields [x, y, z], y0 has {len(values)}")
        params = {k: v for k, v in dict(self.filter_params or {}).items() if k != "name"}
        try:
            self._kf = GatedKalmanPredictor(**params, name=self.name)
        except TypeError as exc:
            raise ConfigError(f"{owner}: bad filter_params {sorted(params)}: {exc}") from None
        self._kf.reset(y0, t0)
        self._vel = self.model.regressor("velocity")
        self._vel_f = self.model.regressor("velocity_force", given=("fz_N", "depth_mm"))
        self.model.warm_up()
        self._x1 = np.zeros(1)
        self._x2 = np.zeros(2)
        self._fz: float | None = None
        self._vm = np.zeros(1)
        self._vc = np.zeros((1, 1))
        self._z_pred = values[2]
        self._t = t0
        self._in_gap = False
        self._fz_hist: list[float] = []
        self._res_mean = 0.0
        self._var_mean = 0.0
        self._n_cons = 0
        self._cons_alpha = 1.0 - math.exp(-1e-3 / CONSISTENCY_WINDOW_S)  # per 1 kHz tick
        self._t_break = -math.inf
        self._contact: float | None = None
        self._acc = np.ones(3, dtype=bool)
        self.accepted = True
        self._ready = True

    @property
    def cov(self) -> np.ndarray:
        return self._kf.cov

    @property
    def accepted_fields(self) -> np.ndarray:
        return self._acc

    @property
    def _consistent(self) -> bool:
        """Has this operator moved like the experts lately (see :meth:`_track_consistency`)?"""
        return self._n_cons > 0 and abs(self._res_mean) <= CONSISTENCY_SD * math.sqrt(self._var_mean)

    def _track_consistency(self, v_m: float, depth_mm: float) -> None:
        """Running check that this operator's axial velocity is the experts' (at accepted samples).

        Exponential averages over :data:`CONSISTENCY_WINDOW_S` of the residual
        ``v_m - E[v | fz, depth]`` and of the expert's predictive variance; the
        expert term is used in a gap only while the mean residual is within
        :data:`CONSISTENCY_SD` predictive standard deviations.
        """
        self._x2[0] = self._fz
        self._x2[1] = depth_mm
        self._vel_f.predict_into(self._x2, self._vm, self._vc)
        a = self._cons_alpha
        self._res_mean += a * ((v_m - float(self._vm[0])) - self._res_mean)
        self._var_mean += a * (float(self._vc[0, 0]) - self._var_mean)
        self._n_cons += 1

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        if aux is not None:
            if math.isfinite(float(aux[0])):
                self._contact = float(aux[0])
            if len(aux) > 1 and math.isfinite(float(aux[1])):
                self._fz = float(aux[1])
            if self._fz is not None:
                hist = self._fz_hist
                hist.append(self._fz)
                if len(hist) > BREAKTHROUGH_WINDOW:
                    del hist[0]
                if max(hist) - self._fz >= BREAKTHROUGH_DROP_N:
                    self._t_break = t_s  # a layer just gave way under the slave's own sensor
        dt = max(t_s - self._t, 0.0)
        self._t = t_s
        out = self._kf.step(t_s, y, None)
        acc = self._kf.accepted_fields
        self._acc = acc
        self.accepted = self._kf.accepted
        if acc[2]:
            self._in_gap = False
            self._z_pred = float(out[2])
            if self._contact is not None and self._fz is not None and self._w > 0.0:
                self._track_consistency(self._kf._prior_velocity(2)[0], float(out[2]) - self._contact)
            return out
        lo_mm, hi_mm = self.model.depth_range_mm_
        if (self._contact is None or self._w == 0.0 or t_s - self._t_break > PLUNGE_S or not self._consistent
                or not lo_mm <= float(out[2]) - self._contact <= hi_mm):
            self._in_gap = False  # no breakthrough lately: the gated filter's own prediction
            return out
        v_m, p_vv = self._kf._prior_velocity(2)
        if not self._in_gap:  # the expert term starts from the filter's prediction of this tick
            self._in_gap = True
            self._z_pred = float(out[2])
        else:
            if self._fz is None:
                self._x1[0] = self._z_pred - self._contact
                self._vel.predict_into(self._x1, self._vm, self._vc)
            else:
                self._x2[0] = self._fz
                self._x2[1] = self._z_pred - self._contact
                self._vel_f.predict_into(self._x2, self._vm, self._vc)
            prec_e = self._w / max(float(self._vc[0, 0]), 1e-12)
            prec_m = 1.0 / max(p_vv, 1e-12)
            v = (v_m * prec_m + float(self._vm[0]) * prec_e) / (prec_m + prec_e)
            self._z_pred += v * dt
        out[2] = self._z_pred
        return out

    def _run_compiled(self, received: np.ndarray, arrived: np.ndarray, t: np.ndarray,
                      aux: np.ndarray | None) -> np.ndarray | None:
        """The whole stream through the compiled kernel, from the state :meth:`reset` left.

        Equals calling :meth:`step` for every tick (``received[i]`` where
        ``arrived[i]``, else None; ``aux[i]``) bit for bit
        (:mod:`telesurg.predict._ped_position_kernel`).  Returns None when the
        inner filter has no compiled kernel (a ``ca`` model): run step by
        step then.  Leaves the step state as :meth:`reset` left it.
        """
        if not self._ready:
            raise not_ready(type(self).__name__)
        key = self._kf._batch_key()
        if key is None or key[1] != 2:
            return None
        from telesurg.predict._kalman_kernel import tick_steps
        from telesurg.predict._ped_position_kernel import ped_position_run

        n = len(t)
        cols = np.full((n, 2), np.nan)
        if aux is not None:
            a = np.asarray(aux, dtype=np.float64).reshape(n, -1)
            cols[:, : min(2, a.shape[1])] = a[:, :2]
        lanes = np.array([self._kf._lane_spec(f) for f in range(3)], dtype=np.float64)
        out = np.empty((n, 3))
        tc = np.ascontiguousarray(t, dtype=np.float64)
        lo_mm, hi_mm = self.model.depth_range_mm_
        v1 = _matrices(self._vel)
        v2 = _matrices(self._vel_f)
        ped_position_run(
            np.ascontiguousarray(received, dtype=np.float64), np.ascontiguousarray(arrived, dtype=np.bool_),
            tc, *tick_steps(tc), np.ascontiguousarray(cols[:, 0]),
            np.ascontiguousarray(cols[:, 1]), aux is not None, lanes, int(key[2]), float(self._z_pred),
            float(self._t), self._w, float(lo_mm), float(hi_mm), BREAKTHROUGH_DROP_N, BREAKTHROUGH_WINDOW,
            PLUNGE_S, CONSISTENCY_SD, self._cons_alpha, v1, v2, out,
        )
        return out


def _matrices(reg: Any) -> tuple[np.ndarray, ...]:
    """A GMR regressor's matrices in :func:`telesurg.model._kernels.gmr_one`'s argument order."""
    m = reg.matrices
    return (m.log_norm, m.mu_in, m.prec_chol, m.A, m.b, m.cov_cond)
