"""Issue 14 on real recordings: residual before/after online refinement, and a per-joint bias
model on held-back frames (andyj1/kinect, MIT: wired-sync master + subordinate, frame-
synchronous; the files are not committed, pass their folder).

    .venv/bin/python docs/checks/drift/realdata.py /work/research/realjson

For each synchronous pair: (1) its own calibration (robust Horn on the drift joints, all
frames) and what disagreement it leaves, split per joint into the systematic part (the mean)
and the scatter; (2) the calibration of one session used on another (the sensors were set up
again: a knock), then refined by :class:`OnlineRefiner` on the first half of the frames and
scored on the second half; (3) a per-joint bias model (mean residual per joint, reference camera
frame) learned on the first half, applied to the held-back second half; (4) what ``handover
calibrate sensors`` would write for each pair: the residual model and the fit's promise (the
recordings have no timestamps: the correlation time, and the κ factors that lean on it, are not
measurements here).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
from offsets_realdata import score_offsets  # this folder: the scripts run as files

from handover.k4abt import Confidence, Joint
from handover.perception.align import AlignParams
from handover.perception.calibration import BodyTrack, solve_sensor_to_sensor
from handover.perception.calibration.residual import (
    build_residual_model,
    build_sensor_fit_uncertainty,
)
from handover.perception.drift import DRIFT_JOINTS
from handover.perception.k4abt_json import parse_k4abt_json
from handover.perception.refine import OnlineRefiner, RefineParams
from handover.spatial import Pose

HANDS = [int(Joint.HAND_LEFT), int(Joint.HAND_RIGHT), int(Joint.WRIST_LEFT), int(Joint.WRIST_RIGHT)]
TORSO = list(DRIFT_JOINTS)


def load(folder: Path, name: str) -> tuple[BodyTrack, BodyTrack]:
    out = []
    for part in ("master", "sub"):
        rec = parse_k4abt_json((folder / f"andyj1_kinect__{name}_sync_{part}.json").read_text())
        fr = [f for f in rec.frames if f.bodies]
        out.append(
            BodyTrack(
                np.arange(len(fr), dtype=np.int64) * 33_333_333,  # frame-synchronous
                np.array([f.bodies[0].positions_in_camera_m for f in fr], dtype=np.float64),
                np.array([f.bodies[0].confidence for f in fr], dtype=np.uint8),
            )
        )
    return out[0], out[1]


def sub(t: BodyTrack, sl: slice) -> BodyTrack:
    return BodyTrack(t.times_ns[sl], t.positions_in_camera_m[sl], t.confidence[sl])


def residuals(ref: BodyTrack, oth: BodyTrack, T: Pose, joints: list[int]) -> np.ndarray:
    """(frames, joints, 3) ref − T(other), NaN where either is below MEDIUM."""
    r = ref.positions_in_camera_m[:, joints] - T.apply(oth.positions_in_camera_m[:, joints])
    ok = (ref.confidence[:, joints] >= Confidence.MEDIUM) & (
        oth.confidence[:, joints] >= Confidence.MEDIUM
    )
    r[~ok] = np.nan
    return r


def rms_mm(r: np.ndarray) -> float:
    return float(np.sqrt(np.nanmean(np.sum(r * r, axis=-1)))) * 1e3


def fit(ref: BodyTrack, oth: BodyTrack) -> Pose:
    return solve_sensor_to_sensor(ref, oth, joints=DRIFT_JOINTS).transform


def main() -> None:
    warnings.filterwarnings("ignore", "Mean of empty slice")  # hands below MEDIUM: nan
    folder = Path(sys.argv[1])
    names = ["h_2020-04-02", "h_2020-04-28", "s1_2020-04-19", "s2_2020-04-19"]
    data = {n: load(folder, n) for n in names}
    own = {n: fit(*data[n]) for n in names}
    print("(1) own calibration: residual RMS (mm), systematic |mean| vs scatter per joint group")
    for n in names:
        ref, oth = data[n]
        for label, js in (("torso", TORSO), ("hands", HANDS)):
            r = residuals(ref, oth, own[n], js)
            mean = np.nanmean(r, axis=0)  # per joint
            sysm = float(np.sqrt(np.nanmean(np.sum(mean * mean, axis=-1)))) * 1e3
            scat = float(np.sqrt(np.nanmean(np.sum((r - mean) ** 2, axis=-1)))) * 1e3
            print(
                f"  {n:14} {label}: {len(r)} frames, RMS {rms_mm(r):5.1f}, systematic "
                f"{sysm:5.1f}, scatter {scat:5.1f}"
            )
    print(
        "(2) another session's calibration (set up again), refined on the first half, "
        "scored on the second half (torso / hands RMS mm)"
    )
    pairs = [
        ("h_2020-04-02", "h_2020-04-28"),
        ("h_2020-04-28", "h_2020-04-02"),
        ("s1_2020-04-19", "s2_2020-04-19"),
        ("s2_2020-04-19", "s1_2020-04-19"),
    ]
    for src, dst in pairs:
        ref, oth = data[dst]
        n = len(ref.times_ns)
        h = n // 2
        second = slice(h, n)
        installed = own[src]
        p = RefineParams(mode="apply", time_offset_search_ms=0.0)
        rf = OnlineRefiner(("master", "sub"), "master", p)
        for k in range(h):
            rf.add_frame(
                "master", int(ref.times_ns[k]), ref.positions_in_camera_m[k], ref.confidence[k]
            )
            rf.add_frame(
                "sub", int(oth.times_ns[k]), oth.positions_in_camera_m[k], oth.confidence[k]
            )
        r = rf.refine(
            "sub",
            0,
            reference_offset_ns=0,
            current_offset_ns=0,
            installed=(installed, 0),
            mean_in_reference_m=np.zeros((32, 3)),
            sigma_m=0.007,
            joint_correlation=0.6,
            correlation_time_s=0.5,
            bias_sigma_m=0.003,
        )
        rs, os_ = sub(ref, second), sub(oth, second)
        before = [rms_mm(residuals(rs, os_, installed, js)) for js in (TORSO, HANDS)]
        oracle = [rms_mm(residuals(rs, os_, own[dst], js)) for js in (TORSO, HANDS)]
        if r is None:
            print(f"  {src} → {dst}: too few frames to refine")
            continue
        after = [rms_mm(residuals(rs, os_, r.reference_T_other, js)) for js in (TORSO, HANDS)]
        why = "usable" if r.usable else "refused: " + "; ".join(r.reasons)
        print(
            f"  {src} calibration on {dst}: before {before[0]:.0f} / {before[1]:.0f}, after "
            f"{after[0]:.0f} / {after[1]:.0f} (own calibration {oracle[0]:.0f} / {oracle[1]:.0f}); "
            f"moved {r.moved_m * 100:.1f} cm, turned {r.turned_deg:.1f}°, {h} frames, {why}"
        )
    print(
        "(3) per-joint bias model (mean residual per joint) learned on the first half, applied "
        "to the held-back second half (own calibration from the first half), RMS mm"
    )
    for n in names:
        ref, oth = data[n]
        m = len(ref.times_ns)
        h = m // 2
        T = fit(sub(ref, slice(0, h)), sub(oth, slice(0, h)))
        for label, js in (("torso", TORSO), ("hands", HANDS)):
            train = residuals(sub(ref, slice(0, h)), sub(oth, slice(0, h)), T, js)
            test = residuals(sub(ref, slice(h, m)), sub(oth, slice(h, m)), T, js)
            bias = np.nan_to_num(np.nanmean(train, axis=0))
            print(
                f"  {n:14} {label}: held-back RMS {rms_mm(test):5.1f} → {rms_mm(test - bias):5.1f} "
                f"with the bias model"
            )
    print(
        "    across sessions (bias learned on one session, own calibrations, applied to another):"
    )
    for src, dst in pairs:
        for label, js in (("hands", HANDS),):
            train = residuals(*data[src], own[src], js)
            test = residuals(*data[dst], own[dst], js)
            bias = np.nan_to_num(np.nanmean(train, axis=0))
            print(f"  {src} → {dst} {label}: RMS {rms_mm(test):5.1f} → {rms_mm(test - bias):5.1f}")
    print(
        "(5) online offset alignment (handover.perception.align, the fusion's defaults): each "
        "sensor's hand offset from the pair's mean, learned frame by frame from the frames "
        "before; scored on each frame before it is learned from, as the jump of the hand if the "
        "other sensor were lost there (RMS mm over frames where both see the hand at MEDIUM)"
    )
    for n in names:
        ref, oth = data[n]
        m = len(ref.times_ns)
        T = fit(sub(ref, slice(0, m // 2)), sub(oth, slice(0, m // 2)))
        params = AlignParams()
        for side, j in (("left", int(Joint.HAND_LEFT)), ("right", int(Joint.HAND_RIGHT))):
            got = score_offsets(ref, oth, T, j, params)
            if got is None:
                print(f"  {n:14} {side} hand: no frame where both see it")
                continue
            frames, r, c, learned = got
            print(
                f"  {n:14} {side} hand: {frames} frames, jump if the other is lost "
                f"{r:5.1f} → {c:5.1f} mm ({learned} learning updates)"
            )
    print("(4) what `handover calibrate sensors` writes (default joints for the fit)")
    for n in names:
        ref, oth = data[n]
        f = solve_sensor_to_sensor(ref, oth)
        try:
            m = build_residual_model(ref, oth, f)
            u = build_sensor_fit_uncertainty(ref, oth, f, m)
        except ValueError as exc:
            print(f"  {n:14} no model: {exc}")
            continue
        norms = np.linalg.norm(np.asarray(m.mean_in_reference_m), axis=1) * 1e3
        print(
            f"  {n:14} {len(m.joints)} joints, {m.n_frames} frames: scatter {m.sigma_m * 1e3:.1f} "
            f"mm, joint correlation {m.joint_correlation:.2f}, bias {m.bias_sigma_m * 1e3:.1f} mm, "
            f"joint means {norms.min():.1f}-{norms.max():.1f} mm (median "
            f"{float(np.median(norms)):.1f}); promise {np.degrees(u.rotation_sigma_rad):.2f}° / "
            f"{u.translation_sigma_m * 1e3:.1f} mm"
        )


if __name__ == "__main__":
    main()
