"""Where the gripper's place comes from at delivery, and what a line fit would give instead
(README, "Two ways to run").

At the planner's step from ``track`` to delivery, for each hand: the still hands' mean (what
the place is computed from) against the true hand now; split into the sensors' error left in
the mean (fused mean against the true hands' mean over the same ticks) and the hands' own
motion since the mean began (true mean against true now); and the least-squares line through
the same fused samples, evaluated now. Instrumented: it wraps ``HandoverPlanner.step`` and
reads the planner's still-hands window, and changes nothing the planner does.

    python docs/checks/runs/release_error.py --method weighted --seeds 10
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
from _instrument import keep_world  # this folder's shared hook

from handover.bench import lockstep
from handover.bench.runs import seed_for
from handover.perception.fusion import FusionParams
from handover.planning import strategy
from handover.sim.scenario import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--method", default="weighted")
    ap.add_argument(
        "--seeds", type=int, default=10, help="Table I's first N seeds of each experiment"
    )
    a = ap.parse_args()
    cur: dict[str, Any] = {}
    keep_world(cur)
    planner_step = strategy.HandoverPlanner.step

    def step(self: strategy.HandoverPlanner, now_ns: int, *args: Any, **kw: Any) -> Any:
        before = self.state
        out = planner_step(self, now_ns, *args, **kw)
        t = now_ns / 1e9
        cur["truth"].append((t, *cur["world"].true_hands_in_robot(t)))
        s = self._still
        if before == "track" and self.state in ("deliver", "release") and s.still:
            assert s._still_since_s is not None
            i = s._first(s._t[s._lo : s._hi] >= max(s._still_since_s, t - s.p.max_average_s))
            ts, fused = s._t[i : s._hi], s._xyz[i : s._hi, :2]
            mean = fused.mean(axis=0)
            tc = ts - ts.mean()
            slope = (tc[:, None, None] * (fused - mean)).sum(axis=0) / float(np.dot(tc, tc))
            line_now = mean + slope * (t - ts.mean())
            tt = np.array([x[0] for x in cur["truth"]])
            true = np.array([[x[1], x[2]] for x in cur["truth"]])
            true_mean, true_now = true[tt >= ts[0]].mean(axis=0), true[-1]
            d = lambda x, y: np.linalg.norm(x - y, axis=1)  # noqa: E731
            cur["at"] = {
                "mean": d(mean, true_now),
                "line": d(line_now, true_now),
                "sensors": d(mean, true_mean),
                "motion": d(true_mean, true_now),
                "window_s": float(ts[-1] - ts[0]),
            }
        return out

    strategy.HandoverPlanner.step = step  # type: ignore[method-assign]
    sc = load_scenario("default")
    settings = lockstep.SimSettings(fusion=FusionParams(method=a.method))
    for e in (1, 2, 3, 4):
        got = []
        for seed in (seed_for(0, e, rep) for rep in range(a.seeds)):  # Table I's seeds
            cur.clear()
            cur["truth"] = []
            r = lockstep.run_handover(sc, e, seed, settings)
            if "at" in cur:
                got.append((r.success, cur["at"]))
        per_hand = {
            k: np.concatenate([g[k] for _, g in got]) * 100
            for k in ("mean", "line", "sensors", "motion")
        }
        print(
            f"exp {e} {a.method}: {len(got)} runs delivering ({sum(ok for ok, _ in got)} delivered); "
            f"per hand, cm from the true hand now: mean {per_hand['mean'].mean():.2f} "
            f"({int((per_hand['mean'] > 5).sum())} > 5), line fit {per_hand['line'].mean():.2f} "
            f"({int((per_hand['line'] > 5).sum())} > 5); the mean's sensors part "
            f"{per_hand['sensors'].mean():.2f}, motion part {per_hand['motion'].mean():.2f}; "
            f"window {np.mean([g['window_s'] for _, g in got]):.2f} s",
            flush=True,
        )


if __name__ == "__main__":
    main()
