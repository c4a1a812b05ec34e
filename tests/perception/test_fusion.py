"""The fusion front end and its methods, on hand-built frames with hand-computed answers.

Timing is chosen to be exact in binary: frames every 1/32 s, positions on a 1/64 m grid, so
eq. 3 jerks (δ/h³ for a one-frame spike δ at the newest sample) and the resulting weights are
exact numbers. With α = 2048 m/s³ a spike of 1/64 m gives jerk 512 → w = 0.75, 1/32 m gives
jerk 1024 → w = 0.5; a linear track gives w = 1.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handover.k4abt import NUM_JOINTS, Joint
from handover.msgs import Body, BodyFrame, Calibration, FusedHands, SensorCalibration
from handover.perception.confidence import ConfidenceParams
from handover.perception.fusion import FusionEngine, FusionParams, build_fusion_engine

H_NS = 31_250_000  # 1/32 s
T0 = 1_000_000_000  # host clock origin of the tests (1 s): t_s = 1 + k/32 exactly
LAT = 5_000_000  # 5 ms receive latency
STEP = 1.0 / 64.0  # m per frame: 0.5 m/s along x
IDENT = (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))


def calibration(
    ids: tuple[str, ...],
    poses: dict[str, tuple] | None = None,
    offsets: dict[str, int] | None = None,
) -> Calibration:
    poses = poses or {}
    offsets = offsets or {}
    return Calibration(
        calibration_id="test",
        created_ns=0,
        reference_sensor=ids[0],
        sensors=tuple(
            SensorCalibration(
                sensor_id=s,
                position_in_robot_m=poses.get(s, IDENT)[0],
                orientation_in_robot_wxyz=poses.get(s, IDENT)[1],
                time_offset_ns=offsets.get(s, 0),
            )
            for s in ids
        ),
    )


def hand_joints(P: np.ndarray, side: str, hand: np.ndarray, palm: str) -> None:
    """Hand joints around ``hand`` with the palm.compute_palm_normal convention: fingers along
    −x (towards the robot); left hand: thumb +y for palms down, −y for up; right: mirrored."""
    j = {
        "left": (Joint.HAND_LEFT, Joint.WRIST_LEFT, Joint.THUMB_LEFT, Joint.HANDTIP_LEFT),
        "right": (Joint.HAND_RIGHT, Joint.WRIST_RIGHT, Joint.THUMB_RIGHT, Joint.HANDTIP_RIGHT),
    }
    h, w, th, tip = j[side]
    sign = 1.0 if (side == "left") == (palm == "down") else -1.0
    P[h] = hand
    P[w] = hand + np.array([0.04, 0.0, 0.0])
    P[tip] = hand - [0.06, 0.0, 0.0]
    P[th] = hand + np.array([0.0, 0.04 * sign, 0.0])


def frame(
    sensor_id: str,
    seq: int,
    t_ns: int,
    left,
    right=None,
    palm: str = "down",
    level: int = 2,
    body: bool = True,
) -> BodyFrame:
    left = np.asarray(left, dtype=np.float64)
    if right is None:
        right = left + np.array([0.0, 0.3, 0.0])
    right = np.asarray(right, dtype=np.float64)
    P = np.tile([2.0, 0.0, 0.0], (NUM_JOINTS, 1))
    hand_joints(P, "left", left, palm)
    hand_joints(P, "right", right, palm)
    q = np.zeros((NUM_JOINTS, 4))
    q[:, 0] = 1.0
    b = (
        Body(
            body_id=1,
            position_in_camera_m=P.astype(np.float32),
            orientation_in_camera_wxyz=q.astype(np.float32),
            confidence=np.full(NUM_JOINTS, level, dtype=np.uint8),
        )
        if body
        else None
    )
    return BodyFrame(
        sensor_id=sensor_id,
        seq=seq,
        sensor_time_ns=t_ns,
        host_time_ns=t_ns,
        bodies_in_view=int(body),
        body=b,
    )


def engine(
    method: str, ids: tuple[str, ...] = ("top", "bottom"), alpha: float = 2048.0, **kw
) -> FusionEngine:
    params = FusionParams(method=method, confidence=ConfidenceParams(alpha_m_s3=alpha), **kw)
    return FusionEngine(ids, calibration(ids), params)


def track(k: int, x0: float = 1.0, spike: float = 0.0) -> list[float]:
    return [x0 + k * STEP + spike, 0.25, 0.5]


def two_sensor_run(eng: FusionEngine, n: int = 4) -> list[FusedHands | None]:
    """top: linear track from x=1 at T0 + kH; bottom: from x=1.125 at T0 + kH + H/2 with a 1/64 m
    spike on its 4th frame (k = 3). After bottom's 4th frame: top w = 1 at x = 1 + 3/64 =
    1.046875, bottom w = 0.75 at x = 1.125 + 4/64 = 1.1875."""
    outs = []
    for k in range(n):
        t = T0 + k * H_NS
        outs.append(eng.on_frame(frame("top", k, t, track(k)), t + LAT))
        tb = t + H_NS // 2
        outs.append(
            eng.on_frame(frame("bottom", k, tb, track(k, 1.125, STEP if k == 3 else 0.0)), tb + LAT)
        )
    return outs


# -- methods --------------------------------------------------------------------------------------


def test_weighted_is_eq4_hand_computed() -> None:
    eng = engine("weighted")
    out = two_sensor_run(eng)[-1]
    assert out is not None
    np.testing.assert_allclose(out.left.weights, [1.0, 0.75], atol=1e-9)
    # (1 · 1.046875 + 0.75 · 1.1875) / 1.75 = 1.9375 / 1.75
    np.testing.assert_allclose(out.left.position_in_robot_m, [1.9375 / 1.75, 0.25, 0.5], atol=1e-9)
    np.testing.assert_allclose(out.right.position_in_robot_m, [1.9375 / 1.75, 0.55, 0.5], atol=1e-6)
    assert out.left.valid and out.method == "weighted"
    assert out.left.covariance_m2 is None


def test_weighted_with_one_sensor_occluded_is_the_other_alone() -> None:
    # eq. 4 alone: with fusion.align the remaining sensor would keep the offset it learned
    # from the other (the sensors here disagree by 12.5 cm; test_align covers that)
    eng = engine("weighted", align={"enabled": False})
    two_sensor_run(eng)
    t = T0 + 4 * H_NS
    eng.on_frame(frame("top", 4, t, track(4)), t + LAT)
    out = eng.on_frame(
        frame("bottom", 4, t + H_NS // 2, [0, 0, 0], body=False), t + H_NS // 2 + LAT
    )
    assert out is not None
    np.testing.assert_array_equal(out.left.weights, [1.0, 0.0])
    assert out.left.occluded.tolist() == [False, True]
    np.testing.assert_allclose(out.left.position_in_robot_m, track(4), atol=1e-9)


def test_weighted_holds_last_estimate_when_all_weights_are_zero() -> None:
    eng = engine("weighted")
    two_sensor_run(eng)
    t = T0 + 4 * H_NS
    last = eng.on_frame(frame("top", 4, t, [0, 0, 0], body=False), t + LAT)
    assert last is not None  # bottom (w = 0.75) alone now
    np.testing.assert_allclose(last.left.position_in_robot_m, [1.1875, 0.25, 0.5], atol=1e-9)
    out = eng.on_frame(frame("bottom", 4, t + 1, [0, 0, 0], body=False), t + 1 + LAT)
    assert out is not None
    np.testing.assert_array_equal(out.left.weights, [0.0, 0.0])
    assert not out.left.valid
    np.testing.assert_allclose(out.left.position_in_robot_m, last.left.position_in_robot_m)


def test_average_is_plain_mean_and_keeps_a_silent_sensors_last_value() -> None:
    eng = engine("average", align={"enabled": False})  # the plain mean (see the test above)
    out = two_sensor_run(eng)[-1]
    assert out is not None
    np.testing.assert_allclose(out.left.position_in_robot_m[0], (1.046875 + 1.1875) / 2, atol=1e-9)
    t = T0 + 4 * H_NS
    eng.on_frame(frame("top", 4, t, track(4)), t + LAT)
    out = eng.on_frame(
        frame("bottom", 4, t + H_NS // 2, [0, 0, 0], body=False), t + H_NS // 2 + LAT
    )
    assert out is not None
    # bottom reported nothing: its last position (1.1875) is still averaged in
    np.testing.assert_allclose(out.left.position_in_robot_m[0], (1.0625 + 1.1875) / 2, atol=1e-9)
    assert out.left.valid  # top's weight is 1


@pytest.mark.parametrize(("method", "x", "w"), [("top", 1.046875, 1.0), ("bottom", 1.1875, 0.75)])
def test_single_sensor_method_uses_that_sensor_only(method: str, x: float, w: float) -> None:
    eng = engine(method)
    out = two_sensor_run(eng)[-1]
    assert out is not None
    np.testing.assert_allclose(out.left.position_in_robot_m, [x, 0.25, 0.5], atol=1e-9)
    assert out.left.valid == (w > 0.5)
    assert out.method == method


def test_single_sensor_holds_last_position_and_turns_invalid_when_it_loses_the_hand() -> None:
    eng = engine("bottom")
    two_sensor_run(eng)
    t = T0 + 4 * H_NS
    eng.on_frame(frame("top", 4, t, track(4)), t + LAT)
    out = eng.on_frame(
        frame("bottom", 4, t + H_NS // 2, [0, 0, 0], body=False), t + H_NS // 2 + LAT
    )
    assert out is not None
    np.testing.assert_allclose(out.left.position_in_robot_m, [1.1875, 0.25, 0.5], atol=1e-9)
    assert not out.left.valid


def test_kalman_method_converges_on_a_static_hand_and_reports_a_covariance() -> None:
    eng = engine("kalman", ids=("top",), alpha=3000.0)
    rng = np.random.default_rng(0)
    target = np.array([0.7, -0.15, 0.4])
    out = None
    for k in range(60):
        t = T0 + k * H_NS
        out = eng.on_frame(frame("top", k, t, target + rng.normal(0, 0.002, 3)), t + LAT)
    assert out is not None and out.left.covariance_m2 is not None
    cov = np.asarray(out.left.covariance_m2)
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    assert np.sqrt(np.max(np.linalg.eigvalsh(cov))) < 0.017  # better than one measurement
    assert np.linalg.norm(out.left.position_in_robot_m - target) < 0.01
    assert out.left.valid


# -- validity -------------------------------------------------------------------------------------


@pytest.mark.parametrize(("alpha", "valid"), [(1024.0, False), (1100.0, True)])
def test_validity_needs_best_weight_strictly_above_half(alpha: float, valid: bool) -> None:
    # one sensor, spike 1/64 m on the 4th frame: jerk 512 → w = 1 − 512/α (0.5 for α = 1024)
    eng = engine("weighted", ids=("top",), alpha=alpha)
    out = None
    for k in range(4):
        t = T0 + k * H_NS
        out = eng.on_frame(frame("top", k, t, track(k, spike=STEP if k == 3 else 0.0)), t + LAT)
    assert out is not None
    assert out.left.weights[0] == pytest.approx(1 - 512 / alpha, abs=1e-12)
    assert out.left.valid is valid


def test_nothing_valid_before_four_frames() -> None:
    eng = engine("weighted", ids=("top",))
    for k in range(3):
        t = T0 + k * H_NS
        out = eng.on_frame(frame("top", k, t, track(k)), t + LAT)
        assert out is not None and not out.left.valid and not out.right.valid
        assert out.left.weights[0] == 0.0 and not out.left.occluded[0]


# -- calibration mapping (eq. 1-2) ----------------------------------------------------------------


def test_camera_to_robot_mapping_hand_computed_rotation_and_translation() -> None:
    # 90° about z: camera x → robot y, camera y → robot −x; then + t.
    q = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    t_cal = np.array([0.5, -0.25, 1.0])
    cal = calibration(("top",), poses={"top": (t_cal, q)}, offsets={"top": 2_000_000})
    eng = FusionEngine(("top",), cal, FusionParams(method="top"))
    out = None
    for k in range(4):
        t = T0 + k * H_NS
        out = eng.on_frame(frame("top", k, t, [1.0 + k * STEP, 2.0, 3.0]), t + LAT)
    assert out is not None
    # camera (1 + 3/64, 2, 3) → R·c = (−2, 1.046875, 3) → + t = (−1.5, 0.796875, 4)
    np.testing.assert_allclose(out.left.position_in_robot_m, [-1.5, 0.796875, 4.0], atol=1e-9)
    assert out.stamp_ns == T0 + 3 * H_NS + 2_000_000  # time offset applied


def test_camera_to_robot_mapping_general_rotation() -> None:
    rot = Rotation.from_euler("xyz", [20.0, -35.0, 110.0], degrees=True)
    x, y, z, w = rot.as_quat()
    t_cal = np.array([0.1, 0.2, 0.9])
    cal = calibration(("top",), poses={"top": (t_cal, np.array([w, x, y, z]))})
    eng = FusionEngine(("top",), cal, FusionParams(method="top"))
    cams = [np.array([0.3 + k * STEP, -0.2, 1.4]) for k in range(4)]
    out = None
    for k, c in enumerate(cams):
        t = T0 + k * H_NS
        out = eng.on_frame(frame("top", k, t, c), t + LAT)
    assert out is not None
    expected = rot.as_matrix() @ cams[-1].astype(np.float32).astype(np.float64) + t_cal
    np.testing.assert_allclose(out.left.position_in_robot_m, expected, atol=1e-9)


# -- staleness ------------------------------------------------------------------------------------


def _bottom_then_top(eng: FusionEngine, gap_ns: int) -> FusedHands:
    for k in range(4):
        t = T0 + k * H_NS
        eng.on_frame(frame("top", k, t, track(k)), t + LAT)
        eng.on_frame(frame("bottom", k, t + 1000, track(k, 1.125)), t + 1000 + LAT)
    # bottom goes silent; top's next frame is gap_ns after bottom's last one
    t = T0 + 3 * H_NS + 1000 + gap_ns
    out = eng.on_frame(frame("top", 4, t, track(4)), t + LAT)
    assert out is not None
    return out


@pytest.mark.parametrize(
    ("gap_ns", "stale"),
    [(93_750_000, False), (100_000_000, False), (100_000_001, True), (125_000_000, True)],
)
def test_staleness_by_source_time_against_the_newest_frame(gap_ns: int, stale: bool) -> None:
    out = _bottom_then_top(engine("weighted"), gap_ns)
    assert out.left.stale.tolist() == [False, stale]
    assert out.left.occluded[1] == stale
    assert (out.left.weights[1] == 0.0) == stale


def test_staleness_by_receive_time_even_if_source_times_are_close() -> None:
    eng = engine("weighted")
    for k in range(4):
        t = T0 + k * H_NS
        eng.on_frame(frame("bottom", k, t, track(k, 1.125)), t + LAT)
        eng.on_frame(frame("top", k, t + 1000, track(k)), t + 1000 + LAT)
    t = T0 + 4 * H_NS + 1000
    # top's frame is only 31 ms newer than bottom's, but arrives 150 ms after bottom's last
    out = eng.on_frame(frame("top", 4, t, track(4)), T0 + 3 * H_NS + LAT + 150_000_000)
    assert out is not None
    assert out.left.stale.tolist() == [False, True]
    assert out.left.weights[0] == pytest.approx(1.0)


def test_tick_marks_every_sensor_stale_when_nothing_arrives() -> None:
    eng = engine("weighted")
    two_sensor_run(eng)
    last_recv = T0 + 3 * H_NS + H_NS // 2 + LAT
    fresh = eng.tick(last_recv + 20_000_000)
    assert not fresh.left.stale[1] and fresh.left.valid
    silent = eng.tick(last_recv + 150_000_000)
    assert silent.left.stale.tolist() == [True, True]
    assert silent.left.weights.tolist() == [0.0, 0.0]
    assert not silent.left.valid and not silent.right.valid


def test_a_sensor_lagging_beyond_the_limit_is_stale_on_its_own_frames_too() -> None:
    eng = engine("weighted")
    outs = []
    for k in range(10):
        t = T0 + k * H_NS
        eng.on_frame(frame("top", k, t, track(k)), t + LAT)
        tb = t - 5 * H_NS  # bottom's capture is 156 ms older than top's newest
        outs.append(eng.on_frame(frame("bottom", k, tb, track(k - 5, 1.125)), t + LAT + 1000))
    out = outs[-1]
    assert out is not None
    assert out.left.stale.tolist() == [False, True]
    assert out.left.weights[1] == 0.0
    np.testing.assert_allclose(out.left.position_in_robot_m, track(9), atol=1e-9)


# -- input hygiene --------------------------------------------------------------------------------


def test_duplicate_out_of_order_and_future_frames_are_dropped_and_counted() -> None:
    eng = engine("weighted")
    t = T0
    assert eng.on_frame(frame("top", 10, t, track(0)), t + LAT) is not None
    assert eng.on_frame(frame("top", 10, t + H_NS, track(1)), t + H_NS + LAT) is None
    assert eng.on_frame(frame("top", 9, t + H_NS, track(1)), t + H_NS + LAT) is None
    assert eng.on_frame(frame("top", 11, t, track(1)), t + H_NS + LAT) is None  # stamp not newer
    far = t + 2 * H_NS + 2_000_000_000
    assert eng.on_frame(frame("top", 12, far, track(2)), t + 2 * H_NS) is None  # 2 s ahead
    assert eng.on_frame(frame("ghost", 1, t, track(0)), t + LAT) is None
    assert eng.counters["duplicate"] == 1
    assert eng.counters["out_of_order"] == 2
    assert eng.counters["future"] == 1
    assert eng.counters["unknown_sensor"] == 1
    assert eng.counters["frames_top"] == 1
    # still accepts the next good frame
    assert eng.on_frame(frame("top", 11, t + H_NS, track(1)), t + H_NS + LAT) is not None
    assert eng.counters["frames_top"] == 2


def test_future_limit_is_configurable() -> None:
    eng = engine("weighted", max_future_ms=50.0)
    assert eng.on_frame(frame("top", 1, T0 + 60_000_000, track(0)), T0) is None
    assert eng.on_frame(frame("top", 2, T0 + 40_000_000, track(0)), T0) is not None
    assert eng.counters["future"] == 1


def test_sensor_restart_resets_history_and_is_counted() -> None:
    eng = engine("weighted", ids=("top",))
    for k in range(4):
        t = T0 + k * H_NS
        out = eng.on_frame(frame("top", 5000 + k, t, track(k)), t + LAT)
    assert out is not None and out.left.weights[0] == pytest.approx(1.0)
    ws = []
    for k in range(4, 8):  # restarted: seq starts again at 1 with newer stamps
        t = T0 + k * H_NS
        out = eng.on_frame(frame("top", k - 3, t, track(k)), t + LAT)
        assert out is not None
        ws.append(out.left.weights[0])
    assert eng.counters["sensor_restart"] == 1
    assert ws[:3] == [0.0, 0.0, 0.0]  # history reset: three frames to re-acquire
    assert ws[3] == pytest.approx(1.0)


def test_small_seq_fall_with_newer_stamp_is_out_of_order_not_restart() -> None:
    eng = engine("weighted", ids=("top",), restart_seq_gap=1000)
    eng.on_frame(frame("top", 900, T0, track(0)), T0 + LAT)
    assert eng.on_frame(frame("top", 1, T0 + H_NS, track(1)), T0 + H_NS + LAT) is None
    # a big fall but with an older stamp is not a restart either
    eng.on_frame(frame("top", 5000, T0 + 2 * H_NS, track(2)), T0 + 2 * H_NS + LAT)
    assert eng.on_frame(frame("top", 1, T0 + H_NS, track(1)), T0 + 3 * H_NS + LAT) is None
    assert eng.counters["out_of_order"] == 2 and eng.counters["sensor_restart"] == 0


# -- any number of sensors ------------------------------------------------------------------------


def test_three_sensors_weighted_hand_computed() -> None:
    ids = ("a", "b", "c")
    eng = engine("weighted", ids=ids)
    out = None
    for k in range(4):
        t = T0 + k * H_NS
        eng.on_frame(frame("a", k, t, track(k)), t + LAT)
        eng.on_frame(
            frame("b", k, t + H_NS // 4, track(k, 1.125, STEP if k == 3 else 0.0)),
            t + H_NS // 4 + LAT,
        )
        tc = t + H_NS // 2
        out = eng.on_frame(frame("c", k, tc, track(k, 1.25, 2 * STEP if k == 3 else 0.0)), tc + LAT)
    assert out is not None
    np.testing.assert_allclose(out.left.weights, [1.0, 0.75, 0.5], atol=1e-9)
    # (1·1.046875 + 0.75·1.1875 + 0.5·1.328125) / 2.25 = 2.6015625 / 2.25 = 1.15625
    assert out.left.position_in_robot_m[0] == pytest.approx(1.15625, abs=1e-9)
    assert out.sensor_ids == ids


@pytest.mark.parametrize(
    "ids", [("top",), ("top", "bottom"), ("s1", "s2", "s3"), ("a", "b", "c", "d", "e")]
)
@pytest.mark.parametrize("method", ["average", "weighted", "kalman"])
def test_per_sensor_arrays_have_one_entry_per_sensor(ids: tuple[str, ...], method: str) -> None:
    eng = engine(method, ids=ids)
    out = None
    for k in range(5):
        for i, s in enumerate(ids):
            t = T0 + k * H_NS + i * 1000
            out = eng.on_frame(frame(s, k, t, track(k, 1.0 + 0.01 * i)), t + LAT)
    assert out is not None
    for h in (out.left, out.right):
        assert len(h.weights) == len(h.occluded) == len(h.stale) == len(ids)
    assert out.sensor_ids == ids


# -- palm mode through the engine -----------------------------------------------------------------


@pytest.mark.parametrize("palm", ["up", "down"])
def test_palm_mode_follows_the_hands_after_dwell(palm: str) -> None:
    eng = engine("weighted", ids=("top",))
    modes = []
    for k in range(16):
        t = T0 + k * H_NS
        out = eng.on_frame(frame("top", k, t, track(k), palm=palm), t + LAT)
        assert out is not None
        modes.append((out.left.palm_mode, out.right.palm_mode))
    # votes start with the first weighted frame (k = 3); dwell 0.2 s = 6.4 frames → k ≥ 10
    assert modes[9] == ("unknown", "unknown")
    assert modes[10] == (palm, palm) and modes[-1] == (palm, palm)


def _tip_low(f: BodyFrame) -> BodyFrame:
    """The frame with both hand tips LOW (the SDK's guess) and the rest as they were."""
    from handover.k4abt import HAND_JOINTS

    assert f.body is not None
    conf = f.body.confidence.copy()
    for side in ("left", "right"):
        conf[HAND_JOINTS[side][3]] = 1
    return f.model_copy(update={"body": f.body.model_copy(update={"confidence": conf})})


@pytest.mark.parametrize("measured_only", [True, False])
def test_a_palm_built_from_a_guessed_joint_does_not_vote(measured_only: bool) -> None:
    from handover.perception.palm import PalmParams

    palm = PalmParams(measured_joints_only=measured_only)
    one = engine("weighted", ids=("top",), palm=palm)
    two = engine("weighted", ids=("top", "bottom"), palm=palm)
    for k in range(16):
        t = T0 + k * H_NS
        out1 = one.on_frame(_tip_low(frame("top", k, t, track(k), palm="down")), t + LAT)
        two.on_frame(frame("top", k, t, track(k), palm="up"), t + LAT)
        tb = t + H_NS // 2
        out2 = two.on_frame(_tip_low(frame("bottom", k, tb, track(k), palm="down")), tb + LAT)
    assert out1 is not None and out2 is not None
    # the hand joint is measured, so the weights are the same either way
    assert out1.left.weights[0] == pytest.approx(1.0) and out2.left.weights[1] == pytest.approx(1.0)
    if measured_only:
        assert out1.left.palm_mode == "unknown"  # no vote: nothing was measured to decide it
        assert out2.left.palm_mode == "up"  # the measured view alone decides
    else:
        assert out1.left.palm_mode == "down"


# -- construction errors --------------------------------------------------------------------------


def test_unknown_method_lists_the_valid_choices() -> None:
    with pytest.raises(ValueError, match="top, bottom, average, weighted, kalman"):
        FusionEngine(
            ("top", "bottom"), calibration(("top", "bottom")), FusionParams(method="median")
        )


def test_build_fusion_engine_names_a_missing_calibration_entry() -> None:
    with pytest.raises(ValueError, match=r"no entry for \['bottom'\]"):
        build_fusion_engine(("top", "bottom"), calibration(("top",)), FusionParams())
    eng = build_fusion_engine(("top",), calibration(("top", "bottom")), FusionParams())
    assert eng.sensor_ids == ("top",)


def test_engine_rejects_empty_and_duplicate_sensor_ids() -> None:
    with pytest.raises(ValueError, match="at least one"):
        FusionEngine((), calibration(("top",)), FusionParams())
    with pytest.raises(ValueError, match="duplicate"):
        FusionEngine(("top", "top"), calibration(("top",)), FusionParams())


@pytest.mark.parametrize("seed", range(20))
def test_the_calibration_covariance_is_the_array_formulas_to_the_last_bit(seed: int) -> None:
    # computed entry by entry in Python floats for speed; it must equal the array formula
    from handover.msgs import CalibrationUncertainty
    from handover.perception.fusion import _calibration_cov_at

    rng = np.random.default_rng(seed)
    promises = tuple(
        (
            CalibrationUncertainty(
                relative_to="reference" if k else "robot",
                rotation_sigma_rad=float(rng.uniform(0.0, 0.05)),
                translation_sigma_m=float(rng.uniform(0.0, 0.05)),
            ),
            rng.uniform(-3.0, 3.0, 3),
        )
        for k in range(1 + seed % 2)  # one promise, or a refined sensor's two
    )
    point = rng.uniform(-3.0, 3.0, 3)
    ref = np.zeros((3, 3))
    for u, origin in promises:
        d = point - origin
        ref += u.translation_sigma_m**2 * np.eye(3)
        ref += u.rotation_sigma_rad**2 * (float(d @ d) * np.eye(3) - np.outer(d, d))
    got = _calibration_cov_at(point, promises)
    assert got is not None and got.shape == (3, 3) and np.array_equal(got, ref)
    assert _calibration_cov_at(point, ()) is None
