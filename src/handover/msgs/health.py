"""Service health (``handover/health/<service>``), 1 Hz."""

from __future__ import annotations

import re
from typing import Literal

from pydantic import Field

from handover.msgs.base import Message, NonNegInt, ServiceName, TimeNs

__all__ = ["HEALTH_COUNTERS", "HEALTH_GAUGES", "Health", "documented_counter"]


class Health(Message):
    """What a process says about itself once a second: counters, gauges, loop rate."""

    schema_name = "handover.Health"

    service: ServiceName
    """The service's instance name: the ``<service>`` of the key."""
    host: str = Field(max_length=255)
    """Host name."""
    pid: NonNegInt
    """Process id."""
    started_ns: TimeNs
    """When the process started its loop (Unix time)."""
    stamp_ns: TimeNs
    """When this health was made (Unix time)."""
    status: Literal["ok", "degraded", "error"]
    """``ok``; ``degraded`` (running with a fault: a stale sensor, drops...); ``error``."""
    detail: str = Field(default="", max_length=500)
    """One line: what the service does and what is wrong, if anything."""
    counters: dict[str, NonNegInt] = Field(default_factory=dict)
    """Monotonic counters by name (``HEALTH_COUNTERS``: received, published, malformed,
    out_of_order, loop_overruns...)."""
    loop_rate_hz: float = Field(ge=0.0, allow_inf_nan=False)
    """Achieved rate of the service's loop: steps taken since its previous health over the
    time since then (0 in the first health, and for the router and the recorder, which have
    no loop)."""
    loop_overruns: NonNegInt = 0
    """Loop steps that took longer than one period."""
    gauges: dict[str, float] = Field(default_factory=dict)
    """Per-sensor weights and planner state, for the monitor; free-form numbers."""
    simulated: tuple[str, ...] = Field(default=(), max_length=16)
    """The simulated parts this service runs (e.g. ``source sim``); empty on real hardware."""


#: Every counter name a health message carries, ``<placeholder>`` for a family, with who
#: counts it and what; docs/messages.md is made from this, and a test checks that what a
#: ``handover up`` run publishes is all here.
HEALTH_COUNTERS: dict[str, tuple[str, str]] = {
    "received": ("every service", "samples received and decoded on its subscriptions"),
    "published": ("every service", "messages it published (health included)"),
    "malformed": ("every service", "payloads that failed to decode, dropped"),
    "malformed_<kind>": (
        "every service",
        "the same by kind: too_large, malformed (not msgpack or not a map), version, schema",
    ),
    "overwritten": (
        "every service",
        "samples replaced unread in a latest-only inbox (a slow stage, not a queue)",
    ),
    "inbox_full": ("every service", "samples refused by a full FIFO inbox (the recorder's queue)"),
    "inbox_full_bytes": ("every service", "payload bytes of those samples"),
    "loop_overruns": ("services", "loop steps longer than one period"),
    "loop_ticks": ("services", "loop steps taken (the mean rate between two healths)"),
    "frames_<sensor_id>": ("fusion", "body frames accepted from that sensor"),
    "duplicate": ("fusion", "frames dropped: the same sequence number again"),
    "out_of_order": ("fusion", "frames dropped: older than the newest (a replay, reordering)"),
    "future": ("fusion", "frames dropped: stamped more than max_future_ms ahead"),
    "sensor_restart": ("fusion", "a sensor's sequence fell back with newer times: state reset"),
    "unknown_sensor": ("fusion", "frames from a sensor not in sensor_ids"),
    "offset_updates": (
        "fusion",
        "frames a sensor's hand offset was learned from, against the others' consensus "
        "(fusion.align)",
    ),
    "calibration_reloads": ("fusion", "calibration file changes taken"),
    "calibration_rejected": ("fusion", "calibration file changes refused (the old one is kept)"),
    "drift_<event>": (
        "fusion",
        "drift test events: flagged, cleared, contradicted (a refinement that did not hold)",
    ),
    "refinement_<event>": (
        "fusion",
        "online refinements: proposed (written beside the installed file), applied, rejected",
    ),
    "calibration_write_failed": ("fusion", "refined calibrations that could not be written"),
    "safety_<kind>": (
        "arm_ctrl",
        "safety governor events by kind: invalid, stale, workspace, jump, speed, watchdog, "
        "estop, torque, joint_limit",
    ),
    "target_refused": ("arm_ctrl", "targets the safety governor refused (logged with why)"),
    "target_replayed": ("arm_ctrl", "targets neither newer in seq nor in stamp, refused"),
    "sim_lag_steps": ("arm_ctrl (sim)", "1 ms steps the simulated arm skipped to keep up"),
    "written": ("recorder", "messages written to the file"),
    "bytes_written": ("recorder", "payload bytes written"),
    "flushed": ("recorder", "messages in the file as of the last flush (survive a SIGKILL)"),
    "flushes": ("recorder", "flushes (one every flush interval while writing)"),
    "dropped_overflow": ("recorder", "samples dropped because its queue was full"),
    "sessions_opened": ("router", "zenoh sessions that connected since start"),
    "sessions_closed": ("router", "zenoh sessions that went away since start"),
}

#: Gauges (current values, free-form numbers) by name, ``<placeholder>`` for a family.
HEALTH_GAUGES: dict[str, tuple[str, str]] = {
    "w_<side>_<sensor_id>": ("fusion", "eq. 3 weight of that sensor for the left/right hand"),
    "stale_<sensor_id>": ("fusion", "1 when that sensor's newest frame is stale"),
    "delivery_error_m": ("planner", "largest desired-current gripper distance"),
    "frames": ("kinect_<id>", "frames published"),
    "body_fraction": ("kinect_<id>", "fraction of them with a body"),
    "source_<what>": (
        "kinect_<id>",
        "the frame source's own counters; the live Kinect: captures, captures_dropped, "
        "captures_without_depth, skeletons_failed, bodies_rejected, imu_samples, imu_errors",
    ),
    "queue_bytes": ("recorder", "bytes waiting for the writer"),
    "queue_capacity_bytes": ("recorder", "the queue's bound"),
    "peak_queue_bytes": ("recorder", "the most the queue held"),
    "clients": ("router", "client sessions connected now"),
    "peers": ("router", "peer sessions connected now"),
    "routers": ("router", "router sessions connected now"),
    "drift_<sensor_id>_<what>": (
        "fusion",
        "the drift test on that sensor: flag (0/1), resolved (0/1: an applied refinement "
        "resolved the flag), mm and deg (its rigid disagreement at the body), stat and "
        "threshold (χ²₆), frames (in the window), since_s (when flagged, epoch s)",
    ),
    "tilt_<sensor_id>_<what>": (
        "fusion",
        "that sensor's accelerometer against the up its calibration recorded: flag (0/1: "
        "tilted), deg (the angle), decided (0/1: a steady window compared them)",
    ),
}


def documented_counter(name: str, table: dict[str, tuple[str, str]] | None = None) -> bool:
    """Whether ``name`` is in ``table`` (default: the counters), a ``<...>`` part matching
    any key segment (``frames_top`` matches ``frames_<sensor_id>``)."""
    for pattern in table if table is not None else HEALTH_COUNTERS:
        rx = "^" + re.sub(r"<[a-z_]+>", "[a-z0-9_]+", re.escape(pattern)) + "$"
        if re.fullmatch(rx, name):
            return True
    return False
