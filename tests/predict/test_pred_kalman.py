"""The paper-style EKF: equals an independently written Kalman filter; numerics of the Joseph form."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm, solve_discrete_are

from telesurg.channel import ChannelConfig, Corruption, impair
from telesurg.errors import ConfigError
from telesurg.predict import KalmanPredictor, kinematic_transition, run_stream

# --- an independent reference: textbook matrix Kalman filter ------------------------------


def reference_FQ(model: str, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Bar-Shalom's continuous white-noise models, written out again (unit intensity)."""
    if model == "cv":
        return np.array([[1, dt], [0, 1]], float), np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    F = np.array([[1, dt, dt**2 / 2], [0, 1, dt], [0, 0, 1]], float)
    Q = np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]])
    return F, Q


class ReferenceKF:
    """One field: x = F x, P = F P F' + qQ; K = P H' / S; P = (I-KH) P (I-KH)' + K R K'."""

    def __init__(self, model: str, q: float, r: float, x0: np.ndarray, P0: np.ndarray) -> None:
        self.model, self.q, self.r = model, q, r
        self.x, self.P = x0.astype(float), P0.astype(float)
        self.H = np.zeros((1, x0.size))
        self.H[0, 0] = 1.0

    def predict(self, dt: float) -> None:
        F, Q = reference_FQ(self.model, dt)
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + self.q * Q
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()

    def update(self, z: float) -> None:
        H, R = self.H, np.array([[self.r]])
        self.S = float((H @ self.P @ H.T + R)[0, 0])
        self.K = (self.P @ H.T / self.S)[:, 0]
        self.innovation = z - float((H @ self.x)[0])
        self.x = self.x + self.K * self.innovation
        IKH = np.eye(self.x.size) - np.outer(self.K, H[0])
        self.P = IKH @ self.P @ IKH.T + np.outer(self.K, self.K) * self.r


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_equals_an_independent_kalman_filter(model: str) -> None:
    rng = np.random.default_rng(3)
    d, n = 3, 600
    q = np.array([50.0, 5e3, 2e5]) * (1.0 if model == "cv" else 1e3)
    r = np.array([1e-3, 1e-2, 1e-1])
    init_var = [0.5, 20.0] + ([300.0] if model == "ca" else [])
    m = len(init_var)
    kf = KalmanPredictor(model, q=q, r=r, init_var=init_var)
    y0 = rng.normal(size=d)
    kf.reset(y0, 0.0)
    refs = [ReferenceKF(model, q[f], r[f], np.r_[y0[f], np.zeros(m - 1)], np.diag(init_var)) for f in range(d)]
    t = 0.0
    for i in range(n):
        t += 1e-3 * rng.choice([1, 1, 1, 2, 5])  # skipped ticks: irregular dt
        kind = rng.choice(["sample", "none", "nan_field"], p=[0.7, 0.2, 0.1])
        y = None if kind == "none" else rng.normal(size=d) + np.sin(i / 50)
        if kind == "nan_field":
            y[rng.integers(d)] = np.nan  # type: ignore[index]
        out = kf.step(t, y)
        for f, ref in enumerate(refs):
            ref.predict(t - getattr(ref, "t", 0.0))
            ref.t = t  # type: ignore[attr-defined]
            np.testing.assert_allclose(kf.x_prior[f], ref.x_prior, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(kf.P_prior[f], ref.P_prior, rtol=1e-12, atol=1e-15)
            if y is not None and np.isfinite(y[f]):
                ref.update(y[f])
                assert out[f] == y[f]  # rendered as-is
                assert kf.y[f] == pytest.approx(ref.innovation, rel=1e-12, abs=1e-12)
                assert kf.S[f] == pytest.approx(ref.S, rel=1e-12)
                np.testing.assert_allclose(kf.K[f], ref.K, rtol=1e-12, atol=1e-15)
                assert kf.cov[f, f] == r[f]
            else:
                assert out[f] == pytest.approx(ref.x_prior[0], rel=1e-12, abs=1e-12)
                assert np.isnan(kf.y[f]) and not kf.K[f].any()
                assert kf.cov[f, f] == pytest.approx(ref.P_prior[0, 0], rel=1e-12)
            np.testing.assert_allclose(kf.x[f], ref.x, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(kf.P[f], ref.P, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(kf.cov, np.diag(np.diag(kf.cov)))  # fields independent


@pytest.mark.parametrize(("model", "q", "r"), [("cv", 1e3, 1e-2), ("cv", 1e7, 1e-6), ("ca", 1e6, 1e-2)])
def test_prior_covariance_converges_to_the_riccati_solution(model: str, q: float, r: float) -> None:
    """Closed-form check: the steady-state prior covariance solves the discrete algebraic Riccati equation."""
    dt = 1e-3
    F, Q = reference_FQ(model, dt)
    H = np.zeros((1, F.shape[0]))
    H[0, 0] = 1.0
    P_inf = solve_discrete_are(F.T, H.T, q * Q, np.array([[r]]))
    kf = KalmanPredictor(model, q=q, r=r)
    kf.reset(np.zeros(1), 0.0)
    for i in range(1, 20001):
        kf.step(i * dt, np.zeros(1))
    np.testing.assert_allclose(kf.P_prior[0], P_inf, rtol=1e-6)
    K_inf = P_inf[:, 0] / (P_inf[0, 0] + r)
    np.testing.assert_allclose(kf.K[0], K_inf, rtol=1e-6)


@pytest.mark.parametrize("model", ["cv", "ca"])
@pytest.mark.parametrize(("q", "r"), [(1e12, 1e-12), (1e-9, 1e6), (1.0, 1.0)])
def test_joseph_form_keeps_P_symmetric_positive_semidefinite(model: str, q: float, r: float) -> None:
    rng = np.random.default_rng(5)
    kf = KalmanPredictor(model, q=q, r=r)
    kf.reset(np.zeros(2), 0.0)
    t = 0.0
    for _ in range(2000):
        t += 1e-3 * rng.choice([1, 1, 3])
        kf.step(t, None if rng.random() < 0.2 else rng.normal(size=2))
        for P in (kf.P, kf.P_prior):
            np.testing.assert_array_equal(P, np.swapaxes(P, 1, 2))
            for Pf in P:
                eig = np.linalg.eigvalsh(Pf)
                assert eig.min() >= -1e-12 * max(eig.max(), 1e-300)


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_one_long_step_equals_many_short_ones(model: str) -> None:
    """F(2dt) = F(dt)^2 and Q accumulates: skipping ticks equals stepping through them with nothing."""
    a, b = KalmanPredictor(model, q=1e4, r=1e-3), KalmanPredictor(model, q=1e4, r=1e-3)
    rng = np.random.default_rng(8)
    a.reset(np.zeros(1), 0.0)
    b.reset(np.zeros(1), 0.0)
    for i in range(1, 200):
        y = np.array([np.sin(i / 20) + rng.normal(0, 0.03)])
        a.step(i * 1e-3, y)
        b.step(i * 1e-3, y)
    for k in range(1, 8):
        b.step((199 + k) * 1e-3, None)
    out_a = a.step(206e-3, None)
    out_b = b.step(206e-3, None)
    np.testing.assert_allclose(out_a, out_b, rtol=1e-9)
    np.testing.assert_allclose(a.P_prior, b.P_prior, rtol=1e-9)


def test_ca_beats_cv_in_gaps_on_a_quadratic_trajectory() -> None:
    n = 4000
    t = np.arange(n) * 1e-3
    truth = (3.0 * t + 20.0 * t**2)[:, None]
    rng = np.random.default_rng(9)
    arrived = np.ones(n, bool)
    for start in rng.choice(np.arange(100, n - 100), 15, replace=False):
        arrived[start : start + 40] = False  # 40 ms gaps
    imp = impair(truth, ChannelConfig(), rng)
    received = np.where(arrived[:, None], truth, np.nan)
    imp = dataclasses.replace(imp, received=received, arrived=arrived)
    errs = {}
    for model, q in (("cv", 1e2), ("ca", 1e2)):
        rec = run_stream(KalmanPredictor(model, q=q, r=1e-6), imp, t)
        errs[model] = np.sqrt(np.mean((rec - truth)[~arrived] ** 2))
    # CV extrapolates a ramp and misses the curvature, CA follows it
    assert errs["ca"] < 0.1 * errs["cv"]
    assert errs["ca"] < 1e-3


def test_paper_ekf_accepts_finite_corrupted_values() -> None:
    """It drops only non-finite values: a gross additive error is rendered and fed to the filter."""
    truth = np.zeros((3000, 2))
    cfg = ChannelConfig(corruption=Corruption(0.2, "noise"))
    imp = impair(truth, cfg, np.random.default_rng(1))
    rec = run_stream(KalmanPredictor("cv", q=1e3, r=1e-2), imp, np.arange(3000) * 1e-3)
    np.testing.assert_array_equal(rec, imp.received)
    # a plain gate drops the 10-50 unit errors (started from the handshake value: tick 0 is corrupted)
    assert imp.corrupted[0]
    gated = run_stream(KalmanPredictor("cv", q=1e3, r=1e-2, gate=5.0), imp, np.arange(3000) * 1e-3, y0=truth[0])
    assert np.max(np.abs(gated)) < 1.0


# --- the kinematic models ---------------------------------------------------------------------


@pytest.mark.parametrize("model", ["cv", "ca"])
@pytest.mark.parametrize("dt", [0.0, 1e-3, 0.05, 1.0])
def test_closed_form_and_van_loan_agree_for_long_correlation_times(model: str, dt: float) -> None:
    F0, Q0 = kinematic_transition(model, dt)
    Fr, Qr = reference_FQ(model, dt)
    np.testing.assert_array_equal(F0, Fr)
    np.testing.assert_allclose(Q0, Qr, rtol=1e-15)
    F1, Q1 = kinematic_transition(model, dt, tau_s=1e9)
    np.testing.assert_allclose(F1, F0, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(Q1, Q0, rtol=1e-6, atol=1e-20)


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_damped_model_matches_its_continuous_definition(model: str) -> None:
    tau, dt = 0.05, 0.02
    m = 2 if model == "cv" else 3
    A = np.diag(np.ones(m - 1), 1)
    A[-1, -1] = -1.0 / tau
    G = np.zeros(m)
    G[-1] = 1.0
    F, Q = kinematic_transition(model, dt, tau_s=tau)
    np.testing.assert_allclose(F, expm(A * dt), rtol=1e-12, atol=1e-15)
    integrand = lambda s: expm(A * s) @ np.outer(G, G) @ expm(A * s).T  # noqa: E731
    Q_num, _ = quad_vec(integrand, 0.0, dt, epsabs=1e-18, epsrel=1e-12)
    np.testing.assert_allclose(Q, Q_num, rtol=1e-8, atol=1e-16)
    # the damped velocity (cv) stops a long extrapolation: x + v tau at most
    if model == "cv":
        F_long, _ = kinematic_transition(model, 100.0, tau_s=tau)
        assert F_long[0, 1] == pytest.approx(tau) and F_long[1, 1] == pytest.approx(0.0, abs=1e-12)


def test_kinematic_transition_validates() -> None:
    with pytest.raises(ConfigError, match="model must be 'cv' or 'ca'"):
        kinematic_transition("cj", 1e-3)
    with pytest.raises(ConfigError, match="dt_s must be >= 0"):
        kinematic_transition("cv", -1e-3)
    with pytest.raises(ConfigError, match="tau_s must be > 0"):
        kinematic_transition("cv", 1e-3, tau_s=0.0)


@pytest.mark.parametrize("dt", [0.001, 0.3, 1.0, 100.0])
def test_damped_cv_matches_the_integrated_ornstein_uhlenbeck_closed_form(dt: float) -> None:
    """Long gaps (dt >> tau) use sub-steps and doubling; compare with the exact formulas."""
    tau = 0.05
    b = 1.0 / tau
    e1, e2 = np.exp(-b * dt), np.exp(-2 * b * dt)
    F_exact = np.array([[1.0, (1 - e1) / b], [0.0, e1]])
    Q_exact = np.array(
        [
            [(dt - 2 * (1 - e1) / b + (1 - e2) / (2 * b)) / b**2, ((1 - e1) / b - (1 - e2) / (2 * b)) / b],
            [((1 - e1) / b - (1 - e2) / (2 * b)) / b, (1 - e2) / (2 * b)],
        ]
    )
    F, Q = kinematic_transition("cv", dt, tau_s=tau)
    np.testing.assert_allclose(F, F_exact, rtol=1e-10, atol=1e-300)
    # the closed form itself cancels for small dt / tau: compare to its own precision there
    np.testing.assert_allclose(Q, Q_exact, rtol=1e-9 if dt > 0.01 else 1e-6)


@pytest.mark.parametrize("h", [1e-9, 1e-4, 0.3, 0.999, 1.0, 1.001, 3.0])  # larger h: the test above (exact)
def test_damped_cv_closed_form_matches_van_loan_on_both_sides_of_the_series_switch(h: float) -> None:
    """The cv damped model's closed form (a series below dt / tau = 1) against the matrix exponential.

    (Van Loan's augmented exponential without sub-steps is itself inaccurate for dt >> tau.)
    """
    tau = 0.05
    dt = h * tau
    A = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
    M = np.zeros((4, 4))
    M[:2, :2] = -A
    M[1, 3] = 1.0
    M[2:, 2:] = A.T
    E = expm(M * dt)
    F_ref = E[2:, 2:].T
    Q_ref = F_ref @ E[:2, 2:]
    F, Q = kinematic_transition("cv", dt, tau_s=tau)
    np.testing.assert_allclose(F, F_ref, rtol=1e-10, atol=1e-300)  # expm itself loses digits at large h
    np.testing.assert_allclose(Q, (Q_ref + Q_ref.T) / 2, rtol=1e-9 if h > 1e-6 else 1e-6, atol=1e-300)


@pytest.mark.parametrize("h", [1e-6, 1e-3, 0.3, 0.999, 1.0, 1.001, 3.0, 40.0])
def test_singer_closed_form_matches_its_continuous_definition_on_both_sides_of_the_series_switch(h: float) -> None:
    """The damped ca (Singer) model: F = expm(A dt), Q = integral of expm(A s) G G^T expm(A s)^T over [0, dt]."""
    tau = 0.05
    dt = h * tau
    A = np.diag(np.ones(2), 1)
    A[-1, -1] = -1.0 / tau
    G = np.zeros(3)
    G[-1] = 1.0
    F, Q = kinematic_transition("ca", dt, tau_s=tau)
    np.testing.assert_allclose(F, expm(A * dt), rtol=1e-12, atol=1e-300)
    integrand = lambda s: expm(A * s) @ np.outer(G, G) @ expm(A * s).T  # noqa: E731
    Q_num, _ = quad_vec(integrand, 0.0, dt, epsabs=0.0, epsrel=1e-13, limit=200)
    np.testing.assert_allclose(Q, Q_num, rtol=1e-9 if h > 1e-4 else 1e-7, atol=1e-300)
    np.testing.assert_array_equal(Q, Q.T)
