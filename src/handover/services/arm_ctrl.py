"""Arm controller service: arm targets → torques at 1 kHz on a backend; arm state at 100 Hz.

Backends (:data:`handover.adapters.arm.BACKENDS`): ``baxter`` (the real robot through ROS) and
``sim`` (forward dynamics of Baxter holding the scenario's box, kept in step with the wall
clock), each with its own settings table.
Safety lives here, not only in the planner: the governor clamps and rate-limits targets,
holds the arms when targets stop for ``safety.watchdog_timeout_s`` (default 200 ms) and on
e-stop, and limits torques and joints.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Literal

from pydantic import Field, model_validator

from handover.adapters import preflight_adapter
from handover.adapters.arm import SteppedClock, backend_spec, open_arm_backend
from handover.adapters.arm import baxter as baxter_backend
from handover.adapters.arm import sim as sim_backend
from handover.config import ServiceSettings, register_service
from handover.keys import ARM_ESTOP, ARM_STATE, ARM_TARGET
from handover.msgs import ArmState, ArmTarget, EStop
from handover.robot.controller import ControllerGains
from handover.robot.loop import ArmControlLoop
from handover.robot.safety import SafetyLimits
from handover.transport.bus import Bus
from handover.transport.runtime import Periodic, ServiceStartError, run_service

__all__ = ["ArmCtrlService", "ArmCtrlSettings"]

log = logging.getLogger(__name__)


class ArmCtrlSettings(ServiceSettings):
    service: Literal["arm_ctrl"] = "arm_ctrl"
    name: str = "arm_ctrl"
    rate_hz: float = Field(default=1000.0, gt=0.0, le=2000.0)
    state_hz: float = Field(default=100.0, gt=0.0)
    backend: Literal["baxter", "sim"] = "sim"
    baxter: baxter_backend.Settings = Field(default_factory=baxter_backend.Settings)
    sim: sim_backend.Settings = Field(default_factory=sim_backend.Settings)
    gains: ControllerGains = Field(default_factory=ControllerGains)
    safety: SafetyLimits = Field(default_factory=SafetyLimits)

    @model_validator(mode="after")
    def _real_needs_the_robot(self) -> ArmCtrlSettings:
        if self.deployment == "real" and backend_spec(self.backend).kind != "hardware":
            raise ValueError(
                f"a real deployment drives the real arms: backend = {self.backend!r} is a "
                "simulation; use backend = 'baxter'"
            )
        if self.backend == "baxter":
            if self.rate_hz < 100.0:
                raise ValueError(f"Baxter torque mode needs rate_hz >= 100, got {self.rate_hz:g}")
            periods = self.baxter.command_timeout_s * self.rate_hz
            if periods < 5.0:
                raise ValueError(
                    f"baxter.command_timeout_s = {self.baxter.command_timeout_s:g} s is "
                    f"{periods:.1f} periods of rate_hz = {self.rate_hz:g}: the robot would drop "
                    "out of torque mode on the loop's ordinary jitter; give it >= 5 periods"
                )
        return self

    def simulated_parts(self) -> list[str]:
        kind = backend_spec(self.backend).kind
        return [f"backend {self.backend}"] if kind == "simulation" else []

    def preflight(self) -> None:
        preflight_adapter(backend_spec(self.backend), getattr(self, self.backend))


class ArmCtrlService:
    def __init__(self, settings: ArmCtrlSettings, bus: Bus) -> None:
        self.name = settings.name
        self.rate_hz = settings.rate_hz
        self.settings = settings
        table = settings.baxter if settings.backend == "baxter" else settings.sim
        try:
            opened = open_arm_backend(settings.backend, table, time.time_ns())
        except (RuntimeError, ValueError) as exc:
            raise ServiceStartError(f"{settings.name}: {exc}") from None
        # The simulated backend integrates its own clock, stepped here with the wall clock.
        self.sim: SteppedClock | None = opened.clock
        self.loop = ArmControlLoop(
            opened.model,
            opened.backend,
            settings.gains,
            settings.safety,
            posture_q=opened.posture_q,
        )
        self.target_in = bus.subscribe(ARM_TARGET, ArmTarget, wake=False)
        self.estop_in = bus.subscribe(ARM_ESTOP, EStop, mode="fifo", depth=64, wake=False)
        self.state_pub = bus.publisher(ARM_STATE, ArmState)
        self._state_every = Periodic(1e9 / settings.state_hz)
        self._lag_steps = 0
        self._started = False
        self.bus = bus
        # refused targets, logged at most once a second with the latest reason
        self._refused_since_log = 0
        self._last_refusal: str | None = None
        self._refusal_log = Periodic(1.0)

    def step(self, now_ns: int) -> None:
        for e in self.estop_in.take():
            self.loop.on_estop(e.msg)
            log.warning("e-stop %s: %s", "engaged" if e.msg.engaged else "released", e.msg.reason)
        latest = self.target_in.latest()
        if latest is not None:
            # One clock for the governor: the simulated one when simulating, so the watchdog
            # never compares a wall-clock arrival with a simulated tick.
            t = self.sim.time_ns if self.sim is not None else now_ns
            if not self.loop.on_target(t, latest.msg):
                self._refused(time.monotonic())
        if self.sim is not None:
            if not self._started:
                # start the simulated clock with the loop, not when the backend was built
                self.sim.idle(max((now_ns - self.sim.time_ns) // round(self.sim.dt_s * 1e9), 0))
                self._started = True
            # Keep simulated time with the wall clock: integrate every millisecond that passed.
            # Never ahead of it: a loop iteration early by a fraction of a step integrates none.
            due = (now_ns - self.sim.time_ns) // round(self.sim.dt_s * 1e9)
            n = int(min(max(due, 0), self.settings.sim.max_catch_up_steps))
            if due > n:
                self._lag_steps += int(due - n)
                self.bus.counters["sim_lag_steps"] = self._lag_steps
                self.sim.idle(int(due - n))  # drop what cannot be caught up, loudly counted
            for _ in range(n):
                self.loop.tick(self.sim.time_ns)
        else:
            self.loop.tick(now_ns)
        if self._state_every.due(now_ns):
            self.state_pub.put(self.loop.state(now_ns))

    def _refused(self, mono_s: float) -> None:
        self._refused_since_log += 1
        self._last_refusal = self.loop.last_refusal
        if self._refusal_log.due(mono_s):
            self._report_refusals()

    def _report_refusals(self) -> None:
        log.warning(
            "arm_ctrl: refused %d target(s) since the last report; latest: %s",
            self._refused_since_log,
            self._last_refusal,
        )
        self._refused_since_log = 0

    def health(self) -> tuple[str, str, dict[str, float]]:
        if self._refused_since_log:  # what came after the last report, once a second
            self._report_refusals()
        gov = self.loop.governor
        for k, v in gov.counts.items():
            self.bus.counters[f"safety_{k}"] = v
        for k, v in self.loop.counters.items():  # target_refused, target_replayed
            self.bus.counters[k] = v
        status = "ok" if gov.status in ("ok", "holding") else "degraded"
        detail = f"governor {gov.status}"
        if gov.estop_engaged and gov.estop_reason:
            detail += f" ({gov.estop_reason})"
        if self.loop.fault:
            status, detail = "error", f"{detail}; backend: {self.loop.fault}"
        return status, detail, {}

    def close(self) -> None:
        """Hand the robot back (the real Baxter: position hold, ROS node ended)."""
        self.loop.backend.close()


def run(settings: ArmCtrlSettings, bus: Bus, stop: threading.Event) -> None:
    run_service(ArmCtrlService(settings, bus), bus, stop, simulated=settings.simulated_parts())


register_service("arm_ctrl", ArmCtrlSettings, run, instances={"arm_ctrl": {}})
