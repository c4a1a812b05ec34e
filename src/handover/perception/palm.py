"""Palm direction (up / down) from the hand joints, with hysteresis.

The palm normal comes from two in-hand vectors: ``u`` wrist → hand tip (along the fingers) and
``v`` hand → thumb. For the left hand ``u × v`` points out of the palm; for the right hand the
thumb is on the other side, so the normal is ``v × u``. Each sensor's normal is expressed in
the robot frame (z up); sensors are combined by their eq. 3 weights, the combined normal is
averaged over ``averaging_s`` (the thumb is 5 cm from the hand joint, and real tracking
wanders by 1-2 cm over half a second: one frame's normal swings by tens of degrees), and a
Schmitt trigger with a dwell time keeps the mode from flickering when the palm is near
vertical. :func:`agree_palm_modes` settles two hands that disagree by the clearer one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from handover.k4abt import HAND_JOINTS, Confidence
from handover.spatial import FloatArray, Side

__all__ = [
    "PalmMode",
    "PalmParams",
    "PalmState",
    "agree_palm_modes",
    "compute_palm_normal",
    "palm_joints_measured",
    "update_palm_mode",
]

PalmMode = Literal["up", "down", "unknown"]


class PalmParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    #: Vertical component of the unit palm normal beyond which a mode is proposed. 0.35 ≈ the
    #: palm tilted 20° past vertical: clearly facing up/down, not a sideways grip.
    enter_threshold: float = Field(default=0.35, gt=0.0, lt=1.0)
    #: A mode is kept until the normal passes the opposite threshold for at least this long
    #: (a few frames: a flicker never switches the mode; the band between is the hysteresis).
    dwell_s: float = Field(default=0.2, ge=0.0)
    #: Sensors whose weight is below this do not vote.
    min_weight: float = Field(default=0.2, ge=0.0, le=1.0)
    #: Time constant of the average of the combined normal: two correlation times of the
    #: trackers' slow wander (0.5 s, the fitted sensor model). 0: no averaging.
    averaging_s: float = Field(default=1.0, ge=0.0)
    #: A sensor votes only when the SDK measured all four joints the normal is built from
    #: (confidence ≥ MEDIUM): a LOW joint is the tracker's guess, and a guessed hand tip or
    #: thumb turns the normal however its guess drifts, while the hand joint, and so the
    #: sensor's weight, stays good. False: every view with a weight votes (before stop 29).
    measured_joints_only: bool = True


def palm_joints_measured(levels: NDArray[np.integer], side: Side) -> bool:
    """Whether the SDK measured (≥ MEDIUM) every joint :func:`compute_palm_normal` uses."""
    return all(int(levels[j]) >= int(Confidence.MEDIUM) for j in HAND_JOINTS[side])


def compute_palm_normal(joints_in_robot_m: FloatArray, side: Side) -> FloatArray | None:
    """Unit palm normal in the robot frame, or None when the hand is degenerate."""
    hand, wrist, thumb, tip = HAND_JOINTS[side]
    # the cross product in Python floats: numpy's scalar arithmetic to the same bits, without
    # its per-scalar overhead (this runs for each hand of every frame)
    u = (joints_in_robot_m[tip] - joints_in_robot_m[wrist]).tolist()
    v = (joints_in_robot_m[thumb] - joints_in_robot_m[hand]).tolist()
    a, b = (u, v) if side == "left" else (v, u)
    n = np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
    norm = float(np.linalg.norm(n))
    if not norm > 1e-6:
        return None
    unit: FloatArray = n / norm
    return unit


@dataclass
class PalmState:
    mode: PalmMode = "unknown"
    candidate: PalmMode = "unknown"
    candidate_since_s: float = 0.0
    last_normal_z: float = 0.0
    #: The averaged combined normal (not unit) and when it was last updated.
    normal_avg: NDArray[np.float64] | None = None
    t_last_s: float | None = None


def update_palm_mode(
    state: PalmState,
    t_s: float,
    normals: list[FloatArray | None],
    weights: list[float],
    params: PalmParams,
) -> PalmMode:
    """Fuse per-sensor palm normals by weight, then apply the Schmitt trigger."""
    # 3-vectors in Python floats (twice per frame): numpy's elementwise operations, in the
    # same order, so the same bits; the norms as np.linalg.norm takes them (√ of the dot)
    acc = [0.0, 0.0, 0.0]
    total = 0.0
    for n, w in zip(normals, weights, strict=True):
        if n is not None and w >= params.min_weight:
            acc = [a + w * b for a, b in zip(acc, n.tolist(), strict=True)]
            total += w
    acc_v = np.array(acc)
    acc_norm = math.sqrt(float(acc_v.dot(acc_v)))
    if total <= 0.0 or not acc_norm > 1e-9:
        return state.mode  # no vote: keep what we had
    n_now = [a / acc_norm for a in acc]
    if state.normal_avg is None or state.t_last_s is None or params.averaging_s <= 0.0:
        avg = n_now
    else:
        a = min(max(t_s - state.t_last_s, 0.0) / params.averaging_s, 1.0)
        avg = [m + a * (x - m) for m, x in zip(state.normal_avg.tolist(), n_now, strict=True)]
    state.normal_avg = np.array(avg)
    state.t_last_s = t_s
    norm = math.sqrt(float(state.normal_avg.dot(state.normal_avg)))
    if not norm > 1e-9:
        return state.mode
    nz = float(state.normal_avg[2] / norm)
    state.last_normal_z = nz
    th = params.enter_threshold
    proposal: PalmMode = "up" if nz > th else ("down" if nz < -th else state.mode)
    if proposal == state.mode:
        state.candidate = state.mode
        return state.mode
    if proposal != state.candidate:
        state.candidate = proposal
        state.candidate_since_s = t_s
    if t_s - state.candidate_since_s >= params.dwell_s:
        state.mode = proposal
    return state.mode


def agree_palm_modes(left: PalmState, right: PalmState) -> tuple[PalmMode, PalmMode]:
    """Both hands' modes, made to agree when they do not: a receiver holds out both palms the
    same way (the strategy has no mixed case), so the hand whose averaged normal is the more
    clearly vertical decides. A hand with no mode yet takes the other's."""
    lm, rm = left.mode, right.mode
    if lm == rm:
        return lm, rm
    if lm == "unknown":
        return rm, rm
    if rm == "unknown":
        return lm, lm
    mode = lm if abs(left.last_normal_z) >= abs(right.last_normal_z) else rm
    return mode, mode
