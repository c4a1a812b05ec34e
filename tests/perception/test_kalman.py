"""The confidence-aware Kalman filter for one hand."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from handover.k4abt import Confidence
from handover.perception.kalman import HandKalman, KalmanParams

MED, LOW, HIGH, NONE = (
    int(Confidence.MEDIUM),
    int(Confidence.LOW),
    int(Confidence.HIGH),
    int(Confidence.NONE),
)
DT = 1.0 / 30.0
TARGET = np.array([0.7, -0.15, 0.4])


def converged(params: KalmanParams | None = None, n: int = 60, seed: int = 0) -> HandKalman:
    """A filter after n noisy (σ 17 mm) measurements of a static hand at 30 Hz."""
    kf = HandKalman(params or KalmanParams())
    rng = np.random.default_rng(seed)
    for k in range(n):
        assert kf.update(k * DT, TARGET + rng.normal(0, 0.017, 3), 1.0, MED)
    return kf


def van_loan(tau: float, sigma_v: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis (position, velocity) F and Q of ṗ = v, v̇ = −v/τ + w, E[w w] = q δ, by Van Loan's
    matrix exponential: an independent computation of the exact discretisation."""
    q = 2.0 * sigma_v**2 / tau
    A = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
    M = np.zeros((4, 4))
    M[:2, :2] = -A
    M[:2, 2:] = np.array([[0.0, 0.0], [0.0, q]])
    M[2:, 2:] = A.T
    B = expm(M * dt)
    F = B[2:, 2:].T
    return F, F @ B[:2, 2:]


def axis_block(m: np.ndarray, axis: int = 0) -> np.ndarray:
    idx = [axis, axis + 3]
    return m[np.ix_(idx, idx)]


# -- convergence ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("sigma_v", "ratio"), [(1.0, 0.9), (0.1, 0.6)])
def test_static_target_converges_and_covariance_shrinks(sigma_v: float, ratio: float) -> None:
    kf = HandKalman(KalmanParams(velocity_sigma_m_s=sigma_v))
    rng = np.random.default_rng(1)
    traces, err_f, err_z = [], [], []
    for k in range(90):
        z = TARGET + rng.normal(0, 0.017, 3)
        kf.update(k * DT, z, 1.0, MED)
        traces.append(float(np.trace(kf.P[:3, :3])))
        err_f.append(np.linalg.norm(kf.x[:3] - TARGET))
        err_z.append(np.linalg.norm(z - TARGET))
    # the default σ_v = 1 m/s keeps the filter responsive (it averages only a few frames);
    # a small σ_v averages many: either way it beats the raw measurements once converged
    # (ratios over 20 seeds: 0.73-0.84 and 0.39-0.54)
    rms_f, rms_z = np.sqrt(np.mean(np.square(err_f[30:]))), np.sqrt(np.mean(np.square(err_z[30:])))
    assert rms_f < ratio * rms_z
    assert np.linalg.norm(kf.x[:3] - TARGET) < 0.03
    # first update sets P = σ² I (3 · 0.017²); it must end well below
    assert traces[0] == pytest.approx(3 * 0.017**2, rel=1e-9)
    assert traces[-1] < (0.8 if sigma_v == 1.0 else 0.3) * traces[0]
    assert traces[-1] == pytest.approx(traces[-2], rel=1e-3)  # converged to a steady state
    assert kf.accepted_total == 89 and kf.rejected_total == 0  # the first one initialises


def test_first_measurement_initialises_at_it() -> None:
    kf = HandKalman(KalmanParams())
    assert not kf.initialised
    assert kf.update(2.0, TARGET, 0.3, LOW)  # any non-zero weight may start the filter
    assert kf.initialised and kf.t_s == 2.0
    np.testing.assert_array_equal(kf.x, [*TARGET, 0, 0, 0])
    s = kf.measurement_sigma(0.3, LOW)
    np.testing.assert_allclose(np.diag(kf.P), [s**2] * 3 + [0.5**2] * 3)


def test_zero_weight_does_not_initialise() -> None:
    kf = HandKalman(KalmanParams())
    assert not kf.update(0.0, TARGET, 0.0, MED)
    assert not kf.initialised


# -- gating and re-initialisation -----------------------------------------------------------------


def test_gate_rejects_a_1m_outlier_and_counts_it() -> None:
    kf = converged()
    pred, cov = kf.predict_at(60 * DT)
    assert not kf.update(60 * DT, TARGET + np.array([1.0, 0, 0]), 1.0, MED)
    assert kf.rejected_total == 1 and kf.rejections == 1
    # predicted to the measurement's time but not corrected by it
    np.testing.assert_allclose(kf.x[:3], pred, atol=1e-12)
    np.testing.assert_allclose(kf.P[:3, :3], cov, atol=1e-15)
    # a consistent measurement is accepted and clears the run of rejections
    assert kf.update(61 * DT, TARGET, 1.0, MED)
    assert kf.rejections == 0


def test_run_of_rejections_then_trusted_measurement_reinitialises() -> None:
    p = KalmanParams(max_rejections=6)
    kf = converged(p)
    moved = TARGET + np.array([0.5, 0.0, 0.0])  # the filter was wrong, the hand is elsewhere
    for k in range(6):
        assert not kf.update((60 + k) * DT, moved, 1.0, MED)
    assert kf.rejections == 6
    t = 66 * DT
    assert kf.update(t, moved, 0.9, MED)
    np.testing.assert_array_equal(kf.x, [*moved, 0, 0, 0])
    assert kf.t_s == t and kf.rejections == 0


def test_fewer_rejections_than_the_limit_do_not_reinitialise() -> None:
    kf = converged(KalmanParams(max_rejections=6))
    moved = TARGET + np.array([0.5, 0.0, 0.0])
    for k in range(6):  # the 6th is rejected too: only 5 came before it
        assert not kf.update((60 + k) * DT, moved, 1.0, MED)
    assert np.linalg.norm(kf.x[:3] - moved) > 0.2  # not restarted on the outlier


def test_after_a_run_of_rejections_an_untrusted_measurement_does_not_reinitialise() -> None:
    kf = converged(KalmanParams(max_rejections=2))
    moved = TARGET + np.array([1.0, 0.0, 0.0])
    for k in range(2):
        assert not kf.update((60 + k) * DT, moved, 1.0, MED)
    # LOW (predicted by the tracker) or a weight ≤ 0.5 is not trusted: gated as usual
    assert not kf.update(62 * DT, moved, 1.0, LOW)
    assert not kf.update(63 * DT, moved, 0.5, MED)
    assert np.linalg.norm(kf.x[:3] - moved) > 0.5
    assert kf.rejections == 4
    assert kf.update(64 * DT, moved, 0.51, MED)  # trusted: restart there
    np.testing.assert_array_equal(kf.x[:3], moved)


# -- measurement noise from confidence ------------------------------------------------------------


@pytest.mark.parametrize(
    ("weight", "level", "sigma"),
    [
        (1.0, MED, 0.017),
        (1.0, HIGH, 0.017),
        (0.5, MED, 0.034),
        (1.0, LOW, 0.068),  # × low_confidence_factor 4
        (0.5, LOW, 0.136),
        (1.0, NONE, 0.068),  # NONE is no better than LOW
        (0.0, MED, 0.34),  # weight floor 0.05
        (0.01, HIGH, 0.34),
        (0.05, MED, 0.34),
    ],
)
def test_measurement_sigma_hand_computed(weight: float, level: int, sigma: float) -> None:
    assert HandKalman(KalmanParams()).measurement_sigma(weight, level) == pytest.approx(sigma)


def test_low_confidence_measurement_moves_the_estimate_less() -> None:
    a, b = converged(), converged()
    z = TARGET + np.array([0.03, 0.0, 0.0])
    a.update(60 * DT, z, 1.0, MED)
    b.update(60 * DT, z, 1.0, LOW)
    assert 0.0 < b.x[0] - TARGET[0] < a.x[0] - TARGET[0]


def test_weight_floor_is_configurable() -> None:
    kf = HandKalman(KalmanParams(weight_floor=0.2, meas_sigma_m=0.01))
    assert kf.measurement_sigma(0.0, MED) == pytest.approx(0.05)
    assert kf.measurement_sigma(0.5, MED) == pytest.approx(0.02)


# -- coasting -------------------------------------------------------------------------------------


def test_coasting_ok_within_max_coast_and_not_after() -> None:
    # a small process noise so that only the time limit decides
    p = KalmanParams(velocity_sigma_m_s=0.05, max_coast_s=0.3)
    kf = converged(p)
    t_last = kf.last_update_s
    assert kf.coasting_ok(t_last + 0.29)
    assert not kf.coasting_ok(t_last + 0.31)


def test_coasting_not_ok_once_the_predicted_sigma_exceeds_valid_sigma() -> None:
    # defaults (σ_v = 1 m/s, τ = 0.5 s): the process noise alone after 0.2 s is
    # q_pp = 4·0.0625·(0.8 − 3 + 4e^−0.4 − e^−0.8) ≈ 0.0080 m² → σ ≈ 9 cm > 4 cm
    kf = converged()
    t_last = kf.last_update_s
    assert kf.coasting_ok(t_last + 0.02)
    _, cov = kf.predict_at(t_last + 0.2)
    assert np.sqrt(np.max(np.linalg.eigvalsh(cov))) > 0.04
    assert not kf.coasting_ok(t_last + 0.2)  # within max_coast_s = 0.3 but too uncertain


def test_coasting_not_ok_before_initialisation() -> None:
    assert not HandKalman(KalmanParams()).coasting_ok(0.0)


# -- out-of-order measurements --------------------------------------------------------------------


def _moving_filter() -> HandKalman:
    kf = HandKalman(KalmanParams())
    kf.initialised = True
    kf.t_s = 1.0
    kf.last_update_s = 1.0
    kf.x = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])  # at the origin moving 1 m/s along x
    kf.P = np.diag([1e-4] * 3 + [1e-2] * 3)
    return kf


def test_old_measurement_within_max_lag_is_moved_forward_and_used() -> None:
    kf = _moving_filter()
    # where the hand was 50 ms ago on its current course: carried forward it is exactly at x
    assert kf.update(0.95, np.array([-0.05, 0.0, 0.0]), 1.0, MED)
    np.testing.assert_allclose(kf.x[:3], 0.0, atol=1e-12)  # zero innovation after the carry
    assert kf.t_s == 1.0  # the filter's time does not go back
    assert kf.accepted_total == 1
    assert kf.P[0, 0] < 1e-4  # it was used: the covariance shrank
    # without the carry the same measurement would have pulled x back
    kf2 = _moving_filter()
    kf2.update(1.0, np.array([-0.05, 0.0, 0.0]), 1.0, MED)
    assert kf2.x[0] < -0.01


def test_old_measurement_beyond_max_lag_is_dropped() -> None:
    kf = _moving_filter()
    x, P = kf.x.copy(), kf.P.copy()
    assert not kf.update(0.85, np.array([-0.15, 0.0, 0.0]), 1.0, MED)  # 150 ms > 100 ms
    np.testing.assert_array_equal(kf.x, x)
    np.testing.assert_array_equal(kf.P, P)
    assert kf.rejected_total == 0 and kf.rejections == 0  # dropped, not gated


# -- prediction and the motion model --------------------------------------------------------------


def test_predict_at_does_not_mutate_the_filter() -> None:
    kf = _moving_filter()
    x, P, t = kf.x.copy(), kf.P.copy(), kf.t_s
    pos, cov = kf.predict_at(1.5)
    np.testing.assert_array_equal(kf.x, x)
    np.testing.assert_array_equal(kf.P, P)
    assert kf.t_s == t
    # OU velocity: x(dt) = τ(1 − e^{−dt/τ}) v = 0.5 (1 − e^{−1}) ≈ 0.316060 m
    np.testing.assert_allclose(pos, [0.5 * (1 - np.exp(-1.0)), 0, 0], rtol=1e-12)
    np.testing.assert_allclose(cov, cov.T)
    assert cov[0, 0] > P[0, 0]
    # not in the future: the current state
    pos0, cov0 = kf.predict_at(0.9)
    np.testing.assert_array_equal(pos0, x[:3])
    np.testing.assert_array_equal(cov0, P[:3, :3])


@settings(max_examples=40, deadline=None)
@given(tau=st.floats(0.05, 5.0), sigma_v=st.floats(0.05, 3.0), ratio=st.floats(1e-3, 4.0))
def test_transition_matches_van_loan_and_is_symmetric_psd(
    tau: float, sigma_v: float, ratio: float
) -> None:
    # dt/τ ≤ 4: beyond it the reference's matrix exponential (e^{+dt/τ} blocks) loses digits
    dt = ratio * tau
    kf = HandKalman(KalmanParams(tau_v_s=tau, velocity_sigma_m_s=sigma_v))
    F, Q = kf._transition(dt)
    Fv, Qv = van_loan(tau, sigma_v, dt)
    for axis in range(3):
        np.testing.assert_allclose(axis_block(F, axis), Fv, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(axis_block(Q, axis), Qv, rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(Q, Q.T)
    assert np.min(np.linalg.eigvalsh(Q)) > -1e-12 * max(1.0, np.max(Q))
    # axes are independent
    assert Q[0, 1] == Q[0, 4] == F[0, 4] == 0.0


def test_transition_stationary_velocity_variance() -> None:
    # OU: Var(v) stays σ_v² once stationary: e²σ_v² + Q_vv = σ_v²
    kf = HandKalman(KalmanParams(tau_v_s=0.5, velocity_sigma_m_s=1.0))
    for dt in (0.01, 0.1, 1.0):
        F, Q = kf._transition(dt)
        e = np.exp(-dt / 0.5)
        assert F[3, 3] == pytest.approx(e)
        assert F[0, 3] == pytest.approx(0.5 * (1 - e))
        assert e * e * 1.0 + Q[3, 3] == pytest.approx(1.0, rel=1e-12)


def test_transition_white_acceleration_limit_for_long_tau() -> None:
    # τ ≫ dt with spectral density q fixed (σ_v² = q τ / 2): the constant-velocity model
    # Q = q [[dt³/3, dt²/2], [dt²/2, dt]], F = [[1, dt], [0, 1]], to first order in dt/τ.
    q, tau, dt = 1.0, 100.0, 0.1
    kf = HandKalman(KalmanParams(tau_v_s=tau, velocity_sigma_m_s=np.sqrt(q * tau / 2)))
    F, Q = kf._transition(dt)
    r = 2 * dt / tau  # relative size of the first-order correction
    assert F[0, 3] == pytest.approx(dt, rel=r)
    assert F[3, 3] == pytest.approx(1.0, rel=r)
    assert Q[0, 0] == pytest.approx(q * dt**3 / 3, rel=r)
    assert Q[0, 3] == pytest.approx(q * dt**2 / 2, rel=r)
    assert Q[3, 3] == pytest.approx(q * dt, rel=r)


def test_transition_zero_dt_is_identity_without_noise() -> None:
    F, Q = HandKalman(KalmanParams())._transition(0.0)
    np.testing.assert_allclose(F, np.eye(6), atol=1e-15)
    np.testing.assert_allclose(Q, 0.0, atol=1e-15)


def test_covariance_stays_symmetric_psd_over_many_updates() -> None:
    kf = HandKalman(KalmanParams())
    rng = np.random.default_rng(5)
    for k in range(300):
        w = float(rng.uniform(0.0, 1.0))
        kf.update(
            k * DT + rng.uniform(0, 0.005),
            TARGET + rng.normal(0, 0.02, 3),
            w,
            int(rng.integers(0, 4)),
        )
    np.testing.assert_allclose(kf.P, kf.P.T, atol=1e-15)
    assert np.min(np.linalg.eigvalsh(kf.P)) > 0
