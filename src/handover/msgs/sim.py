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
    stamp_ns: TimeNs
    #: True receiver joints in the world frame (z up, metres) and their orientations.
    joints_in_world_m: array_field("float64", NUM_JOINTS, 3, bound=100.0)  # type: ignore[valid-type]
    joint_orientations_in_world_wxyz: array_field("float64", NUM_JOINTS, 4, unit_rows=True)  # type: ignore[valid-type]
    #: Robot base pose in the world: x, y (m), yaw (rad).
    base_pose_in_world: array_field("float64", 3, bound=1000.0)  # type: ignore[valid-type]
    #: Oriented boxes in the world frame: the carried box first, then static scenery (ladder).
    boxes_center_m: array_field("float64", None, 3, bound=100.0)  # type: ignore[valid-type]
    boxes_wxyz: array_field("float64", None, 4, unit_rows=True)  # type: ignore[valid-type]
    boxes_half_extent_m: array_field("float64", None, 3, lo=0.0, hi=10.0)  # type: ignore[valid-type]
    #: Arm link capsules: segment end points (K, 2, 3) in the world frame and radii (K,).
    arm_segments_in_world_m: array_field("float64", None, 2, 3, bound=100.0)  # type: ignore[valid-type]
    arm_radii_m: array_field("float64", None, lo=0.0, hi=1.0)  # type: ignore[valid-type]
    #: The robot still holds the box.
    box_held: bool = True


class SimTruth(Message):
    """``handover/sim/truth``: ground truth, so any log can be scored afterwards."""

    schema_name = "handover.SimTruth"

    seq: NonNegInt
    stamp_ns: TimeNs
    experiment: int = Field(ge=1, le=4)
    seed: NonNegInt
    #: True hand (palm centre) positions in the robot frame.
    hand_left_in_robot_m: array_field("float64", 3, bound=100.0)  # type: ignore[valid-type]
    hand_right_in_robot_m: array_field("float64", 3, bound=100.0)  # type: ignore[valid-type]
    palm_mode: Literal["up", "down"]
    #: Where the grippers should be for the true hands (eq. 12-17 applied to the truth).
    desired_left_in_robot_m: array_field("float64", 3, bound=100.0)  # type: ignore[valid-type]
    desired_right_in_robot_m: array_field("float64", 3, bound=100.0)  # type: ignore[valid-type]
    phase: Literal["setup", "approach", "handover", "finished"]


class SimOutcome(Message):
    """``handover/sim/outcome``: the judge's verdict on one handover."""

    schema_name = "handover.SimOutcome"

    stamp_ns: TimeNs
    experiment: int = Field(ge=1, le=4)
    seed: NonNegInt
    success: bool
    #: ``delivered``, or why not: ``wrong_location``, ``wrong_mode``, ``timeout``,
    #: ``safety_stop``, ``dropped``...
    reason: str = Field(max_length=64)
    duration_s: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    gripper_error_left_m: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    gripper_error_right_m: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    detail: str = Field(default="", max_length=500)
