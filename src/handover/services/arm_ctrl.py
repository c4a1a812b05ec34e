"""Arm controller service: arm targets → torques at 1 kHz on a backend; arm state at 100 Hz.

Backends: ``sim`` (forward dynamics of Baxter holding the scenario's box, kept in step with
the wall clock) and ``baxter`` (the ROS adapter, :class:`~handover.robot.backend.RealArmBackend`).
Safety lives here, not only in the planner: the governor clamps and rate-limits targets,
holds the arms when targets stop for ``safety.watchdog_timeout_s`` (default 200 ms) and on
e-stop, and limits torques and joints.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Literal

from pydantic import Field

from handover.config import ServiceSettings, register_service
from handover.keys import ARM_ESTOP, ARM_STATE, ARM_TARGET
from handover.msgs import ArmState, ArmTarget, EStop
from handover.robot.backend import ArmBackend, RealArmBackend, SimArmBackend
from handover.robot.controller import ControllerGains
from handover.robot.loop import ArmControlLoop
from handover.robot.model import build_dual_arm_model
from handover.robot.safety import SafetyLimits
from handover.transport.bus import Bus
from handover.transport.runtime import run_service

__all__ = ["ArmCtrlService", "ArmCtrlSettings"]

log = logging.getLogger(__name__)


class ArmCtrlSettings(ServiceSettings):
    service: Literal["arm_ctrl"] = "arm_ctrl"
    name: str = "arm_ctrl"
    rate_hz: float = Field(default=1000.0, gt=0.0, le=2000.0)
    state_hz: float = Field(default=100.0, gt=0.0)
    backend: Literal["sim", "baxter"] = "sim"
    #: sim backend: the scenario whose box and carry pose the arms start with.
    sim_scenario: str = "default"
    #: sim backend: most dynamics steps integrated in one loop iteration when the loop runs
    #: late (beyond it the simulation falls behind the wall clock, and says so).
    max_catch_up_steps: int = Field(default=20, ge=1)
    gains: ControllerGains = Field(default_factory=ControllerGains)
    safety: SafetyLimits = Field(default_factory=SafetyLimits)


class ArmCtrlService:
    def __init__(self, settings: ArmCtrlSettings, bus: Bus) -> None:
        self.name = settings.name
        self.rate_hz = settings.rate_hz
        self.settings = settings
        self.sim: SimArmBackend | None = None
        posture = None
        backend: ArmBackend
        if settings.backend == "sim":
            from handover.sim.arm_setup import build_sim_backend
            from handover.sim.scenario import load_scenario

            sim, posture = build_sim_backend(
                load_scenario(settings.sim_scenario), start_ns=time.time_ns()
            )
            self.sim = sim
            backend = sim
            model = sim.model
        else:
            backend = RealArmBackend()  # raises with what is missing when ROS is absent
            model = build_dual_arm_model()
        self.loop = ArmControlLoop(
            model, backend, settings.gains, settings.safety, posture_q=posture
        )
        self.target_in = bus.subscribe(ARM_TARGET, ArmTarget, wake=False)
        self.estop_in = bus.subscribe(ARM_ESTOP, EStop, mode="fifo", depth=64, wake=False)
        self.state_pub = bus.publisher(ARM_STATE, ArmState)
        self._next_state_ns = 0
        self._lag_steps = 0
        self._started = False
        self.bus = bus

    def step(self, now_ns: int) -> None:
        for e in self.estop_in.take():
            self.loop.on_estop(e.msg)
            log.warning("e-stop %s: %s", "engaged" if e.msg.engaged else "released", e.msg.reason)
        latest = self.target_in.latest()
        if latest is not None:
            # One clock for the governor: the simulated one when simulating, so the watchdog
            # never compares a wall-clock arrival with a simulated tick.
            self.loop.on_target(self.sim.time_ns if self.sim is not None else now_ns, latest.msg)
        if self.sim is not None:
            if not self._started:
                # start the simulated clock with the loop, not when the backend was built
                self.sim.idle(max((now_ns - self.sim.time_ns) // round(self.sim.dt_s * 1e9), 0))
                self._started = True
            # Keep simulated time with the wall clock: integrate every millisecond that passed.
            # Never ahead of it: a loop iteration early by a fraction of a step integrates none.
            due = (now_ns - self.sim.time_ns) // round(self.sim.dt_s * 1e9)
            n = int(min(max(due, 0), self.settings.max_catch_up_steps))
            if due > n:
                self._lag_steps += int(due - n)
                self.bus.counters["sim_lag_steps"] = self._lag_steps
                self.sim.idle(int(due - n))  # drop what cannot be caught up, loudly counted
            for _ in range(n):
                self.loop.tick(self.sim.time_ns)
        else:
            self.loop.tick(now_ns)
        if now_ns >= self._next_state_ns:
            self._next_state_ns = now_ns + int(1e9 / self.settings.state_hz)
            self.state_pub.put(self.loop.state(now_ns))

    def health(self) -> tuple[str, str, dict[str, float]]:
        gov = self.loop.governor
        for k, v in gov.counts.items():
            self.bus.counters[f"safety_{k}"] = v
        status = "ok" if gov.status in ("ok", "holding") else "degraded"
        return status, f"governor {gov.status}", {}

    def close(self) -> None:
        pass


def run(settings: ArmCtrlSettings, bus: Bus, stop: threading.Event) -> None:
    run_service(ArmCtrlService(settings, bus), bus, stop)


register_service("arm_ctrl", ArmCtrlSettings, run, instances={"arm_ctrl": {}})
