"""Body frames from one body-tracking sensor (``handover/sensors/<sensor_id>/body``)."""

from __future__ import annotations

from handover.k4abt import NUM_JOINTS
from handover.msgs.base import Message, NonNegInt, SensorId, TimeNs, array_field

__all__ = ["Body", "BodyFrame"]


class Body(Message):
    """One tracked body: 32 K4ABT joints in the sensor's depth camera frame (metres)."""

    body_id: NonNegInt
    """The body tracker's id for this body, stable while it is tracked."""
    position_in_camera_m: array_field("float32", NUM_JOINTS, 3, bound=10.0)  # type: ignore[valid-type]
    """+x right, +y down, +z forward; |value| ≤ 10 m (the Kinect's range is 0.5-3.86 m)."""
    orientation_in_camera_wxyz: array_field("float32", NUM_JOINTS, 4, unit_rows=True)  # type: ignore[valid-type]
    """Unit quaternions w, x, y, z in the camera frame."""
    confidence: array_field("uint8", NUM_JOINTS, lo=0, hi=3)  # type: ignore[valid-type]
    """k4abt confidence level per joint: 0 NONE, 1 LOW (occluded, predicted), 2 MEDIUM, 3 HIGH."""


class BodyFrame(Message):
    """What one sensor saw in one capture: the receiver's body, or nothing."""

    schema_name = "handover.BodyFrame"

    sensor_id: SensorId
    """Which sensor (``top``, ``bottom``...): the ``<sensor_id>`` of the key."""
    seq: NonNegInt
    """Frame counter of this sensor, from 1; it falls back only when the sensor restarts."""
    sensor_time_ns: TimeNs
    """Device timestamp of the capture on the sensor's own clock."""
    host_time_ns: TimeNs
    """Host wall clock (CLOCK_REALTIME) at capture; the fusion aligns on this."""
    bodies_in_view: NonNegInt = 0
    """Bodies the tracker reported; ``body`` is the one chosen as the receiver."""
    body: Body | None = None
    """The receiver's body, or None when no body is tracked (an empty frame)."""
    accel_in_camera_mps2: array_field("float32", 3, bound=160.0) | None = None  # type: ignore[valid-type]
    """The sensor's accelerometer, averaged since the previous frame and rotated into the depth
    camera frame (m/s²; specific force: at rest it points up, |a| ≈ 9.81); None without an IMU.
    The fusion's tilt check compares its direction with the one the calibration recorded."""
