"""Lockstep simulation of one handover: deterministic, seeded, faster than real time.

It calls the very objects the services run (sensor model, fusion engine, planner, arm control
loop with the simulated backend) on a simulated clock: the controller and dynamics at
``control_rate_hz``, the planner at ``planner_rate_hz``, each sensor at its own rate and phase
with its latency, jitter and dropped frames, the fusion on every frame that arrives.

The method under test reaches only the fusion engine; the world, the sensors and the judge never
see it.

The arm ticks run in batches up to the next moment something reads the arms (a sensor capture,
a planner tick, the judge), through the compiled step when :attr:`SimSettings.arm_step` allows
(:mod:`handover.sim.fast_arm`): the same handovers as one Python tick per simulated ms.

A run ends as soon as its verdict is certain, and only then: at ``release`` (the judge decides
there and then), ``aborted`` and an arm e-stop or fault (terminal: ``safety_stop``). Nothing
else is certain early. Every other state can still lead to a delivery before the time limit
(``track`` can reach ``deliver`` at the next planner tick, ``return_to_base`` resumes after
``resume_after_s``), and the failure's reason is the planner's state at the limit itself
(``timeout_tracking_lost`` vs ``timeout_not_converged``), so a timeout runs to the limit. The
only exact shortcut left would be the last ~0.1 s before the limit (less than one resume plus
two planner ticks), under 1 % of a failing run, for a copy of the planner's timing rules here:
not taken (docs/fast-arm-step.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from handover.adapters.scene.sim import reconcile_planner_with
from handover.keys import ARM_STATE, BASE_STATE, FUSION_CALIBRATION, SENSOR_BODY, key
from handover.msgs import ArmState, BaseState, FusedHands, Message
from handover.perception.fusion import CalibrationEvent, FusionEngine, FusionParams
from handover.planning.strategy import HandoverPlanner, PlannerParams
from handover.robot.controller import ControllerGains
from handover.robot.loop import ArmControlLoop
from handover.robot.safety import SafetyLimits
from handover.sim.arm_dynamics import SimArmBackend
from handover.sim.arm_setup import build_sim_backend, free_model
from handover.sim.calibration import build_sim_calibration
from handover.sim.fast_arm import build_control_loop
from handover.sim.scenario import Scenario
from handover.sim.sensor_model import SensorModel, body_capsules
from handover.sim.world import World, arm_segments_in_robot, judge_delivery
from handover.spatial import FloatArray

__all__ = [
    "HandoverResult",
    "SimSettings",
    "Trace",
    "run_handover",
]


class SimSettings(BaseModel):
    """The software under test: the same settings models the services load."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    fusion: FusionParams = Field(default_factory=FusionParams)
    planner: PlannerParams = Field(default_factory=PlannerParams)
    gains: ControllerGains = Field(default_factory=ControllerGains)
    safety: SafetyLimits = Field(default_factory=SafetyLimits)
    #: The 1 kHz arm step: the same simulation either way (tests/bench/test_lockstep_fast.py),
    #: the compiled one ~20x faster; ``auto`` takes it when the extension is importable.
    arm_step: Literal["auto", "compiled", "python"] = Field(
        default="auto",
        description="auto: compiled when available (else python, said once); compiled; python",
    )


@dataclass
class Trace:
    """Time series for the paper's figures (robot frame)."""

    t_s: list[float] = field(default_factory=list)
    sensor_hand: dict[str, list[FloatArray]] = field(default_factory=dict)  # left hand per sensor
    sensor_weight: dict[str, list[float]] = field(default_factory=dict)
    fused_t_s: list[float] = field(default_factory=list)
    fused_left: list[FloatArray] = field(default_factory=list)
    true_left: list[FloatArray] = field(default_factory=list)
    weights_left: list[FloatArray] = field(default_factory=list)
    ctrl_t_s: list[float] = field(default_factory=list)
    desired_left: list[FloatArray] = field(default_factory=list)
    current_left: list[FloatArray] = field(default_factory=list)
    states: list[tuple[float, str]] = field(default_factory=list)
    #: (time, sensor id, visible fraction of the left and right HAND joints, body tracked)
    visibility: list[tuple[float, str, float, float, bool]] = field(default_factory=list)
    #: The arm joint positions (14, rad) at every planner tick (``ctrl``: at ``arm_t_s``).
    arm_t_s: list[float] = field(default_factory=list)
    arm_q_rad: list[FloatArray] = field(default_factory=list)


@dataclass
class HandoverResult:
    experiment: int
    seed: int
    success: bool
    reason: str
    duration_s: float | None
    sim_time_s: float
    error_left_m: float | None = None
    error_right_m: float | None = None
    detail: str = ""
    events: list[tuple[float, str, str, str]] = field(default_factory=list)
    #: The fusion's calibration upkeep: (aligned sensor time s, kind, sensor, message).
    calibration_events: list[tuple[float, str, str, str]] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    trace: Trace | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "experiment": self.experiment,
            "seed": self.seed,
            "success": self.success,
            "reason": self.reason,
            "duration_s": self.duration_s,
            "sim_time_s": self.sim_time_s,
            "error_left_m": self.error_left_m,
            "error_right_m": self.error_right_m,
            "detail": self.detail,
        }


#: Called with (key, message, receive time ns) for every input the fusion and the planner
#: get: what a recorder on the robot would log (handover.tools.golden makes logs with it).
OnInput = Callable[[str, Message, int], None]


def run_handover(
    sc: Scenario,
    experiment: int,
    seed: int,
    settings: SimSettings,
    trace: bool = False,
    on_input: OnInput | None = None,
    noise_draw: int = 0,
) -> HandoverResult:
    """One handover of repetition ``seed`` (``noise_draw``: see :class:`World`)."""
    world = World(sc, experiment, seed, noise_draw)
    sc.experiment(experiment)
    l_h, _, l_v = sc.box.size_m
    dt = 1.0 / sc.timing.control_rate_hz
    backend, q0 = build_sim_backend(sc)
    loop = build_control_loop(
        backend.model, backend, settings.gains, settings.safety, q0, settings.arm_step
    )
    arm = _DeferredArm(loop, backend, dt)
    seg_data = free_model().create_data()

    calibration = build_sim_calibration(sc, world.rng_calibration)
    fusion = FusionEngine(sc.sensor_ids, calibration, settings.fusion)
    if on_input is not None:
        on_input(FUSION_CALIBRATION, calibration, 0)
    planner = HandoverPlanner(reconcile_planner_with(settings.planner, sc))
    sensors = [
        SensorModel(s, world.sensor_rngs[i], sc.receiver.hand_radius_m, world.move_rngs[i])
        for i, s in enumerate(sc.sensors)
    ]
    trng = world.rng_timing
    next_capture = [float(trng.uniform(0.0, 1.0 / s.rate_hz)) for s in sc.sensors]
    clock_offset = [
        float(trng.uniform(s.clock_offset_s.lo, s.clock_offset_s.hi)) for s in sc.sensors
    ]
    clock_rate = [
        1.0 + 1e-6 * float(world.rng_clock.uniform(s.clock_drift_ppm.lo, s.clock_drift_ppm.hi))
        for s in sc.sensors
    ]
    in_flight: list[tuple[float, int, Any]] = []  # (arrival time, sensor index, frame)

    tr = Trace() if trace else None
    if tr is not None:
        for s in sc.sensors:
            tr.sensor_hand[s.sensor_id] = []
            tr.sensor_weight[s.sensor_id] = []

    hands: FusedHands | None = None
    hands_recv: int | None = None
    arm_state: ArmState | None = None
    base_state: BaseState | None = None
    planner_every = max(1, round(sc.timing.control_rate_hz / sc.timing.planner_rate_hz))
    handover_start: float | None = None
    limit = sc.judge.time_limit_s
    events: list[tuple[float, str, str, str]] = []
    last_state = planner.state
    k = 0
    quiet = False
    result: HandoverResult | None = None
    base_seq = 0
    # The carry pose is reached when the approach starts; allow the approach its own budget.
    approach_budget_s = (
        sc.timing.pickup_s
        + 2.0
        * (
            sc.robot.start_distance_m.hi / sc.robot.base_speed_m_s
            + sc.robot.base_speed_m_s / sc.robot.base_accel_m_s2
        )
        + 5.0
    )
    while result is None:
        t = k * dt
        now_ns = round(t * 1e9)
        # -- world: base and arms ----------------------------------------------------------
        world.base.step(dt)
        if (
            handover_start is None
            and planner.state not in ("initialise", "pick_up")
            and world.base.goal_id > 0
            and world.base.reached_id == world.base.goal_id
        ):
            handover_start = t
            world.receiver.start_handover(t)
        # -- sensors ---------------------------------------------------------------------
        for i, s in enumerate(sc.sensors):
            if t + 1e-12 >= next_capture[i]:
                tc = next_capture[i]
                next_capture[i] += 1.0 / s.rate_hz
                if trng.random() < s.drop_probability:
                    continue
                arm.flush()  # the sensors see the arms where they are now
                segs = arm_segments_in_robot(backend.model, seg_data, backend.read().q_rad)
                gl, gr = backend.gripper_poses()
                world.set_arms(
                    segs,
                    (np.asarray(gl.translation), np.asarray(gr.translation))
                    if backend.payload is not None
                    else None,
                )
                joints, orient = world.receiver.joints(tc)
                caps_env, boxes = world.occluders()
                body = body_capsules(joints, world.body_radii)
                model_s = sensors[i]
                pose = model_s.pose_in_world(world.base.pose, world.base_height_m, tc)
                host_ns = round((tc * clock_rate[i] + clock_offset[i]) * 1e9)
                frame = model_s.capture(tc, host_ns, pose, joints, orient, body, caps_env, boxes)
                if tr is not None:
                    vis = model_s.last_visibility
                    tr.visibility.append(
                        (tc, s.sensor_id, float(vis[8]), float(vis[15]), frame.body is not None)
                    )
                arrive = tc + s.latency_s + float(trng.uniform(0.0, s.latency_jitter_s))
                in_flight.append((arrive, i, frame))
        if in_flight:
            in_flight.sort(key=lambda x: x[0])
            while in_flight and in_flight[0][0] <= t:
                _, i, frame = in_flight.pop(0)
                # receive clock: the robot host's, where the sensor hosts' clocks are offset
                if on_input is not None:
                    on_input(key(SENSOR_BODY, sensor_id=frame.sensor_id), frame, now_ns)
                out = fusion.on_frame(frame, now_ns)
                if out is not None:
                    hands, hands_recv = out, now_ns
                    if tr is not None:
                        _trace_fusion(tr, t, out, world, fusion)
        # -- planner at its rate ---------------------------------------------------------
        if k % planner_every == 0:
            arm.flush()
            arm_state = loop.state(now_ns)
            if tr is not None:
                tr.arm_t_s.append(t)
                tr.arm_q_rad.append(np.array(arm_state.q_rad))
            base_seq += 1
            base_state = world.base.state_msg(base_seq, now_ns)
            if on_input is not None:
                on_input(ARM_STATE, arm_state, now_ns)
                on_input(BASE_STATE, base_state, now_ns)
            po = planner.step(now_ns, hands, hands_recv, arm_state, base_state)
            if po.base_command is not None:
                world.base.command(po.base_command)
            if po.arm_target is not None:
                loop.on_target(now_ns, po.arm_target)
            for e in po.events:
                events.append((t, e.from_state, e.to_state, e.reason))
            if tr is not None and planner.desired:
                tr.ctrl_t_s.append(t)
                tr.desired_left.append(planner.desired["left"].translation_m.copy())
                tr.current_left.append(np.asarray(arm_state.left.pose.position_in_robot_m).copy())
            if planner.state != last_state:
                last_state = planner.state
                if tr is not None:
                    tr.states.append((t, last_state))
                if last_state == "release" and world.box_held:
                    gl, gr = backend.gripper_poses()
                    tl, trh = world.true_hands_in_robot(t)
                    j = judge_delivery(
                        (np.asarray(gl.translation), np.asarray(gr.translation)),
                        (tl, trh),
                        world.receiver.true_palm_mode(),
                        planner._mode,
                        l_h,
                        l_v,
                        settings.planner.offset_m,
                        sc.judge.tolerance_m,
                    )
                    world.release_box()
                    dur = t - handover_start if handover_start is not None else None
                    result = HandoverResult(
                        experiment,
                        seed,
                        j.success,
                        j.reason,
                        dur,
                        t,
                        j.error_left_m,
                        j.error_right_m,
                        j.detail,
                    )
                    break
                if last_state == "aborted":
                    result = HandoverResult(
                        experiment, seed, False, "safety_stop", None, t, detail=planner.reason
                    )
                    break
            if arm_state.status in ("estop", "fault"):
                result = HandoverResult(
                    experiment,
                    seed,
                    False,
                    "safety_stop",
                    None,
                    t,
                    detail=f"arm {arm_state.status}",
                )
                break
        # -- arm control at 1 kHz --------------------------------------------------------
        if k % planner_every == 0:
            # Arms resting on an unchanged setpoint stay exactly where they are until the next
            # target: skip integrating the equilibrium (an exact shortcut, not an approximation
            # of motion).
            quiet = loop.quiescent()
        arm.add(k, quiet)
        k += 1
        if handover_start is None and t > approach_budget_s:
            result = HandoverResult(
                experiment,
                seed,
                False,
                "approach_failed",
                None,
                t,
                detail=f"planner stuck in {planner.state}",
            )
        elif handover_start is not None and t - handover_start > limit:
            reason = (
                "timeout_tracking_lost"
                if planner.state == "return_to_base"
                else "timeout_not_converged"
            )
            result = HandoverResult(
                experiment,
                seed,
                False,
                reason,
                None,
                t,
                detail=f"state {planner.state}, delivery error "
                f"{planner.delivery_error_m * 100:.1f} cm",
            )
        if result is None and not world.base.moving:
            # Until the next event (planner tick, capture, arrival, time limit) a tick would do
            # nothing but the arms' step: queue those ticks at once. Not while the base moves
            # (it steps every tick) or when the next tick starts the handover.
            start_due = (
                handover_start is None
                and planner.state not in ("initialise", "pick_up")
                and world.base.goal_id > 0
                and world.base.reached_id == world.base.goal_id
            )
            if not start_due:
                nxt = _next_event_tick(
                    k,
                    dt,
                    planner_every,
                    next_capture,
                    min(a for a, _, _ in in_flight) if in_flight else None,
                    approach_budget_s if handover_start is None else None,
                    None if handover_start is None else (handover_start, limit),
                )
                if nxt > k:
                    arm.add(k, quiet, nxt - k)
                    k = nxt
    arm.flush()
    result.events = events
    taken = fusion.take_events()
    result.calibration_events = [(e.t_ns / 1e9, e.kind, e.sensor_id, e.message) for e in taken]
    if taken:
        # in the run's row (sweeps): when the drift test and the refinement acted, and on
        # which sensor ("applied top (bottom flagged)": the tilt check moved the reference)
        def who(e: CalibrationEvent) -> str:
            if e.moved in (None, e.sensor_id):
                return e.sensor_id
            return f"{e.moved} ({e.sensor_id} flagged)"

        upkeep = ", ".join(f"{e.kind} {who(e)} {e.t_ns / 1e9:.2f} s" for e in taken)
        result.detail = f"{result.detail}; calibration: {upkeep}"[:1000]
    result.counters = dict(fusion.counters) | {
        f"safety_{k_}": v for k_, v in loop.governor.counts.items() if v
    }
    result.trace = tr
    return result


class _DeferredArm:
    """The arm ticks, run when something reads the arms rather than as they come.

    The arm loop and its backend read nothing of the rest of the simulation between planner
    ticks (the targets arrive at planner ticks), so their ticks can wait until the arms are
    read (a sensor capture, the planner, the judge, the result) and then run as one batch: the
    same calls in the same order on the same state, which lets the compiled loop make them in
    one C++ call. A batch is all idle (quiescent arms) or all stepped: quiescence is decided at
    planner ticks, where every batch ends.
    """

    __slots__ = ("_backend", "_dt_s", "_loop", "_n", "_quiet", "_start")

    def __init__(self, loop: ArmControlLoop, backend: SimArmBackend, dt_s: float) -> None:
        self._loop, self._backend, self._dt_s = loop, backend, dt_s
        self._start = 0  # first pending tick
        self._n = 0
        self._quiet = False

    def add(self, k: int, quiet: bool, n: int = 1) -> None:
        """Ticks ``k`` to ``k + n - 1`` are due (``quiet``: the arms rest, time only advances)."""
        if self._n and quiet != self._quiet:
            self.flush()
        if not self._n:
            self._start, self._quiet = k, quiet
        self._n += n

    def flush(self) -> None:
        """Run the pending ticks."""
        n = self._n
        if not n:
            return
        self._n = 0
        if self._quiet:
            self._backend.idle(n)
            return
        dt = self._dt_s
        first, last = self._start, self._start + n - 1
        start_ns = round(first * dt * 1e9)
        dt_ns = round(dt * 1e9)
        # The batch's stamps are start + i·dt_ns; each tick's own is round(k·dt·1e9). They are
        # equal for every k here (dt a whole number of ns); tick one by one where they are not.
        if round(last * dt * 1e9) == start_ns + (n - 1) * dt_ns:
            self._loop.run(start_ns, n, dt_ns)
        else:
            for k in range(first, last + 1):
                self._loop.tick(round(k * dt * 1e9))


def _first_tick(holds: Callable[[int], bool], guess: int, lo: int) -> int:
    """The first tick ``k >= lo`` where the monotone ``holds(k)`` is true (``guess`` near it)."""
    k = max(guess, lo)
    while k > lo and holds(k - 1):
        k -= 1
    while not holds(k):
        k += 1
    return k


def _next_event_tick(
    k: int,
    dt: float,
    planner_every: int,
    next_capture: list[float],
    next_arrival: float | None,
    approach_budget_s: float | None,
    handover: tuple[float, float] | None,
) -> int:
    """The first tick from ``k`` on where the main loop has more to do than the arms' step,
    found with the very comparisons it makes at ``t = k·dt`` (so it is never off by one)."""
    nxt = -(-k // planner_every) * planner_every
    for tc in next_capture:

        def captures(j: int, tc: float = tc) -> bool:
            return j * dt + 1e-12 >= tc

        nxt = min(nxt, _first_tick(captures, math.ceil(tc / dt), k))
    if next_arrival is not None:
        a = next_arrival
        nxt = min(nxt, _first_tick(lambda j: j * dt >= a, math.ceil(a / dt), k))
    if approach_budget_s is not None:
        b = approach_budget_s
        nxt = min(nxt, _first_tick(lambda j: j * dt > b, math.ceil(b / dt), k))
    if handover is not None:
        start, limit = handover
        nxt = min(
            nxt,
            _first_tick(lambda j: j * dt - start > limit, math.ceil((start + limit) / dt), k),
        )
    return nxt


def _trace_fusion(tr: Trace, t: float, out: FusedHands, world: World, fusion: FusionEngine) -> None:
    tr.fused_t_s.append(t)
    tr.fused_left.append(np.asarray(out.left.position_in_robot_m).copy())
    tr.weights_left.append(np.asarray(out.left.weights).copy())
    tl, _ = world.true_hands_in_robot(t)
    tr.true_left.append(tl)
    for sid, v in fusion.sensor_views("left").items():
        tr.sensor_hand[sid].append(
            v.position_in_robot_m.copy()
            if v.position_in_robot_m is not None
            else np.full(3, math.nan)
        )
        tr.sensor_weight[sid].append(v.weight)
