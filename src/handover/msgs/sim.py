"""Simulation-only messages: world snapshot for simulated sensors, ground truth, outcome."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from handover.k4abt import NUM_JOINTS
from handover.msgs.base import Message, NonNegInt, TimeNs, array_field

__all__ = ["SimOutcome", "SimTruth", "WorldSnapshot"]


class WorldSnapshot(Message):
    """``handover/sim/world``: what simulated sensors need to render a frame (world frame)."""

    schema_name = "handover.WorldSnapshot"

    seq: NonNegInt
    """Snapshot counter."""
    stamp_ns: TimeNs
    """World time of the snapshot (Unix time)."""
    joints_in_world_m: array_field("float64", NUM_JOINTS, 3, bound=100.0)  # type: ignore[valid-type]
    """True receiver joints (K4ABT order) in the world frame, z up. float64, where a sensor's
    ``BodyFrame`` is float32: this is the truth the simulated sensors compute occlusion and
    noise from, as the lockstep simulation does in float64; only what a sensor outputs is
    float32, as the K4ABT SDK's is."""
    joint_orientations_in_world_wxyz: array_field("float64", NUM_JOINTS, 4, unit_rows=True)  # type: ignore[valid-type]
    """True joint orientations, unit quaternions w, x, y, z, world frame."""
    base_pose_in_world: array_field("float64", 3, bound=1000.0)  # type: ignore[valid-type]
    """Robot base pose in the world: x, y (m), yaw (rad)."""
    boxes_center_m: array_field("float64", None, 3, bound=100.0)  # type: ignore[valid-type]
    """Oriented boxes' centres in the world frame: the carried box first, then static scenery
    (the ladder)."""
    boxes_wxyz: array_field("float64", None, 4, unit_rows=True)  # type: ignore[valid-type]
    """Each box's orientation, unit quaternion w, x, y, z."""
    boxes_half_extent_m: array_field("float64", None, 3, lo=0.0, hi=10.0)  # type: ignore[valid-type]
    """Each box's half sizes along its own axes."""
    arm_segments_in_world_m: array_field("float64", None, 2, 3, bound=100.0)  # type: ignore[valid-type]
    """Arm link capsules: each segment's two end points in the world frame."""
    arm_radii_m: array_field("float64", None, lo=0.0, hi=1.0)  # type: ignore[valid-type]
    """Each arm capsule's radius."""
    box_held: bool = True
    """The robot still holds the box."""
    scenario_digest: str = Field(default="", pattern=r"^([0-9a-f]{16})?$")
    """The world's scenario (16 hex digits of its content); a simulated sensor playing another
    scenario refuses the world. Empty: not said (logs from before it was)."""


class SimTruth(Message):
    """``handover/sim/truth``: ground truth, so any log can be scored afterwards."""

    schema_name = "handover.SimTruth"

    seq: NonNegInt
    """The snapshot counter of the same world step."""
    stamp_ns: TimeNs
    """World time (Unix time)."""
    experiment: int = Field(ge=1, le=4)
    """The paper's experiment, 1-4."""
    seed: NonNegInt
    """The repetition's seed (receiver, noise, timing)."""
    hand_left_in_robot_m: array_field("float64", 3, bound=100.0)  # type: ignore[valid-type]
    """True left hand (palm centre) position in the robot frame."""
    hand_right_in_robot_m: array_field("float64", 3, bound=100.0)  # type: ignore[valid-type]
    """True right hand position in the robot frame."""
    palm_mode: Literal["up", "down"]
    """The receiver's true palm mode."""
    desired_left_in_robot_m: array_field("float64", 3, bound=100.0)  # type: ignore[valid-type]
    """Where the left gripper should be for the true hands (eq. 12-17 applied to the truth)."""
    desired_right_in_robot_m: array_field("float64", 3, bound=100.0)  # type: ignore[valid-type]
    """The same for the right gripper."""
    phase: Literal["setup", "approach", "handover", "finished"]
    """``setup`` until the robot drives, ``approach``, ``handover`` once the base arrived,
    ``finished`` after the verdict."""


class SimOutcome(Message):
    """``handover/sim/outcome``: the judge's verdict on one handover."""

    schema_name = "handover.SimOutcome"

    stamp_ns: TimeNs
    """When the judge decided (Unix time)."""
    experiment: int = Field(ge=1, le=4)
    """The paper's experiment, 1-4."""
    seed: NonNegInt
    """The repetition's seed."""
    success: bool
    """The handover succeeded (both grippers within 5 cm of where the true hands ask, true palm
    mode, in time, no safety stop)."""
    reason: str = Field(max_length=64)
    """``delivered``, or why not: ``wrong_location``, ``wrong_mode``, ``timeout``,
    ``safety_stop``, ``dropped``..."""
    duration_s: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    """From the base arriving to the release (None: no release)."""
    gripper_error_left_m: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    """Left gripper's distance from where the true hands ask, at release."""
    gripper_error_right_m: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    """Right gripper's distance from where the true hands ask, at release."""
    detail: str = Field(default="", max_length=500)
    """The judge's figures in words."""
