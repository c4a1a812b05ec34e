"""``sim``: render the simulated world (``handover/sim/world``) through this sensor's model.

The sensor model of this sensor's entry in the scenario decides what a real sensor would
publish: field of view, range, occlusion, noise, tracker behaviour, latency, dropped frames.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from pydantic import Field

from handover.adapters.sources.base import SourceContext, SourceFailed, SourceSettings
from handover.keys import SIM_WORLD
from handover.msgs import BodyFrame, WorldSnapshot
from handover.spatial import wxyz_to_matrix

__all__ = ["Settings", "SimFrames", "open_source"]


class Settings(SourceSettings):
    scenario: str = "default"
    seed: int = Field(default=0, ge=0)


class SimFrames:
    """Renders the latest world snapshot at this sensor's rate, with its latency and drops."""

    def __init__(self, settings: Settings, ctx: SourceContext) -> None:
        # The simulator is imported here, not at the top: a real deployment reads this
        # module's Settings without ever loading the simulation.
        from handover.sim.scenario import load_scenario, scenario_digest
        from handover.sim.sensor_model import SensorModel
        from handover.sim.world import sim_stream

        if ctx.bus is None:
            raise ValueError(
                "the sim source needs the service's bus (it renders handover/sim/world)"
            )
        sc = load_scenario(settings.scenario)
        spec = next((s for s in sc.sensors if s.sensor_id == ctx.sensor_id), None)
        if spec is None:
            raise ValueError(
                f"scenario {sc.name!r} has no sensor {ctx.sensor_id!r}; it has "
                f"{', '.join(sc.sensor_ids)}"
            )
        self.sc = sc
        self.digest = scenario_digest(sc)
        self.spec = spec
        self.rng = sim_stream(settings.seed, f"sensor:{ctx.sensor_id}")
        self.model = SensorModel(spec, self.rng, sc.receiver.hand_radius_m)
        self.inbox = ctx.bus.subscribe(SIM_WORLD, WorldSnapshot, wake=False)
        self.snapshot: WorldSnapshot | None = None
        self.pending: deque[tuple[int, BodyFrame]] = deque()
        self.radii = {
            k: float(getattr(sc.receiver, k))
            for k in (
                "torso_radius_m",
                "upper_arm_radius_m",
                "forearm_radius_m",
                "thigh_radius_m",
                "shank_radius_m",
                "head_radius_m",
            )
        }

    def poll(self, now_ns: int) -> list[BodyFrame]:
        from handover.sim.geometry import Boxes, Capsules
        from handover.sim.sensor_model import body_capsules

        got = self.inbox.latest()
        if got is not None:
            digest = got.msg.scenario_digest
            if digest and digest != self.digest:
                raise SourceFailed(
                    f"the simulated world plays another scenario (digest {digest}) than this "
                    f"sensor's {self.sc.name!r} ({self.digest}): start every simulated service "
                    "with the same scenario (`handover up` does)"
                )
            self.snapshot = got.msg
        snap = self.snapshot
        out: list[BodyFrame] = []
        if snap is not None and self.rng.random() >= self.spec.drop_probability:
            t_s = now_ns / 1e9
            joints = np.asarray(snap.joints_in_world_m)
            segs = np.asarray(snap.arm_segments_in_world_m)
            caps = Capsules(segs[:, 0, :], segs[:, 1, :], np.asarray(snap.arm_radii_m))
            boxes = Boxes(
                np.asarray(snap.boxes_center_m),
                np.array([wxyz_to_matrix(q) for q in snap.boxes_wxyz]).reshape(-1, 3, 3),
                np.asarray(snap.boxes_half_extent_m),
            )
            pose = self.model.pose_in_world(
                np.asarray(snap.base_pose_in_world), self.sc.robot.base_height_m
            )
            frame = self.model.capture(
                t_s,
                now_ns,
                pose,
                joints,
                np.asarray(snap.joint_orientations_in_world_wxyz),
                body_capsules(joints, self.radii),
                caps,
                boxes,
            )
            latency = self.spec.latency_s + float(self.rng.uniform(0.0, self.spec.latency_jitter_s))
            self.pending.append((now_ns + int(latency * 1e9), frame))
        while self.pending and self.pending[0][0] <= now_ns:
            out.append(self.pending.popleft()[1])
        return out

    def close(self) -> None:
        pass


def open_source(settings: Settings, ctx: SourceContext) -> SimFrames:
    return SimFrames(settings, ctx)
