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
velocity, closed form in :func:`telesurg.predict._kalman_kernel.transition_entries`;
``"ca"``: the Singer acceleration model, ``F`` and ``Q`` from the matrix
exponential -- Van Loan 1978, on a sub-step of at most ``tau_s``, then doubled,
so long gaps do not overflow).  A damped velocity stops a long gap's
extrapolation from running away (at most ``v tau`` ahead): an operator who
loses the picture slows down, which a constant velocity does not foresee.
``tau_s=None`` is the paper-style model.

Every tick runs the prediction (ticks may be skipped: ``dt`` is the time since
the previous step); a usable measurement then updates the state with the
Joseph-form covariance update ``P = (I - K H) P (I - K H)^T + K R K^T``.

Cost
----
Per field a few dozen scalar multiply-adds on Python floats (no numpy in the
loop: a numpy call on a 3-vector costs about as much as the whole scalar
update).  ``F`` and unit ``Q`` are cached per distinct ``dt``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.linalg import expm

from telesurg.errors import ConfigError

from ._base import (
    MAX_ABS,
    Predictor,
    as_values,
    check_name,
    check_start,
    not_ready,
    per_field,
    positive,
    wrong_length,
)

__all__ = ["KalmanPredictor", "kinematic_transition"]

MODELS = {"cv": 2, "ca": 3}
_BIG = MAX_ABS
_NAN = math.nan
_CACHE_SIZE = 4096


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
    """
    if model not in MODELS:
        raise ConfigError(f"kinematic_transition: model must be 'cv' or 'ca', got {model!r}")
    dt = float(dt_s)
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ConfigError(f"kinematic_transition: dt_s must be finite and >= 0, got {dt_s!r}")
    if tau_s is not None:
        positive("kinematic_transition", "tau_s", tau_s)
    return _transition(model, dt, tau_s)


def _transition(model: str, dt: float, tau_s: float | None) -> tuple[np.ndarray, np.ndarray]:
    if tau_s is None or model == "cv":
        # the closed forms, from the compiled kernels' one implementation (bit-identical in both paths)
        from ._kalman_kernel import transition_entries

        m = MODELS[model]
        fu = np.empty(11)
        transition_entries(m, float(dt), 0.0 if tau_s is None else float(tau_s), fu)
        nf = m * (m + 1) // 2 - 1
        F = np.zeros((m, m))
        Q = np.zeros((m, m))
        iu = np.triu_indices(m)
        F[iu] = np.concatenate([[1.0], fu[:nf]])
        Q[iu] = fu[nf : nf + m * (m + 1) // 2]
        Q = Q + np.triu(Q, 1).T
        return F, Q
    m = MODELS[model]
    A = np.diag(np.ones(m - 1), 1)
    A[m - 1, m - 1] = -1.0 / float(tau_s)
    G = np.zeros((m, 1))
    G[m - 1, 0] = 1.0
    # Van Loan (1978): expm([[-A, G G^T], [0, A^T]] dt) = [[., F^-1 Q], [0, F^T]]
    M = np.zeros((2 * m, 2 * m))
    M[:m, :m] = -A
    M[:m, m:] = G @ G.T
    M[m:, m:] = A.T
    # exp(-A h) grows like exp(h / tau): take a sub-step h <= tau, then double
    # (F, Q) -> (F F, F Q F^T + Q), which only adds positive terms.
    doublings = max(0, math.ceil(math.log2(dt / float(tau_s)))) if dt > float(tau_s) else 0
    E = expm(M * (dt / 2.0**doublings))
    F = E[m:, m:].T
    Q = F @ E[:m, m:]
    Q = (Q + Q.T) / 2
    for _ in range(doublings):
        Q = F @ Q @ F.T + Q
        F = F @ F
    return F, (Q + Q.T) / 2


#: Upper-triangle indices per state size, and where each (i, j) sits in the packed triangle.
_TRIU = {m: np.triu_indices(m) for m in MODELS.values()}
_SYM = {m: np.array([[i * m - i * (i - 1) // 2 + (j - i) if j >= i else j * m - j * (j - 1) // 2 + (i - j)
                      for j in range(m)] for i in range(m)]) for m in MODELS.values()}


def pack(m: int, x: Sequence[float], P: np.ndarray) -> tuple[float, ...]:
    """State and covariance as one flat tuple: ``x`` then the upper triangle of ``P``."""
    return tuple(np.asarray(x, dtype=np.float64).tolist()) + tuple(np.asarray(P)[_TRIU[m]].tolist())


class _Discretisation:
    """Cache of ``(F entries, unit-Q entries)`` per exact ``dt`` (upper triangles, ``F[0,0] = 1``).

    cv: ``F -> (f01, f11)``, ``Q -> (u00, u01, u11)``;
    ca: ``F -> (f01, f02, f11, f12, f22)``, ``Q -> (u00, u01, u02, u11, u12, u22)``.
    """

    def __init__(self, model: str, tau_s: float | None) -> None:
        self.model = model
        self.tau_s = tau_s
        self._cache: dict[float, tuple[tuple[float, ...], tuple[float, ...]]] = {}

    def __call__(self, dt: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        hit = self._cache.get(dt)
        if hit is not None:
            return hit
        F, Q = _transition(self.model, dt, self.tau_s)
        iu = np.triu_indices(F.shape[0])
        f = tuple(float(v) for v in F[iu][1:])  # drop F[0, 0] == 1
        u = tuple(float(v) for v in Q[iu])
        if len(self._cache) >= _CACHE_SIZE:
            self._cache.clear()
        self._cache[dt] = (f, u)
        return f, u


class KalmanPredictor(Predictor):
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

    def _validate_common(self, owner: str, d: int) -> None:
        check_name(owner, self.name)
        if not isinstance(self.model, str) or self.model not in MODELS:
            raise ConfigError(f"{owner}: model must be 'cv' or 'ca', got {self.model!r}")
        self._m = MODELS[self.model]
        self._q = per_field(owner, "q", self.q, d)
        self._r = per_field(owner, "r", self.r, d)
        self._tau = None if self.tau_s is None else positive(owner, "tau_s", self.tau_s)
        self._disc = _Discretisation(self.model, self._tau)

    def _validate_gate(self, owner: str) -> None:
        self._g2 = math.inf if self.gate is None else positive(owner, "gate", self.gate) ** 2
        self._gap_after = math.inf
        self._gap_scale = 1.0

    def reset(self, y0: np.ndarray, t0_s: float) -> None:
        owner = type(self).__name__
        values, t0 = check_start(owner, y0, t0_s)
        d = len(values)
        self._validate_common(owner, d)
        self._validate_gate(owner)
        m = self._m
        _, u1 = _transition(self.model, 1.0, self._tau)
        if self.init_var is None:
            var0 = None
        else:
            iv = self.init_var
            if not isinstance(iv, Sequence | np.ndarray) or isinstance(iv, str) or len(iv) != m:
                raise ConfigError(
                    f"{owner}: init_var must be a sequence of {m} variances "
                    f"(position, velocity{', acceleration' if m == 3 else ''}), got {iv!r}"
                )
            var0 = [positive(owner, f"init_var[{i}]", v) for i, v in enumerate(iv)]
        self._d = d
        # Per field: posterior / prior state tuples and covariance upper triangles
        # (cv: (p00, p01, p11); ca: (p00, p01, p02, p11, p12, p22)).  Fields whose
        # covariance inputs are bit-identical share one tuple (see _step_cv).
        self._X: list[tuple[float, ...]] = []
        self._PP: list[tuple[float, ...]] = []
        for a in range(d):
            pv = var0 if var0 is not None else [self._r[a]] + [self._q[a] * float(u1[i, i]) for i in range(1, m)]
            st = pack(m, [values[a]] + [0.0] * (m - 1), np.diag(pv))
            self._X.append(st[:m])
            self._PP.append(st[m:])
        self._Xpr = list(self._X)
        self._Ppr = list(self._PP)
        self._E = [_NAN] * d
        self._SS = [_NAN] * d
        self._zero_gain = (0.0,) * m
        self._KK = [self._zero_gain] * d
        self._tacc = [t0] * d
        self._cand: list[list[tuple[float, float]]] = [[] for _ in range(d)]  # (t, value) rejected
        self._acc = [False] * d
        self._t = t0
        self._dt_last = -1.0
        self._fu = self._disc(0.0)
        self._impl = self._step_cv if m == 2 else self._step_ca
        self.accepted = False
        self._ready = True

    # --- hot path ---------------------------------------------------------------

    def step(self, t_s: float, y: np.ndarray | None, aux: np.ndarray | None = None) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        dt = t_s - self._t
        if dt > 0.0:
            self._t = t_s
        else:
            dt = 0.0
        ys = None
        if y is not None:
            ys = as_values(y)
            if len(ys) != self._d:
                raise wrong_length(type(self).__name__, len(ys), self._d)
        if dt != self._dt_last:
            self._fu = self._disc(dt)
            self._dt_last = dt
        out = self._impl(ys)
        self.accepted = ys is not None and all(self._acc)
        return np.array(out)

    def _reject(self, a: int, t: float, v: float, e: float) -> tuple[float, ...] | None:
        """Hook for a gated-away value; may return a re-initialised packed posterior (accepted)."""
        return None

    # The two kernels below are the same algorithm for m = 2 and m = 3, unrolled to
    # scalar arithmetic.  The covariance recursion does not depend on the data, so
    # a field whose posterior covariance is bit-identical to the previous field's
    # (and has the same q, r and update decision) reuses that field's predicted and
    # updated covariance and gain instead of recomputing them: the same numbers,
    # at a fraction of the cost when all fields are updated together.

    def _step_cv(self, ys: list[float] | None) -> list[float]:
        (f01, f11), (u00, u01, u11) = self._fu
        t = self._t
        d = self._d
        X, PP, Xpr, Ppr, E, SS, KK = self._X, self._PP, self._Xpr, self._Ppr, self._E, self._SS, self._KK
        cand, tacc, zero = self._cand, self._tacc, self._zero_gain
        qa, ra, g2, ga, gs = self._q, self._r, self._g2, self._gap_after, self._gap_scale
        out = [0.0] * d
        acc = [False] * d
        pin_prev: tuple[float, ...] | None = None
        pp_prev: tuple[float, ...] = ()
        upd_prev: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        qs_prev = r_prev = -1.0
        for a in range(d):
            x0, x1 = X[a]
            pin = PP[a]
            qs = qa[a] * gs if t - tacc[a] > ga else qa[a]
            if qs == qs_prev and (pin is pin_prev or pin == pin_prev):
                pp = pp_prev
            else:
                # P = F P F^T + q Q
                p00, p01, p11 = pin
                a00 = p00 + f01 * p01
                a01 = p01 + f01 * p11
                pp = (a00 + a01 * f01 + qs * u00, a01 * f11 + qs * u01, f11 * f11 * p11 + qs * u11)
                pin_prev, qs_prev, pp_prev, upd_prev = pin, qs, pp, None
            # x = F x
            x0 = x0 + f01 * x1
            x1 = f11 * x1
            xp = (x0, x1)
            Xpr[a] = xp
            Ppr[a] = pp
            r = ra[a]
            S = pp[0] + r
            SS[a] = S
            if ys is not None and -_BIG <= (v := ys[a]) <= _BIG:
                e = v - x0
                E[a] = e
                if e * e <= g2 * S:
                    if upd_prev is None or r != r_prev:
                        # Joseph form: B = (I - K H) P, P+ = B (I - K H)^T + r K K^T
                        p00, p01, p11 = pp
                        k0 = p00 / S
                        k1 = p01 / S
                        b00 = p00 - k0 * p00
                        b01 = p01 - k0 * p01
                        b10 = p01 - k1 * p00
                        b11 = p11 - k1 * p01
                        upd_prev = (
                            (
                                b00 - b00 * k0 + r * k0 * k0,
                                b01 - b00 * k1 + r * k0 * k1,
                                b11 - b10 * k1 + r * k1 * k1,
                            ),
                            (k0, k1),
                        )
                        r_prev = r
                    pu, kk = upd_prev
                    k0, k1 = kk
                    X[a] = (x0 + k0 * e, x1 + k1 * e)
                    PP[a] = pu
                    KK[a] = kk
                    tacc[a] = t
                    if cand[a]:
                        cand[a] = []
                    out[a] = v
                    acc[a] = True
                    continue
                new = self._reject(a, t, v, e)
                if new is not None:
                    X[a] = new[:2]
                    PP[a] = new[2:]
                    KK[a] = zero
                    tacc[a] = t
                    out[a] = v
                    acc[a] = True
                    continue
            else:
                E[a] = _NAN
            X[a] = xp
            PP[a] = pp
            KK[a] = zero
            out[a] = x0
        self._acc = acc
        return out

    def _step_ca(self, ys: list[float] | None) -> list[float]:
        (f01, f02, f11, f12, f22), (u00, u01, u02, u11, u12, u22) = self._fu
        t = self._t
        d = self._d
        X, PP, Xpr, Ppr, E, SS, KK = self._X, self._PP, self._Xpr, self._Ppr, self._E, self._SS, self._KK
        cand, tacc, zero = self._cand, self._tacc, self._zero_gain
        qa, ra, g2, ga, gs = self._q, self._r, self._g2, self._gap_after, self._gap_scale
        out = [0.0] * d
        acc = [False] * d
        pin_prev: tuple[float, ...] | None = None
        pp_prev: tuple[float, ...] = ()
        upd_prev: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        qs_prev = r_prev = -1.0
        for a in range(d):
            x0, x1, x2 = X[a]
            pin = PP[a]
            qs = qa[a] * gs if t - tacc[a] > ga else qa[a]
            if qs == qs_prev and (pin is pin_prev or pin == pin_prev):
                pp = pp_prev
            else:
                # P = F P F^T + q Q  (F upper triangular, F[0, 0] = 1)
                p00, p01, p02, p11, p12, p22 = pin
                a00 = p00 + f01 * p01 + f02 * p02
                a01 = p01 + f01 * p11 + f02 * p12
                a02 = p02 + f01 * p12 + f02 * p22
                a11 = f11 * p11 + f12 * p12
                a12 = f11 * p12 + f12 * p22
                a22 = f22 * p22
                pp = (
                    a00 + a01 * f01 + a02 * f02 + qs * u00,
                    a01 * f11 + a02 * f12 + qs * u01,
                    a02 * f22 + qs * u02,
                    a11 * f11 + a12 * f12 + qs * u11,
                    a12 * f22 + qs * u12,
                    a22 * f22 + qs * u22,
                )
                pin_prev, qs_prev, pp_prev, upd_prev = pin, qs, pp, None
            # x = F x
            x0 = x0 + f01 * x1 + f02 * x2
            x1 = f11 * x1 + f12 * x2
            x2 = f22 * x2
            xp = (x0, x1, x2)
            Xpr[a] = xp
            Ppr[a] = pp
            r = ra[a]
            S = pp[0] + r
            SS[a] = S
            if ys is not None and -_BIG <= (v := ys[a]) <= _BIG:
                e = v - x0
                E[a] = e
                if e * e <= g2 * S:
                    if upd_prev is None or r != r_prev:
                        # Joseph form: B = (I - K H) P, P+ = B (I - K H)^T + r K K^T
                        p00, p01, p02, p11, p12, p22 = pp
                        k0 = p00 / S
                        k1 = p01 / S
                        k2 = p02 / S
                        b00 = p00 - k0 * p00
                        b01 = p01 - k0 * p01
                        b02 = p02 - k0 * p02
                        b10 = p01 - k1 * p00
                        b11 = p11 - k1 * p01
                        b12 = p12 - k1 * p02
                        b20 = p02 - k2 * p00
                        b22 = p22 - k2 * p02
                        upd_prev = (
                            (
                                b00 - b00 * k0 + r * k0 * k0,
                                b01 - b00 * k1 + r * k0 * k1,
                                b02 - b00 * k2 + r * k0 * k2,
                                b11 - b10 * k1 + r * k1 * k1,
                                b12 - b10 * k2 + r * k1 * k2,
                                b22 - b20 * k2 + r * k2 * k2,
                            ),
                            (k0, k1, k2),
                        )
                        r_prev = r
                    pu, kk = upd_prev
                    k0, k1, k2 = kk
                    X[a] = (x0 + k0 * e, x1 + k1 * e, x2 + k2 * e)
                    PP[a] = pu
                    KK[a] = kk
                    tacc[a] = t
                    if cand[a]:
                        cand[a] = []
                    out[a] = v
                    acc[a] = True
                    continue
                new = self._reject(a, t, v, e)
                if new is not None:
                    X[a] = new[:3]
                    PP[a] = new[3:]
                    KK[a] = zero
                    tacc[a] = t
                    out[a] = v
                    acc[a] = True
                    continue
            else:
                E[a] = _NAN
            X[a] = xp
            PP[a] = pp
            KK[a] = zero
            out[a] = x0
        self._acc = acc
        return out

    # --- diagnostics (built on access) -------------------------------------------

    def _states(self, xs: list[tuple[float, ...]], ps: list[tuple[float, ...]]) -> tuple[np.ndarray, np.ndarray]:
        if not self._ready:
            raise not_ready(type(self).__name__)
        m = self._m
        x = np.array(xs, dtype=np.float64)
        P = np.array(ps, dtype=np.float64)[:, _SYM[m]]
        return x, P

    @property
    def x(self) -> np.ndarray:
        return self._states(self._X, self._PP)[0]

    @property
    def P(self) -> np.ndarray:
        return self._states(self._X, self._PP)[1]

    def _prior_velocity(self, field: int) -> tuple[float, float]:
        """``(x_prior[field, 1], P_prior[field, 1, 1])`` without building the arrays (a per-tick read)."""
        return self._Xpr[field][1], self._Ppr[field][int(_SYM[self._m][1, 1])]

    @property
    def x_prior(self) -> np.ndarray:
        return self._states(self._Xpr, self._Ppr)[0]

    @property
    def P_prior(self) -> np.ndarray:
        return self._states(self._Xpr, self._Ppr)[1]

    @property
    def y(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        return np.array(self._E, dtype=np.float64)

    @property
    def S(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        return np.array(self._SS, dtype=np.float64)

    @property
    def K(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        return np.array(self._KK, dtype=np.float64)

    @property
    def cov(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        var = [r if ok else pp[0] for r, ok, pp in zip(self._r, self._acc, self._Ppr, strict=True)]
        return np.diag(var)

    @property
    def accepted_fields(self) -> np.ndarray:
        if not self._ready:
            raise not_ready(type(self).__name__)
        return np.array(self._acc, dtype=bool)

    # --- compiled kernel: the same arithmetic, lane by lane (_kalman_kernel) ----------

    def _kernel_window(self) -> tuple[int, bool]:
        """``(n_confirm, gated)`` of the compiled kernel: no window and no jump recovery here."""
        return 0, False

    def _batch_key(self) -> tuple[object, ...] | None:
        if self._tau is not None and self._m == 3:
            return None  # the Singer model's transition needs expm: run step by step
        nc, gated = self._kernel_window()
        return ("kalman", self._m, nc, gated)

    def _lane_spec(self, field: int) -> tuple[float, ...]:
        from . import _kalman_kernel as kk

        nc, _ = self._kernel_window()
        m = self._m
        row = [0.0] * kk.lane_size(nc)
        row[kk.L_X : kk.L_X + m] = self._X[field]
        row[kk.L_P : kk.L_P + len(self._PP[field])] = self._PP[field]
        row[kk.L_Q] = self._q[field]
        row[kk.L_R] = self._r[field]
        row[kk.L_G2] = self._g2
        row[kk.L_GAP_AFTER] = self._gap_after
        row[kk.L_GAP_SCALE] = self._gap_scale
        row[kk.L_AGREE2] = getattr(self, "_agree2", 0.0)
        row[kk.L_REINIT] = getattr(self, "_reinit", 1.0)
        row[kk.L_TACC] = self._tacc[field]
        window = self._cand[field]
        row[kk.L_COUNT] = float(len(window))
        row[kk.L_TAU] = 0.0 if self._tau is None else self._tau
        for j, (tw, vw) in enumerate(window):
            row[kk.L_WINDOW + j] = tw
            row[kk.L_WINDOW + nc + j] = vw
        return tuple(row)

    @classmethod
    def _batch_run(
        cls, key: tuple[object, ...], specs: np.ndarray, values: np.ndarray, arrived: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        from . import _kalman_kernel as kk

        _, m, nc, gated = key
        lanes = np.ascontiguousarray(specs, dtype=np.float64)
        vals = np.ascontiguousarray(np.where(arrived, values, np.nan).T)
        out = np.empty_like(vals)
        if vals.shape[1]:
            tc = np.ascontiguousarray(t, dtype=np.float64)
            kk.kalman_lanes(int(m), int(nc), bool(gated), lanes, vals, tc, *kk.tick_steps(tc), out)
        return out.T


def packed_predict(m: int, fu: tuple[tuple[float, ...], tuple[float, ...]], st: list[float], qs: float) -> list[float]:
    """``_step_cv`` / ``_step_ca``'s prediction, term for term, of a packed state (``pack``)."""
    if m == 2:
        (f01, f11), (u00, u01, u11) = fu
        x0, x1, p00, p01, p11 = st
        a00 = p00 + f01 * p01
        a01 = p01 + f01 * p11
        return [
            x0 + f01 * x1,
            f11 * x1,
            a00 + a01 * f01 + qs * u00,
            a01 * f11 + qs * u01,
            f11 * f11 * p11 + qs * u11,
        ]
    (f01, f02, f11, f12, f22), (u00, u01, u02, u11, u12, u22) = fu
    x0, x1, x2, p00, p01, p02, p11, p12, p22 = st
    a00 = p00 + f01 * p01 + f02 * p02
    a01 = p01 + f01 * p11 + f02 * p12
    a02 = p02 + f01 * p12 + f02 * p22
    a11 = f11 * p11 + f12 * p12
    a12 = f11 * p12 + f12 * p22
    a22 = f22 * p22
    return [
        x0 + f01 * x1 + f02 * x2,
        f11 * x1 + f12 * x2,
        f22 * x2,
        a00 + a01 * f01 + a02 * f02 + qs * u00,
        a01 * f11 + a02 * f12 + qs * u01,
        a02 * f22 + qs * u02,
        a11 * f11 + a12 * f12 + qs * u11,
        a12 * f22 + qs * u12,
        a22 * f22 + qs * u22,
    ]


def packed_update(m: int, st: list[float], e: float, S: float, r: float) -> list[float]:
    """The Joseph-form update of ``_step_cv`` / ``_step_ca``, term for term, of a packed state."""
    if m == 2:
        x0, x1, p00, p01, p11 = st
        k0 = p00 / S
        k1 = p01 / S
        b00 = p00 - k0 * p00
        b01 = p01 - k0 * p01
        b10 = p01 - k1 * p00
        b11 = p11 - k1 * p01
        return [
            x0 + k0 * e,
            x1 + k1 * e,
            b00 - b00 * k0 + r * k0 * k0,
            b01 - b00 * k1 + r * k0 * k1,
            b11 - b10 * k1 + r * k1 * k1,
        ]
    x0, x1, x2, p00, p01, p02, p11, p12, p22 = st
    k0 = p00 / S
    k1 = p01 / S
    k2 = p02 / S
    b00 = p00 - k0 * p00
    b01 = p01 - k0 * p01
    b02 = p02 - k0 * p02
    b10 = p01 - k1 * p00
    b11 = p11 - k1 * p01
    b12 = p12 - k1 * p02
    b20 = p02 - k2 * p00
    b22 = p22 - k2 * p02
    return [
        x0 + k0 * e,
        x1 + k1 * e,
        x2 + k2 * e,
        b00 - b00 * k0 + r * k0 * k0,
        b01 - b00 * k1 + r * k0 * k1,
        b02 - b00 * k2 + r * k0 * k2,
        b11 - b10 * k1 + r * k1 * k1,
        b12 - b10 * k2 + r * k1 * k2,
        b22 - b20 * k2 + r * k2 * k2,
    ]
