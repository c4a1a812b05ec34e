"""Online refinement of a non-reference sensor's calibration from the people in view.

While the drift test (:mod:`handover.perception.drift`) flags a sensor, its transform to the
reference sensor (``reference_T_other``) and its clock offset are re-estimated from the frames
since the flag: the same joints as the test (torso, clavicles, shoulders, hips, head), the
same estimator as ``handover calibrate sensors`` (:func:`solve_sensor_to_sensor`: robust Horn
with MAD rejection inside a clock-offset search), on the reference's joints less the per-joint
disagreement the calibration was left with (``ResidualModel.mean_in_reference_m``), so that a
refined calibration reproduces the installed residual model.

A refinement is offered only when it is

* well conditioned: the points spread around every axis of rotation (the RMS distance of the
  inliers from each principal axis through their centroid is at least ``min_spread_m``: a
  body standing still is almost flat, which still pins every rotation, but a line would
  not), and its standard errors, from the residual model with the effective sample size of
  the frames used, stay under ``max_rotation_se_deg`` and ``max_translation_se_m``;
* within bounds of the installed calibration: the camera no further than
  ``max_translation_m`` and ``max_rotation_deg`` from where the installed calibration puts
  it, the clock offset within ``max_time_offset_change_ms`` of the installed one (a bigger
  change is a new installation: recalibrate);
* consistent: through the refined transform, the first half of those frames agrees with the
  second (χ²₆ at 10⁻³): the sensor did not move again while they were taken.

The hand-eye calibration (``robot_T_reference``) is never touched: the people the sensors see
carry no information about where the robot is.

Pure: arrays in, values out.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator
from scipy.special import gammainccinv

from handover.k4abt import NUM_JOINTS, Confidence, check_joint_indices
from handover.perception.calibration import BodyTrack, build_joint_pairs, solve_sensor_to_sensor
from handover.perception.drift import (
    DRIFT_JOINTS,
    FrameFeature,
    effective_sample_factor,
    frame_feature,
    pooled_estimate,
    skew,
)
from handover.spatial import FloatArray, Pose

__all__ = ["OnlineRefiner", "RefineParams", "Refinement", "RefinementMode"]

RefinementMode = Literal["off", "propose", "apply"]

# Halves of one refinement's frames disagree beyond this (χ²₆ at 1e-3): not one rigid motion.
_HALVES_THRESHOLD = float(2.0 * gammainccinv(3.0, 1e-3))  # χ²₆ isf(1e-3), as scipy.stats has it


class RefineParams(BaseModel):
    """Online refinement (module docstring). ``mode``: ``off``; ``propose`` (estimate, log and
    write a refined calibration beside the installed one for an operator to accept; the
    fusion keeps the installed one); ``apply`` (also use it, blended in over ``blend_s``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: RefinementMode = "propose"
    joints: tuple[int, ...] = DRIFT_JOINTS
    #: Frames kept per sensor (s); a refinement uses those since the flag.
    window_s: float = Field(default=30.0, gt=0.0, le=300.0)
    #: Data needed after the flag before the first try (s), the time between tries until one
    #: is used, and between polishing tries after that.
    min_data_s: float = Field(default=2.0, gt=0.0)
    period_s: float = Field(default=1.0, gt=0.0)
    polish_period_s: float = Field(default=3.0, gt=0.0)
    min_spread_m: float = Field(default=0.08, ge=0.0)
    #: A refinement is used when its standard errors are under these (a knocked sensor
    #: corrected to ~2 cm at the hands within seconds)...
    max_rotation_se_deg: float = Field(default=1.0, gt=0.0)
    max_translation_se_m: float = Field(default=0.01, gt=0.0)
    #: ...and polished with more frames (``apply``) until they are under these (about what
    #: ``handover calibrate sensors`` achieves).
    target_rotation_se_deg: float = Field(default=0.3, gt=0.0)
    target_translation_se_m: float = Field(default=0.003, gt=0.0)
    max_translation_m: float = Field(default=0.15, gt=0.0)
    max_rotation_deg: float = Field(default=10.0, gt=0.0, le=90.0)
    #: Clock offset: searched within ± this of the current one (0: kept as it is).
    time_offset_search_ms: float = Field(default=30.0, ge=0.0, le=1000.0)
    max_time_offset_change_ms: float = Field(default=100.0, gt=0.0)
    #: The offset is re-estimated only when the joints move enough to pin it to this (1 σ, ms).
    max_time_offset_se_ms: float = Field(default=3.0, gt=0.0)
    #: Outlier rejection of the robust Horn fit (robust σ), as ``handover calibrate sensors``.
    k_sigma: float = Field(default=4.0, gt=0.0)
    #: An applied refinement is blended in over this long (s of sensor time).
    blend_s: float = Field(default=1.0, ge=0.0)
    #: Hold delivery (``FusedHands.calibration_drift``) while an applied refinement is still
    #: coarser than the targets above and more frames can still polish it: a first refinement
    #: (≤ 1° / 10 mm) can be 2-3 cm off at the hands, a polished one is as good as an
    #: installed calibration.
    hold_until_polished: bool = False

    def polished(self, r: Refinement) -> bool:
        """Whether ``r``'s standard errors meet the polish targets."""
        return (
            r.rotation_se_deg <= self.target_rotation_se_deg
            and r.translation_se_m <= self.target_translation_se_m
        )

    @field_validator("joints")
    @classmethod
    def _joints(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        return check_joint_indices(v)


@dataclass(frozen=True, slots=True, eq=False)
class Refinement:
    """One try at refining ``sensor_id``: the estimate and why it is (not) usable."""

    sensor_id: str
    usable: bool
    #: Empty when usable; else each reason, one per failed check, and the checks' names
    #: (``spread``, ``standard_errors``, ``bounds``, ``clock_bound``, ``stationarity``).
    reasons: tuple[str, ...]
    failed: tuple[str, ...]
    reference_T_other: Pose  # noqa: N815 (frame names: a_T_b)
    time_offset_ns: int
    n_points: int
    n_rejected: int
    rmse_m: float
    #: RMS distance of the inliers from their three principal axes (m), smallest first.
    spread_m: tuple[float, float, float]
    rotation_se_deg: float
    translation_se_m: float
    #: The clock offset's standard error from how fast the joints moved (ms; the offset was
    #: kept as it was when this exceeds ``max_time_offset_se_ms``).
    offset_se_ms: float
    #: Against the installed calibration: camera displacement (m), rotation (deg), offset (ms).
    moved_m: float
    turned_deg: float
    offset_change_ms: float
    #: The first half of the frames used against the second, through the refined transform
    #: (χ²(6) when the sensor stayed put meanwhile).
    statistic: float
    #: (6, 6) covariance of the estimate (δt at the reference camera origin, δθ).
    covariance: FloatArray


@dataclass
class _Frame:
    t_ns: int  # host time (no calibrated offset)
    points_m: FloatArray  # (32, 3) camera frame, NaN where unknown
    confidence: np.ndarray  # (32,) uint8


class OnlineRefiner:
    """Keeps each sensor's recent frames; :meth:`refine` re-estimates one sensor."""

    def __init__(self, sensor_ids: tuple[str, ...], reference: str, params: RefineParams) -> None:
        if reference not in sensor_ids:
            raise ValueError(f"reference sensor {reference!r} is not among {list(sensor_ids)}")
        self.p = params
        self.reference = reference
        self._frames: dict[str, deque[_Frame]] = {s: deque() for s in sensor_ids}
        self._mask = np.zeros(NUM_JOINTS, dtype=bool)
        self._mask[list(params.joints)] = True

    def add_frame(
        self,
        sensor_id: str,
        host_time_ns: int,
        positions_in_camera_m: FloatArray,
        confidence: np.ndarray,
    ) -> None:
        q = self._frames.get(sensor_id)
        if q is None or self.p.mode == "off":
            return
        pts = np.where(self._mask[:, None], positions_in_camera_m, np.nan)
        conf = np.where(self._mask, np.asarray(confidence, dtype=np.uint8), 0).astype(np.uint8)
        conf[~np.isfinite(pts).all(axis=1)] = int(Confidence.NONE)
        if q and host_time_ns <= q[-1].t_ns:
            return  # the fusion accepted a restart: keep the tracks strictly increasing
        q.append(_Frame(int(host_time_ns), pts, conf))
        while q and q[0].t_ns < host_time_ns - self.p.window_s * 1e9:
            q.popleft()

    def clear(self) -> None:
        for q in self._frames.values():
            q.clear()

    def _track(self, sensor_id: str, since_ns: int, mean_m: FloatArray | None) -> BodyTrack | None:
        fs = [f for f in self._frames[sensor_id] if f.t_ns >= since_ns]
        if len(fs) < 10:
            return None
        pos = np.array([f.points_m for f in fs])
        if mean_m is not None:
            pos = pos - mean_m[None]
        return BodyTrack(
            np.array([f.t_ns for f in fs], dtype=np.int64),
            np.nan_to_num(pos, nan=0.0),
            np.array([f.confidence for f in fs]),
        )

    def refine(
        self,
        sensor_id: str,
        since_ns: int,
        *,
        reference_offset_ns: int,
        current_offset_ns: int,
        installed: tuple[Pose, int],
        mean_in_reference_m: FloatArray,
        sigma_m: float,
        joint_correlation: float,
        correlation_time_s: float,
        bias_sigma_m: float,
    ) -> Refinement | None:
        """Re-estimate ``sensor_id`` from its and the reference's frames with host time ≥
        ``since_ns`` (each sensor's own clock). ``installed`` is the installed calibration's
        (``reference_T_other``, clock offset of the other relative to the reference);
        ``mean_in_reference_m`` the per-joint residual means (32, 3) of the residual model.
        None when there are too few frames to try."""
        p = self.p
        ref = self._track(self.reference, since_ns - reference_offset_ns, mean_in_reference_m)
        other = self._track(sensor_id, since_ns - current_offset_ns, None)
        if ref is None or other is None:
            return None
        current = current_offset_ns - reference_offset_ns
        search = int(p.time_offset_search_ms * 1e6)
        try:
            fit = solve_sensor_to_sensor(
                ref,
                other,
                time_offset_ns=current,
                max_time_offset_ns=search if search > 0 else None,
                k_sigma=p.k_sigma,
                joints=p.joints,
            )
            offset_se_ms = _offset_se_ms(ref, sigma_m, joint_correlation, correlation_time_s)
            if search > 0 and offset_se_ms > p.max_time_offset_se_ms:
                # the joints hardly moved: their disagreement cannot tell the offset apart
                fit = solve_sensor_to_sensor(
                    ref, other, time_offset_ns=current, k_sigma=p.k_sigma, joints=p.joints
                )
        except ValueError:
            return None  # too few pairs seen by both (e.g. the body lost meanwhile)
        offset_ns = fit.time_offset_ns + reference_offset_ns
        pairs = build_joint_pairs(ref, other, time_offset_ns=fit.time_offset_ns, joints=p.joints)
        assert fit.inlier_mask is not None
        keep = fit.inlier_mask
        a = pairs.points_in_a_m[keep]
        b = fit.transform.apply(pairs.points_in_b_m[keep])
        frames = pairs.frames_a[keep]
        # per-frame rigid features through the refined transform: the drift statistic of these
        # frames and the estimate's covariance (effective sample size, joint correlation)
        feats: list[FrameFeature] = []
        for k in np.unique(frames):
            sel = frames == k
            if int(sel.sum()) < 3:
                continue
            f = frame_feature(int(ref.times_ns[k]), a[sel], b[sel], sigma_m, joint_correlation)
            if f is not None:
                feats.append(f)
        if len(feats) < 3:
            return None
        _, cov = pooled_estimate(feats, correlation_time_s)
        # stationarity: the first half of the frames against the second, through the refined
        # transform (a sensor that moved again meanwhile makes them disagree)
        half = len(feats) // 2
        (s1, c1), (s2, c2) = (
            pooled_estimate(feats[:half], correlation_time_s),
            pooled_estimate(feats[half:], correlation_time_s),
        )
        diff, c_halves = s1 - s2, c1 + c2
        try:
            statistic = float(diff @ np.linalg.solve(c_halves, diff))
        except np.linalg.LinAlgError:
            statistic = math.inf
        centred = a - a.mean(axis=0)
        lam = np.clip(np.linalg.eigvalsh(centred.T @ centred / len(a)), 0.0, None)
        spread = tuple(sorted(math.sqrt(lam[i] + lam[j]) for i, j in ((0, 1), (0, 2), (1, 2))))
        rot_se = math.degrees(math.sqrt(max(float(np.linalg.eigvalsh(cov[3:, 3:]).max()), 0.0)))
        # translation error at the points' centroid (where the body is), not at the camera
        c = a.mean(axis=0)
        lever = np.hstack([np.eye(3), -skew(c)])
        trans_se = math.sqrt(max(float(np.linalg.eigvalsh(lever @ cov @ lever.T).max()), 0.0))
        inst_T, inst_offset = installed
        moved = float(np.linalg.norm(fit.transform.translation_m - inst_T.translation_m))
        turned = math.degrees(fit.transform.angle_to_rad(inst_T))
        offset_change = (offset_ns - inst_offset) / 1e6
        reasons: list[str] = []
        failed: list[str] = []
        if spread[0] < p.min_spread_m:
            failed.append("spread")
            reasons.append(
                f"points spread {spread[0] * 100:.1f} cm about their flattest axis "
                f"(< {p.min_spread_m * 100:.1f} cm)"
            )
        if rot_se > p.max_rotation_se_deg or trans_se > p.max_translation_se_m:
            failed.append("standard_errors")
            reasons.append(
                f"standard errors {rot_se:.2f}° / {trans_se * 1000:.1f} mm (limits "
                f"{p.max_rotation_se_deg}° / {p.max_translation_se_m * 1000:.0f} mm)"
            )
        if moved > p.max_translation_m or turned > p.max_rotation_deg:
            failed.append("bounds")
            reasons.append(
                f"{moved * 100:.1f} cm / {turned:.1f}° from the installed calibration (bounds "
                f"{p.max_translation_m * 100:.0f} cm / {p.max_rotation_deg:.0f}°): recalibrate"
            )
        if abs(offset_change) > p.max_time_offset_change_ms:
            failed.append("clock_bound")
            reasons.append(
                f"clock offset {offset_change:+.1f} ms from the installed one (bound "
                f"±{p.max_time_offset_change_ms:.0f} ms)"
            )
        if statistic > _HALVES_THRESHOLD:
            failed.append("stationarity")
            reasons.append(
                f"the frames used disagree among themselves (first half against second: "
                f"statistic {statistic:.1f} > {_HALVES_THRESHOLD:.1f}): did it move again?"
            )
        return Refinement(
            sensor_id,
            not reasons,
            tuple(reasons),
            tuple(failed),
            fit.transform,
            int(offset_ns),
            fit.n_points,
            fit.n_rejected,
            fit.rmse_m,
            (float(spread[0]), float(spread[1]), float(spread[2])),
            rot_se,
            trans_se,
            offset_se_ms,
            moved,
            turned,
            offset_change,
            statistic,
            cov,
        )


def _offset_se_ms(ref: BodyTrack, sigma_m: float, rho: float, tau_s: float) -> float:
    """Standard error (ms) of a clock offset estimated from the disagreement of joints
    moving like the reference's: a wrong offset δ adds ``δ · v`` to each residual, so the
    information is Σ|v|² over the frames (correlated between the joints of a frame by ``rho``
    and over time by ``tau_s``). Infinite when nothing moved."""
    t = ref.times_ns.astype(np.float64) / 1e9
    if len(t) < 3:
        return math.inf
    pos = ref.positions_in_camera_m
    ok = ref.confidence >= int(Confidence.MEDIUM)
    dt = t[2:] - t[:-2]
    v = (pos[2:] - pos[:-2]) / dt[:, None, None]
    good = ok[2:] & ok[:-2] & (dt[:, None] < 0.2)
    v = np.where(good[..., None], v, 0.0)
    info_white = float(np.sum(v * v))  # Σ_f Σ_j |v_j|²
    if info_white <= 0.0:
        return math.inf
    common = float(np.sum(np.square(v.sum(axis=1))))  # Σ_f |Σ_j v_j|²
    frames = np.flatnonzero(good.any(axis=1)) + 1
    kappa = effective_sample_factor(ref.times_ns[frames], tau_s) if len(frames) > 1 else 1.0
    var = sigma_m**2 * ((1.0 - rho) * info_white + rho * common) / info_white**2 * kappa
    return math.sqrt(var) * 1e3
