"""The simulated sensor source renders only the world of its own scenario."""

from __future__ import annotations

import time

import numpy as np
import pytest

from handover.adapters.sources import SourceContext, SourceFailed
from handover.adapters.sources import sim as sim_source
from handover.keys import SIM_WORLD
from handover.msgs import BodyFrame, WorldSnapshot
from handover.perception.receiver import ReceiverParams
from handover.sim.scenario import Scenario, load_scenario, scenario_digest
from handover.sim.world import World
from handover.spatial import matrix_to_wxyz
from tests.helpers import BusFactory, wait_until


def _snapshot(sc: Scenario, digest: str) -> WorldSnapshot:
    w = World(sc, 1, 0)
    joints, orient = w.receiver.joints(0.5)
    _, boxes = w.occluders()
    return WorldSnapshot(
        seq=1,
        stamp_ns=time.time_ns(),
        joints_in_world_m=joints,
        joint_orientations_in_world_wxyz=orient,
        base_pose_in_world=w.base.pose.copy(),
        boxes_center_m=boxes.center,
        boxes_wxyz=np.array([matrix_to_wxyz(R) for R in boxes.rotation]),
        boxes_half_extent_m=boxes.half_extent,
        arm_segments_in_world_m=np.zeros((0, 2, 3)),
        arm_radii_m=np.zeros(0),
        scenario_digest=digest,
    )


@pytest.mark.parametrize("same", [True, False])
def test_a_world_of_another_scenario_is_refused(bus_factory: BusFactory, same: bool) -> None:
    sc = load_scenario("default")
    world_bus, sensor_bus = bus_factory("world_t"), bus_factory("kinect_t")
    ctx = SourceContext(sensor_id="top", receiver=ReceiverParams(), bus=sensor_bus)
    src = sim_source.open_source(sim_source.Settings(scenario="default"), ctx)
    other = sc.model_copy(update={"description": "the same scene, edited"})
    digest = scenario_digest(sc if same else other)
    assert (digest == src.digest) is same
    pub = world_bus.publisher(SIM_WORLD, WorldSnapshot, block=True)
    snap = _snapshot(sc, digest)
    frames: list[BodyFrame] = []
    refused: list[str] = []

    def step() -> bool:
        pub.put(snap)  # the world publishes at its rate
        try:
            frames.extend(src.poll(time.time_ns()))
        except SourceFailed as exc:
            refused.append(str(exc))
        return bool(frames or refused)

    wait_until(step, 10, "a frame or a refusal")
    if same:
        assert frames and not refused
    else:
        assert not frames and "plays another scenario" in refused[0]
