"""Planner service: fused hands + arm state + base state → arm targets, base commands, status."""

from __future__ import annotations

import logging
import threading
import time
from typing import Literal

from pydantic import Field, model_validator

from handover.config import ServiceSettings, register_service
from handover.keys import (
    ARM_STATE,
    ARM_TARGET,
    BASE_CMD,
    BASE_STATE,
    FUSED_HANDS,
    PLANNER_EVENTS,
    PLANNER_STATUS,
)
from handover.msgs import (
    ArmState,
    ArmTarget,
    BaseCommand,
    BaseState,
    FusedHands,
    PlannerEvent,
    PlannerStatus,
)
from handover.planning.strategy import HandoverPlanner, PlannerParams, require_box
from handover.transport.bus import Bus, Received
from handover.transport.runtime import Periodic, ServiceStartError, run_service

__all__ = ["PlannerService", "PlannerSettings"]

log = logging.getLogger(__name__)


class PlannerSettings(ServiceSettings):
    service: Literal["planner"] = "planner"
    name: str = "planner"
    rate_hz: float = Field(default=100.0, gt=0.0, le=1000.0)
    status_hz: float = Field(default=10.0, gt=0.0)
    #: Inputs older than this (receive clock) are ignored: a silent arm controller or base.
    input_timeout_s: float = Field(default=0.5, gt=0.0)
    #: Liveliness name of the fusion service: when its token goes (the process died, or its
    #: host or the router is unreachable) the arm freezes at once instead of after
    #: ``planner.hands_timeout_s``. Empty: rely on the timeout alone.
    fusion_service: str = "fusion"
    #: Simulation: the scenario this planner plays in; the box geometry comes from it (a
    #: ``planner.l_h_m`` / ``l_v_m`` that contradicts it refuses to start). None: a real cell,
    #: the box is ``planner.l_h_m`` / ``l_v_m``, which must then be set.
    sim_scenario: str | None = None
    #: Benchmarks only (``handover bench pipeline`` overloads each stage in turn): every step
    #: takes this long more, as a slower planner would. It sleeps, so the other stages keep
    #: their cores. 0 in any deployment.
    added_work_s: float = Field(default=0.0, ge=0.0, le=1.0)
    planner: PlannerParams = Field(default_factory=PlannerParams)

    @model_validator(mode="after")
    def _real_has_no_scenario(self) -> PlannerSettings:
        if self.deployment == "real" and self.sim_scenario is not None:
            raise ValueError("a real deployment plays in no scenario: remove sim_scenario")
        if self.sim_scenario is None:
            require_box(self.planner)  # no scenario to take the box from
        return self

    def simulated_parts(self) -> list[str]:
        return [f"scenario {self.sim_scenario}"] if self.sim_scenario is not None else []


class PlannerService:
    def __init__(self, settings: PlannerSettings, bus: Bus) -> None:
        self.name = settings.name
        self.rate_hz = settings.rate_hz
        self.settings = settings
        params = settings.planner
        if settings.sim_scenario is not None:
            from handover.adapters.scene.sim import reconcile_planner

            try:
                params = reconcile_planner(params, settings.sim_scenario)
            except ValueError as exc:
                raise ServiceStartError(f"{settings.name}: {exc}") from None
        self.core = HandoverPlanner(params)
        # woken by fused hands: a target follows perception without waiting for the next tick
        self.hands_in = bus.subscribe(FUSED_HANDS, FusedHands, wake=True)
        self.arm_in = bus.subscribe(ARM_STATE, ArmState, wake=False)
        self.base_in = bus.subscribe(BASE_STATE, BaseState, wake=False)
        self.target_pub = bus.publisher(ARM_TARGET, ArmTarget)
        self.base_pub = bus.publisher(BASE_CMD, BaseCommand)
        self.status_pub = bus.publisher(PLANNER_STATUS, PlannerStatus)
        self.event_pub = bus.publisher(PLANNER_EVENTS, PlannerEvent, block=True)
        self._hands: Received[FusedHands] | None = None
        self._arm: Received[ArmState] | None = None
        self._base: Received[BaseState] | None = None
        self._status_every = Periodic(1e9 / settings.status_hz)
        self._last_state = self.core.state
        # Written from zenoh's liveliness callback, read by the loop: a plain bool is enough.
        self._fusion_up = True
        if settings.fusion_service:
            self._fusion_up = False  # until its token is seen (history=True replays it)
            bus.watch_alive(self._on_alive)

    def _on_alive(self, name: str, up: bool) -> None:
        if name == self.settings.fusion_service and up != self._fusion_up:
            self._fusion_up = up
            log.log(
                logging.INFO if up else logging.WARNING,
                "planner: fusion service %s",
                "is back" if up else "gone: holding the arm",
            )

    def _fresh(self, r: Received[ArmState] | Received[BaseState] | None, now_ns: int):  # type: ignore[no-untyped-def]
        if r is None or now_ns - r.recv_ns > self.settings.input_timeout_s * 1e9:
            return None
        return r.msg

    def step(self, now_ns: int) -> None:
        self._hands = self.hands_in.latest() or self._hands
        self._arm = self.arm_in.latest() or self._arm
        self._base = self.base_in.latest() or self._base
        h = self._hands
        if self.settings.added_work_s:
            time.sleep(self.settings.added_work_s)
        out = self.core.step(
            now_ns,
            h.msg if h else None,
            h.recv_ns if h else None,
            self._fresh(self._arm, now_ns),
            self._fresh(self._base, now_ns),
            perception_up=self._fusion_up,
        )
        if out.arm_target is not None:
            # The publish stamp closes this stage's own latency (source_recv_ns opened it).
            self.target_pub.put(out.arm_target.model_copy(update={"published_ns": time.time_ns()}))
        if out.base_command is not None:
            self.base_pub.put(out.base_command)
        for e in out.events:
            log.info("planner: %s → %s (%s)", e.from_state, e.to_state, e.reason)
            self.event_pub.put(e)
        # the schedule runs on, so a transition's extra status does not shift the 10 Hz
        if self._status_every.due(now_ns) or out.events:
            self.status_pub.put(out.status)

    def health(self) -> tuple[str, str, dict[str, float]]:
        status = "ok" if self.core.state != "aborted" else "error"
        detail = f"state {self.core.state}"
        if not self._fusion_up:
            status = "degraded" if status == "ok" else status
            detail += f"; fusion service {self.settings.fusion_service!r} not alive: holding"
        return (
            status,
            detail,
            {"delivery_error_m": min(self.core.delivery_error_m, 1e9)},
        )

    def close(self) -> None:
        pass


def run(settings: PlannerSettings, bus: Bus, stop: threading.Event) -> None:
    run_service(PlannerService(settings, bus), bus, stop, simulated=settings.simulated_parts())


register_service(
    "planner", PlannerSettings, run, instances={"planner": {"sim_scenario": "default"}}
)
