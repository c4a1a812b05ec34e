"""A body-tracking depth sensor (Azure Kinect + K4ABT) observing the simulated world.

Geometry decides everything: a joint is seen when it is inside the field of view and range and
the rays from the sensor to it (for hands: the centre and points around the rim of the hand's
silhouette, a disk facing the sensor) miss the box, the
arm links, the ladder and the receiver's own limbs. How the tracker then behaves follows what the
real one does (SPEC §3):

* fully seen: MEDIUM confidence (K4ABT 1.x reports MEDIUM for measured joints), the true
  position plus a systematic bias (< 11 mm + 0.1 % of distance, the spec; plus, where the
  noise says so, a per-joint offset and an offset along the viewing ray towards the camera),
  temporally correlated noise and a white jitter (Student-t: heavy-tailed), each per joint
  class (the hands apart from the rest, ``NoiseSpec.hands``); a seen hand is now and then
  marked LOW anyway (``TrackerSpec.spurious_low_fraction``), as the real SDK does;
* partly seen: LOW confidence; the estimate follows the truth only as fast as the visible
  fraction allows and drifts (the tracker leans on its body prior), and mixed depth pixels at the
  occluder's edge make it snap towards the occluder now and then, more often the more is hidden:
  the flicker (high jerk) that the paper's weights detect before the data goes null;
* hidden: LOW confidence and the previous output repeated exactly;
* when too little of the torso is seen for a while, the body is lost and frames come empty.

The model never sees which fusion method consumes its frames, and it takes the same random
draws every frame whatever it sees (common random numbers): two runs of one seed with different
methods share their sensor noise frame by frame.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from handover.k4abt import NUM_JOINTS, Confidence, Joint
from handover.msgs import Body, BodyFrame
from handover.sim import geometry
from handover.sim.geometry import Boxes, Capsules, cast_rays, points_inside
from handover.sim.scenario import SensorSpec
from handover.spatial import (
    STANDARD_GRAVITY_MPS2,
    FloatArray,
    Pose,
    matrices_to_wxyz,
    quaternion_multiply_wxyz,
)

__all__ = [
    "BODY_CAPSULES",
    "HAND_LIKE",
    "TORSO_JOINTS",
    "SensorModel",
    "body_capsules",
    "camera_rotation_in_base",
]

TORSO_JOINTS = (
    Joint.PELVIS,
    Joint.SPINE_NAVEL,
    Joint.SPINE_CHEST,
    Joint.NECK,
    Joint.SHOULDER_LEFT,
    Joint.SHOULDER_RIGHT,
    Joint.HIP_LEFT,
    Joint.HIP_RIGHT,
    Joint.HEAD,
)
HAND_LIKE = (
    Joint.WRIST_LEFT,
    Joint.HAND_LEFT,
    Joint.HANDTIP_LEFT,
    Joint.THUMB_LEFT,
    Joint.WRIST_RIGHT,
    Joint.HAND_RIGHT,
    Joint.HANDTIP_RIGHT,
    Joint.THUMB_RIGHT,
)

#: (from joint, to joint, radius attribute of ReceiverSpec) for self-occlusion.
BODY_CAPSULES: tuple[tuple[Joint, Joint, str], ...] = (
    (Joint.PELVIS, Joint.SPINE_CHEST, "torso_radius_m"),
    (Joint.HEAD, Joint.HEAD, "head_radius_m"),
    (Joint.SHOULDER_LEFT, Joint.ELBOW_LEFT, "upper_arm_radius_m"),
    (Joint.SHOULDER_RIGHT, Joint.ELBOW_RIGHT, "upper_arm_radius_m"),
    (Joint.ELBOW_LEFT, Joint.WRIST_LEFT, "forearm_radius_m"),
    (Joint.ELBOW_RIGHT, Joint.WRIST_RIGHT, "forearm_radius_m"),
    (Joint.HIP_LEFT, Joint.KNEE_LEFT, "thigh_radius_m"),
    (Joint.HIP_RIGHT, Joint.KNEE_RIGHT, "thigh_radius_m"),
    (Joint.KNEE_LEFT, Joint.ANKLE_LEFT, "shank_radius_m"),
    (Joint.KNEE_RIGHT, Joint.ANKLE_RIGHT, "shank_radius_m"),
)

# Joints a limb capsule must not hide: its own end points, and the trunk for joints on it.
_OWN: dict[int, set[int]] = {}
for _ci, (_a, _b, _) in enumerate(BODY_CAPSULES):
    for _j in (_a, _b):
        _OWN.setdefault(int(_j), set()).add(_ci)
for _j in (
    Joint.SPINE_NAVEL,
    Joint.SPINE_CHEST,
    Joint.CLAVICLE_LEFT,
    Joint.CLAVICLE_RIGHT,
    Joint.HIP_LEFT,
    Joint.HIP_RIGHT,
    Joint.SHOULDER_LEFT,
    Joint.SHOULDER_RIGHT,
):
    _OWN.setdefault(int(_j), set()).add(0)
for _j in (
    Joint.NOSE,
    Joint.EYE_LEFT,
    Joint.EYE_RIGHT,
    Joint.EAR_LEFT,
    Joint.EAR_RIGHT,
    Joint.NECK,
):
    _OWN.setdefault(int(_j), set()).add(1)
# A hand is attached to its forearm: the forearm's end cap at the wrist is not in front of it.
for _side, _fore in (("LEFT", 4), ("RIGHT", 5)):
    for _name in ("HAND", "HANDTIP", "THUMB"):
        _OWN.setdefault(int(Joint[f"{_name}_{_side}"]), set()).add(_fore)


def camera_rotation_in_base(pitch_deg: float, yaw_deg: float) -> FloatArray:
    """base_R_camera for a K4A camera (x right, y down, z forward) aimed by pitch/yaw."""
    M = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: cam x,y,z
    # intrinsic: yaw about the robot's z, then pitch about the yawed lateral axis
    aim = Rotation.from_euler("ZY", [yaw_deg, -pitch_deg], degrees=True).as_matrix()
    return aim @ M  # type: ignore[no-any-return]


def _lag_cascade_std(dt: float, tau: float) -> float:
    """Stationary std of three first-order lags (each ``tau / 3``) driven by unit white noise
    per step: the discrete Lyapunov equation of the 3-state cascade."""
    from scipy.linalg import solve_discrete_lyapunov

    a = float(np.exp(-dt / (tau / 3.0)))
    b = 1.0 - a
    # state x_k = A x_{k-1} + B w_k, with each lag fed by the *updated* previous one
    A = np.array([[a, 0.0, 0.0], [b * a, a, 0.0], [b * b * a, b * a, a]])
    B = np.array([[b], [b * b], [b * b * b]])
    P = solve_discrete_lyapunov(A, B @ B.T)
    return float(np.sqrt(P[2, 2]))


def _build_mounts(
    spec: SensorSpec,
    base_R_cam: FloatArray,
    base_p_cam: FloatArray,
    move_rng: np.random.Generator | None,
) -> list[tuple[float, FloatArray, FloatArray]]:
    """(from time, base_R_camera, base_p_camera) after each of the spec's moves, in order."""
    out: list[tuple[float, FloatArray, FloatArray]] = []
    R, p = base_R_cam, base_p_cam
    for m in sorted(spec.moves, key=lambda m: m.at_s):
        dt = np.array(m.translation_m, dtype=np.float64)
        rv = np.radians(np.array(m.rotation_deg, dtype=np.float64))
        if m.random_direction:
            if move_rng is None:
                raise ValueError(
                    f"sensor {spec.sensor_id!r}: a move with random_direction needs the "
                    "repetition's move stream (SensorModel(..., move_rng=...))"
                )
            for v in (dt, rv):
                u = move_rng.normal(size=3)
                v[:] = u / np.linalg.norm(u) * np.linalg.norm(v)
        R = Rotation.from_rotvec(rv).as_matrix() @ R
        p = p + dt
        out.append((float(m.at_s), R, p))
    return out


#: A ray stops this short of its target joint, so that what touches the joint (a hand resting
#: on the box) does not hide it.
_RAY_END_MARGIN_M = 0.02


def body_capsules(joints_world: FloatArray, radii: dict[str, float]) -> Capsules:
    a = np.array([joints_world[x] for x, _, _ in BODY_CAPSULES])
    b = np.array([joints_world[y] for _, y, _ in BODY_CAPSULES])
    r = np.array([radii[name] for _, _, name in BODY_CAPSULES])
    return Capsules(a, b, r)


class SensorModel:
    """One simulated sensor. ``capture`` is called at each of its frame times."""

    def __init__(
        self,
        spec: SensorSpec,
        rng: np.random.Generator,
        hand_radius_m: float,
        move_rng: np.random.Generator | None = None,
    ) -> None:
        self.spec = spec
        self.rng = rng
        # The accelerometer draws from a child stream: the joints' draws stay what they were.
        self._imu_rng = rng.spawn(1)[0] if spec.imu is not None else None
        self._imu_track: deque[tuple[float, FloatArray]] = deque(maxlen=3)
        n = spec.noise
        self.base_R_cam = camera_rotation_in_base(spec.pitch_deg, spec.yaw_deg)
        self.base_p_cam = np.array(spec.position_in_robot_m, dtype=np.float64)
        self._mounts = _build_mounts(spec, self.base_R_cam, self.base_p_cam, move_rng)
        for a in (self.base_R_cam, self.base_p_cam, *(m for _, *rp in self._mounts for m in rp)):
            a.flags.writeable = False  # fixed mounts: pose_in_world's cache keys on them
        self._pose_cache: tuple[tuple[float, ...], Pose] | None = None
        self._ignore_all: NDArray[np.bool_] | None = None  # visibility's mask, per occluder count
        self._q_cam_world: tuple[Pose, FloatArray] | None = None
        # Per-joint noise parameters: the hands' class where the spec has one.
        hands = n.hands or n
        is_hand = np.zeros(NUM_JOINTS, dtype=bool)
        is_hand[[int(j) for j in HAND_LIKE]] = True
        self._is_hand = is_hand

        def per_joint(field: str) -> FloatArray:
            return np.where(is_hand, float(getattr(hands, field)), float(getattr(n, field)))

        self._white_sigma = per_joint("white_sigma_m")
        self._corr_sigma = per_joint("correlated_sigma_m")
        self._corr_tau = per_joint("correlation_time_s")
        # The wander's common part: one component per group (the body; each hand), mixed in
        # with weight √ρ; with ρ = 0 nothing extra is drawn (the same stream as before).
        rho = per_joint("joint_correlation")
        self._common: tuple[NDArray[np.intp], FloatArray, FloatArray] | None = None
        if rho.any():
            group = np.zeros(NUM_JOINTS, dtype=np.intp)
            for hj in HAND_LIKE:
                group[int(hj)] = 1 if hj.name.endswith("_LEFT") else 2
            self._common = (group, np.sqrt(1.0 - rho)[:, None], np.sqrt(rho)[:, None])
        self._view_bias = per_joint("view_bias_m")
        # Student-t jitter per class with finite degrees of freedom: (dof, joint rows)
        self._t_groups = [
            (float(c.white_dof), np.flatnonzero(mask))
            for c, mask in ((n, ~is_hand), (hands, is_hand))
            if np.isfinite(c.white_dof) and mask.any()
        ]
        dirs = rng.normal(size=(NUM_JOINTS, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        self.bias_const = dirs * rng.uniform(0.0, n.systematic_const_m, (NUM_JOINTS, 1))
        self.corr = self._unit_draws(rng) * self._corr_sigma[:, None]
        # Smooth (third-order) wander per class: lag states (3, 32, 3) and the input gain
        # that gives the stationary variance σ² at the nominal frame period.
        self._smooth = np.where(is_hand, hands.correlation_order == 3, n.correlation_order == 3)
        self._lags = np.zeros((3, NUM_JOINTS, 3))
        self._lag_gain = np.zeros(NUM_JOINTS)
        if self._smooth.any():
            dt0 = 1.0 / spec.rate_hz
            for k in np.flatnonzero(self._smooth):
                self._lag_gain[k] = self._corr_sigma[k] / _lag_cascade_std(dt0, self._corr_tau[k])
            # start in the stationary distribution: run the cascade in for a few time constants
            n_warm = int(np.ceil(5 * float(self._corr_tau[self._smooth].max()) * spec.rate_hz))
            for _ in range(n_warm):
                self._advance_smooth(dt0)
        bias_sigma = per_joint("bias_sigma_m")
        if bias_sigma.any():
            self.bias_const = self.bias_const + rng.normal(
                0.0, bias_sigma[:, None], (NUM_JOINTS, 3)
            )
        # the SDK's own doubt about a seen hand: a two-state chain per side
        self._spurious_low = np.zeros(2, dtype=bool)
        self.est: FloatArray | None = None  # tracker's current joint estimates (camera frame)
        self.out: FloatArray | None = None  # last output positions (camera frame)
        self.tracked = False
        self._below_since: float | None = None
        self._above_since: float | None = None
        self.t_last: float | None = None
        self.last_visibility: FloatArray = np.zeros(NUM_JOINTS)
        self.seq = 0
        self.clock_offset_ns = 0
        self.hand_radius_m = hand_radius_m
        half_h = np.tan(np.radians(spec.fov_horizontal_deg / 2))
        half_v = np.tan(np.radians(spec.fov_vertical_deg / 2))
        self._tan_fov = (half_h, half_v)
        # ray list: one per joint, plus (hand_samples - 1) rim points per hand-like joint
        n_rim = spec.tracker.hand_samples - 1
        ang = 2 * np.pi * np.arange(n_rim) / max(n_rim, 1)
        self._rim = np.column_stack([np.cos(ang), np.sin(ang)])  # (n_rim, 2) on the disk
        self._hand_like = np.array([int(j) for j in HAND_LIKE])
        # Rays are cast for the joints the system uses: the torso (is a body there?) and the
        # hands (where are they?). Legs and face joints get the field-of-view test only.
        self._traced = np.array(sorted({int(j) for j in (*TORSO_JOINTS, *HAND_LIKE)}))
        owners = [int(j) for j in self._traced] + [int(j) for j in HAND_LIKE for _ in range(n_rim)]
        self._owners = np.array(owners)
        self._n_traced = len(self._traced)
        self._counts = np.bincount(self._owners, minlength=NUM_JOINTS).astype(np.float64)
        self._ignore_body = np.zeros((len(owners), len(BODY_CAPSULES)), dtype=bool)
        for r, j in enumerate(owners):
            for c in _OWN.get(j, ()):
                self._ignore_body[r, c] = True

    def mount_at(self, t_s: float | None) -> tuple[FloatArray, FloatArray]:
        """(base_R_camera, base_p_camera) at simulated time ``t_s``: where the sensor's moves
        (``SensorSpec.moves``) have put it by then (None: as mounted)."""
        R, p = self.base_R_cam, self.base_p_cam
        if t_s is not None:
            for at_s, R_k, p_k in self._mounts:
                if t_s >= at_s:
                    R, p = R_k, p_k
        return R, p

    def pose_in_world(
        self, base_pose: FloatArray, base_height_m: float, t_s: float | None = None
    ) -> Pose:
        """``world_T_camera`` for the mobile base at ``base_pose`` (x, y, yaw), at simulated
        time ``t_s`` (None: the sensor as mounted, before any move)."""
        x, y, yaw = base_pose
        R, p = self.mount_at(t_s)
        # the base stands still for most of a run: the same inputs give the same pose
        key = (float(x), float(y), float(yaw), float(base_height_m), id(R), id(p))
        if self._pose_cache is not None and self._pose_cache[0] == key:
            return self._pose_cache[1]
        Rz = Rotation.from_euler("z", yaw).as_matrix()
        pose = Pose.from_rotation(np.array([x, y, base_height_m]) + Rz @ p, Rz @ R)
        self._pose_cache = (key, pose)
        return pose

    # -- visibility ---------------------------------------------------------------------------
    def _targets(self, pose: Pose, joints_world: FloatArray) -> FloatArray:
        """Joint centres, then rim points of each hand-like joint's silhouette disk."""
        if len(self._rim) == 0:
            return joints_world[self._traced]  # type: ignore[no-any-return]
        c = joints_world[self._hand_like]
        u = c - pose.translation_m
        u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
        # e1 = u × z, e2 = u × e1 (written out: np.cross costs more than the arithmetic here)
        e1 = np.column_stack([u[:, 1], -u[:, 0], np.zeros(len(u))])
        n1 = np.sqrt(e1[:, 0] ** 2 + e1[:, 1] ** 2)[:, None]
        e1 = np.where(n1 > 1e-6, e1 / np.maximum(n1, 1e-9), np.array([1.0, 0.0, 0.0]))
        e2 = np.column_stack(
            [
                u[:, 1] * e1[:, 2] - u[:, 2] * e1[:, 1],
                u[:, 2] * e1[:, 0] - u[:, 0] * e1[:, 2],
                u[:, 0] * e1[:, 1] - u[:, 1] * e1[:, 0],
            ]
        )
        r = self.hand_radius_m
        rim = (
            c[:, None, :]
            + r
            * (self._rim[None, :, 0:1] * e1[:, None, :] + self._rim[None, :, 1:2] * e2[:, None, :])
        ).reshape(-1, 3)
        return np.vstack([joints_world[self._traced], rim])

    def visibility(
        self,
        pose: Pose,
        joints_world: FloatArray,
        body: Capsules,
        occ_caps: Capsules,
        occ_boxes: Boxes,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Visible fraction per joint, distance per joint, occluder gap per joint (m).

        In one call to :mod:`handover._fastgeom` when it is built (the same arithmetic in the
        same order), else in numpy below (the specification)."""
        fast = geometry.compiled_module(None)
        if fast is not None:
            th, tv = self._tan_fov
            lo, hi = self.spec.range_m
            frac_c: FloatArray
            dist_c: FloatArray
            gap_c: FloatArray
            frac_c, dist_c, gap_c = fast.sensor_visibility(
                _f64(pose.translation_m), _f64(pose.rotation), _f64(joints_world),
                self._traced, self._hand_like, self._rim, float(self.hand_radius_m),
                np.array([th, tv, lo, hi], dtype=np.float64),
                _f64(occ_caps.a), _f64(occ_caps.b), _f64(occ_caps.r),
                _f64(body.a), _f64(body.b), _f64(body.r), self._ignore_body,
                _f64(occ_boxes.center), _f64(occ_boxes.rotation), _f64(occ_boxes.half_extent),
                self._owners, _RAY_END_MARGIN_M,
            )  # fmt: skip
            return frac_c, dist_c, gap_c
        targets = self._targets(pose, joints_world)
        th, tv = self._tan_fov
        lo, hi = self.spec.range_m

        def in_view_of(cam: FloatArray) -> tuple[NDArray[np.bool_], FloatArray]:
            z = cam[:, 2]
            d = np.linalg.norm(cam, axis=1)
            ok = (
                (z > 0)
                & (np.abs(cam[:, 0]) <= th * z)
                & (np.abs(cam[:, 1]) <= tv * z)
                & (d >= lo)
                & (d <= hi)
            )
            return ok, d

        in_view_all, dist_all = in_view_of(pose.apply_inverse(joints_world))
        in_view, dist = in_view_of(pose.apply_inverse(targets))
        # one capsule pass for the arms and the body (a limb never hides its own joints)
        caps = Capsules(
            np.vstack([occ_caps.a, body.a]),
            np.vstack([occ_caps.b, body.b]),
            np.concatenate([occ_caps.r, body.r]),
        )
        n_occ = len(occ_caps)
        if (
            self._ignore_all is None
            or self._ignore_all.shape[1] != n_occ + self._ignore_body.shape[1]
        ):
            # the occluders (arm links) never hide a joint's own limb: only the body's are masked
            self._ignore_all = np.hstack(
                [np.zeros((len(targets), n_occ), dtype=bool), self._ignore_body]
            )
        ignore = self._ignore_all
        hits = cast_rays(
            pose.translation_m,
            targets,
            caps,
            occ_boxes,
            ignore=ignore,
            end_margin_m=_RAY_END_MARGIN_M,
        )
        blocked = hits.blocked
        first = hits.first_hit_m
        # A hand resting on the box (or against a gripper) has no surface inside it: sample
        # points in occupied space do not count, rather than counting as hidden.
        nt = self._n_traced
        counted = np.ones(len(self._owners))
        counted[nt:] = ~points_inside(targets[nt:], occ_caps, occ_boxes)
        seen = (in_view & ~blocked).astype(np.float64) * counted
        n = np.bincount(self._owners, weights=counted, minlength=NUM_JOINTS)
        frac = in_view_all.astype(np.float64)  # untraced joints: field of view and range only
        frac[self._traced] = (
            np.bincount(self._owners, weights=seen, minlength=NUM_JOINTS) / np.maximum(n, 1.0)
        )[self._traced]
        gap_ray = np.where(np.isfinite(first), np.maximum(dist - first, 0.0), 0.0)
        gap = np.zeros(NUM_JOINTS)
        np.maximum.at(gap, self._owners, gap_ray)
        return frac, dist_all, gap

    # -- one frame ------------------------------------------------------------------------------
    def capture(
        self,
        t_s: float,
        host_time_ns: int,
        pose: Pose,
        joints_world: FloatArray,
        orient_world: FloatArray,
        body: Capsules,
        occ_caps: Capsules,
        occ_boxes: Boxes,
    ) -> BodyFrame:
        sp, tk, nz = self.spec, self.spec.tracker, self.spec.noise
        dt = (t_s - self.t_last) if self.t_last is not None else 1.0 / sp.rate_hz
        self.t_last = t_s
        frac, dist, gap = self.visibility(pose, joints_world, body, occ_caps, occ_boxes)
        self.last_visibility = frac
        torso_frac = float(np.mean(frac[list(TORSO_JOINTS)] >= 0.5))
        self._update_tracking(t_s, torso_frac)
        self.seq += 1
        frame_kw = dict(
            sensor_id=sp.sensor_id,
            seq=self.seq,
            sensor_time_ns=max(int(t_s * 1e9), 0),
            host_time_ns=max(host_time_ns, 0),
            accel_in_camera_mps2=self._accelerometer(t_s, dt, pose),
        )
        a = np.exp(-dt / self._corr_tau)[:, None]
        self.corr = a * self.corr + self._unit_draws(self.rng) * (
            self._corr_sigma[:, None] * np.sqrt(1 - a * a)
        )
        if self._smooth.any():
            self._advance_smooth(dt)
            self.corr[self._smooth] = self._lags[2][self._smooth]
        # Common random numbers: every frame takes the same draws from the stream, whatever is
        # seen and whether a body is tracked, so two runs of one seed whose robots move
        # differently (two fusion methods) see the same noise frame by frame: their paired
        # difference is the methods', not the noise's (README, "Paired runs").
        white = self.rng.normal(0.0, self._white_sigma[:, None], (NUM_JOINTS, 3))
        for dof, rows in self._t_groups:
            white[rows] = self.rng.standard_t(dof, (rows.size, 3)) * self._white_sigma[rows, None]
        drift_unit = self.rng.normal(0.0, 1.0, (NUM_JOINTS, 3))
        flicker_u, snap_u = self.rng.random((2, NUM_JOINTS))
        spurious = self._spurious_low_mask(dt) if tk.spurious_low_fraction > 0.0 else None
        if not self.tracked:
            self.est = None
            self.out = None
            return BodyFrame.trusted(bodies_in_view=0, body=None, **frame_kw)
        true_cam = pose.apply_inverse(joints_world)
        ray = true_cam / np.maximum(np.linalg.norm(true_cam, axis=1, keepdims=True), 1e-9)
        meas = (
            true_cam
            + self.bias_const
            + ray * (nz.systematic_fraction * dist - self._view_bias)[:, None]
            + self.corr
            + white
        )
        if self.est is None or self.out is None:
            self.est = meas.copy()
            self.out = meas.copy()
        full = frac >= tk.full_visibility
        hidden = frac <= tk.hidden_visibility
        partial = ~full & ~hidden
        est = self.est
        est[full] = meas[full]
        if partial.any():
            g = np.clip(tk.follow_gain * frac[partial], 0.0, 1.0)[:, None]
            est[partial] += g * (meas[partial] - est[partial])
            est[partial] += drift_unit[partial] * (tk.drift_sigma_m * np.sqrt(dt))
        out = est.copy()
        if partial.any():
            idx = np.flatnonzero(partial)
            p_flick = tk.flicker_probability * (1.0 - frac[idx])
            flick = flicker_u[idx] < p_flick
            if flick.any():
                fi = idx[flick]
                snap = np.minimum(gap[fi], tk.flicker_max_m) * snap_u[fi]
                out[fi] -= ray[fi] * snap[:, None]  # towards the sensor: the occluder's depth
        out[hidden] = self.out[hidden]  # the tracker repeats what it cannot see
        self.out = out
        conf = np.full(NUM_JOINTS, int(Confidence.MEDIUM), dtype=np.uint8)
        conf[~full] = int(Confidence.LOW)
        if spurious is not None:
            conf[spurious] = int(Confidence.LOW)
        # orientations: world → camera
        if self._q_cam_world is None or self._q_cam_world[0] is not pose:
            self._q_cam_world = (pose, matrices_to_wxyz(pose.rotation.T[None])[0])
        q_cam_world = self._q_cam_world[1]  # pose_in_world hands the same pose while still
        q_wxyz = quaternion_multiply_wxyz(q_cam_world[None, :], orient_world)
        body_msg = Body.trusted(
            body_id=1,
            position_in_camera_m=out.astype(np.float32),
            orientation_in_camera_wxyz=q_wxyz.astype(np.float32),
            confidence=conf,
        )
        return BodyFrame.trusted(bodies_in_view=1, body=body_msg, **frame_kw)

    def _accelerometer(self, t_s: float, dt: float, pose: Pose) -> FloatArray | None:
        """The accelerometer's mean over the frame, camera frame: the specific force (the
        camera's acceleration, by finite differences of its last three positions, plus g up)
        and the noise of ``rate_hz · dt`` samples averaged. A knock is a jolt: the frame it
        falls in reads far from 1 g."""
        imu = self.spec.imu
        if imu is None or self._imu_rng is None:
            return None
        self._imu_track.append((t_s, pose.translation_m.copy()))
        accel = np.zeros(3)
        if len(self._imu_track) == 3:
            (t0, p0), (t1, p1), (t2, p2) = self._imu_track
            if t2 > t1 > t0:
                accel = 2.0 * ((p2 - p1) / (t2 - t1) - (p1 - p0) / (t1 - t0)) / (t2 - t0)
        force_world = accel + np.array([0.0, 0.0, STANDARD_GRAVITY_MPS2])
        sigma = imu.accel_noise_density_ug * 1e-6 * STANDARD_GRAVITY_MPS2
        sigma *= np.sqrt(imu.rate_hz / 2.0) / np.sqrt(max(imu.rate_hz * max(dt, 1e-6), 1.0))
        reading = pose.rotation.T @ force_world + self._imu_rng.normal(0.0, sigma, 3)
        full_scale = imu.full_scale_g * STANDARD_GRAVITY_MPS2  # a knock's jolt saturates it
        return np.asarray(np.clip(reading, -full_scale, full_scale), dtype=np.float64)

    def _unit_draws(self, rng: np.random.Generator) -> FloatArray:
        """Standard normal draws (32, 3) for the wander, each joint's correlated with its
        group's by the class's ``joint_correlation``."""
        e = rng.normal(0.0, 1.0, (NUM_JOINTS, 3))
        if self._common is None:
            return e
        group, own, shared = self._common
        c = rng.normal(0.0, 1.0, (3, 3))  # (group, axis)
        return own * e + shared * c[group]

    def _advance_smooth(self, dt: float) -> None:
        a = np.exp(-dt / (self._corr_tau / 3.0))[:, None]
        w = self._unit_draws(self.rng) * self._lag_gain[:, None]
        lags = self._lags
        lags[0] = a * lags[0] + (1.0 - a) * w
        lags[1] = a * lags[1] + (1.0 - a) * lags[0]
        lags[2] = a * lags[2] + (1.0 - a) * lags[1]

    def _spurious_low_mask(self, dt: float) -> NDArray[np.bool_]:
        """Advance each side's two-state chain (seen hand marked LOW or not) by ``dt``."""
        tk = self.spec.tracker
        p_exit = min(dt / tk.spurious_low_mean_s, 1.0)
        f = tk.spurious_low_fraction
        p_enter = min(p_exit * f / (1.0 - f), 1.0)  # stationary share of LOW = f
        u = self.rng.random(2)
        self._spurious_low = np.where(self._spurious_low, u >= p_exit, u < p_enter)
        mask = np.zeros(NUM_JOINTS, dtype=bool)
        for side, on in zip(("LEFT", "RIGHT"), self._spurious_low, strict=True):
            if on:
                for name in ("WRIST", "HAND", "HANDTIP", "THUMB"):
                    mask[int(Joint[f"{name}_{side}"])] = True
        return mask

    def _update_tracking(self, t_s: float, torso_frac: float) -> None:
        tk = self.spec.tracker
        ok = torso_frac >= tk.body_min_visible_fraction
        if ok:
            self._below_since = None
            if self._above_since is None:
                self._above_since = t_s
            if not self.tracked and t_s - self._above_since >= tk.body_found_after_s:
                self.tracked = True
        else:
            self._above_since = None
            if self._below_since is None:
                self._below_since = t_s
            if self.tracked and t_s - self._below_since >= tk.body_lost_after_s:
                self.tracked = False


def _f64(a: FloatArray) -> FloatArray:
    return np.ascontiguousarray(a, dtype=np.float64)
