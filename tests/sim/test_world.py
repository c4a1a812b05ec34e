"""The simulated world: the judge, the mobile base, the box, frames."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from handover.msgs import BaseCommand
from handover.sim.scenario import load_scenario
from handover.sim.world import BaseMotion, World, box_pose_from_grippers, judge_delivery

SC = load_scenario("default")
LEFT_HAND, RIGHT_HAND = np.array([0.7, -0.15, 0.4]), np.array([0.7, 0.15, 0.4])
# eq. 16 for these hands (l_h 0.45, o = (−0.1, 0, 0)): robot-left gripper first
WANT_DOWN = (np.array([0.6, 0.225, 0.4]), np.array([0.6, -0.225, 0.4]))


def judge(grippers, mode_true: str = "down", mode_planner: str = "down", tol: float = 0.05):
    return judge_delivery(
        grippers,
        (LEFT_HAND, RIGHT_HAND),
        mode_true,
        mode_planner,  # type: ignore[arg-type]
        0.45,
        0.25,
        0.10,
        tol,
    )


# -- judge_delivery -------------------------------------------------------------------------------


def test_delivery_at_the_asked_place_succeeds() -> None:
    j = judge(WANT_DOWN)
    assert j.success and j.reason == "delivered"
    assert j.error_left_m == pytest.approx(0.0, abs=1e-12)
    assert j.error_right_m == pytest.approx(0.0, abs=1e-12)


def test_delivery_within_tolerance_succeeds_beyond_fails() -> None:
    off = np.array([0.03, 0.0, 0.0])
    j = judge((WANT_DOWN[0] + off, WANT_DOWN[1]))
    assert j.success and j.error_left_m == pytest.approx(0.03)
    j = judge((WANT_DOWN[0], WANT_DOWN[1] + [0.0, 0.036, 0.048]))  # 6 cm (3-4-5 triangle)
    assert not j.success and j.reason == "wrong_location"
    assert j.error_right_m == pytest.approx(0.06)
    assert j.error_left_m == pytest.approx(0.0, abs=1e-12)
    assert "6.0 cm" in j.detail


def test_wrong_mode_fails_even_at_the_right_place() -> None:
    j = judge(WANT_DOWN, mode_true="down", mode_planner="up")
    assert not j.success and j.reason == "wrong_mode"
    j = judge(WANT_DOWN, mode_true="down", mode_planner="unknown")
    assert j.reason == "wrong_mode"


def test_palms_up_wants_the_box_l_v_higher() -> None:
    # the true hands are palms up: the grippers belong 0.25 m above the palms-down place
    j = judge(WANT_DOWN, mode_true="up", mode_planner="up")
    assert not j.success and j.reason == "wrong_location"
    assert j.error_left_m == pytest.approx(0.25) and j.error_right_m == pytest.approx(0.25)
    up = (WANT_DOWN[0] + [0, 0, 0.25], WANT_DOWN[1] + [0, 0, 0.25])
    assert judge(up, mode_true="up", mode_planner="up").success


def test_swapped_grippers_are_wrong() -> None:
    j = judge((WANT_DOWN[1], WANT_DOWN[0]))
    assert not j.success and j.error_left_m == pytest.approx(0.45)


# -- BaseMotion -----------------------------------------------------------------------------------


def goto(goal_id: int, dx: float, dy: float = 0.0) -> BaseCommand:
    return BaseCommand(
        seq=goal_id, stamp_ns=0, mode="goto", goal_id=goal_id, displacement_m=np.array([dx, dy])
    )


def drive(b: BaseMotion, seconds: float, dt: float = 0.01) -> list[tuple[float, float, bool]]:
    out = []
    for k in range(round(seconds / dt)):
        b.step(dt)
        out.append(((k + 1) * dt, b.v, b.moving))
    return out


def test_base_reaches_the_goal_with_a_trapezoidal_profile() -> None:
    b = BaseMotion(speed_m_s=0.4, accel_m_s2=0.5)
    b.command(goto(1, 1.0))
    assert b.moving and b.reached_id == 0
    trace = drive(b, 5.0)
    np.testing.assert_allclose(b.pose, [1.0, 0.0, 0.0], atol=2e-4)
    assert not b.moving and b.reached_id == 1 and b.v == 0.0
    v = np.array([x[1] for x in trace])
    assert v.max() == pytest.approx(0.4)
    assert np.all(np.diff(v[: int(np.argmax(v)) + 1]) <= 0.5 * 0.01 + 1e-12)  # accel limit
    # 0.8 s up to 0.4 m/s (0.16 m), 1.7 s at speed (0.68 m), 0.8 s down (0.16 m): 3.3 s
    t_end = next(t for t, _, moving in trace if not moving)
    assert t_end == pytest.approx(3.3, abs=0.05)


def test_repeated_goal_id_is_ignored_and_a_new_goal_starts_from_here() -> None:
    b = BaseMotion(0.4, 0.5)
    b.command(goto(1, 1.0))
    drive(b, 1.0)
    x_mid = b.pose[0]
    b.command(goto(1, 5.0))  # the same goal again (the planner repeats it every step)
    drive(b, 4.0)
    assert b.pose[0] == pytest.approx(1.0, abs=2e-4) and x_mid < 1.0
    b.command(goto(2, 0.0, 0.5))  # relative to where the base is now
    drive(b, 4.0)
    np.testing.assert_allclose(b.pose[:2], [1.0, 0.5], atol=2e-4)
    assert b.reached_id == 2


def test_goal_displacement_is_in_the_robot_frame() -> None:
    b = BaseMotion(0.4, 0.5)
    b.pose[:] = [2.0, 1.0, np.pi / 2]  # facing +y in the world
    b.command(goto(1, 0.5))
    drive(b, 3.0)
    np.testing.assert_allclose(b.pose, [2.0, 1.5, np.pi / 2], atol=2e-4)


def test_stop_halts_the_base_and_zero_goal_is_reached_at_once() -> None:
    b = BaseMotion(0.4, 0.5)
    b.command(goto(1, 2.0))
    drive(b, 1.0)
    b.command(BaseCommand(seq=2, stamp_ns=0, mode="stop", displacement_m=np.zeros(2)))
    here = b.pose.copy()
    drive(b, 1.0)
    np.testing.assert_array_equal(b.pose, here)
    assert not b.moving and b.v == 0.0 and b.reached_id == 0
    b.command(goto(3, 0.0))
    assert b.reached_id == 3 and not b.moving


def test_base_state_message() -> None:
    b = BaseMotion(0.4, 0.5)
    b.command(goto(4, 0.2))
    drive(b, 0.1)
    m = b.state_msg(7, 123)
    assert m.seq == 7 and m.stamp_ns == 123 and m.moving and m.goal_reached_id == 0
    np.testing.assert_allclose(m.pose_in_world, b.pose)


# -- the box and frames ---------------------------------------------------------------------------


def test_box_pose_from_grippers_hand_computed() -> None:
    robot_T_box = box_pose_from_grippers(
        WANT_DOWN[0].copy(), WANT_DOWN[1].copy(), (0.45, 0.35, 0.25)
    )
    c, R = robot_T_box.translation_m, robot_T_box.rotation
    # held by its top side edges: centre l_v/2 below the grippers' midpoint
    np.testing.assert_allclose(c, [0.6, 0.0, 0.275])
    np.testing.assert_allclose(R[:, 0], [0, 1, 0], atol=1e-12)  # lateral: right → left gripper
    np.testing.assert_allclose(np.abs(R[:, 1]), [1, 0, 0], atol=1e-12)  # depth: along x
    np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-12)  # up
    # grippers at different heights: the lateral axis stays horizontal
    robot_T_box = box_pose_from_grippers(
        np.array([0.6, 0.2, 0.5]), np.array([0.6, -0.2, 0.4]), (0.45, 0.35, 0.25)
    )
    c, R = robot_T_box.translation_m, robot_T_box.rotation
    np.testing.assert_allclose(c, [0.6, 0.0, 0.325])
    np.testing.assert_allclose(R[:, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_box_pose_from_grippers_is_a_proper_rotation() -> None:
    from handover.spatial import matrix_to_wxyz, wxyz_to_matrix

    R = box_pose_from_grippers(
        WANT_DOWN[0].copy(), WANT_DOWN[1].copy(), (0.45, 0.35, 0.25)
    ).rotation
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(wxyz_to_matrix(matrix_to_wxyz(R)), R, atol=1e-12)


def test_world_frames_hand_computed() -> None:
    w = World(SC, 1, 0)
    w.base.pose[:] = [1.0, 2.0, np.pi / 2]
    world_T_robot = w.robot_pose_in_world()
    np.testing.assert_allclose(world_T_robot.translation_m, [1.0, 2.0, 1.1], atol=1e-12)
    np.testing.assert_allclose(world_T_robot.wxyz, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)
    # robot (1, 0, 0) → R_z(90°) (1, 0, 0) + (1, 2, base height 1.1) = (1, 3, 1.1)
    np.testing.assert_allclose(w.to_world(np.array([1.0, 0.0, 0.0])), [1.0, 3.0, 1.1], atol=1e-12)
    np.testing.assert_allclose(w.to_robot(np.array([1.0, 3.0, 1.1])), [1.0, 0.0, 0.0], atol=1e-12)


@given(
    pose=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3.2, 3.2)),
    p=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)),
)
def test_to_robot_and_to_world_are_inverse(pose, p) -> None:
    w = World(SC, 1, 0)
    w.base.pose[:] = pose
    q = np.array(p)
    np.testing.assert_allclose(w.to_robot(w.to_world(q)), q, atol=1e-9)
    np.testing.assert_allclose(w.to_world(w.to_robot(q)), q, atol=1e-9)


def test_true_hands_in_robot_are_the_receivers_hands_in_the_robot_frame() -> None:
    w = World(SC, 2, 3)
    w.base.pose[:] = [0.4, 0.0, 0.0]
    left, right = w.true_hands_in_robot(2.0)
    lw, rw = w.receiver.true_hands(2.0)
    np.testing.assert_allclose(left, lw - [0.4, 0.0, SC.robot.base_height_m], atol=1e-12)
    np.testing.assert_allclose(right, rw - [0.4, 0.0, SC.robot.base_height_m], atol=1e-12)


def test_ladder_is_placed_at_the_receivers_feet() -> None:
    w = World(SC, 1, 0)
    fx = w.receiver.feet[0]
    # first part: (0.12, 0.30, 0.55) in the feet frame (x towards the robot = −x world)
    np.testing.assert_allclose(w.ladder.center[0], [fx - 0.12, -0.30, 0.55], atol=1e-12)
    assert len(w.ladder) == len(SC.receiver.ladder)
    _, boxes = w.occluders()
    assert len(boxes) == 1 + len(SC.receiver.ladder)  # the carried box and the ladder


def test_set_arms_moves_the_box_with_the_grippers_until_released() -> None:
    w = World(SC, 1, 0)
    w.base.pose[:] = [0.5, 0.0, 0.0]
    segs = np.zeros((16, 2, 3))
    w.set_arms(segs, WANT_DOWN)
    np.testing.assert_allclose(w.box_centre_world, [1.1, 0.0, 0.275 + SC.robot.base_height_m])
    w.release_box()
    w.set_arms(segs, (WANT_DOWN[0] + 0.3, WANT_DOWN[1] + 0.3))
    np.testing.assert_allclose(w.box_centre_world, [1.1, 0.0, 0.275 + SC.robot.base_height_m])
    caps, _ = w.occluders()
    assert len(caps) == 16 and caps.r[0] == SC.robot.link_radii_m[0]


def test_world_is_deterministic_for_a_seed() -> None:
    a, b, c = World(SC, 3, 7), World(SC, 3, 7), World(SC, 3, 8)
    assert a.receiver.d == b.receiver.d and a.receiver.d != c.receiver.d
    assert a.receiver.feet.tolist() == b.receiver.feet.tolist()
    assert SC.robot.start_distance_m.lo <= a.receiver.feet[0] <= SC.robot.start_distance_m.hi


def test_another_noise_draw_keeps_the_receiver_and_scene_and_changes_only_noise_and_timing() -> (
    None
):
    a, b = World(SC, 3, 7), World(SC, 3, 7, noise_draw=1)
    assert a.receiver.d == b.receiver.d
    assert a.receiver.feet.tolist() == b.receiver.feet.tolist()
    for name in ("rng_calibration", "rng_layout", "rng_clock"):
        assert getattr(a, name).random() == getattr(b, name).random()
    for ra, rb in zip(a.move_rngs, b.move_rngs, strict=True):
        assert ra.random() == rb.random()
    assert a.rng_timing.random() != b.rng_timing.random()
    for ra, rb in zip(a.sensor_rngs, b.sensor_rngs, strict=True):
        assert ra.random() != rb.random()
    assert (
        World(SC, 3, 7, noise_draw=2).rng_timing.random() != World(SC, 3, 7, 1).rng_timing.random()
    )
    with pytest.raises(ValueError, match="noise_draw must be 0"):
        World(SC, 3, 7, noise_draw=-1)
