"""The drift test: χ²(6) under "nothing moved" at the stated false-alarm rate, a knocked sensor
flagged within seconds, an undisturbed one not, and the calibration's promise propagated."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from handover.k4abt import NUM_JOINTS, Confidence
from handover.msgs import CalibrationUncertainty
from handover.perception.drift import (
    DRIFT_JOINTS,
    DriftMonitor,
    DriftParams,
    build_relative_uncertainty,
    effective_sample_factor,
    frame_feature,
    window_statistic,
)
from handover.spatial import Pose
from tests.perception.calibration.helpers import (
    ROBOT_T_BOTTOM,
    ROBOT_T_TOP,
    SKELETON_IN_BODY_M,
    TOP_T_BOTTOM,
    Motion,
)

J = np.array(DRIFT_JOINTS)
PERIOD_NS = 33_333_333


def _ar1(rng: np.random.Generator, n: int, shape: tuple[int, ...], a: float) -> np.ndarray:
    """n samples of a stationary AR(1) with unit variance and lag-1 correlation a."""
    out = np.empty((n, *shape))
    out[0] = rng.normal(size=shape)
    s = math.sqrt(1.0 - a * a)
    for k in range(1, n):
        out[k] = a * out[k - 1] + s * rng.normal(size=shape)
    return out


def _model_noise(
    rng: np.random.Generator, n: int, sigma_m: float, rho: float, tau_s: float
) -> np.ndarray:
    """(n, joints, 3) noise exactly as the test models it: per axis σ, a common part ρσ² shared
    by the joints of a frame, both parts correlated in time as e^{−Δt/τ}."""
    a = math.exp(-PERIOD_NS / 1e9 / tau_s)
    common = _ar1(rng, n, (1, 3), a) * math.sqrt(rho)
    own = _ar1(rng, n, (len(J), 3), a) * math.sqrt(1.0 - rho)
    return sigma_m * (common + own)


def test_effective_sample_factor_limits() -> None:
    t = np.arange(60, dtype=np.int64) * PERIOD_NS
    assert effective_sample_factor(t, 1e-6) == pytest.approx(1.0)  # white: n independent
    assert effective_sample_factor(t, 1e6) == pytest.approx(60.0, rel=1e-4)  # constant: 1
    k = effective_sample_factor(t, 0.5)
    assert 15.0 < k < 30.0  # 2 s of 30 Hz frames with τ = 0.5 s: worth a few frames


def test_window_statistic_is_chi2_6_at_the_stated_false_alarm_rate() -> None:
    """Independent 2 s windows of a still body with noise as modelled: T² is χ²(6), so the
    flag threshold is exceeded at the stated per-window rate α."""
    rng = np.random.default_rng(3)
    sigma, rho, tau = 0.007, 0.6, 0.5
    # α = 0.05 per window (a rate that shows in 600 windows; the default 0.1/h cannot)
    p = DriftParams(false_alarms_per_hour=0.05 * 3600.0 / 2.0)
    assert p.alpha == pytest.approx(0.05)
    pts = Pose(
        np.array([0.1, 0.3, 2.0]),
        Rotation.from_euler("y", 30, degrees=True).as_quat(scalar_first=True),
    ).apply(SKELETON_IN_BODY_M[J] @ np.diag([1.0, -1.0, -1.0]))
    stats = []
    for _ in range(600):
        noise = _model_noise(rng, 60, sigma, rho, tau)
        feats = []
        for k in range(60):
            f = frame_feature(k * PERIOD_NS, pts + noise[k], pts, sigma, rho)
            assert f is not None
            feats.append(f)
        stat, _, _ = window_statistic(feats, tau, 0.0, np.zeros((6, 6)))
        stats.append(stat)
    s = np.array(stats)
    # χ²(6): mean 6; exceedances binomial(600, 0.05) = 30 ± 5.3
    assert 5.0 < float(s.mean()) < 7.0
    assert 15 <= int((s > p.flag_threshold).sum()) <= 48
    assert p.flag_threshold == pytest.approx(chi2.isf(0.05, 6))


def _observe(
    motion: Motion,
    robot_T_camera: Pose,
    t_s: np.ndarray,
    rng: np.random.Generator,
    sigma_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    truth = motion.joints_in_robot_m(t_s)
    pos = robot_T_camera.inverse().apply(truth) + rng.normal(scale=sigma_m, size=truth.shape)
    conf = np.full(pos.shape[:2], int(Confidence.MEDIUM), dtype=np.uint8)
    return pos, conf


def _run(
    bump_at_s: float | None,
    seconds: float,
    seed: int,
    bump: Pose | None = None,
) -> tuple[DriftMonitor, list[tuple[float, bool]]]:
    """The top (reference) and bottom sensors watching one moving person; from ``bump_at_s``
    the bottom camera sits at ``robot_T_bottom · bump`` while the calibration stays."""
    rng = np.random.default_rng(seed)
    motion = Motion.random(rng)
    n = int(seconds * 30)
    t_s = 1.0 + np.arange(n) / 30.0
    top, ctop = _observe(motion, ROBOT_T_TOP, t_s, rng, 0.005)
    bottom_true = ROBOT_T_BOTTOM.compose(bump) if bump is not None else ROBOT_T_BOTTOM
    bot_still, cbot = _observe(motion, ROBOT_T_BOTTOM, t_s + 0.011, rng, 0.005)
    bot_moved = bottom_true.inverse().apply(ROBOT_T_BOTTOM.apply(bot_still))
    mon = DriftMonitor(("top", "bottom"), "top", DriftParams())
    promise = CalibrationUncertainty(
        relative_to="reference", rotation_sigma_rad=math.radians(0.5), translation_sigma_m=0.005
    )
    ref_promise = promise.model_copy(update={"relative_to": "robot"})
    cov = build_relative_uncertainty(ROBOT_T_TOP, ROBOT_T_BOTTOM, ref_promise, promise)
    mon.set_calibration("bottom", TOP_T_BOTTOM, cov, None, reset=True)
    log = []
    for k in range(n):
        t_ns = round(t_s[k] * 1e9)
        mon.add_frame("top", t_ns, _full(top[k]), _fullc(ctop[k]))
        moved = bump_at_s is not None and t_s[k] + 0.011 >= bump_at_s
        b = bot_moved[k] if moved else bot_still[k]
        mon.add_frame("bottom", t_ns + 11_000_000, _full(b), _fullc(cbot[k]))
        log.append((t_s[k], mon.states()[0].flagged))
    return mon, log


def _full(p: np.ndarray) -> np.ndarray:
    return np.asarray(p, dtype=np.float64).reshape(NUM_JOINTS, 3)


def _fullc(c: np.ndarray) -> np.ndarray:
    return np.asarray(c, dtype=np.uint8).reshape(NUM_JOINTS)


def _knock(translation_m: float, rotation_deg: float, seed: int) -> Pose:
    rng = np.random.default_rng(seed)
    u, v = rng.normal(size=3), rng.normal(size=3)
    rv = v / np.linalg.norm(v) * math.radians(rotation_deg)
    return Pose(
        u / np.linalg.norm(u) * translation_m, Rotation.from_rotvec(rv).as_quat(scalar_first=True)
    )


@pytest.mark.parametrize("seed", [1, 2])
def test_a_knocked_sensor_is_flagged_within_seconds(seed: int) -> None:
    mon, log = _run(10.0, 20.0, seed, _knock(0.05, 3.0, seed))
    before = [f for t, f in log if t < 10.0]
    assert not any(before)
    st = mon.states()[0]
    assert st.flagged and st.sensor_id == "bottom" and st.reference == "top"
    assert st.since_ns is not None
    delay_s = st.since_ns / 1e9 - 10.0
    assert 0.0 <= delay_s < 3.0  # a 2 s window: flagged once half of it sees the knock
    assert st.statistic > st.threshold
    # the rigid disagreement: 3° turn, and at the body (2-3 m away) 5 cm plus up to 3° × 3 m
    assert st.rotation_deg == pytest.approx(3.0, abs=0.5)
    assert 20.0 < st.translation_mm < 50.0 + math.radians(3.0) * 3000.0


def test_an_undisturbed_sensor_is_not_flagged() -> None:
    mon, log = _run(None, 60.0, 5)
    assert not any(f for _, f in log)
    st = mon.states()[0]
    assert st.n_frames >= 30 and st.statistic < st.threshold


def test_a_small_knock_within_the_calibrations_promise_is_not_flagged() -> None:
    """2 mm / 0.1° is well inside what a calibration good to 5 mm / 0.5° may be off by."""
    _, log = _run(10.0, 20.0, 7, _knock(0.002, 0.1, 7))
    assert not any(f for _, f in log)


def test_the_flag_clears_once_the_calibration_agrees_again() -> None:
    mon, _ = _run(5.0, 12.0, 4, _knock(0.05, 3.0, 4))
    assert mon.flagged() == ("bottom",)
    # the sensor back where its calibration says: the window restarts, and the flag clears
    mon.set_calibration("bottom", TOP_T_BOTTOM, np.zeros((6, 6)), None, reset=True)
    assert mon.flagged() == ("bottom",)  # a flag is not dropped by a new window alone
    rng = np.random.default_rng(0)
    motion = Motion.random(rng)
    for k in range(200):
        t = 20.0 + k / 30.0
        top, c = _observe(motion, ROBOT_T_TOP, np.array([t]), rng, 0.005)
        bot, _ = _observe(motion, ROBOT_T_BOTTOM, np.array([t]), rng, 0.005)
        mon.add_frame("top", round(t * 1e9), _full(top[0]), _fullc(c[0]))
        mon.add_frame("bottom", round(t * 1e9) + 1, _full(bot[0]), _fullc(c[0]))
    assert mon.flagged() == ()


def test_relative_uncertainty_matches_monte_carlo_of_the_calibration_errors() -> None:
    """Draw both calibrations' errors as promised, compute the rigid disagreement at the
    reference camera they cause, and compare its covariance with the closed form."""
    rng = np.random.default_rng(0)
    u_ref = CalibrationUncertainty(
        relative_to="robot", rotation_sigma_rad=0.01, translation_sigma_m=0.004
    )
    u_other = CalibrationUncertainty(
        relative_to="robot", rotation_sigma_rad=0.006, translation_sigma_m=0.008
    )
    cov = build_relative_uncertainty(ROBOT_T_TOP, ROBOT_T_BOTTOM, u_ref, u_other)
    samples = []
    for _ in range(4000):
        # an error about the camera's own origin, robot-frame axes: camera' = err ∘ camera
        def perturb(pose: Pose, u: CalibrationUncertainty) -> Pose:
            a = rng.normal(scale=u.rotation_sigma_rad, size=3)
            b = rng.normal(scale=u.translation_sigma_m, size=3)
            r = Rotation.from_rotvec(a).as_matrix() @ pose.rotation
            return Pose.from_rotation(pose.translation_m + b, r)

        ref_e, oth_e = perturb(ROBOT_T_TOP, u_ref), perturb(ROBOT_T_BOTTOM, u_other)
        # a point seen by the other sensor, mapped with the erroneous calibration into the
        # reference camera, against the truth: the rigid disagreement (reference − other)
        believed = ref_e.inverse().compose(oth_e)
        true = TOP_T_BOTTOM
        delta = true.compose(believed.inverse())  # maps believed → true, reference frame
        rv = Rotation.from_matrix(delta.rotation).as_rotvec()
        samples.append(np.concatenate([delta.translation_m, rv]))
    mc = np.cov(np.array(samples).T)
    # same covariance to Monte Carlo precision (~2.2 % per variance at 4000 draws)
    np.testing.assert_allclose(np.diag(cov), np.diag(mc), rtol=0.12)
    # composed through the reference: only the other's error counts
    u_comp = u_other.model_copy(update={"relative_to": "reference"})
    cov2 = build_relative_uncertainty(ROBOT_T_TOP, ROBOT_T_BOTTOM, u_ref, u_comp)
    assert np.trace(cov2) < np.trace(cov)


def test_params_name_the_valid_joints() -> None:
    with pytest.raises(ValueError, match=r"distinct K4ABT joint indices 0\.\.31"):
        DriftParams(joints=(0, 1, 40))
    with pytest.raises(ValueError, match="not among"):
        DriftMonitor(("a", "b"), "c", DriftParams())


@pytest.mark.parametrize("p", [0.5, 0.1, 1e-3, 2.8e-5, 1e-6, 1e-9])
def test_the_chi2_quantiles_are_scipy_stats_to_the_last_bit(p: float) -> None:
    from handover.perception import drift, refine

    assert drift._chi2_isf(p) == float(chi2.isf(p, 6))
    assert drift._chi2_ppf(p) == float(chi2.ppf(p, 6))
    halves = refine._HALVES_THRESHOLD
    assert halves == float(chi2.isf(1e-3, 6))
