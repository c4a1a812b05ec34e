"""The calibration a simulated fusion is given: the true mounts plus a drawn calibration error.

The error's size is what our own calibration procedure achieves on simulated sessions
(``[calibration_error]`` in the scenario); each sensor with an accelerometer records its up
direction as mounted. Each non-reference sensor also carries the
:class:`~handover.msgs.ResidualModel` that its disagreement with the reference follows under
the scenario's sensor model (:func:`build_sim_residual_model`), as ``handover calibrate
sensors`` measures one on a real session: the fusion's drift test then tests against the noise
of the sensors it is actually given, whichever model the scenario uses.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from handover.k4abt import RIGID_TORSO_JOINTS
from handover.msgs import Calibration, CalibrationUncertainty, ResidualModel, SensorCalibration
from handover.sim.scenario import Scenario, SensorSpec
from handover.sim.sensor_model import camera_rotation_in_base

__all__ = [
    "BIAS_SIGMA_FLOOR_M",
    "SCATTER_SIGMA_FLOOR_M",
    "build_sim_calibration",
    "build_sim_residual_model",
]

#: The floor ``handover calibrate sensors`` puts under a measured bias allowance (one session
#: shows one person); the same here, so a simulated cell is not tighter than a calibrated one.
BIAS_SIGMA_FLOOR_M = 0.003
#: Below this the scatter is not the sensors' but the drift test's own: the reference is
#: interpolated onto the other sensor's stamp, and over a 33 ms frame gap a torso
#: accelerating at 2 m/s² leaves a·Δt²/8 ≈ 0.3 mm; a noiseless simulated sensor gets this.
SCATTER_SIGMA_FLOOR_M = 0.001


def _scatter_variance_m2(s: SensorSpec) -> float:
    """Per-axis variance of one sensor's torso joint about its constant offset: the slow
    wander plus the white jitter (Student-t: ``ν / (ν − 2)`` times its scale squared)."""
    n = s.noise
    dof = n.white_dof
    t_factor = dof / (dof - 2.0) if np.isfinite(dof) else 1.0
    return float(n.correlated_sigma_m**2 + t_factor * n.white_sigma_m**2)


def _offset_variance_m2(s: SensorSpec) -> float:
    """Per-axis variance of one sensor's constant torso-joint offset, which the test cannot
    subtract (its mean is not measured here): the drawn per-joint bias, the spec's constant
    systematic error (a random direction, magnitude uniform up to the bound: ``c² / 9`` per
    axis) and its distance part at the far end of the range (along the ray: ``(f·d)² / 3``)."""
    n = s.noise
    far_m = float(s.range_m[1])
    return float(
        n.bias_sigma_m**2
        + n.systematic_const_m**2 / 9.0
        + (n.systematic_fraction * far_m) ** 2 / 3.0
    )


def build_sim_residual_model(reference: SensorSpec, other: SensorSpec) -> ResidualModel:
    """How ``other``'s torso joints disagree with ``reference``'s under the scenario's sensor
    model (both sensors' terms add: they are independent).

    * ``sigma_m``: the two sensors' scatter (wander and jitter), at least
      :data:`SCATTER_SIGMA_FLOOR_M`;
    * ``joint_correlation``: the share of the scatter's variance common to the joints of a
      frame, the wander's common part (``noise.joint_correlation`` of its variance; the
      jitter is per joint);
    * ``correlation_time_s``: the wander's;
    * ``mean_in_reference_m`` zero and ``bias_sigma_m`` the spread of the constant offsets
      (unmeasured, so not subtracted), at least :data:`BIAS_SIGMA_FLOOR_M`.
    """
    scatter = math.sqrt(_scatter_variance_m2(reference) + _scatter_variance_m2(other))
    common = sum(
        x.noise.joint_correlation * x.noise.correlated_sigma_m**2 for x in (reference, other)
    )
    bias = math.sqrt(_offset_variance_m2(reference) + _offset_variance_m2(other))
    joints = RIGID_TORSO_JOINTS
    return ResidualModel(
        joints=joints,
        mean_in_reference_m=np.zeros((len(joints), 3)),
        sigma_m=max(scatter, SCATTER_SIGMA_FLOOR_M),
        joint_correlation=common / scatter**2 if scatter > 0.0 else 0.0,
        correlation_time_s=0.5
        * (reference.noise.correlation_time_s + other.noise.correlation_time_s),
        bias_sigma_m=max(bias, BIAS_SIGMA_FLOOR_M),
        n_frames=0,
    )


def build_sim_calibration(sc: Scenario, rng: np.random.Generator) -> Calibration:
    """The calibration the fusion is given: the true mounts plus a drawn calibration error."""
    ce = sc.calibration_error
    # what the drawn error promises: σ per axis, against the true mount (the robot frame)
    promise = CalibrationUncertainty(
        relative_to="robot",
        rotation_sigma_rad=float(np.radians(ce.rotation_sigma_deg)),
        translation_sigma_m=ce.translation_sigma_m,
    )
    sensors = []
    for s in sc.sensors:
        R = camera_rotation_in_base(s.pitch_deg, s.yaw_deg)
        dR = Rotation.from_rotvec(rng.normal(0.0, np.radians(ce.rotation_sigma_deg), 3))
        Rc = dR.as_matrix() @ R
        t = np.array(s.position_in_robot_m) + rng.normal(0.0, ce.translation_sigma_m, 3)
        x, y, z, w = Rotation.from_matrix(Rc).as_quat()
        sensors.append(
            SensorCalibration(
                sensor_id=s.sensor_id,
                position_in_robot_m=t,
                orientation_in_robot_wxyz=np.array([w, x, y, z]),
                method="scenario",
                uncertainty=promise,
                residual=None if s is sc.sensors[0] else build_sim_residual_model(sc.sensors[0], s),
                # what the accelerometer read while calibrating: the true mount's up (a
                # session's average leaves micro-g; the base stands level)
                up_in_camera=None if s.imu is None else R.T @ np.array([0.0, 0.0, 1.0]),
            )
        )
    return Calibration(
        calibration_id="sim",
        created_ns=0,
        reference_sensor=sc.sensors[0].sensor_id,
        sensors=tuple(sensors),
        note="true mounts with drawn calibration error",
    )
