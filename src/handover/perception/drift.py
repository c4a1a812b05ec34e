"""Calibration drift: is a sensor still where its calibration says, relative to the reference?

Every non-reference sensor's joints are compared with the reference sensor's at the same
instant (the reference interpolated onto the other's aligned time), on joints both see with
confidence ≥ MEDIUM: the torso, clavicles, shoulders, hips and head by default (the four spine
joints alone lie almost on a line, so they cannot pin the rotation about it). Both are mapped
through the calibration into the reference camera frame; the residual of joint ``j`` is
``r_j = p_ref,j − ref_T_other(p_other,j) − μ_j``, where ``μ_j`` is that joint's disagreement
left after calibration (:class:`~handover.msgs.ResidualModel`; zero without one).

A sensor that moved shows as a rigid motion of its joints, so each frame's residuals are
reduced to the small rigid correction that best explains them, ``s = (δt, δθ)`` (a
translation at the reference camera's origin and a rotation vector, by linear least squares:
``r_j ≈ δt + δθ × x_j``). Over a sliding window (``window_s``) the mean correction ``s̄`` is
tested against what the calibration promises, with a χ² test on 6 degrees of freedom:

    T² = s̄ᵀ C⁻¹ s̄,    C = C_noise + C_bias + C_calibration

* ``C_noise``: the sensors' slow wander, per axis ``σ`` per joint, correlated between the
  joints of one frame by ``ρ`` (real pairs: the body fit moves as a whole) and in time with
  correlation time ``τ``: the window mean of ``n`` frames keeps
  ``κ/n = (1 + 2 Σ_k (1 − k/n) e^{−kΔt/τ}) / n`` of a frame's variance (the effective sample
  size is ``n/κ``), so a 2 s window of 30 Hz frames with ``τ`` = 0.5 s is worth ~2.7 frames,
  not 60;
* ``C_bias``: how far each joint's mean disagreement ``μ_j`` may move with pose and person
  (``bias_sigma_m``; fixed over the window, so not reduced by averaging);
* ``C_calibration``: the calibration's own promised error
  (:class:`~handover.msgs.CalibrationUncertainty` of both sensors, or the settings' prior),
  propagated to the rigid correction at the reference camera.

Under "nothing moved" ``T²`` is χ²(6); the test flags at ``χ²₆`` quantile ``1 − α`` with
``α = false_alarms_per_hour · window_s / 3600`` (one independent window per window length),
and clears once ``T²`` stays under the median of χ²(6) for ``clear_s``. The noise model comes
from the calibration file (measured on the calibration session) or, without one, from the
settings (priors from the fitted sensor model and real synchronised pairs).

With two sensors the test cannot say *which* one moved: it flags the non-reference sensor of
the pair that disagrees. Pure: arrays in, values out.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from functools import cache

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator
from scipy.special import gammainccinv, gammaincinv

from handover.k4abt import NUM_JOINTS, RIGID_TORSO_JOINTS, Confidence, check_joint_indices
from handover.msgs import CalibrationUncertainty, ResidualModel
from handover.spatial import FloatArray, Pose

__all__ = [
    "DRIFT_JOINTS",
    "DriftMonitor",
    "DriftParams",
    "DriftState",
    "FrameFeature",
    "build_calibration_uncertainty",
    "build_relative_uncertainty",
    "drift_gauges",
    "effective_sample_factor",
    "frame_feature",
    "pooled_estimate",
    "skew",
    "window_covariance",
    "window_statistic",
]

#: Torso first (the most stable joints), then what spreads them in all three axes.
DRIFT_JOINTS: tuple[int, ...] = RIGID_TORSO_JOINTS

_DOF = 6


class DriftParams(BaseModel):
    """The drift test (module docstring). The priors are used when the calibration carries
    no :class:`~handover.msgs.ResidualModel` / :class:`~handover.msgs.CalibrationUncertainty`."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    joints: tuple[int, ...] = DRIFT_JOINTS
    #: Sliding window of the test (s): longer is more sensitive to small drifts, slower to flag.
    window_s: float = Field(default=2.0, gt=0.0, le=60.0)
    #: The stated false-alarm rate of the test on a sensor that did not move (per hour).
    false_alarms_per_hour: float = Field(default=0.1, gt=0.0, le=100.0)
    #: A flag clears after the statistic stays under χ²₆'s ``clear_quantile`` (the median by
    #: default) this long.
    clear_s: float = Field(default=1.0, ge=0.0)
    clear_quantile: float = Field(default=0.5, gt=0.0, lt=1.0)
    #: The test runs at most this often (Hz of sensor time).
    evaluate_hz: float = Field(default=10.0, gt=0.0, le=1000.0)
    #: Frames with fewer joints seen by both are skipped; a window needs this many frames
    #: before it decides anything (half of a 2 s window at 30 Hz).
    min_joints: int = Field(default=5, ge=3, le=NUM_JOINTS)
    min_window_frames: int = Field(default=30, ge=3)
    #: The reference is interpolated between two frames at most this far apart (ms).
    max_pair_gap_ms: float = Field(default=50.0, gt=0.0)
    # -- priors: the fitted sensor model (torso wander 4.7 mm per sensor and axis, τ 0.5 s:
    # √2 · 4.7 ≈ 7 mm between two sensors) and the real synchronised pairs (andyj1 h04-28:
    # residuals of one frame correlated 0.6 between torso joints). The 3 mm bias allowance is
    # the fitted model's; sensors with larger unmeasured offsets (the spec sheet allows 11 mm
    # per joint) exceed it: their calibration needs a measured ResidualModel (docs/drift.md).
    residual_sigma_m: float = Field(default=0.007, gt=0.0, le=1.0)
    joint_correlation: float = Field(default=0.6, ge=0.0, lt=1.0)
    correlation_time_s: float = Field(default=0.5, gt=0.0, le=60.0)
    bias_sigma_m: float = Field(default=0.003, ge=0.0, le=1.0)
    #: Prior for a calibration that states no uncertainty: relative to the reference.
    calibration_rotation_sigma_deg: float = Field(default=0.5, ge=0.0, le=20.0)
    calibration_translation_sigma_m: float = Field(default=0.005, ge=0.0, le=1.0)

    @field_validator("joints")
    @classmethod
    def _joints(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        return check_joint_indices(v)

    @property
    def alpha(self) -> float:
        """Per-window false-alarm probability."""
        return min(self.false_alarms_per_hour * self.window_s / 3600.0, 0.5)

    @property
    def flag_threshold(self) -> float:
        return _chi2_isf(self.alpha)

    @property
    def clear_threshold(self) -> float:
        return _chi2_ppf(self.clear_quantile)


# The χ² quantiles as scipy.stats.chi2 computes them (its _isf and _ppf), without importing
# scipy.stats (~1 s at each service's start); cached: the test asks for the same few at every
# frame.
@cache
def _chi2_isf(p: float) -> float:
    return float(2.0 * gammainccinv(_DOF / 2.0, p))


@cache
def _chi2_ppf(p: float) -> float:
    return float(2.0 * gammaincinv(_DOF / 2.0, p))


@dataclass(frozen=True, slots=True)
class DriftState:
    """The drift test's verdict on one non-reference sensor, against the reference."""

    sensor_id: str
    reference: str
    flagged: bool
    #: When the flag was raised (aligned sensor time, ns); None while not flagged.
    since_ns: int | None
    #: The last window's statistic (χ²(6) under "nothing moved") and its threshold.
    statistic: float
    threshold: float
    #: The last window's rigid disagreement: translation at the body (mm), rotation (deg).
    translation_mm: float
    rotation_deg: float
    #: Frames in the last window (0: not enough data yet).
    n_frames: int
    #: Aligned sensor time of the last evaluation (ns), None before the first.
    evaluated_ns: int | None


def skew(v: FloatArray) -> FloatArray:
    """``[v]×`` such that ``skew(v) @ w == v × w``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _error_map(robot_T_camera: Pose) -> FloatArray:
    """(6, 6): a sensor's calibration error (rotation about its camera origin, translation of
    it, robot frame) → the rigid error of its mapping at the robot origin (δt, δθ)."""
    o = robot_T_camera.translation_m
    a = np.zeros((6, 6))
    a[:3, 3:] = np.eye(3)  # δt ← β
    a[:3, :3] = skew(o)  # δt ← −α × o = [o]× α
    a[3:, :3] = np.eye(3)  # δθ ← α
    return a


def _to_frame(ref_T_robot: Pose) -> FloatArray:
    """(6, 6): a rigid correction (δt at the robot origin, δθ), robot frame → (δt at the
    reference camera origin, δθ), reference camera axes."""
    rot = ref_T_robot.rotation
    c = ref_T_robot.inverse().translation_m  # the camera origin in the robot frame
    m = np.zeros((6, 6))
    m[:3, :3] = rot
    m[:3, 3:] = rot @ skew(c).T  # δt_c = δt + δθ × c = δt − [c]× δθ
    m[3:, 3:] = rot
    return m


def build_relative_uncertainty(
    robot_T_reference: Pose,
    robot_T_other: Pose,
    reference: CalibrationUncertainty,
    other: CalibrationUncertainty,
) -> FloatArray:
    """(6, 6) covariance of the rigid disagreement (reference minus other; δt at the reference
    camera origin, δθ; reference camera axes) that the two calibrations' errors can explain.

    An error relative to the reference moves only the other sensor; errors relative to the
    robot move both independently.
    """
    parts = []
    for u, pose, sign in ((reference, robot_T_reference, 1.0), (other, robot_T_other, -1.0)):
        if u is reference and other.relative_to == "reference":
            continue  # composed through the reference: its error is common to both
        d = np.diag([u.rotation_sigma_rad**2] * 3 + [u.translation_sigma_m**2] * 3)
        a = sign * _error_map(pose)
        parts.append(a @ d @ a.T)
    cov = np.sum(parts, axis=0)
    m = _to_frame(robot_T_reference.inverse())
    return m @ cov @ m.T  # type: ignore[no-any-return]


@dataclass
class _Sample:
    t_ns: int
    points_m: FloatArray  # (J, 3) camera frame
    ok: np.ndarray  # (J,) confidence ≥ MEDIUM


@dataclass(frozen=True, slots=True, eq=False)
class FrameFeature:
    """One frame's rigid disagreement with the reference (:func:`frame_feature`)."""

    t_ns: int
    s: FloatArray  # (6,) rigid correction, δt at the reference camera origin, δθ
    noise: FloatArray  # (6, 6) one frame's noise covariance (σ² with ρ)
    minv: FloatArray  # (6, 6) (GᵀG)⁻¹ for the bias term
    centroid_m: FloatArray  # (3,) the points' centroid (reference camera frame)


class _Pair:
    """One non-reference sensor against the reference."""

    def __init__(self, sensor_id: str, reference: str, params: DriftParams) -> None:
        self.sensor_id = sensor_id
        self.reference = reference
        self.p = params
        self.pending: deque[_Sample] = deque(maxlen=64)
        self.features: deque[FrameFeature] = deque()
        self.ref_T_other = Pose.identity()
        self.mean_m = np.zeros((len(params.joints), 3))
        self.sigma_m = params.residual_sigma_m
        self.rho = params.joint_correlation
        self.tau_s = params.correlation_time_s
        self.bias_sigma_m = params.bias_sigma_m
        self.cal_cov = np.eye(_DOF) * 1e-12
        self.flagged = False
        self.since_ns: int | None = None
        self.clear_since_ns: int | None = None
        self.statistic = 0.0
        self.translation_mm = 0.0
        self.rotation_deg = 0.0
        self.n_frames = 0
        self.evaluated_ns: int | None = None
        self.next_eval_ns = 0

    def state(self) -> DriftState:
        return DriftState(
            self.sensor_id,
            self.reference,
            self.flagged,
            self.since_ns if self.flagged else None,
            self.statistic,
            self.p.flag_threshold,
            self.translation_mm,
            self.rotation_deg,
            self.n_frames,
            self.evaluated_ns,
        )


class DriftMonitor:
    """Feed every accepted frame (aligned time, camera-frame joints, confidence); read
    :meth:`states`. :meth:`set_calibration` after every calibration change."""

    def __init__(self, sensor_ids: tuple[str, ...], reference: str, params: DriftParams) -> None:
        if reference not in sensor_ids:
            raise ValueError(f"reference sensor {reference!r} is not among {list(sensor_ids)}")
        self.p = params
        self.reference = reference
        self.sensor_ids = sensor_ids
        self._joints = np.array(params.joints, dtype=np.intp)
        self._ref: deque[_Sample] = deque(maxlen=32)
        self._pairs = {s: _Pair(s, reference, params) for s in sensor_ids if s != reference}

    # -- configuration ----------------------------------------------------------------------
    def set_calibration(
        self,
        sensor_id: str,
        ref_T_other: Pose,
        calibration_cov: FloatArray,
        residual: ResidualModel | None,
        *,
        reset: bool,
    ) -> None:
        """The transform the other sensor is mapped with (into the reference camera frame),
        what its calibration promises (:func:`build_relative_uncertainty`), its residual model.
        ``reset`` drops the window (the features were computed with another transform)."""
        pr = self._pairs[sensor_id]
        pr.ref_T_other = ref_T_other
        pr.cal_cov = np.asarray(calibration_cov, dtype=np.float64) + np.eye(_DOF) * 1e-12
        p = self.p
        pr.mean_m = np.zeros((len(p.joints), 3))
        pr.sigma_m, pr.rho, pr.tau_s, pr.bias_sigma_m = (
            p.residual_sigma_m,
            p.joint_correlation,
            p.correlation_time_s,
            p.bias_sigma_m,
        )
        if residual is not None:
            index = {j: k for k, j in enumerate(residual.joints)}
            for k, j in enumerate(p.joints):
                if j in index:
                    pr.mean_m[k] = residual.mean_in_reference_m[index[j]]
            pr.sigma_m = residual.sigma_m
            pr.rho = residual.joint_correlation
            pr.tau_s = residual.correlation_time_s
            pr.bias_sigma_m = residual.bias_sigma_m
        if reset:
            pr.features.clear()
            pr.pending.clear()
            pr.n_frames = 0
            pr.clear_since_ns = None

    def states(self) -> tuple[DriftState, ...]:
        return tuple(pr.state() for pr in self._pairs.values())

    def flagged(self) -> tuple[str, ...]:
        return tuple(s for s, pr in self._pairs.items() if pr.flagged)

    # -- input ------------------------------------------------------------------------------
    def add_frame(
        self,
        sensor_id: str,
        t_ns: int,
        positions_in_camera_m: FloatArray | None,
        confidence: np.ndarray | None,
    ) -> None:
        if not self.p.enabled or positions_in_camera_m is None or confidence is None:
            return
        pts = np.asarray(positions_in_camera_m, dtype=np.float64)[self._joints]
        ok = (np.asarray(confidence)[self._joints] >= int(Confidence.MEDIUM)) & np.isfinite(
            pts
        ).all(axis=1)
        sample = _Sample(int(t_ns), pts, ok)
        if sensor_id == self.reference:
            self._ref.append(sample)
            for pr in self._pairs.values():
                self._drain(pr)
        elif sensor_id in self._pairs:
            pr = self._pairs[sensor_id]
            pr.pending.append(sample)
            self._drain(pr)

    def _drain(self, pr: _Pair) -> None:
        """Pair the other sensor's waiting frames with the reference frames around them."""
        if not self._ref:
            return
        gap = self.p.max_pair_gap_ms * 1e6
        newest = self._ref[-1].t_ns
        oldest = self._ref[0].t_ns
        while pr.pending and pr.pending[0].t_ns <= newest:
            o = pr.pending.popleft()
            if o.t_ns < oldest:
                continue
            r = self._interpolate(o.t_ns, gap)
            if r is not None:
                self._add_pair(pr, o, r)

    def _interpolate(self, t_ns: int, gap_ns: float) -> _Sample | None:
        ref = self._ref
        for k in range(len(ref) - 1, 0, -1):
            a, b = ref[k - 1], ref[k]
            if a.t_ns <= t_ns <= b.t_ns:
                if b.t_ns - a.t_ns > gap_ns:
                    return None
                w = (t_ns - a.t_ns) / max(b.t_ns - a.t_ns, 1)
                return _Sample(t_ns, (1.0 - w) * a.points_m + w * b.points_m, a.ok & b.ok)
        if ref[-1].t_ns == t_ns:
            return ref[-1]
        return None

    def _add_pair(self, pr: _Pair, other: _Sample, ref: _Sample) -> None:
        ok = other.ok & ref.ok
        if int(ok.sum()) < self.p.min_joints:
            return
        x = pr.ref_T_other.apply(other.points_m[ok])  # other's joints, reference camera frame
        f = frame_feature(other.t_ns, ref.points_m[ok] - pr.mean_m[ok], x, pr.sigma_m, pr.rho)
        if f is not None:
            pr.features.append(f)
            self._evaluate(pr, other.t_ns)

    # -- the test ---------------------------------------------------------------------------
    def _evaluate(self, pr: _Pair, now_ns: int) -> None:
        p = self.p
        w_ns = int(p.window_s * 1e9)
        while pr.features and pr.features[0].t_ns < now_ns - w_ns:
            pr.features.popleft()
        if now_ns < pr.next_eval_ns:
            return
        pr.next_eval_ns = now_ns + int(1e9 / p.evaluate_hz)
        n = len(pr.features)
        pr.n_frames = n
        if n < p.min_window_frames:
            pr.n_frames = 0
            return
        stat, trans_mm, rot_deg = window_statistic(
            list(pr.features), pr.tau_s, pr.bias_sigma_m, pr.cal_cov
        )
        pr.statistic, pr.translation_mm, pr.rotation_deg = stat, trans_mm, rot_deg
        pr.evaluated_ns = now_ns
        if not pr.flagged:
            if stat > p.flag_threshold:
                pr.flagged, pr.since_ns, pr.clear_since_ns = True, now_ns, None
            return
        if stat >= p.clear_threshold:
            pr.clear_since_ns = None
        elif pr.clear_since_ns is None:
            pr.clear_since_ns = now_ns
        elif now_ns - pr.clear_since_ns >= p.clear_s * 1e9:
            pr.flagged, pr.since_ns, pr.clear_since_ns = False, None, None


def frame_feature(
    t_ns: int, ref_m: FloatArray, other_m: FloatArray, sigma_m: float, rho: float
) -> FrameFeature | None:
    """One frame's rigid correction ``s`` with ``ref_m ≈ other_m + δt + δθ × other_m`` (both
    (J, 3), reference camera frame) by least squares, and its noise covariance for per-axis
    scatter ``sigma_m`` correlated ``rho`` between joints. None for collinear joints."""
    x = other_m
    r = ref_m - x
    n = len(x)
    # G_j = [I, −[x_j]×]: r_j ≈ δt + δθ × x_j
    g = np.zeros((n, 3, 6))
    g[:, :, :3] = np.eye(3)
    g[:, 0, 4], g[:, 0, 5] = x[:, 2], -x[:, 1]
    g[:, 1, 3], g[:, 1, 5] = -x[:, 2], x[:, 0]
    g[:, 2, 3], g[:, 2, 4] = x[:, 1], -x[:, 0]
    gm = g.reshape(3 * n, 6)
    m = gm.T @ gm
    if n < 3 or np.linalg.cond(m) > 1e12:
        return None  # collinear joints: the rotation about their line is unknown
    minv = np.asarray(np.linalg.inv(m), dtype=np.float64)
    s = minv @ (gm.T @ r.reshape(-1))
    ssum = g.sum(axis=0)  # (3, 6): Σ_j G_j, the common-mode direction
    common = minv @ ssum.T @ ssum @ minv
    noise = sigma_m**2 * ((1.0 - rho) * minv + rho * common)
    return FrameFeature(int(t_ns), s, noise, minv, x.mean(axis=0))


def window_covariance(
    features: list[FrameFeature], tau_s: float, bias_sigma_m: float
) -> FloatArray:
    """(6, 6) covariance of the mean correction of ``features``: the wander, correlated in
    time (effective sample size), plus the per-joint bias allowance (not averaged away)."""
    n = len(features)
    kappa = effective_sample_factor(np.array([f.t_ns for f in features]), tau_s)
    noise = np.mean([f.noise for f in features], axis=0) * (kappa / n)
    bias = bias_sigma_m**2 * np.mean([f.minv for f in features], axis=0)
    return noise + bias  # type: ignore[no-any-return]


def pooled_estimate(features: list[FrameFeature], tau_s: float) -> tuple[FloatArray, FloatArray]:
    """The rigid correction that all of ``features``' points give at once, as the Horn fit
    pools them (each point weighted alike), and its (6, 6) covariance.

    Frame ``f`` contributes its normal matrix ``M_f = G_fᵀG_f`` (``minv⁻¹``): the pooled least
    squares estimate is ``A⁻¹ Σ M_f s_f`` with ``A = Σ M_f``, and its covariance the sandwich
    ``A⁻¹ (Σ M_f N_f M_f) A⁻¹`` (``N_f`` the frame's noise covariance), times the effective
    sample factor κ of the frames' times. Information adds up: a frame that pins the rotation
    badly (few joints, nearly on a line) adds little instead of dominating, as it did in the
    mean of the frames' covariances this replaced (a polish with more frames reported 2.9°
    where its first try with fewer had 0.5°). For ``n`` alike frames it is ``N κ / n``, the
    drift test's :func:`~handover.perception.drift.window_covariance` without the bias term."""
    if not features:
        raise ValueError("pooled_estimate needs at least one frame feature")
    m = np.array([np.linalg.inv(f.minv) for f in features])  # (n, 6, 6) M_f
    a_inv = np.linalg.inv(m.sum(axis=0))
    s = a_inv @ np.einsum("fij,fj->i", m, np.array([f.s for f in features]))
    middle = np.einsum("fij,fjk,fkl->il", m, np.array([f.noise for f in features]), m)
    kappa = effective_sample_factor(np.array([f.t_ns for f in features]), tau_s)
    cov = a_inv @ middle @ a_inv * kappa
    return np.asarray(s, dtype=np.float64), np.asarray(0.5 * (cov + cov.T), dtype=np.float64)


def build_calibration_uncertainty(
    reference_T_other: Pose,
    covariance: FloatArray,
) -> CalibrationUncertainty:
    """What a fitted ``reference_T_other`` promises, from the (6, 6) covariance of its error
    (δt at the reference camera origin, δθ; :func:`pooled_estimate`): the rotation's largest
    1-σ per axis, and the translation error moved to the other camera's origin (where
    :class:`~handover.msgs.CalibrationUncertainty` states it), as its per-axis RMS."""
    cov = np.asarray(covariance, dtype=np.float64)
    if cov.shape != (_DOF, _DOF) or not np.isfinite(cov).all():
        raise ValueError(f"covariance must be a finite (6, 6) array, got shape {cov.shape}")
    lever = np.hstack([np.eye(3), -skew(reference_T_other.translation_m)])
    t_cov = lever @ cov @ lever.T
    rot = math.sqrt(max(float(np.linalg.eigvalsh(cov[3:, 3:]).max()), 0.0))
    return CalibrationUncertainty(
        relative_to="reference",
        rotation_sigma_rad=min(rot, 0.5),
        translation_sigma_m=min(math.sqrt(max(float(np.trace(t_cov)) / 3.0, 0.0)), 1.0),
    )


def effective_sample_factor(t_ns: np.ndarray, tau_s: float) -> float:
    """κ such that the variance of the mean of samples at ``t_ns`` of a process with
    autocorrelation ``e^{−|Δt|/τ}`` is κ/n of one sample's (κ = n for a constant, 1 for white)."""
    t = np.sort((np.asarray(t_ns, dtype=np.float64) - float(t_ns[0])) / 1e9)
    n = len(t)
    if n < 2:
        return 1.0
    # Σ_{i<j} e^{−(t_j − t_i)/τ} in one pass over the sorted times (the kernel factorises:
    # S_j = e^{−(t_j − t_{j−1})/τ} (S_{j−1} + 1)), not an (n, n) matrix: calibration sessions
    # run to thousands of frames
    decay = np.exp(-np.diff(t) / tau_s)
    total, s = 0.0, 0.0
    for d in decay.tolist():
        s = d * (s + 1.0)
        total += s
    return float(1.0 + 2.0 * total / n)


def window_statistic(
    features: list[FrameFeature], tau_s: float, bias_sigma_m: float, cal_cov: FloatArray
) -> tuple[float, float, float]:
    """(T², translation at the body in mm, rotation in deg) of a window of frame features."""
    mean = np.mean([f.s for f in features], axis=0)
    cov = window_covariance(features, tau_s, bias_sigma_m) + cal_cov
    try:
        stat = float(mean @ np.linalg.solve(cov, mean))
    except np.linalg.LinAlgError:
        stat = math.inf
    centre = np.mean([f.centroid_m for f in features], axis=0)
    at_body = mean[:3] + np.cross(mean[3:], centre)
    return stat, float(np.linalg.norm(at_body) * 1e3), math.degrees(float(np.linalg.norm(mean[3:])))


def drift_gauges(states: tuple[DriftState, ...]) -> dict[str, float]:
    """The drift test's verdicts as health gauges (``drift_<sensor>_<what>``): flag (0/1),
    translation at the body (mm), rotation (deg), statistic and its threshold, frames in the
    window, and the flag's time (aligned sensor time, s; 0 when not flagged)."""
    out: dict[str, float] = {}
    for st in states:
        g = f"drift_{st.sensor_id}_"
        out[g + "flag"] = float(st.flagged)
        out[g + "mm"] = round(st.translation_mm, 1)
        out[g + "deg"] = round(st.rotation_deg, 2)
        out[g + "stat"] = round(st.statistic, 1) if math.isfinite(st.statistic) else 1e9
        out[g + "threshold"] = round(st.threshold, 1)
        out[g + "frames"] = float(st.n_frames)
        out[g + "since_s"] = (st.since_ns or 0) / 1e9
    return out
