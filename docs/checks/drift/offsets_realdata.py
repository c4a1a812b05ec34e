"""Section 5 of realdata.py (the fusion's hand offsets, handover.perception.align) straight from
the andyj1/kinect CSVs (MIT; not committed): give a git clone of andyj1/kinect.

    .venv/bin/python docs/checks/drift/offsets_realdata.py /path/to/andyj1-kinect.git

Each h session is a wired-sync master/subordinate pair, frame-synchronous, at the commits named
in scenarios/sensors/fitted.toml. The other sensor is calibrated onto the reference on the first
half (robust Horn, drift joints); the jump of the hand if the other sensor were lost is scored on
each frame before it is learned from (RMS mm over frames where both see the hand at MEDIUM).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from handover.k4abt import Confidence, Joint
from handover.perception.align import (
    AlignParams,
    HandOffsetState,
    applied_offset,
    update_hand_offsets,
)
from handover.perception.calibration import BodyTrack, solve_sensor_to_sensor
from handover.perception.drift import DRIFT_JOINTS
from handover.spatial import Pose

SESSIONS = {
    "h_2020-04-02": "0f6e4fbfb6b5ddec75503bcf6ec3461cc3131c8d",
    "h_2020-04-28": "8e712c31cf7c6e2caa128d24c8664d3f175d0119",
}
_LEVELS = {"High": 3, "Medium": 2, "Low": 1}


def read_track(repo: str, commit: str, part: int) -> BodyTrack:
    """One sensor's joints_sync_{part}.csv: 32 rows per capture (mm, the SDK's level text)."""
    text = subprocess.run(
        ["git", "-C", repo, "show", f"{commit}:saved_data/joints_sync_{part}.csv"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    rows = [line.split(",") for line in text.splitlines()[2:] if line.strip()]
    n = len(rows) // 32
    rows = rows[: n * 32]
    pos = np.array([[float(r[2]), float(r[3]), float(r[4])] for r in rows]) / 1000.0
    levels = [next((v for k, v in _LEVELS.items() if r[9].startswith(k)), 0) for r in rows]
    return BodyTrack(
        np.arange(n, dtype=np.int64) * 33_333_333,  # frame-synchronous
        pos.reshape(n, 32, 3),
        np.array(levels, dtype=np.uint8).reshape(n, 32),
    )


def score_offsets(
    ref: BodyTrack, oth: BodyTrack, T: Pose, joint: int, params: AlignParams
) -> tuple[int, float, float, int] | None:
    """(frames both see the hand at MEDIUM, RMS jump without / with the offsets in mm, learning
    updates) for one hand, the offsets learned frame by frame; None if no frame has both."""
    st = HandOffsetState(2)
    raw, corr, learned = [], [], 0
    for k in range(len(ref.times_ns)):
        t = float(ref.times_ns[k]) / 1e9
        pa = ref.positions_in_camera_m[k, joint]
        pb = T.apply(oth.positions_in_camera_m[k, joint][None])[0]
        ca = bool(ref.confidence[k, joint] >= Confidence.MEDIUM)
        cb = bool(oth.confidence[k, joint] >= Confidence.MEDIUM)
        if ca and cb:
            mid = 0.5 * (pa + pb)
            for i, p in ((0, pa), (1, pb)):
                raw.append(np.linalg.norm(p - mid))
                corr.append(np.linalg.norm(p - applied_offset(st, i, t, params) - mid))
        learned += update_hand_offsets(st, 0, t, pa, ca, params)
        learned += update_hand_offsets(st, 1, t, pb, cb, params)
    if not raw:
        return None
    r, c = (float(np.sqrt(np.mean(np.square(x)))) * 1e3 for x in (raw, corr))
    return len(raw) // 2, r, c, learned


def main() -> None:
    repo = sys.argv[1]
    params = AlignParams()
    for name, commit in SESSIONS.items():
        ref, oth = read_track(repo, commit, 1), read_track(repo, commit, 2)
        m = len(ref.times_ns)
        h = slice(0, m // 2)
        T = solve_sensor_to_sensor(
            BodyTrack(ref.times_ns[h], ref.positions_in_camera_m[h], ref.confidence[h]),
            BodyTrack(oth.times_ns[h], oth.positions_in_camera_m[h], oth.confidence[h]),
            joints=DRIFT_JOINTS,
        ).transform
        for side, j in (("left", int(Joint.HAND_LEFT)), ("right", int(Joint.HAND_RIGHT))):
            got = score_offsets(ref, oth, T, j, params)
            assert got is not None, "the h sessions see both hands together"
            n, r, c, learned = got
            print(
                f"{name} {side:5} hand: {n} frames, jump if the other is lost "
                f"{r:5.1f} -> {c:5.1f} mm ({learned} learning updates)"
            )


if __name__ == "__main__":
    main()
