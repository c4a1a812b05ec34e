"""What a sensor-to-sensor calibration leaves, measured on its own session: the residual model
and the fit's uncertainty that the fusion's drift test later holds new frames to.

``build_residual_model`` maps the other sensor's drift joints (torso, clavicles, shoulders,
hips, head) through the fitted transform and splits their disagreement with the reference
into a per-joint mean (the view-dependent part) and a scatter around it, with the scatter's
correlation between the joints of a frame and in time (:class:`~handover.msgs.ResidualModel`).
``build_sensor_fit_uncertainty`` turns the same scatter into what the fitted transform
promises (:class:`~handover.msgs.CalibrationUncertainty`, relative to the reference).

Pure: arrays in, values out.
"""

from __future__ import annotations

import math

import numpy as np

from handover.k4abt import check_joint_indices
from handover.msgs import CalibrationUncertainty, ResidualModel
from handover.perception.calibration.fit import CalibrationFit
from handover.perception.calibration.pairing import BodyTrack, build_joint_pairs
from handover.perception.drift import (
    DRIFT_JOINTS,
    FrameFeature,
    build_calibration_uncertainty,
    effective_sample_factor,
    frame_feature,
    pooled_estimate,
)

__all__ = ["build_residual_model", "build_sensor_fit_uncertainty", "estimate_joint_correlation"]

#: A joint enters the model with at least this many pairs (its mean is then known to
#: σ/√(n/κ) ≈ a fraction of σ even with strongly correlated frames).
_MIN_PAIRS_PER_JOINT = 30
#: Lags (frames) over which the scatter's correlation time is looked for.
_MAX_LAG_FRAMES = 300


def build_residual_model(
    reference: BodyTrack,
    other: BodyTrack,
    fit: CalibrationFit,
    *,
    joints: tuple[int, ...] = DRIFT_JOINTS,
    bias_sigma_floor_m: float = 0.003,
    k_sigma: float = 4.0,
) -> ResidualModel:
    """The residual model of ``fit`` (``reference_T_other``) on the session it was fitted on.

    Residuals ``r = p_ref − T(p_other)`` of ``joints`` (pairs as the fit pairs them, with its
    clock offset), outliers beyond ``k_sigma`` robust σ of their joint's median dropped:

    * ``mean_in_reference_m``: each joint's mean residual;
    * ``sigma_m``: per-axis RMS of the residuals around their joint's mean;
    * ``joint_correlation``: from the scatter of a frame's mean over its ``J`` joints,
      ``Var = σ²(ρ + (1 − ρ)/J)``;
    * ``correlation_time_s``: where the autocorrelation of a joint's residual falls to 1/e;
    * ``bias_sigma_m``: how far each joint's mean moved between the session's two halves (less
      what the scatter explains), at least ``bias_sigma_floor_m``: one session shows one
      person in a few poses, so it cannot promise less than the prior.

    Raises ValueError when fewer than three joints have enough pairs."""
    joints = check_joint_indices(joints)
    pairs = build_joint_pairs(reference, other, time_offset_ns=fit.time_offset_ns, joints=joints)
    if len(pairs) == 0:
        raise ValueError("no joint pairs seen by both sensors: no residual model")
    r = pairs.points_in_a_m - fit.transform.apply(pairs.points_in_b_m)
    keep = np.ones(len(r), dtype=bool)
    for j in np.unique(pairs.joints):
        sel = pairs.joints == j
        med = np.median(r[sel], axis=0)
        dev = np.linalg.norm(r[sel] - med, axis=1)
        robust = 1.4826 * float(np.median(dev)) / math.sqrt(3.0) + 1e-6  # per-axis σ from MAD
        keep[np.flatnonzero(sel)[dev > k_sigma * robust * math.sqrt(3.0)]] = False
    modelled = [
        j for j in joints if int(np.sum(keep & (pairs.joints == j))) >= _MIN_PAIRS_PER_JOINT
    ]
    if len(modelled) < 3:
        raise ValueError(
            f"only {len(modelled)} of the drift joints {list(joints)} have "
            f"{_MIN_PAIRS_PER_JOINT} or more pairs seen by both sensors: no residual model"
        )
    keep &= np.isin(pairs.joints, modelled)
    jr, fr, rr = pairs.joints[keep], pairs.frames_a[keep], r[keep]
    col = {j: k for k, j in enumerate(modelled)}
    mean = np.array([rr[jr == j].mean(axis=0) for j in modelled])
    e = rr - mean[[col[int(j)] for j in jr]]
    sigma = math.sqrt(float(np.mean(e * e)))
    # a (frames, joints, 3) grid of the scatter, NaN where a joint was not paired
    frames = np.unique(fr)
    row = {int(f): k for k, f in enumerate(frames)}
    grid = np.full((len(frames), len(modelled), 3), np.nan)
    grid[[row[int(f)] for f in fr], [col[int(j)] for j in jr]] = e
    rho = estimate_joint_correlation(grid, sigma)
    tau = _correlation_time_s(grid, reference.times_ns[frames])
    bias = _bias_sigma_m(grid, sigma, tau, reference.times_ns[frames])
    return ResidualModel(
        joints=tuple(modelled),
        mean_in_reference_m=mean,
        sigma_m=float(min(max(sigma, 1e-4), 1.0)),
        joint_correlation=rho,
        correlation_time_s=tau,
        bias_sigma_m=float(min(max(bias, bias_sigma_floor_m), 1.0)),
        n_frames=len(frames),
    )


def build_sensor_fit_uncertainty(
    reference: BodyTrack, other: BodyTrack, fit: CalibrationFit, residual: ResidualModel
) -> CalibrationUncertainty:
    """What ``fit`` promises about ``reference_T_other``: the pooled covariance of its points
    (:func:`~handover.perception.drift.pooled_estimate`, every joint the fit used, each frame's
    joints correlated and the frames in time as ``residual`` measured) with the fit's own
    per-axis RMS as the scatter (every inlier joint, hands included: wider than the torso's)."""
    pairs = build_joint_pairs(reference, other, time_offset_ns=fit.time_offset_ns)
    mask = (
        fit.inlier_mask
        if fit.inlier_mask is not None and len(fit.inlier_mask) == len(pairs)
        else np.ones(len(pairs), dtype=bool)
    )
    a = pairs.points_in_a_m[mask]
    b = fit.transform.apply(pairs.points_in_b_m[mask])
    frames = pairs.frames_a[mask]
    sigma = max(float(np.sqrt(np.mean(np.square(fit.rmse_xyz_m)))), 1e-4)
    feats: list[FrameFeature] = []
    for k in np.unique(frames):
        sel = frames == k
        if int(sel.sum()) >= 3:
            f = frame_feature(
                int(reference.times_ns[k]), a[sel], b[sel], sigma, residual.joint_correlation
            )
            if f is not None:
                feats.append(f)
    if not feats:
        raise ValueError("no frame with three or more non-collinear joints: no uncertainty")
    _, cov = pooled_estimate(feats, residual.correlation_time_s)
    return build_calibration_uncertainty(fit.transform, cov)


def estimate_joint_correlation(grid: np.ndarray, sigma: float) -> float:
    """ρ of a scatter ``grid`` (frames, joints, 3; NaN where a joint is missing) of per-axis
    RMS ``sigma``, from the frame means: ``E|ē_f|²/3 = σ²(ρ + (1 − ρ) E[1/J_f])``; 0 without a
    frame of two joints."""
    n_j = np.isfinite(grid[..., 0]).sum(axis=1)
    ok = n_j >= 2
    if not ok.any() or sigma <= 0.0:
        return 0.0
    fm = np.nanmean(grid[ok], axis=1)  # (frames, 3)
    v = float(np.mean(fm * fm))
    h = float(np.mean(1.0 / n_j[ok]))
    rho = (v / sigma**2 - h) / (1.0 - h)
    return float(min(max(rho, 0.0), 0.95))


def _correlation_time_s(grid: np.ndarray, times_ns: np.ndarray) -> float:
    """Lag (s) at which the residuals' autocorrelation, pooled over joints and axes, falls to
    1/e (linearly interpolated between lags); the frame period when it already has at lag 1,
    the longest lag looked at when it never does."""
    t = np.asarray(times_ns, dtype=np.float64) / 1e9
    if len(t) < 3:
        return 0.5
    var = float(np.nanmean(grid * grid))
    if not var > 0.0:
        return 0.5
    prev_ac, prev_dt = 1.0, 0.0
    for k in range(1, min(_MAX_LAG_FRAMES, len(t) - 1) + 1):
        prod = grid[:-k] * grid[k:]
        if not np.isfinite(prod).any():
            break
        ac = float(np.nanmean(prod)) / var
        dt = float(np.median(t[k:] - t[:-k]))
        if ac <= math.exp(-1.0):
            frac = (prev_ac - math.exp(-1.0)) / max(prev_ac - ac, 1e-12)
            return float(min(max(prev_dt + frac * (dt - prev_dt), 1e-3), 60.0))
        prev_ac, prev_dt = ac, dt
    return float(min(max(prev_dt, 1e-3), 60.0))


def _bias_sigma_m(grid: np.ndarray, sigma: float, tau_s: float, times_ns: np.ndarray) -> float:
    """Per-axis spread of the joints' means between the session's halves, less the part their
    scatter explains (each half's mean of ``n`` frames keeps ``κ/n`` of σ², κ the effective
    sample factor): ``d_j = μ₁ − μ₂`` has variance ``2 b² + σ²(κ₁/n₁ + κ₂/n₂)``."""
    n = len(grid)
    if n < 20:
        return 0.0
    halves = (slice(0, n // 2), slice(n // 2, n))
    means, noise = [], 0.0
    for h in halves:
        g = grid[h]
        means.append(np.nanmean(g, axis=0))
        kappa = effective_sample_factor(np.asarray(times_ns[h]), tau_s)
        noise += sigma**2 * kappa / max(float(np.isfinite(g[..., 0]).sum(axis=0).mean()), 1.0)
    d = means[0] - means[1]
    d = d[np.isfinite(d).all(axis=1)]
    if len(d) == 0:
        return 0.0
    return math.sqrt(max((float(np.mean(d * d)) - noise) / 2.0, 0.0))
