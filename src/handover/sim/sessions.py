"""Simulated recording sessions: what a lab records to calibrate (paper III-B, V-A).

``simulate_tracking_session`` has the receiver move freely in front of the robot (no box, arms
tucked away) for a while, both sensors tracking: the paper's two-minute session for the
sensor-to-sensor calibration, and the clean data from which eq. 3's α is chosen.
"""

from __future__ import annotations

import numpy as np

from handover.msgs import BodyFrame
from handover.sim.geometry import Capsules
from handover.sim.scenario import Scenario
from handover.sim.sensor_model import SensorModel, body_capsules
from handover.sim.world import World

__all__ = ["simulate_tracking_session"]


def simulate_tracking_session(sc: Scenario, seed: int, duration_s: float,
                              motion_amplitude_m: float = 0.15,
                              distance_m: float = 1.05) -> dict[str, list[BodyFrame]]:
    """Frames per sensor while the receiver, ``distance_m`` in front, moves the hands around."""
    world = World(sc, 1, seed)
    rec = world.receiver
    # free motion: the hands wander widely instead of holding a handover pose
    rec._w_amp = rec._w_amp * (motion_amplitude_m / max(sc.receiver.hand_wander_amplitude_m, 1e-9))
    world.base.pose[:] = [rec.feet[0] - distance_m, 0.0, 0.0]
    world.box_centre_world = np.array([-10.0, 0.0, 0.0])  # no box in view
    sensors = [SensorModel(s, world.sensor_rngs[i], sc.receiver.hand_radius_m)
               for i, s in enumerate(sc.sensors)]
    out: dict[str, list[BodyFrame]] = {s.sensor_id: [] for s in sc.sensors}
    rng = world.rng_timing
    events: list[tuple[float, int, float]] = []  # (capture time, sensor index, clock offset)
    for i, s in enumerate(sc.sensors):
        phase = float(rng.uniform(0.0, 1.0 / s.rate_hz))
        offset = float(rng.uniform(s.clock_offset_s.lo, s.clock_offset_s.hi))
        events += [(phase + k / s.rate_hz, i, offset) for k in range(int(duration_s * s.rate_hz))]
    events.sort()
    _, boxes = world.occluders()
    for t, i, offset in events:
        joints, orient = rec.joints(t)
        body = body_capsules(joints, world.body_radii)
        pose = sensors[i].pose_in_world(world.base.pose, world.base_height_m)
        frame = sensors[i].capture(t, int((t + offset) * 1e9), pose, joints, orient, body,
                                   Capsules.empty(), boxes)
        out[sc.sensors[i].sensor_id].append(frame)
    return out
