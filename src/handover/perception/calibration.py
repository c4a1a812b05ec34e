"""Sensor calibration of paper section III-B: sensor-to-sensor (Horn) and hand-eye (Nelder-Mead).

Frames and names
    ``a_T_b`` maps a point expressed in frame ``b`` to frame ``a``:
    ``p_in_a = a_T_b.apply(p_in_b)``, and ``a_T_b.compose(b_T_c)`` is ``a_T_c``. Camera
    frames follow K4A (+x right, +y down, +z forward); the robot frame is x forward, y left,
    z up. Lengths are metres, times nanoseconds.

Pipeline (eq. 1-2)
    1. ``build_joint_pairs`` pairs the joints both sensors see (confidence ≥ MEDIUM), putting
       sensor B's samples on sensor A's timestamps by linear interpolation;
       ``solve_sensor_to_sensor`` fits ``a_T_b`` (paper: ``S1_T_S2``, A = top) with Horn's
       closed form inside an outlier-rejection loop, optionally searching the clock offset.
    2. ``solve_hand_eye`` fits ``robot_T_sensor`` (paper: ``R_T_S1``) on end-effector points by
       Nelder-Mead, started from Horn.
    3. ``build_calibration`` composes ``robot_T_other = robot_T_reference · reference_T_other``
       and fills the ``handover.msgs.Calibration`` message.

Everything here is pure: numpy in, frozen values out, no I/O.

RMSE convention: ``rmse_xyz_m`` is the per-axis RMS of the fit residuals and ``rmse_m`` the RMS
of their Euclidean norms, so ``rmse_m == ‖rmse_xyz_m‖``. The paper's figures do not satisfy
this identity (‖(0.0105, 0.0095, 0.0152)‖ = 0.0208 m, not 0.0241 m; ‖(0.0050, 0.0060, 0.0129)‖
= 0.0151 m, not 0.0167 m), so they were computed some other way (per-axis figures with the
bias removed, perhaps, or on other data); we do not try to reproduce that.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize, minimize_scalar
from scipy.spatial.transform import Rotation

from handover.k4abt import NUM_JOINTS, Confidence
from handover.msgs.calibration import Calibration, SensorCalibration

__all__ = [
    "HAND_EYE_CSV_HEADER",
    "BodyTrack",
    "CalibrationFit",
    "FitMethod",
    "HandEyeCsvError",
    "HandEyeSamples",
    "JointPairs",
    "RigidTransform",
    "build_calibration",
    "build_joint_pairs",
    "format_fit_report",
    "read_hand_eye_csv",
    "solve_hand_eye",
    "solve_horn",
    "solve_horn_robust",
    "solve_sensor_to_sensor",
]

FloatArray = NDArray[np.float64]
FitMethod = Literal["horn", "nelder_mead"]

#: Columns of the hand-eye CSV, in metres: the end effector seen by the sensor, and by the robot.
HAND_EYE_CSV_HEADER: tuple[str, ...] = (
    "sensor_x",
    "sensor_y",
    "sensor_z",
    "robot_x",
    "robot_y",
    "robot_z",
)

# 1.4826 · MAD estimates σ of a normal distribution.
_MAD_TO_SIGMA = 1.482602218505602
# Residual scale floor (m): exact data has MAD 0, and dividing by it would reject everything.
_MIN_SIGMA_M = 1e-9
# Rotation matrices further than this from orthonormal are rejected, not silently fixed.
_ORTHO_TOL = 1e-6
# Point sets whose spread off their main line is below this (m, RMS) are collinear.
_COLLINEAR_TOL_M = 1e-6
# Offset-search cost for offsets where too few pairs exist: large but finite for Brent.
_NO_PAIRS_COST = 1e6


def _frozen_array(value: ArrayLike, dtype: Any, shape: tuple[int, ...], name: str) -> NDArray[Any]:
    arr = np.array(value, dtype=dtype)  # private copy, so the caller cannot mutate it later
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    arr.flags.writeable = False
    return arr


def _points(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected an (N, 3) array of points in metres, got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise ValueError(f"{name}: expected finite coordinates, row {bad} is {arr[bad].tolist()}")
    return arr


# --------------------------------------------------------------------------------------------
# Rigid transforms
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class RigidTransform:
    """A proper rigid motion ``a_T_b``: ``p_in_a = rotation @ p_in_b + translation_m``.

    Both arrays are read-only copies. ``rotation`` must be orthonormal with determinant +1
    (within 1e-6); it is validated, never silently re-orthonormalised.
    """

    rotation: FloatArray
    translation_m: FloatArray

    def __post_init__(self) -> None:
        rot = _frozen_array(self.rotation, np.float64, (3, 3), "rotation")
        trans = _frozen_array(self.translation_m, np.float64, (3,), "translation_m")
        if not (np.isfinite(rot).all() and np.isfinite(trans).all()):
            raise ValueError("RigidTransform: expected finite rotation and translation")
        ortho_err = float(np.abs(rot @ rot.T - np.eye(3)).max())
        if ortho_err > _ORTHO_TOL or np.linalg.det(rot) <= 0.0:
            raise ValueError(
                "RigidTransform: expected a proper rotation matrix (R Rᵀ = I, det R = +1); "
                f"got |R Rᵀ - I|max = {ortho_err:.2e}, det = {np.linalg.det(rot):.6f}"
            )
        object.__setattr__(self, "rotation", rot)
        object.__setattr__(self, "translation_m", trans)

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def identity(cls) -> RigidTransform:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_rotation(cls, rotation: Rotation, translation_m: ArrayLike) -> RigidTransform:
        """From a scipy ``Rotation`` and a translation in metres."""
        return cls(rotation.as_matrix(), np.asarray(translation_m, dtype=np.float64))

    @classmethod
    def from_wxyz(cls, wxyz: ArrayLike, translation_m: ArrayLike) -> RigidTransform:
        """From a quaternion w, x, y, z (normalised here) and a translation in metres."""
        q = np.asarray(wxyz, dtype=np.float64)
        if q.shape != (4,) or not np.isfinite(q).all() or float(np.linalg.norm(q)) < 1e-9:
            raise ValueError(f"expected a non-zero finite quaternion w, x, y, z; got {q.tolist()}")
        return cls.from_rotation(Rotation.from_quat(q, scalar_first=True), translation_m)

    @classmethod
    def from_rotvec(cls, rotvec_rad: ArrayLike, translation_m: ArrayLike) -> RigidTransform:
        """From a rotation vector (axis × angle, radians) and a translation in metres."""
        return cls.from_rotation(Rotation.from_rotvec(np.asarray(rotvec_rad, float)), translation_m)

    @classmethod
    def from_matrix(cls, matrix: ArrayLike) -> RigidTransform:
        """From a 4×4 homogeneous matrix whose last row is (0, 0, 0, 1)."""
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"expected a 4x4 homogeneous matrix, got shape {m.shape}")
        if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
            raise ValueError(f"expected last row (0, 0, 0, 1), got {m[3].tolist()}")
        return cls(m[:3, :3], m[:3, 3])

    # -- conversion -----------------------------------------------------------------------
    def as_matrix(self) -> FloatArray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation_m
        return m

    def as_rotation(self) -> Rotation:
        return Rotation.from_matrix(self.rotation)

    def as_wxyz(self) -> FloatArray:
        """Unit quaternion w, x, y, z with w ≥ 0 (the canonical one of the ±q pair)."""
        q: FloatArray = self.as_rotation().as_quat(canonical=True, scalar_first=True)
        return q / float(np.linalg.norm(q))

    @property
    def rotation_angle_rad(self) -> float:
        """Angle of the rotation part, in [0, π]."""
        return float(np.linalg.norm(self.as_rotation().as_rotvec()))

    # -- algebra --------------------------------------------------------------------------
    def apply(self, points_m: ArrayLike) -> FloatArray:
        """Map points of shape (3,) or (..., 3) from frame b to frame a."""
        p = np.asarray(points_m, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(f"expected points of shape (..., 3), got {p.shape}")
        out: FloatArray = p @ self.rotation.T + self.translation_m
        return out

    def inverse(self) -> RigidTransform:
        """``b_T_a`` from ``a_T_b``."""
        rot_t = self.rotation.T
        return RigidTransform(rot_t, -rot_t @ self.translation_m)

    def compose(self, other: RigidTransform) -> RigidTransform:
        """``a_T_b.compose(b_T_c) == a_T_c`` (apply ``other`` first)."""
        return RigidTransform(
            self.rotation @ other.rotation,
            self.rotation @ other.translation_m + self.translation_m,
        )

    def __matmul__(self, other: RigidTransform) -> RigidTransform:
        return self.compose(other)

    def __repr__(self) -> str:
        rv = np.degrees(self.as_rotation().as_rotvec())
        return (
            f"RigidTransform(translation_m={np.round(self.translation_m, 6).tolist()}, "
            f"rotvec_deg={np.round(rv, 4).tolist()})"
        )


# --------------------------------------------------------------------------------------------
# Horn's closed form
# --------------------------------------------------------------------------------------------


def _check_not_collinear(points_m: FloatArray, name: str) -> None:
    if len(points_m) < 3:
        raise ValueError(f"{name}: expected at least 3 non-collinear points, got {len(points_m)}")
    centred = points_m - points_m.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    off_line_rms_m = float(sv[1]) / math.sqrt(len(points_m))
    if off_line_rms_m < max(_COLLINEAR_TOL_M, 1e-9 * float(sv[0])):
        raise ValueError(
            f"{name}: expected at least 3 non-collinear points; the {len(points_m)} points given "
            f"lie on a line (RMS spread off it {off_line_rms_m:.2e} m), so the rotation about "
            "that line is undetermined"
        )


def _weights(weights: ArrayLike | None, n: int) -> FloatArray:
    if weights is None:
        return np.ones(n)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n,):
        raise ValueError(f"weights: expected shape ({n},), got {w.shape}")
    if not (np.isfinite(w).all() and (w >= 0.0).all()) or float(w.sum()) <= 0.0:
        raise ValueError("weights: expected finite non-negative values with a positive sum")
    return w


def solve_horn(
    points_in_a_m: ArrayLike,
    points_in_b_m: ArrayLike,
    weights: ArrayLike | None = None,
) -> RigidTransform:
    """``a_T_b`` minimising Σ wᵢ ‖aᵢ − (R bᵢ + t)‖², by Horn's unit-quaternion closed form.

    Horn (1987), "Closed-form solution of absolute orientation using unit quaternions": the
    optimal rotation is the eigenvector of the largest eigenvalue of a symmetric 4×4 matrix N
    built from the cross-covariance of the centred point sets; the translation then maps the
    weighted centroid of b onto that of a. The scale is fixed to 1 (both sets are metric).
    Raises ``ValueError`` unless there are at least 3 non-collinear points with weight > 0.
    """
    a = _points(points_in_a_m, "points_in_a_m")
    b = _points(points_in_b_m, "points_in_b_m")
    if a.shape != b.shape:
        raise ValueError(
            f"expected the same number of points in a and b, got {len(a)} and {len(b)}"
        )
    w = _weights(weights, len(a))
    used = w > 0.0
    _check_not_collinear(b[used], "points_in_b_m")
    _check_not_collinear(a[used], "points_in_a_m")

    wn = w / w.sum()
    centroid_a = wn @ a
    centroid_b = wn @ b
    # S[i, j] = Σ w b'_i a'_j: b is Horn's "left" set, rotated onto the "right" set a.
    s = (b - centroid_b).T @ ((a - centroid_a) * wn[:, None])
    sxx, sxy, sxz = s[0]
    syx, syy, syz = s[1]
    szx, szy, szz = s[2]
    n_mat = np.array(
        [
            [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
            [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
            [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
            [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
        ]
    )
    _, eigvecs = np.linalg.eigh(n_mat)  # ascending eigenvalues: the last one is the largest
    q_wxyz = eigvecs[:, -1]
    rotation = Rotation.from_quat(q_wxyz, scalar_first=True)
    translation = centroid_a - rotation.apply(centroid_b)
    return RigidTransform.from_rotation(rotation, translation)


# --------------------------------------------------------------------------------------------
# Fit results and robust fitting
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class CalibrationFit:
    """A fitted ``target_T_source`` with its residuals.

    ``residuals_m`` holds ``target − transform(source)`` for the ``n_points`` points used in the
    final fit (the inliers); ``n_rejected`` more were dropped as outliers. ``inlier_mask``
    (when given) marks the inliers among all candidate points. ``time_offset_ns`` is the
    source sensor's clock offset used for pairing: add it to the source timestamps to put
    them on the target's clock (as ``SensorCalibration.time_offset_ns``).
    """

    transform: RigidTransform
    rmse_xyz_m: FloatArray
    rmse_m: float
    n_points: int
    n_rejected: int
    residuals_m: FloatArray
    method: FitMethod = "horn"
    time_offset_ns: int = 0
    inlier_mask: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "rmse_xyz_m", _frozen_array(self.rmse_xyz_m, np.float64, (3,), "rmse_xyz_m")
        )
        res = _frozen_array(self.residuals_m, np.float64, (self.n_points, 3), "residuals_m")
        object.__setattr__(self, "residuals_m", res)
        if self.inlier_mask is not None:
            mask = np.array(self.inlier_mask, dtype=np.bool_)
            if mask.ndim != 1 or int(mask.sum()) != self.n_points:
                raise ValueError(
                    f"inlier_mask: expected a 1-D mask with {self.n_points} True entries"
                )
            mask.flags.writeable = False
            object.__setattr__(self, "inlier_mask", mask)


def _fit_from_residuals(
    transform: RigidTransform,
    residuals_m: FloatArray,
    *,
    method: FitMethod,
    n_rejected: int = 0,
    time_offset_ns: int = 0,
    inlier_mask: NDArray[np.bool_] | None = None,
) -> CalibrationFit:
    rmse_xyz = np.sqrt(np.mean(np.square(residuals_m), axis=0))
    return CalibrationFit(
        transform=transform,
        rmse_xyz_m=rmse_xyz,
        rmse_m=float(np.sqrt(np.mean(np.sum(np.square(residuals_m), axis=1)))),
        n_points=len(residuals_m),
        n_rejected=n_rejected,
        residuals_m=residuals_m,
        method=method,
        time_offset_ns=time_offset_ns,
        inlier_mask=inlier_mask,
    )


def _inliers(
    residuals_m: FloatArray, scale_from: NDArray[np.bool_], k_sigma: float
) -> NDArray[np.bool_]:
    # Per-axis robust scale (MAD), because the Kinect's depth (z) noise exceeds its lateral
    # noise; a point is an outlier when its scaled distance from the median exceeds k_sigma
    # (for Gaussian noise that distance² is χ²(3): k = 4 drops ~0.1 % of good points).
    ref = residuals_m[scale_from]
    centre = np.median(ref, axis=0)
    sigma = _MAD_TO_SIGMA * np.median(np.abs(ref - centre), axis=0)
    sigma = np.maximum(sigma, _MIN_SIGMA_M)
    dist = np.sqrt(np.sum(np.square((residuals_m - centre) / sigma), axis=1))
    return np.asarray(dist <= k_sigma)


def solve_horn_robust(
    points_in_a_m: ArrayLike,
    points_in_b_m: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    k_sigma: float = 4.0,
    max_iterations: int = 10,
) -> CalibrationFit:
    """Horn inside a reject-and-refit loop: fit, drop points beyond ``k_sigma`` robust σ, refit.

    σ is estimated per axis from the median absolute deviation of the current inliers'
    residuals, so up to ~half the points may be gross outliers before the scale breaks down.
    Rejected points are re-tested every round and may come back. Stops when the inlier set
    no longer changes or after ``max_iterations`` refits. Residuals and RMSE are unweighted.
    """
    if k_sigma <= 0.0 or max_iterations < 0:
        raise ValueError(
            f"expected k_sigma > 0 and max_iterations ≥ 0, got {k_sigma} and {max_iterations}"
        )
    a = _points(points_in_a_m, "points_in_a_m")
    b = _points(points_in_b_m, "points_in_b_m")
    if a.shape != b.shape:
        raise ValueError(
            f"expected the same number of points in a and b, got {len(a)} and {len(b)}"
        )
    w = _weights(weights, len(a))
    usable = w > 0.0
    mask = usable.copy()
    transform = solve_horn(a[mask], b[mask], w[mask])
    for _ in range(max_iterations):
        residuals = a - transform.apply(b)
        new_mask = _inliers(residuals, mask, k_sigma) & usable
        if np.array_equal(new_mask, mask):
            break
        if int(new_mask.sum()) < 3:
            raise ValueError(
                f"outlier rejection left {int(new_mask.sum())} points; expected at least 3 "
                f"(k_sigma={k_sigma} may be too small for these data)"
            )
        mask = new_mask
        transform = solve_horn(a[mask], b[mask], w[mask])
    residuals = a[mask] - transform.apply(b[mask])
    return _fit_from_residuals(
        transform,
        residuals,
        method="horn",
        n_rejected=int(usable.sum() - mask.sum()),
        inlier_mask=mask,
    )


# --------------------------------------------------------------------------------------------
# Sensor-to-sensor calibration from body tracks
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class BodyTrack:
    """One sensor's time series of one tracked body (32 K4ABT joints, camera frame, metres).

    ``times_ns`` must increase strictly (the sensor's own clock); frames where the body was
    not tracked are simply absent. Joints with confidence NONE may hold NaN; any other joint
    must be finite.
    """

    times_ns: NDArray[np.int64]
    positions_in_camera_m: FloatArray
    confidence: NDArray[np.uint8]

    def __post_init__(self) -> None:
        times = np.array(self.times_ns)
        if times.ndim != 1 or times.dtype.kind not in "iu":
            raise ValueError(
                f"times_ns: expected a 1-D integer array, got {times.dtype} {times.shape}"
            )
        times = times.astype(np.int64)
        n = len(times)
        if n > 1 and not (np.diff(times) > 0).all():
            bad = int(np.flatnonzero(np.diff(times) <= 0)[0])
            raise ValueError(
                f"times_ns: expected strictly increasing times; sample {bad + 1} "
                f"({times[bad + 1]}) does not follow sample {bad} ({times[bad]})"
            )
        times.flags.writeable = False
        pos = _frozen_array(
            self.positions_in_camera_m, np.float64, (n, NUM_JOINTS, 3), "positions_in_camera_m"
        )
        conf_raw = np.asarray(self.confidence)
        if conf_raw.dtype.kind not in "iu" or (
            conf_raw.size
            and not (conf_raw.min() >= Confidence.NONE and conf_raw.max() <= Confidence.HIGH)
        ):
            raise ValueError("confidence: expected integer K4ABT levels 0 (NONE) to 3 (HIGH)")
        conf = _frozen_array(conf_raw, np.uint8, (n, NUM_JOINTS), "confidence")
        bad_pos = (conf > Confidence.NONE) & ~np.isfinite(pos).all(axis=2)
        if bad_pos.any():
            t, j = (int(x) for x in np.argwhere(bad_pos)[0])
            raise ValueError(
                f"positions_in_camera_m: sample {t} joint {j} has confidence {int(conf[t, j])} "
                "but a non-finite position; expected finite positions unless confidence is NONE"
            )
        object.__setattr__(self, "times_ns", times)
        object.__setattr__(self, "positions_in_camera_m", pos)
        object.__setattr__(self, "confidence", conf)

    def __len__(self) -> int:
        return len(self.times_ns)


@dataclass(frozen=True, slots=True, eq=False)
class JointPairs:
    """Joint positions seen by both sensors at the same instant, ready for ``solve_horn``.

    ``points_in_b_m`` are sensor B's positions linearly interpolated onto sensor A's timestamps
    ``times_ns`` (A's clock), using ``time_offset_ns`` (added to B's times). ``weights`` are the
    inverse relative noise variances of the pairs: interpolating between two noisy B samples at
    fraction α leaves ((1−α)² + α²) of B's variance, so with equal noise in both sensors a pair
    has variance ∝ 1 + (1−α)² + α², and weight 2 / (1 + (1−α)² + α²) ∈ [1, 4/3].
    ``frames_a`` and ``joints`` say which A sample and which joint each pair comes from.
    """

    points_in_a_m: FloatArray
    points_in_b_m: FloatArray
    weights: FloatArray
    times_ns: NDArray[np.int64]
    frames_a: NDArray[np.int64]
    joints: NDArray[np.int64]
    time_offset_ns: int

    def __post_init__(self) -> None:
        for name in ("points_in_a_m", "points_in_b_m", "weights", "times_ns", "frames_a", "joints"):
            getattr(self, name).flags.writeable = False

    def __len__(self) -> int:
        return len(self.weights)


def build_joint_pairs(
    samples_a: BodyTrack,
    samples_b: BodyTrack,
    *,
    time_offset_ns: int = 0,
    min_confidence: Confidence = Confidence.MEDIUM,
    max_gap_ns: int = 50_000_000,
    joints: tuple[int, ...] | None = None,
) -> JointPairs:
    """Pair the joints of A and B that both sensors see at A's timestamps.

    B's times plus ``time_offset_ns`` are B's samples on A's clock. For each A sample, B is
    linearly interpolated between the two B samples around it; a pair is kept when those two
    B samples are at most ``max_gap_ns`` apart (no interpolation across tracking gaps), and the
    joint's confidence is ≥ ``min_confidence`` in A and in every B sample it is built from.
    ``joints`` restricts the pairing to some joint indices (default: all 32).
    """
    if max_gap_ns <= 0:
        raise ValueError(f"max_gap_ns: expected a positive duration, got {max_gap_ns}")
    if len(samples_b) < 2:
        raise ValueError(
            f"samples_b: expected at least 2 samples to interpolate, got {len(samples_b)}"
        )
    tb = samples_b.times_ns + np.int64(time_offset_ns)
    ta = samples_a.times_ns
    k = np.clip(np.searchsorted(tb, ta, side="right") - 1, 0, len(tb) - 2)
    t0, t1 = tb[k], tb[k + 1]
    alpha = (ta - t0).astype(np.float64) / (t1 - t0).astype(np.float64)
    frame_ok = (alpha >= 0.0) & (alpha <= 1.0) & ((t1 - t0) <= max_gap_ns)

    level = int(min_confidence)
    conf_a = samples_a.confidence
    conf_b = samples_b.confidence
    al = alpha[:, None]
    # A B sample that gets zero interpolation weight need not be trusted.
    ok = (
        frame_ok[:, None]
        & (conf_a >= level)
        & ((conf_b[k] >= level) | (al == 1.0))
        & ((conf_b[k + 1] >= level) | (al == 0.0))
    )
    if joints is not None:
        keep = np.zeros(NUM_JOINTS, dtype=np.bool_)
        keep[list(joints)] = True
        ok &= keep[None, :]
    pa = samples_a.positions_in_camera_m
    # NaN joints (confidence NONE) would poison 0·NaN; the mask already excludes them.
    pb0 = np.nan_to_num(samples_b.positions_in_camera_m[k])
    pb1 = np.nan_to_num(samples_b.positions_in_camera_m[k + 1])
    pb = (1.0 - al)[..., None] * pb0 + al[..., None] * pb1
    ok &= np.isfinite(pa).all(axis=2)

    frames, joint_idx = np.nonzero(ok)
    a_used = alpha[frames]
    return JointPairs(
        points_in_a_m=pa[frames, joint_idx],
        points_in_b_m=pb[frames, joint_idx],
        weights=2.0 / (1.0 + np.square(1.0 - a_used) + np.square(a_used)),
        times_ns=ta[frames],
        frames_a=frames.astype(np.int64),
        joints=joint_idx.astype(np.int64),
        time_offset_ns=int(time_offset_ns),
    )


def _pairs_fit(pairs: JointPairs, k_sigma: float, max_iterations: int) -> CalibrationFit:
    if len(pairs) < 3:
        raise ValueError(
            f"only {len(pairs)} joint pairs seen by both sensors at time offset "
            f"{pairs.time_offset_ns} ns; expected at least 3 non-collinear (check the "
            "confidence threshold, max_gap_ns, and that the tracks overlap in time)"
        )
    return solve_horn_robust(
        pairs.points_in_a_m,
        pairs.points_in_b_m,
        pairs.weights,
        k_sigma=k_sigma,
        max_iterations=max_iterations,
    )


def solve_sensor_to_sensor(
    samples_a: BodyTrack,
    samples_b: BodyTrack,
    *,
    min_confidence: Confidence = Confidence.MEDIUM,
    max_gap_ns: int = 50_000_000,
    time_offset_ns: int = 0,
    max_time_offset_ns: int | None = None,
    time_offset_step_ns: int = 10_000_000,
    k_sigma: float = 4.0,
    max_iterations: int = 10,
    joints: tuple[int, ...] | None = None,
) -> CalibrationFit:
    """``a_T_b`` (paper: ``S1_T_S2``, A = the reference/top sensor) from two body tracks.

    Pairs joints with ``build_joint_pairs`` and fits them with ``solve_horn_robust``.

    With ``max_time_offset_ns`` set, B's clock offset is estimated too, in three steps:

    1. a grid over ``time_offset_ns`` ± ``max_time_offset_ns`` (``time_offset_step_ns`` apart),
       scoring each offset by the mean weighted squared residual of its robust fit: a wrong
       offset pairs joints from different instants, which adds residual ∝ the body's speed
       (the pair weights cancel the interpolation's noise reduction, so the score has no
       ripple at the frame period);
    2. bounded scalar minimisation of the same score around the best grid point;
    3. a polish that solves Σ w r·v = 0, where r are the residuals and v the velocity of the
       joint in A (central difference of A's neighbouring samples, so its noise is
       independent of r): to first order r = (δ − δ*)·v, so this is unbiased. The residual
       score alone is not: with unflagged occlusions (joints a few cm off, as in files
       without confidence) it leans ~1-4 ms towards offsets where the two sensors' frames
       coincide, because rejection trims such errors differently at different
       interpolation fractions.

    Otherwise B is paired with ``time_offset_ns`` as given. The returned fit carries the
    offset used in ``time_offset_ns`` (add it to B's timestamps to put them on A's clock).
    """

    def fit_at(offset_ns: int) -> tuple[CalibrationFit, JointPairs]:
        pairs = build_joint_pairs(
            samples_a,
            samples_b,
            time_offset_ns=offset_ns,
            min_confidence=min_confidence,
            max_gap_ns=max_gap_ns,
            joints=joints,
        )
        fit = replace(_pairs_fit(pairs, k_sigma, max_iterations), time_offset_ns=offset_ns)
        return fit, pairs

    if max_time_offset_ns is None:
        return fit_at(int(time_offset_ns))[0]
    if max_time_offset_ns <= 0 or time_offset_step_ns <= 0:
        raise ValueError(
            "expected positive max_time_offset_ns and time_offset_step_ns, got "
            f"{max_time_offset_ns} and {time_offset_step_ns}"
        )

    def cost_at(offset_ns: int) -> float:
        fit, pairs = fit_at(offset_ns)
        assert fit.inlier_mask is not None  # solve_horn_robust always sets it
        weights = pairs.weights[fit.inlier_mask]
        return float(np.mean(weights * np.sum(np.square(fit.residuals_m), axis=1)))

    lo = int(time_offset_ns) - int(max_time_offset_ns)
    hi = int(time_offset_ns) + int(max_time_offset_ns)
    coarse = _search_time_offset(cost_at, lo, hi, int(time_offset_step_ns))
    velocities = _velocities_in_a(samples_a, min_confidence, max_gap_ns, k_sigma)
    offset = coarse
    for _ in range(_MAX_POLISH_STEPS):
        fit, pairs = fit_at(offset)
        step_ns = _offset_correction_ns(fit, pairs, velocities)
        # Stay where the coarse search put us: the linearisation holds within a grid cell.
        new = min(
            max(round(offset - step_ns), coarse - time_offset_step_ns), coarse + time_offset_step_ns
        )
        new = min(max(new, lo), hi)
        if abs(new - offset) < _POLISH_TOL_NS:
            offset = new
            break
        offset = new
    return fit_at(offset)[0]


# The polish converges geometrically (velocity noise only slows it); 10 µs is far below
# anything a 30 Hz tracker can resolve.
_MAX_POLISH_STEPS = 30
_POLISH_TOL_NS = 10_000


def _velocities_in_a(
    samples_a: BodyTrack, min_confidence: Confidence, max_gap_ns: int, k_sigma: float
) -> FloatArray:
    """(T, 32, 3) joint velocities in A (m/s) by central difference; NaN where unknown."""
    vel = np.full(samples_a.positions_in_camera_m.shape, np.nan)
    n = len(samples_a)
    if n < 3:
        return vel
    t = samples_a.times_ns
    p = samples_a.positions_in_camera_m
    c = samples_a.confidence >= int(min_confidence)
    span = t[2:] - t[:-2]
    ok = (span <= 2 * max_gap_ns)[:, None] & c[2:] & c[:-2]
    diff = (p[2:] - p[:-2]) / (span.astype(np.float64) * 1e-9)[:, None, None]
    vel[1:-1] = np.where(ok[..., None], diff, np.nan)
    # A glitch in a neighbouring sample makes a wild velocity: drop those, like outliers.
    flat = vel.reshape(-1, 3)
    known = np.isfinite(flat).all(axis=1)
    if known.sum() >= 3:
        wild = known.copy()
        wild[known] = ~_inliers(flat[known], np.ones(int(known.sum()), bool), k_sigma)
        flat[wild] = np.nan
    return vel


def _offset_correction_ns(
    fit: CalibrationFit, pairs: JointPairs, velocities_in_a: FloatArray
) -> float:
    """δ − δ* from Σ w r·v / Σ w |v|² over the inliers (0 when no velocity is known)."""
    assert fit.inlier_mask is not None
    mask = fit.inlier_mask
    v = velocities_in_a[pairs.frames_a[mask], pairs.joints[mask]]
    known = np.isfinite(v).all(axis=1)
    if not known.any():
        return 0.0
    w = pairs.weights[mask][known]
    r = fit.residuals_m[known]
    v = v[known]
    den = float(np.sum(w * np.sum(v * v, axis=1)))
    if den <= 0.0:
        return 0.0
    return float(np.sum(w * np.sum(r * v, axis=1))) / den * 1e9


def _search_time_offset(cost_at: Callable[[int], float], lo: int, hi: int, step_ns: int) -> int:
    def cost(offset_ns: float) -> float:
        try:
            return cost_at(round(offset_ns))
        except ValueError:  # too few pairs at this offset
            return _NO_PAIRS_COST

    grid = np.unique(np.append(np.arange(lo, hi, step_ns, dtype=np.int64), hi))
    costs = [cost(float(d)) for d in grid]
    i = int(np.argmin(costs))
    if costs[i] >= _NO_PAIRS_COST:
        raise ValueError(
            f"no time offset in {lo}..{hi} ns gives at least 3 joint pairs seen by both sensors"
        )
    # Refine inside the grid cells around the best point; keep the grid point if Brent's
    # answer is no better (the cost is only piecewise smooth: inlier sets change).
    res = minimize_scalar(
        cost,
        bounds=(float(max(lo, grid[i] - step_ns)), float(min(hi, grid[i] + step_ns))),
        method="bounded",
        options={"xatol": 1e5},  # 0.1 ms, well below a 33 ms frame period
    )
    if res.success and float(res.fun) <= costs[i]:
        return round(float(res.x))
    return int(grid[i])


# --------------------------------------------------------------------------------------------
# Hand-eye calibration
# --------------------------------------------------------------------------------------------


def solve_hand_eye(
    points_in_sensor_m: ArrayLike,
    points_in_robot_m: ArrayLike,
    initial: RigidTransform | None = None,
    *,
    initial_step: float = 0.02,
    xatol: float = 1e-10,
    fatol: float = 1e-16,
    max_evaluations: int = 40_000,
) -> CalibrationFit:
    """``robot_T_sensor`` by Nelder-Mead on the end-effector points, as in the paper.

    Minimises the mean squared distance ‖p_robot − robot_T_sensor(p_sensor)‖² over six
    parameters: a translation (m) and a rotation vector (rad) applied on top of ``initial``
    (default: Horn's closed form on the same points). The rotation is taken about the
    centroid of the mapped points so that the two parameter groups are decoupled and the
    simplex is well conditioned; ``initial_step`` sizes the initial simplex (m and rad).
    Raises ``ValueError`` with fewer than 3 non-collinear points, ``RuntimeError`` if the
    simplex does not converge within ``max_evaluations``.
    """
    sensor = _points(points_in_sensor_m, "points_in_sensor_m")
    robot = _points(points_in_robot_m, "points_in_robot_m")
    if sensor.shape != robot.shape:
        raise ValueError(
            f"expected as many sensor points as robot points, got {len(sensor)} and {len(robot)}"
        )
    _check_not_collinear(sensor, "points_in_sensor_m")
    _check_not_collinear(robot, "points_in_robot_m")
    start = solve_horn(robot, sensor) if initial is None else initial
    mapped0 = start.apply(sensor)
    centre = mapped0.mean(axis=0)
    offsets0 = mapped0 - centre

    def candidate(x: FloatArray) -> tuple[Rotation, FloatArray]:
        return Rotation.from_rotvec(x[3:]), centre + x[:3]

    def cost(x: FloatArray) -> float:
        rot, origin = candidate(x)
        diff = robot - (rot.apply(offsets0) + origin)
        return float(np.mean(np.sum(np.square(diff), axis=1)))

    simplex = np.vstack([np.zeros(6), initial_step * np.eye(6)])
    res = minimize(
        cost,
        np.zeros(6),
        method="Nelder-Mead",
        options={
            "initial_simplex": simplex,
            "xatol": xatol,
            "fatol": fatol,
            "maxiter": max_evaluations,
            "maxfev": max_evaluations,
        },
    )
    if not res.success:
        raise RuntimeError(
            f"Nelder-Mead did not converge: {res.message} after {res.nfev} evaluations"
        )
    rot, origin = candidate(np.asarray(res.x, dtype=np.float64))
    # p ↦ rot·(start(p) − centre) + origin, written as one rigid transform.
    delta = RigidTransform.from_rotation(rot, origin - rot.apply(centre))
    transform = delta.compose(start)
    return _fit_from_residuals(transform, robot - transform.apply(sensor), method="nelder_mead")


@dataclass(frozen=True, slots=True, eq=False)
class HandEyeSamples:
    """End-effector positions seen by the sensor and computed by forward kinematics (metres)."""

    points_in_sensor_m: FloatArray
    points_in_robot_m: FloatArray

    def __post_init__(self) -> None:
        n = len(np.asarray(self.points_in_sensor_m))
        for name in ("points_in_sensor_m", "points_in_robot_m"):
            object.__setattr__(
                self, name, _frozen_array(getattr(self, name), np.float64, (n, 3), name)
            )

    def __len__(self) -> int:
        return len(self.points_in_sensor_m)


class HandEyeCsvError(ValueError):
    """The hand-eye CSV is malformed; ``line`` is the 1-based line number (0: whole file)."""

    def __init__(self, line: int, message: str) -> None:
        super().__init__(f"line {line}: {message}" if line else message)
        self.line = line


def read_hand_eye_csv(text: str) -> HandEyeSamples:
    """Parse the hand-eye CSV text: header ``sensor_x,sensor_y,sensor_z,robot_x,robot_y,robot_z``.

    One end-effector observation per row, in metres. Blank lines and lines starting with
    ``#`` are skipped. Raises ``HandEyeCsvError`` naming the line of the first problem.
    """
    rows: list[list[float]] = []
    header_seen = False
    expected = ",".join(HAND_EYE_CSV_HEADER)
    for line_no, line in enumerate(io.StringIO(text), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = [f.strip() for f in next(csv.reader([stripped]))]
        if not header_seen:
            if tuple(fields) != HAND_EYE_CSV_HEADER:
                raise HandEyeCsvError(
                    line_no, f"expected the header {expected!r}, got {stripped!r}"
                )
            header_seen = True
            continue
        if len(fields) != len(HAND_EYE_CSV_HEADER):
            raise HandEyeCsvError(
                line_no,
                f"expected {len(HAND_EYE_CSV_HEADER)} values ({expected}), got {len(fields)}",
            )
        values: list[float] = []
        for name, field_text in zip(HAND_EYE_CSV_HEADER, fields, strict=True):
            try:
                value = float(field_text)
            except ValueError:
                raise HandEyeCsvError(
                    line_no, f"{name}: expected a number in metres, got {field_text!r}"
                ) from None
            if not math.isfinite(value):
                raise HandEyeCsvError(
                    line_no, f"{name}: expected a finite number, got {field_text!r}"
                )
            values.append(value)
        rows.append(values)
    if not header_seen:
        raise HandEyeCsvError(0, f"empty hand-eye CSV: expected the header {expected!r} and rows")
    if not rows:
        raise HandEyeCsvError(0, "hand-eye CSV has a header but no data rows")
    data = np.array(rows, dtype=np.float64)
    return HandEyeSamples(points_in_sensor_m=data[:, :3], points_in_robot_m=data[:, 3:])


# --------------------------------------------------------------------------------------------
# The calibration message
# --------------------------------------------------------------------------------------------


def _sensor_calibration(
    sensor_id: str,
    robot_T_sensor: RigidTransform,
    fit: CalibrationFit | None,
    method: Literal["horn", "nelder_mead", "composed", "manual"],
    time_offset_ns: int,
) -> SensorCalibration:
    return SensorCalibration(
        sensor_id=sensor_id,
        position_in_robot_m=robot_T_sensor.translation_m,
        orientation_in_robot_wxyz=robot_T_sensor.as_wxyz(),
        time_offset_ns=int(time_offset_ns),
        method=method,
        rmse_xyz_m=None if fit is None else fit.rmse_xyz_m,
        rmse_m=None if fit is None else fit.rmse_m,
        n_points=0 if fit is None else fit.n_points,
    )


def build_calibration(
    reference_sensor: str,
    robot_T_reference: CalibrationFit | RigidTransform,
    others: Mapping[str, tuple[CalibrationFit | RigidTransform, int]],
    calibration_id: str,
    created_ns: int,
    *,
    note: str = "",
) -> Calibration:
    """The ``Calibration`` of eq. 2: ``robot_T_other = robot_T_reference · reference_T_other``.

    ``robot_T_reference`` is the hand-eye result (paper ``R_T_S1``); ``others`` maps each other
    sensor id to (``reference_T_other`` fit or transform, its clock offset in ns). Methods:
    the reference sensor gets its fit's method (``nelder_mead`` from ``solve_hand_eye``,
    ``horn`` for a Horn fit used directly) or ``manual`` for a bare transform; the others are
    ``composed``. RMSE fields and ``n_points`` come from each sensor's own fit (for the others:
    the sensor-to-sensor fit against the reference). Raises ``ValueError`` if the reference
    also appears among ``others``; pydantic's ``ValidationError`` for invalid ids or values.
    """
    if reference_sensor in others:
        raise ValueError(
            f"reference sensor {reference_sensor!r} must not appear in others "
            f"({', '.join(others)}): it is calibrated by robot_T_reference"
        )
    if isinstance(robot_T_reference, CalibrationFit):
        ref_fit: CalibrationFit | None = robot_T_reference
        robot_T_ref = robot_T_reference.transform
        ref_method: Literal["horn", "nelder_mead", "manual"] = robot_T_reference.method
    else:
        ref_fit, robot_T_ref, ref_method = None, robot_T_reference, "manual"
    sensors = [_sensor_calibration(reference_sensor, robot_T_ref, ref_fit, ref_method, 0)]
    for sensor_id, (ref_T_other, offset_ns) in others.items():
        if isinstance(ref_T_other, CalibrationFit):
            fit: CalibrationFit | None = ref_T_other
            transform = ref_T_other.transform
        else:
            fit, transform = None, ref_T_other
        sensors.append(
            _sensor_calibration(
                sensor_id, robot_T_ref.compose(transform), fit, "composed", offset_ns
            )
        )
    return Calibration(
        calibration_id=calibration_id,
        created_ns=created_ns,
        reference_sensor=reference_sensor,
        sensors=tuple(sensors),
        note=note,
    )


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def format_fit_report(fit: CalibrationFit, name: str = "") -> str:
    """Human-readable summary in the paper's terms (RMSE per axis and Euclidean, metres).

    Example::

        top_T_bottom (horn): 18204 points, 31 rejected as outliers, time offset +40.0 ms
          RMSE (x, y, z) = (0.0141, 0.0142, 0.0140) m, Euclidean 0.0244 m
          translation (0.1000, -0.5000, 1.2000) m, rotation 35.00° about (0.000, 1.000, 0.000)
    """
    t = fit.transform
    angle = t.rotation_angle_rad
    rotvec = t.as_rotation().as_rotvec()
    axis = rotvec / angle if angle > 1e-12 else np.array([0.0, 0.0, 1.0])
    head = f"{name} ({fit.method})" if name else f"{fit.method} fit"
    head += f": {fit.n_points} points"
    if fit.n_rejected:
        head += f", {fit.n_rejected} rejected as outliers"
    if fit.time_offset_ns:
        head += f", time offset {fit.time_offset_ns / 1e6:+.1f} ms"
    rx, ry, rz = (float(v) for v in fit.rmse_xyz_m)
    tx, ty, tz = (float(v) for v in t.translation_m)
    ax, ay, az = (float(v) for v in axis)
    return (
        f"{head}\n"
        f"  RMSE (x, y, z) = ({rx:.4f}, {ry:.4f}, {rz:.4f}) m, Euclidean {fit.rmse_m:.4f} m\n"
        f"  translation ({tx:.4f}, {ty:.4f}, {tz:.4f}) m, "
        f"rotation {math.degrees(angle):.2f}° about ({ax:.3f}, {ay:.3f}, {az:.3f})"
    )
