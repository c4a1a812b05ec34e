"""Our messages → Foxglove scene entities, frame transforms and plottable JSON (pure: no I/O).

Frames (Foxglove frame ids):

- ``odom``: the mobile base's odometry frame (``BaseState.pose_in_world``: x, y, yaw; its
  origin is at the robot base's height, which the base state does not carry);
- ``robot``: Baxter's base frame (x forward, y left, z up), where the fusion, the planner and
  the arm controller work; every entity except the frusta is in it;
- ``camera_<sensor id>``: each sensor's depth camera frame (K4A: +x right, +y down, +z
  forward), ``robot_T_camera`` from the calibration the fusion uses;
- ``left_gripper``, ``right_gripper``: the grippers' current poses.

Skeletons are mapped into the robot frame here, through that calibration, so that the viewer
shows what the fusion sees; the frusta are drawn in the camera frames and placed by ``/tf``.

Times. Entity and transform timestamps are the *log time* given with each message (the
receive time on the host that runs the view, or a log's recorded receive time), the clock the
viewer runs on, so that lifetimes work whatever the sensor hosts' clocks say; the source
stamps travel in the JSON messages and the entities' metadata. On the wire and in MCAP the
typed channels are protobuf, whose ``google.protobuf.Timestamp`` is ``{seconds, nanos}``;
the JSON channels carry Foxglove's JSON time, ``{"sec", "nsec"}``. Both are two integers below
2**53, so nothing is rounded (the integer nanoseconds of our JSON export are).

Quaternions: ours are w, x, y, z; Foxglove's x, y, z, w (and ``Quaternion()`` is all zero,
not the identity), so every rotation goes through :func:`quaternion`.

``build_*`` functions make one message; :class:`SceneBuilder` keeps the state between
messages (the calibration, the last arm and base state, the rate limits).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, get_args

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)
from numpy.typing import ArrayLike

from handover import codec
from handover.k4abt import NUM_JOINTS, Confidence, Joint
from handover.msgs import (
    ArmSideState,
    ArmState,
    BaseState,
    BodyFrame,
    Calibration,
    FusedHands,
    HandEstimate,
    Message,
    PlannerState,
    PlannerStatus,
    SensorCalibration,
)
from handover.perception.k4abt_json import BONE_LIST
from handover.robot.model import DualArmModel
from handover.sim.world import ARM_LINK_FRAMES, arm_segments_in_robot, box_pose_from_grippers
from handover.spatial import FloatArray, matrix_to_wxyz, quaternion_multiply_wxyz, wxyz_to_matrix
from handover.spatial import Pose as SpatialPose

__all__ = [
    "ARM_STATUSES",
    "FRAME_ODOM",
    "FRAME_ROBOT",
    "JSON_SCHEMAS",
    "PLANNER_NO_ERROR_M",
    "PLANNER_STATES",
    "SCENE_TOPICS",
    "TOPIC_ARMS",
    "TOPIC_ARM_STATUS",
    "TOPIC_BOX",
    "TOPIC_FRUSTA",
    "TOPIC_HANDS",
    "TOPIC_PLANNER",
    "TOPIC_TF",
    "TOPIC_WEIGHTS",
    "Out",
    "SceneBuilder",
    "SceneSettings",
    "build_arm_json",
    "build_arms_update",
    "build_box_update",
    "build_frusta_update",
    "build_hands_update",
    "build_planner_json",
    "build_skeleton_update",
    "build_transforms",
    "build_weights_json",
    "camera_frame",
    "covariance_ellipsoid",
    "frustum_corners_in_camera_m",
    "quaternion",
    "skeleton_topic",
    "time_json",
    "timestamp",
]

FRAME_ODOM = "odom"
FRAME_ROBOT = "robot"

TOPIC_TF = "/tf"
TOPIC_HANDS = "/hands"
TOPIC_BOX = "/box"
TOPIC_ARMS = "/arms"
TOPIC_FRUSTA = "/frusta"
TOPIC_WEIGHTS = "/fusion/weights"
TOPIC_PLANNER = "/planner/status"
TOPIC_ARM_STATUS = "/arm/status"
#: The SceneUpdate topics that exist whatever the sensors (each sensor adds its skeleton's).
SCENE_TOPICS = (TOPIC_HANDS, TOPIC_BOX, TOPIC_ARMS, TOPIC_FRUSTA)

#: The planner's states in Algorithm 1's order: ``state_code`` in ``/planner/status``.
PLANNER_STATES: tuple[str, ...] = get_args(PlannerState)
#: What the planner sends for "no delivery error yet" (its infinity; strategy.py): null here,
#: so that a plot of the error keeps its scale.
PLANNER_NO_ERROR_M = 1e9
#: The arm controller's statuses: ``status_code`` in ``/arm/status``.
ARM_STATUSES: tuple[str, ...] = get_args(ArmState.model_fields["status"].annotation)

_IDENTITY_WXYZ = np.array([1.0, 0.0, 0.0, 0.0])
_UP = np.array([0.0, 0.0, 1.0])
#: Rotates +x onto +z: Foxglove's arrows point along +x, a gripper approaches along its +z.
_X_TO_Z_WXYZ = np.array([math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0])
#: Per sensor, in the order the calibration lists them (top blue, bottom orange, then more).
_SENSOR_COLORS = ((0.25, 0.6, 1.0), (1.0, 0.55, 0.1), (0.7, 0.4, 1.0), (0.3, 0.9, 0.8))
#: Joint opacity by k4abt confidence: NONE, LOW (occluded, predicted), MEDIUM, HIGH.
_CONFIDENCE_ALPHA = {
    Confidence.NONE: 0.1,
    Confidence.LOW: 0.35,
    Confidence.MEDIUM: 0.85,
    Confidence.HIGH: 1.0,
}


@dataclass(frozen=True, slots=True)
class SceneSettings:
    """How the scene is drawn and how often the heavier entities are sent."""

    #: Most updates per second of ``/arms``, ``/box``, ``/hands`` and ``/tf`` (the JSON
    #: channels and the skeletons go out at their sources' rates).
    scene_hz: float = 30.0
    #: Frusta and camera transforms are re-sent this often: a viewer that joins late, or seeks
    #: in a file, gets them within this period.
    static_period_s: float = 1.0
    #: A skeleton or a hand estimate disappears this long after its last update.
    skeleton_lifetime_s: float = 0.5
    hands_lifetime_s: float = 0.5
    #: The covariance ellipsoid's half-axes are this many standard deviations.
    covariance_sigma: float = 2.0
    #: The carried box: between the grippers (l_h), depth, height (l_v); paper IV-A.
    box_size_m: tuple[float, float, float] = (0.45, 0.35, 0.25)
    #: Azure Kinect NFOV unbinned depth mode: field of view and operating range.
    frustum_hfov_deg: float = 75.0
    frustum_vfov_deg: float = 65.0
    frustum_near_m: float = 0.5
    frustum_far_m: float = 3.86

    def __post_init__(self) -> None:
        positive = {
            "scene_hz": self.scene_hz,
            "static_period_s": self.static_period_s,
            "skeleton_lifetime_s": self.skeleton_lifetime_s,
            "hands_lifetime_s": self.hands_lifetime_s,
            "covariance_sigma": self.covariance_sigma,
            "frustum_near_m": self.frustum_near_m,
            **{f"box_size_m[{i}]": v for i, v in enumerate(self.box_size_m)},
        }
        for name, v in positive.items():
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"SceneSettings.{name} must be finite and > 0, got {v!r}")
        if len(self.box_size_m) != 3:
            raise ValueError(f"SceneSettings.box_size_m needs 3 values, got {self.box_size_m!r}")
        if not self.frustum_far_m > self.frustum_near_m:
            raise ValueError("SceneSettings.frustum_far_m must exceed frustum_near_m")
        for name in ("frustum_hfov_deg", "frustum_vfov_deg"):
            if not 0.0 < getattr(self, name) < 180.0:
                raise ValueError(f"SceneSettings.{name} must be in (0, 180) degrees")


@dataclass(frozen=True, slots=True)
class Out:
    """One message for one topic: a Foxglove message, or a JSON object for a JSON channel."""

    topic: str
    message: SceneUpdate | FrameTransforms | dict[str, Any]
    log_ns: int


# -- small conversions ------------------------------------------------------------------------


def timestamp(ns: int) -> Timestamp:
    """Integer ns since the epoch as a Foxglove timestamp (exact: two integers)."""
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def time_json(ns: int) -> dict[str, int]:
    """Foxglove's JSON time ``{"sec", "nsec"}``: exact where integer ns above 2**53 is not."""
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def quaternion(q_wxyz: ArrayLike) -> Quaternion:
    """Our w, x, y, z as Foxglove's (named fields, stored x, y, z, w)."""
    w, x, y, z = (float(v) for v in np.asarray(q_wxyz, dtype=np.float64))
    return Quaternion(x=x, y=y, z=z, w=w)


def _vec(p: ArrayLike) -> Vector3:
    x, y, z = (float(v) for v in np.asarray(p, dtype=np.float64))
    return Vector3(x=x, y=y, z=z)


def _point(p: ArrayLike) -> Point3:
    x, y, z = (float(v) for v in np.asarray(p, dtype=np.float64))
    return Point3(x=x, y=y, z=z)


def _pose(p: ArrayLike = (0.0, 0.0, 0.0), q_wxyz: ArrayLike = _IDENTITY_WXYZ) -> Pose:
    return Pose(position=_vec(p), orientation=quaternion(q_wxyz))


def _color(rgb: Sequence[float], a: float = 1.0) -> Color:
    return Color(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(a))


def _cube(size: float) -> Vector3:
    return Vector3(x=size, y=size, z=size)


def _duration(seconds: float) -> Duration:
    ns = round(seconds * 1e9)
    return Duration(ns // 1_000_000_000, ns % 1_000_000_000)


def _finite(v: float) -> float | None:
    """JSON has no infinity nor NaN: those become null (a gap in a plot)."""
    return float(v) if math.isfinite(v) else None


def camera_frame(sensor_id: str) -> str:
    return f"camera_{sensor_id}"


def skeleton_topic(sensor_id: str) -> str:
    return f"/skeleton/{sensor_id}"


def _sensor_color(cal: Calibration | None, sensor_id: str) -> tuple[float, float, float]:
    ids = [s.sensor_id for s in cal.sensors] if cal is not None else []
    i = ids.index(sensor_id) if sensor_id in ids else len(ids)
    return _SENSOR_COLORS[i % len(_SENSOR_COLORS)]


# -- geometry -----------------------------------------------------------------------------------


def covariance_ellipsoid(cov_m2: ArrayLike, sigma: float) -> tuple[FloatArray, FloatArray]:
    """Full axis lengths (m) and orientation (w, x, y, z) of the ``sigma``-σ ellipsoid.

    The axes are the covariance's eigenvectors, made a right-handed rotation; Foxglove's
    sphere ``size`` is the diameter along each axis of its pose, hence ``2 σ sqrt(λ)``."""
    cov = np.asarray(cov_m2, dtype=np.float64)
    values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.linalg.det(vectors) < 0.0:
        vectors[:, 2] = -vectors[:, 2]
    return 2.0 * sigma * np.sqrt(np.clip(values, 0.0, None)), matrix_to_wxyz(vectors)


def frustum_corners_in_camera_m(settings: SceneSettings) -> FloatArray:
    """(2, 4, 3): the near and far rectangles of the depth camera's view, camera frame."""
    tx = math.tan(math.radians(settings.frustum_hfov_deg) / 2.0)
    ty = math.tan(math.radians(settings.frustum_vfov_deg) / 2.0)
    rects = []
    for d in (settings.frustum_near_m, settings.frustum_far_m):
        x, y = d * tx, d * ty
        rects.append([(-x, -y, d), (x, -y, d), (x, y, d), (-x, y, d)])
    return np.array(rects, dtype=np.float64)


def _sensor_to_robot(cal: SensorCalibration, p_cam: FloatArray) -> FloatArray:
    R = wxyz_to_matrix(cal.orientation_in_robot_wxyz)
    t = np.asarray(cal.position_in_robot_m, dtype=np.float64)
    out: FloatArray = np.asarray(p_cam, dtype=np.float64) @ R.T + t
    return out


# -- one message each -------------------------------------------------------------------------


def build_skeleton_update(
    frame: BodyFrame,
    cal: SensorCalibration,
    log_ns: int,
    settings: SceneSettings,
    color_rgb: Sequence[float] = _SENSOR_COLORS[0],
) -> SceneUpdate:
    """The receiver's 32 joints (spheres, opacity by confidence) and 31 bones, robot frame.

    A frame with no body deletes the skeleton at once (no need to wait for its lifetime)."""
    eid = f"skeleton_{frame.sensor_id}"
    ts = timestamp(log_ns)
    if frame.body is None:
        return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=ts, id=eid)])
    body = frame.body
    joints = _sensor_to_robot(cal, np.asarray(body.position_in_camera_m, dtype=np.float64))
    alpha = [_CONFIDENCE_ALPHA[Confidence(int(c))] for c in body.confidence]
    spheres = [
        SpherePrimitive(pose=_pose(joints[j]), size=_cube(0.035), color=_color(color_rgb, alpha[j]))
        for j in range(NUM_JOINTS)
    ]
    points: list[Point3] = []
    colors: list[Color] = []
    for a, b in BONE_LIST:
        bone_color = _color(color_rgb, min(alpha[a], alpha[b]))
        points += [_point(joints[a]), _point(joints[b])]
        colors += [bone_color, bone_color]
    bones = LinePrimitive(
        type=LinePrimitiveLineType.LineList,
        pose=_pose(),
        thickness=0.012,
        scale_invariant=False,
        points=points,
        colors=colors,
    )
    label = TextPrimitive(
        pose=_pose(joints[int(Joint.HEAD)] + 0.15 * _UP),
        billboard=True,
        font_size=12.0,
        scale_invariant=True,
        color=_color(color_rgb),
        text=frame.sensor_id,
    )
    return SceneUpdate(
        entities=[
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME_ROBOT,
                id=eid,
                lifetime=_duration(settings.skeleton_lifetime_s),
                metadata=[
                    KeyValuePair(key="sensor_id", value=frame.sensor_id),
                    KeyValuePair(key="host_time_ns", value=str(frame.host_time_ns)),
                    KeyValuePair(key="bodies_in_view", value=str(frame.bodies_in_view)),
                ],
                spheres=spheres,
                lines=[bones],
                texts=[label],
            )
        ]
    )


def _hand_entity(
    side: str, est: HandEstimate, sensor_ids: Sequence[str], ts: Timestamp, settings: SceneSettings
) -> SceneEntity:
    p = np.asarray(est.position_in_robot_m, dtype=np.float64)
    rgb = (0.2, 0.95, 0.3) if est.valid else (0.95, 0.25, 0.25)
    spheres = [SpherePrimitive(pose=_pose(p), size=_cube(0.05), color=_color(rgb))]
    if est.covariance_m2 is not None:
        size, q = covariance_ellipsoid(est.covariance_m2, settings.covariance_sigma)
        spheres.append(
            SpherePrimitive(
                pose=_pose(p, q), size=_vec(np.maximum(size, 1e-4)), color=_color(rgb, 0.3)
            )
        )
    weights = " ".join(f"{s}={w:.2f}" for s, w in zip(sensor_ids, est.weights, strict=True))
    text = f"{side} {est.palm_mode} {weights}"
    return SceneEntity(
        timestamp=ts,
        frame_id=FRAME_ROBOT,
        id=f"hand_{side}",
        lifetime=_duration(settings.hands_lifetime_s),
        metadata=[
            KeyValuePair(key="valid", value=str(est.valid).lower()),
            KeyValuePair(key="palm_mode", value=est.palm_mode),
        ],
        spheres=spheres,
        texts=[
            TextPrimitive(
                pose=_pose(p + 0.09 * _UP),
                billboard=True,
                font_size=12.0,
                scale_invariant=True,
                color=_color(rgb),
                text=text,
            )
        ],
    )


def build_hands_update(hands: FusedHands, log_ns: int, settings: SceneSettings) -> SceneUpdate:
    """Both fused hands (green when trackable, red when not), with their covariance ellipsoid
    (``settings.covariance_sigma`` σ) when the method estimates one (``kalman``)."""
    ts = timestamp(log_ns)
    return SceneUpdate(
        entities=[
            _hand_entity("left", hands.left, hands.sensor_ids, ts, settings),
            _hand_entity("right", hands.right, hands.sensor_ids, ts, settings),
        ]
    )


def _gripper_primitives(
    pose_p: FloatArray, pose_q: FloatArray, rgb: Sequence[float], alpha: float
) -> tuple[CubePrimitive, ArrowPrimitive]:
    cube = CubePrimitive(
        pose=_pose(pose_p, pose_q), size=Vector3(x=0.05, y=0.09, z=0.05), color=_color(rgb, alpha)
    )
    arrow = ArrowPrimitive(
        pose=_pose(pose_p, quaternion_multiply_wxyz(pose_q, _X_TO_Z_WXYZ)),
        shaft_length=0.09,
        shaft_diameter=0.012,
        head_length=0.04,
        head_diameter=0.03,
        color=_color(rgb, alpha),
    )
    return cube, arrow


def build_arms_update(
    state: ArmState, links_in_robot_m: dict[str, FloatArray], log_ns: int
) -> SceneUpdate:
    """Per arm: its links (a line through the link frames' origins, joint spheres), and its
    gripper current (opaque orange) against desired (translucent green), joined by a line."""
    ts = timestamp(log_ns)
    bad = state.status in ("watchdog", "estop", "fault")
    link_rgb = (0.95, 0.2, 0.2) if bad else (0.75, 0.75, 0.8)
    entities = []
    for side in ("left", "right"):
        s: ArmSideState = getattr(state, side)
        pts = links_in_robot_m[side]
        cur_p = np.asarray(s.pose.position_in_robot_m, dtype=np.float64)
        cur_q = np.asarray(s.pose.orientation_in_robot_wxyz, dtype=np.float64)
        des_p = np.asarray(s.target.position_in_robot_m, dtype=np.float64)
        des_q = np.asarray(s.target.orientation_in_robot_wxyz, dtype=np.float64)
        cur_cube, cur_arrow = _gripper_primitives(cur_p, cur_q, (1.0, 0.5, 0.1), 1.0)
        des_cube, des_arrow = _gripper_primitives(des_p, des_q, (0.1, 1.0, 0.45), 0.4)
        entities.append(
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME_ROBOT,
                id=f"arm_{side}",
                metadata=[KeyValuePair(key="status", value=state.status)],
                lines=[
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        pose=_pose(),
                        thickness=0.045,
                        points=[_point(p) for p in pts],
                        color=_color(link_rgb, 0.9),
                    )
                ],
                spheres=[
                    SpherePrimitive(pose=_pose(p), size=_cube(0.07), color=_color(link_rgb))
                    for p in pts[:-1]
                ],
            )
        )
        entities.append(
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME_ROBOT,
                id=f"gripper_{side}_current",
                metadata=[
                    KeyValuePair(key="closed", value=str(s.gripper_closed).lower()),
                    KeyValuePair(key="position_error_m", value=f"{s.position_error_m:.4f}"),
                ],
                cubes=[cur_cube],
                arrows=[cur_arrow],
            )
        )
        entities.append(
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME_ROBOT,
                id=f"gripper_{side}_desired",
                cubes=[des_cube],
                arrows=[des_arrow],
                lines=[
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        pose=_pose(),
                        thickness=0.006,
                        points=[_point(cur_p), _point(des_p)],
                        color=_color((1.0, 1.0, 0.2), 0.9),
                    )
                ],
                texts=[
                    TextPrimitive(
                        pose=_pose(des_p + 0.08 * _UP),
                        billboard=True,
                        font_size=11.0,
                        scale_invariant=True,
                        color=_color((0.1, 1.0, 0.45)),
                        text=f"{side} {100.0 * s.position_error_m:.1f} cm",
                    )
                ],
            )
        )
    return SceneUpdate(entities=entities)


def build_box_update(
    centre_in_robot_m: ArrayLike,
    rotation_in_robot: ArrayLike,
    size_m: Sequence[float],
    held: bool,
    log_ns: int,
) -> SceneUpdate:
    """The box: solid while both grippers hold it, faded where it was let go."""
    return SceneUpdate(
        entities=[
            SceneEntity(
                timestamp=timestamp(log_ns),
                frame_id=FRAME_ROBOT,
                id="box",
                metadata=[KeyValuePair(key="held", value=str(held).lower())],
                cubes=[
                    CubePrimitive(
                        pose=_pose(centre_in_robot_m, matrix_to_wxyz(rotation_in_robot)),
                        size=_vec(size_m),
                        color=_color((0.8, 0.6, 0.35), 0.85 if held else 0.25),
                    )
                ],
            )
        ]
    )


def build_frusta_update(cal: Calibration, log_ns: int, settings: SceneSettings) -> SceneUpdate:
    """Each sensor's view (NFOV: 75°×65°, 0.5-3.86 m) in its camera frame, frame-locked: the
    viewer places it with the latest ``robot → camera_<id>`` transform."""
    corners = frustum_corners_in_camera_m(settings)
    near, far = corners[0], corners[1]
    origin = np.zeros(3)
    segments: list[tuple[FloatArray, FloatArray]] = []
    for i in range(4):
        j = (i + 1) % 4
        segments += [(near[i], near[j]), (far[i], far[j]), (near[i], far[i]), (origin, near[i])]
    entities = []
    for s in cal.sensors:
        rgb = _sensor_color(cal, s.sensor_id)
        entities.append(
            SceneEntity(
                timestamp=timestamp(log_ns),
                frame_id=camera_frame(s.sensor_id),
                id=f"frustum_{s.sensor_id}",
                frame_locked=True,
                metadata=[KeyValuePair(key="calibration_id", value=cal.calibration_id)],
                lines=[
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineList,
                        pose=_pose(),
                        thickness=1.5,
                        scale_invariant=True,
                        points=[_point(p) for seg in segments for p in seg],
                        color=_color(rgb, 0.7),
                    )
                ],
                texts=[
                    TextPrimitive(
                        pose=_pose((0.0, -0.08, 0.0)),
                        billboard=True,
                        font_size=12.0,
                        scale_invariant=True,
                        color=_color(rgb),
                        text=camera_frame(s.sensor_id),
                    )
                ],
            )
        )
    return SceneUpdate(entities=entities)


def build_transforms(
    log_ns: int,
    cal: Calibration | None,
    base: BaseState | None,
    arm: ArmState | None,
) -> FrameTransforms:
    """``odom → robot`` (base state), ``robot → camera_<id>`` (calibration) and
    ``robot → <side>_gripper`` (arm state), for what is known."""
    ts = timestamp(log_ns)
    out: list[FrameTransform] = []
    if base is not None:
        x, y, yaw = (float(v) for v in base.pose_in_world)
        out.append(
            FrameTransform(
                timestamp=ts,
                parent_frame_id=FRAME_ODOM,
                child_frame_id=FRAME_ROBOT,
                translation=_vec((x, y, 0.0)),
                rotation=quaternion((math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))),
            )
        )
    if cal is not None:
        out += [
            FrameTransform(
                timestamp=ts,
                parent_frame_id=FRAME_ROBOT,
                child_frame_id=camera_frame(s.sensor_id),
                translation=_vec(s.position_in_robot_m),
                rotation=quaternion(s.orientation_in_robot_wxyz),
            )
            for s in cal.sensors
        ]
    if arm is not None:
        out += [
            FrameTransform(
                timestamp=ts,
                parent_frame_id=FRAME_ROBOT,
                child_frame_id=f"{side}_gripper",
                translation=_vec(getattr(arm, side).pose.position_in_robot_m),
                rotation=quaternion(getattr(arm, side).pose.orientation_in_robot_wxyz),
            )
            for side in ("left", "right")
        ]
    return FrameTransforms(transforms=out)


# -- plottable JSON -----------------------------------------------------------------------------


def _hand_json(est: HandEstimate, sensor_ids: Sequence[str]) -> dict[str, Any]:
    return {
        "valid": bool(est.valid),
        "palm_mode": est.palm_mode,
        "weights": {s: float(w) for s, w in zip(sensor_ids, est.weights, strict=True)},
        "occluded": {s: bool(o) for s, o in zip(sensor_ids, est.occluded, strict=True)},
        "stale": {s: bool(o) for s, o in zip(sensor_ids, est.stale, strict=True)},
        "position_in_robot_m": [float(v) for v in est.position_in_robot_m],
    }


def build_weights_json(hands: FusedHands) -> dict[str, Any]:
    """``/fusion/weights``: eq. 3 weights per hand and sensor, e.g. ``.left.weights.top``."""
    return {
        "timestamp": time_json(hands.stamp_ns),
        "method": hands.method,
        "sensor_ids": list(hands.sensor_ids),
        "left": _hand_json(hands.left, hands.sensor_ids),
        "right": _hand_json(hands.right, hands.sensor_ids),
    }


def build_planner_json(status: PlannerStatus) -> dict[str, Any]:
    """``/planner/status``: the state by name and by number (``state_code``, for a plot)."""
    return {
        "timestamp": time_json(status.stamp_ns),
        "state": status.state,
        "state_code": PLANNER_STATES.index(status.state),
        "state_since": time_json(status.state_since_ns),
        "leader": status.leader,
        "palm_mode": status.palm_mode,
        "trackable_left": bool(status.trackable_left),
        "trackable_right": bool(status.trackable_right),
        "delivery_error_m": (
            None
            if status.delivery_error_m >= PLANNER_NO_ERROR_M
            else _finite(status.delivery_error_m)
        ),
        "reason": status.reason,
    }


def build_arm_json(state: ArmState) -> dict[str, Any]:
    """``/arm/status``: status and each gripper's tracking error (desired against current)."""

    def side(s: ArmSideState) -> dict[str, Any]:
        return {
            "position_error_m": float(s.position_error_m),
            "orientation_error_rad": float(s.orientation_error_rad),
            "gripper_closed": bool(s.gripper_closed),
        }

    return {
        "timestamp": time_json(state.stamp_ns),
        "status": state.status,
        "status_code": ARM_STATUSES.index(state.status),
        "leader": state.leader,
        "left": side(state.left),
        "right": side(state.right),
        "target_clamped": bool(state.target_clamped),
        "safety_events": int(sum(state.safety_counts.values())),
    }


_TIME_SCHEMA = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_HAND_SCHEMA = {
    "type": "object",
    "properties": {
        "valid": {"type": "boolean"},
        "palm_mode": {"type": "string"},
        "weights": {"type": "object", "additionalProperties": {"type": "number"}},
        "occluded": {"type": "object", "additionalProperties": {"type": "boolean"}},
        "stale": {"type": "object", "additionalProperties": {"type": "boolean"}},
        "position_in_robot_m": {"type": "array", "items": {"type": "number"}},
    },
}
_SIDE_SCHEMA = {
    "type": "object",
    "properties": {
        "position_error_m": {"type": "number"},
        "orientation_error_rad": {"type": "number"},
        "gripper_closed": {"type": "boolean"},
    },
}
#: The JSON channels' schemas (the title becomes the schema name).
JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    TOPIC_WEIGHTS: {
        "title": "handover.viz.FusionWeights",
        "type": "object",
        "properties": {
            "timestamp": _TIME_SCHEMA,
            "method": {"type": "string"},
            "sensor_ids": {"type": "array", "items": {"type": "string"}},
            "left": _HAND_SCHEMA,
            "right": _HAND_SCHEMA,
        },
    },
    TOPIC_PLANNER: {
        "title": "handover.viz.PlannerStatus",
        "type": "object",
        "properties": {
            "timestamp": _TIME_SCHEMA,
            "state": {"type": "string", "enum": list(PLANNER_STATES)},
            "state_code": {"type": "integer"},
            "state_since": _TIME_SCHEMA,
            "leader": {"type": "string"},
            "palm_mode": {"type": "string"},
            "trackable_left": {"type": "boolean"},
            "trackable_right": {"type": "boolean"},
            # null while it is infinite (no target yet); a type list would make Lichtblick
            # drop the whole schema, so the schema says number
            "delivery_error_m": {"type": "number"},
            "reason": {"type": "string"},
        },
    },
    TOPIC_ARM_STATUS: {
        "title": "handover.viz.ArmStatus",
        "type": "object",
        "properties": {
            "timestamp": _TIME_SCHEMA,
            "status": {"type": "string", "enum": list(ARM_STATUSES)},
            "status_code": {"type": "integer"},
            "leader": {"type": "string"},
            "left": _SIDE_SCHEMA,
            "right": _SIDE_SCHEMA,
            "target_clamped": {"type": "boolean"},
            "safety_events": {"type": "integer"},
        },
    },
}


# -- the state between messages ---------------------------------------------------------------


@dataclass
class SceneBuilder:
    """Turns a time-ordered stream of our messages into Foxglove messages.

    ``feed(msg, log_ns)`` for every message, ``tick(log_ns)`` often (the shells call it at
    about ``scene_hz``, or in log time for a file): it sends ``/tf`` and re-sends the frusta.
    ``calibration`` given at construction with ``calibration_fixed`` (``--calibration FILE``)
    is never replaced by one from the bus or the log. ``counters`` says what was left out.
    """

    model: DualArmModel
    settings: SceneSettings = field(default_factory=SceneSettings)
    calibration: Calibration | None = None
    calibration_fixed: bool = False
    counters: Counter[str] = field(default_factory=Counter)
    base: BaseState | None = None
    arm: ArmState | None = None
    _data: Any = field(init=False, repr=False)
    _box_pose: SpatialPose | None = field(default=None, init=False)
    _next_due: dict[str, int] = field(default_factory=dict, init=False)
    _static_due: bool = field(default=True, init=False)

    def __post_init__(self) -> None:
        self._data = self.model.create_data()

    def _due(self, what: str, log_ns: int, period_s: float) -> bool:
        """At most one ``what`` per period, on a grid: a source a little slower than the
        rate (arm state at 32 Hz against 30) still goes out at the rate, not at half of it."""
        period_ns = round(period_s * 1e9)
        nxt = self._next_due.get(what)
        if nxt is not None and log_ns < nxt:
            return False
        if nxt is None or log_ns - nxt >= period_ns:
            self._next_due[what] = log_ns + period_ns  # the first, or after a gap
        else:
            self._next_due[what] = nxt + period_ns
        return True

    def arm_links_in_robot_m(self, q_rad: ArrayLike) -> dict[str, FloatArray]:
        """The link frames' origins along each arm (pinocchio forward kinematics)."""
        segs = arm_segments_in_robot(self.model, self._data, np.asarray(q_rad, dtype=np.float64))
        per_arm = len(next(iter(ARM_LINK_FRAMES.values()))) - 1
        out = {}
        for i, side in enumerate(("left", "right")):
            s = segs[i * per_arm : (i + 1) * per_arm]
            out[side] = np.vstack([s[:, 0, :], s[-1:, 1, :]])
        return out

    def feed(self, msg: Message, log_ns: int) -> list[Out]:
        """What ``msg``, received at ``log_ns``, changes in the view."""
        if isinstance(msg, BodyFrame):
            return self._on_body(msg, log_ns)
        if isinstance(msg, FusedHands):
            out = [Out(TOPIC_WEIGHTS, build_weights_json(msg), log_ns)]
            if self._due("hands", log_ns, 1.0 / self.settings.scene_hz):
                out.append(Out(TOPIC_HANDS, build_hands_update(msg, log_ns, self.settings), log_ns))
            return out
        if isinstance(msg, ArmState):
            return self._on_arm(msg, log_ns)
        if isinstance(msg, PlannerStatus):
            return [Out(TOPIC_PLANNER, build_planner_json(msg), log_ns)]
        if isinstance(msg, BaseState):
            self.base = msg
            return []
        if isinstance(msg, Calibration):
            if self.calibration_fixed:
                self.counters["calibration_ignored"] += 1
            elif self.calibration is None or codec.encode(msg) != codec.encode(self.calibration):
                self.calibration = msg
                self._static_due = True
            return []
        return []

    def _on_body(self, frame: BodyFrame, log_ns: int) -> list[Out]:
        cal = self.calibration
        if cal is None:
            self.counters["skeleton_uncalibrated"] += 1
            return []
        try:
            sc = cal.for_sensor(frame.sensor_id)
        except KeyError:
            self.counters["skeleton_unknown_sensor"] += 1
            return []
        update = build_skeleton_update(
            frame, sc, log_ns, self.settings, _sensor_color(cal, frame.sensor_id)
        )
        return [Out(skeleton_topic(frame.sensor_id), update, log_ns)]

    def _on_arm(self, state: ArmState, log_ns: int) -> list[Out]:
        self.arm = state
        out = [Out(TOPIC_ARM_STATUS, build_arm_json(state), log_ns)]
        if not self._due("arms", log_ns, 1.0 / self.settings.scene_hz):
            return out
        links = self.arm_links_in_robot_m(state.q_rad)
        out.append(Out(TOPIC_ARMS, build_arms_update(state, links, log_ns), log_ns))
        held = state.left.gripper_closed and state.right.gripper_closed
        if held:
            self._box_pose = box_pose_from_grippers(
                np.array(state.left.pose.position_in_robot_m, dtype=np.float64),
                np.array(state.right.pose.position_in_robot_m, dtype=np.float64),
                self.settings.box_size_m,
            )
        if self._box_pose is not None:
            centre, rot = self._box_pose.translation_m, self._box_pose.rotation
            update = build_box_update(centre, rot, self.settings.box_size_m, held, log_ns)
            out.append(Out(TOPIC_BOX, update, log_ns))
        return out

    def tick(self, log_ns: int) -> list[Out]:
        """``/tf`` at up to ``scene_hz``; the frusta when the calibration changed and every
        ``static_period_s``."""
        out: list[Out] = []
        known = self.calibration is not None or self.base is not None or self.arm is not None
        if known and self._due("tf", log_ns, 1.0 / self.settings.scene_hz):
            tf = build_transforms(log_ns, self.calibration, self.base, self.arm)
            out.append(Out(TOPIC_TF, tf, log_ns))
        if self.calibration is not None and (
            self._static_due or self._due("static", log_ns, self.settings.static_period_s)
        ):
            if self._static_due:
                self._static_due = False
                self._next_due["static"] = log_ns + round(self.settings.static_period_s * 1e9)
            out.append(
                Out(
                    TOPIC_FRUSTA,
                    build_frusta_update(self.calibration, log_ns, self.settings),
                    log_ns,
                )
            )
        return out
