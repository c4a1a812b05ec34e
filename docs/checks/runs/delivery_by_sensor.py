"""Which sensor carried the hands in the 2 s before the planner chose to deliver, and how far
each one was from the true hands (README, "Table I", the one-sensor error budget).

For each Table I run given: per sensor and hand, over the frames of the 2 s before the step
from ``track`` to ``deliver``, how many frames the fusion used (not occluded), the mean error
of the reading it used (after the hand offset) and of the raw reading, against the true hand
at the same tick; the fused hand's mean error; and the planner's hands centre against the
true one at the decision. Instrumented: it wraps ``FusionEngine.on_frame`` and
``HandoverPlanner.step`` and changes nothing they do.

    python docs/checks/runs/delivery_by_sensor.py weighted 2 2,9,17
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
from _instrument import keep_world  # this folder's shared hook

from handover.bench import lockstep
from handover.bench.runs import seed_for
from handover.k4abt import HAND_JOINTS
from handover.perception import fusion as fusion_mod
from handover.perception.fusion import FusionParams
from handover.planning import strategy
from handover.sim.scenario import load_scenario

SIDES = ("left", "right")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("method")
    ap.add_argument("experiment", type=int)
    ap.add_argument("reps", help="comma-separated repetitions of Table I (seed 0)")
    a = ap.parse_args()
    cur: dict[str, Any] = {}
    keep_world(cur)
    on_frame = fusion_mod.FusionEngine.on_frame

    def frame(self: fusion_mod.FusionEngine, f: Any, *args: Any, **kw: Any) -> Any:
        out = on_frame(self, f, *args, **kw)
        i = self._index.get(f.sensor_id)
        if i is None:
            return out
        front = self._fronts[i]
        t = cur["now"]
        truth = dict(zip(SIDES, cur["world"].true_hands_in_robot(t), strict=True))
        for side in SIDES:
            v = front.views[side]
            raw = None
            if f.body is not None:
                cam = f.body.position_in_camera_m.astype(np.float64)
                raw = front.robot_T_camera.apply(cam)[HAND_JOINTS[side][0]]
            used = None if v.occluded else v.position_in_robot_m
            cur["rows"].append((t, f.sensor_id, side, raw, used, truth[side]))
        if out is not None:
            for side in SIDES:
                h = getattr(out, side)
                pos = np.asarray(h.position_in_robot_m) if h.valid else None
                cur["rows"].append((t, "fused", side, None, pos, truth[side]))
        return out

    planner_step = strategy.HandoverPlanner.step

    def step(self: strategy.HandoverPlanner, now_ns: int, *args: Any, **kw: Any) -> Any:
        cur["now"] = now_ns / 1e9
        before = self.state
        out = planner_step(self, now_ns, *args, **kw)
        if before == "track" and self.state == "deliver" and self.location is not None:
            tl, tr = cur["world"].true_hands_in_robot(now_ns / 1e9)
            cur["decision"] = (
                now_ns / 1e9,
                self.location.hands_centre_in_robot_m - 0.5 * (tl + tr),
            )
        return out

    fusion_mod.FusionEngine.on_frame = frame  # type: ignore[method-assign]
    strategy.HandoverPlanner.step = step  # type: ignore[method-assign]
    sc = load_scenario("default")
    settings = lockstep.SimSettings(fusion=FusionParams(method=a.method))
    cm = lambda v: np.array2string(np.mean(v, axis=0) * 100, precision=1) if v else "-"  # noqa: E731
    for rep in (int(x) for x in a.reps.split(",")):
        cur.clear()
        cur.update(rows=[], now=0.0)
        r = lockstep.run_handover(sc, a.experiment, seed_for(0, a.experiment, rep), settings)
        print(f"exp {a.experiment} rep {rep} {a.method}: {r.reason}, {r.detail}")
        if "decision" not in cur:
            continue
        td, centre_err = cur["decision"]
        print(f"  decision at {td:.2f} s; hands centre error {cm([centre_err])} cm")
        for src in (*sc.sensor_ids, "fused"):
            for side in SIDES:
                rows = [
                    x for x in cur["rows"] if x[1] == src and x[2] == side and td - 2 <= x[0] <= td
                ]
                used = [x[4] - x[5] for x in rows if x[4] is not None]
                raw = [x[3] - x[5] for x in rows if x[3] is not None]
                print(
                    f"  {src:7s}{side:6s}{len(used):3d} of {len(rows):3d} frames used; mean error "
                    f"cm: used {cm(used)}, raw {cm(raw)}"
                )


if __name__ == "__main__":
    main()
