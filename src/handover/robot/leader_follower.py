"""Leader-follower coordination of the two arms carrying the box (paper III-E, Alg. 1, V-C).

At pickup the relative transform between the grippers is stored in the robot frame,
``ᴸT_R = (ᴿT_l)⁻¹ ᴿT_r`` (left gripper ← right gripper; Algorithm 1's
``^{R_p,l}T_{R_p,r} ← (^R T_{R_p,l})⁻¹ ^R T_{R_p,r}``). While carrying, only the leader gets a
target; the follower's target keeps the stored relative transform, so the box is neither
stretched nor twisted:

- leader ``left``:  ``ᴿT_r = ᴿT_l · ᴸT_R``
- leader ``right``: ``ᴿT_l = ᴿT_r · (ᴸT_R)⁻¹``
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from handover.robot.targets import DualArmTarget, FloatArray, GripperPose, Side, check_side

__all__ = [
    "GraspTransform",
    "build_grasp_transform",
    "compute_dual_arm_target",
    "compute_grasp_deviation",
    "follower_pose",
]


def _as_se3(pose: pin.SE3 | GripperPose, name: str) -> pin.SE3:
    if isinstance(pose, GripperPose):
        return pose.to_se3()
    if isinstance(pose, pin.SE3):
        if not (np.isfinite(pose.translation).all() and np.isfinite(pose.rotation).all()):
            raise ValueError(f"{name}: pose contains NaN or infinity")
        return pose
    raise TypeError(f"{name}: expected pinocchio.SE3 or GripperPose, got {type(pose).__name__}")


@dataclass(frozen=True, slots=True, eq=False)
class GraspTransform:
    """The right gripper's pose in the left gripper's frame, stored at pickup (m, rotation)."""

    rotation_left_right: FloatArray
    translation_left_right_m: FloatArray

    def __post_init__(self) -> None:
        rot = np.array(self.rotation_left_right, dtype=np.float64)
        pos = np.array(self.translation_left_right_m, dtype=np.float64)
        if rot.shape != (3, 3) or pos.shape != (3,):
            raise ValueError("GraspTransform needs a 3x3 rotation and a 3-vector")
        if not (np.isfinite(rot).all() and np.isfinite(pos).all()):
            raise ValueError("GraspTransform contains NaN or infinity")
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6):
            raise ValueError("GraspTransform rotation is not orthonormal")
        rot.flags.writeable = False
        pos.flags.writeable = False
        object.__setattr__(self, "rotation_left_right", rot)
        object.__setattr__(self, "translation_left_right_m", pos)

    @property
    def pose_right_in_left(self) -> pin.SE3:
        """``ᴸT_R`` as a fresh ``SE3``."""
        return pin.SE3(np.array(self.rotation_left_right), np.array(self.translation_left_right_m))

    @property
    def pose_left_in_right(self) -> pin.SE3:
        """``(ᴸT_R)⁻¹`` as a fresh ``SE3``."""
        return self.pose_right_in_left.inverse()

    @property
    def separation_m(self) -> float:
        """Distance between the two gripper origins (m)."""
        return float(np.linalg.norm(self.translation_left_right_m))


def build_grasp_transform(
    left_pose: pin.SE3 | GripperPose, right_pose: pin.SE3 | GripperPose
) -> GraspTransform:
    """``ᴸT_R = (ᴿT_l)⁻¹ ᴿT_r`` from both gripper poses in the robot frame at pickup."""
    rel = _as_se3(left_pose, "left_pose").actInv(_as_se3(right_pose, "right_pose"))
    return GraspTransform(np.asarray(rel.rotation), np.asarray(rel.translation))


def follower_pose(
    leader_pose: pin.SE3 | GripperPose, grasp: GraspTransform, leader: str
) -> pin.SE3:
    """The follower gripper's pose (robot frame) that keeps ``grasp`` with the leader at
    ``leader_pose``; ``leader`` is ``"left"`` or ``"right"`` (``ValueError`` otherwise)."""
    side: Side = check_side(leader)
    if not isinstance(grasp, GraspTransform):
        raise TypeError("grasp must be a GraspTransform (see build_grasp_transform)")
    pose = _as_se3(leader_pose, "leader_pose")
    return pose * (grasp.pose_right_in_left if side == "left" else grasp.pose_left_in_right)


def compute_dual_arm_target(
    leader_pose: pin.SE3 | GripperPose, grasp: GraspTransform, leader: str
) -> DualArmTarget:
    """Both arms' targets from the leader's target and the stored grasp transform."""
    side = check_side(leader)
    lead = _as_se3(leader_pose, "leader_pose")
    follow = follower_pose(lead, grasp, side)
    if side == "left":
        return DualArmTarget.from_se3(lead, follow)
    return DualArmTarget.from_se3(follow, lead)


def compute_grasp_deviation(
    left_pose: pin.SE3 | GripperPose, right_pose: pin.SE3 | GripperPose, grasp: GraspTransform
) -> tuple[float, float]:
    """How far the actual relative transform is from the stored one: (metres, radians).

    The deviation ``Δ = (ᴸT_R,stored)⁻¹ (ᴿT_l)⁻¹ ᴿT_r`` is expressed in the right gripper's
    frame; returns ``(‖Δ.translation‖, angle(Δ.rotation))``.
    """
    rel = _as_se3(left_pose, "left_pose").actInv(_as_se3(right_pose, "right_pose"))
    delta = grasp.pose_right_in_left.actInv(rel)
    angle = float(np.linalg.norm(pin.log3(delta.rotation)))
    return float(np.linalg.norm(delta.translation)), angle
