"""Frozen value types for gripper poses and dual-arm targets.

All poses are in the robot frame (the URDF ``base`` frame: x forward, y left, z up), positions
in metres, orientations as unit quaternions in w, x, y, z order (the order of
:class:`handover.msgs.arm.PoseTarget`; note that scipy uses x, y, z, w).

Arrays held by these types are private read-only float64 copies, so a value cannot change
after it was validated. Construction rejects wrong shapes, NaN/inf and non-unit quaternions with
a :class:`ValueError` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "SIDES",
    "DualArmTarget",
    "FloatArray",
    "GripperPose",
    "Side",
    "as_finite_vector",
    "check_side",
]

FloatArray = NDArray[np.float64]
Side = Literal["left", "right"]
SIDES: tuple[Side, Side] = ("left", "right")

#: Accepted deviation of a quaternion's norm from 1 before it is renormalised.
_UNIT_TOL = 1e-2


def check_side(side: str) -> Side:
    """Return ``side`` typed as :data:`Side`, or raise ``ValueError`` listing the choices."""
    if side == "left":
        return "left"
    if side == "right":
        return "right"
    raise ValueError(f"invalid arm side {side!r}: expected one of {list(SIDES)}")


def as_finite_vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    """A read-only float64 copy of ``value`` with shape ``(size,)``; ``ValueError`` otherwise."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    if arr.shape != (size,):
        raise ValueError(f"{name}: expected shape ({size},), got {arr.shape}")
    # Fast path: NaN/inf propagate into the dot product (overflow falls back to the full test).
    if not math.isfinite(arr.dot(arr)) and not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or infinity: {arr.tolist()}")
    arr.flags.writeable = False
    return arr


def _as_unit_quaternion(value: ArrayLike, name: str) -> FloatArray:
    arr = as_finite_vector(value, 4, name)
    norm = math.sqrt(arr.dot(arr))
    if abs(norm - 1.0) > _UNIT_TOL:
        raise ValueError(f"{name}: not a unit quaternion (norm {norm:.6g})")
    if norm != 1.0:
        arr = arr / norm
        arr.flags.writeable = False
    return arr


@dataclass(frozen=True, slots=True, eq=False)
class GripperPose:
    """A gripper pose in the robot frame: position (m) and orientation (unit quaternion wxyz).

    Equality is exact and element-wise (``q`` and ``−q`` compare unequal although they are
    the same rotation: use :meth:`angle_to_rad` for a geometric comparison).
    """

    position_in_robot_m: FloatArray
    orientation_in_robot_wxyz: FloatArray

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GripperPose):
            return NotImplemented
        return bool(
            np.array_equal(self.position_in_robot_m, other.position_in_robot_m)
            and np.array_equal(self.orientation_in_robot_wxyz, other.orientation_in_robot_wxyz)
        )

    def __hash__(self) -> int:
        return hash(
            (
                tuple(self.position_in_robot_m.tolist()),
                tuple(self.orientation_in_robot_wxyz.tolist()),
            )
        )

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "position_in_robot_m",
            as_finite_vector(self.position_in_robot_m, 3, "position_in_robot_m"),
        )
        object.__setattr__(
            self,
            "orientation_in_robot_wxyz",
            _as_unit_quaternion(self.orientation_in_robot_wxyz, "orientation_in_robot_wxyz"),
        )

    @classmethod
    def trusted(
        cls, position_in_robot_m: FloatArray, orientation_in_robot_wxyz: FloatArray
    ) -> GripperPose:
        """Build without validation from arrays the caller owns and will not mutate.

        For the 1 kHz loop only (values computed from pinocchio, already finite and unit).
        """
        obj = object.__new__(cls)
        object.__setattr__(obj, "position_in_robot_m", position_in_robot_m)
        object.__setattr__(obj, "orientation_in_robot_wxyz", orientation_in_robot_wxyz)
        return obj

    @classmethod
    def from_se3(cls, pose_in_robot: pin.SE3) -> GripperPose:
        """From a pinocchio ``SE3`` (robot frame ← gripper frame)."""
        x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(pose_in_robot).tolist()
        return cls(np.array([x, y, z]), np.array([qw, qx, qy, qz]))

    @classmethod
    def from_rotation(
        cls, position_in_robot_m: ArrayLike, rotation_in_robot: ArrayLike
    ) -> GripperPose:
        """From a position and a 3×3 rotation matrix (columns: gripper axes in the robot frame)."""
        rot = np.array(rotation_in_robot, dtype=np.float64)
        if rot.shape != (3, 3) or not np.isfinite(rot).all():
            raise ValueError(f"rotation_in_robot: expected a finite 3x3 matrix, got {rot.shape}")
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ValueError("rotation_in_robot: not a proper rotation matrix")
        quat = pin.Quaternion(rot)
        return cls(np.asarray(position_in_robot_m), np.array([quat.w, quat.x, quat.y, quat.z]))

    def to_se3(self) -> pin.SE3:
        """As a pinocchio ``SE3`` (robot frame ← gripper frame)."""
        w, x, y, z = (float(c) for c in self.orientation_in_robot_wxyz)
        rot = pin.Quaternion(w, x, y, z).toRotationMatrix()
        return pin.SE3(rot, np.array(self.position_in_robot_m))

    @property
    def rotation_in_robot(self) -> FloatArray:
        """The 3×3 rotation matrix (a fresh array)."""
        return np.asarray(self.to_se3().rotation, dtype=np.float64).copy()

    def distance_to_m(self, other: GripperPose) -> float:
        """Euclidean distance between the two positions (m)."""
        d = self.position_in_robot_m - other.position_in_robot_m
        return math.sqrt(float(d @ d))

    def angle_to_rad(self, other: GripperPose) -> float:
        """Rotation angle between the two orientations (rad, in [0, π]), double-cover safe."""
        dot = abs(float(self.orientation_in_robot_wxyz @ other.orientation_in_robot_wxyz))
        return 2.0 * math.acos(min(1.0, dot))


@dataclass(frozen=True, slots=True)
class DualArmTarget:
    """Desired poses of both grippers in the robot frame."""

    left: GripperPose
    right: GripperPose

    def __post_init__(self) -> None:
        for name in SIDES:
            if not isinstance(getattr(self, name), GripperPose):
                raise TypeError(f"DualArmTarget.{name} must be a GripperPose")

    def side(self, side: str) -> GripperPose:
        """The pose of ``side`` (``"left"`` or ``"right"``)."""
        return self.left if check_side(side) == "left" else self.right

    @classmethod
    def from_se3(cls, left_in_robot: pin.SE3, right_in_robot: pin.SE3) -> DualArmTarget:
        return cls(GripperPose.from_se3(left_in_robot), GripperPose.from_se3(right_in_robot))
