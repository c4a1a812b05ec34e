"""Palm-mode flips in Table I's runs, and the per-sensor palm normals behind one (README,
"Table I": the one wrong_mode).

``count METHOD``: for each experiment, the Table I runs (seed 0, 30 repetitions) in which the
planner's palm mode changed after it was first set (the receiver never turns their palms).
``trace METHOD EXP REP T0 T1``: each sensor's palm normal (its z component) and eq. 3 weight
as the fusion votes, and the mode, between T0 and T1 s. Instrumented: wraps
``HandoverPlanner.step`` and the fusion's ``update_palm_mode``, and changes nothing they do.

    python docs/checks/runs/palm_flips.py count weighted
    python docs/checks/runs/palm_flips.py trace kalman 4 29 4.9 5.2
"""

from __future__ import annotations

import argparse
from typing import Any

from handover.bench import lockstep
from handover.bench.runs import seed_for
from handover.perception import fusion as fusion_mod
from handover.perception.fusion import FusionParams
from handover.planning import strategy
from handover.sim.scenario import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=("count", "trace"))
    ap.add_argument("method")
    ap.add_argument("rest", nargs="*", type=float, help="trace: EXP REP T0 T1")
    a = ap.parse_args()
    sc = load_scenario("default")
    settings = lockstep.SimSettings(fusion=FusionParams(method=a.method))
    cur: dict[str, Any] = {"flips": 0, "votes": []}
    planner_step = strategy.HandoverPlanner.step

    def step(self: strategy.HandoverPlanner, now_ns: int, *args: Any, **kw: Any) -> Any:
        before = self._mode
        out = planner_step(self, now_ns, *args, **kw)
        if before not in ("unknown", self._mode):
            cur["flips"] += 1
        return out

    vote = fusion_mod.update_palm_mode

    def palm(state: Any, t_s: float, normals: list[Any], weights: list[float], p: Any) -> Any:
        mode = vote(state, t_s, normals, weights, p)
        z = ["-" if n is None else f"{float(n[2]):+.2f}" for n in normals]
        cur["votes"].append((t_s, z, [f"{w:.2f}" for w in weights], mode))
        return mode

    strategy.HandoverPlanner.step = step  # type: ignore[method-assign]
    fusion_mod.update_palm_mode = palm  # type: ignore[assignment]
    if a.what == "count":
        for e in (1, 2, 3, 4):
            flipped = []
            for rep in range(30):
                cur["flips"] = 0
                r = lockstep.run_handover(sc, e, seed_for(0, e, rep), settings)
                if cur["flips"]:
                    flipped.append(f"rep {rep}: {cur['flips']} flips, {r.reason}")
            print(f"{a.method} exp {e}: {len(flipped)} of 30 runs flip; {flipped}", flush=True)
        return
    e, rep, t0, t1 = int(a.rest[0]), int(a.rest[1]), a.rest[2], a.rest[3]
    r = lockstep.run_handover(sc, e, seed_for(0, e, rep), settings)
    print(f"{a.method} exp {e} rep {rep}: {r.reason}, {r.detail}")
    print(f"normal z and weight per sensor ({', '.join(sc.sensor_ids)}); one side (the first vote)")
    for t_s, z, w, mode in cur["votes"][::2]:
        if t0 <= t_s <= t1:
            print(f"  {t_s:6.2f} s  z {' '.join(z)}  w {' '.join(w)}  mode {mode}")


if __name__ == "__main__":
    main()
