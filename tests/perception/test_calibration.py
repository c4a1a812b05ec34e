"""Tests of the calibration core: Horn, robust fit, sensor-to-sensor, hand-eye, message, CSV."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from handover import codec
from handover.k4abt import NUM_JOINTS, Confidence, Joint
from handover.msgs import Calibration
from handover.perception.calibration import (
    BodyTrack,
    CalibrationFit,
    HandEyeCsvError,
    RigidTransform,
    build_calibration,
    build_joint_pairs,
    format_fit_report,
    read_hand_eye_csv,
    solve_hand_eye,
    solve_horn,
    solve_horn_robust,
    solve_sensor_to_sensor,
)

FloatArray = NDArray[np.float64]
MS = 1_000_000  # ns


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def errors(truth: RigidTransform, estimate: RigidTransform) -> tuple[float, float]:
    """(translation error m, rotation error deg) of estimate against truth."""
    delta = truth.inverse().compose(estimate)
    return float(np.linalg.norm(delta.translation_m)), math.degrees(delta.rotation_angle_rad)


def random_transform(rng: np.random.Generator, max_translation_m: float = 2.0) -> RigidTransform:
    rot = Rotation.random(random_state=int(rng.integers(2**31)))
    return RigidTransform.from_rotation(rot, rng.uniform(-max_translation_m, max_translation_m, 3))


unit_quaternions = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: float(np.linalg.norm(q)) > 0.1
)
translations = st.lists(st.floats(-5.0, 5.0, allow_nan=False), min_size=3, max_size=3)


@st.composite
def transforms(draw: st.DrawFn) -> RigidTransform:
    return RigidTransform.from_wxyz(draw(unit_quaternions), draw(translations))


# K4A camera axes in the robot frame (x forward, y left, z up): +x right = -y, +y down = -z,
# +z forward = +x. Columns are the camera axes.
ROBOT_R_CAMERA_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_pose(
    position_m: tuple[float, float, float], pitch_down_deg: float, yaw_deg: float = 0.0
) -> RigidTransform:
    """robot_T_camera of a camera at position_m looking forward, tilted down by pitch."""
    tilt = Rotation.from_euler("zy", [yaw_deg, pitch_down_deg], degrees=True)
    return RigidTransform(tilt.as_matrix() @ ROBOT_R_CAMERA_LEVEL, np.array(position_m))


ROBOT_T_TOP = camera_pose((0.05, 0.0, 1.9), pitch_down_deg=20.0)
ROBOT_T_BOTTOM = camera_pose((0.10, -0.15, 0.6), pitch_down_deg=-15.0, yaw_deg=6.0)
TOP_T_BOTTOM = ROBOT_T_TOP.inverse().compose(ROBOT_T_BOTTOM)


def _skeleton_in_body_m() -> FloatArray:
    """A rough standing human, body frame x forward, y left, z up, origin at the pelvis."""
    left = {
        Joint.CLAVICLE_LEFT: (0.0, 0.05, 0.55),
        Joint.SHOULDER_LEFT: (0.0, 0.18, 0.55),
        Joint.ELBOW_LEFT: (0.0, 0.20, 0.28),
        Joint.WRIST_LEFT: (0.0, 0.20, 0.05),
        Joint.HAND_LEFT: (0.0, 0.20, -0.03),
        Joint.HANDTIP_LEFT: (0.0, 0.20, -0.10),
        Joint.THUMB_LEFT: (0.04, 0.19, -0.04),
        Joint.HIP_LEFT: (0.0, 0.10, -0.05),
        Joint.KNEE_LEFT: (0.0, 0.10, -0.50),
        Joint.ANKLE_LEFT: (0.0, 0.10, -0.90),
        Joint.FOOT_LEFT: (0.12, 0.10, -0.95),
        Joint.EYE_LEFT: (0.08, 0.03, 0.76),
        Joint.EAR_LEFT: (0.0, 0.07, 0.74),
    }
    centre = {
        Joint.PELVIS: (0.0, 0.0, 0.0),
        Joint.SPINE_NAVEL: (0.0, 0.0, 0.2),
        Joint.SPINE_CHEST: (0.0, 0.0, 0.4),
        Joint.NECK: (0.0, 0.0, 0.6),
        Joint.HEAD: (0.0, 0.0, 0.75),
        Joint.NOSE: (0.1, 0.0, 0.72),
    }
    out = np.full((NUM_JOINTS, 3), np.nan)
    for j, p in centre.items():
        out[j] = p
    for j, (x, y, z) in left.items():
        out[j] = (x, y, z)
        out[Joint[j.name.replace("LEFT", "RIGHT")]] = (x, -y, z)
    assert np.isfinite(out).all()
    return out


SKELETON_IN_BODY_M = _skeleton_in_body_m()
ARM_JOINTS = [j for j in Joint if any(k in j.name for k in ("ELBOW", "WRIST", "HAND", "THUMB"))]


@dataclass(frozen=True)
class Motion:
    """Random smooth motion of a body in the robot frame: sums of sinusoids (0.15-1.2 Hz)."""

    freq_hz: FloatArray  # (33, 3, 3): per (root + 32 joints), axis, harmonic
    phase: FloatArray
    amp_m: FloatArray
    yaw_freq_hz: float
    yaw_phase: float

    @staticmethod
    def random(rng: np.random.Generator) -> Motion:
        shape = (NUM_JOINTS + 1, 3, 3)
        amp = np.full(shape, 0.04)
        amp[0] = [[0.25] * 3, [0.3] * 3, [0.04] * 3]  # root: walk around, bob a little
        for j in ARM_JOINTS:
            amp[1 + j] = 0.15  # arms move a lot: what makes the time offset observable
        return Motion(
            rng.uniform(0.15, 1.2, shape),
            rng.uniform(0, 2 * np.pi, shape),
            amp * rng.uniform(0.5, 1.0, shape),
            float(rng.uniform(0.1, 0.3)),
            float(rng.uniform(0, 2 * np.pi)),
        )

    def joints_in_robot_m(self, t_s: FloatArray) -> FloatArray:
        """(T, 32, 3) joint positions at times t_s (seconds, true time)."""
        waves = self.amp_m * np.sin(
            2 * np.pi * self.freq_hz * t_s[:, None, None, None] + self.phase
        )
        offsets = waves.sum(axis=-1)  # (T, 33, 3)
        root = np.array([2.2, 0.0, 1.0]) + offsets[:, 0]
        yaw = np.radians(35.0) * np.sin(2 * np.pi * self.yaw_freq_hz * t_s + self.yaw_phase)
        rot = Rotation.from_euler("z", yaw[:, None]).as_matrix()  # (T, 3, 3)
        local = SKELETON_IN_BODY_M[None] + offsets[:, 1:]
        out: FloatArray = root[:, None, :] + np.einsum("tij,tkj->tki", rot, local)
        return out


@dataclass(frozen=True)
class SensorModel:
    robot_T_camera: RigidTransform  # noqa: N815 (frame names: a_T_b)
    noise_m: float = 0.010
    p_low: float = 0.10  # occluded and predicted: biased by a few cm, confidence LOW
    p_none: float = 0.02  # not tracked: NaN, confidence NONE
    p_glitch: float = 0.02  # tracker glitch: off by 0.2-0.5 m with confidence MEDIUM
    p_drop: float = 0.0  # whole frame lost


def observe(
    motion: Motion,
    sensor: SensorModel,
    capture_true_s: FloatArray,
    stamp_ns: NDArray[np.int64],
    rng: np.random.Generator,
) -> BodyTrack:
    """What a sensor reports for captures at true times capture_true_s, stamped stamp_ns."""
    keep = rng.random(len(capture_true_s)) >= sensor.p_drop
    truth = motion.joints_in_robot_m(capture_true_s[keep])
    pos = sensor.robot_T_camera.inverse().apply(truth)
    pos = pos + rng.normal(scale=sensor.noise_m, size=pos.shape)
    conf = np.full(pos.shape[:2], int(Confidence.MEDIUM), dtype=np.uint8)
    u = rng.random(pos.shape[:2])
    low = u < sensor.p_low
    none = (u >= sensor.p_low) & (u < sensor.p_low + sensor.p_none)
    glitch = (u >= sensor.p_low + sensor.p_none) & (
        u < sensor.p_low + sensor.p_none + sensor.p_glitch
    )
    pos[low] += rng.normal(scale=0.05, size=(int(low.sum()), 3))
    conf[low] = Confidence.LOW
    pos[none] = np.nan
    conf[none] = Confidence.NONE
    directions = rng.normal(size=(int(glitch.sum()), 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    pos[glitch] += directions * rng.uniform(0.2, 0.5, size=(int(glitch.sum()), 1))
    return BodyTrack(stamp_ns[keep], pos, conf)


def frame_times_s(
    n: int,
    start_s: float,
    rng: np.random.Generator,
    period_s: float = 1 / 30,
    jitter_s: float = 0.0005,
) -> FloatArray:
    return start_s + period_s * np.arange(n) + rng.uniform(-jitter_s, jitter_s, n)


def two_sensor_session(
    seed: int,
    *,
    seconds: float = 20.0,
    offset_ns: int = 0,
    phase_s: float = 0.0,
    p_drop_b: float = 0.03,
    noise_m: float = 0.010,
) -> tuple[BodyTrack, BodyTrack]:
    """Top (A) and bottom (B) tracks of one random motion; B's clock is offset_ns behind A's.

    B captures at true time s and stamps it s - offset: adding offset_ns to B's stamps puts
    them on A's clock, which is what ``SensorCalibration.time_offset_ns`` means.
    """
    rng = np.random.default_rng(seed)
    motion = Motion.random(rng)
    n = int(seconds * 30)
    ta_s = frame_times_s(n, 1.0, rng)
    tb_s = frame_times_s(n, 1.0 + phase_s, rng)
    top = observe(
        motion, SensorModel(ROBOT_T_TOP, noise_m), ta_s, np.round(ta_s * 1e9).astype(np.int64), rng
    )
    bottom = observe(
        motion,
        SensorModel(ROBOT_T_BOTTOM, noise_m, p_drop=p_drop_b),
        tb_s,
        np.round(tb_s * 1e9).astype(np.int64) - offset_ns,
        rng,
    )
    return top, bottom


# --------------------------------------------------------------------------------------------
# RigidTransform
# --------------------------------------------------------------------------------------------


@given(transforms(), transforms())
def test_rigid_transform_algebra(t1: RigidTransform, t2: RigidTransform) -> None:
    points = np.array([[0.1, -0.2, 0.3], [1.0, 2.0, -3.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(t1.inverse().apply(t1.apply(points)), points, atol=1e-9)
    np.testing.assert_allclose(t1.compose(t2).apply(points), t1.apply(t2.apply(points)), atol=1e-9)
    np.testing.assert_allclose((t1 @ t2).as_matrix(), t1.as_matrix() @ t2.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(
        RigidTransform.from_matrix(t1.as_matrix()).as_matrix(), t1.as_matrix(), atol=0
    )
    q = t1.as_wxyz()
    assert q[0] >= 0.0 and abs(float(np.linalg.norm(q)) - 1.0) < 1e-12
    back = RigidTransform.from_wxyz(q, t1.translation_m)
    np.testing.assert_allclose(back.rotation, t1.rotation, atol=1e-9)


def test_rigid_transform_rejects_non_rotations_and_is_read_only() -> None:
    with pytest.raises(ValueError, match="proper rotation"):
        RigidTransform(np.diag([1.0, 1.0, -1.0]), np.zeros(3))  # a reflection
    with pytest.raises(ValueError, match="proper rotation"):
        RigidTransform(2.0 * np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        RigidTransform(np.eye(3), np.zeros(4))
    with pytest.raises(ValueError, match="last row"):
        RigidTransform.from_matrix(np.ones((4, 4)))
    source = np.eye(3)
    t = RigidTransform(source, np.zeros(3))
    source[0, 0] = 5.0  # the transform holds its own copy
    assert t.rotation[0, 0] == 1.0
    with pytest.raises(ValueError, match="read-only"):
        t.translation_m[0] = 1.0


# --------------------------------------------------------------------------------------------
# Horn
# --------------------------------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(transforms(), st.integers(0, 2**32 - 1), st.integers(3, 60))
def test_horn_recovers_a_known_transform_exactly_without_noise(
    truth: RigidTransform, seed: int, n: int
) -> None:
    rng = np.random.default_rng(seed)
    points_in_b = rng.uniform(-1.5, 1.5, (n, 3))
    estimate = solve_horn(truth.apply(points_in_b), points_in_b)
    dt, dr = errors(truth, estimate)
    assert dt < 1e-9 and dr < 1e-7


def test_horn_within_noise_and_agrees_with_scipy_align_vectors() -> None:
    rng = np.random.default_rng(7)
    truth = random_transform(rng)
    sigma = 0.01
    points_in_b = rng.uniform(-1.0, 1.0, (500, 3))
    points_in_a = truth.apply(points_in_b) + rng.normal(scale=sigma, size=(500, 3))
    weights = rng.uniform(0.5, 2.0, 500)
    for w in (None, weights):
        estimate = solve_horn(points_in_a, points_in_b, w)
        # Cross-check: scipy solves the same weighted problem on the centred sets (Kabsch).
        wn = np.ones(500) if w is None else w
        ca = np.average(points_in_a, axis=0, weights=wn)
        cb = np.average(points_in_b, axis=0, weights=wn)
        ref, _ = Rotation.align_vectors(points_in_a - ca, points_in_b - cb, weights=wn)
        assert math.degrees((ref.inv() * estimate.as_rotation()).magnitude()) < 1e-9
        np.testing.assert_allclose(estimate.translation_m, ca - ref.apply(cb), atol=1e-12)
    dt, dr = errors(truth, solve_horn(points_in_a, points_in_b))
    # Expected errors: σ/√N ≈ 0.45 mm in translation, σ/(spread·√N) ≈ 0.05° in rotation.
    assert dt < 0.002 and dr < 0.2, (dt, dr)
    assert dt > 1e-5  # the noise is really there: not an exact fit


def test_horn_ignores_zero_weight_points() -> None:
    rng = np.random.default_rng(3)
    truth = random_transform(rng)
    b = rng.uniform(-1, 1, (30, 3))
    a = truth.apply(b)
    a[:5] += 1.0  # garbage with zero weight
    w = np.ones(30)
    w[:5] = 0.0
    assert errors(truth, solve_horn(a, b, w))[0] < 1e-9
    assert errors(truth, solve_horn(a, b))[0] > 0.05


def test_horn_rejects_degenerate_input() -> None:
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="non-collinear"):
        solve_horn(line, line)
    with pytest.raises(ValueError, match="at least 3"):
        solve_horn(np.eye(3)[:2], np.eye(3)[:2])
    with pytest.raises(ValueError, match="same number"):
        solve_horn(np.eye(3), np.eye(3)[:2])
    with pytest.raises(ValueError, match="finite"):
        solve_horn(np.full((3, 3), np.nan), np.eye(3))
    with pytest.raises(ValueError, match="non-negative"):
        solve_horn(np.eye(3), np.eye(3), weights=[1.0, -1.0, 1.0])


def test_robust_fit_copes_with_ten_percent_gross_outliers() -> None:
    rng = np.random.default_rng(11)
    truth = random_transform(rng)
    n, sigma = 2000, 0.01
    b = rng.uniform(-1.0, 1.0, (n, 3))
    a = truth.apply(b) + rng.normal(scale=sigma, size=(n, 3))
    bad = rng.choice(n, n // 10, replace=False)
    directions = rng.normal(size=(len(bad), 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    a[bad] += directions * rng.uniform(0.2, 1.0, (len(bad), 1))

    plain = solve_horn(a, b)
    fit = solve_horn_robust(a, b)
    dt, dr = errors(truth, fit.transform)
    assert dt < 0.002 and dr < 0.2, (dt, dr)
    assert errors(truth, plain)[0] > 3 * dt  # without rejection the outliers do bias it
    assert fit.inlier_mask is not None
    assert not fit.inlier_mask[bad].any()  # every gross outlier rejected ...
    assert fit.n_rejected < len(bad) + 0.01 * n  # ... and few good points with them
    np.testing.assert_allclose(fit.rmse_xyz_m, sigma, rtol=0.06)
    assert fit.rmse_m == pytest.approx(float(np.linalg.norm(fit.rmse_xyz_m)))


# --------------------------------------------------------------------------------------------
# Sensor to sensor
# --------------------------------------------------------------------------------------------


def test_joint_pairs_interpolate_b_onto_a_and_skip_gaps_and_low_confidence() -> None:
    # A body translating at constant velocity: linear interpolation is exact.
    velocity = np.array([0.5, -0.2, 0.1])
    base = SKELETON_IN_BODY_M + np.array([0.0, 0.0, 2.0])

    def track(times_ns: NDArray[np.int64]) -> FloatArray:
        out: FloatArray = base[None] + (times_ns[:, None, None] / 1e9) * velocity
        return out

    ta = np.arange(10, dtype=np.int64) * 33 * MS
    tb = np.array([0, 30, 60, 90, 200, 230, 260, 290, 320], dtype=np.int64) * MS - 5 * MS
    conf_b = np.full((len(tb), NUM_JOINTS), 2, dtype=np.uint8)
    conf_b[1, Joint.HAND_LEFT] = Confidence.LOW
    a = BodyTrack(ta, track(ta), np.full((len(ta), NUM_JOINTS), 2, dtype=np.uint8))
    b = BodyTrack(tb, track(tb + 5 * MS), conf_b)  # B's clock is 5 ms behind

    pairs = build_joint_pairs(a, b, time_offset_ns=5 * MS)
    np.testing.assert_allclose(pairs.points_in_b_m, pairs.points_in_a_m, atol=1e-12)
    frames = sorted(set((pairs.times_ns // (33 * MS)).tolist()))
    # A at 99-198 ms falls in B's 90..200 ms gap (110 ms > 50 ms): no pairs there.
    assert frames == [0, 1, 2, 7, 8, 9]
    hand_left_frames = pairs.times_ns[pairs.joints == Joint.HAND_LEFT] // (33 * MS)
    assert 1 not in hand_left_frames  # A at 33 ms interpolates B's LOW sample at 30 ms
    # A at 0 ms coincides with B's 0 ms sample: the LOW one after it has zero weight.
    assert 0 in hand_left_frames and 2 in hand_left_frames
    # With the wrong offset, the interpolated B is off by velocity · 5 ms.
    wrong = build_joint_pairs(a, b, time_offset_ns=0)
    np.testing.assert_allclose(
        np.linalg.norm(wrong.points_in_b_m - wrong.points_in_a_m, axis=1),
        0.005 * float(np.linalg.norm(velocity)),
        rtol=1e-6,
    )
    # Allowing LOW brings the hand back.
    low = build_joint_pairs(a, b, time_offset_ns=5 * MS, min_confidence=Confidence.LOW)
    assert len(low) == len(pairs) + 1


def test_sensor_to_sensor_recovers_transform_and_reports_noise_rmse() -> None:
    sigma = 0.010
    top, bottom = two_sensor_session(seed=1, offset_ns=0, p_drop_b=0.0, noise_m=sigma)
    fit = solve_sensor_to_sensor(top, bottom)
    dt, dr = errors(TOP_T_BOTTOM, fit.transform)
    print(f"\nsensor-to-sensor, synchronised: {dt * 1000:.2f} mm, {dr:.3f} deg")
    print(format_fit_report(fit, "top_T_bottom"))
    assert dt < 0.002 and dr < 0.1, (dt, dr)
    # Same timestamps: each pair is two independent noisy samples, √2·σ per axis.
    np.testing.assert_allclose(fit.rmse_xyz_m, math.sqrt(2) * sigma, rtol=0.04)
    assert fit.rmse_m == pytest.approx(math.sqrt(6) * sigma, rel=0.04)
    # Glitches (2 % of MEDIUM joints per sensor, so ~4 % of pairs) are rejected, little else.
    n_total = fit.n_points + fit.n_rejected
    assert 0.03 < fit.n_rejected / n_total < 0.06
    assert fit.time_offset_ns == 0


@pytest.mark.parametrize("true_offset_ns", [40 * MS, -23_700_000])  # on and off the 10 ms grid
def test_sensor_to_sensor_estimates_a_clock_offset(true_offset_ns: int) -> None:
    sigma = 0.010
    # B's frames are 11 ms out of phase with A's, so pairs need real interpolation.
    top, bottom = two_sensor_session(seed=2, offset_ns=true_offset_ns, phase_s=0.011, noise_m=sigma)
    fit = solve_sensor_to_sensor(top, bottom, max_time_offset_ns=150 * MS)
    dt, dr = errors(TOP_T_BOTTOM, fit.transform)
    offset_err_ms = (fit.time_offset_ns - true_offset_ns) / MS
    print(
        f"\nsensor-to-sensor, {true_offset_ns / MS} ms offset: error {offset_err_ms:+.2f} ms, "
        f"{dt * 1000:.2f} mm, {dr:.3f} deg"
    )
    print(format_fit_report(fit, "top_T_bottom"))
    assert abs(offset_err_ms) < 3.0
    assert dt < 0.003 and dr < 0.15, (dt, dr)
    # Interpolated B has between ½σ² and σ² of variance: per-axis RMSE in (1.2σ, 1.42σ).
    assert ((fit.rmse_xyz_m > 1.15 * sigma) & (fit.rmse_xyz_m < 1.45 * sigma)).all()
    # Ignoring the offset pairs joints from different instants: a clearly worse fit.
    naive = solve_sensor_to_sensor(top, bottom)
    assert naive.rmse_m > 1.2 * fit.rmse_m


def test_sensor_to_sensor_explains_missing_overlap() -> None:
    top, bottom = two_sensor_session(seed=4, seconds=1.0)
    late = BodyTrack(bottom.times_ns + 10**10, bottom.positions_in_camera_m, bottom.confidence)
    with pytest.raises(ValueError, match="only 0 joint pairs"):
        solve_sensor_to_sensor(top, late)
    with pytest.raises(ValueError, match="no time offset"):
        solve_sensor_to_sensor(top, late, max_time_offset_ns=100 * MS)


def test_body_track_validates_its_input() -> None:
    pos = np.zeros((2, NUM_JOINTS, 3))
    conf = np.full((2, NUM_JOINTS), 2, dtype=np.uint8)
    with pytest.raises(ValueError, match="strictly increasing"):
        BodyTrack(np.array([5, 5]), pos, conf)
    with pytest.raises(ValueError, match=r"shape \(2, 32, 3\)"):
        BodyTrack(np.array([1, 2]), pos[:, :31], conf)
    bad = pos.copy()
    bad[1, 8] = np.nan
    with pytest.raises(ValueError, match="sample 1 joint 8"):
        BodyTrack(np.array([1, 2]), bad, conf)
    conf_none = conf.copy()
    conf_none[1, 8] = Confidence.NONE
    BodyTrack(np.array([1, 2]), bad, conf_none)  # NaN is fine for an untracked joint
    with pytest.raises(ValueError, match="0 \\(NONE\\) to 3"):
        BodyTrack(np.array([1, 2]), pos, conf + 3)


# --------------------------------------------------------------------------------------------
# Hand-eye
# --------------------------------------------------------------------------------------------


def hand_eye_points(
    seed: int, n: int = 20, noise_m: float = 0.005
) -> tuple[FloatArray, FloatArray]:
    """End-effector points in the robot frame (workspace box) and as the top sensor sees them."""
    rng = np.random.default_rng(seed)
    in_robot = rng.uniform([0.5, -0.45, 0.8], [0.95, 0.45, 1.5], (n, 3))
    in_sensor = ROBOT_T_TOP.inverse().apply(in_robot) + rng.normal(scale=noise_m, size=(n, 3))
    return in_sensor, in_robot


def test_hand_eye_recovers_the_transform_from_20_noisy_points() -> None:
    in_sensor, in_robot = hand_eye_points(seed=5)
    fit = solve_hand_eye(in_sensor, in_robot)
    dt, dr = errors(ROBOT_T_TOP, fit.transform)
    print(f"\nhand-eye, 20 points, 5 mm: {dt * 1000:.2f} mm, {dr:.3f} deg")
    print(format_fit_report(fit, "robot_T_top"))
    assert fit.method == "nelder_mead" and fit.n_points == 20 and fit.n_rejected == 0
    # Over 200 seeds: rotation error mean 0.37°, 99th percentile 0.82°. The camera origin is
    # ~1.2 m from the points, so rotation error dominates its translation error (mean 5.8 mm,
    # p99 14 mm); where it matters, on the workspace points, the error is 2.6 mm (p99 4.6 mm).
    workspace_err = fit.transform.apply(ROBOT_T_TOP.inverse().apply(in_robot)) - in_robot
    ws = float(np.sqrt(np.mean(np.sum(np.square(workspace_err), axis=1))))
    print(f"hand-eye mapping error on the workspace points: {ws * 1000:.2f} mm RMS")
    assert dr < 1.0 and dt < 0.02 and ws < 0.005, (dt, dr, ws)
    # 3N − 6 degrees of freedom left: RMSE ≈ σ·√(1 − 2/N); wide band for N = 20.
    assert ((fit.rmse_xyz_m > 0.0030) & (fit.rmse_xyz_m < 0.0070)).all()
    np.testing.assert_allclose(fit.residuals_m, in_robot - fit.transform.apply(in_sensor))


def test_hand_eye_nelder_mead_reaches_the_least_squares_optimum_from_far() -> None:
    in_sensor, in_robot = hand_eye_points(seed=6)
    horn = solve_horn(in_robot, in_sensor)  # the closed-form optimum of the same cost
    start = RigidTransform.from_rotvec(np.radians([4.0, -3.0, 5.0]), [0.05, -0.04, 0.03])
    fit = solve_hand_eye(in_sensor, in_robot, initial=start.compose(horn))
    dt, dr = errors(horn, fit.transform)
    assert dt < 1e-6 and dr < 1e-4, (dt, dr)


def test_hand_eye_rejects_too_few_or_collinear_points() -> None:
    with pytest.raises(ValueError, match="at least 3"):
        solve_hand_eye(np.eye(3)[:2], np.eye(3)[:2])
    line = np.outer(np.arange(20.0), [0.1, 0.0, 0.02])
    with pytest.raises(ValueError, match="non-collinear"):
        solve_hand_eye(line, line + 1.0)
    with pytest.raises(ValueError, match="as many sensor points"):
        solve_hand_eye(np.eye(3), np.ones((4, 3)))


# --------------------------------------------------------------------------------------------
# Hand-eye CSV
# --------------------------------------------------------------------------------------------

HEADER = "sensor_x,sensor_y,sensor_z,robot_x,robot_y,robot_z\n"


def test_hand_eye_csv_round_trip_from_text() -> None:
    in_sensor, in_robot = hand_eye_points(seed=8)
    rows = "".join(
        ",".join(repr(float(v)) for v in (*s, *r)) + "\n"
        for s, r in zip(in_sensor, in_robot, strict=True)
    )
    samples = read_hand_eye_csv("# recorded by hand\n" + HEADER + rows + "\n")
    np.testing.assert_array_equal(samples.points_in_sensor_m, in_sensor)
    np.testing.assert_array_equal(samples.points_in_robot_m, in_robot)
    assert len(samples) == 20


@pytest.mark.parametrize(
    ("text", "line", "match"),
    [
        ("x,y,z,a,b,c\n1,2,3,4,5,6\n", 1, "expected the header"),
        (HEADER + "1,2,3,4,5,6\n1,2,3,4,5\n", 3, "expected 6 values"),
        (HEADER + "1,2,3,4,5,6\n\n1,2,abc,4,5,6\n", 4, "sensor_z: expected a number"),
        (HEADER + "1,2,3,4,5,nan\n", 2, "robot_z: expected a finite number"),
        ("", 0, "empty hand-eye CSV"),
        (HEADER, 0, "no data rows"),
    ],
)
def test_hand_eye_csv_errors_name_the_line(text: str, line: int, match: str) -> None:
    with pytest.raises(HandEyeCsvError, match=match) as info:
        read_hand_eye_csv(text)
    assert info.value.line == line
    if line:
        assert str(info.value).startswith(f"line {line}: ")


# --------------------------------------------------------------------------------------------
# The calibration message
# --------------------------------------------------------------------------------------------


def test_build_calibration_composes_eq_2_and_validates() -> None:
    in_sensor, in_robot = hand_eye_points(seed=9)
    robot_T_top = solve_hand_eye(in_sensor, in_robot)
    top, bottom = two_sensor_session(seed=10, seconds=5.0, offset_ns=7 * MS)
    top_T_bottom = solve_sensor_to_sensor(top, bottom, time_offset_ns=7 * MS)

    calib = build_calibration(
        "top",
        robot_T_top,
        {"bottom": (top_T_bottom, 7 * MS)},
        calibration_id="lab-2024-01",
        created_ns=123,
    )
    again = Calibration.model_validate(calib.model_dump())  # a valid message ...
    wire = codec.encode(calib)
    assert codec.encode(codec.decode(Calibration, wire)) == wire == codec.encode(again)

    ref, other = calib.for_sensor("top"), calib.for_sensor("bottom")
    assert (ref.method, other.method) == ("nelder_mead", "composed")
    assert (ref.time_offset_ns, other.time_offset_ns) == (0, 7 * MS)
    assert (ref.n_points, other.n_points) == (20, top_T_bottom.n_points)
    assert other.rmse_xyz_m is not None
    np.testing.assert_allclose(np.asarray(other.rmse_xyz_m), top_T_bottom.rmse_xyz_m)
    assert ref.rmse_m == pytest.approx(robot_T_top.rmse_m)

    # A point seen by the bottom sensor reaches the same robot point via both paths of eq. 2.
    robot_T_bottom = RigidTransform.from_wxyz(
        other.orientation_in_robot_wxyz, other.position_in_robot_m
    )
    p_in_bottom = np.array([[0.3, -0.2, 2.1], [-0.5, 0.4, 1.2]])
    via_top = robot_T_top.transform.apply(top_T_bottom.transform.apply(p_in_bottom))
    np.testing.assert_allclose(robot_T_bottom.apply(p_in_bottom), via_top, atol=1e-9)
    # And it lands near the true robot point (both calibrations are a few mm off at most).
    assert np.abs(via_top - ROBOT_T_BOTTOM.apply(p_in_bottom)).max() < 0.02


def test_build_calibration_methods_and_errors() -> None:
    horn_fit = solve_horn_robust(*reversed(hand_eye_points(seed=12, noise_m=0.0)))
    calib = build_calibration("top", horn_fit, {"bottom": (TOP_T_BOTTOM, 0)}, "c1", 0)
    assert calib.for_sensor("top").method == "horn"
    assert calib.for_sensor("bottom").rmse_m is None
    manual = build_calibration("top", ROBOT_T_TOP, {}, "c2", 0)
    assert manual.for_sensor("top").method == "manual"
    with pytest.raises(ValueError, match="must not appear in others"):
        build_calibration("top", ROBOT_T_TOP, {"top": (TOP_T_BOTTOM, 0)}, "c3", 0)
    with pytest.raises(ValueError, match="sensor_id"):
        build_calibration("Top Sensor", ROBOT_T_TOP, {}, "c4", 0)


def test_format_fit_report_prints_paper_style_rmse() -> None:
    rmse = np.array([0.0105, 0.0095, 0.0152])
    fit = CalibrationFit(TOP_T_BOTTOM, rmse, 0.0241, 0, 0, np.zeros((0, 3)), time_offset_ns=40 * MS)
    report = format_fit_report(fit, "top_T_bottom")
    assert "RMSE (x, y, z) = (0.0105, 0.0095, 0.0152) m, Euclidean 0.0241 m" in report
    assert "time offset +40.0 ms" in report and report.startswith("top_T_bottom (horn)")
