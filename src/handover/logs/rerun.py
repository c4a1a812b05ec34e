"""Rerun a log offline: its sensor frames and arm/base state through the fusion and the planner.

Deterministic and without zenoh: the recorded inputs (``handover/sensors/*/body``,
``handover/arm/state``, ``handover/base/state`` and the calibration on
``handover/fusion/calibration``) are replayed in log time into the same
:class:`~handover.perception.fusion.FusionEngine` and
:class:`~handover.planning.strategy.HandoverPlanner` the services run, on the services' own
schedule in log time: a frame is fused when it was received (its log time), the planner steps
at ``planner_rate_hz`` and once more on every fused output (the service is woken by fused
hands), the fusion's heartbeat and the planner status follow their rates. The outputs are
written as a new log with the virtual time as log time, so two reruns of the same log with the
same settings give the same messages (``handover diff`` compares them).
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from handover import codec
from handover.config import format_validation_error
from handover.keys import (
    ARM_STATE,
    ARM_TARGET,
    BASE_CMD,
    BASE_STATE,
    FUSED_HANDS,
    FUSION_CALIBRATION,
    PLANNER_EVENTS,
    PLANNER_STATUS,
    SENSOR_BODY_ALL,
)
from handover.logs.mcap_io import LogWriter, iter_log, key_matches
from handover.msgs import ArmState, BaseState, BodyFrame, Calibration, FusedHands, Message
from handover.perception.fusion import FusionEngine, FusionParams, check_method
from handover.planning.strategy import HandoverPlanner, PlannerParams, require_box

__all__ = [
    "RERUN_INPUT_KEYS",
    "RERUN_OUTPUT_KEYS",
    "RerunSettings",
    "RerunStats",
    "load_rerun_settings",
    "rerun_log",
]

#: What a rerun reads from the log.
RERUN_INPUT_KEYS = (SENSOR_BODY_ALL, ARM_STATE, BASE_STATE, FUSION_CALIBRATION)
#: What a rerun writes: the outputs of the fusion and the planner.
RERUN_OUTPUT_KEYS = (FUSED_HANDS, ARM_TARGET, BASE_CMD, PLANNER_STATUS, PLANNER_EVENTS)


class RerunSettings(BaseModel):
    """The software under test, as the fusion and planner services configure it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    #: The fusion's sensors, in order; empty: the calibration's, reference sensor first.
    sensor_ids: tuple[str, ...] = ()
    fusion: FusionParams = Field(default_factory=FusionParams)
    planner: PlannerParams = Field(default_factory=PlannerParams)
    #: The scenario whose box the planner is reconciled with, as the planner service does in
    #: simulation (None: the planner parameters as given, which must then give the box).
    sim_scenario: str | None = None
    planner_rate_hz: float = Field(default=100.0, gt=0.0, le=10_000.0)
    status_hz: float = Field(default=10.0, gt=0.0, le=1000.0)
    heartbeat_hz: float = Field(default=20.0, gt=0.0, le=1000.0)
    input_timeout_s: float = Field(default=0.5, gt=0.0)

    @model_validator(mode="after")
    def _has_a_box(self) -> RerunSettings:
        if self.sim_scenario is None:
            require_box(self.planner)  # a log of a real cell: its planner's settings
        return self


#: Keys of a service configuration file (services/*/config.toml) taken into RerunSettings.
_SERVICE_KEYS = {
    "rate_hz": "planner_rate_hz",
    "status_hz": "status_hz",
    "heartbeat_hz": "heartbeat_hz",
    "input_timeout_s": "input_timeout_s",
    "sim_scenario": "sim_scenario",
    "sensor_ids": "sensor_ids",
}


def load_rerun_settings(path: Path | None, method: str | None = None) -> RerunSettings:
    """Settings from a TOML file (``ValueError`` with the reason): a rerun settings file
    (the fields of :class:`RerunSettings`) or a fusion/planner service configuration
    (``[fusion]``, ``[planner]``, ``rate_hz``...; the rest of it is ignored); ``method``
    replaces ``fusion.method``."""
    data: dict[str, Any] = {}
    if path is not None:
        try:
            raw = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"cannot read settings {path}: {exc}") from None
        if "service" in raw:  # a service configuration: take what the rerun models
            data = {_SERVICE_KEYS[k]: v for k, v in raw.items() if k in _SERVICE_KEYS}
            for table in ("fusion", "planner"):
                if table in raw:
                    data[table] = raw[table]
            if raw.get("service") == "fusion":
                data.pop("planner_rate_hz", None)  # the fusion's rate_hz is not the planner's
        else:
            data = raw
    if method is not None:
        data = {**data, "fusion": {**data.get("fusion", {}), "method": method}}
    try:
        return RerunSettings.model_validate(data)
    except ValidationError as exc:
        where = f"settings {path}" if path is not None else "default settings (no --settings)"
        raise ValueError(format_validation_error(exc, where)) from None


@dataclass
class RerunStats:
    """What a rerun read and wrote."""

    frames: int = 0
    frames_before_calibration: int = 0
    arm_states: int = 0
    base_states: int = 0
    calibrations: int = 0
    written: dict[str, int] = field(default_factory=dict)
    first_ns: int = 0
    last_ns: int = 0
    final_state: str = ""
    counters: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class _Input:
    log_ns: int
    key: str
    msg: Message


def _inputs(path: Path) -> Iterator[_Input]:
    recs = list(iter_log(path, RERUN_INPUT_KEYS))
    # log time order (a recorder writes in receive order already; a merged log may not)
    recs.sort(key=lambda r: r.log_ns)
    for r in recs:
        if key_matches(SENSOR_BODY_ALL, r.key):
            yield _Input(r.log_ns, r.key, codec.decode(BodyFrame, r.data))
        elif r.key == ARM_STATE:
            yield _Input(r.log_ns, r.key, codec.decode(ArmState, r.data))
        elif r.key == BASE_STATE:
            yield _Input(r.log_ns, r.key, codec.decode(BaseState, r.data))
        elif r.key == FUSION_CALIBRATION:
            yield _Input(r.log_ns, r.key, codec.decode(Calibration, r.data))


def _sensor_ids(settings: RerunSettings, cal: Calibration) -> tuple[str, ...]:
    if settings.sensor_ids:
        return settings.sensor_ids
    ids = [s.sensor_id for s in cal.sensors]
    ids.sort(key=lambda s: s != cal.reference_sensor)  # the reference sensor first
    return tuple(ids)


def rerun_log(
    src: Path,
    dst: Path,
    settings: RerunSettings,
    compression: CompressionType = CompressionType.NONE,
) -> RerunStats:
    """Rerun ``src`` into ``dst`` (module docstring); ``ValueError`` when it cannot."""
    planner_params = settings.planner
    if settings.sim_scenario is not None:
        from handover.adapters.scene.sim import reconcile_planner

        planner_params = reconcile_planner(planner_params, settings.sim_scenario)
    planner = HandoverPlanner(planner_params)
    engine: FusionEngine | None = None
    stats = RerunStats(written={k: 0 for k in RERUN_OUTPUT_KEYS})
    period_ns = round(1e9 / settings.planner_rate_hz)
    status_ns = round(1e9 / settings.status_hz)
    heartbeat_ns = 1e9 / settings.heartbeat_hz
    timeout_ns = settings.input_timeout_s * 1e9
    hands: FusedHands | None = None
    hands_ns: int | None = None
    arm: tuple[int, ArmState] | None = None
    base: tuple[int, BaseState] | None = None
    next_tick: int | None = None
    next_status: int | None = None
    last_out_ns = 0
    meta = {
        "rerun_of": src.name,
        "settings": json.dumps(settings.model_dump(mode="json"), sort_keys=True),
    }
    with LogWriter(dst, metadata=meta, compression=compression) as w:

        def put(key: str, msg: Message, t_ns: int) -> None:
            w.write(key, codec.encode(msg), t_ns, t_ns)
            stats.written[key] += 1

        def fused(out: FusedHands, t_ns: int) -> None:
            nonlocal hands, hands_ns, last_out_ns
            put(FUSED_HANDS, out, t_ns)
            hands, hands_ns, last_out_ns = out, t_ns, t_ns

        def step(t_ns: int) -> None:
            nonlocal next_status
            fresh_arm = arm[1] if arm is not None and t_ns - arm[0] <= timeout_ns else None
            fresh_base = base[1] if base is not None and t_ns - base[0] <= timeout_ns else None
            out = planner.step(t_ns, hands, hands_ns, fresh_arm, fresh_base)
            if out.arm_target is not None:
                put(ARM_TARGET, out.arm_target, t_ns)
            if out.base_command is not None:
                put(BASE_CMD, out.base_command, t_ns)
            for e in out.events:
                put(PLANNER_EVENTS, e, t_ns)
            due = next_status is None or t_ns >= next_status
            if due:  # keeps the phase, as Periodic does in the service
                next_status = t_ns + status_ns if next_status is None else next_status + status_ns
            if due or out.events:
                put(PLANNER_STATUS, out.status, t_ns)

        def ticks_until(t_ns: int) -> None:
            """Every planner tick (and fusion heartbeat) strictly before ``t_ns``."""
            nonlocal next_tick
            while next_tick is not None and next_tick < t_ns:
                t = next_tick
                next_tick += period_ns
                if engine is not None and t - last_out_ns > heartbeat_ns:
                    fused(engine.tick(t), t)
                step(t)

        for inp in _inputs(src):
            t = inp.log_ns
            if stats.first_ns == 0:
                stats.first_ns = t
            stats.last_ns = t
            ticks_until(t)
            msg = inp.msg
            if isinstance(msg, Calibration):
                stats.calibrations += 1
                if engine is None:
                    ids = _sensor_ids(settings, msg)
                    check_method(settings.fusion.method, ids)
                    engine = FusionEngine(ids, msg, settings.fusion)
                    next_tick = t  # the fusion and the planner start with a calibration
                    last_out_ns = t
                elif msg != engine.calibration:
                    engine.set_calibration(msg)
            elif isinstance(msg, BodyFrame):
                stats.frames += 1
                if engine is None:
                    stats.frames_before_calibration += 1
                    continue
                out = engine.on_frame(msg, t)
                if out is not None:
                    fused(out, t)
                    step(t)  # woken by fused hands
            elif isinstance(msg, ArmState):
                stats.arm_states += 1
                arm = (t, msg)
            elif isinstance(msg, BaseState):
                stats.base_states += 1
                base = (t, msg)
        if engine is None:
            raise ValueError(
                f"{src} has no calibration on {FUSION_CALIBRATION} (the fusion service puts it "
                "at 1 Hz; a log recorded without it cannot be rerun)"
            )
        stats.counters = dict(engine.counters)
    stats.final_state = planner.state
    return stats
