"""Each sensor's hand offset from the other sensors' consensus, learned while they see it together.

A body tracker's hand joint sits a few centimetres off the true hand, and the offset depends on
the view (each camera sees the surface of the hand nearer to it): on the real synchronised pairs
the hands of two calibrated sensors disagree by 30-66 mm RMS, and a per-joint mean learned on
one half of a session takes that to 31 mm on the other half of the same session (it does not
carry over to another session or person: docs/drift.md, "per-joint bias model"). So the offset
is real, large and a property of the present pose. In a handover that matters at the worst
moment: as the box comes in, it hides the hands from one sensor (palms down, the bottom one;
palms up, the top one), the fused hand becomes the remaining sensor's, and jumps by that
sensor's offset from the consensus, straight into where the box is put.

This module keeps, per (hand, sensor), an estimate of the sensor's offset from the mean of the
sensors that see the hand confidently at the same moment, and the fusion subtracts it from the
sensor's reading. While several sensors see the hand the correction sums to zero over them (the
fused position is their consensus, as before); once one is left, its reading stays on the
consensus instead of jumping. Only the offsets between sensors are observable: the consensus's
own error is not, and nothing here pretends to remove it.

The estimate is a scalar Kalman filter per (hand, sensor) over the three axes alike:

* the consensus weighs each sensor by the inverse of its variance at the hand: the tracker's
  bias ``bias_sigma_m²`` plus what its calibration promises there (a poorly calibrated sensor
  is moved onto the others, not the others onto it);
* the offset is an Ornstein-Uhlenbeck process: stationary variance that of the sensor's
  reading from the consensus (``(n−1)/n · bias_sigma_m²`` for ``n`` alike sensors) and
  correlation time ``hold_s`` (it belongs to a pose, and fades when the pose may have
  changed);
* the sensors' frames are not taken together (free-running 30 Hz sensors are up to a frame
  period apart, and a hand at 1 m/s moves 3 cm in one): each other sensor's frame is compared
  with this sensor's reading interpolated to its moment, between this sensor's own frames
  that bracket it, so a moving hand teaches the offset and not the motion;
* each co-observation ``r = p_i − mean(p_k)`` measures it with the sensors' wander, whose
  frames are correlated over ``correlation_time_s``: the per-frame variance is inflated by the
  number of frames in two correlation times (the effective sample size of a correlated series).

Defaults are the fitted real tracker's hands (``scenarios/sensors/fitted.toml``: per-joint bias
15.4 mm, wander 16.4 mm per axis, correlation time 0.5 s); ``hold_s`` is a prior (the recordings
have no timestamps to measure it): a pose held out for a handover lasts seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from handover.spatial import FloatArray

__all__ = [
    "AlignParams",
    "HandOffsetState",
    "applied_offset",
    "shift_hand_offsets",
    "update_hand_offsets",
]


class AlignParams(BaseModel):
    """How each sensor's hand offset from the consensus is learned (module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = Field(
        default=True,
        description="learn each sensor's hand offset from the others and subtract it (methods "
        "that fuse several sensors; a single-sensor method never uses another sensor)",
    )
    bias_sigma_m: float = Field(
        default=0.0154, gt=0.0, description="per-axis hand bias of one sensor (fitted, real)"
    )
    residual_sigma_m: float = Field(
        default=0.0164,
        gt=0.0,
        description="per-axis wander of one sensor's hand about its bias (fitted, real)",
    )
    correlation_time_s: float = Field(
        default=0.5, gt=0.0, description="the wander's correlation time (prior)"
    )
    hold_s: float = Field(
        default=10.0, gt=0.0, description="correlation time of the offset itself (prior)"
    )
    #: A sensor's frame is compared with another's taken between its own previous frame and
    #: this one, at the other's moment (linear interpolation: off by a·Δt²/8, under 1 mm for
    #: 5 m/s² over 33 ms); frames further apart than this bracket nothing (3 periods at 30 Hz).
    max_frame_gap_s: float = Field(default=0.1, gt=0.0)
    #: A residual beyond this is a tracking error (a flicker, a swapped hand), not an offset:
    #: ~7σ of the fitted bias and wander together.
    gate_m: float = Field(default=0.15, gt=0.0)
    #: When a refinement moves a sensor's mapping: ``shift`` carries every learned offset
    #: across the known change of that sensor's reading at the hand
    #: (:func:`shift_hand_offsets`); ``forget`` starts them all again from zero (the
    #: behaviour before stop 28).
    on_refinement: Literal["shift", "forget"] = Field(
        default="shift",
        description="what a refinement does to the learned offsets: 'shift' or 'forget'",
    )


#: Confident frames kept per sensor: this one and two before it, so a frame of another sensor
#: that was taken earlier but arrives later is still bracketed.
_HISTORY = 3


@dataclass(frozen=True)
class _Sample:
    t_s: float
    position_in_robot_m: FloatArray
    #: per-axis variance of the reading beyond the tracker's own bias (its calibration's
    #: promised error at the hand), m²: sets its share of the consensus
    extra_variance_m2: float


def _position_at(history: list[_Sample], t_s: float, max_gap_s: float) -> FloatArray | None:
    """A sensor's reading at ``t_s``, from its confident frames (newest first): one taken at
    that moment, or interpolated between two consecutive ones at most ``max_gap_s`` apart
    that bracket it; None otherwise."""
    for j, newer in enumerate(history):
        if t_s == newer.t_s:
            return newer.position_in_robot_m
        if t_s > newer.t_s or j + 1 == len(history):
            return None  # after this frame (the ones before bracketed nothing), or the oldest
        older = history[j + 1]
        if older.t_s < t_s and newer.t_s - older.t_s <= max_gap_s:
            f = (t_s - older.t_s) / (newer.t_s - older.t_s)
            return older.position_in_robot_m + f * (
                newer.position_in_robot_m - older.position_in_robot_m
            )
    return None


@dataclass
class HandOffsetState:
    """One hand's offsets, one entry per sensor (index as in the fusion's sensor list)."""

    n_sensors: int
    offset_m: FloatArray = field(init=False)  # (n, 3) posterior mean at ``t_s``
    variance_m2: FloatArray = field(init=False)  # (n,) posterior variance per axis at ``t_s``
    t_s: FloatArray = field(init=False)  # (n,) time of each estimate (−inf: never learned)
    #: each sensor's latest confident frames, newest first
    history: list[list[_Sample]] = field(init=False)
    #: used_t_s[i, k]: the moment of sensor k's newest frame sensor i was compared with
    used_t_s: FloatArray = field(init=False)
    #: each sensor's latest frame time (confident or not): its frame period
    frame_t_s: FloatArray = field(init=False)
    #: (n,) how much of a residual that every comparison so far had in common the estimate
    #: holds at ``t_s`` (the filter run on residuals of 1: it is linear, and its gains do not
    #: depend on the residuals), so :func:`shift_hand_offsets` moves it by what it learned
    learned_fraction: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        n = self.n_sensors
        self.offset_m = np.zeros((n, 3))
        self.variance_m2 = np.full(n, np.nan)
        self.t_s = np.full(n, -np.inf)
        self.history = [[] for _ in range(n)]
        self.used_t_s = np.full((n, n), -np.inf)
        self.frame_t_s = np.full(n, -np.inf)
        self.learned_fraction = np.zeros(n)

    def reset(self, index: int) -> None:
        self.offset_m[index] = 0.0
        self.variance_m2[index] = np.nan
        self.t_s[index] = -np.inf
        self.history[index] = []
        self.used_t_s[index, :] = -np.inf
        self.used_t_s[:, index] = -np.inf
        self.frame_t_s[index] = -np.inf
        self.learned_fraction[index] = 0.0


def _share_variance(shares: FloatArray, variances: FloatArray) -> float:
    """Per-axis variance of ``x_0 − Σ shares_k x_k`` for independent ``x_k`` of the given
    variances (row 0 is the sensor itself): how far one reading sits from the consensus."""
    coef = -shares.copy()
    coef[0] += 1.0
    return float(np.sum(coef**2 * variances))


def applied_offset(
    state: HandOffsetState, index: int, t_s: float, params: AlignParams
) -> FloatArray:
    """The offset to subtract from sensor ``index``'s reading at ``t_s``: the estimate carried
    forward (it fades toward zero with ``hold_s`` since it was last learned)."""
    t0 = float(state.t_s[index])
    if not math.isfinite(t0):
        return np.zeros(3)
    return state.offset_m[index] * math.exp(-max(t_s - t0, 0.0) / params.hold_s)  # type: ignore[no-any-return]


def shift_hand_offsets(
    state: HandOffsetState, index: int, shift_in_robot_m: FloatArray, params: AlignParams
) -> None:
    """Carry the learned offsets across a known change of sensor ``index``'s mapping, which
    moves its reading of the hand by ``shift_in_robot_m`` (the new mapping minus the old one,
    at the hand).

    Every offset is learned from residuals, a reading minus the consensus of the sensors
    that saw the hand with it, in which sensor ``index`` had the share ``s`` its variance
    gives it: under the new mapping its residuals would each have been ``(1 − s)·shift``
    larger, every other sensor's ``−s·shift``. The filter is linear, so each estimate moves
    by that times the fraction of a common residual it holds (``learned_fraction``): exactly
    what running it again on the re-mapped residuals would give, for a hand that stayed
    where the offsets were learned (a hand held out for a handover). A refinement that removes
    a knocked sensor's error thus removes the share of it the others learned, and keeps what
    they learned of the sensors' view-dependent offsets, which the refinement did not touch.
    Shares are those of each sensor's latest confident frame (its calibration's promise at
    the hand beside the tracker's bias), over the sensors that have learned an offset. The
    variances are kept (the residuals' timing is unchanged); the gate is not re-run."""
    shift = np.asarray(shift_in_robot_m, dtype=np.float64)
    learned = np.isfinite(state.t_s)
    if learned[index]:
        b2 = params.bias_sigma_m**2
        inv = np.array(
            [
                1.0 / (b2 + (h[0].extra_variance_m2 if h else 0.0)) if ok else 0.0
                for h, ok in zip(state.history, learned, strict=True)
            ]
        )
        share = float(inv[index] / np.sum(inv))
        for k in np.flatnonzero(learned):
            coef = (1.0 if k == index else 0.0) - share
            state.offset_m[k] += state.learned_fraction[k] * coef * shift
    # its recent readings are compared with the others' frames still to come: move them too
    state.history[index] = [
        replace(s, position_in_robot_m=s.position_in_robot_m + shift) for s in state.history[index]
    ]


def update_hand_offsets(
    state: HandOffsetState,
    index: int,
    t_s: float,
    position_in_robot_m: FloatArray | None,
    confident: bool,
    params: AlignParams,
    extra_variance_m2: float = 0.0,
) -> bool:
    """Feed sensor ``index``'s new reading of this hand (None: none); learn its offset when
    other sensors' confident frames were taken between its previous frame and this one (or
    at this very moment). True when it learned.

    Each other sensor is compared at its own frame's moment, with this sensor's reading
    interpolated there: free-running sensors are up to a frame period apart, and a hand at
    1 m/s moves 3 cm in one, which a comparison of the nearest frames would learn as offset.
    The residual to the consensus is the share-weighted sum of those pairwise differences
    (``p_i − Σ_j s_j p_j = Σ_k s_k (p_i − p_k)``), so each pair may be taken at its own time.

    ``extra_variance_m2``: per-axis variance of this reading beyond the tracker's bias (what
    its calibration promises at the hand). The consensus weighs each sensor by the inverse of
    its total variance, so a sensor with a poor calibration is moved onto the others rather
    than the others onto it."""
    if position_in_robot_m is None:  # the body is gone: nothing to interpolate across
        state.history[index] = []
        return False
    p = np.asarray(position_in_robot_m, dtype=np.float64)
    # dt: this sensor's frame period (a first frame counts as one independent sample)
    dt = 2.0 * params.correlation_time_s
    gap = t_s - float(state.frame_t_s[index])
    if 0.0 < gap <= params.max_frame_gap_s:
        dt = gap
    state.frame_t_s[index] = max(t_s, float(state.frame_t_s[index]))
    if not confident:
        return False
    mine = state.history[index]
    if mine and t_s <= mine[0].t_s:
        return False  # not newer than what this sensor already gave
    me = _Sample(t_s, p, float(extra_variance_m2))
    mine.insert(0, me)
    del mine[_HISTORY:]
    # (the other sensor's frame, this sensor's reading at its moment): per other sensor, its
    # newest frame not yet compared with this one that this sensor's frames bracket
    pairs: list[tuple[_Sample, FloatArray]] = []
    for k, theirs in enumerate(state.history):
        if k == index:
            continue
        for s in theirs:
            if s.t_s <= state.used_t_s[index, k]:
                break
            if s.t_s > t_s:
                continue
            at = _position_at(mine, s.t_s, params.max_frame_gap_s)
            if at is not None:
                pairs.append((s, at))
                state.used_t_s[index, k] = s.t_s
                break
    if not pairs:
        return False
    group = [me] + [s for s, _ in pairs]
    b2 = params.bias_sigma_m**2
    total = np.array([b2 + s.extra_variance_m2 for s in group])
    shares = (1.0 / total) / np.sum(1.0 / total)
    residual = shares[1:] @ np.array([at - s.position_in_robot_m for s, at in pairs])
    if float(np.linalg.norm(residual)) > params.gate_m:
        return False
    p0 = _share_variance(shares, total)
    # Predict: the OU process from the last estimate (or its stationary prior).
    t0 = float(state.t_s[index])
    if math.isfinite(t0):
        decay = math.exp(-max(t_s - t0, 0.0) / params.hold_s)
        mean = state.offset_m[index] * decay
        var = float(state.variance_m2[index]) * decay**2 + p0 * (1.0 - decay**2)
        fraction = float(state.learned_fraction[index]) * decay
    else:
        mean, var, fraction = np.zeros(3), p0, 0.0
    # Update: each sensor's wander enters the residual as its bias does; the frames are
    # correlated, so one frame dt apart counts as dt / 2τ of an independent sample (the
    # effective sample size of a correlated series).
    inflation = max(2.0 * params.correlation_time_s / dt, 1.0)
    wander = np.full(len(group), params.residual_sigma_m**2)
    r_var = _share_variance(shares, wander) * inflation
    gain = var / (var + r_var)
    state.offset_m[index] = mean + gain * (residual - mean)
    state.variance_m2[index] = (1.0 - gain) * var
    state.learned_fraction[index] = fraction + gain * (1.0 - fraction)
    state.t_s[index] = t_s
    return True
