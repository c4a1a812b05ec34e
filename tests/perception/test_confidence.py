"""Eq. 3: jerk from four samples with real timestamps, the weight, and the per-hand state."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from handover.perception.confidence import (
    ConfidenceParams,
    HandConfidenceState,
    collect_jerks,
    compute_weight,
    suggest_alpha,
    third_derivative,
    update_hand_confidence,
)

H = 1.0 / 32.0  # a frame period that is exact in binary: hand-computed jerks come out exact
P0 = np.array([1.0, 0.25, 0.5])
V = np.array([0.5, -0.25, 0.125])  # m/s: a linear (zero-jerk) track


def linear(t: float) -> np.ndarray:
    return P0 + V * t


def feed(state: HandConfidenceState, times, positions, params: ConfidenceParams):
    return [
        update_hand_confidence(state, float(t), None if p is None else np.asarray(p, float), params)
        for t, p in zip(times, positions, strict=True)
    ]


# -- third_derivative -----------------------------------------------------------------------------


def test_third_derivative_of_a_cubic_with_irregular_timestamps_is_six_d() -> None:
    # p(t) = a + b t + c t² + d t³ per axis; p''' = 6 d whatever the sample spacing.
    a, b = np.array([0.3, -1.0, 2.0]), np.array([1.0, 0.5, -0.2])
    c, d = np.array([-4.0, 3.0, 0.7]), np.array([2.0, -1.0, 0.5])
    t = np.array([0.0, 0.03, 0.07, 0.12])  # uneven gaps (a dropped frame in the middle)
    values = np.array([a + b * x + c * x**2 + d * x**3 for x in t])
    np.testing.assert_allclose(third_derivative(t, values), [12.0, -6.0, 3.0], rtol=1e-9)


def test_third_derivative_hand_computed_step_on_uneven_grid() -> None:
    # values 0, 0, 0, 1 at t = 0, 1, 3, 6:
    # d1 = [0, 0, 1/3]; d2 = [0, (1/3)/5] = [0, 1/15]; d3 = (1/15)/6 = 1/90; ×3! = 1/15.
    t = np.array([0.0, 1.0, 3.0, 6.0])
    v = np.array([[0.0], [0.0], [0.0], [1.0]])
    assert third_derivative(t, v)[0] == pytest.approx(1.0 / 15.0, rel=1e-12)


def test_third_derivative_of_quadratic_is_zero() -> None:
    t = np.array([0.0, 0.04, 0.05, 0.11])
    v = np.array([[1 + 2 * x - 3 * x * x] for x in t])
    assert abs(third_derivative(t, v)[0]) < 1e-9


@settings(max_examples=60, deadline=None)
@given(
    coef=st.lists(st.floats(-5, 5), min_size=4, max_size=4),
    gaps=st.lists(st.floats(0.01, 0.1), min_size=3, max_size=3),
    t0=st.floats(0.0, 100.0),
)
def test_third_derivative_exact_on_random_cubics(coef, gaps, t0) -> None:
    a, b, c, d = coef
    t = t0 + np.concatenate([[0.0], np.cumsum(gaps)])
    # centre the polynomial on t0 so the coefficients stay well conditioned
    v = np.array([[a + b * (x - t0) + c * (x - t0) ** 2 + d * (x - t0) ** 3] for x in t])
    assert third_derivative(t, v)[0] == pytest.approx(6 * d, abs=1e-4 + 1e-6 * abs(d))


# -- compute_weight -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("jerk", "occluded", "expected"),
    [
        (0.0, False, 1.0),
        (750.0, False, 0.75),
        (1500.0, False, 0.5),
        (2999.0, False, 1.0 / 3000.0),
        (3000.0, False, 0.0),
        (4500.0, False, 0.0),  # clipped at α, not negative and not |1 - 1.5| = 0.5
        (1e9, False, 0.0),
        (-100.0, False, 1.0),  # clip(·, 0, α)
        (0.0, True, 0.0),
        (1500.0, True, 0.0),
    ],
)
def test_compute_weight_hand_computed(jerk: float, occluded: bool, expected: float) -> None:
    assert compute_weight(jerk, occluded, 3000.0) == pytest.approx(expected, abs=1e-12)


@given(j1=st.floats(0, 1e5), j2=st.floats(0, 1e5), alpha=st.floats(1.0, 1e4))
def test_compute_weight_bounded_and_non_increasing(j1: float, j2: float, alpha: float) -> None:
    lo, hi = sorted((j1, j2))
    w_lo, w_hi = compute_weight(lo, False, alpha), compute_weight(hi, False, alpha)
    assert 0.0 <= w_hi <= w_lo <= 1.0


def test_params_reject_non_positive_alpha_and_unknown_fields() -> None:
    with pytest.raises(ValidationError):
        ConfidenceParams(alpha_m_s3=0.0)
    with pytest.raises(ValidationError):
        ConfidenceParams(alpah_m_s3=1.0)  # type: ignore[call-arg]


# -- update_hand_confidence -----------------------------------------------------------------------


def test_none_position_is_occluded_with_zero_weight_and_resets_history() -> None:
    p = ConfidenceParams()
    s = HandConfidenceState()
    feed(s, [0, H, 2 * H], [linear(0), linear(H), linear(2 * H)], p)
    assert len(s.samples) == 3 and s.last_raw is not None
    c = update_hand_confidence(s, 3 * H, None, p)
    assert (c.weight, c.occluded, c.jerk_m_s3) == (0.0, True, 0.0)
    assert len(s.samples) == 0 and s.last_raw is None
    # after the reset the next three samples have no weight yet (not occluded)
    out = feed(s, [4 * H, 5 * H, 6 * H, 7 * H], [linear(k * H) for k in (4, 5, 6, 7)], p)
    assert [c.weight for c in out[:3]] == [0.0, 0.0, 0.0]
    assert not any(c.occluded for c in out)
    assert out[3].weight == pytest.approx(1.0, abs=1e-9)


def test_first_three_samples_have_zero_weight_then_linear_track_has_full_weight() -> None:
    p = ConfidenceParams()
    s = HandConfidenceState()
    out = feed(s, [k * H for k in range(6)], [linear(k * H) for k in range(6)], p)
    assert [c.weight for c in out[:3]] == [0.0, 0.0, 0.0]
    assert [c.occluded for c in out[:3]] == [False, False, False]
    for c in out[3:]:
        assert c.weight == pytest.approx(1.0, abs=1e-9)
        assert c.jerk_m_s3 == pytest.approx(0.0, abs=1e-6)


def test_identical_position_is_occluded_and_keeps_history() -> None:
    p = ConfidenceParams()
    s = HandConfidenceState()
    feed(s, [k * H for k in range(4)], [linear(k * H) for k in range(4)], p)
    c = update_hand_confidence(s, 4 * H, linear(3 * H), p)  # the tracker repeated the hand
    assert (c.weight, c.occluded) == (0.0, True)
    assert len(s.samples) == 4 and s.samples[-1][0] == 3 * H  # repeat not stored as a sample
    # the history is kept: the next real sample continues the zero-jerk track at full weight
    c = update_hand_confidence(s, 5 * H, linear(5 * H), p)
    assert not c.occluded and c.weight == pytest.approx(1.0, abs=1e-9)


def test_repeat_tolerance_boundary() -> None:
    p = ConfidenceParams(repeat_tolerance_m=1e-6)
    s = HandConfidenceState()
    update_hand_confidence(s, 0.0, P0, p)
    # within the tolerance (a float32 round trip): a repeat
    assert update_hand_confidence(s, H, P0 + np.array([5e-7, 0, 0]), p).occluded
    assert not update_hand_confidence(s, 2 * H, P0 + np.array([5e-7 + 2e-6, 0, 0]), p).occluded


def test_gap_longer_than_max_gap_restarts_history() -> None:
    p = ConfidenceParams(max_gap_s=0.2)
    s = HandConfidenceState()
    feed(s, [k * H for k in range(5)], [linear(k * H) for k in range(5)], p)
    t = 4 * H + 0.25
    c = update_hand_confidence(s, t, linear(t), p)
    assert (c.weight, c.occluded) == (0.0, False)
    assert len(s.samples) == 1


def test_gap_shorter_than_max_gap_keeps_history() -> None:
    p = ConfidenceParams(max_gap_s=0.2)
    s = HandConfidenceState()
    feed(s, [k * H for k in range(4)], [linear(k * H) for k in range(4)], p)
    t = 3 * H + 0.15  # two dropped frames' worth and more, but under the limit
    c = update_hand_confidence(s, t, linear(t), p)
    assert c.weight == pytest.approx(1.0, abs=1e-9)


def test_not_newer_timestamp_is_treated_like_a_repeat() -> None:
    p = ConfidenceParams()
    s = HandConfidenceState()
    feed(s, [k * H for k in range(4)], [linear(k * H) for k in range(4)], p)
    c = update_hand_confidence(s, 3 * H, linear(3 * H) + 0.01, p)
    assert (c.weight, c.occluded) == (0.0, True)
    assert len(s.samples) == 4


def test_single_frame_spike_jerk_sequence_hand_computed() -> None:
    # A track at constant velocity with one frame displaced by δ along x. The third forward
    # difference of the offsets (0,0,0,δ,0,0,0) over each 4-sample window is δ, −3δ, 3δ, −δ,
    # so with spacing h the jerks are δ/h³, 3δ/h³, 3δ/h³, δ/h³.
    # h = 1/32 s → 1/h³ = 32768; δ = 1/64 m → δ/h³ = 512 m/s³, 3δ/h³ = 1536 m/s³.
    alpha = 2048.0
    p = ConfidenceParams(alpha_m_s3=alpha)
    s = HandConfidenceState()
    delta = 1.0 / 64.0
    pos = [linear(k * H) + (np.array([delta, 0, 0]) if k == 6 else 0.0) for k in range(10)]
    out = feed(s, [k * H for k in range(10)], pos, p)
    jerks = [c.jerk_m_s3 for c in out[3:]]
    np.testing.assert_allclose(jerks, [0, 0, 0, 512, 1536, 1536, 512], atol=1e-6)
    weights = [c.weight for c in out[6:]]
    np.testing.assert_allclose(weights, [0.75, 0.25, 0.25, 0.75], atol=1e-9)


def test_single_frame_spike_large_enough_gives_zero_weight() -> None:
    # at 30 Hz a δ = 5 cm spike: δ/h³ = 0.05 · 27000 = 1350 → w = 0.55; 3δ/h³ = 4050 ≥ α → 0
    p = ConfidenceParams(alpha_m_s3=3000.0)
    s = HandConfidenceState()
    h = 1.0 / 30.0
    pos = [P0 + np.array([1e-3 * k, 0, 0.05 if k == 4 else 0.0]) for k in range(8)]
    out = feed(s, [k * h for k in range(8)], pos, p)
    assert out[4].jerk_m_s3 == pytest.approx(1350.0, rel=1e-3)
    assert out[4].weight == pytest.approx(0.55, abs=1e-3)
    assert out[5].weight == 0.0 and out[6].weight == 0.0
    assert out[7].weight == pytest.approx(0.55, abs=1e-3)


def test_smoothing_blends_with_previous_stored_sample() -> None:
    p = ConfidenceParams(smoothing=0.5)
    s = HandConfidenceState()
    update_hand_confidence(s, 0.0, np.zeros(3), p)
    update_hand_confidence(s, H, np.ones(3), p)
    update_hand_confidence(s, 2 * H, np.ones(3) * 2, p)
    stored = [x for _, x in s.samples]
    np.testing.assert_allclose(stored, [[0, 0, 0], [0.5] * 3, [1.25] * 3])
    # the raw (not the smoothed) value is what a repeat is compared against
    assert update_hand_confidence(s, 3 * H, np.ones(3) * 2, p).occluded


# -- collect_jerks / suggest_alpha ----------------------------------------------------------------


def test_collect_jerks_counts_windows_and_resets_on_nan() -> None:
    t = np.arange(12) * H
    pos = np.array([linear(x) for x in t])
    pos[5] = np.nan  # no hand in frame 5
    j = collect_jerks(t, pos, ConfidenceParams())
    # frames 0-4: windows complete at 3, 4 (2); after the reset frames 6-11: at 9, 10, 11 (3)
    assert j.shape == (5,)
    np.testing.assert_allclose(j, 0.0, atol=1e-6)


def test_collect_jerks_is_not_clipped_by_alpha() -> None:
    t = np.arange(8) * H
    d = 2000.0  # p = d t³ per axis → jerk norm 6 d √3, far above α = 3000
    pos = np.array([[d * x**3] * 3 for x in t])
    j = collect_jerks(t, pos, ConfidenceParams(alpha_m_s3=3000.0))
    np.testing.assert_allclose(j, 6 * d * np.sqrt(3), rtol=1e-6)


def test_suggest_alpha_hand_computed() -> None:
    jerks = np.arange(1.0, 101.0)  # 1..100
    # numpy's linear quantile: position 0.99·99 = 98.01 → 99 + 0.01·(100 − 99) = 99.01
    assert suggest_alpha(jerks, 0.99, 0.5) == pytest.approx(198.02, rel=1e-12)
    assert suggest_alpha(jerks, 0.5, 0.0) == pytest.approx(50.5, rel=1e-12)
    assert suggest_alpha(jerks, 0.9, 0.75) == pytest.approx(90.1 * 4, rel=1e-12)


def test_suggest_alpha_keeps_clean_frames_above_threshold() -> None:
    rng = np.random.default_rng(3)
    jerks = np.abs(rng.normal(0.0, 400.0, 5000))
    alpha = suggest_alpha(jerks, 0.99, 0.5)
    w = np.array([compute_weight(j, False, alpha) for j in jerks])
    assert np.mean(w > 0.5) == pytest.approx(0.99, abs=0.003)


def test_suggest_alpha_rejects_too_few_samples_and_bad_arguments() -> None:
    with pytest.raises(ValueError, match="at least 30"):
        suggest_alpha(np.ones(29))
    suggest_alpha(np.ones(30))  # 30 is enough
    for q, th in ((1.0, 0.5), (0.0, 0.5), (0.99, 1.0), (0.99, -0.1)):
        with pytest.raises(ValueError, match="quantile"):
            suggest_alpha(np.ones(50), q, th)


@pytest.mark.parametrize("seed", range(5))
def test_the_jerk_is_third_derivatives_norm_to_the_last_bit(seed: int) -> None:
    # update_hand_confidence does the arithmetic in Python floats for speed: it must give
    # exactly what the array formula gives, on uneven timestamps and noisy tracks
    rng = np.random.default_rng(seed)
    params = ConfidenceParams(alpha_m_s3=1e12)
    state = HandConfidenceState()
    t = 1e9 + np.cumsum(rng.uniform(0.02, 0.05, 200))  # large epoch times, as the fusion's
    x = np.cumsum(rng.normal(0.0, 0.01, (200, 3)), axis=0) + rng.uniform(-2, 2, 3)
    checked = 0
    for k in range(200):
        c = update_hand_confidence(state, float(t[k]), x[k], params)
        if k >= 3:
            ref = float(np.linalg.norm(third_derivative(t[k - 3 : k + 1], x[k - 3 : k + 1])))
            assert c.jerk_m_s3 == ref
            checked += 1
    assert checked == 197
