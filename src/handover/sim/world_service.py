"""World service (simulation only): the receiver, the ladder, the mobile base, the box; the judge.

Runs the same :class:`~handover.sim.world.World` as the lockstep simulation, on the wall clock:
publishes what simulated sensors render (``handover/sim/world``), the mobile base state, the
ground truth for scoring any log (``handover/sim/truth``), and the verdict on the handover
(``handover/sim/outcome``). It never learns which fusion method runs. Its clock starts when
every service it waits for is alive, so start-up delays do not count.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from handover.config import ServiceSettings, register_service
from handover.keys import (
    ARM_STATE,
    BASE_CMD,
    BASE_STATE,
    PLANNER_STATUS,
    SIM_OUTCOME,
    SIM_TRUTH,
    SIM_WORLD,
)
from handover.msgs import (
    ArmState,
    BaseCommand,
    BaseState,
    PlannerStatus,
    SimOutcome,
    SimTruth,
    WorldSnapshot,
)
from handover.planning.location import compute_handover_location
from handover.sim.arm_setup import free_model
from handover.sim.scenario import Scenario, load_scenario, scenario_digest
from handover.sim.world import World, arm_segments_in_robot, judge_delivery
from handover.spatial import matrix_to_wxyz
from handover.transport.bus import Bus, Received
from handover.transport.runtime import Periodic, run_service

__all__ = ["WorldService", "WorldSettings"]

log = logging.getLogger(__name__)


class WorldSettings(ServiceSettings):
    service: Literal["world"] = "world"
    name: str = "world"
    scenario: str = "default"
    experiment: int = Field(default=1, ge=1, le=4)
    seed: int = Field(default=0, ge=0)
    rate_hz: float = Field(default=100.0, gt=0.0, le=1000.0)
    truth_hz: float = Field(default=30.0, gt=0.0)
    base_hz: float = Field(default=50.0, gt=0.0)
    #: The clock starts once these services are alive (zenoh liveliness)...
    wait_for: tuple[str, ...] = ("kinect_top", "kinect_bottom", "fusion", "planner", "arm_ctrl")
    #: ...or after this long regardless, with a warning.
    start_timeout_s: float = Field(default=60.0, gt=0.0)
    #: Geometry the planner uses (for the judge's eq. 12-17 on the true hands).
    offset_m: float = 0.10

    @model_validator(mode="after")
    def _simulation_only(self) -> WorldSettings:
        if self.deployment == "real":
            raise ValueError(
                "the world service is the simulated world: it has no place in a real deployment"
            )
        return self

    def simulated_parts(self) -> list[str]:
        return ["world"]


class WorldService:
    def __init__(self, settings: WorldSettings, bus: Bus) -> None:
        self.name = settings.name
        self.rate_hz = settings.rate_hz
        self.s = settings
        self.sc: Scenario = load_scenario(settings.scenario)
        self._digest = scenario_digest(self.sc)
        self.world = World(self.sc, settings.experiment, settings.seed)
        self.bus = bus
        self.alive: dict[str, bool] = {}
        bus.watch_alive(self.alive.__setitem__)
        self.arm_in = bus.subscribe(ARM_STATE, ArmState, wake=False)
        self.base_in = bus.subscribe(BASE_CMD, BaseCommand, mode="fifo", depth=64, wake=False)
        self.status_in = bus.subscribe(PLANNER_STATUS, PlannerStatus, wake=False)
        self.world_pub = bus.publisher(SIM_WORLD, WorldSnapshot)
        self.base_pub = bus.publisher(BASE_STATE, BaseState)
        self.truth_pub = bus.publisher(SIM_TRUTH, SimTruth)
        self.outcome_pub = bus.publisher(SIM_OUTCOME, SimOutcome, block=True)
        self._data = free_model().create_data()
        self._t0_ns: int | None = None
        self._created_ns = time.time_ns()
        self._last_ns: int | None = None
        self._seq = 0
        self._truth_every = Periodic(1.0 / settings.truth_hz)
        self._base_every = Periodic(1.0 / settings.base_hz)
        self._outcome_every = Periodic(1.0)
        self._arm: Received[ArmState] | None = None
        self._status: PlannerStatus | None = None
        self.handover_start_s: float | None = None
        self.outcome: SimOutcome | None = None

    # -- clock -------------------------------------------------------------------------------
    def _started(self, now_ns: int) -> bool:
        if self._t0_ns is not None:
            return True
        missing = [n for n in self.s.wait_for if not self.alive.get(n)]
        waited = (now_ns - self._created_ns) / 1e9
        if missing and waited < self.s.start_timeout_s:
            return False
        if missing:
            log.warning("world: starting without %s after %.0f s", ", ".join(missing), waited)
        self._t0_ns = now_ns
        self._last_ns = now_ns
        log.info(
            "world: scenario %s, experiment %d, seed %d: clock started",
            self.sc.name,
            self.s.experiment,
            self.s.seed,
        )
        return True

    # -- step ----------------------------------------------------------------------------------
    def step(self, now_ns: int) -> None:
        if not self._started(now_ns):
            return
        assert self._t0_ns is not None and self._last_ns is not None
        t = (now_ns - self._t0_ns) / 1e9
        dt = max((now_ns - self._last_ns) / 1e9, 0.0)
        self._last_ns = now_ns
        w = self.world
        for r in self.base_in.take():
            w.base.command(r.msg)
        w.base.step(dt)
        self._arm = self.arm_in.latest() or self._arm
        st = self.status_in.latest()
        if st is not None:
            self._status = st.msg
        arm = self._arm.msg if self._arm else None
        if arm is not None:
            segs = arm_segments_in_robot(free_model(), self._data, np.asarray(arm.q_rad))
            grippers = (
                np.asarray(arm.left.pose.position_in_robot_m),
                np.asarray(arm.right.pose.position_in_robot_m),
            )
            w.set_arms(segs, grippers)
            if (
                w.box_held
                and not (arm.left.gripper_closed and arm.right.gripper_closed)
                and self._status is not None
                and self._status.state in ("release", "done")
            ):
                self._judge(t, grippers)
        if (
            self.handover_start_s is None
            and w.base.goal_id > 0
            and w.base.reached_id == w.base.goal_id
        ):
            self.handover_start_s = t
            w.receiver.start_handover(t)
            log.info("world: base arrived at t=%.2f s: handover phase starts", t)
        self._check_timeout(t)
        self._publish(now_ns, t)

    def _judge(self, t: float, grippers: tuple[np.ndarray, np.ndarray]) -> None:
        w = self.world
        tl, tr = w.true_hands_in_robot(t)
        l_h, _, l_v = self.sc.box.size_m
        mode = self._status.palm_mode if self._status is not None else "unknown"
        j = judge_delivery(
            grippers,
            (tl, tr),
            w.receiver.true_palm_mode(),
            mode,
            l_h,
            l_v,
            self.s.offset_m,
            self.sc.judge.tolerance_m,
        )
        w.release_box()
        dur = t - self.handover_start_s if self.handover_start_s is not None else None
        self._finish(
            t,
            SimOutcome(
                stamp_ns=time.time_ns(),
                experiment=self.s.experiment,
                seed=self.s.seed,
                success=j.success,
                reason=j.reason,
                duration_s=dur,
                gripper_error_left_m=j.error_left_m,
                gripper_error_right_m=j.error_right_m,
                detail=j.detail[:500],
            ),
        )

    def _check_timeout(self, t: float) -> None:
        if self.outcome is not None:
            return
        state = self._status.state if self._status is not None else "initialise"
        if (
            self.handover_start_s is not None
            and t - self.handover_start_s > self.sc.judge.time_limit_s
        ):
            reason = (
                "timeout_tracking_lost" if state == "return_to_base" else "timeout_not_converged"
            )
        elif self.handover_start_s is None and t > self.sc.judge.time_limit_s + 10.0:
            reason = "approach_failed"
        elif state == "aborted" or (
            self._arm is not None and self._arm.msg.status in ("estop", "fault")
        ):
            reason = "safety_stop"
        else:
            return
        self._finish(
            t,
            SimOutcome(
                stamp_ns=time.time_ns(),
                experiment=self.s.experiment,
                seed=self.s.seed,
                success=False,
                reason=reason,
                detail=f"planner state {state}",
            ),
        )

    def _finish(self, t: float, outcome: SimOutcome) -> None:
        self.outcome = outcome
        log.info(
            "world: outcome %s (%s) %s",
            "SUCCESS" if outcome.success else "FAILURE",
            outcome.reason,
            outcome.detail,
        )
        self.outcome_pub.put(outcome)
        self._outcome_every.reset()
        self._outcome_every.due(t)  # put now: the 1 Hz repeats start from here

    def _publish(self, now_ns: int, t: float) -> None:
        w = self.world
        self._seq += 1
        joints, orient = w.receiver.joints(t)
        caps, boxes = w.occluders()
        quats = np.array([matrix_to_wxyz(R) for R in boxes.rotation])
        self.world_pub.put(
            WorldSnapshot(
                seq=self._seq,
                stamp_ns=now_ns,
                joints_in_world_m=joints,
                joint_orientations_in_world_wxyz=orient,
                base_pose_in_world=w.base.pose.copy(),
                boxes_center_m=boxes.center,
                boxes_wxyz=quats,
                boxes_half_extent_m=boxes.half_extent,
                arm_segments_in_world_m=np.stack([caps.a, caps.b], axis=1)
                if len(caps)
                else np.zeros((0, 2, 3)),
                arm_radii_m=caps.r,
                box_held=w.box_held,
                scenario_digest=self._digest,
            )
        )
        if self._base_every.due(t):
            self.base_pub.put(w.base.state_msg(self._seq, now_ns))
        if self._truth_every.due(t):
            tl, tr = w.true_hands_in_robot(t)
            mode = w.receiver.true_palm_mode()
            l_h, _, l_v = self.sc.box.size_m
            want = compute_handover_location(tl, tr, mode, l_h, l_v, self.s.offset_m)
            phase: Literal["setup", "approach", "handover", "finished"] = (
                "finished"
                if self.outcome is not None
                else "handover"
                if self.handover_start_s is not None
                else "approach"
                if w.base.goal_id > 0
                else "setup"
            )
            self.truth_pub.put(
                SimTruth(
                    seq=self._seq,
                    stamp_ns=now_ns,
                    experiment=self.s.experiment,
                    seed=self.s.seed,
                    hand_left_in_robot_m=tl,
                    hand_right_in_robot_m=tr,
                    palm_mode=mode,
                    desired_left_in_robot_m=want.left_gripper_in_robot_m,
                    desired_right_in_robot_m=want.right_gripper_in_robot_m,
                    phase=phase,
                )
            )
        if self.outcome is not None and self._outcome_every.due(t):
            # repeated so a late subscriber (the launcher, a laptop) still sees the verdict
            self.outcome_pub.put(self.outcome)

    def health(self) -> tuple[str, str, dict[str, float]]:
        if self._t0_ns is None:
            return (
                "degraded",
                "waiting for " + ", ".join(n for n in self.s.wait_for if not self.alive.get(n)),
                {},
            )
        return "ok", f"experiment {self.s.experiment}, seed {self.s.seed}", {}

    def close(self) -> None:
        pass


def run(settings: WorldSettings, bus: Bus, stop: threading.Event) -> None:
    run_service(WorldService(settings, bus), bus, stop, simulated=settings.simulated_parts())


register_service("world", WorldSettings, run, instances={"world": {}})
