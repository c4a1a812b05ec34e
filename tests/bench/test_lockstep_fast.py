"""The lockstep simulation on its compiled parts gives the reference's handovers.

The same seeds (experiments 1-4, two fusion methods and one single sensor; deliveries and
failures both) run once on the reference (``arm_step="python"``: the Python loop, one tick per
simulated ms; and the sensors' occlusion rays in numpy) and once on the fast path
(``arm_step="compiled"``: the C++ step in batches up to the next event; the rays in
:mod:`handover._fastgeom`). Equal: verdict, reason, duration, simulated time, planner events,
every counter; the arm joints at every planner tick within 1e-9 rad.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from handover.bench.lockstep import HandoverResult, SimSettings, run_handover
from handover.bench.table1 import seed_for
from handover.perception.fusion import FusionParams
from handover.sim import fast_arm, geometry
from handover.sim.scenario import load_scenario

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        fast_arm.compiled_step_error() is not None,
        reason=f"compiled step unavailable: {fast_arm.compiled_step_error()}",
    ),
    pytest.mark.skipif(not geometry.compiled_geometry(), reason="handover._fastgeom is not built"),
]

SC = load_scenario("default")
# (method, experiment, repetition): repetition 0 of each, and one that fails by place (which
# repetitions do depends on the noise sample: docs/results/table1_hand_wander/runs.csv)
CASES = [(m, e, 0) for m in ("weighted", "kalman", "top") for e in (1, 2, 3, 4)] + [
    ("weighted", 2, 10)
]


@cache
def run(method: str, experiment: int, rep: int, arm_step: str) -> HandoverResult:
    settings = SimSettings(fusion=FusionParams(method=method), arm_step=arm_step)  # type: ignore[arg-type]
    fast_rays = geometry._compiled
    if arm_step == "python":
        geometry._compiled = None  # the reference rays too (numpy)
    try:
        return run_handover(SC, experiment, seed_for(0, experiment, rep), settings, trace=True)
    finally:
        geometry._compiled = fast_rays


@pytest.mark.parametrize(("method", "experiment", "rep"), CASES)
def test_compiled_step_gives_the_reference_handover(method: str, experiment: int, rep: int) -> None:
    ref, fast = run(method, experiment, rep, "python"), run(method, experiment, rep, "compiled")
    assert fast.as_dict() | {"error_left_m": None, "error_right_m": None} == ref.as_dict() | {
        "error_left_m": None,
        "error_right_m": None,
    }
    for a, b in ((ref.error_left_m, fast.error_left_m), (ref.error_right_m, fast.error_right_m)):
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert abs(a - b) < 1e-9
    assert fast.events == ref.events
    assert fast.counters == ref.counters
    assert ref.trace is not None and fast.trace is not None
    assert fast.trace.arm_t_s == ref.trace.arm_t_s and len(ref.trace.arm_t_s) > 100
    dq = np.abs(np.array(fast.trace.arm_q_rad) - np.array(ref.trace.arm_q_rad))
    assert float(dq.max()) < 1e-9


def test_the_seeds_cover_deliveries_and_failures() -> None:
    results = [run(m, e, r, "python") for m, e, r in CASES]
    assert any(r.success for r in results)
    assert len({r.reason for r in results if not r.success}) >= 2
