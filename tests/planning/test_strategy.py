"""Algorithm 1 as a state machine, driven by synthetic fused hands, arm and base states."""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
import pytest

from handover.msgs import (
    ArmSideState,
    ArmState,
    ArmTarget,
    BaseState,
    FusedHands,
    HandEstimate,
    PlannerEvent,
    PoseTarget,
)
from handover.planning.strategy import HandoverPlanner, PlannerOutput, PlannerParams, choose_leader
from handover.robot.leader_follower import compute_grasp_deviation
from handover.spatial import Pose
from tests.helpers import planner_params

MS = 1_000_000
Q_DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # gripper z pointing down
CARRY_L = np.array([0.45, 0.225, 0.275])
CARRY_R = np.array([0.45, -0.225, 0.275])
LEFT_HAND = np.array([0.7, -0.15, 0.4])
RIGHT_HAND = np.array([0.7, 0.15, 0.4])
# palms down, eq. 12-17 with l_h 0.45, o = (−0.1, 0, 0): the robot's left gripper goes here
DESIRED_L = np.array([0.6, 0.225, 0.4])
DESIRED_R = np.array([0.6, -0.225, 0.4])


# -- message builders -----------------------------------------------------------------------------


def pose(p, q=Q_DOWN) -> PoseTarget:
    return PoseTarget(
        position_in_robot_m=np.asarray(p, dtype=np.float64),
        orientation_in_robot_wxyz=np.asarray(q, dtype=np.float64),
    )


def arm_state(
    left=CARRY_L,
    right=CARRY_R,
    closed: bool = True,
    closed_right: bool | None = None,
    ql=Q_DOWN,
    qr=Q_DOWN,
) -> ArmState:
    cr = closed if closed_right is None else closed_right

    def side(p, q, c: bool) -> ArmSideState:
        return ArmSideState(
            pose=pose(p, q),
            target=pose(p, q),
            position_error_m=0.0,
            orientation_error_rad=0.0,
            gripper_closed=c,
        )

    z = np.zeros(14)
    return ArmState(
        seq=0,
        stamp_ns=0,
        status="ok",
        q_rad=z,
        dq_rad_s=z,
        tau_nm=z,
        left=side(left, ql, closed),
        right=side(right, qr, cr),
        leader="left",
    )


def estimate(p, w: float, mode: str, valid: bool | None) -> HandEstimate:
    return HandEstimate(
        position_in_robot_m=np.asarray(p, dtype=np.float64),
        weights=np.array([w, 0.0]),
        occluded=np.array([False, True]),
        stale=np.array([False, False]),
        palm_mode=mode,
        valid=(w > 0.5) if valid is None else valid,
    )


def fused(
    t_ns: int,
    left=LEFT_HAND,
    right=RIGHT_HAND,
    wl: float = 0.9,
    wr: float = 0.9,
    mode: str = "down",
    mode_right: str | None = None,
    valid_left: bool | None = None,
    valid_right: bool | None = None,
) -> FusedHands:
    return FusedHands(
        seq=1,
        stamp_ns=t_ns,
        host_time_ns=t_ns,
        method="weighted",
        sensor_ids=("top", "bottom"),
        left=estimate(left, wl, mode, valid_left),
        right=estimate(right, wr, mode_right or mode, valid_right),
    )


def base_state(reached: int = 0, moving: bool = False) -> BaseState:
    return BaseState(
        seq=1, stamp_ns=0, pose_in_world=np.zeros(3), moving=moving, goal_reached_id=reached
    )


@dataclass
class Rig:
    """Steps the planner at 100 Hz on a simulated clock and records what it says."""

    params: PlannerParams = field(default_factory=planner_params)
    t: int = 0
    events: list[PlannerEvent] = field(default_factory=list)
    targets: list[tuple[int, ArmTarget]] = field(default_factory=list)
    hands: FusedHands | None = None
    hands_recv: int | None = None
    perception_up: bool = True

    def __post_init__(self) -> None:
        self.planner = HandoverPlanner(self.params)

    @property
    def state(self) -> str:
        return self.planner.state

    def step(
        self,
        hands: FusedHands | None = None,
        arm: ArmState | None = None,
        base: BaseState | None = None,
        dt_ms: float = 10.0,
    ) -> PlannerOutput:
        if hands is not None:
            self.hands, self.hands_recv = hands, self.t
        out = self.planner.step(
            self.t, self.hands, self.hands_recv, arm, base, perception_up=self.perception_up
        )
        self.events.extend(out.events)
        if out.arm_target is not None:
            self.targets.append((self.t, out.arm_target))
        self.t += int(dt_ms * MS)
        return out

    def run(self, seconds: float, **kw) -> PlannerOutput:
        """Step for ``seconds`` with fresh hands each step (``hand_kw`` as for ``fused``)."""
        hand_kw = kw.pop("hand_kw", {})
        out = None
        for _ in range(round(seconds * 100)):
            out = self.step(fused(self.t, **hand_kw) if hand_kw is not None else None, **kw)
        assert out is not None
        return out

    def to_track(self, **hand_kw) -> None:
        """initialise → pick_up → track (approach disabled), hands seen all along."""
        assert not self.params.approach_enabled
        self.step(fused(self.t, **hand_kw), arm_state())
        assert self.state == "pick_up"
        while self.state == "pick_up":
            self.step(fused(self.t, **hand_kw), arm_state())
        assert self.state == "track"


def rig(**kw) -> Rig:
    return Rig(planner_params(approach_enabled=False, **kw))


def gp(p: PoseTarget) -> Pose:
    return p.to_pose()


def at_desired(r: Rig, **kw) -> ArmState:
    d = r.planner.desired
    return arm_state(
        d["left"].translation_m,
        d["right"].translation_m,
        ql=d["left"].wxyz,
        qr=d["right"].wxyz,
        **kw,
    )


def until_delivered(r: Rig, seconds: float = 5.0) -> None:
    """Arms on the desired poses, hands still: step until the planner lets go of ``track``
    (the hands must be still for ``settle_s`` and the grippers done converging)."""
    for _ in range(round(seconds * 100)):
        if r.state != "track":
            return
        r.step(fused(r.t), at_desired(r))


# -- the whole sequence ---------------------------------------------------------------------------


def test_full_sequence_every_transition_is_an_event_with_a_reason() -> None:
    r = Rig(planner_params())
    far = {"left": LEFT_HAND + np.array([0.8, 0, 0]), "right": RIGHT_HAND + np.array([0.8, 0, 0])}
    assert r.step(None, None).events == []  # no arm controller yet
    assert r.state == "initialise"
    r.step(None, arm_state())
    assert r.state == "pick_up"
    r.run(0.35, arm=arm_state(), hand_kw=None)
    assert r.state == "approach"
    goals = []
    for _ in range(100):
        out = r.step(fused(r.t, **far), arm_state(), base_state(0, moving=bool(goals)))
        if out.base_command is not None:
            goals.append(out.base_command)
    assert goals, "the approach never commanded the base"
    assert {g.goal_id for g in goals} == {1} and goals[0].mode == "goto"
    np.testing.assert_allclose(goals[0].displacement_m, [1.5 - 0.70, 0.0], atol=1e-12)
    # one goal, repeated every base_command_period_s, each message its own sequence number
    assert [g.seq for g in goals] == list(range(1, len(goals) + 1)) and len(goals) > 2
    gaps_s = np.diff([g.stamp_ns for g in goals]) / 1e9
    assert (gaps_s >= planner_params().base_command_period_s - 1e-9).all()
    assert (gaps_s < planner_params().base_command_period_s + 0.011).all()  # one 10 ms step
    assert r.state == "approach"  # still driving
    r.step(fused(r.t, **far), arm_state(), base_state(1, moving=True))
    assert r.state == "approach"  # goal reached but still moving
    r.step(fused(r.t), arm_state(), base_state(1, moving=False))
    assert r.state == "track"
    r.run(0.5, arm=arm_state())
    r.run(0.15, arm=arm_state(), hand_kw={"valid_left": False})
    assert r.state == "return_to_base"
    r.run(0.15, arm=arm_state())
    assert r.state == "track"
    r.run(0.2, arm=arm_state())
    until_delivered(r)
    assert r.state == "deliver"
    out = r.step(fused(r.t), at_desired(r))
    assert r.state == "release"
    assert out.arm_target is not None and not out.arm_target.gripper_left_closed
    assert not out.arm_target.gripper_right_closed
    for _ in range(60):
        r.step(fused(r.t), at_desired(r, closed=False))
    assert r.state == "done"

    chain = [(e.from_state, e.to_state) for e in r.events]
    assert chain == [
        ("initialise", "pick_up"),
        ("pick_up", "approach"),
        ("approach", "track"),
        ("track", "return_to_base"),
        ("return_to_base", "track"),
        ("track", "deliver"),
        ("deliver", "release"),
        ("release", "done"),
    ]
    assert [e.seq for e in r.events] == list(range(1, len(r.events) + 1))
    assert all(e.reason for e in r.events)
    reasons = [e.reason for e in r.events]
    assert reasons[0] == "arm controller is up"
    assert "grasp transform stored" in reasons[1]
    assert reasons[2] == "base arrived (0.80 m)"
    assert reasons[3].startswith("left hand not trackable")
    assert reasons[4] == "both hands trackable again"
    assert reasons[5].startswith("both grippers within") and "still for" in reasons[5]
    assert reasons[6] == "grippers opening" and reasons[7] == "box released"
    stamps = [e.stamp_ns for e in r.events]
    assert stamps == sorted(stamps)


# -- initialise and pick-up -----------------------------------------------------------------------


def test_before_the_grasp_targets_hold_the_arms_where_they_are() -> None:
    r = rig()
    assert r.step(None, None).arm_target is None
    out = r.step(None, arm_state())
    assert out.arm_target is not None and out.arm_target.mode == "hold"
    np.testing.assert_array_equal(out.arm_target.left.position_in_robot_m, CARRY_L)
    assert out.arm_target.gripper_left_closed and out.arm_target.gripper_right_closed


def test_pickup_needs_both_grippers_closed_for_pickup_hold() -> None:
    r = rig(pickup_hold_s=0.3)
    r.step(None, arm_state())
    r.run(0.5, arm=arm_state(closed_right=False), hand_kw=None)
    assert r.state == "pick_up"
    t_closed = r.t
    r.run(0.2, arm=arm_state(), hand_kw=None)
    r.step(None, arm_state(closed=False))  # a glitch restarts the hold
    r.run(0.29, arm=arm_state(), hand_kw=None)
    assert r.state == "pick_up"
    r.run(0.02, arm=arm_state(), hand_kw=None)
    assert r.state == "track"
    assert r.events[-1].stamp_ns >= t_closed + 0.5 * 1e9
    g = r.planner.grasp
    assert g is not None and float(np.linalg.norm(g.translation_m)) == pytest.approx(0.45)
    # right gripper in the left gripper's frame: Rᵀ (p_r − p_l), R = 180° about x (y → −y)
    np.testing.assert_allclose(g.translation_m, [0.0, 0.45, 0.0], atol=1e-12)


def test_pickup_hold_counts_from_grippers_first_seen_closed_at_time_zero() -> None:
    p = HandoverPlanner(planner_params(approach_enabled=False, pickup_hold_s=0.3))
    p.step(0, None, None, arm_state(), None)  # initialise → pick_up
    p.step(0, None, None, arm_state(), None)  # same instant: grippers closed since t = 0
    p.step(100 * MS, None, None, arm_state(), None)
    p.step(300 * MS, None, None, arm_state(), None)
    assert p.state == "track"  # closed for 0.3 s


# -- approach -------------------------------------------------------------------------------------


def _to_approach(r: Rig) -> None:
    r.step(None, arm_state())
    r.run(0.35, arm=arm_state(), hand_kw=None)
    assert r.state == "approach"


def test_approach_waits_for_steady_trackable_hands() -> None:
    r = Rig(planner_params(steady_s=0.5, steady_m=0.03))
    _to_approach(r)
    far = {"left": LEFT_HAND + np.array([0.6, 0, 0]), "right": RIGHT_HAND + np.array([0.6, 0, 0])}
    # not trackable: nothing
    for _ in range(100):
        assert r.step(fused(r.t, **far, valid_right=False), arm_state()).base_command is None
    # hands moving 5 cm every 0.3 s: never steady
    for k in range(150):
        shift = np.array([0.0, 0.05 * (k // 30), 0.0])
        out = r.step(fused(r.t, left=far["left"] + shift, right=far["right"] + shift), arm_state())
        assert out.base_command is None
    # steady: the goal comes once the smoothed centre has stayed within 3 cm for 0.5 s
    first = None
    for _ in range(100):
        out = r.step(fused(r.t, **far), arm_state(), base_state())
        if out.base_command is not None and first is None:
            first = out.base_command
    assert first is not None
    np.testing.assert_allclose(first.displacement_m, [1.3 - 0.7, 0.0], atol=1e-3)


@pytest.mark.parametrize(("mode_left", "mode_right"), [("down", "up"), ("unknown", "unknown")])
def test_palm_mode_unknown_or_disagreeing_is_not_trackable(mode_left: str, mode_right: str) -> None:
    r = Rig(planner_params())
    _to_approach(r)
    for _ in range(150):
        out = r.step(fused(r.t, mode=mode_left, mode_right=mode_right), arm_state(), base_state())
        assert out.base_command is None
    assert r.planner.location is None  # never trackable, so no location was ever computed
    assert out.status.trackable_left and out.status.trackable_right  # each hand itself is valid


def test_approach_aborts_beyond_max_approach() -> None:
    r = Rig(planner_params(max_approach_m=3.0))
    _to_approach(r)
    far = {"left": LEFT_HAND + np.array([3.5, 0, 0]), "right": RIGHT_HAND + np.array([3.5, 0, 0])}
    r.run(1.0, arm=arm_state(), base=base_state(), hand_kw=far)
    assert r.state == "aborted"
    assert "beyond max_approach_m" in r.events[-1].reason


def test_receiver_already_close_gives_a_zero_displacement() -> None:
    r = Rig(planner_params())
    _to_approach(r)
    out = None
    for _ in range(80):
        o = r.step(
            fused(r.t, left=LEFT_HAND - [0.2, 0, 0], right=RIGHT_HAND - [0.2, 0, 0]),
            arm_state(),
            base_state(),
        )
        out = out or o.base_command
    assert out is not None
    np.testing.assert_array_equal(out.displacement_m, [0.0, 0.0])


# -- tracking loss and resume ---------------------------------------------------------------------


def test_short_invalid_sample_does_not_trigger_return_but_a_loss_does() -> None:
    r = rig(lose_after_s=0.1)
    r.to_track()
    r.run(0.3, arm=arm_state())
    r.run(0.09, arm=arm_state(), hand_kw={"valid_right": False})  # 9 invalid steps: 80 ms
    assert r.state == "track"
    r.run(0.05, arm=arm_state())
    t_lost = r.t
    r.run(0.10, arm=arm_state(), hand_kw={"valid_left": False})  # 0 .. 90 ms untrackable
    assert r.state == "track"
    r.step(fused(r.t, valid_left=False), arm_state())  # 100 ms
    assert r.state == "return_to_base"
    ev = r.events[-1]
    assert ev.stamp_ns == t_lost + 100 * MS
    assert ev.reason.startswith("left hand not trackable")


def test_return_to_base_resumes_after_resume_after() -> None:
    r = rig(resume_after_s=0.1)
    r.to_track()
    r.run(0.2, arm=arm_state(), hand_kw={"valid_right": False})
    assert r.state == "return_to_base"
    r.run(0.1, arm=arm_state())  # 0 .. 90 ms trackable
    assert r.state == "return_to_base"
    r.step(fused(r.t), arm_state())
    assert r.state == "track"


def test_palm_disagreement_while_tracking_sends_the_box_back() -> None:
    r = rig()
    r.to_track()
    r.run(0.2, arm=arm_state(), hand_kw={"mode": "down", "mode_right": "up"})
    assert r.state == "return_to_base"
    assert r.events[-1].reason == "palm mode unknown or hands disagree"


# -- delivery -------------------------------------------------------------------------------------


def test_desired_poses_are_eq_16_for_the_leader_and_the_grasp_for_the_follower() -> None:
    r = rig()
    r.to_track()
    r.run(0.5, arm=arm_state())
    d = r.planner.desired
    np.testing.assert_allclose(d["left"].translation_m, DESIRED_L, atol=1e-9)
    np.testing.assert_allclose(d["right"].translation_m, DESIRED_R, atol=1e-9)


def test_deliver_needs_both_grippers_within_tolerance() -> None:
    r = rig(deliver_tolerance_m=0.02, settle_s=0.0)
    r.to_track()
    r.run(0.5, arm=arm_state())
    d = r.planner.desired
    off = arm_state(d["left"].translation_m, d["right"].translation_m + np.array([0.0, 0.0, 0.025]))
    r.run(0.3, arm=off)
    assert r.state == "track"
    near = arm_state(
        d["left"].translation_m + np.array([0.01, 0.01, 0.0]),
        d["right"].translation_m + np.array([0.0, 0.0, -0.015]),
    )
    for _ in range(300):  # until the rate-limited command arrives and the grippers hold
        if r.state == "track":
            r.step(fused(r.t), near)
    assert r.state == "deliver"
    assert r.events[-1].reason.startswith("both grippers within 1.5 cm")


def test_no_delivery_before_the_hands_were_still_for_settle_s() -> None:
    r = rig(settle_s=1.0)
    r.to_track()
    r.run(0.3, arm=arm_state())
    for _ in range(400):
        r.step(fused(r.t), at_desired(r))
        if r.state != "track":
            break
        settled = r.planner._still.still_for_s(r.t / 1e9)
        assert settled < 1.0 + 0.02, "still tracking though settled and at the location"
    assert r.state == "deliver"
    assert r.planner._still.still_for_s(r.events[-1].stamp_ns / 1e9) >= 1.0


def test_no_delivery_while_the_grippers_still_close_in() -> None:
    r = rig(settle_s=0.0)
    r.to_track()
    r.run(2.0, arm=arm_state())
    d = r.planner.desired
    for k in range(15):  # 1.5 cm → 0.1 cm away, closing in by 1 mm per tick
        off = np.array([0.0, 0.0, 0.015 - 0.001 * k])
        r.step(
            fused(r.t),
            arm_state(d["left"].translation_m + off, d["right"].translation_m + off),
        )
        assert r.state == "track", k
    for _ in range(12):  # now they hold still there
        if r.state == "track":
            r.step(
                fused(r.t),
                arm_state(d["left"].translation_m + off, d["right"].translation_m + off),
            )
    assert r.state == "deliver"


def test_still_hands_are_averaged_into_the_location() -> None:
    """Hands wandering ±1 cm around still positions: the location sits on the mean."""
    r = rig()
    r.to_track()
    rng = np.random.default_rng(0)
    for _ in range(250):
        wl, wr = rng.normal(0.0, 0.01, 3), rng.normal(0.0, 0.01, 3)
        r.step(fused(r.t, left=LEFT_HAND + wl, right=RIGHT_HAND + wr), arm_state())
    assert r.planner._still.still
    np.testing.assert_allclose(r.planner.smoothed["left"], LEFT_HAND, atol=0.004)
    np.testing.assert_allclose(r.planner.smoothed["right"], RIGHT_HAND, atol=0.004)


def test_no_delivery_onto_moving_hands() -> None:
    r = rig(deliver_max_hand_speed_m_s=0.05)
    r.to_track()
    r.run(0.5, arm=arm_state())
    # hands drifting at 0.2 m/s for the speed's whole line-fit window and a bit; from 0.5 s on
    # the arm is right there
    n = round((r.planner.p.still.trend_window_s + 0.5) * 100)
    for k in range(n):
        shift = np.array([0.0, 0.002 * k, 0.0])
        arm = arm_state() if k < 50 else at_desired(r)
        r.step(fused(r.t, left=LEFT_HAND + shift, right=RIGHT_HAND + shift), arm)
        assert r.state == "track"
    assert r.planner.delivery_error_m < 0.02
    assert r.planner.hands_speed_m_s == pytest.approx(0.2, rel=0.05)
    stop = np.array([0.0, 0.002 * n, 0.0])
    for _ in range(400):
        r.step(fused(r.t, left=LEFT_HAND + stop, right=RIGHT_HAND + stop), at_desired(r))
        if r.state != "track":
            break
    assert r.state == "deliver"
    assert r.planner.hands_speed_m_s < 0.05


def test_release_lasts_release_s_and_needs_open_grippers() -> None:
    r = rig(release_s=0.5)
    r.to_track()
    r.run(0.3, arm=arm_state())
    until_delivered(r)
    r.step(fused(r.t), at_desired(r))
    assert r.state == "release"
    t_release = r.events[-1].stamp_ns
    r.run(1.0, arm=at_desired(r))  # grippers still reported closed
    assert r.state == "release"
    while r.state == "release":
        r.step(fused(r.t), at_desired(r, closed=False))
    assert r.events[-1].to_state == "done"
    assert r.events[-1].stamp_ns >= t_release + 0.5 * 1e9


def test_done_needs_grippers_reported_open_for_release_s() -> None:
    r = rig(release_s=0.5)
    r.to_track()
    r.run(0.3, arm=arm_state())
    until_delivered(r)
    r.step(fused(r.t), at_desired(r))
    assert r.state == "release"
    r.run(0.46, arm=at_desired(r))  # closed for the first 0.46 s of release
    t_open = r.t
    while r.state == "release" and r.t < t_open + 2_000_000_000:
        r.step(fused(r.t), at_desired(r, closed=False))
    assert r.events[-1].stamp_ns >= t_open + 0.5 * 1e9


# -- leader choice --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("left_conf", "right_conf", "current", "expected"),
    [
        (0.5, 0.9, "right", "left"),  # right hand more confident → left arm leads
        (0.9, 0.5, "left", "right"),
        (0.55, 0.5, "left", "left"),  # not by the hysteresis margin (0.1): keep
        (0.65, 0.5, "left", "right"),
        (0.5, 0.55, "right", "right"),
        (0.5, 0.65, "right", "left"),
        (0.5, 0.55, "left", "left"),  # already left: a small lead of the right hand keeps it
        (0.55, 0.5, "right", "right"),
        (0.7, 0.7, "left", "left"),
        (0.7, 0.7, "right", "right"),
    ],
)
def test_choose_leader_hand_computed(
    left_conf: float, right_conf: float, current: str, expected: str
) -> None:
    assert choose_leader(left_conf, right_conf, current, 0.1) == expected  # type: ignore[arg-type]


def test_leader_follows_the_more_confident_hand_while_tracking() -> None:
    r = rig()
    r.to_track()
    r.run(0.2, arm=arm_state(), hand_kw={"wl": 0.6, "wr": 0.95})
    assert r.planner.leader == "left"
    r.run(0.2, arm=arm_state(), hand_kw={"wl": 0.95, "wr": 0.6})
    assert r.planner.leader == "right"
    assert r.targets[-1][1].leader == "right"


# -- commanded targets ----------------------------------------------------------------------------


def _track_targets(r: Rig) -> list[tuple[int, ArmTarget]]:
    return [(t, a) for t, a in r.targets if a.mode == "track"]


YAWED = {"left": np.array([0.75, -0.15, 0.45]), "right": np.array([0.62, 0.15, 0.45])}


def _steps(r: Rig, side: str) -> list[tuple[float, float, float]]:
    """(dt s, position change m, rotation change rad) between consecutive track targets."""
    out = []
    tt = _track_targets(r)
    for (t0, a), (t1, b) in pairwise(tt):
        pa, pb = gp(getattr(a, side)), gp(getattr(b, side))
        out.append(((t1 - t0) / 1e9, pa.distance_to_m(pb), pa.angle_to_rad(pb)))
    return out


def test_leader_target_is_rate_limited() -> None:
    r = rig(max_speed_m_s=0.25, max_rotation_rad_s=0.6)
    r.to_track(**YAWED)
    r.run(3.0, arm=arm_state(), hand_kw=YAWED)
    assert r.planner.leader == "left"
    steps = _steps(r, "left")
    assert max(d for _, d, _ in steps) == pytest.approx(0.25 * 0.01, rel=1e-6)  # it moved
    assert max(a for _, _, a in steps) > 0.5 * 0.6 * 0.01  # and turned
    for dt, d, a in steps:
        assert d <= 0.25 * dt + 1e-9
        assert a <= 0.6 * dt + 1e-7  # angle_to_rad (acos) resolves ~1e-8 rad
    np.testing.assert_allclose(
        r.targets[-1][1].left.position_in_robot_m,
        r.planner.desired["left"].translation_m,
        atol=1e-9,
    )


def test_rate_limit_caps_dt_after_a_long_pause() -> None:
    r = rig(max_speed_m_s=0.25)
    r.to_track()
    r.run(0.05, arm=arm_state())
    before = gp(r.targets[-1][1].left)
    r.step(fused(r.t), arm_state(), dt_ms=10)
    r.t += 490 * MS  # the planner was not stepped for half a second
    r.step(fused(r.t), arm_state())
    after = gp(r.targets[-1][1].left)
    assert before.distance_to_m(after) <= 0.25 * 0.01 + 0.25 * 0.1 + 1e-9


def test_follower_target_is_rate_limited_too() -> None:
    r = rig(max_speed_m_s=0.25, max_rotation_rad_s=0.6)
    r.to_track(**YAWED)
    r.run(3.0, arm=arm_state(), hand_kw=YAWED)
    for dt, d, _ in _steps(r, "right"):
        assert d <= 0.25 * dt + 1e-9


def test_follower_keeps_the_grasp_transform() -> None:
    r = rig()
    r.to_track(**YAWED)
    r.run(1.0, arm=arm_state(), hand_kw={**YAWED, "wl": 0.6, "wr": 0.95})
    r.run(1.0, arm=arm_state(), hand_kw={**YAWED, "wl": 0.95, "wr": 0.6})  # leader switch
    g = r.planner.grasp
    assert g is not None
    for _, a in _track_targets(r):
        dist, ang = compute_grasp_deviation(gp(a.left), gp(a.right), g)
        assert dist < 1e-9 and ang < 1e-6
        sep = np.linalg.norm(a.left.position_in_robot_m - a.right.position_in_robot_m)
        assert sep == pytest.approx(float(np.linalg.norm(g.translation_m)), abs=1e-9)


def test_leader_switch_does_not_jump_the_commanded_poses() -> None:
    # hands parallel to the carry line: no rotation, so both arms move by the leader's step
    r = rig(max_speed_m_s=0.25)
    r.to_track(wl=0.6, wr=0.95)
    r.run(0.3, arm=arm_state(), hand_kw={"wl": 0.6, "wr": 0.95})
    assert r.planner.leader == "left"
    n = len(r.targets)
    r.run(0.3, arm=arm_state(), hand_kw={"wl": 0.95, "wr": 0.6})
    assert r.planner.leader == "right"
    window = r.targets[n - 3 : n + 5]
    assert {a.leader for _, a in window} == {"left", "right"}
    for (t0, a), (t1, b) in pairwise(window):
        for side in ("left", "right"):
            d = gp(getattr(a, side)).distance_to_m(gp(getattr(b, side)))
            assert d <= 0.25 * (t1 - t0) / 1e9 + 1e-9


def test_silent_hands_freeze_the_commanded_target() -> None:
    r = rig(hands_timeout_s=0.25)
    r.to_track()
    r.run(0.2, arm=arm_state())
    t_last = r.hands_recv
    assert t_last is not None
    moving = [gp(a.left) for _, a in r.targets[-3:]]
    assert moving[0].distance_to_m(moving[-1]) > 0.001  # on its way to the location
    for _ in range(60):  # no new fused hands for 0.6 s
        r.step(None, arm_state())
    silent = [(t, a) for t, a in r.targets if t > t_last + 250 * MS]
    assert len(silent) > 30
    first = gp(silent[0][1].left)
    for _, a in silent:
        assert gp(a.left) == first
        assert gp(a.left).distance_to_m(gp(a.right)) == pytest.approx(0.45)
    assert r.state == "return_to_base"
    assert "fused hands silent" in r.events[-1].reason
    # the hands come back: the target moves again
    r.run(0.3, arm=arm_state())
    assert gp(r.targets[-1][1].left) != first


def test_fusion_gone_freezes_the_target_on_the_next_tick() -> None:
    r = rig(hands_timeout_s=0.25)
    r.to_track()
    r.run(0.2, arm=arm_state())
    n = len(r.targets)
    r.perception_up = False  # the fusion's liveliness token vanished
    r.run(0.3, arm=arm_state())  # fused hands (last seen, still "fresh") keep coming in
    frozen = [gp(a.left) for _, a in r.targets[n:]]
    assert len(frozen) == 30 and all(p == frozen[0] for p in frozen)
    assert frozen[0].distance_to_m(gp(r.targets[n - 1][1].left)) <= 0.25 * 0.01 + 1e-9
    assert r.state == "return_to_base" and r.events[-1].reason == "fusion service gone"
    r.perception_up = True
    r.run(0.3, arm=arm_state())
    assert r.state == "track" and gp(r.targets[-1][1].left) != frozen[0]


def test_hands_stale_just_under_timeout_still_drive_the_target() -> None:
    r = rig(hands_timeout_s=0.25)
    r.to_track()
    r.run(0.05, arm=arm_state())
    for _ in range(20):  # 0.2 s without new hands (< timeout)
        r.step(None, arm_state())
    a, b = gp(r.targets[-2][1].left), gp(r.targets[-1][1].left)
    assert a.distance_to_m(b) > 0.001
    assert r.state == "track"


@pytest.mark.parametrize(
    ("shift", "axis", "bound"),
    [
        ((0.6, 0.0, 0.0), 0, 0.72),  # hands far: x clamped to reach_max
        ((-0.4, 0.0, 0.0), 0, 0.45),  # hands close: x clamped to reach_min
        ((0.0, 0.0, 0.5), 2, 0.6),  # hands high: z clamped
    ],
)
def test_location_clamped_into_reach(shift, axis: int, bound: float) -> None:
    hk = {"left": LEFT_HAND + shift, "right": RIGHT_HAND + shift}
    r = rig(reach_min_m=(0.45, -0.6, 0.1), reach_max_m=(0.72, 0.6, 0.6))
    r.to_track(**hk)
    r.run(0.3, arm=arm_state(), hand_kw=hk)
    leader = r.planner.leader
    assert r.planner.desired[leader].translation_m[axis] == pytest.approx(bound)
    # the status still reports the unclamped eq. 16 location
    loc = r.planner.location
    assert loc is not None
    assert loc.left_gripper_in_robot_m[axis] != pytest.approx(bound)


def test_targets_carry_the_fused_hands_source_stamp() -> None:
    r = rig()
    r.to_track()
    stamp = r.t - 70 * MS  # captured 70 ms before the planner sees it
    out = r.step(fused(r.t).model_copy(update={"stamp_ns": stamp}), arm_state())
    assert out.arm_target is not None and out.arm_target.source_stamp_ns == stamp


# -- calibration drift ----------------------------------------------------------------------------


def test_no_delivery_while_a_calibration_drift_is_flagged() -> None:
    """A drift flag holds delivery (an event says why, and the status names the sensor);
    once the flag clears, delivery goes ahead as usual."""
    r = rig(settle_s=0.0)
    r.to_track()
    r.run(0.3, arm=arm_state())
    n0 = len(r.events)
    for _ in range(300):  # hands still, arms on target: would deliver within ~1 s
        out = r.step(
            fused(r.t).model_copy(update={"calibration_drift": ("bottom",)}), at_desired(r)
        )
        assert r.state == "track"
    held = r.events[n0:]
    assert [(e.from_state, e.to_state) for e in held] == [("track", "track")]
    assert "calibration drift flagged on bottom" in held[0].reason
    assert r.planner.calibration_drift == ("bottom",)
    assert out.status.calibration_drift == ("bottom",)
    until_delivered(r)  # the flag cleared (fresh hands carry no drift)
    assert r.state == "deliver"
    kinds = [e.reason for e in r.events[n0:]]
    assert any("hold lifted" in k for k in kinds)
    assert r.step(fused(r.t), at_desired(r)).status.calibration_drift == ()


@pytest.mark.parametrize("restart", [True, False])
def test_a_lifted_hold_starts_the_still_hands_average_again(restart: bool) -> None:
    """The hands averaged under a hold were mapped with a calibration the fusion has since
    replaced: once the hold lifts, the average starts again and delivery waits ``settle_s``
    on hands mapped the new way (``restart_still_after_hold``; off: the average runs on)."""
    r = rig(settle_s=1.0, restart_still_after_hold=restart)
    r.to_track()
    r.run(0.3, arm=arm_state())
    for _ in range(200):  # 2 s of still hands under the hold: the average is long enough
        r.step(fused(r.t).model_copy(update={"calibration_drift": ("bottom",)}), at_desired(r))
        assert r.state == "track"
    assert r.planner._still.still_for_s(r.t / 1e9) > 1.0
    r.step(fused(r.t), at_desired(r))  # the hold lifts
    lifted = next(e for e in reversed(r.events) if "hold lifted" in e.reason)
    assert ("average starts again" in lifted.reason) == restart
    ticks = 0
    while r.state == "track" and ticks < 400:
        r.step(fused(r.t), at_desired(r))
        ticks += 1
    assert r.state == "deliver"
    waited_s = (r.events[-1].stamp_ns - lifted.stamp_ns) / 1e9
    if restart:
        assert waited_s >= 1.0  # a whole settle_s on hands mapped the new way
    else:
        assert waited_s < 0.2
