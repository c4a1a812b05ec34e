"""The wander's correlation between the joints of a frame on the real synchronised pairs, per
joint group as the sensor model draws it (the body; each hand), and how far the estimator
scatters at these sizes (issue 11; stop 27).

The recordings are andyj1/kinect (MIT), not committed; extract them and pass their folder:

    git -C MIRROR show 0f6e4fb:saved_data/joints_sync_1.csv > DIR/h0402_1.csv   # and _2
    git -C MIRROR show 8e712c3:saved_data/joints_sync_1.csv > DIR/h0428_1.csv   # and _2
    .venv/bin/python docs/checks/real_pairs/joint_correlation.py DIR

Each pair goes through ``handover sim fit-sensor``'s own pair measurement
(:func:`handover.sim.sensor_fit.measure_pair`: the rigid fit, each joint's median offset
removed, the estimator of ``handover calibrate sensors``). For the hands it also prints each
hand's pairwise correlations (Pearson, axes pooled), a second view of the same quantity.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from handover.k4abt import Confidence, Joint
from handover.sim.sensor_fit import _joint_correlation, measure_pair
from handover.tools.fit_sensor import load_recording_track

NAMES = ("WRIST", "HAND", "HANDTIP", "THUMB")


def pairwise(folder: Path, name: str) -> None:
    from handover.perception.calibration import solve_horn_robust
    from handover.sim.sensor_fit import _ALIGN_JOINTS

    a = load_recording_track(folder / f"{name}_1.csv", time_known=False)
    b = load_recording_track(folder / f"{name}_2.csv", time_known=False)
    n = min(len(a.times_ns), len(b.times_ns))
    ok = a.tracked[:n] & b.tracked[:n]
    pa, pb = a.positions_m[:n][ok], b.positions_m[:n][ok]
    ca = a.confidence[:n][ok] >= int(Confidence.MEDIUM)
    cb = b.confidence[:n][ok] >= int(Confidence.MEDIUM)
    al = np.array(_ALIGN_JOINTS)
    both = ca[:, al] & cb[:, al]
    tr = solve_horn_robust(pa[:, al][both], pb[:, al][both]).transform
    res = pa - tr.apply(pb.reshape(-1, 3)).reshape(pb.shape)
    for side in ("LEFT", "RIGHT"):
        js = [int(Joint[f"{j}_{side}"]) for j in NAMES]
        m = (ca[:, js] & cb[:, js]).all(axis=1)
        r = res[m][:, js]
        sc = r - np.median(r, axis=0)
        c = np.corrcoef(sc.transpose(1, 0, 2).reshape(4, -1))
        off = c[~np.eye(4, dtype=bool)]
        print(
            f"  {name} {side.lower():5}: {int(m.sum())} frames with all four joints MEDIUM in "
            f"both; pairwise correlation of the scatter mean {off.mean():.2f} "
            f"(median {np.median(off):.2f}, {off.min():.2f} to {off.max():.2f})"
        )


def spread(n_rows: int, rho: float, trials: int = 400) -> tuple[float, float, float]:
    """5 / 50 / 95 % of the estimator on synthetic heavy-tailed groups of four joints."""
    rng = np.random.default_rng(1)
    est = []
    for _ in range(trials):
        own = rng.standard_t(3, (n_rows, 4, 3))
        common = rng.standard_t(3, (n_rows, 1, 3))
        x = math.sqrt(1 - rho) * own + math.sqrt(rho) * common
        est.append(_joint_correlation(x - x.mean(axis=0)))
    q = np.percentile(est, [5, 50, 95])
    return float(q[0]), float(q[1]), float(q[2])


def main() -> None:
    folder = Path(sys.argv[1])
    print("fit-sensor's pair measurement (joint correlation per class; hands: each hand a group)")
    for name in ("h0402", "h0428"):
        a = load_recording_track(folder / f"{name}_1.csv", time_known=False)
        b = load_recording_track(folder / f"{name}_2.csv", time_known=False)
        p = measure_pair(name, a, b)
        print(
            f"  {name}: {p.frames} frames, hands {p.joint_correlation['hands']:.3f}, torso "
            f"{p.joint_correlation['torso']:.3f}"
        )
    print("each hand's joints, pairwise (WRIST, HAND, HANDTIP, THUMB)")
    for name in ("h0402", "h0428"):
        pairwise(folder, name)
    print("the estimator on synthetic groups of four (Student-t 3 dof), 140 rows: 5 / 50 / 95 %")
    for rho in (0.0, 0.12, 0.3):
        lo, mid, hi = spread(140, rho)
        print(f"  true {rho:.2f}: {lo:.3f} / {mid:.3f} / {hi:.3f}")


if __name__ == "__main__":
    main()
