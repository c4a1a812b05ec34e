"""Paper eq. 12-17: where the grippers go for the receiver's hands."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from handover.planning.location import compute_handover_location, yaw_of_direction

L_H, L_V = 0.45, 0.25
LEFT_HAND = np.array([0.7, -0.15, 0.4])  # the receiver's left hand is on the robot's right
RIGHT_HAND = np.array([0.7, 0.15, 0.4])


def test_palms_down_hand_computed() -> None:
    loc = compute_handover_location(LEFT_HAND, RIGHT_HAND, "down", L_H, L_V)
    # centre (0.7, 0, 0.4); d = +y; o = 0.1·(k × d) = 0.1·(−1, 0, 0)
    np.testing.assert_allclose(loc.hands_centre_in_robot_m, [0.7, 0.0, 0.4])
    np.testing.assert_allclose(loc.d_xy, [0.0, 1.0, 0.0])
    # left gripper = centre + d·l_h/2 + o = (0.6, 0.225, 0.4); right = centre − d·l_h/2 + o
    np.testing.assert_allclose(loc.left_gripper_in_robot_m, [0.6, 0.225, 0.4], atol=1e-12)
    np.testing.assert_allclose(loc.right_gripper_in_robot_m, [0.6, -0.225, 0.4], atol=1e-12)
    assert loc.mode == "down"


def test_palms_up_adds_l_v_vertically() -> None:
    loc = compute_handover_location(LEFT_HAND, RIGHT_HAND, "up", L_H, L_V)
    np.testing.assert_allclose(loc.left_gripper_in_robot_m, [0.6, 0.225, 0.65], atol=1e-12)
    np.testing.assert_allclose(loc.right_gripper_in_robot_m, [0.6, -0.225, 0.65], atol=1e-12)
    assert loc.mode == "up"


def test_yawed_hands_hand_computed() -> None:
    # d = (−0.1, 0.3, 0)/√0.1 = (−0.316228, 0.948683, 0); o = 0.1·(−d_y, d_x, 0)
    # left = (0.7, 0, 0.4) + 0.225·d + o = (0.7 − 0.0711512 − 0.0948683, 0.2134537 − 0.0316228)
    loc = compute_handover_location([0.75, -0.15, 0.4], [0.65, 0.15, 0.4], "down", L_H, L_V)
    np.testing.assert_allclose(loc.d_xy, [-0.3162278, 0.9486833, 0.0], atol=1e-7)
    np.testing.assert_allclose(loc.left_gripper_in_robot_m, [0.5339805, 0.1818309, 0.4], atol=1e-7)
    np.testing.assert_allclose(
        loc.right_gripper_in_robot_m, [0.6762829, -0.2450765, 0.4], atol=1e-7
    )


def test_tilted_hands_line_keeps_grippers_l_h_apart_and_level() -> None:
    # z differs by 0.1 m: d = (0, 0.3, 0.1)/0.316; d_xy renormalised to (0, 1, 0)
    loc = compute_handover_location([0.7, -0.15, 0.35], [0.7, 0.15, 0.45], "down", L_H, L_V)
    np.testing.assert_allclose(loc.d_xy, [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(loc.left_gripper_in_robot_m, [0.6, 0.225, 0.4], atol=1e-12)
    np.testing.assert_allclose(loc.right_gripper_in_robot_m, [0.6, -0.225, 0.4], atol=1e-12)
    gap = np.linalg.norm(loc.left_gripper_in_robot_m - loc.right_gripper_in_robot_m)
    assert gap == pytest.approx(L_H, abs=1e-12)


def test_offset_parameter() -> None:
    loc = compute_handover_location(LEFT_HAND, RIGHT_HAND, "down", L_H, L_V, offset_m=0.0)
    np.testing.assert_allclose(loc.left_gripper_in_robot_m, [0.7, 0.225, 0.4], atol=1e-12)
    loc = compute_handover_location(LEFT_HAND, RIGHT_HAND, "down", L_H, L_V, offset_m=0.25)
    np.testing.assert_allclose(loc.left_gripper_in_robot_m, [0.45, 0.225, 0.4], atol=1e-12)


@pytest.mark.parametrize(
    ("left", "right", "match"),
    [
        ((0.7, 0.0, 0.4), (0.7, 0.0, 0.4), "coincide"),
        ((0.7, 0.0, 0.4), (0.7, 0.0, 0.4 + 1e-7), "coincide"),
        ((0.7, 0.0, 0.3), (0.7, 0.0, 0.5), "vertically"),
    ],
)
def test_degenerate_hands_raise(left, right, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        compute_handover_location(np.array(left), np.array(right), "down", L_H, L_V)


@pytest.mark.parametrize("mode", ["sideways", "unknown", "", "UP"])
def test_bad_mode_raises(mode: str) -> None:
    with pytest.raises(ValueError, match="palm mode"):
        compute_handover_location(LEFT_HAND, RIGHT_HAND, mode, L_H, L_V)  # type: ignore[arg-type]


coord = st.floats(-1.0, 1.0, allow_nan=False)


@given(
    lh=st.tuples(coord, coord, coord),
    rh=st.tuples(coord, coord, coord),
    mode=st.sampled_from(["up", "down"]),
)
def test_location_invariants(lh, rh, mode) -> None:
    left, right = np.array(lh), np.array(rh)
    assume(np.linalg.norm((right - left)[:2]) > 1e-3)
    loc = compute_handover_location(left, right, mode, L_H, L_V)
    gl, gr = loc.left_gripper_in_robot_m, loc.right_gripper_in_robot_m
    assert np.linalg.norm(gl - gr) == pytest.approx(L_H, abs=1e-9)
    assert gl[2] == pytest.approx(gr[2], abs=1e-12)
    lift = L_V if mode == "up" else 0.0
    mid = 0.5 * (gl + gr)
    offset = 0.1 * np.cross([0.0, 0.0, 1.0], loc.d_xy)
    np.testing.assert_allclose(mid, 0.5 * (left + right) + offset + [0, 0, lift], atol=1e-9)
    # the grippers' line follows d_xy, from right to left gripper
    np.testing.assert_allclose((gl - gr) / L_H, loc.d_xy, atol=1e-9)
    assert loc.d_xy[2] == 0.0 and np.linalg.norm(loc.d_xy) == pytest.approx(1.0)
    assert float(np.dot(loc.d_xy, right - left)) > 0


@pytest.mark.parametrize(
    ("d", "yaw"),
    [
        ((0.0, 1.0, 0.0), 0.0),
        ((-1.0, 0.0, 0.0), np.pi / 2),  # +y turned +90° about z is −x
        ((1.0, 0.0, 0.0), -np.pi / 2),
        ((0.0, -1.0, 0.0), np.pi),
        ((-1 / np.sqrt(2), 1 / np.sqrt(2), 0.0), np.pi / 4),
    ],
)
def test_yaw_of_direction_hand_computed(d, yaw: float) -> None:
    got = yaw_of_direction(np.array(d))
    assert np.angle(np.exp(1j * (got - yaw))) == pytest.approx(0.0, abs=1e-12)  # mod 2π (±π)


@given(yaw=st.floats(-3.1, 3.1))
def test_yaw_of_direction_inverts_the_rotation_of_plus_y(yaw: float) -> None:
    d = np.array([-np.sin(yaw), np.cos(yaw), 0.0])  # R_z(yaw) · (0, 1, 0)
    assert yaw_of_direction(d) == pytest.approx(yaw, abs=1e-9)
