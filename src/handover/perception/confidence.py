"""Measurement confidence per (sensor, hand): the paper's eq. 3.

``w = |1 − max(clip(‖jerk‖, 0, α)/α, occlusion)|`` where ``occlusion`` is 1 when the sensor
gave no frame, no body, or a hand position identical to the previous one (the body tracker
repeats a hand it cannot see), and the jerk is the third time derivative of the hand position.

Jerk is estimated from the last four (optionally pre-smoothed) samples with their real
timestamps: the third divided difference times 3! is the third derivative of the cubic through
them, so a dropped frame does not masquerade as a jerk spike.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from handover.spatial import FloatArray

__all__ = [
    "ConfidenceParams",
    "Eq3Separation",
    "HandConfidence",
    "HandConfidenceState",
    "collect_jerks",
    "compute_weight",
    "eq3_separation",
    "suggest_alpha",
    "third_derivative",
    "update_hand_confidence",
]


class ConfidenceParams(BaseModel):
    """Eq. 3 parameters. ``alpha`` comes from data: ``handover calibrate alpha`` measures the
    jerk of clean tracking (the SDK's MEDIUM hands) and proposes the value at which a clean
    frame keeps a weight above the 0.5 tracking threshold 99 % of the time. The default, 3500
    m/s³, is what it proposes on a real 30 Hz Azure Kinect recording (3498; the simulation
    with the fitted sensor model gives 3595); it was 3000 when set from our own simulation."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    alpha_m_s3: float = Field(
        default=3500.0,
        gt=0.0,
        description="jerk norm (m/s³) at which the weight reaches 0; see README 'choosing α'",
    )
    smoothing: float = Field(
        default=0.0,
        ge=0.0,
        lt=1.0,
        description="exponential smoothing factor applied to positions before differentiation "
        "(0 = none, as in the paper)",
    )
    #: Positions closer than this to the previous one count as 'identical' (the SDK repeats
    #: bit-identical values; a tolerance also catches a float32 round trip).
    repeat_tolerance_m: float = Field(default=1e-6, ge=0.0)
    #: Gaps longer than this restart the jerk history (the cubic would span unrelated motion).
    max_gap_s: float = Field(default=0.2, gt=0.0)


@dataclass(frozen=True, slots=True)
class HandConfidence:
    weight: float
    occluded: bool
    jerk_m_s3: float


class HandConfidenceState:
    """History one (sensor, hand) pair needs: the last samples and the last raw position."""

    __slots__ = ("last_raw", "samples")

    def __init__(self) -> None:
        self.samples: deque[tuple[float, FloatArray]] = deque(maxlen=4)
        self.last_raw: FloatArray | None = None

    def reset(self) -> None:
        self.samples.clear()
        self.last_raw = None


def third_derivative(times_s: FloatArray, values: FloatArray) -> FloatArray:
    """3! × third divided difference over four samples (rows of ``values``)."""
    t = times_s
    d1 = [(values[i + 1] - values[i]) / (t[i + 1] - t[i]) for i in range(3)]
    d2 = [(d1[i + 1] - d1[i]) / (t[i + 2] - t[i]) for i in range(2)]
    d3 = (d2[1] - d2[0]) / (t[3] - t[0])
    return 6.0 * d3  # type: ignore[no-any-return]


def compute_weight(jerk_norm_m_s3: float, occluded: bool, alpha_m_s3: float) -> float:
    """Eq. 3 for one (sensor, hand)."""
    jerk_term = min(max(jerk_norm_m_s3, 0.0), alpha_m_s3) / alpha_m_s3
    return abs(1.0 - max(jerk_term, 1.0 if occluded else 0.0))


def update_hand_confidence(
    state: HandConfidenceState,
    t_s: float,
    position_m: FloatArray | None,
    params: ConfidenceParams,
) -> HandConfidence:
    """Feed one frame's hand position (None: no frame or no body) and get its weight."""
    if position_m is None:
        state.reset()
        return HandConfidence(0.0, True, 0.0)
    p = np.asarray(position_m, dtype=np.float64)
    # Python floats for the 3-vectors: the same IEEE operations in the same order as numpy's
    # elementwise ones (so the same bits), without a numpy call's overhead for each
    last = state.last_raw
    tol = params.repeat_tolerance_m
    repeated = last is not None and all(  # a NaN is no repeat, as numpy's max would say
        abs(a - b) <= tol for a, b in zip(p.tolist(), last.tolist(), strict=True)
    )
    state.last_raw = p
    if repeated:
        # A repeated value is no new information: keep the history so jerk resumes smoothly.
        return HandConfidence(0.0, True, 0.0)
    if state.samples and t_s - state.samples[-1][0] > params.max_gap_s:
        state.samples.clear()
    if state.samples and t_s <= state.samples[-1][0]:
        # Not newer than what we have: treat like a repeat rather than divide by zero.
        return HandConfidence(0.0, True, 0.0)
    if params.smoothing > 0.0 and state.samples:
        a = params.smoothing
        p = a * state.samples[-1][1] + (1.0 - a) * p
    state.samples.append((t_s, p))
    if len(state.samples) < 4:
        # Too little history to judge jerk (just (re)acquired, when trackers flicker most):
        # no confidence yet rather than blind trust. Costs three frames after a reset.
        return HandConfidence(0.0, False, 0.0)
    (t0, v0), (t1, v1), (t2, v2), (t3, v3) = state.samples
    d3 = _third_difference_xyz(
        (t0, t1, t2, t3), (v0.tolist(), v1.tolist(), v2.tolist(), v3.tolist())
    )
    # |d3| as np.linalg.norm computes it (sqrt of the dot product), to the same bits
    jerk = math.sqrt(float(d3.dot(d3)))
    return HandConfidence(compute_weight(jerk, False, params.alpha_m_s3), False, jerk)


def _third_difference_xyz(
    t: tuple[float, float, float, float], v: tuple[list[float], ...]
) -> FloatArray:
    """:func:`third_derivative` of four 3-vectors, axis by axis in Python floats: each value
    goes through the operations numpy's rows would, in the same order."""
    out = []
    for k in range(3):
        d1 = [(v[i + 1][k] - v[i][k]) / (t[i + 1] - t[i]) for i in range(3)]
        d2 = [(d1[i + 1] - d1[i]) / (t[i + 2] - t[i]) for i in range(2)]
        out.append(6.0 * ((d2[1] - d2[0]) / (t[3] - t[0])))
    return np.array(out)


def collect_jerks(
    times_s: FloatArray, positions_m: FloatArray, params: ConfidenceParams
) -> FloatArray:
    """Jerk norms the eq. 3 estimator sees along one clean track (NaN rows: no hand)."""
    state = HandConfidenceState()
    probe = params.model_copy(update={"alpha_m_s3": 1e12})
    out = []
    for t, p in zip(times_s, positions_m, strict=True):
        c = update_hand_confidence(state, float(t), None if np.isnan(p).any() else p, probe)
        if not c.occluded and len(state.samples) == 4:
            out.append(c.jerk_m_s3)
    return np.array(out)


def suggest_alpha(jerks_m_s3: FloatArray, quantile: float = 0.99, threshold: float = 0.5) -> float:
    """α such that a clean frame's weight stays above ``threshold`` with probability
    ``quantile``: w = 1 − j/α > threshold ⇔ α > j / (1 − threshold)."""
    if jerks_m_s3.size < 30:
        raise ValueError(f"need at least 30 clean jerk samples to choose α, got {jerks_m_s3.size}")
    if not 0.0 < quantile < 1.0 or not 0.0 <= threshold < 1.0:
        raise ValueError("quantile must be in (0, 1) and threshold in [0, 1)")
    return float(np.quantile(jerks_m_s3, quantile) / (1.0 - threshold))


@dataclass(frozen=True, slots=True)
class Eq3Separation:
    """How well eq. 3's weight tells the SDK's LOW hands from its MEDIUM ones.

    Positive class: LOW. Eq. 3 "flags" a frame when ``w ≤ threshold`` (the hand would not be
    trusted). ``auc`` ranks by ``1 − w`` (0.5: no better than chance, 1: perfect).
    """

    n_low: int
    n_medium: int
    precision: float
    recall: float
    auc: float
    #: Shares of LOW / MEDIUM frames eq. 3 still trusts (w > threshold).
    low_trusted: float
    medium_trusted: float


def eq3_separation(
    weights: FloatArray, is_low: NDArray[np.bool_], threshold: float = 0.5
) -> Eq3Separation:
    """Precision, recall and ROC AUC of ``w ≤ threshold`` as a detector of the SDK's LOW."""
    w = np.asarray(weights, dtype=np.float64)
    low = np.asarray(is_low, dtype=bool)
    if w.shape != low.shape or w.ndim != 1:
        raise ValueError(f"expected two 1-D arrays of one length, got {w.shape} and {low.shape}")
    n_low, n_med = int(low.sum()), int((~low).sum())
    if n_low == 0 or n_med == 0:
        raise ValueError(f"need LOW and MEDIUM frames, got {n_low} LOW and {n_med} MEDIUM")
    flagged = w <= threshold
    tp = int((flagged & low).sum())
    precision = tp / int(flagged.sum()) if flagged.any() else float("nan")
    recall = tp / n_low
    # AUC = P(score of a LOW > score of a MEDIUM) + ½ P(tie), score = 1 − w (Mann-Whitney U)
    from scipy.stats import rankdata

    ranks = rankdata(1.0 - w)
    auc = (float(ranks[low].sum()) - n_low * (n_low + 1) / 2.0) / (n_low * n_med)
    return Eq3Separation(
        n_low,
        n_med,
        precision,
        recall,
        auc,
        float(np.mean(~flagged[low])),
        float(np.mean(~flagged[~low])),
    )
