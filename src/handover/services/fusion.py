"""Fusion service: body frames from every sensor → fused hands in the robot frame.

Event-driven: each frame that arrives is fused at once (no rate-loop latency); when the sensors
fall silent a heartbeat keeps publishing (invalid) hands so the planner knows. The calibration
comes from a file (reloaded when it changes) or, in simulation, from the scenario's mounts; a
zenoh query on ``handover/fusion/calibration`` returns the one in use.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from handover.config import ServiceSettings, register_service
from handover.keys import FUSED_HANDS, FUSION_CALIBRATION, SENSOR_BODY_ALL
from handover.msgs import BodyFrame, Calibration, FusedHands
from handover.perception.fusion import FusionEngine, FusionParams
from handover.transport.bus import Bus
from handover.transport.runtime import run_service

__all__ = ["FusionService", "FusionSettings", "load_calibration_file"]

log = logging.getLogger(__name__)


class FusionSettings(ServiceSettings):
    service: Literal["fusion"] = "fusion"
    name: str = "fusion"
    sensor_ids: tuple[str, ...] = Field(default=("top", "bottom"), min_length=1, max_length=16)
    #: A calibration JSON file (``handover calibrate ... -o``); reloaded when it changes.
    calibration_file: Path | None = None
    #: Simulation: take the sensor mounts of this scenario (with its calibration error drawn
    #: from ``calibration_seed``) instead of a file.
    calibration_scenario: str | None = "default"
    calibration_seed: int = 0
    #: Heartbeat while no frame arrives (Hz).
    heartbeat_hz: float = Field(default=20.0, gt=0.0, le=1000.0)
    fusion: FusionParams = Field(default_factory=FusionParams)

    @model_validator(mode="after")
    def _one_calibration(self) -> FusionSettings:
        if self.calibration_file is None and self.calibration_scenario is None:
            raise ValueError(
                "set calibration_file (a real system) or calibration_scenario (simulation)"
            )
        return self


def load_calibration_file(path: Path) -> Calibration:
    try:
        return Calibration.model_validate_json(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"calibration file {path} does not exist") from None
    except ValueError as exc:
        raise ValueError(f"{path}: not a valid calibration: {str(exc).splitlines()[0]}") from None


def _calibration(settings: FusionSettings) -> Calibration:
    if settings.calibration_file is not None:
        return load_calibration_file(settings.calibration_file)
    from handover.sim.lockstep import build_sim_calibration
    from handover.sim.scenario import load_scenario
    from handover.sim.world import sim_stream

    assert settings.calibration_scenario is not None
    sc = load_scenario(settings.calibration_scenario)
    return build_sim_calibration(sc, sim_stream(settings.calibration_seed, "calibration"))


class FusionService:
    def __init__(self, settings: FusionSettings, bus: Bus) -> None:
        self.name = settings.name
        self.rate_hz = settings.heartbeat_hz
        self.settings = settings
        self.bus = bus
        cal = _calibration(settings)
        self.engine = FusionEngine(settings.sensor_ids, cal, settings.fusion)
        self._cal_mtime = self._mtime()
        self._next_reload_check = 0.0
        self.inbox = bus.subscribe(SENSOR_BODY_ALL, BodyFrame, mode="latest", depth=4)
        self.pub = bus.publisher(FUSED_HANDS, FusedHands)
        self.cal_pub = bus.publisher(FUSION_CALIBRATION, Calibration)
        bus.queryable(FUSION_CALIBRATION, lambda: self.engine.calibration)
        self._last_out_ns = 0
        self._last: FusedHands | None = None
        self._lock = threading.Lock()
        log.info(
            "fusion: method %s over sensors %s, calibration %s",
            settings.fusion.method,
            ", ".join(settings.sensor_ids),
            cal.calibration_id,
        )

    def _mtime(self) -> float | None:
        p = self.settings.calibration_file
        try:
            return p.stat().st_mtime if p is not None else None
        except OSError:
            return None

    def _maybe_reload(self) -> None:
        mono = time.monotonic()
        if mono < self._next_reload_check or self.settings.calibration_file is None:
            return
        self._next_reload_check = mono + 1.0
        m = self._mtime()
        if m is None or m == self._cal_mtime:
            return
        try:
            cal = load_calibration_file(self.settings.calibration_file)
            self.engine.set_calibration(cal)
        except (ValueError, KeyError) as exc:
            self.bus.counters["calibration_rejected"] += 1
            log.error(
                "calibration change rejected, keeping %s: %s",
                self.engine.calibration.calibration_id,
                exc,
            )
            self._cal_mtime = m
            return
        self._cal_mtime = m
        self.bus.counters["calibration_reloads"] += 1
        self.cal_pub.put(cal)
        log.info("calibration reloaded: %s", cal.calibration_id)

    def step(self, now_ns: int) -> None:
        self._maybe_reload()
        for r in self.inbox.take():
            out = self.engine.on_frame(r.msg, r.recv_ns)
            if out is not None:
                self.pub.put(out)
                self._last, self._last_out_ns = out, time.time_ns()
        now = time.time_ns()
        if now - self._last_out_ns > 1e9 / self.rate_hz:
            out = self.engine.tick(now)
            self.pub.put(out)
            self._last, self._last_out_ns = out, now

    def health(self) -> tuple[str, str, dict[str, float]]:
        for k, v in self.engine.counters.items():
            self.bus.counters[k] = v
        h = self._last
        gauges: dict[str, float] = {}
        status = "ok"
        if h is not None:
            for side, est in (("left", h.left), ("right", h.right)):
                for sid, w, st in zip(h.sensor_ids, est.weights, est.stale, strict=True):
                    gauges[f"w_{side}_{sid}"] = float(w)
                    gauges[f"stale_{sid}"] = float(st)
            if any(all(bool(s) for s in est.stale) for est in (h.left, h.right)):
                status = "degraded"
        return status, f"method {self.settings.fusion.method}", gauges

    def close(self) -> None:
        pass


def run(settings: FusionSettings, bus: Bus, stop: threading.Event) -> None:
    run_service(FusionService(settings, bus), bus, stop)


register_service("fusion", FusionSettings, run, instances={"fusion": {}})
