"""Multi-sensor hand fusion: one front end, interchangeable methods, any number of sensors.

The front end is shared by every method so that they differ only in how they combine: per
sensor it drops duplicate, out-of-order and future frames, maps joints to the robot frame with
the active calibration (eq. 1-2), and computes eq. 3 weights and palm normals per hand. A sensor
whose newest frame is older than the staleness limit (by source time against the newest frame
of any sensor, or by receive time against now) counts as occluded.

Methods (``FusionParams.method``):

* ``<sensor id>`` (``top``, ``bottom``...): that sensor alone.
* ``average``: plain mean of every sensor's last reported position, the paper's Avg(S1,S2):
  a sensor that reports nothing keeps its last value, as a naive averager would.
* ``weighted``: eq. 4, confidence-weighted mean (the paper's Sf).
* ``kalman``: ours, a constant-velocity Kalman filter per hand whose measurement noise grows as
  confidence falls, with outlier gating, prediction through short total occlusions and its own
  covariance (:mod:`handover.perception.kalman`).

A hand is trackable (``valid``) when its best sensor weight exceeds the threshold (0.5, SPEC §2);
``kalman`` may also stay valid while it coasts briefly with a small covariance.

Calibration upkeep (``FusionParams.drift``, ``FusionParams.refine``): every non-reference
sensor's joints are tested against the reference sensor's for drift
(:mod:`handover.perception.drift`); a flagged sensor is, with refinement on, re-estimated from
the people in view (:mod:`handover.perception.refine`) and either proposed (a refined
:class:`Calibration` in :meth:`FusionEngine.take_events`, for the service to write beside the
installed file) or applied, blended in over a second. A flagged sensor is named in
``FusedHands.calibration_drift`` (the planner holds delivery) until the flag clears or an
applied refinement resolves it; a drift window taken wholly after that refinement that still
disagrees beyond the flag threshold makes it unresolved again (``contradicted``). Which
sensor a refinement re-registers comes from each sensor's accelerometer
(:mod:`handover.perception.tilt`, ``FusionParams.tilt``): the reference, when it alone tilted;
otherwise the flagged sensor. The installed calibration (``FusionEngine.installed``) is never
changed here.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial.transform import Rotation

from handover.k4abt import HAND_JOINTS, NUM_JOINTS, Confidence
from handover.msgs import (
    BodyFrame,
    Calibration,
    CalibrationUncertainty,
    FusedHands,
    HandEstimate,
    SensorCalibration,
)
from handover.perception.align import (
    AlignParams,
    HandOffsetState,
    applied_offset,
    shift_hand_offsets,
    update_hand_offsets,
)
from handover.perception.confidence import (
    ConfidenceParams,
    HandConfidenceState,
    update_hand_confidence,
)
from handover.perception.drift import (
    DriftMonitor,
    DriftParams,
    DriftState,
    build_calibration_uncertainty,
    build_relative_uncertainty,
)
from handover.perception.kalman import HandKalman, KalmanParams
from handover.perception.palm import (
    PalmParams,
    PalmState,
    agree_palm_modes,
    compute_palm_normal,
    palm_joints_measured,
    update_palm_mode,
)
from handover.perception.refine import OnlineRefiner, Refinement, RefineParams
from handover.perception.tilt import TiltMonitor, TiltParams, TiltState
from handover.spatial import SIDES, FloatArray, Pose, Side, slerp_wxyz

__all__ = [
    "BASE_METHODS",
    "CalibrationEvent",
    "FusionEngine",
    "FusionParams",
    "SensorView",
    "build_fusion_engine",
    "check_method",
    "valid_methods",
]

BASE_METHODS = ("average", "weighted", "kalman")


def valid_methods(sensor_ids: tuple[str, ...]) -> tuple[str, ...]:
    return (*sensor_ids, *BASE_METHODS)


def check_method(method: str, sensor_ids: tuple[str, ...]) -> str:
    """``method`` if it is valid for these sensors; ``ValueError`` listing the valid ones."""
    if method not in valid_methods(sensor_ids):
        raise ValueError(
            f"unknown fusion method {method!r}; valid: {', '.join(valid_methods(sensor_ids))}"
        )
    return method


class FusionParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    method: str = Field(
        default="weighted",
        pattern=r"^[a-z][a-z0-9_]{0,31}$",
        description="a sensor id, 'average', 'weighted' or 'kalman'",
    )
    staleness_ms: float = Field(default=100.0, gt=0.0)
    validity_threshold: float = Field(default=0.5, ge=0.0, lt=1.0)
    #: Frames stamped further than this in the future (receive clock) are rejected.
    max_future_ms: float = Field(default=1000.0, gt=0.0)
    #: A sequence number falling back by more than this, with a newer timestamp, is a sensor
    #: restart (state reset); anything else that does not move forward is dropped.
    restart_seq_gap: int = Field(default=1000, ge=1)
    confidence: ConfidenceParams = Field(default_factory=ConfidenceParams)
    palm: PalmParams = Field(default_factory=PalmParams)
    kalman: KalmanParams = Field(default_factory=KalmanParams)
    #: Calibration drift test of every non-reference sensor against the reference.
    drift: DriftParams = Field(default_factory=DriftParams)
    #: Online refinement of a flagged sensor: ``off``, ``propose`` (the default: written
    #: beside the installed calibration for an operator to accept, never used unasked: with
    #: two sensors the drift test cannot tell which one moved, and refining the one that did
    #: not against the one that did would make both wrong and clear the flag) or ``apply``.
    refine: RefineParams = Field(default_factory=RefineParams)
    #: Each sensor's accelerometer against the up its calibration recorded: names the sensor
    #: that tilted, so a refinement moves that one (the reference included).
    tilt: TiltParams = Field(default_factory=TiltParams)
    #: Each sensor's hand offset from the other sensors' consensus, learned while they see the
    #: hand together and subtracted from its reading (:mod:`handover.perception.align`), so
    #: the fused hand does not jump by a sensor's view-dependent offset when the box hides
    #: the hand from the others. Methods that fuse several sensors only.
    align: AlignParams = Field(default_factory=AlignParams)


# A polish replaces an applied refinement only when a standard error shrinks by this factor.
_POLISH_GAIN = 0.8

CalibrationEventKind = Literal[
    "flagged", "cleared", "proposed", "applied", "rejected", "contradicted"
]


@dataclass(frozen=True, slots=True, eq=False)
class CalibrationEvent:
    """Something the calibration upkeep did or found, for the service to log (and write)."""

    t_ns: int  # aligned sensor time
    kind: CalibrationEventKind
    sensor_id: str
    message: str
    #: ``proposed`` / ``applied``: the whole refined calibration.
    calibration: Calibration | None = None
    refinement: Refinement | None = None
    #: ``proposed`` / ``applied``: the sensor it re-registers (``sensor_id``, or the reference
    #: when the tilt check says the reference moved).
    moved: str | None = None


@dataclass
class _Blend:
    """An applied refinement being blended in: pose and clock offset, from → to."""

    from_pose: Pose
    to_pose: Pose
    from_offset_ns: int
    to_offset_ns: int
    start_ns: int
    end_ns: int
    #: The sensor it moves (the flagged one, or the reference: ``FusionEngine._moved_sensor``).
    target_id: str = ""
    #: The episode's first refinement (not a polish): delivery is held until it is in place.
    first: bool = False


@dataclass
class SensorView:
    """What one sensor says about one hand, as the methods see it."""

    position_in_robot_m: FloatArray | None = None  # last reported (may be old)
    stamp_s: float = -np.inf
    weight: float = 0.0
    occluded: bool = True
    stale: bool = True
    level: int = int(Confidence.NONE)
    normal_in_robot: FloatArray | None = None
    fresh: bool = False  # updated by the frame being processed
    #: (3, 3) what the calibration promises about ``position_in_robot_m`` (m²): its stated
    #: error moved to where the hand is (None: the calibration states none).
    calibration_cov_m2: FloatArray | None = None


@dataclass
class _SensorFront:
    sensor_id: str
    robot_T_camera: Pose  # noqa: N815 (frame names: a_T_b)
    time_offset_ns: int
    #: The calibration's promises behind this sensor's mapping, each with the camera origin
    #: (robot frame) its rotation error is about: its own, and the reference's when its own is
    #: relative to the reference (the error of a composed calibration is both).
    promises: tuple[tuple[CalibrationUncertainty, FloatArray], ...] = ()
    last_seq: int | None = None
    last_stamp_ns: int | None = None
    last_recv_ns: int | None = None
    conf: dict[Side, HandConfidenceState] = field(
        default_factory=lambda: {"left": HandConfidenceState(), "right": HandConfidenceState()}
    )
    views: dict[Side, SensorView] = field(
        default_factory=lambda: {"left": SensorView(), "right": SensorView()}
    )
    #: Each hand's joint in the camera frame at this sensor's latest frame that had it: where
    #: a change of this sensor's mapping moves the learned hand offsets.
    hand_in_camera_m: dict[Side, FloatArray] = field(default_factory=dict)


class _Method(ABC):
    name: str

    @abstractmethod
    def fuse(
        self, side: Side, t_s: float, views: list[SensorView], threshold: float
    ) -> tuple[FloatArray | None, FloatArray | None, bool]:
        """``(position or None, covariance or None, valid)``."""


def _best(views: list[SensorView]) -> float:
    return max((v.weight for v in views), default=0.0)


class _Single(_Method):
    def __init__(self, index: int, name: str) -> None:
        self.index = index
        self.name = name
        self._last: dict[Side, FloatArray] = {}

    def fuse(
        self, side: Side, t_s: float, views: list[SensorView], threshold: float
    ) -> tuple[FloatArray | None, FloatArray | None, bool]:
        v = views[self.index]
        if v.weight > 0.0 and v.position_in_robot_m is not None:
            self._last[side] = v.position_in_robot_m
        return self._last.get(side), None, v.weight > threshold


class _Average(_Method):
    name = "average"

    def fuse(
        self, side: Side, t_s: float, views: list[SensorView], threshold: float
    ) -> tuple[FloatArray | None, FloatArray | None, bool]:
        ps = [v.position_in_robot_m for v in views if v.position_in_robot_m is not None]
        if not ps:
            return None, None, False
        return np.mean(ps, axis=0), None, _best(views) > threshold


class _Weighted(_Method):
    name = "weighted"

    def __init__(self) -> None:
        self._last: dict[Side, FloatArray] = {}

    def fuse(
        self, side: Side, t_s: float, views: list[SensorView], threshold: float
    ) -> tuple[FloatArray | None, FloatArray | None, bool]:
        total = 0.0
        acc = np.zeros(3)
        for v in views:
            if v.weight > 0.0 and v.position_in_robot_m is not None:
                acc += v.weight * v.position_in_robot_m
                total += v.weight
        if total > 0.0:
            self._last[side] = acc / total  # eq. 4
        # Σw = 0 is infeasible (paper): hold the last estimate, flagged invalid by the weights.
        return self._last.get(side), None, _best(views) > threshold


class _Kalman(_Method):
    name = "kalman"

    def __init__(self, params: KalmanParams) -> None:
        self.params = params
        self.filters: dict[Side, HandKalman] = {
            "left": HandKalman(params),
            "right": HandKalman(params),
        }

    def fuse(
        self, side: Side, t_s: float, views: list[SensorView], threshold: float
    ) -> tuple[FloatArray | None, FloatArray | None, bool]:
        kf = self.filters[side]
        for v in views:
            if v.fresh and not v.occluded and not v.stale and v.position_in_robot_m is not None:
                extra = v.calibration_cov_m2 if self.params.calibration_noise else None
                kf.update(v.stamp_s, v.position_in_robot_m, v.weight, v.level, extra)
        if not kf.initialised:
            return None, None, False
        pos, cov = kf.predict_at(t_s)
        valid = _best(views) > threshold or kf.coasting_ok(t_s)
        return pos, cov, valid


class FusionEngine:
    """Feed body frames in arrival order; get a :class:`FusedHands` after each accepted one."""

    def __init__(
        self, sensor_ids: tuple[str, ...], calibration: Calibration, params: FusionParams
    ) -> None:
        if not sensor_ids:
            raise ValueError("the fusion needs at least one sensor")
        if len(set(sensor_ids)) != len(sensor_ids):
            raise ValueError(f"duplicate sensor ids: {sensor_ids}")
        self.sensor_ids = tuple(sensor_ids)
        self.params = params
        self.counters: Counter[str] = Counter()
        self._fronts: list[_SensorFront] = []
        self._drift: DriftMonitor | None = None
        self._refiner: OnlineRefiner | None = None
        self._events: deque[CalibrationEvent] = deque(maxlen=256)
        self._blends: dict[str, _Blend] = {}
        self._flagged: tuple[str, ...] = ()
        self._next_try_ns: dict[str, int] = {}
        #: Per sensor: when the current episode began (the flag that started it), and the
        #: refinement applied in it (polished while its standard errors are above target).
        self._episode_ns: dict[str, int] = {}
        self._applied: dict[str, Refinement] = {}
        #: Flagged sensors whose flag an applied refinement resolved, and when it was applied:
        #: resolved until a drift window made wholly after it disagrees again (contradicted)
        #: or the flag clears.
        self._resolved: dict[str, int] = {}
        self._last_upkeep_ns = 0  # the aligned time of the latest upkeep (episodes' clock)
        self._proposed: set[str] = set()
        self._rejected_reasons: dict[str, tuple[str, ...]] = {}
        self._refinements = 0
        #: Per flagged sensor: which sensor its episode's refinements move (itself, or the
        #: reference when only the reference's accelerometer turned).
        self._moved: dict[str, str] = {}
        self._tilt: TiltMonitor | None = (
            TiltMonitor(tuple(sensor_ids), params.tilt) if params.tilt.enabled else None
        )
        self._offsets: dict[Side, HandOffsetState] | None = (
            {side: HandOffsetState(len(self.sensor_ids)) for side in SIDES}
            if params.align.enabled
            and len(self.sensor_ids) > 1
            and params.method not in self.sensor_ids
            else None
        )
        #: The last fused frame's upkeep, until :meth:`finish_frame` does it.
        self._pending: tuple[BodyFrame, int, FloatArray | None, NDArray[np.uint8] | None] | None = (
            None
        )
        self.installed = calibration
        self._index = {sid: i for i, sid in enumerate(self.sensor_ids)}
        self.set_calibration(calibration)
        self.method = self._make_method(params.method)
        self._palm: dict[Side, PalmState] = {"left": PalmState(), "right": PalmState()}
        self._seq = 0
        self._newest_stamp_ns: int | None = None
        self._last_position: dict[Side, FloatArray] = {}

    def _reset_offsets(self, sensor_id: str | None = None) -> None:
        """Forget learned hand offsets (of one sensor, or all): they were measured through a
        mapping (calibration) or a tracker state (a restart) that no longer holds."""
        if self._offsets is None:
            return
        for st in self._offsets.values():
            for i, sid in enumerate(self.sensor_ids):
                if sensor_id is None or sid == sensor_id:
                    st.reset(i)

    def _make_method(self, name: str) -> _Method:
        if name in self.sensor_ids:
            return _Single(self.sensor_ids.index(name), name)
        if name == "average":
            return _Average()
        if name == "weighted":
            return _Weighted()
        if name == "kalman":
            return _Kalman(self.params.kalman)
        raise ValueError(
            f"unknown fusion method {name!r}; valid: {', '.join(valid_methods(self.sensor_ids))}"
        )

    def set_calibration(self, calibration: Calibration) -> None:
        """Install a calibration (hot reload): the drift test and refinement start over;
        per-sensor tracking history is kept."""
        self.finish_frame()  # a pending frame belongs to the calibration it was fused with
        self.installed = calibration
        self._blends.clear()
        self._episode_ns.clear()
        self._applied.clear()
        self._resolved.clear()
        self._proposed.clear()
        self._rejected_reasons.clear()
        self._moved.clear()
        self._use(calibration)
        self._reset_offsets()
        ref = calibration.reference_sensor
        p = self.params
        multi = len(self.sensor_ids) > 1 and ref in self.sensor_ids
        self._drift = (
            DriftMonitor(self.sensor_ids, ref, p.drift) if multi and p.drift.enabled else None
        )
        self._refiner = (
            OnlineRefiner(self.sensor_ids, ref, p.refine)
            if self._drift is not None and p.refine.mode != "off"
            else None
        )
        self._flagged = ()
        if self._drift is not None:
            for sid in self.sensor_ids:
                if sid != ref:
                    self._configure_drift(sid, reset=True)

    def _use(self, calibration: Calibration) -> None:
        """Map every sensor with ``calibration`` from now on (the calibration in use)."""
        old = {f.sensor_id: f for f in self._fronts}
        fronts = []
        for sid in self.sensor_ids:
            c = calibration.for_sensor(sid)
            robot_T_camera = _pose_of(c)
            f = old.get(sid) or _SensorFront(sid, robot_T_camera, int(c.time_offset_ns))
            f.robot_T_camera = robot_T_camera
            f.time_offset_ns = int(c.time_offset_ns)
            f.promises = _promises(calibration, sid)
            fronts.append(f)
            if self._tilt is not None:
                self._tilt.set_reference(sid, c.up_in_camera)
        self._fronts = fronts
        self.calibration = calibration

    def _configure_drift(self, sensor_id: str, *, reset: bool) -> None:
        assert self._drift is not None
        cal = self.calibration
        ref_c = cal.for_sensor(cal.reference_sensor)
        other_c = cal.for_sensor(sensor_id)
        robot_T_ref, robot_T_other = _pose_of(ref_c), _pose_of(other_c)
        d = self.params.drift
        prior = CalibrationUncertainty(
            relative_to="reference",
            rotation_sigma_rad=math.radians(d.calibration_rotation_sigma_deg),
            translation_sigma_m=d.calibration_translation_sigma_m,
        )
        u_other = other_c.uncertainty or prior
        u_ref = ref_c.uncertainty or prior.model_copy(update={"relative_to": "robot"})
        cov = build_relative_uncertainty(robot_T_ref, robot_T_other, u_ref, u_other)
        self._drift.set_calibration(
            sensor_id,
            robot_T_ref.inverse().compose(robot_T_other),
            cov,
            other_c.residual,
            reset=reset,
        )

    # -- calibration upkeep ------------------------------------------------------------------
    def drift_states(self) -> tuple[DriftState, ...]:
        """The drift test's verdict on each non-reference sensor (empty when it is off)."""
        return self._drift.states() if self._drift is not None else ()

    def tilt_states(self) -> tuple[TiltState, ...]:
        """The tilt check's verdict on each sensor (empty when it is off)."""
        return self._tilt.states() if self._tilt is not None else ()

    def _tilt_verdicts(self, sensor_id: str, since_ns: int) -> tuple[TiltState, TiltState] | None:
        """The reference's and ``sensor_id``'s tilt verdicts if both come from readings all
        taken after ``since_ns`` (the flag); None otherwise (an older verdict may predate the
        knock)."""
        if self._tilt is None:
            return None
        r = self._tilt.state(self.calibration.reference_sensor)
        o = self._tilt.state(sensor_id)
        fresh = all(
            st.decided and st.window_start_ns is not None and st.window_start_ns >= since_ns
            for st in (r, o)
        )
        return (r, o) if fresh else None

    def _awaiting_tilt(self, sensor_id: str, since_ns: int, now_ns: int) -> bool:
        """Whether a refinement should wait for the tilt check: both sensors are checked (a
        recorded up and readings), no verdict after the flag yet, and not waited too long."""
        if self._tilt is None or self._tilt_verdicts(sensor_id, since_ns) is not None:
            return False
        ref = self.calibration.reference_sensor
        checked = all(
            self.calibration.for_sensor(s).up_in_camera is not None
            and self._tilt.state(s).up_in_camera is not None
            for s in (ref, sensor_id)
        )
        return checked and now_ns - since_ns < self.params.tilt.max_wait_s * 1e9

    def _moved_sensor(self, sensor_id: str, since_ns: int) -> tuple[str, str]:
        """Which sensor a refinement of ``sensor_id`` against the reference moves, and why.
        The reference only when its accelerometer says it tilted and the other's says it did
        not, both from readings after the flag; otherwise ``sensor_id``, as without
        accelerometers."""
        ref = self.calibration.reference_sensor
        verdicts = self._tilt_verdicts(sensor_id, since_ns)
        if verdicts is None:
            return sensor_id, ""
        r, o = verdicts
        why = (
            f"accelerometers: {ref} turned {r.angle_deg:.2f}°, {sensor_id} "
            f"{o.angle_deg:.2f}° from their calibrated up"
        )
        return (ref if r.tilted and not o.tilted else sensor_id), why

    def take_events(self) -> list[CalibrationEvent]:
        """Calibration events since the last call (flags, refinements proposed or applied)."""
        out = list(self._events)
        self._events.clear()
        return out

    def _upkeep(self, now_ns: int) -> None:
        """After each accepted frame: flag transitions, blending, refinement tries."""
        assert self._drift is not None
        self._last_upkeep_ns = now_ns
        flagged = self._drift.flagged()
        if flagged != self._flagged:
            states = {st.sensor_id: st for st in self._drift.states()}
            for sid in flagged:
                if sid not in self._flagged:
                    st = states[sid]
                    if sid not in self._episode_ns and st.since_ns is not None:
                        self._episode_ns[sid] = st.since_ns
                    self._events.append(
                        CalibrationEvent(
                            now_ns,
                            "flagged",
                            sid,
                            f"{sid} disagrees with {st.reference} by {st.translation_mm:.0f} mm "
                            f"and {st.rotation_deg:.1f}° (statistic {st.statistic:.0f} > "
                            f"{st.threshold:.0f}): its calibration no longer holds",
                        )
                    )
            for sid in self._flagged:
                if sid not in flagged:
                    self._proposed.discard(sid)
                    self._rejected_reasons.pop(sid, None)
                    self._events.append(
                        CalibrationEvent(
                            now_ns, "cleared", sid, f"{sid} agrees with the reference again"
                        )
                    )
            self._flagged = flagged
        self._check_resolved()
        for sid, b in list(self._blends.items()):
            # clamped: frames of another sensor may carry a slightly earlier aligned stamp
            frac = min(max((now_ns - b.start_ns) / max(b.end_ns - b.start_ns, 1), 0.0), 1.0)
            f = self._fronts[self._index[b.target_id or sid]]
            self._move_front(f, _interpolate_pose(b.from_pose, b.to_pose, frac))
            f.time_offset_ns = round(b.from_offset_ns + frac * (b.to_offset_ns - b.from_offset_ns))
            if frac >= 1.0:
                del self._blends[sid]
        if self._refiner is None:
            return
        rp = self.params.refine
        for st in self._drift.states():
            sid = st.sensor_id
            episode = self._episode_ns.get(sid)
            if episode is None or sid in self._blends:
                continue
            applied = self._applied.get(sid)
            polishing = applied is not None and not rp.polished(applied)
            full = now_ns - episode >= rp.window_s * 1e9  # more frames cannot help any more
            if not st.flagged and (not polishing or full):
                self._episode_ns.pop(sid, None)  # resolved, as well as it can be
                self._applied.pop(sid, None)
                self._moved.pop(sid, None)
                continue
            if rp.mode == "propose" and sid in self._proposed:
                continue
            if now_ns < max(episode + rp.min_data_s * 1e9, self._next_try_ns.get(sid, 0)):
                continue
            if sid not in self._moved and self._awaiting_tilt(sid, episode, now_ns):
                continue  # which sensor moved is about to be known
            period = rp.polish_period_s if applied is not None else rp.period_s
            self._next_try_ns[sid] = now_ns + int(period * 1e9)
            self._try_refinement(sid, episode, now_ns, full)

    def _move_front(self, f: _SensorFront, robot_T_camera: Pose) -> None:
        """Map sensor ``f`` with ``robot_T_camera`` from now on, and carry the hand offsets
        learned through its old mapping across the change of its reading at each hand."""
        old, f.robot_T_camera = f.robot_T_camera, robot_T_camera
        if self._offsets is None or self.params.align.on_refinement != "shift":
            return
        i = self._index[f.sensor_id]
        for side, st in self._offsets.items():
            q = f.hand_in_camera_m.get(side)
            if q is not None:
                shift = robot_T_camera.apply(q) - old.apply(q)
                shift_hand_offsets(st, i, shift, self.params.align)

    def _check_resolved(self) -> None:
        """A refinement resolves its sensor's flag until the drift test, on a window of frames
        all taken after it was applied, disagrees beyond the flag threshold again."""
        if not self._resolved:
            return
        assert self._drift is not None
        window_ns = int(self.params.drift.window_s * 1e9)
        states = {st.sensor_id: st for st in self._drift.states()}
        for sid, applied_ns in list(self._resolved.items()):
            st = states[sid]
            if not st.flagged:
                del self._resolved[sid]  # cleared: nothing left to resolve
            elif (
                st.n_frames > 0
                and st.evaluated_ns is not None
                and st.evaluated_ns - window_ns >= applied_ns
                and st.statistic > st.threshold
            ):
                del self._resolved[sid]
                self._events.append(
                    CalibrationEvent(
                        st.evaluated_ns,
                        "contradicted",
                        sid,
                        f"{sid} still disagrees with {st.reference} after its refinement by "
                        f"{st.translation_mm:.0f} mm and {st.rotation_deg:.1f}° (statistic "
                        f"{st.statistic:.0f} > {st.threshold:.0f}): unresolved again",
                    )
                )

    @property
    def resolved_drift(self) -> tuple[str, ...]:
        """Flagged sensors whose flag an applied refinement resolved (not yet cleared by the
        drift test, not contradicted by it since)."""
        return tuple(s for s in self._flagged if s in self._resolved)

    @property
    def unresolved_drift(self) -> tuple[str, ...]:
        """Flagged sensors that no applied refinement has resolved: the fused hands may be off
        by the drift (``FusedHands.calibration_drift``; the planner holds delivery)."""
        return tuple(s for s in self._flagged if s not in self._resolved)

    @property
    def polishing_drift(self) -> tuple[str, ...]:
        """Sensors whose applied refinement is still coarser than the polish targets while
        more frames can still improve it (the episode's window is not full)."""
        rp = self.params.refine
        out = []
        for sid, r in self._applied.items():
            episode = self._episode_ns.get(sid)
            if episode is None or self._last_upkeep_ns - episode >= rp.window_s * 1e9:
                continue
            if not rp.polished(r):
                out.append(sid)
        return tuple(out)

    @property
    def delivery_hold(self) -> tuple[str, ...]:
        """``FusedHands.calibration_drift``: the unresolved flags, an episode's first applied
        refinement until it is blended in (until then the hands are mapped by neither the old
        calibration nor the new one, and move with the blend), and with
        ``refine.hold_until_polished`` the refinements still being polished. A polish is not
        held: it moves the hands by no more than the refinement's stated error."""
        held = self.unresolved_drift
        held += tuple(s for s, b in self._blends.items() if b.first and s not in held)
        if self.params.refine.hold_until_polished:
            held += tuple(s for s in self.polishing_drift if s not in held)
        return held

    def _try_refinement(self, sensor_id: str, since_ns: int, now_ns: int, full: bool) -> None:
        assert self._refiner is not None and self._drift is not None
        cal = self.calibration
        ref_id = cal.reference_sensor
        inst = self.installed
        robot_T_ref = _pose_of(cal.for_sensor(ref_id))
        inst_ref_T_other = (
            _pose_of(inst.for_sensor(ref_id))
            .inverse()
            .compose(_pose_of(inst.for_sensor(sensor_id)))
        )
        other_c = cal.for_sensor(sensor_id)
        model = other_c.residual
        mean = np.zeros((NUM_JOINTS, 3))
        d = self.params.drift
        sigma, rho, tau, bias = (
            d.residual_sigma_m,
            d.joint_correlation,
            d.correlation_time_s,
            d.bias_sigma_m,
        )
        if model is not None:
            mean[list(model.joints)] = model.mean_in_reference_m
            sigma, rho, tau, bias = (
                model.sigma_m,
                model.joint_correlation,
                model.correlation_time_s,
                model.bias_sigma_m,
            )
        r = self._refiner.refine(
            sensor_id,
            since_ns,
            reference_offset_ns=int(cal.for_sensor(ref_id).time_offset_ns),
            current_offset_ns=int(other_c.time_offset_ns),
            installed=(
                inst_ref_T_other,
                int(inst.for_sensor(sensor_id).time_offset_ns)
                - int(inst.for_sensor(ref_id).time_offset_ns),
            ),
            mean_in_reference_m=mean,
            sigma_m=sigma,
            joint_correlation=rho,
            correlation_time_s=tau,
            bias_sigma_m=bias,
        )
        if r is None:
            return
        if sensor_id in self._moved:
            moved, why = self._moved[sensor_id], "as earlier in this episode"
        else:
            moved, why = self._moved_sensor(sensor_id, since_ns)
        summary = (
            f"{sensor_id} refined against {ref_id} from {r.n_points} joint pairs "
            f"({r.n_rejected} rejected): camera moved {r.moved_m * 100:.1f} cm, turned "
            f"{r.turned_deg:.2f}°, clock offset {r.offset_change_ms:+.1f} ms from the installed "
            f"calibration; standard errors {r.rotation_se_deg:.2f}° / "
            f"{r.translation_se_m * 1000:.1f} mm, spread {r.spread_m[0] * 100:.0f} cm"
        )
        if moved != sensor_id:
            summary += f"; {moved} is the one that moved ({why}): {moved} is refined"
        elif why:
            summary += f" ({why})"
        if not r.usable:
            if self._rejected_reasons.get(sensor_id) != r.failed:
                self._rejected_reasons[sensor_id] = r.failed
                self._events.append(
                    CalibrationEvent(
                        now_ns,
                        "rejected",
                        sensor_id,
                        f"{summary}; not used: {'; '.join(r.reasons)}",
                        refinement=r,
                    )
                )
            return
        rp = self.params.refine
        if rp.mode == "propose" and not (rp.polished(r) or full):
            return  # nothing is in use meanwhile: propose the best the frames allow
        self._refinements += 1
        refined = self._refined_calibration(sensor_id, r, robot_T_ref, now_ns, moved, since_ns)
        if rp.mode == "propose":
            self._proposed.add(sensor_id)
            self._events.append(
                CalibrationEvent(
                    now_ns,
                    "proposed",
                    sensor_id,
                    f"{summary}; proposed as {refined.calibration_id} (not in use: "
                    "`handover calibrate accept` installs it)",
                    refined,
                    r,
                    moved,
                )
            )
            return
        previous = self._applied.get(sensor_id)
        if previous is not None and not (
            r.rotation_se_deg < _POLISH_GAIN * previous.rotation_se_deg
            or r.translation_se_m < _POLISH_GAIN * previous.translation_se_m
        ):
            return  # no better than what is in place: wait for more frames
        f = self._fronts[self._index[moved]]
        blend_ns = int(self.params.refine.blend_s * 1e9)
        self._blends[sensor_id] = _Blend(
            f.robot_T_camera,
            _pose_of(refined.for_sensor(moved)),
            f.time_offset_ns,
            int(refined.for_sensor(moved).time_offset_ns),
            now_ns,
            now_ns + blend_ns,
            target_id=moved,
            first=previous is None,
        )
        # Every sensor's offset was learned against a consensus that held the moved sensor's
        # error (half of it, with two sensors): keeping them as they are would carry it on.
        # ``shift``: the blend carries them across the change (``_move_front``).
        if self.params.align.on_refinement == "forget":
            self._reset_offsets()
        old_fronts = {x.sensor_id: (x.robot_T_camera, x.time_offset_ns) for x in self._fronts}
        self._use(refined)
        for x in self._fronts:  # the blend moves the sensor there; the others stay as they were
            x.robot_T_camera, x.time_offset_ns = old_fronts[x.sensor_id]
        # the first refinement of an episode starts the test's window afresh (the old frames
        # were mapped with the transform that no longer holds); a polish is a small change.
        # A moved reference changes every pair.
        for sid in self.sensor_ids if moved == ref_id else (sensor_id,):
            if sid != ref_id:
                self._configure_drift(sid, reset=previous is None)
        self._applied[sensor_id] = r
        self._moved[sensor_id] = moved
        if sensor_id in self._flagged:
            self._resolved[sensor_id] = now_ns
        self._next_try_ns[sensor_id] = now_ns + blend_ns + int(self.params.refine.period_s * 1e9)
        self._events.append(
            CalibrationEvent(
                now_ns,
                "applied",
                sensor_id,
                f"{summary}; applied as {refined.calibration_id}, blended in over "
                f"{self.params.refine.blend_s:g} s",
                refined,
                r,
                moved,
            )
        )

    def _refined_calibration(
        self,
        sensor_id: str,
        r: Refinement,
        robot_T_ref: Pose,
        now_ns: int,
        moved: str,
        since_ns: int,
    ) -> Calibration:
        """The calibration with ``moved`` re-registered: ``sensor_id`` onto the reference
        (``robot_T_ref · ref_T_other``), or the reference onto ``sensor_id``, whose own pose
        in the robot frame then stands (``robot_T_other · ref_T_other⁻¹``). Either way the
        pair's relative promise is the refinement's. The moved sensor's recorded up becomes
        what its accelerometer reads now, if that reading is from after the flag."""
        cal = self.calibration
        ref_id = cal.reference_sensor
        relative = build_calibration_uncertainty(r.reference_T_other, r.covariance)
        old = cal.for_sensor(moved)
        up = old.up_in_camera
        if self._tilt is not None:
            st = self._tilt.state(moved)
            if st.window_start_ns is not None and st.window_start_ns >= since_ns:
                up = st.up_in_camera
        entries = {}
        if moved == sensor_id:
            pose = robot_T_ref.compose(r.reference_T_other)
            offset = int(r.time_offset_ns) + int(cal.for_sensor(ref_id).time_offset_ns)
            uncertainty: CalibrationUncertainty | None = relative
        else:
            other = cal.for_sensor(sensor_id)
            pose = _pose_of(other).compose(r.reference_T_other.inverse())
            offset = int(old.time_offset_ns)  # the clocks did not move with the mount
            # The reference now stands on the other's installed pose in the robot frame, so
            # it promises what that did (from the installed file: no build-up over polishes),
            # and the pair's relative promise is the refinement's, as when the other moves.
            uncertainty = self._installed_robot_promise(sensor_id)
            entries[sensor_id] = other.model_copy(update={"uncertainty": relative})
        entries[moved] = SensorCalibration(
            sensor_id=moved,
            position_in_robot_m=pose.translation_m,
            orientation_in_robot_wxyz=pose.wxyz,
            time_offset_ns=offset,
            method="refined",
            rmse_m=r.rmse_m,
            n_points=r.n_points,
            uncertainty=uncertainty,
            residual=old.residual,
            up_in_camera=up,
        )
        base_id = self.installed.calibration_id
        suffix = f"-r{self._refinements}"
        return Calibration(
            calibration_id=base_id[: 64 - len(suffix)] + suffix,
            created_ns=max(now_ns, 0),
            reference_sensor=ref_id,
            sensors=tuple(entries.get(c.sensor_id, c) for c in cal.sensors),
            note=f"online refinement of {moved} in {base_id}",
            refined_from=base_id,
        )

    def _installed_robot_promise(self, sensor_id: str) -> CalibrationUncertainty | None:
        """What the installed calibration promises about ``sensor_id`` against the robot: its
        own promise, composed through the reference's when it is relative to the reference."""
        inst = self.installed
        own = inst.for_sensor(sensor_id).uncertainty
        if own is None or own.relative_to == "robot":
            return own
        ref = inst.for_sensor(inst.reference_sensor).uncertainty
        if ref is None:
            return own.model_copy(update={"relative_to": "robot"})
        return CalibrationUncertainty(
            relative_to="robot",
            rotation_sigma_rad=math.hypot(own.rotation_sigma_rad, ref.rotation_sigma_rad),
            translation_sigma_m=math.hypot(own.translation_sigma_m, ref.translation_sigma_m),
        )

    # -- input -----------------------------------------------------------------------------
    def _accept(self, f: _SensorFront, frame: BodyFrame, stamp_ns: int, recv_ns: int) -> bool:
        if stamp_ns > recv_ns + self.params.max_future_ms * 1e6:
            self.counters["future"] += 1
            return False
        if f.last_seq is not None:
            if frame.seq == f.last_seq:
                self.counters["duplicate"] += 1
                return False
            if frame.seq < f.last_seq:
                restarted = (
                    f.last_seq - frame.seq > self.params.restart_seq_gap
                    and f.last_stamp_ns is not None
                    and stamp_ns > f.last_stamp_ns
                )
                if not restarted:
                    self.counters["out_of_order"] += 1
                    return False
                self.counters["sensor_restart"] += 1
                for s in SIDES:
                    f.conf[s].reset()
                self._reset_offsets(f.sensor_id)
            elif f.last_stamp_ns is not None and stamp_ns <= f.last_stamp_ns:
                self.counters["out_of_order"] += 1
                return False
        return True

    def on_frame(self, frame: BodyFrame, recv_ns: int) -> FusedHands | None:
        """Fuse one sensor frame, then do the calibration upkeep it feeds: the two halves
        :meth:`fuse_frame` and :meth:`finish_frame` in one call (what the lockstep simulation
        and the offline rerun do; the service publishes between them)."""
        out = self.fuse_frame(frame, recv_ns)
        self.finish_frame()
        return out

    def fuse_frame(self, frame: BodyFrame, recv_ns: int) -> FusedHands | None:
        """The fused hands with this frame (None: the frame was refused), without the
        calibration upkeep the frame feeds (drift test, refinement, tilt check), which only
        acts on later frames: :meth:`finish_frame` does it, or the next call here does it
        first, so none is ever lost. The upkeep is half of a frame's cost and nearly all of
        its worst case (the drift test's window statistic at 10 Hz), so the service publishes
        before it: a flag or a refinement it raises shows from the next frame on."""
        self.finish_frame()
        i = self._index.get(frame.sensor_id)
        if i is None:
            self.counters["unknown_sensor"] += 1
            return None
        f = self._fronts[i]
        stamp_ns = frame.host_time_ns + f.time_offset_ns
        if not self._accept(f, frame, stamp_ns, recv_ns):
            return None
        f.last_seq, f.last_stamp_ns, f.last_recv_ns = frame.seq, stamp_ns, recv_ns
        self._newest_stamp_ns = max(self._newest_stamp_ns or stamp_ns, stamp_ns)
        self.counters[f"frames_{frame.sensor_id}"] += 1
        t_s = stamp_ns / 1e9
        joints = None
        levels = None
        cam = None
        if frame.body is not None:
            cam = frame.body.position_in_camera_m.astype(np.float64)
            joints = f.robot_T_camera.apply(cam)
            levels = frame.body.confidence
        self._pending = (frame, stamp_ns, cam, levels)
        for side in SIDES:
            v = f.views[side]
            hand_j = HAND_JOINTS[side][0]
            pos = joints[hand_j] if joints is not None else None
            c = update_hand_confidence(f.conf[side], t_s, pos, self.params.confidence)
            if cam is not None and not c.occluded:
                f.hand_in_camera_m[side] = cam[hand_j]
            if self._offsets is not None:
                st = self._offsets[side]
                seen = None if pos is None or c.occluded else pos
                level = int(levels[hand_j]) if levels is not None else int(Confidence.NONE)
                confident = (
                    seen is not None
                    and c.weight > self.params.validity_threshold
                    and level >= int(Confidence.MEDIUM)
                )
                cal_cov = _calibration_cov_at(seen, f.promises) if seen is not None else None
                extra = float(np.trace(cal_cov)) / 3.0 if cal_cov is not None else 0.0
                if update_hand_offsets(st, i, t_s, seen, confident, self.params.align, extra):
                    self.counters["offset_updates"] += 1
                if seen is not None:
                    pos = seen - applied_offset(st, i, t_s, self.params.align)
            if pos is not None and not c.occluded:
                v.position_in_robot_m = pos
                votes = (
                    not self.params.palm.measured_joints_only
                    or levels is None
                    or palm_joints_measured(levels, side)
                )
                v.normal_in_robot = (
                    compute_palm_normal(joints, side) if votes else None  # type: ignore[arg-type]
                )
                v.calibration_cov_m2 = _calibration_cov_at(pos, f.promises)
            v.stamp_s = t_s
            v.weight = c.weight
            v.occluded = c.occluded
            v.level = int(levels[hand_j]) if levels is not None else int(Confidence.NONE)
            v.fresh = True
        out = self._fuse(stamp_ns, recv_ns)
        for side in SIDES:
            f.views[side].fresh = False
        return out

    def finish_frame(self) -> None:
        """The calibration upkeep of the last fused frame (nothing when it is done)."""
        pending, self._pending = self._pending, None
        if pending is None:
            return
        frame, stamp_ns, cam, levels = pending
        if cam is not None and levels is not None and self._drift is not None:
            self._drift.add_frame(frame.sensor_id, stamp_ns, cam, levels)
            if self._refiner is not None:
                self._refiner.add_frame(frame.sensor_id, frame.host_time_ns, cam, levels)
        if self._tilt is not None:
            self._tilt.add(frame.sensor_id, stamp_ns, frame.accel_in_camera_mps2)
        if self._drift is not None:
            self._upkeep(stamp_ns)

    def sensor_views(self, side: Side) -> dict[str, SensorView]:
        """What each sensor last said about ``side`` (for tracing and benchmarks)."""
        return {f.sensor_id: f.views[side] for f in self._fronts}

    def tick(self, recv_ns: int) -> FusedHands:
        """Output without a new frame (heartbeat while sensors are silent)."""
        self.finish_frame()
        stamp = max(self._newest_stamp_ns or 0, 0)
        return self._fuse(stamp, recv_ns)

    # -- output ----------------------------------------------------------------------------
    def _staleness(self, f: _SensorFront, stamp_ns: int, recv_ns: int) -> bool:
        if f.last_stamp_ns is None or f.last_recv_ns is None:
            return True
        lim = self.params.staleness_ms * 1e6
        return (stamp_ns - f.last_stamp_ns > lim) or (recv_ns - f.last_recv_ns > lim)

    def _fuse(self, stamp_ns: int, recv_ns: int) -> FusedHands:
        t_s = stamp_ns / 1e9
        newest = max(stamp_ns, self._newest_stamp_ns or stamp_ns)
        stale = [self._staleness(f, newest, recv_ns) for f in self._fronts]
        fused: dict[Side, tuple[FloatArray, FloatArray | None, bool, list[SensorView]]] = {}
        for side in SIDES:
            views = []
            for f, st in zip(self._fronts, stale, strict=True):
                v = f.views[side]
                if st:
                    v.stale, v.weight, v.occluded = True, 0.0, True
                else:
                    v.stale = False
                views.append(v)
            pos, cov, valid = self.method.fuse(side, t_s, views, self.params.validity_threshold)
            if pos is None:
                pos = self._last_position.get(side, np.zeros(3))
                valid = False
            self._last_position[side] = pos
            update_palm_mode(
                self._palm[side],
                t_s,
                [v.normal_in_robot if not v.stale else None for v in views],
                [v.weight for v in views],
                self.params.palm,
            )
            fused[side] = (pos, cov, valid, views)
        # the two hands' modes agree before either estimate is built (no copy of each after)
        modes = agree_palm_modes(self._palm["left"], self._palm["right"])
        hands = {}
        for side, mode in zip(SIDES, modes, strict=True):
            pos, cov, valid, views = fused[side]
            hands[side] = HandEstimate.trusted(
                position_in_robot_m=pos,
                covariance_m2=cov,
                weights=np.array([v.weight for v in views]),
                occluded=np.array([v.occluded for v in views], dtype=bool),
                stale=np.array([v.stale for v in views], dtype=bool),
                palm_mode=mode,
                valid=bool(valid),
            )
        self._seq += 1
        return FusedHands.trusted(
            seq=self._seq,
            stamp_ns=max(stamp_ns, 0),
            host_time_ns=recv_ns,
            method=self.method.name,
            sensor_ids=self.sensor_ids,
            left=hands["left"],
            right=hands["right"],
            calibration_drift=self.delivery_hold,
        )


def _promises(
    calibration: Calibration, sensor_id: str
) -> tuple[tuple[CalibrationUncertainty, FloatArray], ...]:
    c = calibration.for_sensor(sensor_id)
    if c.uncertainty is None:
        return ()
    out = [(c.uncertainty, np.asarray(c.position_in_robot_m, dtype=np.float64))]
    ref = calibration.for_sensor(calibration.reference_sensor)
    if c.uncertainty.relative_to == "reference" and ref.uncertainty is not None:
        out.append((ref.uncertainty, np.asarray(ref.position_in_robot_m, dtype=np.float64)))
    return tuple(out)


def _calibration_cov_at(
    point_in_robot_m: FloatArray, promises: tuple[tuple[CalibrationUncertainty, FloatArray], ...]
) -> FloatArray | None:
    """Covariance (m²) of a mapped point's error from the calibration's promises: a
    translation error σ_t of the camera origin and an isotropic rotation error σ_r about it,
    ``σ_t² I + σ_r² (|d|² I − d dᵀ)`` with ``d`` from the origin to the point, summed over the
    promises the mapping composes."""
    if not promises:
        return None
    p = np.asarray(point_in_robot_m, dtype=np.float64)
    # entry by entry in Python floats (called for every hand of every frame): the operations,
    # and their order, of ``cov += σt² I; cov += σr² (|d|² I − d dᵀ)`` on arrays, so the
    # same bits, without a dozen numpy calls
    cov = [0.0] * 9
    for u, origin in promises:
        d = p - origin
        dd = float(d @ d)
        st2, sr2 = u.translation_sigma_m**2, u.rotation_sigma_rad**2
        dl = d.tolist()
        for i in range(3):
            for j in range(3):
                eye = 1.0 if i == j else 0.0
                k = 3 * i + j
                cov[k] = (cov[k] + st2 * eye) + sr2 * (dd * eye - dl[i] * dl[j])
    return np.array(cov).reshape(3, 3)


def _pose_of(c: SensorCalibration) -> Pose:
    w, x, y, z = c.orientation_in_robot_wxyz
    return Pose.from_scipy(c.position_in_robot_m, Rotation.from_quat([x, y, z, w]))


def _interpolate_pose(a: Pose, b: Pose, frac: float) -> Pose:
    if frac >= 1.0:
        return b
    return Pose(
        a.translation_m + frac * (b.translation_m - a.translation_m),
        slerp_wxyz(a.wxyz, b.wxyz, frac),
    )


def build_fusion_engine(
    sensor_ids: tuple[str, ...], calibration: Calibration, params: FusionParams
) -> FusionEngine:
    missing = [s for s in sensor_ids if s not in {c.sensor_id for c in calibration.sensors}]
    if missing:
        raise ValueError(
            f"calibration {calibration.calibration_id!r} has no entry for {missing}; "
            f"it covers {[c.sensor_id for c in calibration.sensors]}"
        )
    return FusionEngine(sensor_ids, calibration, params)
