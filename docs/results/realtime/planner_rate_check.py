"""Whether the planner's own 100 Hz ticks add to the pipeline's tail: the nominal case of
``handover bench pipeline --realtime`` with the planner at RATE_HZ instead of 100.

    python docs/results/realtime/planner_rate_check.py RATE_HZ     (results: README.md here)
"""

from __future__ import annotations

import sys
from pathlib import Path

from handover.bench import pipeline_bench as pb
from handover.tools.procs import ManagedProcess, handover_cmd
from handover.transport.zenoh_config import ZenohSettings

_start = pb._start_stage


def start(
    name: str, z: ZenohSettings, logs: Path, work_s: float = 0.0, priority: int = 0
) -> ManagedProcess:
    if name != "planner":
        return _start(name, z, logs, work_s, priority)
    argv = handover_cmd(
        "run", name, *z.to_args(),
        "--set", f"realtime_priority={priority}", "--set", f"rate_hz={sys.argv[1]}",
    )  # fmt: skip
    return ManagedProcess(name, argv, log_path=logs / f"{name}.log")


pb._start_stage = start
r = pb.run(10.0, cases=[pb.Case("1× (nominal)", 30.0)], realtime=True)
stages = r["1× (nominal)"]["stages"]
print(sys.argv[1], {k: (round(v["p50_ms"], 2), round(v["p99_ms"], 2)) for k, v in stages.items()})
