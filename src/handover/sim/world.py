"""The simulated world: receiver, ladder, mobile base, box and the arms' occluding links.

World frame: floor at z = 0; x from the robot's start position towards the receiver. The robot
frame is Baxter's base frame, ``base_height_m`` above the floor, moved by the mobile base.
Pure and deterministic: time comes in as an argument, randomness from the generator given.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin

from handover.msgs import BaseCommand, BaseState
from handover.planning.location import compute_handover_location
from handover.robot.model import DualArmModel
from handover.sim.geometry import Boxes, Capsules
from handover.sim.human import ReceiverModel, draw_receiver
from handover.sim.scenario import Scenario
from handover.spatial import FloatArray, Pose

__all__ = [
    "ARM_LINK_FRAMES",
    "BaseMotion",
    "Judgement",
    "World",
    "arm_segments_in_robot",
    "box_pose_from_grippers",
    "judge_delivery",
    "sim_stream",
]

#: Frames along each arm; consecutive pairs are the link capsules used for occlusion.
ARM_LINK_FRAMES: dict[str, tuple[str, ...]] = {
    side: (
        *(
            f"{side}_{n}"
            for n in (
                "upper_shoulder",
                "lower_shoulder",
                "upper_elbow",
                "lower_elbow",
                "upper_forearm",
                "lower_forearm",
                "wrist",
                "hand_link",
            )
        ),
        f"{side}_gripper",
    )
    for side in ("left", "right")
}


def arm_segments_in_robot(model: DualArmModel, data: object, q: FloatArray) -> FloatArray:
    """(K, 2, 3) link segments in the robot frame for configuration ``q``."""
    pm = model.pin_model
    pin.framesForwardKinematics(pm, data, q)
    oMf = data.oMf  # type: ignore[attr-defined]
    segs: list[FloatArray] = []
    for ids in _link_frame_ids(pm):
        pts = np.array([oMf[i].translation for i in ids])
        segs.append(np.stack([pts[:-1], pts[1:]], axis=1))
    return np.concatenate(segs)


_FRAME_IDS: list[tuple[object, tuple[tuple[int, ...], ...]]] = []  # the newest model's only


def _link_frame_ids(pm: pin.Model) -> tuple[tuple[int, ...], ...]:
    """``ARM_LINK_FRAMES``' frame ids in ``pm``, looked up once per model (by name they cost
    more than the kinematics). One model is kept: a run builds its own."""
    if not _FRAME_IDS or _FRAME_IDS[0][0] is not pm:
        ids = tuple(tuple(pm.getFrameId(f) for f in fr) for fr in ARM_LINK_FRAMES.values())
        _FRAME_IDS[:] = [(pm, ids)]
    return _FRAME_IDS[0][1]


def box_pose_from_grippers(
    left_m: FloatArray, right_m: FloatArray, size_m: tuple[float, float, float]
) -> Pose:
    """``robot_T_box`` of a box held by its top side edges at the two gripper positions.

    The box frame's origin is the box's centre, its axes (the rotation's columns) are lateral
    (right gripper to left, horizontal), depth and up.
    """
    centre, rotation = _box_frame_from_grippers(left_m, right_m, size_m)
    return Pose.from_rotation(centre, rotation)


def _box_frame_from_grippers(
    left_m: FloatArray, right_m: FloatArray, size_m: tuple[float, float, float]
) -> tuple[FloatArray, FloatArray]:
    """:func:`box_pose_from_grippers`' centre and rotation matrix, without building (and
    validating) a Pose: the simulation needs them at every sensor frame."""
    lat = left_m - right_m
    lat[2] = 0.0
    n = float(np.linalg.norm(lat))
    lat = lat / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    depth = np.cross(up, lat)  # right-handed: [lateral, depth, up]
    centre = 0.5 * (left_m + right_m) - up * (size_m[2] / 2.0)
    return centre, np.column_stack([lat, depth, up])


class BaseMotion:
    """The mobile base: drives straight to a goal with a trapezoidal speed profile."""

    def __init__(self, speed_m_s: float, accel_m_s2: float) -> None:
        self.pose = np.zeros(3)  # x, y, yaw in the world
        self.speed = speed_m_s
        self.accel = accel_m_s2
        self.v = 0.0
        self.goal_id = 0
        self.reached_id = 0
        self._start: FloatArray | None = None
        self._dist = 0.0
        self._travelled = 0.0
        self._dir = np.zeros(2)

    def command(self, cmd: BaseCommand) -> None:
        if cmd.mode == "stop":
            self.v = 0.0
            self._start = None
            return
        if cmd.goal_id == self.goal_id:
            return  # repeated command for the goal in progress
        self.goal_id = cmd.goal_id
        d = np.asarray(cmd.displacement_m, dtype=np.float64)
        c, s = np.cos(self.pose[2]), np.sin(self.pose[2])
        world_d = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
        self._dist = float(np.linalg.norm(world_d))
        self._dir = world_d / self._dist if self._dist > 1e-9 else np.zeros(2)
        self._start = self.pose[:2].copy()
        self._travelled = 0.0
        if self._dist <= 1e-9:
            self.reached_id = self.goal_id
            self._start = None

    def step(self, dt: float) -> None:
        if self._start is None:
            self.v = 0.0
            return
        remaining = self._dist - self._travelled
        v_stop = np.sqrt(max(2.0 * self.accel * remaining, 0.0))
        self.v = min(self.v + self.accel * dt, self.speed, v_stop)
        step = min(self.v * dt, remaining)
        self._travelled += step
        self.pose[:2] = self._start + self._dir * self._travelled
        if self._dist - self._travelled <= 1e-4:
            self.v = 0.0
            self.reached_id = self.goal_id
            self._start = None

    @property
    def moving(self) -> bool:
        return self._start is not None

    def state_msg(self, seq: int, now_ns: int) -> BaseState:
        return BaseState(
            seq=seq,
            stamp_ns=now_ns,
            pose_in_world=self.pose.copy(),
            moving=self.moving,
            goal_reached_id=self.reached_id,
        )


@dataclass(frozen=True)
class Judgement:
    success: bool
    reason: str
    error_left_m: float
    error_right_m: float
    detail: str


def judge_delivery(
    grippers_in_robot: tuple[FloatArray, FloatArray],
    true_hands_in_robot: tuple[FloatArray, FloatArray],
    true_mode: Literal["up", "down"],
    planner_mode: str,
    l_h_m: float,
    l_v_m: float,
    offset_m: float,
    tolerance_m: float,
) -> Judgement:
    """Success when the box is where the *true* hands ask for it, in the right mode."""
    want = compute_handover_location(
        true_hands_in_robot[0], true_hands_in_robot[1], true_mode, l_h_m, l_v_m, offset_m
    )
    el = float(np.linalg.norm(grippers_in_robot[0] - want.left_gripper_in_robot_m))
    er = float(np.linalg.norm(grippers_in_robot[1] - want.right_gripper_in_robot_m))
    detail = (
        f"gripper errors {el * 100:.1f} / {er * 100:.1f} cm, mode {planner_mode} (true {true_mode})"
    )
    if planner_mode != true_mode:
        return Judgement(False, "wrong_mode", el, er, detail)
    if max(el, er) > tolerance_m:
        return Judgement(False, "wrong_location", el, er, detail)
    return Judgement(True, "delivered", el, er, detail)


def sim_stream(seed: int, name: str) -> np.random.Generator:
    """The random stream ``name`` of repetition ``seed``: the lockstep simulation and the
    distributed services (world, each simulated sensor, the fusion's drawn calibration error)
    draw from the same named streams, so one seed means one receiver and one calibration error.
    Not one sensor noise: the services draw a sensor's drops and latency from its own stream
    (the lockstep from the timing stream), and how many frames a sensor has drawn when the
    handover starts depends on when its process started (README, "Two ways to run")."""
    return np.random.default_rng(np.random.SeedSequence([seed, *name.encode()]))


class World:
    """One repetition of one experiment: everything the sensors can see, and the truth."""

    def __init__(self, scenario: Scenario, experiment: int, seed: int, noise_draw: int = 0) -> None:
        """``noise_draw`` > 0 draws the sensors' noise and the timing from other streams and
        keeps everything else of repetition ``seed`` (receiver, scene, calibration error): it
        tells how much of a run's outcome is its receiver and how much its sensor noise."""
        if noise_draw < 0:
            raise ValueError(
                f"noise_draw must be 0 (the seed's own draw) or more, not {noise_draw}"
            )
        noise = f":draw{noise_draw}" if noise_draw else ""
        self.sc = scenario
        self.experiment = experiment
        self._robot_pose: tuple[tuple[float, ...], Pose] | None = None  # robot_pose_in_world's
        self.seed = seed
        self.rng_receiver = sim_stream(seed, "receiver")
        self.rng_timing = sim_stream(seed, f"timing{noise}")
        self.rng_calibration = sim_stream(seed, "calibration")
        self.rng_layout = sim_stream(seed, "layout")
        self.sensor_rngs = [
            sim_stream(seed, f"sensor:{s.sensor_id}{noise}") for s in scenario.sensors
        ]
        #: Own streams, so scenarios with knocked sensors or drifting clocks keep every other
        #: draw of the repetition (common random numbers with the undisturbed scene).
        self.move_rngs = [sim_stream(seed, f"move:{s.sensor_id}") for s in scenario.sensors]
        self.rng_clock = sim_stream(seed, "clock")
        r = scenario.robot
        start = float(self.rng_layout.uniform(r.start_distance_m.lo, r.start_distance_m.hi))
        self.receiver = ReceiverModel(
            draw_receiver(scenario, experiment, start, self.rng_receiver), self.rng_receiver
        )
        self.base = BaseMotion(r.base_speed_m_s, r.base_accel_m_s2)
        self.base_height_m = r.base_height_m
        self.box_held = True
        self.box_centre_world: FloatArray = np.zeros(3)
        self.box_rot_world: FloatArray = np.eye(3)
        self.arm_segments_world: FloatArray = np.zeros((0, 2, 3))
        feet = self.receiver.feet.copy()
        feet[2] = 0.0
        parts = scenario.receiver.ladder
        # receiver feet frame: x towards the robot (−x world), y left (−y world), z up
        R_feet = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
        self.ladder = Boxes(
            np.array([feet + R_feet @ np.array(p.center_m) for p in parts]).reshape(-1, 3),
            np.array([R_feet for _ in parts]).reshape(-1, 3, 3),
            np.array([p.half_extent_m for p in parts], dtype=np.float64).reshape(-1, 3),
        )
        rr = scenario.receiver
        self.body_radii = {
            k: float(getattr(rr, k))
            for k in (
                "torso_radius_m",
                "upper_arm_radius_m",
                "forearm_radius_m",
                "thigh_radius_m",
                "shank_radius_m",
                "head_radius_m",
            )
        }

    # -- frames ------------------------------------------------------------------------------
    def robot_pose_in_world(self) -> Pose:
        """``world_T_robot``: the mobile base's frame at its current pose and height."""
        x, y, yaw = self.base.pose
        key = (float(x), float(y), float(yaw), float(self.base_height_m))
        if self._robot_pose is not None and self._robot_pose[0] == key:
            return self._robot_pose[1]
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        pose = Pose.from_rotation(np.array([x, y, self.base_height_m]), R)
        self._robot_pose = (key, pose)  # the base stands still for most of a run
        return pose

    def to_robot(self, p_world: FloatArray) -> FloatArray:
        return self.robot_pose_in_world().apply_inverse(p_world)

    def to_world(self, p_robot: FloatArray) -> FloatArray:
        return self.robot_pose_in_world().apply(p_robot)

    # -- robot-side geometry -------------------------------------------------------------------
    def set_arms(
        self, segments_in_robot: FloatArray, grippers_in_robot: tuple[FloatArray, FloatArray] | None
    ) -> None:
        """Arm link segments (K, 2, 3) and, while the box is held, the gripper points."""
        self.arm_segments_world = self.to_world(segments_in_robot.reshape(-1, 3)).reshape(-1, 2, 3)
        if self.box_held and grippers_in_robot is not None:
            centre, rotation = _box_frame_from_grippers(
                grippers_in_robot[0], grippers_in_robot[1], self.sc.box.size_m
            )
            world_T_robot = self.robot_pose_in_world()
            self.box_centre_world = world_T_robot.apply(centre)
            self.box_rot_world = world_T_robot.rotation @ rotation

    def release_box(self) -> None:
        self.box_held = False

    def occluders(self) -> tuple[Capsules, Boxes]:
        segs = self.arm_segments_world
        per_arm = np.array(self.sc.robot.link_radii_m)
        radii = np.tile(per_arm, segs.shape[0] // len(per_arm)) if segs.shape[0] else np.zeros(0)
        caps = Capsules(segs[:, 0, :], segs[:, 1, :], radii)
        size = np.array(self.sc.box.size_m) / 2.0
        box = Boxes(self.box_centre_world[None, :], self.box_rot_world[None, :, :], size[None, :])
        boxes = Boxes(
            np.vstack([box.center, self.ladder.center]),
            np.concatenate([box.rotation, self.ladder.rotation]),
            np.vstack([box.half_extent, self.ladder.half_extent]),
        )
        return caps, boxes

    # -- truth -------------------------------------------------------------------------------
    def true_hands_in_robot(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        left, right = self.receiver.true_hands(t_s)
        return self.to_robot(left), self.to_robot(right)
