"""Eq. 11 orientation error: zero at target, double cover, direction, magnitude, convergence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from handover.robot.quaternion import (
    matrix_to_wxyz,
    normalize_wxyz,
    quaternion_angle_rad,
    quaternion_error,
    quaternion_multiply_wxyz,
    slerp_wxyz,
    wxyz_to_matrix,
    wxyz_to_xyzw,
    xyzw_to_wxyz,
)

finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = (
    st.tuples(finite, finite, finite, finite)
    .filter(lambda v: sum(x * x for x in v) > 1e-2)
    .map(lambda v: normalize_wxyz(np.array(v)))
)
axes = (
    st.tuples(finite, finite, finite)
    .filter(lambda v: sum(x * x for x in v) > 1e-2)
    .map(lambda v: np.array(v) / np.linalg.norm(v))
)


def exp_wxyz(axis: np.ndarray, angle: float) -> np.ndarray:
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


@given(quats)
def test_zero_at_target(q: np.ndarray) -> None:
    assert np.allclose(quaternion_error(q, q), 0.0, atol=1e-12)
    assert np.allclose(quaternion_error(q, -q), 0.0, atol=1e-12)


@given(quats, quats)
def test_same_error_for_q_and_minus_q_on_either_side(qd: np.ndarray, qc: np.ndarray) -> None:
    e = quaternion_error(qd, qc)
    if abs(float(qd @ qc)) < 1e-9:
        # Exactly half a turn apart: both directions are equally short, only the size is fixed.
        for a, b in ((-qd, qc), (qd, -qc), (-qd, -qc)):
            assert np.linalg.norm(quaternion_error(a, b)) == pytest.approx(1.0)
        return
    for a, b in ((-qd, qc), (qd, -qc), (-qd, -qc)):
        assert np.allclose(quaternion_error(a, b), e, atol=1e-12)


@given(quats, axes, st.floats(1e-3, math.pi - 1e-3))
def test_error_is_sin_half_angle_times_base_frame_axis(
    qc: np.ndarray, axis: np.ndarray, angle: float
) -> None:
    """Q_d = exp(θ a) ⊗ Q_c (rotation a by θ in the base frame) ⇒ e_o = sin(θ/2) a exactly."""
    qd = quaternion_multiply_wxyz(exp_wxyz(axis, angle), qc)
    assert np.allclose(quaternion_error(qd, qc), math.sin(angle / 2) * axis, atol=1e-9)


@given(quats, quats)
def test_magnitude_matches_rotation_angle(qd: np.ndarray, qc: np.ndarray) -> None:
    theta = (
        Rotation.from_quat(wxyz_to_xyzw(qd)) * Rotation.from_quat(wxyz_to_xyzw(qc)).inv()
    ).magnitude()
    assert np.linalg.norm(quaternion_error(qd, qc)) == pytest.approx(math.sin(theta / 2), abs=1e-9)
    assert quaternion_angle_rad(qd, qc) == pytest.approx(theta, abs=1e-6)


@given(quats, quats)
def test_is_vector_part_of_qd_times_qc_inverse(qd: np.ndarray, qc: np.ndarray) -> None:
    """The closed form of eq. 11 equals vec(Q_d ⊗ Q_c⁻¹), after the short-way flip."""
    qc_short = qc if float(qd @ qc) >= 0 else -qc
    assert np.allclose(
        quaternion_error(qd, qc), quaternion_multiply_wxyz(qd, conj(qc_short))[1:], atol=1e-12
    )


@given(quats, axes, st.floats(1e-3, 3.0))
def test_sign_agrees_with_rotation_matrix_error(
    qc: np.ndarray, axis: np.ndarray, angle: float
) -> None:
    """Chiaverini-Siciliano's matrix form ½ Σ c_i × d_i = sin θ r points the same way."""
    qd = quaternion_multiply_wxyz(exp_wxyz(axis, angle), qc)
    rc, rd = wxyz_to_matrix(qc), wxyz_to_matrix(qd)
    e_matrix = 0.5 * sum(np.cross(rc[:, i], rd[:, i]) for i in range(3))
    e_quat = quaternion_error(qd, qc)
    assert float(e_matrix @ e_quat) > 0
    assert np.allclose(np.cross(e_matrix, e_quat), 0.0, atol=1e-9)


@given(quats, axes, st.floats(0.05, 0.5))
def test_across_hemispheres_small_rotation_gives_small_error(
    qc: np.ndarray, axis: np.ndarray, angle: float
) -> None:
    """A target a small rotation away, stored in the opposite hemisphere (w of opposite sign)."""
    qd = -quaternion_multiply_wxyz(exp_wxyz(axis, angle), qc)
    assert float(qd @ qc) < 0
    e = quaternion_error(qd, qc)
    assert np.allclose(e, math.sin(angle / 2) * axis, atol=1e-9)
    # Without the flip eq. 11 would give the long way round: reversed and of size sin(π − θ/2).
    d, c = qd, qc
    naive = c[0] * d[1:] - d[0] * c[1:] - np.cross(d[1:], c[1:])
    assert float(naive @ e) < 0


@settings(max_examples=25, deadline=None)
@given(quats, quats)
def test_feedback_on_error_drives_orientation_to_target(qd: np.ndarray, q0: np.ndarray) -> None:
    """ω = k e_o in the base frame, R ← exp(ω dt) R, converges to the target (short way)."""
    rot = Rotation.from_quat(wxyz_to_xyzw(q0))
    target = Rotation.from_quat(wxyz_to_xyzw(qd))
    start_angle = (target * rot.inv()).magnitude()
    dt, k = 0.01, 10.0
    previous = start_angle
    for _ in range(1500):
        q = xyzw_to_wxyz(rot.as_quat())
        omega = k * quaternion_error(qd, q)
        rot = Rotation.from_rotvec(omega * dt) * rot
        angle = (target * rot.inv()).magnitude()
        assert angle <= previous + 1e-9  # monotone: never the long way round
        previous = angle
        if angle < 1e-4:
            break
    assert previous < 1e-4 or start_angle > math.pi - 1e-2


@given(quats)
def test_matrix_round_trip_and_scipy_order(q: np.ndarray) -> None:
    rot = wxyz_to_matrix(q)
    assert np.allclose(rot, Rotation.from_quat(wxyz_to_xyzw(q)).as_matrix(), atol=1e-12)
    back = matrix_to_wxyz(rot)
    assert back[0] >= 0
    assert abs(float(back @ q)) == pytest.approx(1.0, abs=1e-9)  # same rotation (±q)
    if q[0] > 1e-6:
        assert np.allclose(back, q, atol=1e-9)
    assert np.allclose(xyzw_to_wxyz(wxyz_to_xyzw(q)), q)


@given(quats, quats, st.floats(0.0, 1.0))
def test_slerp_moves_the_right_fraction_the_short_way(
    a: np.ndarray, b: np.ndarray, f: float
) -> None:
    mid = slerp_wxyz(a, b, f)
    total = quaternion_angle_rad(a, b)
    assert quaternion_angle_rad(a, mid) == pytest.approx(f * total, abs=1e-6)
    assert quaternion_angle_rad(mid, b) == pytest.approx((1 - f) * total, abs=1e-6)


@pytest.mark.parametrize(
    "bad",
    [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0, 0.0], [math.nan, 0, 0, 1], [0.0, 0.0, 0.0, 0.0], "wxyz"],
)
def test_invalid_quaternions_raise(bad: object) -> None:
    with pytest.raises(ValueError, match="q_"):
        quaternion_error(bad, [1.0, 0.0, 0.0, 0.0])  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        quaternion_error([1.0, 0.0, 0.0, 0.0], bad)  # type: ignore[arg-type]


def test_non_unit_inputs_are_normalised() -> None:
    qd = exp_wxyz(np.array([0.0, 0.0, 1.0]), 0.3)
    assert np.allclose(
        quaternion_error(3.0 * qd, [2.0, 0, 0, 0]), [0.0, 0.0, math.sin(0.15)], atol=1e-12
    )
