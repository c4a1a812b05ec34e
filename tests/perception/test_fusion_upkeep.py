"""The fusion's calibration upkeep runs after a frame's output (the service publishes between
the two halves), and none of it is lost when a caller never asks for it."""

from __future__ import annotations

from typing import Any

import numpy as np

from handover.codec import encode
from handover.perception.fusion import FusionEngine, FusionParams
from handover.perception.refine import RefineParams
from handover.sim.calibration import build_sim_calibration
from handover.sim.scenario import Scenario, SensorMoveSpec, load_scenario
from handover.sim.sessions import simulate_tracking_session
from handover.sim.world import World

SEED = 3


def _knocked_bottom() -> Scenario:
    sc = load_scenario("default")
    move = SensorMoveSpec(
        at_s=8.0, translation_m=(0.05, 0, 0), rotation_deg=(0, 0, 3.0), random_direction=True
    )
    sens = [
        s.model_copy(update={"moves": (move,)}) if s.sensor_id == "bottom" else s
        for s in sc.sensors
    ]
    return sc.model_copy(update={"sensors": tuple(sens)})


def _engines(sc: Scenario) -> tuple[FusionEngine, FusionEngine]:
    cal = build_sim_calibration(sc, World(sc, 1, SEED).rng_calibration)
    params = FusionParams(method="weighted", refine=RefineParams(mode="apply"))
    return FusionEngine(sc.sensor_ids, cal, params), FusionEngine(sc.sensor_ids, cal, params)


def _events(eng: FusionEngine) -> list[tuple[int, str, str, str]]:
    return [(e.t_ns, e.kind, e.sensor_id, e.message) for e in eng.take_events()]


def test_upkeep_left_to_the_next_frame_is_done_there_and_changes_nothing() -> None:
    sc = _knocked_bottom()
    frames = simulate_tracking_session(sc, SEED, 20.0)
    rows = sorted((f.host_time_ns, sid, f) for sid, fs in frames.items() for f in fs)
    finished, lazy = _engines(sc)
    ev_finished: list[tuple[int, str, str, str]] = []
    ev_lazy: list[tuple[int, str, str, str]] = []
    for t, _, f in rows:
        a = finished.fuse_frame(f, t + 2_000_000)
        finished.finish_frame()
        b = lazy.fuse_frame(f, t + 2_000_000)  # its upkeep waits for the next frame
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert encode(a) == encode(b)
        ev_finished += _events(finished)
        ev_lazy += _events(lazy)
    lazy.finish_frame()
    ev_lazy += _events(lazy)
    kinds = [k for _, k, _, _ in ev_finished]
    assert "flagged" in kinds and "applied" in kinds, kinds  # the upkeep did act
    assert ev_lazy == ev_finished
    pa = finished.calibration.for_sensor("bottom")
    pb = lazy.calibration.for_sensor("bottom")
    np.testing.assert_array_equal(pa.position_in_robot_m, pb.position_in_robot_m)
    assert finished.counters == lazy.counters


def test_the_drift_test_sees_a_frame_only_when_its_upkeep_is_done() -> None:
    sc = _knocked_bottom()
    frames = simulate_tracking_session(sc, SEED, 4.0)
    rows = sorted((f.host_time_ns, sid, f) for sid, fs in frames.items() for f in fs)
    eng, _ = _engines(sc)
    drift = eng._drift
    assert drift is not None
    seen: list[str] = []
    orig = drift.add_frame

    def add_frame(sensor_id: str, *args: Any) -> None:
        seen.append(sensor_id)
        orig(sensor_id, *args)

    drift.add_frame = add_frame  # type: ignore[method-assign]
    for t, _, f in rows:
        before = len(seen)
        out = eng.fuse_frame(f, t + 2_000_000)
        assert len(seen) == before  # the output is made before this frame's upkeep
        eng.finish_frame()
        fed = out is not None and f.body is not None
        assert seen[before:] == ([f.sensor_id] if fed else [])
    assert len(seen) > 100
