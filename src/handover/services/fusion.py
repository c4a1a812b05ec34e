"""Fusion service: body frames from every sensor → fused hands in the robot frame.

Event-driven: each frame that arrives is fused at once (no rate-loop latency); when the sensors
fall silent a heartbeat keeps publishing (invalid) hands so the planner knows. The calibration
comes from a provider (:mod:`handover.adapters.calibration`): a file, reloaded when it changes,
or in simulation the scenario's mounts; a zenoh query on ``handover/fusion/calibration``
returns the one in use.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from handover.adapters.calibration import sim as sim_calibration
from handover.adapters.calibration.file import (
    CalibrationFile,
    load_calibration_file,
    write_refined_calibration,
)
from handover.adapters.calibration.sim import load_sim_calibration
from handover.config import ServiceSettings, register_service
from handover.keys import FUSED_HANDS, FUSION_CALIBRATION, SENSOR_BODY_ALL
from handover.msgs import BodyFrame, Calibration, FusedHands
from handover.perception.drift import drift_gauges
from handover.perception.fusion import FusionEngine, FusionParams, check_method
from handover.perception.tilt import tilt_gauges
from handover.transport.bus import Bus
from handover.transport.realtime import yielding_priority
from handover.transport.runtime import Periodic, ServiceStartError, run_service

__all__ = ["FusionService", "FusionSettings"]

log = logging.getLogger(__name__)


class FusionSettings(ServiceSettings):
    service: Literal["fusion"] = "fusion"
    name: str = "fusion"
    sensor_ids: tuple[str, ...] = Field(default=("top", "bottom"), min_length=1, max_length=16)
    #: Where the calibration comes from (:data:`handover.adapters.calibration.PROVIDERS`):
    #: ``file`` (``calibration_file``, a real system) or ``sim`` (the ``[sim]`` scenario).
    calibration: Literal["file", "sim"] = "sim"
    #: The calibration JSON (``handover calibrate ... -o FILE``); reloaded when it changes.
    calibration_file: Path | None = None
    sim: sim_calibration.Settings = Field(default_factory=sim_calibration.Settings)
    #: Heartbeat while no frame arrives (Hz).
    heartbeat_hz: float = Field(default=20.0, gt=0.0, le=1000.0)
    #: The calibration in use is also put on ``handover/fusion/calibration`` at this rate, so
    #: a recorder or a laptop that joins late has it (``handover rerun`` reads it from logs).
    calibration_hz: float = Field(default=1.0, gt=0.0, le=100.0)
    #: Benchmarks only (``handover bench pipeline`` overloads each stage in turn): the fusion
    #: is busy this long more per frame, as a slower fusion would be. It sleeps, so the other
    #: stages keep their cores. 0 in any deployment.
    added_work_s: float = Field(default=0.0, ge=0.0, le=1.0)
    fusion: FusionParams = Field(default_factory=FusionParams)

    @model_validator(mode="after")
    def _check_calibration(self) -> FusionSettings:
        check_method(self.fusion.method, self.sensor_ids)
        if self.deployment == "real" and self.calibration != "file":
            raise ValueError(
                'a real deployment needs calibration = "file" and calibration_file '
                "(make one with `handover calibrate`)"
            )
        if self.calibration == "file" and self.calibration_file is None:
            raise ValueError('calibration = "file" needs calibration_file = "PATH.json"')
        return self

    def simulated_parts(self) -> list[str]:
        return ["calibration sim"] if self.calibration == "sim" else []

    def preflight(self) -> None:
        if self.calibration == "file":
            assert self.calibration_file is not None
            cal = load_calibration_file(self.calibration_file)
            missing = [s for s in self.sensor_ids if s not in {c.sensor_id for c in cal.sensors}]
            if missing:
                raise ValueError(
                    f"{self.calibration_file} has no calibration for the sensors {missing} "
                    f"(it has {[c.sensor_id for c in cal.sensors]})"
                )


def _calibration(settings: FusionSettings) -> Calibration:
    """The calibration to start with; :class:`ServiceStartError` when there is none."""
    try:
        if settings.calibration == "file":
            assert settings.calibration_file is not None
            return load_calibration_file(settings.calibration_file)
        cal, scenario_sensors = load_sim_calibration(settings.sim)
    except ValueError as exc:
        raise ServiceStartError(f"{settings.name}: {exc}") from None
    extra = [s for s in settings.sensor_ids if s not in scenario_sensors]
    if extra:
        raise ServiceStartError(
            f"{settings.name}: sensor_ids {list(settings.sensor_ids)} contradict scenario "
            f"{settings.sim.scenario!r}, which has the sensors {list(scenario_sensors)}"
        )
    return cal


class FusionService:
    def __init__(self, settings: FusionSettings, bus: Bus) -> None:
        self.name = settings.name
        self.rate_hz = settings.heartbeat_hz
        self.settings = settings
        self.bus = bus
        cal = _calibration(settings)
        try:
            self.engine = FusionEngine(settings.sensor_ids, cal, settings.fusion)
        except (ValueError, KeyError) as exc:
            raise ServiceStartError(f"{settings.name}: {exc}") from None
        self._cal_file = (
            CalibrationFile(settings.calibration_file)
            if settings.calibration == "file" and settings.calibration_file is not None
            else None
        )
        self._next_reload_check = 0.0
        self.inbox = bus.subscribe(SENSOR_BODY_ALL, BodyFrame, mode="latest", depth=4)
        self.pub = bus.publisher(FUSED_HANDS, FusedHands)
        self.cal_pub = bus.publisher(FUSION_CALIBRATION, Calibration)
        bus.queryable(FUSION_CALIBRATION, lambda: self.engine.calibration)
        self._last_out_ns = 0
        self._cal_every = Periodic(1.0 / settings.calibration_hz)
        self._last: FusedHands | None = None
        #: Refined calibrations written beside the installed file, oldest first.
        self.refined_files: list[Path] = []
        self._lock = threading.Lock()
        log.info(
            "fusion: method %s over sensors %s, calibration %s",
            settings.fusion.method,
            ", ".join(settings.sensor_ids),
            cal.calibration_id,
        )

    def _maybe_reload(self) -> None:
        mono = time.monotonic()
        if mono < self._next_reload_check or self._cal_file is None:
            return
        self._next_reload_check = mono + 1.0
        if not self._cal_file.changed():
            return
        try:
            cal = self._cal_file.load()
            self.engine.set_calibration(cal)
        except (ValueError, KeyError) as exc:
            self.bus.counters["calibration_rejected"] += 1
            log.error(
                "calibration change rejected, keeping %s: %s",
                self.engine.calibration.calibration_id,
                exc,
            )
            return
        self.bus.counters["calibration_reloads"] += 1
        self._cal_every.reset()  # on change: put at the next step
        log.info("calibration reloaded: %s", cal.calibration_id)

    def _calibration_upkeep(self) -> None:
        """Log the fusion's calibration events; write each refined calibration as a new
        versioned file beside the installed one (never over it) for an operator to accept."""
        for ev in self.engine.take_events():
            # drift_<flagged|cleared|contradicted>, refinement_<proposed|applied|rejected>
            # (calibration_rejected is a calibration file refused)
            drift_event = ev.kind in ("flagged", "cleared", "contradicted")
            family = "drift" if drift_event else "refinement"
            self.bus.counters[f"{family}_{ev.kind}"] += 1
            level = (
                logging.WARNING
                if ev.kind in ("flagged", "rejected", "contradicted")
                else logging.INFO
            )
            log.log(level, "calibration %s: %s", ev.kind, ev.message)
            if ev.calibration is None or self._cal_file is None:
                continue
            try:
                path = write_refined_calibration(ev.calibration, self._cal_file.path)
            except OSError as exc:
                self.bus.counters["calibration_write_failed"] += 1
                log.error("could not write the refined calibration: %s", exc)
                continue
            self.refined_files.append(path)
            log.warning(
                "refined calibration written to %s (`handover calibrate accept %s` installs "
                "it, `handover calibrate rollback %s` undoes that)",
                path,
                self._cal_file.path,
                self._cal_file.path,
            )

    def step(self, now_ns: int) -> None:
        self._maybe_reload()
        if self._cal_every.due(time.monotonic()):
            self.cal_pub.put(self.engine.calibration)
        batch = self.inbox.take()
        # Behind (more than one frame of a sensor waiting): fuse each sensor's newest only.
        # The older ones would add their cost to the latency of every frame after them, and
        # the confidence uses real timestamps, so a skipped frame is a gap, not a jerk.
        newest = {r.key: i for i, r in enumerate(batch)}
        for i, r in enumerate(batch):
            if newest[r.key] != i:
                self.bus.counters["skipped_behind"] += 1
                continue
            out = self.engine.fuse_frame(r.msg, r.recv_ns)
            if self.settings.added_work_s:
                time.sleep(self.settings.added_work_s)
            if out is not None:
                self._publish(out)
            # after the publish: the upkeep only acts on later frames (FusionEngine.fuse_frame),
            # so under SCHED_FIFO the next stages' threads may preempt it
            with yielding_priority():
                self.engine.finish_frame()
        with yielding_priority():
            self._calibration_upkeep()
        now = time.time_ns()
        if now - self._last_out_ns > 1e9 / self.rate_hz:
            self._publish(self.engine.tick(now))

    def _publish(self, out: FusedHands) -> None:
        # The publish stamp closes this stage's own latency (host_time_ns opened it).
        now = time.time_ns()
        out = out.model_copy(update={"published_ns": now})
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
        detail = f"method {self.settings.fusion.method}"
        states = self.engine.drift_states()
        gauges |= drift_gauges(states)
        gauges |= tilt_gauges(self.engine.tilt_states())
        resolved = self.engine.resolved_drift
        held = self.engine.delivery_hold
        for st in states:
            gauges[f"drift_{st.sensor_id}_resolved"] = float(st.sensor_id in resolved)
            gauges[f"drift_{st.sensor_id}_held"] = float(st.sensor_id in held)
        flagged = [st for st in states if st.flagged]
        if flagged:
            status = "degraded"
            detail += "; calibration drift: " + ", ".join(
                f"{st.sensor_id} {st.translation_mm:.0f} mm {st.rotation_deg:.1f}° since "
                f"{time.strftime('%H:%M:%S', time.localtime((st.since_ns or 0) / 1e9))}"
                + (" (resolved by a refinement)" if st.sensor_id in resolved else "")
                for st in flagged
            )
        return status, detail[:500], gauges

    def close(self) -> None:
        pass


def run(settings: FusionSettings, bus: Bus, stop: threading.Event) -> None:
    run_service(FusionService(settings, bus), bus, stop, simulated=settings.simulated_parts())


register_service("fusion", FusionSettings, run, instances={"fusion": {}})
