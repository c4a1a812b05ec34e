"""One cell of a sweep, run again with the calibration upkeep's events and the planner's last
transitions printed: what happened in a knocked run, and when (issue 14).

    .venv/bin/python docs/checks/drift/knocked_events.py SWEEP.toml EXPERIMENT CELL REPS [METHOD]
    .venv/bin/python docs/checks/drift/knocked_events.py docs/sweeps/drift_table1_20.toml 2 1 0,1,2

The runs are the sweep's own (its scenario, settings and seeds), so they repeat its rows.
"""

from __future__ import annotations

import sys

from handover.bench.lockstep import SimSettings, run_handover
from handover.bench.runs import code_version
from handover.bench.sweep import load_sweep, plan_runs
from handover.sim.scenario import Scenario


def main() -> None:
    path, e, cell = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    reps = {int(x) for x in sys.argv[4].split(",")}
    method = sys.argv[5] if len(sys.argv) > 5 else "weighted"
    for t in plan_runs(load_sweep(path), code_version()):
        if (t.experiment, t.cell, t.method) != (e, cell, method) or t.rep not in reps:
            continue
        res = run_handover(
            Scenario.model_validate(t.scenario), e, t.seed, SimSettings.model_validate(t.settings)
        )
        print(f"rep {t.rep}: {res.reason}, {res.detail}, duration {res.duration_s}")
        for when, kind, sensor, message in res.calibration_events:
            print(f"  {when:6.2f} {kind:11} {sensor}: {message[:220]}")
        for when, src, dst, why in res.events[-4:]:
            print(f"  {when:6.2f} planner {src} -> {dst}: {why}")


if __name__ == "__main__":
    main()
