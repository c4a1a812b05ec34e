"""Palm normal from the hand joints, and the up/down Schmitt trigger with dwell."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from handover.k4abt import NUM_JOINTS, Joint
from handover.perception.palm import PalmParams, PalmState, compute_palm_normal, update_palm_mode
from handover.sim.human import ReceiverModel, draw_receiver
from handover.sim.scenario import load_scenario

UP, DOWN = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])


def hand(side: str, palm: str, centre=(0.7, 0.0, 0.4)) -> np.ndarray:
    """A receiver facing the robot (−x in the robot frame), fingers pointing at the robot.
    The thumb is medial for palms down (left hand: towards robot +y), lateral for palms up."""
    c = np.asarray(centre, dtype=np.float64)
    P = np.zeros((NUM_JOINTS, 3))
    names = {
        "left": ("HAND_LEFT", "WRIST_LEFT", "THUMB_LEFT", "HANDTIP_LEFT"),
        "right": ("HAND_RIGHT", "WRIST_RIGHT", "THUMB_RIGHT", "HANDTIP_RIGHT"),
    }[side]
    h, w, th, tip = (Joint[n] for n in names)
    medial = np.array([0.0, 1.0, 0.0]) if side == "left" else np.array([0.0, -1.0, 0.0])
    thumb = medial if palm == "down" else -medial
    P[h] = c
    P[w] = c + np.array([0.05, 0.0, 0.0])  # wrist behind the palm centre (further from the robot)
    P[tip] = c - [0.08, 0.0, 0.0]
    P[th] = c + [0.02, 0.0, 0.0] + 0.05 * thumb
    return P


# -- compute_palm_normal --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("side", "palm", "expected"),
    [
        ("left", "down", DOWN),
        ("left", "up", UP),
        ("right", "down", DOWN),
        ("right", "up", UP),
    ],
)
def test_palm_normal_of_synthetic_hands(side: str, palm: str, expected: np.ndarray) -> None:
    n = compute_palm_normal(hand(side, palm), side)  # type: ignore[arg-type]
    assert n is not None
    np.testing.assert_allclose(n, expected, atol=1e-12)


def test_palm_normal_hand_computed_tilted() -> None:
    # left hand: u = tip − wrist = (−1, 0, 0), v = thumb − hand = (0, 1, 1) → u × v = (0, 1, −1)
    P = np.zeros((NUM_JOINTS, 3))
    P[Joint.WRIST_LEFT] = [1.0, 0.0, 0.0]
    P[Joint.HANDTIP_LEFT] = [0.0, 0.0, 0.0]
    P[Joint.HAND_LEFT] = [0.5, 0.0, 0.0]
    P[Joint.THUMB_LEFT] = [0.5, 1.0, 1.0]
    np.testing.assert_allclose(compute_palm_normal(P, "left"), [0, 1 / np.sqrt(2), -1 / np.sqrt(2)])
    # the same geometry read as a right hand flips the normal
    Q = np.zeros((NUM_JOINTS, 3))
    for a, b in (("WRIST", "WRIST"), ("HANDTIP", "HANDTIP"), ("HAND", "HAND"), ("THUMB", "THUMB")):
        Q[Joint[f"{b}_RIGHT"]] = P[Joint[f"{a}_LEFT"]]
    r2 = 1 / np.sqrt(2)
    np.testing.assert_allclose(compute_palm_normal(Q, "right"), [0, -r2, r2])


def test_degenerate_hand_gives_none() -> None:
    assert compute_palm_normal(np.zeros((NUM_JOINTS, 3)), "left") is None
    P = hand("left", "down")
    P[Joint.THUMB_LEFT] = P[Joint.HAND_LEFT] + [0.03, 0.0, 0.0]  # thumb along the fingers
    assert compute_palm_normal(P, "left") is None


@settings(max_examples=40, deadline=None)
@given(
    rotvec=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    side=st.sampled_from(["left", "right"]),
    palm=st.sampled_from(["up", "down"]),
)
def test_palm_normal_rotates_with_the_hand(rotvec, side, palm) -> None:
    R = Rotation.from_rotvec(rotvec).as_matrix()
    P = hand(side, palm)
    n0 = compute_palm_normal(P, side)
    n1 = compute_palm_normal(P @ R.T + [0.3, -0.2, 1.0], side)
    assert n0 is not None and n1 is not None
    np.testing.assert_allclose(n1, R @ n0, atol=1e-9)
    assert np.linalg.norm(n1) == pytest.approx(1.0)


@pytest.mark.parametrize(("experiment", "palm"), [(1, "down"), (2, "up")])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_palm_normal_of_the_simulated_receiver(experiment: int, palm: str, seed: int) -> None:
    sc = load_scenario("default")
    rng = np.random.default_rng(seed)
    rec = ReceiverModel(draw_receiver(sc, experiment, 1.45, rng), rng)
    assert rec.true_palm_mode() == palm
    P, _ = rec.joints(1.5)  # hands raised (raise_s = 0.5)
    for side in ("left", "right"):
        n = compute_palm_normal(P, side)  # type: ignore[arg-type]
        assert n is not None
        assert (n[2] > 0.35) if palm == "up" else (n[2] < -0.35)


# -- update_palm_mode -----------------------------------------------------------------------------

# times on a binary grid so that "t − since ≥ dwell" is decided exactly
# the trigger alone (no averaging of the normal): its own behaviour, frame by frame
DWELL = PalmParams(dwell_s=0.25, averaging_s=0.0)


def z_normal(nz: float) -> np.ndarray:
    return np.array([np.sqrt(1.0 - nz * nz), 0.0, nz])


DEFAULT = PalmParams(averaging_s=0.0)


def run(state: PalmState, samples, params: PalmParams = DEFAULT) -> list[str]:
    return [update_palm_mode(state, t, [z_normal(nz)], [1.0], params) for t, nz in samples]


def test_mode_is_set_after_dwell_from_unknown() -> None:
    s = PalmState()
    modes = run(s, [(0.0, -0.9), (0.125, -0.9), (0.1875, -0.9), (0.25, -0.9)], DWELL)
    assert modes == ["unknown", "unknown", "unknown", "down"]


def test_hysteresis_band_keeps_the_mode() -> None:
    s = PalmState(mode="down")
    modes = run(s, [(t / 10, nz) for t, nz in enumerate([0.3, -0.3, 0.34, 0.0, 0.2] * 4)])
    assert set(modes) == {"down"}
    assert s.last_normal_z == pytest.approx(0.2)


def test_switching_needs_the_opposite_threshold_for_dwell() -> None:
    s = PalmState(mode="down")
    modes = run(s, [(1.0, 0.36), (1.125, 0.5), (1.1875, 0.9), (1.25, 0.5)], DWELL)
    assert modes == ["down", "down", "down", "up"]
    # and back: only past −0.35
    modes = run(s, [(2.0, -0.34), (2.5, -0.34), (3.0, -0.36), (3.125, -0.5), (3.25, -0.5)], DWELL)
    assert modes == ["up", "up", "up", "up", "down"]


def test_an_interruption_restarts_the_dwell() -> None:
    s = PalmState(mode="down")
    samples = [(1.0, 0.5), (1.125, 0.5), (1.1875, 0.1), (1.25, 0.5), (1.375, 0.5), (1.5, 0.5)]
    assert run(s, samples, DWELL) == ["down"] * 5 + ["up"]


def test_single_frame_flicker_never_switches() -> None:
    s = PalmState(mode="up")
    samples = [(k / 30, 0.9 if k % 3 else -0.9) for k in range(60)]  # one frame in three flips
    assert set(run(s, samples)) == {"up"}


def test_zero_dwell_switches_at_once() -> None:
    s = PalmState(mode="down")
    assert run(s, [(0.0, 0.5)], PalmParams(dwell_s=0.0)) == ["up"]


def test_weights_below_min_weight_do_not_vote() -> None:
    p = PalmParams(min_weight=0.2)
    s = PalmState(mode="down")
    # only the up-voter is confident enough: up
    for t in (0.0, 0.3):
        m = update_palm_mode(s, t, [UP, DOWN], [0.2, 0.19], p)
    assert m == "up"
    # no voter above min_weight: no vote, the mode and last normal stay
    s = PalmState(mode="down", last_normal_z=-0.8)
    for t in (0.0, 0.3, 0.6):
        m = update_palm_mode(s, t, [UP, UP], [0.19, 0.0], p)
    assert m == "down" and s.last_normal_z == -0.8


def test_normals_are_combined_by_weight_hand_computed() -> None:
    x = np.array([1.0, 0.0, 0.0])
    p = PalmParams(dwell_s=0.0)
    # (1·x + 0.5·down) = (1, 0, −0.5) → nz = −0.5/√1.25 = −0.447 < −0.35 → down
    s = PalmState(mode="up")
    assert update_palm_mode(s, 0.0, [x, DOWN], [1.0, 0.5], p) == "down"
    assert s.last_normal_z == pytest.approx(-0.5 / np.sqrt(1.25))
    # (1·x + 0.3·down) → nz = −0.3/√1.09 = −0.287: inside the band → keep
    s = PalmState(mode="up")
    assert update_palm_mode(s, 0.0, [x, DOWN], [1.0, 0.3], p) == "up"
    # a more confident sensor outvotes a less confident one
    s = PalmState(mode="unknown")
    assert update_palm_mode(s, 0.0, [UP, DOWN], [0.6, 0.3], p) == "up"


def test_no_vote_keeps_the_mode() -> None:
    for mode in ("up", "down", "unknown"):
        s = PalmState(mode=mode)  # type: ignore[arg-type]
        assert update_palm_mode(s, 1.0, [None, None], [1.0, 1.0], PalmParams()) == mode
        # opposite normals cancel: no direction, no vote
        assert update_palm_mode(s, 2.0, [UP, DOWN], [0.5, 0.5], PalmParams()) == mode
        assert update_palm_mode(s, 3.0, [], [], PalmParams()) == mode


def test_averaging_rides_out_a_wandering_normal() -> None:
    """A palm-down hand whose normal swings up for 0.3 s (a wandering thumb): the trigger alone
    would follow it after its dwell; the averaged normal never gets there."""
    frames = (
        [(0.0 + k / 30, -0.8) for k in range(60)]
        + [(2.0 + k / 30, 0.9) for k in range(9)]
        + [(2.3 + k / 30, -0.8) for k in range(30)]
    )
    assert "up" in run(PalmState(), frames, PalmParams(dwell_s=0.2, averaging_s=0.0))
    modes = run(PalmState(), frames, PalmParams(dwell_s=0.2, averaging_s=1.0))
    assert set(modes[10:]) == {"down"}  # once set (after its dwell), it stays


def test_two_hands_that_disagree_take_the_clearer_ones_mode() -> None:
    from handover.perception.palm import agree_palm_modes

    left, right = (
        PalmState(mode="up", last_normal_z=0.9),
        PalmState(mode="down", last_normal_z=-0.4),
    )
    assert agree_palm_modes(left, right) == ("up", "up")
    right.last_normal_z = -0.95
    assert agree_palm_modes(left, right) == ("down", "down")
    assert agree_palm_modes(PalmState(mode="unknown"), right) == ("down", "down")
    assert agree_palm_modes(PalmState(), PalmState()) == ("unknown", "unknown")


def _palm_mode_by_arrays(
    state: PalmState, t_s: float, normals: list, weights: list[float], p: PalmParams
) -> None:
    """The vote's arithmetic on numpy arrays (what update_palm_mode computes in floats)."""
    acc = np.zeros(3)
    total = 0.0
    for n, w in zip(normals, weights, strict=True):
        if n is not None and w >= p.min_weight:
            acc += w * n
            total += w
    if total <= 0.0 or not float(np.linalg.norm(acc)) > 1e-9:
        return
    n_now = acc / np.linalg.norm(acc)
    if state.normal_avg is None or state.t_last_s is None or p.averaging_s <= 0.0:
        state.normal_avg = n_now
    else:
        a = min(max(t_s - state.t_last_s, 0.0) / p.averaging_s, 1.0)
        state.normal_avg = state.normal_avg + a * (n_now - state.normal_avg)
    state.t_last_s = t_s
    state.last_normal_z = float(state.normal_avg[2] / float(np.linalg.norm(state.normal_avg)))


@pytest.mark.parametrize("seed", range(5))
def test_the_palm_vote_is_the_array_arithmetic_to_the_last_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = PalmParams()
    fast, ref = PalmState(), PalmState()
    for k in range(300):
        t = 1e9 + k / 30.0
        normals = [None if rng.random() < 0.2 else rng.normal(size=3) / 1.7 for _ in range(2)]
        weights = [float(w) for w in rng.uniform(0.0, 1.0, 2)]
        update_palm_mode(fast, t, normals, weights, p)
        _palm_mode_by_arrays(ref, t, normals, weights, p)
        if ref.normal_avg is None:
            assert fast.normal_avg is None
            continue
        assert fast.normal_avg is not None and np.array_equal(fast.normal_avg, ref.normal_avg)
        assert fast.last_normal_z == ref.last_normal_z and fast.t_last_s == ref.t_last_s


@pytest.mark.parametrize("seed", range(5))
def test_the_palm_normal_is_the_normalised_cross_product_to_the_last_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    joints = rng.normal(size=(NUM_JOINTS, 3))
    for side, (hand, wrist, thumb, tip) in (
        ("left", (Joint.HAND_LEFT, Joint.WRIST_LEFT, Joint.THUMB_LEFT, Joint.HANDTIP_LEFT)),
        ("right", (Joint.HAND_RIGHT, Joint.WRIST_RIGHT, Joint.THUMB_RIGHT, Joint.HANDTIP_RIGHT)),
    ):
        u, v = joints[tip] - joints[wrist], joints[thumb] - joints[hand]
        n = np.cross(u, v) if side == "left" else np.cross(v, u)
        got = compute_palm_normal(joints, side)  # type: ignore[arg-type]
        assert got is not None and np.array_equal(got, n / float(np.linalg.norm(n)))
