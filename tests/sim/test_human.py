"""The simulated receiver: anthropometry, where the hands are, palms, the mid-way move.

Every test runs on both ways of assembling the joints (the ``joints_path`` fixture): numpy, the
specification, and :mod:`handover._fastgeom`, which the simulation takes when it is built.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from handover.k4abt import NUM_JOINTS, Joint
from handover.perception.palm import compute_palm_normal
from handover.sim import geometry
from handover.sim.human import ReceiverDraw, ReceiverModel, draw_receiver, min_jerk
from handover.sim.scenario import load_scenario

SC = load_scenario("default")
ZERO3 = ((0.0, 0.0, 0.0),) * 3


@pytest.fixture(autouse=True, params=["numpy", "compiled"])
def joints_path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    if request.param == "numpy":
        monkeypatch.setattr(geometry, "_compiled", None)
    elif not geometry.compiled_geometry():
        pytest.skip("handover._fastgeom is not built")
    return str(request.param)


def quiet(**kw) -> ReceiverDraw:
    """A hand-made receiver without sway, wander or tremor (every value chosen here)."""
    base = dict(
        height_m=1.75,
        step_height_m=0.30,
        feet_x_m=1.45,
        hands_height_m=1.45,
        hands_reach_m=0.35,
        hands_spacing_m=0.30,
        hands_lateral_m=0.02,
        hands_yaw_rad=0.1,
        palm="down",
        sway_amp_m=(0.0, 0.0),
        sway_freq_hz=(0.3, 0.3),
        sway_phase=(0.0, 0.0),
        tremor_amp_m=0.0,
        tremor_freq_hz=10.0,
        tremor_phase=(0.0, 0.0, 0.0),
        wander_amp_m=ZERO3,
        wander_freq_hz=((0.2,) * 3,) * 3,
        wander_phase=ZERO3,
        raise_s=0.5,
        move_after_s=None,
        move_duration_s=0.8,
        move_delta_m=(0.0, 0.0, 0.0),
    )
    base.update(kw)
    return ReceiverDraw(**base)  # type: ignore[arg-type]


def model(d: ReceiverDraw, seed: int = 0) -> ReceiverModel:
    return ReceiverModel(d, np.random.default_rng(seed))


def drawn(experiment: int, seed: int) -> ReceiverModel:
    rng = np.random.default_rng(seed)
    return ReceiverModel(draw_receiver(SC, experiment, 1.45, rng), rng)


def segment_errors(m: ReceiverModel, t: float) -> list[float]:
    P, _ = m.joints(t)
    out = []
    for s in ("LEFT", "RIGHT"):
        sh, el, wr = (P[Joint[f"{n}_{s}"]] for n in ("SHOULDER", "ELBOW", "WRIST"))
        out += [
            float(np.linalg.norm(sh - el)) - 0.186 * m.H,
            float(np.linalg.norm(el - wr)) - 0.146 * m.H,
        ]
    return out


# -- anthropometry --------------------------------------------------------------------------------


@pytest.mark.parametrize("t", [0.0, 0.2, 0.5, 1.0, 2.5])
def test_arm_segments_have_their_anthropometric_lengths(t: float) -> None:
    m = model(quiet())
    assert m.l_upper == pytest.approx(0.186 * 1.75) and m.l_fore == pytest.approx(0.146 * 1.75)
    assert max(abs(e) for e in segment_errors(m, t)) < 1e-9


@pytest.mark.parametrize("experiment", [1, 3])
@pytest.mark.parametrize("seed", range(4))
def test_arm_segments_of_drawn_receivers(experiment: int, seed: int) -> None:
    m = drawn(experiment, seed)
    m.start_handover(0.3)
    for t in (0.0, 0.3, 1.0, 2.0):
        assert max(abs(e) for e in segment_errors(m, t)) < 1e-9


def test_arm_segments_when_the_hands_are_low_for_a_tall_receiver() -> None:
    # the build of World(default, experiment 4, seed 17): H 1.858 m on a 0.444 m step, hands
    # 1.222 m high and 0.443 m ahead of the shoulders (without its sway and wander)
    m = model(
        quiet(
            height_m=1.858,
            step_height_m=0.444,
            hands_height_m=1.222,
            hands_reach_m=0.4427,
            palm="up",
        )
    )
    assert max(abs(e) for e in segment_errors(m, 2.0)) < 1e-9


# -- the hands ------------------------------------------------------------------------------------


def test_hands_at_the_requested_centre_spacing_and_yaw_after_raise() -> None:
    m = model(quiet())
    # centre = (feet_x − reach, lateral, height) = (1.10, 0.02, 1.45); d = (−sin ψ, cos ψ, 0)
    d = np.array([-np.sin(0.1), np.cos(0.1), 0.0])
    for t in (0.5, 0.8, 3.0):
        left, right = m.true_hands(t)
        np.testing.assert_allclose(0.5 * (left + right), [1.10, 0.02, 1.45], atol=1e-12)
        np.testing.assert_allclose(right - left, 0.30 * d, atol=1e-12)
    P, _ = m.joints(3.0)
    np.testing.assert_allclose(P[Joint.HAND_LEFT], m.true_hands(3.0)[0], atol=1e-12)
    np.testing.assert_allclose(P[Joint.HAND_RIGHT], m.true_hands(3.0)[1], atol=1e-12)


def test_hands_start_beside_the_hips_and_rise_with_min_jerk() -> None:
    m = model(quiet())
    d = np.array([-np.sin(0.1), np.cos(0.1), 0.0])
    hip = np.array([1.45, 0.0, 0.30 + 0.5 * 1.75])
    left0, right0 = m.true_hands(0.0)
    np.testing.assert_allclose(left0, hip - 0.15 * d, atol=1e-12)
    np.testing.assert_allclose(right0, hip + 0.15 * d, atol=1e-12)
    left_end = np.array([1.10, 0.02, 1.45]) - 0.15 * d
    # half-way in time is half-way in position (min-jerk is symmetric)
    np.testing.assert_allclose(m.true_hands(0.25)[0], 0.5 * (left0 + left_end), atol=1e-12)


def test_with_sway_and_tremor_the_hands_centre_is_hands_centre() -> None:
    m = drawn(1, 5)
    assert m.d.tremor_amp_m > 0 and m.d.sway_amp_m[0] > 0
    for t in (0.6, 1.3, 4.2):
        left, right = m.true_hands(t)
        np.testing.assert_allclose(0.5 * (left + right), m.hands_centre(t), atol=1e-12)
        # tremor moves each hand but only by its amplitude (per axis)
        assert np.linalg.norm(right - left) == pytest.approx(
            m.d.hands_spacing_m, abs=2 * np.sqrt(3) * m.d.tremor_amp_m
        )
    # sway + wander keep the centre near where it was asked for
    t = np.linspace(0.5, 10.0, 200)
    dev = np.array([m.hands_centre(x) - m.hands_centre0 for x in t])
    assert np.abs(dev).max() < 0.05 and np.abs(dev).max() > 0.002


@pytest.mark.parametrize(("experiment", "palm"), [(1, "down"), (2, "up"), (3, "down"), (4, "up")])
@pytest.mark.parametrize("seed", [0, 1])
def test_palm_normals_match_the_drawn_palm_mode(experiment: int, palm: str, seed: int) -> None:
    m = drawn(experiment, seed)
    assert m.d.palm == palm == m.true_palm_mode()
    P, _ = m.joints(1.0)
    for side in ("left", "right"):
        n = compute_palm_normal(P, side)  # type: ignore[arg-type]
        assert n is not None
        assert n[2] > 0.35 if palm == "up" else n[2] < -0.35


def test_joints_are_above_the_floor_with_unit_orientations() -> None:
    m = drawn(2, 3)
    P, Q = m.joints(1.0)
    assert P.shape == (NUM_JOINTS, 3) and Q.shape == (NUM_JOINTS, 4)
    assert np.all(P[:, 2] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(Q, axis=1), 1.0, atol=1e-9)
    # feet on the step, head near the top of a body of height H standing on it
    assert P[Joint.FOOT_LEFT, 2] == pytest.approx(m.s, abs=1e-9)
    assert P[Joint.HEAD, 2] == pytest.approx(m.s + 0.92 * m.H, abs=0.1 * m.H)


# -- the mid-way move -----------------------------------------------------------------------------


def test_mid_way_move_follows_the_min_jerk_profile_after_the_handover_starts() -> None:
    delta = (0.1, 0.02, -0.05)
    m = model(quiet(move_after_s=0.4, move_duration_s=0.8, move_delta_m=delta))
    c0 = np.array([1.10, 0.02, 1.45])
    np.testing.assert_allclose(m.hands_centre(5.0), c0, atol=1e-12)  # no start yet: no move
    m.start_handover(2.0)
    m.start_handover(3.0)  # only the first call counts
    for t, frac in (
        (2.0, 0.0),
        (2.3, 0.0),
        (2.4, 0.0),
        (2.8, 0.5),
        (3.0, min_jerk(0.75)),
        (3.2, 1.0),
        (9.0, 1.0),
    ):
        np.testing.assert_allclose(m.hands_centre(t), c0 + frac * np.array(delta), atol=1e-12)


def test_moves_are_drawn_only_for_experiments_3_and_4_within_the_ranges() -> None:
    mv = SC.move
    for e in (1, 2):
        for seed in range(3):
            assert drawn(e, seed).d.move_after_s is None
    for e in (3, 4):
        for seed in range(5):
            d = drawn(e, seed).d
            assert d.move_after_s is not None and mv.after_s.lo <= d.move_after_s <= mv.after_s.hi
            assert mv.duration_s.lo <= d.move_duration_s <= mv.duration_s.hi
            dx, dy, dz = d.move_delta_m
            assert mv.dx_m.lo <= abs(dx) <= mv.dx_m.hi
            assert mv.dy_m.lo <= dy <= mv.dy_m.hi
            assert mv.dz_m.lo <= abs(dz) <= mv.dz_m.hi


def test_drawn_values_are_inside_the_scenario_ranges() -> None:
    r = SC.receiver
    for e in (1, 2, 3, 4):
        hh = SC.experiment(e).hands_height_m
        for seed in range(5):
            d = drawn(e, seed).d
            assert r.height_m.lo <= d.height_m <= r.height_m.hi
            assert r.step_height_m.lo <= d.step_height_m <= r.step_height_m.hi
            assert hh.lo <= d.hands_height_m <= hh.hi
            assert r.hands_spacing_m.lo <= d.hands_spacing_m <= r.hands_spacing_m.hi
            assert r.hands_yaw_rad.lo <= d.hands_yaw_rad <= r.hands_yaw_rad.hi
            assert d.feet_x_m == 1.45 and d.raise_s == r.raise_s


# -- min_jerk -------------------------------------------------------------------------------------


def test_min_jerk_hand_computed() -> None:
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0
    assert min_jerk(-3.0) == 0.0 and min_jerk(7.0) == 1.0
    assert min_jerk(0.5) == 0.5
    # 0.25³ (10 − 3.75 + 0.375) = 0.015625 · 6.625
    assert min_jerk(0.25) == pytest.approx(0.103515625, abs=1e-15)
    # zero velocity at both ends, 1.875 (= 30/16) at the middle
    h = 1e-6
    assert (min_jerk(h) - min_jerk(0.0)) / h < 1e-9
    assert (min_jerk(1.0) - min_jerk(1.0 - h)) / h < 1e-9
    assert (min_jerk(0.5 + h) - min_jerk(0.5 - h)) / (2 * h) == pytest.approx(1.875, rel=1e-6)


@given(tau=st.floats(0.0, 1.0), dt=st.floats(0.0, 0.5))
def test_min_jerk_symmetric_and_monotonic(tau: float, dt: float) -> None:
    assert min_jerk(tau) + min_jerk(1.0 - tau) == pytest.approx(1.0, abs=1e-12)
    assert min_jerk(tau) <= min_jerk(min(tau + dt, 1.0)) + 1e-15


# -- determinism ----------------------------------------------------------------------------------


def test_same_seed_same_receiver_other_seed_other_receiver() -> None:
    a, b, c = drawn(3, 42), drawn(3, 42), drawn(3, 43)
    assert a.d == b.d and a.d != c.d
    a.start_handover(0.5)
    b.start_handover(0.5)
    for t in (0.0, 0.7, 1.9):
        Pa, Qa = a.joints(t)
        Pb, Qb = b.joints(t)
        assert Pa.tobytes() == Pb.tobytes() and Qa.tobytes() == Qb.tobytes()
    assert not np.allclose(a.joints(1.0)[0], c.joints(1.0)[0])


def test_draw_is_a_frozen_value() -> None:
    d = quiet()
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.height_m = 2.0  # type: ignore[misc]


# -- the compiled joints against numpy's --------------------------------------------------------


@pytest.mark.parametrize("experiment", [1, 2, 3, 4])
def test_compiled_joints_are_numpys(joints_path: str, experiment: int) -> None:
    """Positions and frames over whole handovers of drawn receivers (palms up and down, the
    move, a trunk that leans, the bones along their frame's hint), and out of reach. Equal to
    the last bit where it was written; the margin is for a BLAS whose dot products (numpy's
    norms of single vectors) fuse or reorder."""
    if joints_path == "numpy":
        pytest.skip("compares the compiled joints with numpy's")
    models = [drawn(experiment, seed) for seed in range(6)]
    models.append(model(quiet(hands_reach_m=1.2)))  # beyond the arms even leaning
    for m in models:
        m.start_handover(0.3)
        for t in np.linspace(0.0, 9.0, 46):
            P0, Q0 = m.joints(float(t), compiled=False)
            P1, Q1 = m.joints(float(t), compiled=True)
            np.testing.assert_allclose(P1, P0, rtol=0, atol=1e-14)
            np.testing.assert_allclose(Q1, Q0, rtol=0, atol=1e-14)
            assert P1.shape == (NUM_JOINTS, 3) and Q1.shape == (NUM_JOINTS, 4)


def test_compiled_joints_say_when_they_are_not_built(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(geometry, "_compiled", None)
    with pytest.raises(RuntimeError, match="_fastgeom is not built"):
        model(quiet()).joints(1.0, compiled=True)
