"""Two changes tried for the refined cells of the knocked-sensor sweep, measured and not taken
(README, "Table I with a knocked sensor", stop 22).

Arms, on ``docs/sweeps/drift_table1.toml``'s two refined cells (bottom knocked, top knocked)
with ``--reps`` repetitions, weighted and kalman, Exp-1..4:

* ``base``: the shipped code;
* ``restart``: the planner's still-hands average starts afresh when an applied refinement's
  blend ends (its older samples were fused with the transform that no longer holds);
* ``restart`` with ``--hold-deg D``: also, a flagged sensor stays unresolved (the planner
  holds delivery) until its applied refinement's rotation standard error is at most D°.

Instrumented (it wraps ``FusionEngine._try_refinement``, ``HandoverPlanner._update_location``
and ``FusionEngine.unresolved_drift``); rows go to ``--out`` as JSON. ``--compare A.json B.json
[C.json]`` prints the table and paired counts.

    python docs/checks/drift/refine_ab.py base --reps 10 --out base.json
    python docs/checks/drift/refine_ab.py restart --reps 10 --out restart.json
    python docs/checks/drift/refine_ab.py restart --hold-deg 0.5 --reps 10 --out hold.json
    python docs/checks/drift/refine_ab.py --compare base.json restart.json hold.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import binomtest

from handover.bench import sweep as sweep_mod
from handover.bench.runs import RunTask, run_task
from handover.perception import fusion as fusion_mod
from handover.planning import strategy

SWEEP = Path(__file__).resolve().parents[2] / "sweeps" / "drift_table1.toml"
REFINED_CELLS = (1, 2)
_restart_ns: list[int | None] = [None]  # one run at a time per process


def _patch(restart: bool, hold_deg: float | None) -> None:
    if hold_deg is not None:
        shipped = fusion_mod.FusionEngine.unresolved_drift

        def unresolved(self: fusion_mod.FusionEngine) -> tuple[str, ...]:
            held = shipped.fget(self)  # type: ignore[attr-defined]
            extra = tuple(
                s
                for s in self._flagged
                if s not in held
                and s in self._applied
                and self._applied[s].rotation_se_deg > hold_deg
            )
            return held + extra

        fusion_mod.FusionEngine.unresolved_drift = property(unresolved)  # type: ignore[method-assign,assignment]
    if not restart:
        return
    init = fusion_mod.FusionEngine.__init__
    try_refinement = fusion_mod.FusionEngine._try_refinement
    update_location = strategy.HandoverPlanner._update_location

    def new_init(self: fusion_mod.FusionEngine, *a: Any, **k: Any) -> None:
        init(self, *a, **k)
        _restart_ns[0] = None

    def new_try(
        self: fusion_mod.FusionEngine, sensor_id: str, since_ns: int, now_ns: int, full: bool
    ) -> None:
        n = len(self._events)
        try_refinement(self, sensor_id, since_ns, now_ns, full)
        if any(e.kind == "applied" for e in list(self._events)[n:]):
            _restart_ns[0] = now_ns + int(self.params.refine.blend_s * 1e9)

    def new_update(self: strategy.HandoverPlanner, now_ns: int, hands: Any) -> None:
        r = _restart_ns[0]
        if r is not None and now_ns >= r:
            self._still.reset()
            _restart_ns[0] = None
        update_location(self, now_ns, hands)

    fusion_mod.FusionEngine.__init__ = new_init  # type: ignore[method-assign]
    fusion_mod.FusionEngine._try_refinement = new_try  # type: ignore[method-assign]
    strategy.HandoverPlanner._update_location = new_update  # type: ignore[method-assign]


def _go(t: RunTask) -> dict[str, Any]:
    row = run_task(t)
    row["cell"], row["rep"] = t.cell, t.rep
    return row


def _compare(paths: list[str]) -> None:
    arms = {
        p: {
            (r["cell"], r["method"], r["experiment"], r["seed"]): r
            for r in json.loads(Path(p).read_text())
        }
        for p in paths
    }
    base = arms[paths[0]]
    for p, d in arms.items():
        cells = {
            c: [
                sum(r["success"] for k, r in d.items() if k[:3] == (c, m, e))
                for m in ("weighted", "kalman")
                for e in (1, 2, 3, 4)
            ]
            for c in REFINED_CELLS
        }
        errs = [
            x for r in d.values() for x in (r["error_left_m"], r["error_right_m"]) if x is not None
        ]
        dur = [r["duration_s"] for r in d.values() if r["duration_s"]]
        print(
            f"{Path(p).stem}: {sum(r['success'] for r in d.values())} of {len(d)} delivered; "
            f"per cell, weighted Exp-1..4 then kalman: {cells}; median duration "
            f"{np.median(dur):.2f} s; mean gripper error {np.mean(errs) * 100:.2f} cm; "
            f"{dict(Counter(r['reason'] for r in d.values()))}"
        )
        if d is not base:
            only = sum(1 for k in base if d[k]["success"] and not base[k]["success"])
            lost = sum(1 for k in base if base[k]["success"] and not d[k]["success"])
            p_value = binomtest(only, only + lost).pvalue if only + lost else 1.0
            print(
                f"  against {Path(paths[0]).stem}: {only} only here, {lost} only there (McNemar p = {p_value:.2f})"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("arm", nargs="?", choices=("base", "restart"))
    ap.add_argument("--hold-deg", type=float)
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--compare", nargs="+")
    a = ap.parse_args()
    if a.compare:
        _compare(a.compare)
        return
    if a.arm is None or a.out is None:
        ap.error("give an arm and --out (or --compare)")
    _patch(a.arm == "restart", a.hold_deg)
    sw = dataclasses.replace(sweep_mod.load_sweep(SWEEP), reps=a.reps)
    tasks = [t for t in sweep_mod.plan_runs(sw) if t.cell in REFINED_CELLS]
    with multiprocessing.get_context("fork").Pool(a.jobs) as pool:  # fork: the patches carry over
        rows = list(pool.imap_unordered(_go, tasks, chunksize=1))
    a.out.write_text(json.dumps(rows))


if __name__ == "__main__":
    main()
