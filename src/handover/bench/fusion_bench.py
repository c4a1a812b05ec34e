"""Fusion cost per frame and tracking RMSE of every method on a scripted occlusion.

The scripted occlusion (:func:`handover.sim.sessions.simulate_scripted_occlusion`): a box slides
in under the receiver's hands and out again, closing the bottom sensor's view for a few seconds.
Beside the methods, an oracle that knows the truth picks, frame by frame, whichever sensor's
hand is closer: the best any per-frame selection could do.
"""

from __future__ import annotations

import time

import numpy as np

from handover.perception.fusion import BASE_METHODS, FusionEngine, FusionParams
from handover.sim.calibration import build_sim_calibration
from handover.sim.scenario import load_scenario
from handover.sim.sessions import simulate_scripted_occlusion
from handover.spatial import Side

__all__ = ["main", "run"]


def run(seeds: int = 5, scenario: str = "default") -> dict[str, dict[str, float]]:
    sc = load_scenario(scenario)
    methods = [*sc.sensor_ids, *BASE_METHODS]
    acc: dict[str, dict[str, list[float]]] = {
        m: {"err2": [], "valid": [], "cost": []} for m in [*methods, "oracle"]
    }
    for seed in range(seeds):
        so = simulate_scripted_occlusion(sc, seed)
        cal = build_sim_calibration(sc, np.random.default_rng(seed))
        for m in methods:
            eng = FusionEngine(sc.sensor_ids, cal, FusionParams(method=m))
            t0 = time.perf_counter()
            outs = [(ta, eng.on_frame(f, int(ta * 1e9))) for ta, f in so.frames]
            acc[m]["cost"].append((time.perf_counter() - t0) / len(so.frames) * 1e6)
            for ta, o in outs:
                if o is None or ta < 1.0:  # skip the tracker's start-up
                    continue
                i = max(int(np.searchsorted(so.truth_times_s, ta)) - 1, 0)
                for est, truth in (
                    (o.left, so.truth_left_in_robot_m[i]),
                    (o.right, so.truth_right_in_robot_m[i]),
                ):
                    acc[m]["err2"].append(float(np.sum((est.position_in_robot_m - truth) ** 2)))
                    acc[m]["valid"].append(float(est.valid))
        # oracle: per frame, the sensor whose (calibrated) hand is nearer the truth
        eng = FusionEngine(sc.sensor_ids, cal, FusionParams(method="weighted"))
        for ta, f in so.frames:
            if eng.on_frame(f, int(ta * 1e9)) is None or ta < 1.0:
                continue
            i = max(int(np.searchsorted(so.truth_times_s, ta)) - 1, 0)
            pairs: tuple[tuple[Side, np.ndarray], ...] = (
                ("left", so.truth_left_in_robot_m[i]),
                ("right", so.truth_right_in_robot_m[i]),
            )
            for side, truth in pairs:
                views = eng.sensor_views(side).values()
                cands = [v.position_in_robot_m for v in views if v.position_in_robot_m is not None]
                if cands:
                    acc["oracle"]["err2"].append(
                        min(float(np.sum((c - truth) ** 2)) for c in cands)
                    )
                    acc["oracle"]["valid"].append(1.0)
    out: dict[str, dict[str, float]] = {}
    for m, a in acc.items():
        e2 = np.array(a["err2"])
        v = np.array(a["valid"], dtype=bool)
        out[m] = {
            "rmse_cm": float(np.sqrt(e2.mean()) * 100) if e2.size else float("nan"),
            "rmse_valid_cm": float(np.sqrt(e2[v].mean()) * 100) if v.any() else float("nan"),
            "valid_pct": float(v.mean() * 100) if v.size else float("nan"),
            "cost_us_per_frame": float(np.mean(a["cost"])) if a["cost"] else float("nan"),
        }
    return out


def main(seeds: int = 5) -> dict[str, dict[str, float]]:
    r = run(seeds)
    print(f"fusion on a scripted occlusion of the bottom sensor ({seeds} seeds, both hands)")
    print(f"{'method':10} {'RMSE cm':>8} {'RMSE while valid':>17} {'valid %':>8} {'µs/frame':>9}")
    for m, x in r.items():
        print(
            f"{m:10} {x['rmse_cm']:8.2f} {x['rmse_valid_cm']:17.2f} {x['valid_pct']:8.0f} "
            f"{x['cost_us_per_frame']:9.0f}"
        )
    return r
