"""Where a simulated handover's CPU goes: each part's share of whole lockstep runs.

    .venv/bin/python docs/results/fast/handover_parts.py [REPS]   # → handover_parts.txt

Runs Table I's first REPS seeds (default 2) of every method and experiment on the default path
(the compiled parts where built) and times, per call, the parts of the loop: the simulated side
(sensor capture, of which the occlusion rays; the receiver's body; the arms' geometry for the
sensors) and the software under test (fusion, planner, arm control loop). The rest is the
lockstep loop itself, the arm step and everything called less than per frame. The wrappers cost
a little themselves (~1 µs a call), so the shares are of a slightly slower run. CPU time of
this process throughout (the shares hold on a busy machine too).

The point is the floor: the software under test is the same Python the services run, so a
Table I cannot take less than its share of today's time, however fast the simulated side.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from handover.bench.lockstep import SimSettings, run_handover
from handover.bench.runs import seed_for
from handover.perception.fusion import FusionEngine, FusionParams
from handover.planning.strategy import HandoverPlanner
from handover.robot.loop import ArmControlLoop
from handover.sim import geometry, human, sensor_model, world
from handover.sim.scenario import load_scenario

SPENT: Counter[str] = Counter()
SOFTWARE = ("fusion.on_frame", "planner.step", "loop.state", "loop.on_target")


def timed(owner: Any, name: str, label: str) -> None:
    fn: Callable[..., Any] = getattr(owner, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            SPENT[label] += time.process_time() - t0

    setattr(owner, name, wrapper)


def main() -> None:
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 2
    timed(sensor_model.SensorModel, "capture", "sensor.capture")
    timed(sensor_model.SensorModel, "visibility", "  of which visibility")
    timed(sensor_model, "cast_rays", "    of which rays")
    timed(human.ReceiverModel, "joints", "receiver.joints")
    timed(world.World, "set_arms", "world.set_arms")
    from handover.bench import lockstep

    timed(lockstep, "arm_segments_in_robot", "arm_segments")
    timed(FusionEngine, "on_frame", "fusion.on_frame")
    timed(HandoverPlanner, "step", "planner.step")
    timed(ArmControlLoop, "state", "loop.state")
    timed(ArmControlLoop, "on_target", "loop.on_target")
    sc = load_scenario("default")
    run_handover(sc, 1, seed_for(0, 1, 0), SimSettings())  # warm-up (caches, imports)
    SPENT.clear()
    sim_s = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    for method in ("top", "bottom", "average", "weighted", "kalman"):
        for e in (1, 2, 3, 4):
            for r in range(reps):
                res = run_handover(
                    sc, e, seed_for(0, e, r), SimSettings(fusion=FusionParams(method=method))
                )
                sim_s += res.sim_time_s
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(
        f"{20 * reps} handovers, {sim_s:.0f} s simulated, {wall:.1f} s wall, {cpu:.1f} s CPU "
        f"({cpu / sim_s:.3f} CPU s per simulated s); compiled geometry: "
        f"{geometry.compiled_geometry()}"
    )
    for label, s in SPENT.most_common():
        print(f"  {label:26s} {s:7.2f} s  {100 * s / cpu:5.1f} %")
    top = sum(s for k, s in SPENT.items() if not k.startswith(" "))
    soft = sum(SPENT[k] for k in SOFTWARE)
    rest = cpu - top
    print(f"  {'rest (loop, arm step, ...)':26s} {rest:7.2f} s  {100 * rest / cpu:5.1f} %")
    print(
        f"software under test (fusion, planner, arm loop): {100 * soft / cpu:.1f} % of the CPU: "
        f"with a free simulation a run would still take {soft / cpu:.2f} of today's"
    )


if __name__ == "__main__":
    main()
