"""Simulated sessions, and the paper's Fig. 8 behaviour of the fusion on the scripted occlusion.

``simulate_scripted_occlusion(default, seed=0)``: a box slides in under the receiver's hands
(2.0-4.5 s) and out (7.0-9.0 s); the bottom sensor's view of the left hand closes at about
3.8 s and reopens at about 7.6 s. The fused outputs are compared with the truth at their capture
time (``stamp_ns``); the first second (the hands rise during 0.5 s and eq. 3 needs four frames)
is left out of the error statistics, as in ``handover.bench.fusion_bench``.

Seed 0 is the canonical seed. The early warning is not always there: over seeds 0-95 the bottom
weight dips under 0.5 in its LOW frames before the repeats start in 55 of 96 sessions (7 of
seeds 0-11, not seed 0 itself), so the test holds the share over seeds 0-11, not one seed. (With
the sensor model's draws before stop 27, when a frame took as many draws as it had partly seen
joints, the same count was 61 of 96 and seed 0 dipped: the same model, another sample.)
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import pytest

from handover.k4abt import Confidence, Joint
from handover.perception.fusion import FusionEngine, FusionParams
from handover.sim.calibration import build_sim_calibration
from handover.sim.scenario import load_scenario
from handover.sim.sessions import (
    ScriptedOcclusion,
    simulate_scripted_occlusion,
    simulate_tracking_session,
)

# Fig. 8's mechanism (weights falling before the data goes null, the fused track carried by the
# other sensor) on the spec-sheet tracker model, whose errors are small beside the occlusion's
# effects. With the fitted model (the default) the hands' per-joint bias of each sensor (15 mm)
# is as large as what the occlusion does in this 4 s script, so the fused track is no better
# than the bottom sensor's held position there: README, "Figures" (handover bench fusion).
SC = load_scenario("default", overrides={"sensor_model": "prior"})
SEED = 0
HAND = int(Joint.HAND_LEFT)


@cache
def scripted(seed: int) -> ScriptedOcclusion:
    return simulate_scripted_occlusion(SC, seed)


@dataclass
class Run:
    t: np.ndarray  # stamp of each output (s)
    sensor: list[str]  # the sensor whose frame produced it
    weights: np.ndarray  # (N, 2) left-hand weights, (top, bottom)
    occluded: np.ndarray  # (N, 2)
    valid: np.ndarray  # (N,)
    pos: np.ndarray  # (N, 3) fused left hand
    truth: np.ndarray  # (N, 3) true left hand at the stamp

    def after(self, t0: float) -> np.ndarray:
        return self.t >= t0

    def rmse(self, t0: float = 1.0) -> float:
        sel = self.after(t0)
        return float(np.sqrt(np.mean(np.sum((self.pos[sel] - self.truth[sel]) ** 2, axis=1))))


@cache
def fused(method: str, seed: int = SEED) -> Run:
    so = scripted(seed)
    cal = build_sim_calibration(SC, np.random.default_rng(seed))
    eng = FusionEngine(SC.sensor_ids, cal, FusionParams(method=method))
    t, sensor, w, occ, valid, pos = [], [], [], [], [], []
    for arrival, frame in so.frames:
        out = eng.on_frame(frame, round(arrival * 1e9))
        if out is None:
            continue
        t.append(out.stamp_ns / 1e9)
        sensor.append(frame.sensor_id)
        w.append(np.asarray(out.left.weights))
        occ.append(np.asarray(out.left.occluded))
        valid.append(out.left.valid)
        pos.append(np.asarray(out.left.position_in_robot_m))
    ts = np.array(t)
    truth = np.column_stack(
        [np.interp(ts, so.truth_times_s, so.truth_left_in_robot_m[:, k]) for k in range(3)]
    )
    return Run(ts, sensor, np.array(w), np.array(occ), np.array(valid), np.array(pos), truth)


def bottom_rows(r: Run) -> np.ndarray:
    return np.array([s == "bottom" for s in r.sensor])


# -- the scripted session itself ------------------------------------------------------------------


def test_scripted_occlusion_closes_and_reopens_the_bottom_view() -> None:
    so = scripted(SEED)
    t0, t1 = so.occluded_interval_s
    assert 3.4 < t0 < 4.1 and 7.3 < t1 < 7.9
    arrivals = [a for a, _ in so.frames]
    assert arrivals == sorted(arrivals)
    # 10 s at 30 Hz per sensor; about 2 % dropped
    assert len(so.truth_times_s) == 600
    assert 540 <= len(so.frames) < 600
    assert so.truth_left_in_robot_m.shape == so.truth_right_in_robot_m.shape == (600, 3)
    # latency 45-55 ms between capture and arrival
    lat = [a - f.host_time_ns / 1e9 for a, f in so.frames]
    assert min(lat) >= 0.045 - 1e-6 and max(lat) <= 0.055 + 1e-6
    # the bottom sensor's left hand: LOW and repeated while hidden
    hidden = [
        f.body
        for a, f in so.frames
        if f.sensor_id == "bottom" and t0 + 0.05 < f.host_time_ns / 1e9 < t1 - 0.05
    ]
    assert hidden and all(
        b is not None and b.confidence[HAND] == int(Confidence.LOW) for b in hidden
    )
    assert len({b.position_in_camera_m[HAND].tobytes() for b in hidden if b is not None}) == 1


def test_scripted_occlusion_is_deterministic() -> None:
    a = simulate_scripted_occlusion(SC, 5, duration_s=1.5)
    b = simulate_scripted_occlusion(SC, 5, duration_s=1.5)
    c = simulate_scripted_occlusion(SC, 6, duration_s=1.5)
    assert [(x, f.model_dump_json()) for x, f in a.frames] == [
        (x, f.model_dump_json()) for x, f in b.frames
    ]
    np.testing.assert_array_equal(a.truth_left_in_robot_m, b.truth_left_in_robot_m)
    assert not np.allclose(a.truth_left_in_robot_m, c.truth_left_in_robot_m)
    assert np.isnan(a.occluded_interval_s[0])  # too short for the box to arrive


def test_tracking_session_sees_the_receiver_with_both_sensors() -> None:
    frames = simulate_tracking_session(SC, 0, duration_s=1.0)
    assert set(frames) == {"top", "bottom"}
    for fs in frames.values():
        assert len(fs) == 30
        assert [f.seq for f in fs] == list(range(1, 31))
        found = [f.host_time_ns / 1e9 for f in fs if f.body is not None]
        assert len(found) >= 18 and all(b.body is not None for b in fs[-15:])
        # both hands measured (no box, no arms): MEDIUM
        last = fs[-1].body
        assert last is not None
        assert last.confidence[HAND] == int(Confidence.MEDIUM)


# -- Fig. 8: the weights --------------------------------------------------------------------------


def test_bottom_weight_drops_below_half_before_its_hand_is_repeated() -> None:
    dipped = []
    for seed in range(12):
        r = fused("weighted", seed)
        t0, _ = scripted(seed).occluded_interval_s
        b = bottom_rows(r)
        first_repeat = float(r.t[b & r.after(3.0) & r.occluded[:, 1]].min())
        assert first_repeat >= t0 - 1e-9
        before = b & (r.t > t0 - 0.5) & (r.t < first_repeat)
        assert before.any()
        dipped.append(bool(r.weights[before, 1].min() < 0.5))
        # ...while it was confidently tracked a second earlier, in every session
        calm = b & (r.t > t0 - 1.5) & (r.t < t0 - 0.5)
        assert np.median(r.weights[calm, 1]) > 0.6
    # 7 of 12 here, 55 of 96 over seeds 0-95 (module docstring)
    assert sum(dipped) >= 5, dipped


def test_bottom_weight_is_zero_while_hidden_and_recovers() -> None:
    r = fused("weighted")
    t0, t1 = scripted(SEED).occluded_interval_s
    b = bottom_rows(r)
    hidden = b & (r.t >= t0) & (r.t < t1 - 1e-6)  # stamps are the capture times truncated to ns
    assert hidden.sum() > 90  # ~3.8 s of frames
    assert np.all(r.weights[hidden, 1] == 0.0) and np.all(r.occluded[hidden, 1])
    after = b & (r.t > t1 + 0.3) & (r.t < t1 + 1.5)
    assert np.mean(r.weights[after, 1]) > 0.5
    assert np.mean(r.weights[after, 1] > 0.5) > 0.8
    # the top sensor carries the hand meanwhile: the fused hand stays trackable
    during = (r.t >= t0) & (r.t < t1)
    assert np.mean(r.valid[during]) > 0.9


@pytest.mark.parametrize("method", ["weighted", "kalman"])
def test_fused_track_is_continuous_and_close_to_the_truth(method: str) -> None:
    r = fused(method)
    sel = r.after(1.0)
    steps = np.linalg.norm(np.diff(r.pos[sel], axis=0), axis=1)
    assert steps.max() < 0.05  # no jump as the bottom view closes or reopens
    err = np.linalg.norm(r.pos[sel] - r.truth[sel], axis=1)
    assert err.max() < 0.06
    assert r.rmse() < 0.025


def test_bottom_alone_loses_the_hand_and_jumps() -> None:
    # the contrast that makes the two tests above meaningful
    r = fused("bottom")
    t0, t1 = scripted(SEED).occluded_interval_s
    during = (r.t >= t0 + 0.1) & (r.t < t1 - 1e-6)
    assert not r.valid[during].any()
    # it holds the last position it had (the hand itself keeps swaying)
    assert np.ptp(r.pos[during], axis=0).max() == 0.0
    assert np.ptp(r.truth[during], axis=0).max() > 0.01


@pytest.mark.parametrize("method", ["weighted", "kalman"])
def test_fusion_beats_the_bottom_sensor_alone(method: str) -> None:
    assert fused(method).rmse() < fused("bottom").rmse()
