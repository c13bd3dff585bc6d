"""The paper-style Kalman baseline: constant-velocity / constant-acceleration filters.

The paper compares PED with "an extended Kalman filter" (section 3.1, ref. [23]).
With the kinematic models below the filter is linear, so the EKF is the Kalman
filter; we keep the name the paper uses.

Model (per field, fields independent)
-------------------------------------
State ``x = [p, v]`` (``"cv"``) or ``[p, v, a]`` (``"ca"``), measurement
``z = p + noise``, ``H = [1, 0(, 0)]``, ``R = r``.  The highest derivative is
driven by continuous white noise of spectral density ``q`` (``"cv"``: white-noise
acceleration, q in units**2/s**3; ``"ca"``: white-noise jerk, units**2/s**5).
Over ``dt`` (Bar-Shalom, Li & Kirubarajan 2001, sec. 6.2-6.3)::

    cv:  F = [[1, dt], [0, 1]]                 Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]
    ca:  F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]
         Q = q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]

With ``tau_s`` the highest derivative is instead a first-order Gauss-Markov
process with correlation time ``tau_s`` (``"cv"``: integrated Ornstein-Uhlenbeck
velocity; ``"ca"``: the Singer acceleration model; closed forms in
:func:`telesurg.predict._kalman_kernel.transition_entries`).  A damped velocity
stops a long gap's extrapolation from running away (at most ``v tau`` ahead):
an operator who loses the picture slows down, which a constant velocity does
not foresee.  ``tau_s=None`` is the paper-style model.

Every tick runs the prediction (ticks may be skipped: ``dt`` is the time since
the previous step); a usable measurement then updates the state with the
Joseph-form covariance update ``P = (I - K H) P (I - K H)^T + K R K^T``.

Implementation
--------------
The filter's state is one float64 row per field (a *lane*) and a header; one
compiled tick (:func:`telesurg.predict._kalman_kernel.gated_tick`) advances a
lane, and ``step``, :func:`~telesurg.predict.run_batch` and the experiments
all run it.  ``F`` and unit ``Q`` are recomputed only when ``dt`` changes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from telesurg._validation import check_name, non_negative, per_field, positive
from telesurg.errors import ConfigError

from ._base import LanePredictor, check_start

__all__ = ["KalmanPredictor", "kinematic_transition"]

MODELS = {"cv": 2, "ca": 3}


def kinematic_transition(model: str, dt_s: float, tau_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Transition matrix and unit-intensity process noise of a kinematic model.

    Parameters
    ----------
    model : {"cv", "ca"}
        Constant velocity (state ``[p, v]``) or constant acceleration (``[p, v, a]``).
    dt_s : float
        Time step, seconds (>= 0).
    tau_s : float or None, default None
        Correlation time of the highest derivative (damped models); None for
        white-noise acceleration (cv) / jerk (ca).

    Returns
    -------
    F : ndarray, shape (m, m)
        State transition over ``dt_s``.
    Q : ndarray, shape (m, m)
        Discrete process-noise covariance for spectral density ``q = 1``
        (multiply by ``q``).

    Raises
    ------
    ConfigError
        On an unknown model, a negative or non-finite ``dt_s`` or a bad ``tau_s``.

    Notes
    -----
    The entries are those every filter path uses
    (:func:`telesurg.predict._kalman_kernel.transition_entries`).
    """
    if model not in MODELS:
        raise ConfigError(f"kinematic_transition: model must be 'cv' or 'ca', got {model!r}")
    dt = non_negative("kinematic_transition", "dt_s", dt_s)
    tau = 0.0 if tau_s is None else positive("kinematic_transition", "tau_s", tau_s)
    return _matrices(MODELS[model], dt, tau)


def _matrices(m: int, dt: float, tau: float) -> tuple[np.ndarray, np.ndarray]:
    from ._kalman_kernel import transition_entries

    fu = np.empty(11)
    transition_entries(m, dt, tau, fu)
    nf = m * (m + 1) // 2 - 1
    iu = np.triu_indices(m)
    F = np.zeros((m, m))
    Q = np.zeros((m, m))
    F[iu] = np.concatenate([[1.0], fu[:nf]])
    Q[iu] = fu[nf : nf + m * (m + 1) // 2]
    return F, Q + np.triu(Q, 1).T


#: Where each (i, j) of the covariance sits in a lane's packed upper triangle, per state size.
_SYM = {m: np.array([[min(i, j) * m - min(i, j) * (min(i, j) - 1) // 2 + abs(j - i) for j in range(m)]
                     for i in range(m)]) for m in MODELS.values()}


class KalmanPredictor(LanePredictor):
    """Paper-style EKF baseline: a CV or CA Kalman filter per field.

    Drops only unusable (non-finite) values: a finite corrupted value is
    accepted, rendered and fed to the filter -- that is what the paper's EKF
    does.  With ``gate`` a value whose normalised innovation squared exceeds
    ``gate**2`` is also rejected (plain gating, no recovery from a real step;
    see :class:`GatedKalmanPredictor` for the strong baseline).

    Parameters
    ----------
    model : {"cv", "ca"}, default "cv"
        Constant velocity (white-noise acceleration) or constant acceleration
        (white-noise jerk).
    q : float or sequence of float, default 1e3
        Spectral density of the driving white noise, per field or one for all
        (cv: units**2/s**3, ca: units**2/s**5), > 0.
    r : float or sequence of float, default 1e-2
        Measurement-noise variance, units**2, > 0.
    gate : float or None, default None
        Innovation gate in standard deviations (reject if ``y**2 / S > gate**2``,
        a chi-square test with one degree of freedom per field); None accepts
        every usable value (the paper's EKF).
    tau_s : float or None, default None
        Correlation time of the highest derivative, seconds (damped model; see
        the module notes); None is the white-noise model.
    init_var : sequence of float or None, default None
        Variances of ``[p, v(, a)]`` at :meth:`reset` (zero cross-covariance).
        Default: ``r`` for the position and, for the derivatives, the diagonal
        of ``q Q(1 s)`` (what one second of the model's noise accumulates).
    name : str, default "ekf"

    Attributes
    ----------
    x, P : ndarray, shapes (d, m) and (d, m, m)
        Posterior state and covariance of each field after the last step
        (``m`` = 2 for cv, 3 for ca).  Fresh copies.
    x_prior, P_prior : ndarray, shapes (d, m) and (d, m, m)
        Prediction to the last step's time, before its update.
    y : ndarray, shape (d,)
        Innovation ``z - H x_prior`` (NaN where no usable value arrived).
    S : ndarray, shape (d,)
        Innovation variance ``H P_prior H^T + r``.
    K : ndarray, shape (d, m)
        Kalman gain applied (zeros where the field was not updated).
    cov : ndarray, shape (d, d)
        Diagonal: ``r`` for an accepted field (the rendered value is the
        measurement), ``P_prior[0, 0]`` where the prediction is rendered.

    Examples
    --------
    >>> import numpy as np
    >>> kf = KalmanPredictor(model="cv", q=100.0, r=0.01)
    >>> kf.reset(np.zeros(3), 0.0)
    >>> kf.step(0.001, np.array([0.1, 0.2, 0.3])).tolist()   # accepted: rendered as-is
    [0.1, 0.2, 0.3]
    >>> bool(np.all(np.isfinite(kf.step(0.002, None))))      # nothing arrived: predicted
    True
    """

    def __init__(
        self,
        model: str = "cv",
        q: float | Sequence[float] = 1e3,
        r: float | Sequence[float] = 1e-2,
        gate: float | None = None,
        tau_s: float | None = None,
        init_var: Sequence[float] | None = None,
        name: str = "ekf",
    ) -> None:
        self.model = model
        self.q = q
        self.r = r
        self.gate = gate
        self.tau_s = tau_s
        self.init_var = init_var
        self.name = name

    # --- start-up ----------------------------------------------------------------

    def _gating(self, owner: str) -> dict[str, float]:
        """The lane's gating parameters (``L_*`` names without the prefix) and the window length."""
        g2 = math.inf if self.gate is None else positive(owner, "gate", self.gate) ** 2
        return {"G2": g2, "GAP_AFTER": math.inf, "GAP_SCALE": 1.0, "AGREE2": 0.0, "REINIT": 1.0, "n_confirm": 0}

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        from . import _kalman_kernel as kk

        owner = type(self).__name__
        check_name(owner, self.name)
        values, t0 = check_start(owner, y0, t0_s)
        d = len(values)
        if not isinstance(self.model, str) or self.model not in MODELS:
            raise ConfigError(f"{owner}: model must be 'cv' or 'ca', got {self.model!r}")
        m = MODELS[self.model]
        q = per_field(owner, "q", self.q, d)
        r = per_field(owner, "r", self.r, d)
        tau = 0.0 if self.tau_s is None else positive(owner, "tau_s", self.tau_s)
        gating = self._gating(owner)
        nc = int(gating.pop("n_confirm"))
        var0 = self._initial_variances(owner, m)
        _, u1 = _matrices(m, 1.0, tau)
        lanes = np.zeros((d, kk.lane_size(nc)))
        diag = [int(_SYM[m][i, i]) for i in range(m)]
        for a in range(d):
            pv = var0 if var0 is not None else [r[a]] + [q[a] * float(u1[i, i]) for i in range(1, m)]
            lanes[a, kk.L_X] = values[a]
            lanes[a, [kk.L_P + k for k in diag]] = pv
        lanes[:, kk.L_XPR : kk.L_XPR + 3] = lanes[:, kk.L_X : kk.L_X + 3]
        lanes[:, kk.L_PPR : kk.L_PPR + 6] = lanes[:, kk.L_P : kk.L_P + 6]
        lanes[:, kk.L_Q] = q
        lanes[:, kk.L_R] = r
        for key, value in gating.items():
            lanes[:, getattr(kk, f"L_{key}")] = value
        lanes[:, kk.L_TACC] = t0
        lanes[:, kk.L_TAU] = tau
        lanes[:, kk.L_E] = np.nan
        hdr = np.zeros(kk.HEADER_SIZE)
        hdr[kk.H_M] = m
        hdr[kk.H_NC] = nc
        hdr[kk.H_GATED] = float(nc > 0)
        hdr[kk.H_T] = t0
        hdr[kk.H_DT] = -1.0  # no entries held yet
        hdr[kk.H_STEPS :: 12] = -1.0  # an empty cache of steps (a step is never negative)
        self._m = m
        self._start(kk.kalman_step, hdr, lanes)

    def _initial_variances(self, owner: str, m: int) -> list[float] | None:
        iv = self.init_var
        if iv is None:
            return None
        if not isinstance(iv, Sequence | np.ndarray) or isinstance(iv, str) or len(iv) != m:
            raise ConfigError(
                f"{owner}: init_var must be a sequence of {m} variances "
                f"(position, velocity{', acceleration' if m == 3 else ''}), got {iv!r}"
            )
        return [positive(owner, f"init_var[{i}]", v) for i, v in enumerate(iv)]

    def compiled_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The filter's own state arrays, for a kernel that runs this filter inside its own tick.

        A kernel that advances them (with
        :func:`~telesurg.predict._kalman_kernel.kalman_tick`) advances this
        filter: its diagnostics (``x``, ``P``, ``cov`` ...) read the same arrays.

        Returns
        -------
        header : ndarray, shape (HEADER_SIZE,)
        lanes : ndarray, shape (d, lane_size)
            Layouts ``H_*`` and ``L_*`` of :mod:`telesurg.predict._kalman_kernel`.
        """
        return self._checked_state()

    # --- diagnostics (built on access) -------------------------------------------

    def _block(self, x_at: int, p_at: int) -> tuple[np.ndarray, np.ndarray]:
        _, lanes = self._checked_state()
        m = self._m
        return lanes[:, x_at : x_at + m].copy(), lanes[:, p_at : p_at + 6][:, _SYM[m]]

    @property
    def x(self) -> np.ndarray:
        from ._kalman_kernel import L_P, L_X

        return self._block(L_X, L_P)[0]

    @property
    def P(self) -> np.ndarray:
        from ._kalman_kernel import L_P, L_X

        return self._block(L_X, L_P)[1]

    @property
    def x_prior(self) -> np.ndarray:
        from ._kalman_kernel import L_PPR, L_XPR

        return self._block(L_XPR, L_PPR)[0]

    @property
    def P_prior(self) -> np.ndarray:
        from ._kalman_kernel import L_PPR, L_XPR

        return self._block(L_XPR, L_PPR)[1]

    @property
    def y(self) -> np.ndarray:
        from ._kalman_kernel import L_E

        return self._checked_state()[1][:, L_E].copy()

    @property
    def S(self) -> np.ndarray:
        from ._kalman_kernel import L_PPR, L_R

        lanes = self._checked_state()[1]
        return lanes[:, L_PPR] + lanes[:, L_R]

    @property
    def K(self) -> np.ndarray:
        from ._kalman_kernel import A_UPDATE, L_ACC, L_PPR

        lanes = self._checked_state()[1]
        m = self._m
        gain = lanes[:, L_PPR : L_PPR + m] / self.S[:, None]  # the first row of P_prior over S
        return np.where((lanes[:, L_ACC] == A_UPDATE)[:, None], gain, 0.0)

    @property
    def cov(self) -> np.ndarray:
        from ._kalman_kernel import L_PPR, L_R

        lanes = self._checked_state()[1]
        return np.diag(np.where(self.accepted_fields, lanes[:, L_R], lanes[:, L_PPR]))

    @property
    def accepted_fields(self) -> np.ndarray:
        from ._kalman_kernel import A_NONE, L_ACC

        return self._checked_state()[1][:, L_ACC] != A_NONE

    # --- the whole-stream path: the same tick, lane by lane ---------------------------

    def _batch_key(self) -> tuple[object, ...]:
        from ._kalman_kernel import H_GATED, H_NC

        hdr = self._checked_state()[0]
        return ("kalman", self._m, int(hdr[H_NC]), bool(hdr[H_GATED]))

    @classmethod
    def _batch_run(
        cls, key: tuple[object, ...], specs: np.ndarray, values: np.ndarray, arrived: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        from . import _kalman_kernel as kk

        _, m, nc, gated = key
        lanes, vals, out = cls._as_lanes(specs, values, arrived)
        if vals.shape[1]:
            tc = np.ascontiguousarray(t, dtype=np.float64)
            kk.kalman_lanes(m, nc, gated, lanes, vals, tc, *kk.tick_steps(tc), out)
        return out.T
