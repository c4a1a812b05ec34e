"""The fusion's calibration upkeep end to end: a knocked sensor named in FusedHands, refined and
blended in (``apply``), or proposed and left alone (``propose``); the installed calibration is
never changed."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from handover.k4abt import NUM_JOINTS, Joint
from handover.msgs import Body, BodyFrame, Calibration, CalibrationUncertainty, SensorCalibration
from handover.perception.align import AlignParams, applied_offset
from handover.perception.drift import DriftParams
from handover.perception.fusion import FusionEngine, FusionParams
from handover.perception.kalman import KalmanParams
from handover.perception.refine import RefineParams
from handover.spatial import Pose
from tests.perception.calibration.helpers import (
    ROBOT_T_BOTTOM,
    ROBOT_T_TOP,
    Motion,
)
from tests.perception.test_refine import knock


def _calibration() -> Calibration:
    return Calibration(
        calibration_id="cell",
        created_ns=0,
        reference_sensor="top",
        sensors=tuple(
            SensorCalibration(
                sensor_id=sid,
                position_in_robot_m=pose.translation_m,
                orientation_in_robot_wxyz=pose.wxyz,
                method="manual",
            )
            for sid, pose in (("top", ROBOT_T_TOP), ("bottom", ROBOT_T_BOTTOM))
        ),
    )


def _frame(sid: str, seq: int, t_ns: int, pos: np.ndarray) -> BodyFrame:
    q = np.tile([1.0, 0.0, 0.0, 0.0], (NUM_JOINTS, 1))
    return BodyFrame(
        sensor_id=sid,
        seq=seq,
        sensor_time_ns=t_ns,
        host_time_ns=t_ns,
        bodies_in_view=1,
        body=Body(
            body_id=1,
            position_in_camera_m=pos.astype(np.float32),
            orientation_in_camera_wxyz=q,
            confidence=np.full(NUM_JOINTS, 2),
        ),
    )


def _run(
    mode: str,
    seconds: float,
    knock_at_s: float,
    bottom_first: bool = False,
    again_at_s: float = 1e9,
    watch: Callable[[FusionEngine, float], None] | None = None,
    hold_until_polished: bool = False,
    on_refinement: str = "shift",
) -> tuple[FusionEngine, list, Pose]:
    """Both sensors watch a moving person; from ``knock_at_s`` the bottom camera is 5 cm / 3°
    off where its calibration puts it (and from ``again_at_s`` knocked once more). (engine,
    per-frame (t, FusedHands.calibration_drift, hand error m, drift test's flags), truth)."""
    rng = np.random.default_rng(11)
    motion = Motion.random(rng)
    bottom_true = ROBOT_T_BOTTOM.compose(knock(0.05, 3.0, 3))
    bottom_again = bottom_true.compose(knock(0.05, 3.0, 4))
    eng = FusionEngine(
        ("top", "bottom"),
        _calibration(),
        FusionParams(
            method="weighted",
            refine=RefineParams(mode=mode, hold_until_polished=hold_until_polished),  # type: ignore[arg-type]
            align=AlignParams(on_refinement=on_refinement),  # type: ignore[arg-type]
        ),
    )
    out = []
    hand = int(Joint.HAND_LEFT)
    for k in range(int(seconds * 30)):
        t = 1.0 + k / 30.0
        truth = motion.joints_in_robot_m(np.array([t]))[0]
        t_ns = round(t * 1e9)
        top = ROBOT_T_TOP.inverse().apply(truth) + rng.normal(scale=0.004, size=truth.shape)
        cam = (
            bottom_again if t >= again_at_s else bottom_true if t >= knock_at_s else ROBOT_T_BOTTOM
        )
        bot = cam.inverse().apply(truth) + rng.normal(scale=0.004, size=truth.shape)
        top_frame = _frame("top", k, t_ns, top)
        if bottom_first:  # the bottom's frame (later stamp) arrives before the top's
            eng.on_frame(_frame("bottom", k, t_ns + 5_000_000, bot), t_ns + 6_000_000)
            fused = eng.on_frame(top_frame, t_ns + 7_000_000)
        else:
            eng.on_frame(top_frame, t_ns + 1_000_000)
            fused = eng.on_frame(_frame("bottom", k, t_ns + 5_000_000, bot), t_ns + 6_000_000)
        if watch is not None:
            watch(eng, t)
        if fused is not None:
            # where the bottom sensor alone puts the hand (what its weight shifts towards)
            mapped = eng._fronts[1].robot_T_camera.apply(bot[hand])
            flags = tuple(st.sensor_id for st in eng.drift_states() if st.flagged)
            out.append(
                (t, fused.calibration_drift, float(np.linalg.norm(mapped - truth[hand])), flags)
            )
    return eng, out, bottom_true


def test_apply_flags_refines_and_clears_with_the_installed_calibration_untouched() -> None:
    eng, out, bottom_true = _run("apply", 16.0, 4.0)
    before = [d for t, d, *_ in out if t < 4.0]
    assert all(d == () for d in before)
    flagged_at = next(t for t, d, *_ in out if d == ("bottom",))
    assert 4.0 <= flagged_at < 7.0
    events = eng.take_events()
    kinds = [e.kind for e in events]
    assert kinds[0] == "flagged" and "applied" in kinds and "cleared" in kinds
    applied = next(e for e in events if e.kind == "applied")
    assert applied.calibration is not None and applied.calibration.refined_from == "cell"
    assert out[-1][1] == ()  # resolved
    err_knocked = max(e for t, _, e, _ in out if 4.5 < t < flagged_at)
    err_end = np.mean([e for t, _, e, _ in out if t > 14.0])
    assert err_knocked > 0.05 and err_end < 0.015  # the bottom's hand: ~10 cm off → ~1 cm
    # the installed calibration is as it was; the one in use is the refined one
    assert eng.installed.calibration_id == "cell"
    assert eng.calibration.calibration_id.startswith("cell-r")
    np.testing.assert_allclose(
        eng.installed.for_sensor("bottom").position_in_robot_m, ROBOT_T_BOTTOM.translation_m
    )
    got = eng.calibration.for_sensor("bottom").position_in_robot_m
    assert float(np.linalg.norm(got - bottom_true.translation_m)) < 0.01


def test_propose_leaves_the_fusion_on_the_installed_calibration_and_the_flag_up() -> None:
    eng, out, _ = _run("propose", 12.0, 3.0)
    events = eng.take_events()
    kinds = [e.kind for e in events]
    assert kinds.count("proposed") == 1 and "applied" not in kinds
    proposed = next(e for e in events if e.kind == "proposed")
    assert proposed.calibration is not None
    assert "handover calibrate accept" in proposed.message
    assert out[-1][1] == ("bottom",)  # unresolved until an operator accepts
    assert eng.calibration.calibration_id == "cell"


@pytest.mark.parametrize("mode", ["off", "propose", "apply"])
def test_an_undisturbed_cell_raises_nothing(mode: str) -> None:
    eng, out, _ = _run(mode, 12.0, 1e9)
    assert all(d == () for _, d, *_ in out)
    assert eng.take_events() == []


def test_frames_arriving_out_of_stamp_order_across_sensors_blend_smoothly() -> None:
    """A frame of the other sensor stamped just before a blend began (it arrived later) once
    made the blend fraction negative (slerp raised)."""
    eng, _, _ = _run("apply", 10.0, 2.0, bottom_first=True)
    kinds = [e.kind for e in eng.take_events()]
    assert kinds.count("applied") >= 2 and "cleared" in kinds


def test_an_applied_refinement_resolves_the_flag_for_delivery_before_the_test_clears_it() -> None:
    eng, out, _ = _run("apply", 16.0, 4.0)
    events = eng.take_events()
    applied = next(e.t_ns / 1e9 for e in events if e.kind == "applied")
    cleared = next(e.t_ns / 1e9 for e in events if e.kind == "cleared")
    # frames between the refinement (once blended in) and the clearing: the drift test still
    # flags the sensor, FusedHands no longer names it (the planner may deliver)
    blended = applied + RefineParams().blend_s
    between = [(d, f) for t, d, _, f in out if blended + 0.05 < t < cleared - 0.05]
    assert between, (applied, cleared)
    assert all(f == ("bottom",) and d == () for d, f in between)
    # while it blends in, the hold stays
    blending = [d for t, d, *_ in out if applied + 0.05 < t < blended - 0.05]
    assert blending and all(d == ("bottom",) for d in blending)
    # and before the refinement, from the flag on, it named it
    flagged = next(e.t_ns / 1e9 for e in events if e.kind == "flagged")
    before = [d for t, d, *_ in out if flagged + 0.05 < t < applied - 0.05]
    assert before and all(d == ("bottom",) for d in before)


def test_with_hold_until_polished_delivery_waits_for_the_polished_refinement() -> None:
    """``refine.hold_until_polished``: FusedHands names the sensor from the flag until an
    applied refinement meets the polish targets, through the coarser ones before it, and not
    after; without it, the first applied refinement lifts the hold (the test above)."""
    rp = RefineParams()
    eng, out, _ = _run("apply", 24.0, 4.0, hold_until_polished=True)
    events = eng.take_events()
    applied = [e for e in events if e.kind == "applied"]
    assert applied and all(e.refinement is not None for e in applied)
    first = applied[0].refinement
    assert first is not None and first.rotation_se_deg > rp.target_rotation_se_deg, (
        "the first refinement must be coarse for this test to see the hold"
    )
    polished = next(
        e
        for e in applied
        if e.refinement is not None
        and e.refinement.rotation_se_deg <= rp.target_rotation_se_deg
        and e.refinement.translation_se_m <= rp.target_translation_se_m
    )
    t_first, t_pol = applied[0].t_ns / 1e9, polished.t_ns / 1e9
    held = [d for t, d, *_ in out if t_first + 0.05 < t < t_pol - 0.05]
    assert held and all(d == ("bottom",) for d in held)
    assert all(d == () for t, d, *_ in out if t > t_pol + 0.05)
    # the same frames without the hold: free once the first refinement is blended in
    _, free, _ = _run("apply", 24.0, 4.0)
    blended = t_first + rp.blend_s
    assert all(d == () for t, d, *_ in free if blended + 0.05 < t < t_pol - 0.05)


def test_a_refinement_contradicted_by_later_frames_is_unresolved_again() -> None:
    """Knocked again right after the first refinement was applied: a drift window of frames
    all taken after it disagrees, so FusedHands names the sensor again (the planner holds)."""
    probe, _, _ = _run("apply", 16.0, 4.0)
    first = next(e.t_ns / 1e9 for e in probe.take_events() if e.kind == "applied")
    eng, out, _ = _run("apply", 16.0, 4.0, again_at_s=first + 0.2)
    events = eng.take_events()
    kinds = [e.kind for e in events]
    assert "contradicted" in kinds, kinds
    c = next(e for e in events if e.kind == "contradicted")
    assert "still disagrees" in c.message
    t_c = c.t_ns / 1e9
    # named again right after the contradiction, until the next refinement resolves it
    nxt = [e.t_ns / 1e9 for e in events if e.kind == "applied" and e.t_ns / 1e9 > t_c]
    until = nxt[0] if nxt else 1e9
    named = [d for t, d, *_ in out if t_c + 0.05 < t < until - 0.05]
    assert named and all(d == ("bottom",) for d in named)


def _promised(rot_deg: float, trans_m: float) -> CalibrationUncertainty:
    return CalibrationUncertainty(
        relative_to="robot", rotation_sigma_rad=math.radians(rot_deg), translation_sigma_m=trans_m
    )


@pytest.mark.parametrize("noise", [True, False])
def test_kalman_leans_on_the_sensor_whose_calibration_promises_less_error(noise: bool) -> None:
    """Top promises 0.1° / 1 mm, bottom 2° / 10 mm (about 7 cm at the hand); they disagree by
    4 cm. With the promise in the measurement noise the fused hand sits by the top's."""
    base = _calibration()
    cal = base.model_copy(
        update={
            "sensors": tuple(
                c.model_copy(
                    update={
                        "uncertainty": _promised(0.1, 0.001)
                        if c.sensor_id == "top"
                        else _promised(2.0, 0.01)
                    }
                )
                for c in base.sensors
            )
        }
    )
    params = FusionParams(
        method="kalman",
        kalman=KalmanParams(calibration_noise=noise),
        drift=DriftParams(enabled=False),
        # the Kalman filter's own noise model alone (the offset alignment also leans on the
        # better promise: tests/perception/test_align.py)
        align=AlignParams(enabled=False),
    )
    eng = FusionEngine(("top", "bottom"), cal, params)
    truth = Motion.random(np.random.default_rng(3)).joints_in_robot_m(np.array([1.0]))[0]
    offset = np.array([0.0, 0.04, 0.0])
    hand = int(Joint.HAND_LEFT)
    fused = None
    rng = np.random.default_rng(5)  # a little jitter: repeated identical joints are stale
    for k in range(90):
        t_ns = round((1.0 + k / 30.0) * 1e9)
        top = ROBOT_T_TOP.inverse().apply(truth + rng.normal(scale=0.001, size=truth.shape))
        bot = ROBOT_T_BOTTOM.inverse().apply(
            truth + offset + rng.normal(scale=0.001, size=truth.shape)
        )
        eng.on_frame(_frame("top", k, t_ns, top), t_ns + 1_000_000)
        fused = eng.on_frame(_frame("bottom", k, t_ns + 5_000_000, bot), t_ns + 6_000_000)
    assert fused is not None and fused.left.valid and min(fused.left.weights) > 0.5
    got = np.asarray(fused.left.position_in_robot_m)
    share_of_bottom = float((got - truth[hand]) @ offset / (offset @ offset))
    if noise:
        assert share_of_bottom < 0.2, share_of_bottom
    else:
        assert 0.35 < share_of_bottom < 0.65, share_of_bottom  # equal noise: the middle


@pytest.mark.parametrize("on_refinement", ["forget", "shift"])
def test_an_applied_refinement_takes_the_knock_out_of_every_sensors_hand_offset(
    on_refinement: str,
) -> None:
    """Before the refinement, the top sensor learned an offset against a consensus that held
    half the knocked bottom's error; the refinement removes that error, so it must go too:
    forgotten with the rest (``forget``), or carried across the refinement's change at the
    hand (``shift``), which keeps what the offsets learned of anything else (here nothing:
    the sensors' only difference is the knock)."""
    seen: list[tuple[float, str, float, bool]] = []  # (t, calibration, |top's offset|, blend)

    def watch(eng: FusionEngine, t: float) -> None:
        assert eng._offsets is not None
        st = eng._offsets["left"]
        off = applied_offset(st, 0, t, eng.params.align)
        seen.append(
            (t, eng.calibration.calibration_id, float(np.linalg.norm(off)), bool(eng._blends))
        )

    _run("apply", 12.0, 4.0, watch=watch, on_refinement=on_refinement)
    first = next(k for k, (_, cid, _, _) in enumerate(seen) if cid != "cell")
    assert seen[first - 1][2] > 0.005  # learned the knock as an offset before
    if on_refinement == "forget":
        assert seen[first][2] < 0.002  # forgotten at the refinement (a frame's learning at most)
    else:
        blended = next(k for k in range(first, len(seen)) if not seen[k][3])
        # carried down with the blend, to what the refinement leaves (a few mm at the hand)
        assert seen[blended][2] < 0.35 * seen[first - 1][2]
        assert seen[blended][2] < 0.004


def test_delivery_is_held_while_the_first_refinement_blends_in_and_not_for_a_polish() -> None:
    """Until the first refinement is in place the hands move with its blend, mapped by neither
    calibration; a polish moves them within the refinement's stated error."""
    seen: list[tuple[tuple[str, ...], bool, bool]] = []  # (hold, blending, first refinement)

    def watch(eng: FusionEngine, t: float) -> None:
        b = eng._blends.get("bottom")
        seen.append((eng.delivery_hold, b is not None, b is not None and b.first))

    _run("apply", 16.0, 4.0, watch=watch)
    first = [hold for hold, blending, is_first in seen if blending and is_first]
    polish = [hold for hold, blending, is_first in seen if blending and not is_first]
    assert len(first) >= 25 and all(h == ("bottom",) for h in first)  # its whole 1 s blend
    assert polish and all(h == () for h in polish)
    assert seen[-1][0] == ()
