"""The simulated body-tracking sensor: field of view, noise, occlusion behaviour, tracking.

Most tests use a synthetic scene: the sensor at the world origin looking along +x (camera z),
the 32 joints on a grid in the plane x = 2 m well inside the field of view, and limb capsules
so thin that they never hide anything. The left HAND joint sits on the optical axis at
(2, 0, 0), where a box at x = 1 m can hide it completely or in part.

Every test runs on both implementations of what the sensor sees (the ``visibility_path``
fixture): numpy, the specification, and :mod:`handover._fastgeom`, which the simulation takes
when it is built.
"""

from __future__ import annotations

import numpy as np
import pytest

from handover.k4abt import NUM_JOINTS, Confidence, Joint
from handover.msgs import BodyFrame
from handover.perception.confidence import (
    ConfidenceParams,
    HandConfidenceState,
    update_hand_confidence,
)
from handover.sim import geometry
from handover.sim.geometry import Boxes, Capsules
from handover.sim.scenario import SensorSpec, load_scenario
from handover.sim.sensor_model import (
    HAND_LIKE,
    SensorModel,
    body_capsules,
    camera_rotation_in_base,
)
from handover.spatial import Pose


@pytest.fixture(autouse=True, params=["numpy", "compiled"])
def visibility_path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    if request.param == "numpy":
        monkeypatch.setattr(geometry, "_compiled", None)
    elif not geometry.compiled_geometry():
        pytest.skip("handover._fastgeom is not built")
    return str(request.param)


# The model's mechanisms, checked on the spec-sheet parameters (no spurious LOW marks, one noise
# class for every joint); the fitted parameters' own checks are in test_sensor_fit.py.
SC = load_scenario("default", overrides={"sensor_model": "prior"})
# the top sensor's spec with 5 hand rays (the centre and 4 rim points) fixed here, so that the
# hand-computed partial occlusions below do not depend on the packaged scenario's choice
TOP: SensorSpec = SC.sensors[0].model_copy(
    update={"tracker": SC.sensors[0].tracker.model_copy(update={"hand_samples": 5})}
)
HAND = int(Joint.HAND_LEFT)
RATE = TOP.rate_hz
POSE = Pose.from_rotation(np.zeros(3), camera_rotation_in_base(0.0, 0.0))  # world_T_camera
THIN = {
    k: 1e-4
    for k in (
        "torso_radius_m",
        "upper_arm_radius_m",
        "forearm_radius_m",
        "thigh_radius_m",
        "shank_radius_m",
        "head_radius_m",
    )
}
ORIENT = np.tile([1.0, 0.0, 0.0, 0.0], (NUM_JOINTS, 1))
NO_CAPS, NO_BOXES = Capsules.empty(), Boxes.empty()


def joints(hand=(2.0, 0.0, 0.0)) -> np.ndarray:
    ys, zs = np.meshgrid(np.linspace(-1.2, -0.4, 8), np.linspace(-0.45, 0.45, 4))
    P = np.column_stack([np.full(32, 2.0), ys.ravel(), zs.ravel()])
    P[HAND] = hand
    return P


def spec(noise: dict | None = None, tracker: dict | None = None, **kw) -> SensorSpec:
    upd = dict(kw)
    if noise:
        upd["noise"] = TOP.noise.model_copy(update=noise)
    if tracker:
        upd["tracker"] = TOP.tracker.model_copy(update=tracker)
    return TOP.model_copy(update=upd)


def model(s: SensorSpec = TOP, seed: int = 0) -> SensorModel:
    return SensorModel(s, np.random.default_rng(seed), SC.receiver.hand_radius_m)


def capture(sm: SensorModel, k: int, P: np.ndarray, boxes: Boxes = NO_BOXES) -> BodyFrame:
    t = k / RATE
    return sm.capture(t, int(t * 1e9) + 7, POSE, P, ORIENT, body_capsules(P, THIN), NO_CAPS, boxes)


def corner(y_edge: float, z_edge: float) -> Boxes:
    """A box at x = 1 m covering y ≥ y_edge and z ≥ z_edge (0.4 m beyond each edge)."""
    return Boxes(
        np.array([[1.0, y_edge + 0.2, z_edge + 0.2]]), np.eye(3)[None], np.array([[0.05, 0.2, 0.2]])
    )


# The hand's 5 rays cross x = 1 m at the centre (0, 0) and the rim points (y, z) = (∓2.25, 0)
# and (0, ∓2.25) cm (rim radius 4.5 cm at 2 m, halved at 1 m; e1 = u × z = −y, e2 = u × e1 = −z).
HIDE = corner(-0.1, -0.1)  # covers all five
# edges at y = −0.5 cm, z = −1 cm: the centre, (+2.25, 0) and (0, +2.25) are blocked → 2/5 seen
PART = corner(-0.005, -0.01)


# -- camera mount ---------------------------------------------------------------------------------


def test_camera_rotation_at_zero_pitch_and_yaw() -> None:
    R = camera_rotation_in_base(0.0, 0.0)
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-15)  # camera x right = −y robot
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-15)  # camera y down
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-15)  # camera z forward
    assert np.linalg.det(R) == pytest.approx(1.0)


def _axis(pitch: float, yaw: float) -> tuple[float, float, float]:
    p, y = np.radians(pitch), np.radians(yaw)
    return (np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), np.sin(p))


@pytest.mark.parametrize(
    ("pitch", "yaw"),
    [
        (30.0, 0.0),  # looks up
        (-15.0, 0.0),  # the top sensor
        (55.0, 0.0),  # the bottom sensor
        (0.0, 90.0),  # looks left
        (0.0, -30.0),
        pytest.param(55.0, 90.0),
        pytest.param(30.0, 20.0),
    ],
)
def test_camera_rotation_aims_the_optical_axis(pitch: float, yaw: float) -> None:
    R = camera_rotation_in_base(pitch, yaw)
    np.testing.assert_allclose(R[:, 2], _axis(pitch, yaw), atol=1e-12)
    assert R[2, 0] == pytest.approx(0.0, abs=1e-12)  # camera x stays horizontal (no roll)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_pose_in_world_follows_the_base() -> None:
    sm = model()
    pose = sm.pose_in_world(np.array([1.0, 2.0, np.pi / 2]), 1.1)
    # mount (0.05, 0, 0.8) on a base at (1, 2) turned 90°, base frame 1.1 m up
    np.testing.assert_allclose(pose.translation_m, [1.0, 2.05, 1.9], atol=1e-12)
    np.testing.assert_allclose(
        pose.rotation[:, 2], [0.0, np.cos(np.radians(15)), -np.sin(np.radians(15))], atol=1e-12
    )
    p = np.array([[1.0, 3.0, 1.9]])  # 0.95 m in front, on the (horizontal) base axis
    np.testing.assert_allclose(pose.apply(pose.apply_inverse(p)), p)


# -- field of view and range ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("where", "visible"),
    [
        ((2.0, 2.0 * np.tan(np.radians(35.0)), 0.3), True),  # horizontal half-FOV is 37.5°
        ((2.0, 2.0 * np.tan(np.radians(40.0)), 0.3), False),
        ((2.0, -2.0 * np.tan(np.radians(40.0)), 0.3), False),
        ((2.0, 0.3, 2.0 * np.tan(np.radians(30.0))), True),  # vertical half-FOV is 32.5°
        ((2.0, 0.3, -2.0 * np.tan(np.radians(35.0))), False),
        ((3.8, 0.3, 0.0), True),  # range 0.5-3.86 m
        ((3.9, 0.3, 0.0), False),
        ((0.55, 0.05, 0.0), True),
        ((0.45, 0.05, 0.0), False),
        ((-2.0, 0.3, 0.0), False),  # behind
    ],
)
@pytest.mark.parametrize("joint", [Joint.NOSE, Joint.HEAD])  # not ray-traced / ray-traced
def test_field_of_view_and_range(where, visible: bool, joint: Joint) -> None:
    sm = model()
    P = joints()
    P[joint] = where
    frac, dist, _ = sm.visibility(POSE, P, body_capsules(P, THIN), NO_CAPS, NO_BOXES)
    assert frac[joint] == (1.0 if visible else 0.0)
    assert dist[joint] == pytest.approx(np.linalg.norm(where))
    assert np.all(np.delete(frac, int(joint)) == 1.0)  # the rest of the grid is seen


# -- measurement noise ----------------------------------------------------------------------------


def _errors(s: SensorSpec, n: int, seed: int = 0) -> np.ndarray:
    """(frames, 32, 3) measured − true positions (camera frame) of a static, fully seen body."""
    sm = model(s, seed)
    P = joints()
    truth = POSE.apply_inverse(P)
    out = []
    for k in range(n):
        f = capture(sm, k, P)
        if f.body is not None:
            assert np.all(f.body.confidence == int(Confidence.MEDIUM))
            out.append(f.body.position_in_camera_m.astype(np.float64) - truth)
    return np.array(out)


def test_systematic_error_is_constant_and_within_the_spec_bound() -> None:
    s = spec(noise={"white_sigma_m": 0.0, "correlated_sigma_m": 0.0})
    err = _errors(s, 20)
    assert len(err) >= 10
    np.testing.assert_allclose(err, np.broadcast_to(err[0], err.shape), atol=1e-6)
    dist = np.linalg.norm(POSE.apply_inverse(joints()), axis=1)
    bound = s.noise.systematic_const_m + s.noise.systematic_fraction * dist
    norms = np.linalg.norm(err[0], axis=1)
    assert np.all(norms <= bound + 1e-6)
    assert norms.max() > 0.3 * s.noise.systematic_const_m  # there is a bias


def test_distance_dependent_bias_points_away_from_the_sensor() -> None:
    s = spec(
        noise={
            "white_sigma_m": 0.0,
            "correlated_sigma_m": 0.0,
            "systematic_const_m": 0.0,
            "systematic_fraction": 0.001,
        }
    )
    err = _errors(s, 12)[-1]
    cam = POSE.apply_inverse(joints())
    dist = np.linalg.norm(cam, axis=1)
    np.testing.assert_allclose(err, cam / dist[:, None] * (0.001 * dist)[:, None], atol=1e-6)


def test_random_error_statistics() -> None:
    # no bias: measured − true = correlated (OU, τ = 0.5 s) + white noise
    s = spec(noise={"systematic_const_m": 0.0, "systematic_fraction": 0.0})
    n = s.noise
    err = _errors(s, 600)  # 20 s: ~20 correlation times per joint, 96 joint-axes
    total = np.sqrt(n.white_sigma_m**2 + n.correlated_sigma_m**2)  # 10.4 mm
    assert np.sqrt(np.mean(err**2)) == pytest.approx(total, rel=0.1)
    for axis in range(3):
        assert np.sqrt(np.mean(err[..., axis] ** 2)) == pytest.approx(total, rel=0.15)
    assert abs(float(np.mean(err))) < 0.1 * total
    # frame-to-frame: 2w² + 2c²(1 − e^{−dt/τ}): 5.6 mm, where white noise of the same total
    # variance would give √2 · 10.4 = 14.8 mm
    a = np.exp(-1.0 / RATE / n.correlation_time_s)
    d_expected = np.sqrt(2 * n.white_sigma_m**2 + 2 * n.correlated_sigma_m**2 * (1 - a))
    assert np.sqrt(np.mean(np.diff(err, axis=0) ** 2)) == pytest.approx(d_expected, rel=0.1)


@pytest.mark.parametrize("order", [1, 3])
def test_the_wander_is_correlated_between_joints_as_the_class_says(order: int) -> None:
    """The common part of the wander (real pairs: 0.31-0.80 of the torso's scatter between the
    joints of a frame): ρ between two body joints, none between the body and a hand, and each
    joint's own spread as without it."""
    rho = 0.6
    base = {"systematic_const_m": 0.0, "systematic_fraction": 0.0, "white_sigma_m": 0.0}
    hands = TOP.noise.hands or TOP.noise
    s = spec(
        noise=base
        | {
            "correlation_order": order,
            "joint_correlation": rho,
            "hands": hands.model_copy(update={"white_sigma_m": 0.0, "joint_correlation": 0.0}),
        }
    )
    err = _errors(s, 3000)  # 100 s: ~100 correlation times
    body = [j for j in range(NUM_JOINTS) if j not in {int(h) for h in HAND_LIKE}]
    e_body = err[:, body, :]
    # pooled over joint pairs and axes: the mean over joints keeps ρ + (1 − ρ)/J of the variance
    var_joint = float(np.mean(e_body**2))
    var_mean = float(np.mean(np.mean(e_body, axis=1) ** 2))
    j = len(body)
    measured = (var_mean / var_joint - 1.0 / j) / (1.0 - 1.0 / j)
    assert measured == pytest.approx(rho, abs=0.15)
    assert np.sqrt(var_joint) == pytest.approx(s.noise.correlated_sigma_m, rel=0.2)
    hand = int(Joint.HAND_LEFT)
    c = np.corrcoef(err[:, hand, :].ravel(), err[:, body[0], :].ravel())[0, 1]
    assert abs(c) < 0.2


# -- occlusion ------------------------------------------------------------------------------------


def test_fully_hidden_hand_is_low_and_repeated_bit_identically() -> None:
    sm = model()
    frames = []
    for k in range(30):
        hand = (2.0, 0.01 * k, 0.0)  # the true hand keeps moving (1 cm per frame)
        frames.append(capture(sm, k, joints(hand), HIDE if k >= 15 else NO_BOXES))
    assert sm.last_visibility[HAND] == 0.0
    bodies = [f.body for f in frames]
    assert bodies[14] is not None and bodies[14].confidence[HAND] == int(Confidence.MEDIUM)
    held = bodies[14].position_in_camera_m[HAND]
    for b in bodies[15:]:
        assert b is not None
        assert b.confidence[HAND] == int(Confidence.LOW)
        assert b.position_in_camera_m[HAND].tobytes() == held.tobytes()
        assert b.confidence[Joint.HEAD] == int(Confidence.MEDIUM)
    # the rest of the body is still measured (noise changes it frame to frame)
    assert (
        bodies[20].position_in_camera_m[Joint.HEAD].tobytes()
        != bodies[21].position_in_camera_m[Joint.HEAD].tobytes()
    )
    # which eq. 3 sees as occluded
    st, p = HandConfidenceState(), ConfidenceParams()
    cs = [
        update_hand_confidence(st, k / RATE, b.position_in_camera_m[HAND].astype(float), p)
        for k, b in enumerate(bodies)
        if b is not None
    ]
    assert all(c.occluded and c.weight == 0.0 for c in cs[-14:])


def test_partly_hidden_hand_is_low_and_flickers_towards_the_sensor() -> None:
    s = spec(tracker={"drift_sigma_m": 0.0})  # no drift: any big depth change is a flicker
    sm = model(s, seed=3)
    P = joints()
    for k in range(12):
        capture(sm, k, P)  # acquire the body
    depth, low, ws = [], [], []
    st, p = HandConfidenceState(), ConfidenceParams()
    for k in range(12, 132):
        b = capture(sm, k, P, PART).body
        assert b is not None
        assert sm.last_visibility[HAND] == pytest.approx(2 / 5)
        low.append(b.confidence[HAND] == int(Confidence.LOW))
        depth.append(float(b.position_in_camera_m[HAND, 2]))
        ws.append(
            update_hand_confidence(
                st, k / RATE, b.position_in_camera_m[HAND].astype(float), p
            ).weight
        )
    assert all(low)
    deficit = 2.0 - np.array(depth)  # true depth 2 m; snaps are up to 15 cm towards the sensor
    assert np.sum(deficit > 0.03) >= 10
    assert np.sum(deficit < -0.03) == 0
    assert deficit.max() <= s.tracker.flicker_max_m + 0.05
    assert min(ws) < 0.5  # the flicker is the high jerk eq. 3 punishes


def test_hiding_repeats_the_last_output_even_a_flickered_one() -> None:
    # what the tracker repeats is what it last *reported* (flicker included), not its estimate
    s = spec(tracker={"drift_sigma_m": 0.0})
    sm = model(s, seed=1)
    P = joints()
    for k in range(12):
        capture(sm, k, P)
    k, last = 12, None
    while last is None or 2.0 - float(last[2]) < 0.03:  # until a frame snapped towards us
        b = capture(sm, k, P, PART).body
        assert b is not None and k < 200
        last = b.position_in_camera_m[HAND].copy()
        k += 1
    for j in range(k, k + 3):
        b = capture(sm, j, P, HIDE).body
        assert b is not None and b.confidence[HAND] == int(Confidence.LOW)
        assert b.position_in_camera_m[HAND].tobytes() == last.tobytes()


def test_partial_visibility_without_flicker_follows_slowly() -> None:
    s = spec(
        tracker={"drift_sigma_m": 0.0, "flicker_probability": 0.0},
        noise={
            "white_sigma_m": 0.0,
            "correlated_sigma_m": 0.0,
            "systematic_const_m": 0.0,
            "systematic_fraction": 0.0,
        },
    )
    sm = model(s)
    for k in range(12):
        capture(sm, k, joints())
    # the hand moves 5 cm away (still 2 of 5 rays seen): the estimate follows with gain
    # follow_gain · 2/5 = 0.2 per frame → 2.0 + 0.2 · 0.05 = 2.01 m deep
    b = capture(sm, 12, joints((2.05, 0.0, 0.0)), PART).body
    assert b is not None and b.confidence[HAND] == int(Confidence.LOW)
    assert sm.last_visibility[HAND] == pytest.approx(2 / 5)
    assert float(b.position_in_camera_m[HAND, 2]) == pytest.approx(2.01, abs=1e-6)
    b = capture(sm, 13, joints((2.05, 0.0, 0.0)), PART).body
    assert b is not None  # and again: 2.01 + 0.2 · 0.04 = 2.018
    assert float(b.position_in_camera_m[HAND, 2]) == pytest.approx(2.018, abs=1e-6)


# -- tracking lost and found ----------------------------------------------------------------------


def test_body_found_after_found_time_lost_when_torso_hidden_and_found_again() -> None:
    blind = Boxes(np.array([[0.7, 0.0, 0.0]]), np.eye(3)[None], np.array([[0.05, 3.0, 3.0]]))
    sm = model()
    P = joints()
    has_body = []
    for k in range(120):
        t = k / RATE
        boxes = blind if 1.0 <= t < 2.5 else NO_BOXES
        has_body.append((t, capture(sm, k, P, boxes).body is not None))
    tr = TOP.tracker
    first_found = next(t for t, b in has_body if b)
    slack = 1 / RATE + 1e-9  # decided on the first frame at or after the limit
    assert tr.body_found_after_s - 1e-9 <= first_found <= tr.body_found_after_s + slack
    lost = next(t for t, b in has_body if t >= 1.0 and not b)
    assert 1.0 + tr.body_lost_after_s - 1e-9 <= lost <= 1.0 + tr.body_lost_after_s + slack
    assert all(b for t, b in has_body if first_found <= t < lost)  # kept while briefly hidden
    refound = next(t for t, b in has_body if t >= 2.5 and b)
    assert 2.5 + tr.body_found_after_s - 1e-9 <= refound <= 2.5 + tr.body_found_after_s + slack
    assert all(b for t, b in has_body if t >= refound)


def test_frame_metadata() -> None:
    sm = model()
    frames = [capture(sm, k, joints()) for k in range(12)]
    assert [f.seq for f in frames] == list(range(1, 13))
    assert all(f.sensor_id == "top" for f in frames)
    assert frames[11].sensor_time_ns == int(11 / RATE * 1e9)
    assert frames[11].host_time_ns == int(11 / RATE * 1e9) + 7
    assert frames[0].body is None and frames[0].bodies_in_view == 0
    assert frames[11].body is not None and frames[11].bodies_in_view == 1


# -- determinism ----------------------------------------------------------------------------------


def _run(seed: int) -> list[bytes]:
    sm = model(seed=seed)
    out = []
    for k in range(40):
        b = capture(sm, k, joints((2.0, 0.002 * k, 0.0)), PART if k >= 20 else NO_BOXES).body
        out.append(b.position_in_camera_m.tobytes() + b.confidence.tobytes() if b else b"")
    return out


def test_same_seed_same_frames_other_seed_other_frames() -> None:
    a, b, c = _run(11), _run(11), _run(12)
    assert a == b
    assert a[15:] != c[15:] and all(x != y for x, y in zip(a[15:], c[15:], strict=True))


def test_every_frame_takes_the_same_draws_whatever_it_sees() -> None:
    """Common random numbers: a sensor whose hand is partly seen (drift and flicker draws), or
    whose body is lost, takes what an unobstructed one takes, so once both see the same again
    their frames are the same to the bit (two fusion methods moving the arms differently
    share their noise)."""
    blind = Boxes(np.array([[0.7, 0.0, 0.0]]), np.eye(3)[None], np.array([[0.05, 3.0, 3.0]]))
    # with flicker certain and slow spurious LOW spells, every kind of draw is exercised
    s = spec(tracker={"flicker_probability": 1.0, "spurious_low_fraction": 0.3})
    a, b = model(s, seed=4), model(s, seed=4)
    P = joints()
    out_a, out_b = [], []
    flickered = lost = False
    for k in range(150):
        obstruct = PART if 20 <= k < 40 else blind if 60 <= k < 90 else NO_BOXES
        fa, fb = capture(a, k, P, obstruct), capture(b, k, P)
        assert a.rng.bit_generator.state == b.rng.bit_generator.state, k
        if 20 <= k < 40 and fa.body is not None and fb.body is not None:
            step = fa.body.position_in_camera_m[HAND] - fb.body.position_in_camera_m[HAND]
            flickered |= bool(np.linalg.norm(step) > 0.01)
        lost |= fa.body is None and k >= 60
        out_a.append(fa.body.position_in_camera_m.tobytes() if fa.body else b"")
        out_b.append(fb.body.position_in_camera_m.tobytes() if fb.body else b"")
    assert flickered and lost  # both branches were taken
    # the body is found again 0.3 s after the blind goes (frame 90 + 9); from then on, the same
    assert out_a[100:] == out_b[100:]
    assert out_a[45:60] == out_b[45:60]  # and between the two, once the hand is seen again


# -- knocks on the mount (issue 14) ----------------------------------------------------------------


def validated(**kw: object) -> SensorSpec:
    """TOP with ``kw`` changed, validated (model_copy would keep plain dicts)."""
    return SensorSpec.model_validate(TOP.model_dump() | kw)


def test_a_knock_moves_the_camera_from_its_time_on_and_knocks_add_up() -> None:
    from scipy.spatial.transform import Rotation

    s = validated(
        moves=[
            {"at_s": 2.0, "translation_m": (0.05, 0.0, 0.0), "rotation_deg": (0.0, 0.0, 3.0)},
            {"at_s": 5.0, "translation_m": (0.0, 0.01, 0.0)},
        ]
    )
    sm = model(s)
    r0, p0 = sm.mount_at(None)
    np.testing.assert_array_equal(sm.mount_at(1.99)[1], p0)
    r1, p1 = sm.mount_at(2.0)
    np.testing.assert_allclose(p1 - p0, [0.05, 0.0, 0.0])
    turn = Rotation.from_matrix(r1 @ r0.T).as_rotvec(degrees=True)
    np.testing.assert_allclose(turn, [0.0, 0.0, 3.0], atol=1e-9)
    _, p2 = sm.mount_at(9.0)
    np.testing.assert_allclose(p2 - p0, [0.05, 0.01, 0.0])
    world = sm.pose_in_world(np.array([1.0, 0.0, 0.0]), 1.0, 3.0)
    np.testing.assert_allclose(world.translation_m, np.array([1.0, 0.0, 1.0]) + p1)


def test_random_direction_keeps_the_sizes_and_needs_the_move_stream() -> None:
    from scipy.spatial.transform import Rotation

    s = validated(
        moves=[
            {
                "at_s": 0.0,
                "translation_m": (0.05, 0.0, 0.0),
                "rotation_deg": (3.0, 0.0, 0.0),
                "random_direction": True,
            }
        ]
    )
    with pytest.raises(ValueError, match="needs the repetition's move stream"):
        model(s)
    dirs = []
    for seed in (1, 2):
        sm = SensorModel(s, np.random.default_rng(0), 0.05, np.random.default_rng(seed))
        r0, p0 = sm.base_R_cam, sm.base_p_cam
        r1, p1 = sm.mount_at(0.0)
        assert float(np.linalg.norm(p1 - p0)) == pytest.approx(0.05)
        assert float(np.degrees(Rotation.from_matrix(r1 @ r0.T).magnitude())) == pytest.approx(3.0)
        dirs.append(p1 - p0)
    assert not np.allclose(dirs[0], dirs[1])  # each repetition its own direction


def test_clock_drift_is_a_range_in_ppm() -> None:
    s = validated(clock_drift_ppm={"lo": -50.0, "hi": 50.0})
    assert (s.clock_drift_ppm.lo, s.clock_drift_ppm.hi) == (-50.0, 50.0)
    assert spec().clock_drift_ppm.hi == 0.0  # none unless asked for


# -- the compiled visibility against numpy's ------------------------------------------------------


@pytest.mark.parametrize(("method", "experiment"), [("weighted", 4), ("top", 2)])
def test_compiled_visibility_is_numpys_on_whole_handovers(
    visibility_path: str, method: str, experiment: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every frame of a handover (the box coming in, arms, body, partial and full occlusion)
    through both implementations: equal fractions, distances and gaps."""
    if visibility_path == "numpy":
        pytest.skip("compares the compiled visibility with numpy's")
    from handover.bench.lockstep import SimSettings, run_handover
    from handover.bench.runs import seed_for
    from handover.perception.fusion import FusionParams

    fast = geometry._compiled
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    compiled_visibility = SensorModel.visibility

    def both(self: SensorModel, *args: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        got = compiled_visibility(self, *args)  # type: ignore[arg-type]
        geometry._compiled = None
        try:
            ref = compiled_visibility(self, *args)  # type: ignore[arg-type]
        finally:
            geometry._compiled = fast
        for g, r in zip(got, ref, strict=True):
            np.testing.assert_allclose(g, r, rtol=0, atol=1e-12)
        seen.append((got[0], got[2]))
        return got

    monkeypatch.setattr(SensorModel, "visibility", both)
    sc = load_scenario("default")
    settings = SimSettings(fusion=FusionParams(method=method))
    run_handover(sc, experiment, seed_for(0, experiment, 1), settings)
    frac = np.array([f for f, _ in seen])
    gap = np.array([g for _, g in seen])
    assert len(seen) > 200
    assert ((frac > 0) & (frac < 1)).any() and (frac == 0).any()  # partial and full occlusion
    assert (gap > 0).any()  # occluders in front of joints
