"""The receiver: a 32-joint body on a ladder, reaching for the box with palms up or down.

Segment proportions are Drillis & Contini's (via Winter, *Biomechanics and Motor Control of
Human Movement*): shoulder height 0.818 H, hip 0.530 H, knee 0.285 H, ankle 0.039 H, upper arm
0.186 H, forearm 0.146 H, hand 0.108 H, shoulder width 0.259 H, hip width 0.191 H. The arms are
solved as two-link chains (elbow hanging down and out); if the hands are out of reach the trunk
leans forward about the hips.

World frame: floor at z = 0, x from the robot's start position towards the receiver, who faces
−x, so the receiver's left is −y. Hands are K4ABT ``HAND`` joints (palm centre).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from handover.k4abt import NUM_JOINTS, Joint
from handover.sim import geometry
from handover.sim.scenario import Range, Scenario
from handover.spatial import FloatArray, matrices_to_wxyz

__all__ = ["ReceiverDraw", "ReceiverModel", "draw_receiver", "min_jerk"]


def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r.lo, r.hi)) if r.hi > r.lo else float(r.lo)


def min_jerk(tau: float) -> float:
    """Minimum-jerk position profile on [0, 1] (Flash & Hogan 1985)."""
    t = min(max(tau, 0.0), 1.0)
    return t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)


@dataclass(frozen=True)
class ReceiverDraw:
    """Everything random about one receiver in one repetition."""

    height_m: float
    step_height_m: float
    feet_x_m: float
    hands_height_m: float
    hands_reach_m: float
    hands_spacing_m: float
    hands_lateral_m: float
    hands_yaw_rad: float
    palm: Literal["up", "down"]
    sway_amp_m: tuple[float, float]
    sway_freq_hz: tuple[float, float]
    sway_phase: tuple[float, float]
    tremor_amp_m: float
    tremor_freq_hz: float
    tremor_phase: tuple[float, float, float]
    #: (3 components, 3 axes) amplitudes, frequencies and phases of the hands' wander.
    wander_amp_m: tuple[tuple[float, ...], ...]
    wander_freq_hz: tuple[tuple[float, ...], ...]
    wander_phase: tuple[tuple[float, ...], ...]
    raise_s: float
    move_after_s: float | None
    move_duration_s: float
    move_delta_m: tuple[float, float, float]


def draw_receiver(
    sc: Scenario, experiment: int, feet_x_m: float, rng: np.random.Generator
) -> ReceiverDraw:
    r = sc.receiver
    exp = sc.experiment(experiment)
    mv = sc.move
    move_after = _u(rng, mv.after_s) if exp.move else None
    delta = (
        float(rng.choice([-1.0, 1.0])) * _u(rng, mv.dx_m),
        _u(rng, mv.dy_m),
        float(rng.choice([-1.0, 1.0])) * _u(rng, mv.dz_m),
    )
    return ReceiverDraw(
        height_m=_u(rng, r.height_m),
        step_height_m=_u(rng, r.step_height_m),
        feet_x_m=feet_x_m,
        hands_height_m=_u(rng, exp.hands_height_m),
        hands_reach_m=_u(rng, r.hands_reach_m),
        hands_spacing_m=_u(rng, r.hands_spacing_m),
        hands_lateral_m=_u(rng, r.hands_lateral_offset_m),
        hands_yaw_rad=_u(rng, r.hands_yaw_rad),
        palm=exp.palm,
        sway_amp_m=(_u(rng, r.sway_amplitude_m), _u(rng, r.sway_amplitude_m)),
        sway_freq_hz=(_u(rng, r.sway_frequency_hz), _u(rng, r.sway_frequency_hz)),
        sway_phase=(float(rng.uniform(0, 2 * np.pi)), float(rng.uniform(0, 2 * np.pi))),
        tremor_amp_m=r.tremor_amplitude_m,
        tremor_freq_hz=_u(rng, r.tremor_frequency_hz),
        tremor_phase=tuple(float(x) for x in rng.uniform(0, 2 * np.pi, 3)),  # type: ignore[arg-type]
        # three sinusoids per axis with equal share of the variance: std = A·sqrt(3/2)
        wander_amp_m=tuple(
            tuple(float(x) for x in row)
            for row in np.full((3, 3), r.hand_wander_amplitude_m * np.sqrt(2.0 / 3.0))
        ),
        wander_freq_hz=tuple(
            tuple(float(x) for x in row)
            for row in rng.uniform(
                r.hand_wander_frequency_hz.lo, r.hand_wander_frequency_hz.hi, (3, 3)
            )
        ),
        wander_phase=tuple(
            tuple(float(x) for x in row) for row in rng.uniform(0, 2 * np.pi, (3, 3))
        ),
        raise_s=r.raise_s,
        move_after_s=move_after,
        move_duration_s=_u(rng, mv.duration_s),
        move_delta_m=delta,
    )


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise cross product without np.cross's axis juggling (hot path)."""
    return np.column_stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ]
    )


def _two_link_elbow(
    shoulder: FloatArray, wrist: FloatArray, l1: float, l2: float, outward: FloatArray
) -> FloatArray:
    """Elbow of a two-link arm, hanging down and slightly out."""
    d = wrist - shoulder
    D = float(np.linalg.norm(d))
    D = min(max(D, abs(l1 - l2) + 1e-3), l1 + l2 - 1e-4)
    u = d / max(float(np.linalg.norm(d)), 1e-9)
    a = (l1 * l1 - l2 * l2 + D * D) / (2 * D)
    h = np.sqrt(max(l1 * l1 - a * a, 0.0))
    centre = shoulder + a * u
    # preferred elbow direction: down, a little outward, orthogonal to the arm axis
    pref = np.array([0.0, 0.0, -1.0]) + 0.35 * outward
    pref = pref - (pref @ u) * u
    n = float(np.linalg.norm(pref))
    pref = pref / n if n > 1e-9 else np.array([0.0, 0.0, -1.0])
    return centre + h * pref  # type: ignore[no-any-return]


# (joint, height/H, left/H, forward/H) on the (possibly leaning) trunk, and on the legs.
_TRUNK = (
    (Joint.PELVIS, 0.530, 0.0, 0.0),
    (Joint.SPINE_NAVEL, 0.600, 0.0, 0.0),
    (Joint.SPINE_CHEST, 0.720, 0.0, 0.0),
    (Joint.NECK, 0.840, 0.0, 0.0),
    (Joint.HEAD, 0.920, 0.0, 0.01),
    (Joint.NOSE, 0.925, 0.0, 0.06),
    (Joint.EYE_LEFT, 0.940, 0.018, 0.05),
    (Joint.EYE_RIGHT, 0.940, -0.018, 0.05),
    (Joint.EAR_LEFT, 0.930, 0.045, 0.0),
    (Joint.EAR_RIGHT, 0.930, -0.045, 0.0),
    (Joint.CLAVICLE_LEFT, 0.820, 0.045, 0.0),
    (Joint.CLAVICLE_RIGHT, 0.820, -0.045, 0.0),
    (Joint.SHOULDER_LEFT, 0.818, 0.129, 0.0),
    (Joint.SHOULDER_RIGHT, 0.818, -0.129, 0.0),
)
_LEGS = tuple(
    (Joint[f"{name}_{side}"], h, sign * 0.095, fw)
    for side, sign in (("LEFT", 1.0), ("RIGHT", -1.0))
    for name, h, fw in (
        ("HIP", 0.530, 0.0),
        ("KNEE", 0.285, 0.01),
        ("ANKLE", 0.039, 0.0),
        ("FOOT", 0.0, 0.09),
    )
)
_TRUNK_IDX = np.array([int(j) for j, *_ in _TRUNK])
_TRUNK_COEF = np.array([c for _, *c in _TRUNK])
_LEG_IDX = np.array([int(j) for j, *_ in _LEGS])
_LEG_COEF = np.array([c for _, *c in _LEGS])
_ARM_L = tuple(
    int(Joint[f"{n}_LEFT"]) for n in ("SHOULDER", "ELBOW", "WRIST", "HAND", "HANDTIP", "THUMB")
)
_ARM_R = tuple(
    int(Joint[f"{n}_RIGHT"]) for n in ("SHOULDER", "ELBOW", "WRIST", "HAND", "HANDTIP", "THUMB")
)

_CHAIN: dict[Joint, Joint] = {
    Joint.PELVIS: Joint.SPINE_NAVEL,
    Joint.SPINE_NAVEL: Joint.SPINE_CHEST,
    Joint.SPINE_CHEST: Joint.NECK,
    Joint.NECK: Joint.HEAD,
}
for _s in ("LEFT", "RIGHT"):
    for _a, _b in (
        ("CLAVICLE", "SHOULDER"),
        ("SHOULDER", "ELBOW"),
        ("ELBOW", "WRIST"),
        ("WRIST", "HAND"),
        ("HAND", "HANDTIP"),
        ("HIP", "KNEE"),
        ("KNEE", "ANKLE"),
        ("ANKLE", "FOOT"),
    ):
        _CHAIN[Joint[f"{_a}_{_s}"]] = Joint[f"{_b}_{_s}"]

#: _CHAIN as index arrays, for the per-frame orientations
_CHAIN_PARENTS = np.array([int(j) for j in _CHAIN])
_CHAIN_CHILDREN = np.array([int(c) for c in _CHAIN.values()])
_CHAIN_FROM_PELVIS = np.equal(_CHAIN_PARENTS, int(Joint.PELVIS))
_ARMS = np.array(_ARM_L + _ARM_R, dtype=np.int64)


class ReceiverModel:
    """Joint positions of the receiver at any time (deterministic given the draw and rng)."""

    def __init__(self, draw: ReceiverDraw, rng: np.random.Generator) -> None:
        self.d = draw
        H = draw.height_m
        self.H = H
        self.s = draw.step_height_m
        # receiver frame axes in the world: forward (towards the robot), left, up
        self.fwd = np.array([-1.0, 0.0, 0.0])
        self.left = np.array([0.0, -1.0, 0.0])
        self.up = np.array([0.0, 0.0, 1.0])
        self.feet = np.array([draw.feet_x_m, 0.0, self.s])
        self.l_upper = 0.186 * H
        self.l_fore = 0.146 * H
        self.l_hand = 0.108 * H
        self._rng = rng
        self._w_amp = np.array(draw.wander_amp_m)
        self._w_freq = 2 * np.pi * np.array(draw.wander_freq_hz)
        self._w_phase = np.array(draw.wander_phase)
        self.handover_start_s: float | None = None
        self._posture_cache: (
            tuple[
                float, tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]
            ]
            | None
        ) = None
        # hands centre in place (world) before sway and the mid-way move
        shoulder_z = self.s + 0.818 * H
        self.hands_centre0 = np.array(
            [
                draw.feet_x_m - draw.hands_reach_m,  # reach forward from the shoulders' plane
                draw.hands_lateral_m,
                draw.hands_height_m,
            ]
        )
        self._shoulder_z = shoulder_z
        # what the compiled joints take besides the posture (handover._fastgeom)
        self._axes = np.ascontiguousarray(np.vstack([self.fwd, self.left, self.up]))
        self._lengths = np.array([H, self.l_upper, self.l_fore, self.l_hand])

    # -- the hands' programme ---------------------------------------------------------------
    def start_handover(self, t_s: float) -> None:
        """The robot has arrived: the clock of the mid-way move starts."""
        if self.handover_start_s is None:
            self.handover_start_s = t_s

    def _move_offset(self, t_s: float) -> FloatArray:
        d = self.d
        if d.move_after_s is None or self.handover_start_s is None:
            return np.zeros(3)
        tau = (t_s - self.handover_start_s - d.move_after_s) / d.move_duration_s
        offset: FloatArray = np.asarray(d.move_delta_m, dtype=float) * min_jerk(tau)
        return offset

    def _wander(self, t_s: float) -> FloatArray:
        """Smooth wander (m) of the hands' centre: (3 components) × (x, y, z) sinusoids."""
        return (self._w_amp * np.sin(self._w_freq * t_s + self._w_phase)).sum(axis=0)  # type: ignore[no-any-return]

    def _sway(self, t_s: float) -> FloatArray:
        d = self.d
        sx = d.sway_amp_m[0] * np.sin(2 * np.pi * d.sway_freq_hz[0] * t_s + d.sway_phase[0])
        sy = d.sway_amp_m[1] * np.sin(2 * np.pi * d.sway_freq_hz[1] * t_s + d.sway_phase[1])
        return np.array([sx, sy, 0.0])

    def hands_centre(self, t_s: float) -> FloatArray:
        """Where the receiver holds the hands' centre (world), without tremor."""
        centre: FloatArray = (
            self.hands_centre0 + self._sway(t_s) + self._wander(t_s) + self._move_offset(t_s)
        )
        return centre

    def _hand_dir(self) -> FloatArray:
        """Left-to-right hand direction d (world): the receiver's right is +y."""
        c, s = np.cos(self.d.hands_yaw_rad), np.sin(self.d.hands_yaw_rad)
        return np.array([-s, c, 0.0])

    def _requested_hands(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Where the receiver tries to put the HAND joints (world) at ``t_s``, with tremor."""
        c = self.hands_centre(t_s)
        dvec = self._hand_dir()
        half = 0.5 * self.d.hands_spacing_m
        # raising: hands come up from beside the hips during the first raise_s seconds
        k = min_jerk(t_s / self.d.raise_s)
        hip = np.array([self.d.feet_x_m, 0.0, self.s + 0.5 * self.H])
        left = hip - dvec * 0.15 + k * (c - dvec * half - (hip - dvec * 0.15))
        right = hip + dvec * 0.15 + k * (c + dvec * half - (hip + dvec * 0.15))
        d = self.d
        tr = d.tremor_amp_m * np.sin(2 * np.pi * d.tremor_freq_hz * t_s + np.array(d.tremor_phase))
        return left + tr, right - tr

    def true_hands(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Left and right HAND joints (world) at ``t_s``: where the receiver puts them, within
        reach (the trunk leans up to 0.6 rad; beyond that the arms stretch as far as they go)."""
        p = self._posture(t_s)
        return p[4], p[5]

    def _posture(
        self, t_s: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """(feet base with sway, pelvis, trunk up, trunk forward, left hand, right hand)."""
        if self._posture_cache is not None and self._posture_cache[0] == t_s:
            return self._posture_cache[1]
        H = self.H
        f, lft, up = self.fwd, self.left, self.up
        base = self.feet + self._sway(t_s)
        pelvis = base + up * (0.530 * H)
        hand_l, hand_r = self._requested_hands(t_s)
        # Lean the trunk forward about the pelvis while a wrist is beyond the arm's length: the
        # shoulders move on a circle of radius h_ps (a few fixed-point steps on the farther one).
        arm = (self.l_upper + self.l_fore) * 0.999
        to_wrist = -f * (0.4 * self.l_hand)
        h_ps = (0.818 - 0.530) * H
        sh_off = lft * (0.129 * H)
        lean = 0.0
        for _ in range(8):
            sh_c = pelvis + h_ps * (np.cos(lean) * up + np.sin(lean) * f)
            dl = hand_l + to_wrist - (sh_c + sh_off)
            dr = hand_r + to_wrist - (sh_c - sh_off)
            need = np.sqrt(max(float(dl @ dl), float(dr @ dr))) - arm
            if need <= 0 or lean >= 0.6:
                break
            lean = min(lean + need / h_ps, 0.6)
        c, sn = np.cos(lean), np.sin(lean)
        up_t = c * up + sn * f  # trunk's up after leaning forward
        f_t = c * f - sn * up
        sh_c = pelvis + h_ps * up_t
        hands = []
        for wanted, shoulder in ((hand_l, sh_c + sh_off), (hand_r, sh_c - sh_off)):
            d = wanted + to_wrist - shoulder
            n = float(np.linalg.norm(d))
            # out of reach even leaning: the arm is straight, the hand as far as it goes
            hands.append(wanted - d * (1.0 - arm / n) if n > arm else wanted)
        out = (base, pelvis, up_t, f_t, hands[0], hands[1])
        self._posture_cache = (t_s, out)
        return out

    # -- the body -------------------------------------------------------------------------------
    def joints(self, t_s: float, *, compiled: bool | None = None) -> tuple[FloatArray, FloatArray]:
        """(32, 3) positions and (32, 4) wxyz orientations in the world frame.

        ``compiled``: None assembles them in :mod:`handover._fastgeom` when it is built (the
        posture, with its trigonometry, stays here), True requires it, False runs the numpy
        below (the reference; the compiled code does its arithmetic in its order)."""
        fast = geometry.compiled_module(compiled)
        if fast is not None:
            P_fast: FloatArray
            Q_fast: FloatArray
            P_fast, Q_fast = fast.receiver_joints(
                self._axes, np.vstack(self._posture(t_s)), _TRUNK_IDX, _TRUNK_COEF, _LEG_IDX,
                _LEG_COEF, _ARMS, _CHAIN_PARENTS, _CHAIN_CHILDREN, _CHAIN_FROM_PELVIS,
                self._lengths, self.d.palm == "down",
            )  # fmt: skip
            return P_fast, Q_fast
        H = self.H
        P = np.zeros((NUM_JOINTS, 3))
        f, lft, up = self.fwd, self.left, self.up

        base, pelvis, up_t, f_t, hand_l, hand_r = self._posture(t_s)
        # trunk and head joints (leaned), legs (not leaned): precomputed coefficient tables
        P[_TRUNK_IDX] = (
            pelvis
            + np.outer((_TRUNK_COEF[:, 0] - 0.530) * H, up_t)
            + np.outer(_TRUNK_COEF[:, 1] * H, lft)
            + np.outer(_TRUNK_COEF[:, 2] * H, f_t)
        )
        P[_LEG_IDX] = (
            base
            + np.outer(_LEG_COEF[:, 0] * H, up)
            + np.outer(_LEG_COEF[:, 1] * H, lft)
            + np.outer(_LEG_COEF[:, 2] * H, f)
        )
        lh = self.l_hand
        for sign, hand, (j_sh, j_el, j_wr, j_ha, j_tip, j_th) in (
            (1.0, hand_l, _ARM_L),
            (-1.0, hand_r, _ARM_R),
        ):
            outward = lft * sign
            # palm normal down (palms down) or up: thumb medial for palms down, lateral for up
            thumb_dir = -outward if self.d.palm == "down" else outward
            wrist = hand - f * (0.4 * lh)
            P[j_el] = _two_link_elbow(P[j_sh], wrist, self.l_upper, self.l_fore, outward)
            P[j_wr] = wrist
            P[j_ha] = hand
            P[j_tip] = wrist + f * lh
            P[j_th] = wrist + f * (0.35 * lh) + thumb_dir * (0.45 * lh)
        P[:, 2] = np.maximum(P[:, 2], 0.0)  # nothing below the floor
        Q = self._orientations(P)
        return P, Q

    def _orientations(self, P: FloatArray) -> FloatArray:
        """Segment-aligned joint frames: x along the bone to the child, z as close to 'up' as
        the bone allows (pelvis: 'forward'). Batched: one rotation conversion per body."""
        Q = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (NUM_JOINTS, 1))
        parents, children = _CHAIN_PARENTS, _CHAIN_CHILDREN
        x = P[children] - P[parents]
        x /= np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-9)
        hint = np.tile(self.up, (len(parents), 1))
        hint[_CHAIN_FROM_PELVIS] = self.fwd
        y = _cross(hint, x)
        ny = np.sqrt(np.einsum("ij,ij->i", y, y))[:, None]
        bad = ny[:, 0] < 1e-6
        if bad.any():
            y[bad] = _cross(np.tile([0.0, 1.0, 0.0], (int(bad.sum()), 1)), x[bad])
            ny[bad] = np.sqrt(np.einsum("ij,ij->i", y[bad], y[bad]))[:, None]
        y /= ny
        z = _cross(x, y)
        Q[parents] = matrices_to_wxyz(np.stack([x, y, z], axis=2))
        return Q

    def true_palm_mode(self) -> Literal["up", "down"]:
        return self.d.palm
