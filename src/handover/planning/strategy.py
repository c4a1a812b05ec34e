"""Algorithm 1 as an explicit state machine, fed by fused hands, arm state and base state.

    initialise → pick_up → approach → track ⇄ return_to_base → deliver → release → done

* ``pick_up`` closes the grippers and, once they hold, stores the grasp transform between them.
* ``approach`` drives the mobile base so the hands end up ``hands_distance_m`` in front.
* ``track`` follows the hands online (eq. 12-17); the leader arm is the one on the side of the
  more confident hand (SPEC §2), the follower keeps the grasp transform.
* a hand that stops being trackable sends the box back to the carry pose (``return_to_base``);
  tracking resumes once both hands are trackable again for ``resume_after_s``.
* ``deliver`` when both grippers are within ``deliver_tolerance_m`` of where the hands ask for
  them (the text's rule; Algorithm 1's test compares a hand with itself), and never while the
  fusion flags a sensor's calibration as drifted (``FusedHands.calibration_drift``): the hands
  may then be centimetres from where the fused estimate puts them. The hold and its end are
  events (``from_state == to_state``) with the reason.

Targets are low-pass filtered and rate limited (ISO 10218-1 reduced speed, 0.25 m/s) so that a
flicker in perception never becomes a jerk of the arm. Every transition is an event with a reason.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from handover.msgs import (
    ArmState,
    ArmTarget,
    BaseCommand,
    BaseState,
    FusedHands,
    HandEstimate,
    PlannerEvent,
    PlannerState,
    PlannerStatus,
    PoseTarget,
)
from handover.planning.location import HandoverLocation, compute_handover_location, yaw_of_direction
from handover.planning.still_hands import StillHands, StillHandsParams
from handover.robot.leader_follower import build_grasp_transform, follower_pose
from handover.spatial import (
    FloatArray,
    Pose,
    Side,
    matrix_to_wxyz,
    slerp_wxyz,
    wxyz_to_matrix,
)

__all__ = [
    "BoxUnset",
    "HandoverPlanner",
    "PlannerOutput",
    "PlannerParams",
    "choose_leader",
    "require_box",
]


class PlannerParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    #: The box: the distance between the grippers (its width) and its height. None: the
    #: scene's. A simulated cell takes both from its scenario (one source for the world, the
    #: judge and the planner); a real cell must set both (:class:`HandoverPlanner` refuses
    #: to start without them).
    l_h_m: float | None = Field(default=None, gt=0.0, description="distance between the grippers")
    l_v_m: float | None = Field(default=None, gt=0.0, description="box height")
    offset_m: float = Field(default=0.10, description="eq. 15 offset along k × d_xy")
    deliver_tolerance_m: float = Field(default=0.02, gt=0.0)
    #: ...and only onto hands that are (nearly) still: never release a box into moving hands.
    #: 5 cm/s is postural sway and tremor; a deliberate reach is 10× faster. The speed is the
    #: line fit of :class:`~handover.planning.still_hands.StillHands` (``still``).
    deliver_max_hand_speed_m_s: float = Field(default=0.05, gt=0.0)
    #: ...and only once the location has averaged the hands for this long since they became
    #: still, so the box goes where the hands are, not where one sensor's wander put them a
    #: moment ago: as long as the still test's own window (``still.trend_window_s``), the span
    #: over which the hands were judged still. A 2 s mean leaves 0.61 of the fitted wander's
    #: σ (1 s: 0.78). 1.0 s before stop 20; 2 s was chosen after running 1, 2 and 3 s (README,
    #: Provenance).
    settle_s: float = Field(default=2.0, ge=0.0)
    #: How the still hands' location and speed are estimated (module still_hands).
    still: StillHandsParams = Field(default_factory=StillHandsParams)
    #: When the fusion lifts a delivery hold (``FusedHands.calibration_drift`` empties: a
    #: drift resolved by a refinement, or cleared), start the still hands' average again: the
    #: hands before were mapped with a calibration the fusion no longer uses, centimetres off.
    #: The delivery then waits ``settle_s`` more.
    restart_still_after_hold: bool = True
    resume_after_s: float = Field(default=0.1, ge=0.0)
    #: Tracking counts as lost only after this long untrackable: one frame whose weight dips
    #: under the threshold (1 % of clean frames per hand, by the choice of α) is not a loss.
    lose_after_s: float = Field(default=0.1, ge=0.0)
    #: ISO 10218-1 reduced speed for collaborative operation.
    max_speed_m_s: float = Field(default=0.25, gt=0.0)
    max_rotation_rad_s: float = Field(default=0.6, gt=0.0)
    #: Low-pass time constant on the desired location while the hands move (≈ 3 sensor
    #: frames); still hands are averaged instead (``still``).
    smoothing_s: float = Field(default=0.1, ge=0.0)
    #: Fused hands older than this (receive time) are not trackable.
    hands_timeout_s: float = Field(default=0.25, gt=0.0)
    #: Leader switches only when the other hand is this much more confident.
    leader_hysteresis: float = Field(default=0.1, ge=0.0, le=1.0)
    pickup_hold_s: float = Field(default=0.3, ge=0.0)
    release_s: float = Field(default=0.5, ge=0.0)
    #: Approach: drive until the hands' centre is this far in front of the base.
    approach_enabled: bool = True
    #: While approaching, the base goal is sent when it is set and repeated at this period
    #: (a lost command is made good; the base ignores a repeat of the goal it is driving to).
    base_command_period_s: float = Field(default=0.1, gt=0.0)
    hands_distance_m: float = Field(default=0.70, gt=0.0)
    max_approach_m: float = Field(default=3.0, gt=0.0)
    #: The approach starts once the hands' centre stays within steady_m for steady_s.
    steady_m: float = Field(default=0.03, gt=0.0)
    steady_s: float = Field(default=0.5, ge=0.0)
    #: The box comes in from the robot's side: first to a point clearance_m short of the
    #: location along k × d_xy (at the location's height), then in. Without it a palms-up box
    #: would sweep up through the receiver's hands.
    clearance_m: float = Field(default=0.15, ge=0.0)
    waypoint_tolerance_m: float = Field(default=0.03, gt=0.0)
    #: Algorithm 1's "return to base position" while tracking is lost: ``retreat`` backs off to
    #: the approach waypoint of the last location (the box clears the space around the hands
    #: and the sensors' sight lines without being swept back down through them); ``carry``
    #: goes all the way back to the carry pose.
    return_to: Literal["retreat", "carry"] = "retreat"
    #: How far the retreat also moves the box away from the hands vertically.
    retreat_vertical_m: float = Field(default=0.10, ge=0.0)
    #: Where the grippers can go with the box (robot frame): locations are clamped into it and
    #: a location outside it is reported. From Baxter's reach with the carry grasp.
    reach_min_m: tuple[float, float, float] = (0.45, -0.6, 0.1)
    reach_max_m: tuple[float, float, float] = (0.72, 0.6, 0.6)


@dataclass
class PlannerOutput:
    arm_target: ArmTarget | None
    base_command: BaseCommand | None
    status: PlannerStatus
    events: list[PlannerEvent] = field(default_factory=list)


def choose_leader(
    left_hand_confidence: float, right_hand_confidence: float, current: Side, hysteresis: float
) -> Side:
    """The arm on the side of the more confident hand leads.

    The receiver faces the robot, so their right hand is on the robot's left: "if the right
    hand had higher confidence, the left robotic manipulator is the leader" (paper III-E).
    """
    arm_for_right_hand: Side = "left"
    arm_for_left_hand: Side = "right"
    if right_hand_confidence > left_hand_confidence + (hysteresis if current != "left" else 0.0):
        return arm_for_right_hand
    if left_hand_confidence > right_hand_confidence + (hysteresis if current != "right" else 0.0):
        return arm_for_left_hand
    return current


def _best(weights: FloatArray) -> float:
    return float(np.max(weights)) if len(weights) else 0.0


class BoxUnset(ValueError):
    """The planner was given no box size (``PlannerParams.l_h_m`` / ``l_v_m``)."""


def require_box(params: PlannerParams) -> tuple[float, float]:
    """(l_h_m, l_v_m); :class:`BoxUnset` naming what is missing when either is None."""
    missing = [n for n in ("l_h_m", "l_v_m") if getattr(params, n) is None]
    if missing:
        raise BoxUnset(
            f"planner.{' and planner.'.join(missing)} not set: the box's size (l_h_m: the "
            "distance between the grippers, l_v_m: its height, in m). A real cell sets both "
            "in [planner]; a simulated one takes them from its scenario (sim_scenario)"
        )
    return float(params.l_h_m), float(params.l_v_m)  # type: ignore[arg-type]


class HandoverPlanner:
    def __init__(self, params: PlannerParams) -> None:
        self._l_h_m, self._l_v_m = require_box(params)
        self.p = params
        self.state: PlannerState = "initialise"
        self.state_since_ns = 0
        self.leader: Side = "left"
        self.grasp: Pose | None = None  # left_T_right, stored at pickup
        self.carry_leader: dict[Side, Pose] = {}
        self.cmd: dict[Side, Pose] | None = None  # rate-limited commanded poses
        self.smoothed: dict[Side, FloatArray] = {}
        self.location: HandoverLocation | None = None
        self.desired: dict[Side, Pose] = {}
        self.trackable_since_ns: int | None = None
        self.untrackable_since_ns: int | None = None
        self.grippers_closed = True
        self._seq = 0
        self._event_seq = 0
        self._base_goal_id = 0
        self._base_goal: tuple[float, float] | None = None
        self._base_cmd_seq = 0
        self._base_cmd_sent_ns: int | None = None
        self._steady: tuple[int, FloatArray] | None = None
        self._stage: Literal["waypoint", "final"] = "waypoint"
        self._closed_since_ns: int | None = None
        self._opened_since_ns: int | None = None
        self._last_ns: int | None = None
        self._mode: Literal["up", "down", "unknown"] = "unknown"
        self.delivery_error_m = float("inf")
        self.hands_speed_m_s = 0.0
        self._still = StillHands(params.still)
        self._err_hist: deque[tuple[int, float]] = deque()
        self._hands_silent = False
        self.reason = ""
        #: Sensors the fusion flags for calibration drift (delivery is held while any is).
        self.calibration_drift: tuple[str, ...] = ()

    @property
    def hands_silent(self) -> bool:
        """Perception is down (fused hands timed out, or the fusion is gone): the arm holds."""
        return self._hands_silent

    # -- transitions -------------------------------------------------------------------------
    def _go(self, now_ns: int, to: PlannerState, reason: str, events: list[PlannerEvent]) -> None:
        if to == self.state:
            return
        self._event_seq += 1
        events.append(
            PlannerEvent(
                seq=self._event_seq,
                stamp_ns=now_ns,
                from_state=self.state,
                to_state=to,
                reason=reason[:300],
            )
        )
        self.state = to
        self.state_since_ns = now_ns
        self.reason = reason

    def _note(self, now_ns: int, reason: str, events: list[PlannerEvent]) -> None:
        """An event without a transition (a hold and its end), with its reason."""
        self._event_seq += 1
        events.append(
            PlannerEvent(
                seq=self._event_seq,
                stamp_ns=now_ns,
                from_state=self.state,
                to_state=self.state,
                reason=reason[:300],
            )
        )
        self.reason = reason

    def _watch_drift(self, now_ns: int, hands: FusedHands | None, ev: list[PlannerEvent]) -> None:
        drift = tuple(hands.calibration_drift) if hands is not None else ()
        if drift == self.calibration_drift:
            return
        if drift:
            self._note(
                now_ns,
                f"delivery held: calibration drift flagged on {', '.join(drift)} (the fused "
                "hands may be centimetres off; recalibrate, or let online refinement resolve it)",
                ev,
            )
        else:
            restart = self.p.restart_still_after_hold
            if restart:
                self._still.reset()  # the hands it averaged were mapped with another calibration
            self._note(
                now_ns,
                "delivery hold lifted: the calibration agrees again, or a refinement resolved it"
                + ("; the still hands' average starts again" if restart else ""),
                ev,
            )
        self.calibration_drift = drift

    def abort(self, now_ns: int, reason: str) -> list[PlannerEvent]:
        ev: list[PlannerEvent] = []
        self._go(now_ns, "aborted", reason, ev)
        return ev

    # -- helpers ---------------------------------------------------------------------------
    def _trackable(
        self, now_ns: int, hands: FusedHands | None, hands_recv_ns: int | None
    ) -> tuple[bool, str]:
        if hands is None or hands_recv_ns is None:
            return False, "no fused hands yet"
        if now_ns - hands_recv_ns > self.p.hands_timeout_s * 1e9:
            return False, f"fused hands silent for {(now_ns - hands_recv_ns) / 1e9:.2f} s"
        if not hands.left.valid or not hands.right.valid:
            lost = [s for s, h in (("left", hands.left), ("right", hands.right)) if not h.valid]
            return False, f"{' and '.join(lost)} hand not trackable (best weight ≤ threshold)"
        mode = hands.left.palm_mode if hands.left.palm_mode == hands.right.palm_mode else "unknown"
        if mode == "unknown":
            return False, "palm mode unknown or hands disagree"
        return True, ""

    def _update_location(self, now_ns: int, hands: FusedHands) -> None:
        mode = hands.left.palm_mode
        assert mode in ("up", "down")
        self._mode = mode
        dt = 0.0 if self._last_ns is None else (now_ns - self._last_ns) / 1e9
        a = (
            1.0
            if self.p.smoothing_s <= 0 or not self.smoothed
            else min(dt / self.p.smoothing_s, 1.0)
        )
        sides: tuple[tuple[Side, HandEstimate], ...] = (
            ("left", hands.left),
            ("right", hands.right),
        )
        for side, est in sides:
            p = np.asarray(est.position_in_robot_m, dtype=np.float64)
            prev = self.smoothed.get(side)
            self.smoothed[side] = p if prev is None else prev + a * (p - prev)
        self._still.update(
            now_ns / 1e9,
            np.asarray(hands.left.position_in_robot_m, dtype=np.float64),
            np.asarray(hands.right.position_in_robot_m, dtype=np.float64),
        )
        self.hands_speed_m_s = self._still.speed_m_s
        if self._still.still and self._still.left_m is not None and self._still.right_m is not None:
            # still hands: the average since they stopped (the sensors' wander averaged away)
            self.smoothed["left"], self.smoothed["right"] = self._still.left_m, self._still.right_m
        self.location = compute_handover_location(
            self.smoothed["left"],
            self.smoothed["right"],
            mode,
            self._l_h_m,
            self._l_v_m,
            self.p.offset_m,
        )
        self.leader = choose_leader(
            _best(hands.left.weights),
            _best(hands.right.weights),
            self.leader,
            self.p.leader_hysteresis,
        )

    def _desired_leader_pose(self) -> Pose:
        """Leader gripper pose for the current location: the carry orientation yawed by d_xy."""
        assert self.location is not None and self.carry_leader
        carry = self.carry_leader[self.leader]
        lp = self.carry_leader["left"].translation_m
        rp = self.carry_leader["right"].translation_m
        carry_d = np.array([lp[0] - rp[0], lp[1] - rp[1], 0.0])
        carry_d /= max(float(np.linalg.norm(carry_d)), 1e-9)
        # Both yaws are about the vertical, so they compose by difference.
        yaw = yaw_of_direction(self.location.d_xy) - yaw_of_direction(carry_d)
        c, s = np.cos(yaw), np.sin(yaw)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        rot = Rz @ wxyz_to_matrix(carry.wxyz)
        pos = (
            self.location.left_gripper_in_robot_m
            if self.leader == "left"
            else self.location.right_gripper_in_robot_m
        )
        pos = np.clip(pos, self.p.reach_min_m, self.p.reach_max_m)
        return Pose(pos, matrix_to_wxyz(rot))

    def _retreat_pose(self) -> Pose:
        """Back off from the last location: to its approach waypoint (towards the robot) and
        away from the hands vertically (down when the box goes under them, up when over them),
        which clears the space around the hands and the sensors' sight lines to them."""
        assert self.location is not None
        final = self._desired_leader_pose()
        toward_robot = np.array([-self.location.d_xy[1], self.location.d_xy[0], 0.0])  # k × d_xy
        away = -1.0 if self.location.mode == "down" else 1.0
        pos = np.clip(
            final.translation_m
            + toward_robot * self.p.clearance_m
            + np.array([0.0, 0.0, away * self.p.retreat_vertical_m]),
            self.p.reach_min_m,
            self.p.reach_max_m,
        )
        return Pose(pos, final.wxyz)

    def _both(self, leader_pose: Pose) -> dict[Side, Pose]:
        assert self.grasp is not None
        follower = follower_pose(leader_pose, self.grasp, self.leader)
        fp = Pose.from_se3(follower)
        return (
            {"left": leader_pose, "right": fp}
            if self.leader == "left"
            else {"left": fp, "right": leader_pose}
        )

    def _limited_step(self, now_ns: int, goal: Pose) -> dict[Side, Pose]:
        """Both commanded poses, moved from the last ones toward ``goal`` (the leader's), with
        neither gripper faster than the speed limits: when the leader turns, the follower swings
        around it on a longer path, so the follower's displacement can set the step."""
        dt = 0.0 if self._last_ns is None else min((now_ns - self._last_ns) / 1e9, 0.1)
        assert self.cmd is not None
        cur = self.cmd[self.leader]
        follower: Side = "right" if self.leader == "left" else "left"
        step = self.p.max_speed_m_s * dt
        dist = float(np.linalg.norm(goal.translation_m - cur.translation_m))
        ang = cur.angle_to_rad(goal)
        frac = 1.0
        if dist > step:
            frac = step / dist
        if ang > self.p.max_rotation_rad_s * dt:
            frac = min(frac, self.p.max_rotation_rad_s * dt / ang)
        both = self._both(_interpolate(cur, goal, frac))
        for _ in range(4):  # the follower's path is an arc: shrink until its chord fits
            moved = both[follower].distance_to_m(self.cmd[follower])
            if not moved > step * (1.0 - 1e-6) or step <= 0.0:
                break
            frac *= step * (1.0 - 1e-6) / moved
            both = self._both(_interpolate(cur, goal, frac))
        return both

    # -- the step --------------------------------------------------------------------------
    def step(
        self,
        now_ns: int,
        hands: FusedHands | None,
        hands_recv_ns: int | None,
        arm: ArmState | None,
        base: BaseState | None,
        *,
        perception_up: bool = True,
    ) -> PlannerOutput:
        """One planner tick.

        ``perception_up=False`` says the fusion is known to be gone (its liveliness token
        vanished): the hands are then treated as silent at once, without waiting for
        ``hands_timeout_s``, so the arm freezes within one tick of the loss being seen.
        """
        ev: list[PlannerEvent] = []
        base_cmd: BaseCommand | None = None
        if perception_up and hands is not None:
            self._watch_drift(now_ns, hands, ev)
        if perception_up:
            raw_ok, why = self._trackable(now_ns, hands, hands_recv_ns)
        else:
            raw_ok, why = False, "fusion service gone"
        self._hands_silent = not perception_up or (
            hands_recv_ns is not None and now_ns - hands_recv_ns > self.p.hands_timeout_s * 1e9
        )
        if raw_ok:
            self.untrackable_since_ns = None
            if self.trackable_since_ns is None:
                self.trackable_since_ns = now_ns
        else:
            self.trackable_since_ns = None
            if self.untrackable_since_ns is None:
                self.untrackable_since_ns = now_ns
        lost = (
            not raw_ok
            and self.untrackable_since_ns is not None
            and now_ns - self.untrackable_since_ns >= self.p.lose_after_s * 1e9
        )
        trackable = raw_ok
        if trackable and hands is not None:
            self._update_location(now_ns, hands)

        st = self.state
        if st == "initialise":
            if arm is not None:
                self._go(now_ns, "pick_up", "arm controller is up", ev)
        elif st == "pick_up":
            self.grippers_closed = True
            if arm is not None and arm.left.gripper_closed and arm.right.gripper_closed:
                if self._closed_since_ns is None:
                    self._closed_since_ns = now_ns
                if now_ns - self._closed_since_ns >= self.p.pickup_hold_s * 1e9:
                    lp, rp = arm.left.pose.to_pose(), arm.right.pose.to_pose()
                    self.grasp = build_grasp_transform(lp.to_se3(), rp.to_se3())
                    self.carry_leader = {"left": lp, "right": rp}
                    self.cmd = {"left": lp, "right": rp}
                    self.leader = "left"
                    self._go(
                        now_ns,
                        "approach" if self.p.approach_enabled else "track",
                        "box grasped; grasp transform stored",
                        ev,
                    )
            else:
                self._closed_since_ns = None
        elif st == "approach":
            base_cmd = self._approach(now_ns, hands, trackable, base, ev)
        elif st in ("track", "return_to_base"):
            resume = (
                self.trackable_since_ns is not None
                and now_ns - self.trackable_since_ns >= self.p.resume_after_s * 1e9
            )
            if st == "track" and lost:
                self._go(now_ns, "return_to_base", why, ev)
            elif st == "return_to_base" and resume:
                self._go(now_ns, "track", "both hands trackable again", ev)
        elif st == "deliver":
            self.grippers_closed = False
            self._go(now_ns, "release", "grippers opening", ev)
        elif st == "release":
            self.grippers_closed = False
            opened = (
                arm is not None and not arm.left.gripper_closed and not arm.right.gripper_closed
            )
            if not opened:
                self._opened_since_ns = None
            elif self._opened_since_ns is None:
                self._opened_since_ns = now_ns
            if (
                opened
                and self._opened_since_ns is not None
                and now_ns - self._opened_since_ns >= self.p.release_s * 1e9
            ):
                self._go(now_ns, "done", "box released", ev)

        target = self._arm_target(now_ns, arm, ev)
        if target is not None and hands is not None:
            target = target.model_copy(
                update={"source_stamp_ns": hands.stamp_ns, "source_recv_ns": hands_recv_ns or 0}
            )
        self._last_ns = now_ns
        self._seq += 1
        status = self._status(now_ns, hands)
        return PlannerOutput(target, base_cmd, status, ev)

    def _approach(
        self,
        now_ns: int,
        hands: FusedHands | None,
        trackable: bool,
        base: BaseState | None,
        ev: list[PlannerEvent],
    ) -> BaseCommand | None:
        if self._base_goal is None:
            if not trackable or self.location is None:
                self._steady = None
                return None  # wait until the receiver is seen
            # ...and holds the hands still (a goal taken from moving hands would be wrong)
            c = self.location.hands_centre_in_robot_m
            if self._steady is None or float(np.linalg.norm(c - self._steady[1])) > self.p.steady_m:
                self._steady = (now_ns, c.copy())
                return None
            if now_ns - self._steady[0] < self.p.steady_s * 1e9:
                return None
            dx = float(c[0]) - self.p.hands_distance_m
            dy = 0.0
            if abs(dx) > self.p.max_approach_m:
                self._go(now_ns, "aborted", f"receiver {dx:.2f} m away: beyond max_approach_m", ev)
                return None
            self._base_goal_id += 1
            self._base_goal = (max(dx, 0.0), dy)
            self._base_cmd_sent_ns = None  # a new goal goes out at once
        if base is not None and base.goal_reached_id == self._base_goal_id and not base.moving:
            self._go(now_ns, "track", f"base arrived ({self._base_goal[0]:.2f} m)", ev)
            self.smoothed.clear()  # the robot frame moved with the base
            self._still.reset()
            return None
        sent = self._base_cmd_sent_ns
        if sent is not None and now_ns - sent < self.p.base_command_period_s * 1e9:
            return None  # sent recently: the next repeat is due later
        self._base_cmd_sent_ns = now_ns
        self._base_cmd_seq += 1
        return BaseCommand(
            seq=self._base_cmd_seq,
            stamp_ns=now_ns,
            mode="goto",
            goal_id=self._base_goal_id,
            displacement_m=np.array(self._base_goal, dtype=np.float64),
        )

    def _arm_target(
        self, now_ns: int, arm: ArmState | None, ev: list[PlannerEvent]
    ) -> ArmTarget | None:
        if self.grasp is None or self.cmd is None:
            if arm is None:
                return None
            # before the grasp: hold where the arms are, grippers as commanded
            return ArmTarget(
                seq=self._seq,
                stamp_ns=now_ns,
                mode="hold",
                left=arm.left.pose,
                right=arm.right.pose,
                leader=self.leader,
                gripper_left_closed=self.grippers_closed,
                gripper_right_closed=self.grippers_closed,
            )
        st = self.state
        final: Pose | None = None
        if self._hands_silent and st in ("track", "return_to_base"):
            # Perception is down (not just the hands hidden): freeze where we are until it is
            # back, rather than moving on stale information.
            self.cmd = self._both(self.cmd[self.leader])
            return ArmTarget.trusted(
                seq=self._seq,
                stamp_ns=now_ns,
                mode="track",
                left=PoseTarget.from_pose(self.cmd["left"]),
                right=PoseTarget.from_pose(self.cmd["right"]),
                leader=self.leader,
                gripper_left_closed=self.grippers_closed,
                gripper_right_closed=self.grippers_closed,
            )
        if st == "track" and self.location is not None:
            final = self._desired_leader_pose()
            goal = final
            if self._stage == "waypoint":
                toward_robot = np.array(
                    [-self.location.d_xy[1], self.location.d_xy[0], 0.0]
                )  # k × d_xy
                goal = Pose(
                    final.translation_m + toward_robot * self.p.clearance_m,
                    final.wxyz,
                )
                if self.cmd[self.leader].distance_to_m(goal) < self.p.waypoint_tolerance_m:
                    self._stage = "final"
                    goal = final
        elif st in ("deliver", "release", "done", "aborted"):
            goal = self.cmd[self.leader]  # hold where we are
        elif st == "return_to_base" and self.p.return_to == "retreat" and self.location is not None:
            goal = self._retreat_pose()
        else:
            goal = self.carry_leader[self.leader]
        # Rate-limit the leader from its own last command, then derive the follower: a leader
        # switch continues from poses that were already consistent, so nothing jumps.
        self.cmd = self._limited_step(now_ns, goal)
        if st != "track":
            self._stage = "waypoint"  # coming back after a loss: approach from the front again
        if final is not None:
            desired = self._both(final)
            self.desired = desired
            if arm is not None:
                err = max(
                    arm.left.pose.to_pose().distance_to_m(desired["left"]),
                    arm.right.pose.to_pose().distance_to_m(desired["right"]),
                )
                self.delivery_error_m = err
                settled = self._still.still_for_s(now_ns / 1e9)
                # the box is *at* the location: the commanded pose has arrived (the rate limit
                # has nothing left to do) and the grippers have stopped closing in on it (the
                # error fell by under 1 mm in the last 0.1 s): what remains, the controller
                # holds; releasing while they still converge would leave the box short
                self._err_hist.append((now_ns, err))
                while self._err_hist and now_ns - self._err_hist[0][0] > 100_000_000:
                    self._err_hist.popleft()
                converging = self._err_hist[0][1] - err > 1e-3 or len(self._err_hist) < 5
                arrived = self.cmd[self.leader].distance_to_m(final) < 1e-3 and not converging
                if (
                    err < self.p.deliver_tolerance_m
                    and arrived
                    and self.hands_speed_m_s < self.p.deliver_max_hand_speed_m_s
                    and settled >= self.p.settle_s
                    and not self.calibration_drift
                ):
                    self._go(
                        now_ns,
                        "deliver",
                        f"both grippers within {err * 100:.1f} cm, hands "
                        f"moving {self.hands_speed_m_s * 100:.1f} cm/s, still for {settled:.1f} s",
                        ev,
                    )
        return ArmTarget.trusted(
            seq=self._seq,
            stamp_ns=now_ns,
            mode="track",
            left=PoseTarget.from_pose(self.cmd["left"]),
            right=PoseTarget.from_pose(self.cmd["right"]),
            leader=self.leader,
            gripper_left_closed=self.grippers_closed,
            gripper_right_closed=self.grippers_closed,
        )

    def _status(self, now_ns: int, hands: FusedHands | None) -> PlannerStatus:
        loc = self.location
        zero = np.zeros(3)
        return PlannerStatus.trusted(
            seq=self._seq,
            stamp_ns=now_ns,
            state=self.state,
            state_since_ns=self.state_since_ns,
            leader=self.leader,
            palm_mode=self._mode,
            trackable_left=bool(hands is not None and hands.left.valid),
            trackable_right=bool(hands is not None and hands.right.valid),
            location_left_m=np.clip(loc.left_gripper_in_robot_m, -19, 19) if loc else zero,
            location_right_m=np.clip(loc.right_gripper_in_robot_m, -19, 19) if loc else zero,
            delivery_error_m=self.delivery_error_m if np.isfinite(self.delivery_error_m) else 1e9,
            reason=self.reason,
            calibration_drift=self.calibration_drift,
        )


def _interpolate(a: Pose, b: Pose, frac: float) -> Pose:
    if frac >= 1.0:
        return b
    pos = a.translation_m + frac * (b.translation_m - a.translation_m)
    return Pose(pos, slerp_wxyz(a.wxyz, b.wxyz, frac))
