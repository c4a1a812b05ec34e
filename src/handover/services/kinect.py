"""Body-tracking sensor service: one implementation, one configured instance per sensor.

Sources (``source`` in the settings):

* ``sim`` — renders the simulated world (``handover/sim/world``) through the sensor model of
  this sensor's entry in the scenario: field of view, range, occlusion, noise, tracker behaviour,
  latency and dropped frames. It publishes exactly what a real sensor would.
* ``replay`` — body frames of this sensor from an MCAP log, with their original timing.
* ``k4abt-json`` — the JSON of Microsoft's Body Tracking ``offline_processor`` sample.
* ``k4abt`` — a live Azure Kinect through ``pykinect_azure`` (optional extra ``k4abt``).

When several bodies are in view the receiver is chosen by :mod:`handover.perception.receiver`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from handover import codec
from handover.config import ServiceSettings, register_service
from handover.k4abt import NUM_JOINTS, Confidence
from handover.keys import SENSOR_BODY, SIM_WORLD, key
from handover.msgs import Body, BodyFrame, WorldSnapshot
from handover.msgs.base import SensorId
from handover.perception.receiver import ReceiverParams, ReceiverState, select_receiver
from handover.transport.bus import Bus
from handover.transport.runtime import run_service

__all__ = ["FrameSource", "K4abtUnavailable", "KinectService", "KinectSettings"]

log = logging.getLogger(__name__)


class K4abtUnavailable(RuntimeError):
    """The Azure Kinect SDK bindings are not installed."""


class _Sub(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class SimSource(_Sub):
    scenario: str = "default"
    seed: int = Field(default=0, ge=0)


class ReplaySource(_Sub):
    file: Path | None = None
    loop: bool = False
    #: Shift timestamps so that the first frame is "now" (to fuse with live sensors).
    restamp: bool = True


class JsonSource(_Sub):
    file: Path | None = None
    loop: bool = False


class LiveSource(_Sub):
    device_index: int = Field(default=0, ge=0)
    #: Depth mode of the paper: narrow field of view, unbinned.
    depth_mode: Literal["NFOV_UNBINNED", "NFOV_2X2BINNED", "WFOV_2X2BINNED"] = "NFOV_UNBINNED"


class KinectSettings(ServiceSettings):
    service: Literal["kinect"] = "kinect"
    name: str = "kinect_top"
    sensor_id: SensorId = "top"
    rate_hz: float = Field(default=30.0, gt=0.0, le=120.0)
    source: Literal["sim", "replay", "k4abt-json", "k4abt"] = "sim"
    sim: SimSource = Field(default_factory=SimSource)
    replay: ReplaySource = Field(default_factory=ReplaySource)
    k4abt_json: JsonSource = Field(default_factory=JsonSource)
    k4abt: LiveSource = Field(default_factory=LiveSource)
    receiver: ReceiverParams = Field(default_factory=ReceiverParams)


class FrameSource(Protocol):
    def poll(self, now_ns: int) -> list[BodyFrame]:
        """Frames due by ``now_ns`` (usually zero or one)."""
        ...

    def close(self) -> None: ...


class _SimFrames:
    """Renders the latest world snapshot at this sensor's rate, with its latency and drops."""

    def __init__(self, settings: KinectSettings, bus: Bus) -> None:
        from handover.sim.scenario import load_scenario
        from handover.sim.sensor_model import SensorModel

        sc = load_scenario(settings.sim.scenario)
        spec = next((s for s in sc.sensors if s.sensor_id == settings.sensor_id), None)
        if spec is None:
            raise ValueError(
                f"scenario {sc.name!r} has no sensor {settings.sensor_id!r}; it has "
                f"{', '.join(sc.sensor_ids)}"
            )
        self.sc = sc
        self.spec = spec
        from handover.sim.world import sim_stream

        self.rng = sim_stream(settings.sim.seed, f"sensor:{settings.sensor_id}")
        self.model = SensorModel(spec, self.rng, sc.receiver.hand_radius_m)
        self.inbox = bus.subscribe(SIM_WORLD, WorldSnapshot, wake=False)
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
        from handover.robot.quaternion import wxyz_to_matrix
        from handover.sim.geometry import Boxes, Capsules
        from handover.sim.sensor_model import body_capsules

        got = self.inbox.latest()
        if got is not None:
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


class _ReplayFrames:
    def __init__(self, settings: KinectSettings) -> None:
        from handover.logs.mcap_io import iter_log

        cfg = settings.replay
        if cfg.file is None or not cfg.file.is_file():
            raise ValueError(f"replay source: file {cfg.file} does not exist")
        k = key(SENSOR_BODY, sensor_id=settings.sensor_id)
        self.frames = []
        for rec in iter_log(cfg.file, [k]):
            try:
                self.frames.append((rec.log_ns, codec.decode(BodyFrame, rec.data)))
            except codec.DecodeError:
                continue
        if not self.frames:
            raise ValueError(f"{cfg.file} holds no frames on {k}")
        self.cfg = cfg
        self._i = 0
        self._t0_log = self.frames[0][0]
        self._t0_wall: int | None = None
        self._seq = 0

    def poll(self, now_ns: int) -> list[BodyFrame]:
        if self._t0_wall is None:
            self._t0_wall = now_ns
        out = []
        while self._i < len(self.frames):
            log_ns, f = self.frames[self._i]
            due = self._t0_wall + (log_ns - self._t0_log)
            if due > now_ns:
                break
            self._i += 1
            self._seq += 1
            if self.cfg.restamp:
                shift = due - f.host_time_ns
                f = f.model_copy(update={"host_time_ns": f.host_time_ns + shift, "seq": self._seq})
            out.append(f)
        if self._i >= len(self.frames) and self.cfg.loop:
            self._i = 0
            self._t0_wall = now_ns
        return out

    def close(self) -> None:
        pass


class _JsonFrames:
    def __init__(self, settings: KinectSettings) -> None:
        from handover.perception.k4abt_json import parse_k4abt_json

        cfg = settings.k4abt_json
        if cfg.file is None or not cfg.file.is_file():
            raise ValueError(f"k4abt-json source: file {cfg.file} does not exist")
        self.rec = parse_k4abt_json(cfg.file.read_text())
        if not self.rec.frames:
            raise ValueError(f"{cfg.file} has no frames")
        self.settings = settings
        self.state = ReceiverState()
        self._i = 0
        self._t0_wall: int | None = None
        self._seq = 0

    def poll(self, now_ns: int) -> list[BodyFrame]:
        if self._t0_wall is None:
            self._t0_wall = now_ns
        t0 = self.rec.frames[0].time_ns
        out = []
        while self._i < len(self.rec.frames):
            fr = self.rec.frames[self._i]
            due = self._t0_wall + (fr.time_ns - t0)
            if due > now_ns:
                break
            self._i += 1
            self._seq += 1
            bodies = [(b.body_id, b.positions_in_camera_m) for b in fr.bodies]
            idx = select_receiver(self.state, due / 1e9, bodies, self.settings.receiver)
            body = None
            if idx is not None:
                b = fr.bodies[idx]
                body = Body(
                    body_id=b.body_id,
                    position_in_camera_m=b.positions_in_camera_m,
                    orientation_in_camera_wxyz=b.orientations_in_camera_wxyz,
                    confidence=np.asarray(b.confidence, dtype=np.uint8),
                )
            out.append(
                BodyFrame(
                    sensor_id=self.settings.sensor_id,
                    seq=self._seq,
                    sensor_time_ns=max(fr.time_ns, 0),
                    host_time_ns=due,
                    bodies_in_view=len(fr.bodies),
                    body=body,
                )
            )
        if self._i >= len(self.rec.frames) and self.settings.k4abt_json.loop:
            self._i = 0
            self._t0_wall = now_ns
        return out

    def close(self) -> None:
        pass


class _LiveFrames:
    """A live Azure Kinect via ``pykinect_azure`` (Sensor SDK + Body Tracking SDK)."""

    def __init__(self, settings: KinectSettings) -> None:
        try:
            import pykinect_azure as pk
        except ImportError:
            raise K4abtUnavailable(
                "source 'k4abt' needs the Azure Kinect Sensor SDK and Body Tracking SDK with "
                "their Python bindings: install Microsoft's k4a 1.4 and k4abt 1.1 packages, then "
                "`pip install 'handover[k4abt]'` (pykinect_azure)"
            ) from None
        self.pk: Any = pk
        pk.initialize_libraries(track_body=True)
        cfg = pk.default_configuration
        cfg.depth_mode = getattr(pk, f"K4A_DEPTH_MODE_{settings.k4abt.depth_mode}")
        cfg.camera_fps = pk.K4A_FRAMES_PER_SECOND_30
        self.device = pk.start_device(device_index=settings.k4abt.device_index, config=cfg)
        self.tracker = pk.start_body_tracker()
        self.settings = settings
        self.state = ReceiverState()
        self._seq = 0

    def poll(self, now_ns: int) -> list[BodyFrame]:
        self.device.update()
        bf = self.tracker.update()
        host_ns = time.time_ns()
        bodies = []
        for i in range(bf.get_num_bodies()):
            sk = bf.get_body_skeleton(i)
            pos = (
                np.array(
                    [[j.position.x, j.position.y, j.position.z] for j in sk.joints[:NUM_JOINTS]]
                )
                / 1000.0
            )
            quat = np.array(
                [
                    [j.orientation.w, j.orientation.x, j.orientation.y, j.orientation.z]
                    for j in sk.joints[:NUM_JOINTS]
                ]
            )
            conf = np.array(
                [int(j.confidence_level) for j in sk.joints[:NUM_JOINTS]], dtype=np.uint8
            )
            bodies.append((int(bf.get_body_id(i)), pos, quat, conf))
        idx = select_receiver(
            self.state, host_ns / 1e9, [(b[0], b[1]) for b in bodies], self.settings.receiver
        )
        body = None
        if idx is not None:
            bid, pos, quat, conf = bodies[idx]
            quat = quat / np.linalg.norm(quat, axis=1, keepdims=True)
            body = Body(
                body_id=bid,
                position_in_camera_m=pos,
                orientation_in_camera_wxyz=quat,
                confidence=np.minimum(conf, int(Confidence.HIGH)),
            )
        self._seq += 1
        return [
            BodyFrame(
                sensor_id=self.settings.sensor_id,
                seq=self._seq,
                sensor_time_ns=int(bf.get_device_timestamp_usec()) * 1000,
                host_time_ns=host_ns,
                bodies_in_view=len(bodies),
                body=body,
            )
        ]

    def close(self) -> None:
        self.device.close()


def build_source(settings: KinectSettings, bus: Bus) -> FrameSource:
    if settings.source == "sim":
        return _SimFrames(settings, bus)
    if settings.source == "replay":
        return _ReplayFrames(settings)
    if settings.source == "k4abt-json":
        return _JsonFrames(settings)
    return _LiveFrames(settings)


class KinectService:
    def __init__(self, settings: KinectSettings, bus: Bus) -> None:
        self.name = settings.name
        self.rate_hz = settings.rate_hz
        self.settings = settings
        self.source = build_source(settings, bus)
        self.pub = bus.publisher(key(SENSOR_BODY, sensor_id=settings.sensor_id), BodyFrame)
        self.published = 0
        self.with_body = 0

    def step(self, now_ns: int) -> None:
        for f in self.source.poll(now_ns):
            self.pub.put(f)
            self.published += 1
            self.with_body += f.body is not None

    def health(self) -> tuple[str, str, dict[str, float]]:
        frac = self.with_body / self.published if self.published else 0.0
        return (
            "ok",
            f"{self.settings.source} source, sensor {self.settings.sensor_id}",
            {"frames": float(self.published), "body_fraction": frac},
        )

    def close(self) -> None:
        self.source.close()


def run(settings: KinectSettings, bus: Bus, stop: threading.Event) -> None:
    try:
        service = KinectService(settings, bus)
    except K4abtUnavailable as exc:
        raise SystemExit(f"{settings.name}: {exc}") from None
    run_service(service, bus, stop)


register_service(
    "kinect",
    KinectSettings,
    run,
    instances={
        "kinect_top": {"sensor_id": "top"},
        "kinect_bottom": {"sensor_id": "bottom"},
    },
)
