"""Each sensor's hand offset from the consensus (handover.perception.align), and its use in the
fusion: learned while sensors see a hand together, it keeps the fused hand on the consensus when
the others lose it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handover.perception.align import (
    AlignParams,
    HandOffsetState,
    applied_offset,
    shift_hand_offsets,
    update_hand_offsets,
)
from handover.perception.fusion import FusionParams

from .test_fusion import LAT, T0, engine, frame

DT = 1.0 / 30.0
HAND = np.array([1.0, 0.2, 0.5])


def _co_observe(
    st: HandOffsetState,
    offsets: list[np.ndarray],
    seconds: float,
    params: AlignParams,
    *,
    rng: np.random.Generator | None = None,
    phase_s: float = 0.01,
    t0: float = 0.0,
) -> float:
    """Every sensor sees the still ``HAND`` plus its own offset (and white noise), at 30 Hz,
    sensor k ``k · phase_s`` after sensor 0. Returns the time of the last frame."""
    t = t0
    for n in range(round(seconds / DT)):
        t = t0 + n * DT
        for k, o in enumerate(offsets):
            noise = rng.normal(0.0, 0.002, 3) if rng is not None else 0.0
            update_hand_offsets(st, k, t + k * phase_s, HAND + o + noise, True, params)
    return t


def test_two_sensors_learn_half_their_disagreement_each_and_sum_to_zero() -> None:
    p = AlignParams()
    st = HandOffsetState(2)
    a, b = np.array([0.02, -0.01, 0.0]), np.array([-0.02, 0.0, 0.01])
    t = _co_observe(st, [a, b], 10.0, p, rng=np.random.default_rng(0))
    half = (a - b) / 2
    # 10 s of co-observation: most of the way there. Not all: the offset is modelled as
    # changing over hold_s (10 s), so the estimate keeps weighing in its zero-mean prior
    # (steady state ≈ 80 % of a constant offset with the default noise figures).
    for k, want in ((0, half), (1, -half)):
        got = applied_offset(st, k, t, p)
        cos = float(got @ want) / (np.linalg.norm(got) * np.linalg.norm(want))
        assert cos > 0.97
        assert 0.6 < np.linalg.norm(got) / np.linalg.norm(want) < 1.0
    total = applied_offset(st, 0, t, p) + applied_offset(st, 1, t, p)
    assert np.linalg.norm(total) < 0.002
    assert st.variance_m2[0] < 0.5 * p.bias_sigma_m**2 / 2  # below half its prior


def test_the_corrected_reading_stays_on_the_consensus_when_the_other_sensor_is_lost() -> None:
    p = AlignParams()
    st = HandOffsetState(2)
    a, b = np.array([0.03, 0.0, 0.0]), np.array([-0.03, 0.0, 0.0])
    t = _co_observe(st, [a, b], 5.0, p)
    consensus = HAND + (a + b) / 2
    jump_raw = np.linalg.norm(HAND + a - consensus)
    # sensor 1 gone: sensor 0 alone, one frame later
    t1 = t + DT
    update_hand_offsets(st, 1, t1, None, False, p)
    assert not update_hand_offsets(st, 0, t1, HAND + a, True, p)  # nobody to learn against
    jump = np.linalg.norm(HAND + a - applied_offset(st, 0, t1, p) - consensus)
    assert jump < 0.35 * jump_raw  # 5 s together: ~73 % of the offset learned


def test_nothing_is_learned_alone_or_from_unconfident_or_unsynchronised_partners() -> None:
    p = AlignParams()
    st = HandOffsetState(2)
    for n in range(60):
        assert not update_hand_offsets(st, 0, n * DT, HAND, True, p)  # alone
    np.testing.assert_array_equal(applied_offset(st, 0, 2.0, p), np.zeros(3))
    st = HandOffsetState(2)
    for n in range(60):
        update_hand_offsets(st, 1, n * DT, HAND + 0.02, False, p)  # partner not confident
        assert not update_hand_offsets(st, 0, n * DT + 0.01, HAND, True, p)
    st = HandOffsetState(2)
    for n in range(60):
        update_hand_offsets(st, 1, n * DT, HAND + 0.02, True, p)
        # frames further apart than max_frame_gap_s bracket nothing
        t = n * (p.max_frame_gap_s + 0.01) + 0.005
        assert not update_hand_offsets(st, 0, t, HAND, True, p)


def test_a_gross_residual_is_a_tracking_error_not_an_offset() -> None:
    p = AlignParams()
    st = HandOffsetState(2)
    far = np.array([2.5 * p.gate_m, 0.0, 0.0])  # residual to the pair's mean: 1.25 gate
    for n in range(60):
        update_hand_offsets(st, 1, n * DT, HAND + far, True, p)
        assert not update_hand_offsets(st, 0, n * DT + 0.01, HAND, True, p)
    assert not math.isfinite(st.t_s[0])


@pytest.mark.parametrize("gap_s", [0.0, 0.011, 0.022])
def test_a_moving_hand_learns_the_offset_not_the_motion_between_frames(gap_s: float) -> None:
    """1 m/s along x; sensor 0 sees the hand 1 cm up in z, and its frames are ``gap_s`` after
    sensor 1's (22 ms: 2.2 cm of motion). Each is compared at the other's moment, so what is
    learned is the 1 cm in z (half each), not the motion in x."""
    p = AlignParams()
    st = HandOffsetState(2)
    learned = 0
    for n in range(90):
        t = n * DT
        update_hand_offsets(st, 1, t, HAND + np.array([t, 0.0, 0.0]), True, p)
        tt = t + gap_s
        learned += update_hand_offsets(st, 0, tt, HAND + np.array([tt, 0.0, 0.01]), True, p)
    assert learned >= 88
    for k, sign in ((0, 1.0), (1, -1.0)):
        got = applied_offset(st, k, 3.0, p)
        assert abs(got[0]) < 1e-3 and abs(got[1]) < 1e-9  # no motion learned as offset
        assert 0.6 < sign * got[2] / 0.005 < 1.0  # most of the way to half the 1 cm


def test_a_late_frame_is_still_compared_at_its_own_moment() -> None:
    """Sensor 1's frame taken before sensor 0's but fed after it: sensor 1 brackets it with
    its own next frame, or sensor 0 finds it as the other's frame before the last."""
    p = AlignParams()
    st = HandOffsetState(2)
    v = np.array([1.0, 0.0, 0.0])
    learned = [0, 0]
    for n in range(150):
        t = n * DT
        learned[0] += update_hand_offsets(st, 0, t + 0.02, HAND + v * (t + 0.02), True, p)
        learned[1] += update_hand_offsets(st, 1, t, HAND + v * t + 0.01, True, p)  # fed late
    assert min(learned) >= 145  # both, every frame but the first
    got = applied_offset(st, 1, 5.0, p)
    assert np.all(got > 0.6 * 0.005) and np.all(got < 0.005 + 1e-9)  # toward half the 1 cm
    np.testing.assert_allclose(applied_offset(st, 0, 5.0, p), -got, atol=1e-3)


def test_a_sensor_whose_calibration_promises_more_error_is_moved_onto_the_other() -> None:
    """Sensor 1's calibration promises 5 cm per axis at the hand, sensor 0's nothing: the
    consensus is 91 % sensor 0's reading (shares 1/15.4² : 1/(15.4² + 50²) mm⁻²), so sensor 1
    learns nearly the whole disagreement and sensor 0 a tenth of it."""
    p = AlignParams()
    st = HandOffsetState(2)
    d = np.array([0.0, 0.03, 0.0])
    for n in range(300):
        t = n * DT
        update_hand_offsets(st, 0, t, HAND, True, p, 0.0)
        update_hand_offsets(st, 1, t + 0.01, HAND + d, True, p, 0.05**2)
    o0, o1 = applied_offset(st, 0, t, p), applied_offset(st, 1, t, p)
    assert -0.15 < o0[1] / d[1] < 0.0
    assert 0.6 < o1[1] / d[1] < 1.0
    assert o1[1] > 5 * abs(o0[1])


def test_a_learned_offset_fades_with_hold_s() -> None:
    p = AlignParams(hold_s=4.0)
    st = HandOffsetState(2)
    t = _co_observe(st, [np.array([0.02, 0.0, 0.0]), np.zeros(3)], 5.0, p)
    now = applied_offset(st, 0, t, p)
    later = applied_offset(st, 0, t + p.hold_s, p)
    np.testing.assert_allclose(later, now * math.exp(-1.0), rtol=1e-9)


def test_reset_forgets_one_sensor() -> None:
    p = AlignParams()
    st = HandOffsetState(2)
    t = _co_observe(st, [np.array([0.02, 0.0, 0.0]), np.zeros(3)], 3.0, p)
    st.reset(0)
    np.testing.assert_array_equal(applied_offset(st, 0, t, p), np.zeros(3))
    assert np.linalg.norm(applied_offset(st, 1, t, p)) > 0.003


def test_three_sensors_learn_against_the_mean_of_all() -> None:
    p = AlignParams()
    st = HandOffsetState(3)
    offs = [np.array([0.03, 0.0, 0.0]), np.zeros(3), np.array([-0.03, 0.0, 0.0])]
    t = _co_observe(st, offs, 10.0, p, phase_s=0.005)
    got = np.array([applied_offset(st, k, t, p) for k in range(3)])
    assert abs(got[1, 0]) < 0.001 and np.abs(got[:, 1:]).max() < 0.001
    for k, want in ((0, 0.03), (2, -0.03)):
        assert 0.6 < got[k, 0] / want < 1.0  # most of the way (see the two-sensor test)


@pytest.mark.parametrize("n_sensors", [2, 3])
def test_a_shift_is_what_learning_through_the_new_mapping_would_have_given(n_sensors: int) -> None:
    """Sensor 1 reads the hand ``knock`` off (a mapping error) beside its view-dependent
    offset; the mapping is then corrected by ``-knock``. Carrying the offsets across gives
    each sensor's offset as learned with the right mapping from the start, and the two go on
    alike."""
    p = AlignParams()
    rng = np.random.default_rng(3)
    view = [rng.normal(0.0, 0.015, 3) for _ in range(n_sensors)]
    knock = np.array([0.04, -0.03, 0.02])
    knocked = [v + (knock if k == 1 else 0.0) for k, v in enumerate(view)]
    shifted, straight = HandOffsetState(n_sensors), HandOffsetState(n_sensors)
    t = _co_observe(shifted, knocked, 4.0, p, phase_s=0.005)
    _co_observe(straight, view, 4.0, p, phase_s=0.005)
    assert np.linalg.norm(applied_offset(shifted, 1, t, p) - applied_offset(straight, 1, t, p)) > (
        0.01
    )
    shift_hand_offsets(shifted, 1, -knock, p)
    for k in range(n_sensors):
        np.testing.assert_allclose(
            applied_offset(shifted, k, t, p), applied_offset(straight, k, t, p), atol=1e-12
        )
    # the recent readings moved too: both go on learning alike from the corrected readings
    t_next = t + DT
    t = _co_observe(shifted, view, 2.0, p, phase_s=0.005, t0=t_next)
    _co_observe(straight, view, 2.0, p, phase_s=0.005, t0=t_next)
    for k in range(n_sensors):
        np.testing.assert_allclose(
            applied_offset(shifted, k, t, p), applied_offset(straight, k, t, p), atol=1e-12
        )


def test_a_shift_moves_nothing_that_was_never_learned() -> None:
    p = AlignParams()
    st = HandOffsetState(2)
    shift_hand_offsets(st, 1, np.array([0.05, 0.0, 0.0]), p)
    np.testing.assert_array_equal(st.offset_m, np.zeros((2, 3)))
    assert list(st.learned_fraction) == [0.0, 0.0]


def test_the_learned_fraction_is_the_estimate_of_a_common_residual_of_one() -> None:
    """It is the filter run on a constant residual: with ±0.5 m offsets (inside no gate, so
    through the filter directly) sensor 0's estimate over its residual is the fraction."""
    p = AlignParams(gate_m=10.0)
    st = HandOffsetState(2)
    t = _co_observe(st, [np.array([0.5, 0.0, 0.0]), np.array([-0.5, 0.0, 0.0])], 3.0, p)
    assert 0.3 < st.learned_fraction[0] < 1.0
    assert st.offset_m[0, 0] == pytest.approx(0.5 * st.learned_fraction[0], rel=1e-12)
    assert applied_offset(st, 0, t, p)[0] == pytest.approx(st.offset_m[0, 0])


# -- in the fusion ----------------------------------------------------------------------------


H = 33_333_333  # 30 Hz


def _still_pair_then_bottom_lost(method: str, align: bool) -> tuple[np.ndarray, np.ndarray]:
    """top sees the left hand 2 cm to +x of where bottom sees it, both still, for 4 s; then
    bottom loses the body. Returns the fused left hand just before and just after."""
    eng = engine(method, align={"enabled": align})
    hand = np.array([1.0, 0.25, 0.5])
    rng = np.random.default_rng(1)  # 1 mm jitter: a bit-identical hand is the SDK repeating
    before = after = None
    n = 120
    for k in range(n + 3):
        t = T0 + k * H
        top = hand + np.array([0.01, 0.0, 0.0]) + rng.normal(0.0, 0.001, 3)
        out = eng.on_frame(frame("top", k, t, top), t + LAT)
        tb = t + H // 3
        seen = k < n
        bottom = hand - np.array([0.01, 0.0, 0.0]) + rng.normal(0.0, 0.001, 3)
        out = eng.on_frame(frame("bottom", k, tb, bottom, body=seen), tb + LAT)
        assert out is not None
        if k == n - 1:
            before = out.left.position_in_robot_m.copy()
        after = out.left.position_in_robot_m.copy()
    assert before is not None and after is not None
    return before, after


@pytest.mark.parametrize("method", ["weighted", "kalman", "average"])
def test_the_fused_hand_does_not_jump_when_one_sensor_loses_it(method: str) -> None:
    b0, a0 = _still_pair_then_bottom_lost(method, align=False)
    b1, a1 = _still_pair_then_bottom_lost(method, align=True)
    if method != "average":  # average keeps the lost sensor's last value: no jump either way
        assert np.linalg.norm(a0 - b0) > 0.008  # without: the top sensor's +1 cm
        assert np.linalg.norm(a1 - b1) < 0.4 * np.linalg.norm(a0 - b0)
    np.testing.assert_allclose(b1, [1.0, 0.25, 0.5], atol=0.003)  # still the consensus


def test_a_single_sensor_method_never_uses_another_sensor() -> None:
    _, a0 = _still_pair_then_bottom_lost("top", align=False)
    _, a1 = _still_pair_then_bottom_lost("top", align=True)
    np.testing.assert_array_equal(a0, a1)


def test_align_is_in_the_fusion_settings_and_validated() -> None:
    assert FusionParams().align.enabled
    with pytest.raises(ValueError, match="hold_s"):
        FusionParams.model_validate({"align": {"hold_s": 0.0}})
    with pytest.raises(ValueError, match="extra"):
        FusionParams.model_validate({"align": {"hold": 1.0}})
