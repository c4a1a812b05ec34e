"""Tilt: has a sensor turned since it was calibrated, by its own accelerometer?

Every Azure Kinect carries an IMU. At rest its accelerometer reads the specific force, 1 g
pointing up; the calibration records that direction in the depth camera frame
(``SensorCalibration.up_in_camera``). A knock that tilts the camera (any rotation about a
horizontal axis) turns the reading by the same angle; a pure yaw or a pure shift does not.
The check is per sensor and absolute, so unlike the drift test (which sees two sensors
disagree) it says *which* sensor tilted: the fusion uses it to refine the sensor that moved,
the reference included.

Over a sliding window (``window_s``) of the frames' readings (``BodyFrame.accel_in_camera_mps2``)
the mean direction is compared with the recorded one, but only on a **steady** window: every
reading within ``static_tolerance_mps2`` of 1 g and the readings' directions within
``steady_deg`` (RMS) of their mean. A mobile base that accelerates, arms that shake the
mount, or the knock's own jolt make the window unsteady, and the last verdict stands. A
sensor counts as tilted when its steady mean is more than ``allowance_deg`` from the
recorded up (the accelerometer's own drift: the LSM6DSM's zero-g level moves ±0.1 mg/°C, 0.11°
over a 20 °C swing; twice that). The per-frame noise (90 µg/√Hz at 1.6 kHz: ~0.02° per 30 Hz
frame) averages far below it. Pure: arrays in, values out.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from handover.spatial import STANDARD_GRAVITY_MPS2, FloatArray

__all__ = ["TiltMonitor", "TiltParams", "TiltState", "build_up_in_camera", "tilt_gauges"]


class TiltParams(BaseModel):
    """The tilt check (module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    #: Sliding window of readings (s).
    window_s: float = Field(default=2.0, gt=0.0, le=60.0)
    #: A window needs this many readings to decide (half a 2 s window at 30 Hz).
    min_frames: int = Field(default=30, ge=3)
    #: A reading further than this from 1 g is not at rest (m/s²): a horizontal acceleration
    #: a changes |f| by only a²/2g, so this gate alone is weak; the steadiness gate is the
    #: one that rejects a base that accelerates.
    static_tolerance_mps2: float = Field(default=0.1, gt=0.0, le=5.0)
    #: The readings' directions must stay within this of their mean (RMS, degrees): at rest
    #: the noise is ~0.02° per frame.
    steady_deg: float = Field(default=0.1, gt=0.0, le=10.0)
    #: Tilted: the steady mean direction this far from the recorded up (degrees).
    allowance_deg: float = Field(default=0.25, gt=0.0, le=20.0)
    #: The window is evaluated at most this often (Hz of sensor time).
    evaluate_hz: float = Field(default=10.0, gt=0.0, le=1000.0)
    #: A refinement waits this long after its flag for a verdict from readings all taken
    #: after the flag (the knock's jolt makes windows unsteady for a while), then goes ahead
    #: without one (s).
    max_wait_s: float = Field(default=6.0, ge=0.0, le=60.0)


@dataclass(frozen=True, slots=True)
class TiltState:
    """The tilt check's verdict on one sensor."""

    sensor_id: str
    #: Whether a steady window has been compared with a recorded up (False: no IMU, no
    #: recorded up, or no steady window yet since the reference was set).
    decided: bool
    tilted: bool
    #: Angle between the last steady window's mean and the recorded up (degrees).
    angle_deg: float
    #: The last steady window's mean up direction (unit, camera frame), None before one.
    up_in_camera: FloatArray | None
    #: Aligned time of the oldest reading of the window behind the verdict and ``up_in_camera``
    #: (ns; None before one): a verdict about a knock must come from readings after it.
    window_start_ns: int | None = None


class _Sensor:
    def __init__(self, sensor_id: str) -> None:
        self.sensor_id = sensor_id
        self.readings: deque[tuple[int, FloatArray]] = deque()
        self.reference: FloatArray | None = None
        self.decided = False
        self.tilted = False
        self.angle_deg = 0.0
        self.up: FloatArray | None = None
        self.window_start_ns: int | None = None
        self.next_eval_ns = 0

    def state(self) -> TiltState:
        return TiltState(
            self.sensor_id,
            self.decided,
            self.tilted,
            self.angle_deg,
            None if self.up is None else self.up.copy(),
            self.window_start_ns,
        )


class TiltMonitor:
    """Feed every frame's reading with its aligned time; read :meth:`state`.
    :meth:`set_reference` with each calibration in use (its ``up_in_camera``)."""

    def __init__(self, sensor_ids: tuple[str, ...], params: TiltParams) -> None:
        self.p = params
        self._sensors = {s: _Sensor(s) for s in sensor_ids}

    def set_reference(self, sensor_id: str, up_in_camera: FloatArray | None) -> None:
        """The up direction the calibration recorded (None: this sensor is not checked).
        A new reference drops the verdict, not the readings."""
        s = self._sensors[sensor_id]
        if up_in_camera is None:
            s.reference = None
        else:
            u = np.asarray(up_in_camera, dtype=np.float64)
            s.reference = u / np.linalg.norm(u)
        s.decided, s.tilted, s.angle_deg = False, False, 0.0
        self._evaluate(s)

    def add(self, sensor_id: str, t_ns: int, accel_in_camera_mps2: FloatArray | None) -> None:
        if not self.p.enabled or accel_in_camera_mps2 is None:
            return
        s = self._sensors.get(sensor_id)
        if s is None:
            return
        a = np.asarray(accel_in_camera_mps2, dtype=np.float64)
        if a.shape != (3,) or not np.isfinite(a).all():
            return
        s.readings.append((int(t_ns), a))
        w_ns = int(self.p.window_s * 1e9)
        while s.readings and s.readings[0][0] < t_ns - w_ns:
            s.readings.popleft()
        if t_ns >= s.next_eval_ns:
            s.next_eval_ns = int(t_ns) + int(1e9 / self.p.evaluate_hz)
            self._evaluate(s)

    def state(self, sensor_id: str) -> TiltState:
        return self._sensors[sensor_id].state()

    def states(self) -> tuple[TiltState, ...]:
        return tuple(s.state() for s in self._sensors.values())

    def _evaluate(self, s: _Sensor) -> None:
        if len(s.readings) < self.p.min_frames:
            return
        a = np.array([r for _, r in s.readings])
        norms = np.linalg.norm(a, axis=1)
        if np.any(np.abs(norms - STANDARD_GRAVITY_MPS2) > self.p.static_tolerance_mps2):
            return  # not at rest: the last verdict stands
        mean, spread_deg = _mean_direction(a)
        if spread_deg > self.p.steady_deg:
            return
        s.up = mean
        s.window_start_ns = s.readings[0][0]
        if s.reference is None:
            return
        s.angle_deg = float(np.degrees(np.arccos(np.clip(float(mean @ s.reference), -1.0, 1.0))))
        s.decided = True
        s.tilted = s.angle_deg > self.p.allowance_deg


def _mean_direction(readings: FloatArray) -> tuple[FloatArray, float]:
    """The unit mean of the readings' directions and their RMS angle about it (degrees)."""
    dirs = readings / np.linalg.norm(readings, axis=1)[:, None]
    mean = dirs.mean(axis=0)
    mean /= np.linalg.norm(mean)
    spread = np.degrees(np.arccos(np.clip(dirs @ mean, -1.0, 1.0)))
    return mean, math.sqrt(float(np.mean(spread**2)))


def build_up_in_camera(
    readings: list[FloatArray | None], params: TiltParams | None = None
) -> tuple[FloatArray | None, int, float]:
    """What a calibration records: the mean up direction of a session's readings at rest
    (within ``static_tolerance_mps2`` of 1 g), how many there were, and their RMS spread
    about it (degrees). None with fewer than ``min_frames`` such readings (no IMU, or a
    sensor that never stood still)."""
    p = params or TiltParams()
    a = np.array([r for r in readings if r is not None and np.isfinite(r).all()], dtype=float)
    if a.size == 0:
        return None, 0, 0.0
    norms = np.linalg.norm(a, axis=1)
    a = a[np.abs(norms - STANDARD_GRAVITY_MPS2) <= p.static_tolerance_mps2]
    if len(a) < p.min_frames:
        return None, len(a), 0.0
    mean, spread_deg = _mean_direction(a)
    return mean, len(a), spread_deg


def tilt_gauges(states: tuple[TiltState, ...]) -> dict[str, float]:
    """The tilt check as health gauges (``tilt_<sensor>_<what>``): tilted (0/1), the angle
    from the recorded up (deg), and whether a steady window decided it (0/1)."""
    out: dict[str, float] = {}
    for st in states:
        g = f"tilt_{st.sensor_id}_"
        out[g + "flag"] = float(st.tilted)
        out[g + "deg"] = round(st.angle_deg, 3)
        out[g + "decided"] = float(st.decided)
    return out
