"""Calibration in use by the fusion (file format and ``handover/fusion/calibration``)."""

from __future__ import annotations

from typing import Annotated, Literal, Self

from pydantic import Field, model_validator

from handover.msgs.base import Message, NonNegInt, SensorId, TimeNs, array_field

__all__ = ["Calibration", "CalibrationUncertainty", "ResidualModel", "SensorCalibration"]


class CalibrationUncertainty(Message):
    """What a calibration promises about its own transform: 1-σ errors, isotropic per axis.

    The rotation error is about the camera's own origin, the translation error that of the
    origin. ``relative_to`` says what the error is against: the robot frame (a hand-eye fit, a
    simulated calibration drawn against the true mount), or the reference sensor (a
    sensor-to-sensor fit, composed: its error against the robot is the reference's plus this).
    """

    relative_to: Literal["robot", "reference"]
    """What the error is against: the robot frame, or the reference sensor."""
    rotation_sigma_rad: float = Field(ge=0.0, le=0.5, allow_inf_nan=False)
    """1-σ rotation error per axis, about the camera's own origin."""
    translation_sigma_m: float = Field(ge=0.0, le=1.0, allow_inf_nan=False)
    """1-σ translation error of the camera origin per axis."""


class ResidualModel(Message):
    """How a non-reference sensor's joints disagree with the reference's after calibration.

    Measured by ``handover calibrate sensors`` on the calibration session (both sensors'
    joints mapped through the fitted transform, in the reference camera frame): the residual
    of joint ``joints[k]`` is ``mean_in_reference_m[k]`` on average (the view-dependent
    disagreement of that joint), with per-axis scatter ``sigma_m`` around it, correlated
    between joints of one frame by ``joint_correlation`` (the body fit wanders as a whole)
    and in time with ``correlation_time_s``; ``bias_sigma_m`` is how far a joint's mean may
    move with another pose or person. The fusion's drift test compares new residuals with it.
    """

    joints: tuple[Annotated[int, Field(ge=0, le=31)], ...] = Field(min_length=3, max_length=32)
    """The K4ABT joints modelled."""
    mean_in_reference_m: array_field("float64", None, 3, bound=1.0, max_len=32)  # type: ignore[valid-type]
    """Mean residual of each joint (reference camera frame), one row per entry of ``joints``."""
    sigma_m: float = Field(gt=0.0, le=1.0, allow_inf_nan=False)
    """Per-axis scatter of a joint's residual around its mean."""
    joint_correlation: float = Field(ge=0.0, lt=1.0, allow_inf_nan=False)
    """Correlation of the scatter between the joints of one frame."""
    correlation_time_s: float = Field(gt=0.0, le=60.0, allow_inf_nan=False)
    """Correlation time of the scatter."""
    bias_sigma_m: float = Field(ge=0.0, le=1.0, allow_inf_nan=False)
    """How far a joint's mean may move with another pose or person."""
    n_frames: NonNegInt = 0
    """Frames it was measured on."""

    @model_validator(mode="after")
    def _one_mean_per_joint(self) -> Self:
        if len(set(self.joints)) != len(self.joints):
            raise ValueError(f"duplicate joints in the residual model: {list(self.joints)}")
        if len(self.mean_in_reference_m) != len(self.joints):
            raise ValueError(
                f"mean_in_reference_m has {len(self.mean_in_reference_m)} rows for "
                f"{len(self.joints)} joints"
            )
        return self


class SensorCalibration(Message):
    """``robot_T_camera`` of one sensor: maps a point in its camera frame to the robot frame."""

    sensor_id: SensorId
    """The sensor this entry maps."""
    position_in_robot_m: array_field("float64", 3, bound=20.0)  # type: ignore[valid-type]
    """Translation of ``robot_T_camera``: the camera origin in the robot frame."""
    orientation_in_robot_wxyz: array_field("float64", 4, unit_rows=True, unit_tol=1e-6)  # type: ignore[valid-type]
    """Rotation of ``robot_T_camera`` as a unit quaternion w, x, y, z."""
    time_offset_ns: int = Field(default=0, ge=-(10**10), le=10**10)
    """Add to this sensor's host timestamps to align them with the reference sensor."""
    method: Literal["horn", "nelder_mead", "composed", "scenario", "manual", "refined"] = "manual"
    """How it was obtained and how well it fits (``refined``: online refinement)."""
    rmse_xyz_m: array_field("float64", 3, lo=0.0, hi=10.0) | None = None  # type: ignore[valid-type]
    """Fit residual RMSE per axis x, y, z (None: not fitted)."""
    rmse_m: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    """Fit residual RMSE, Euclidean (None: not fitted)."""
    n_points: NonNegInt = 0
    """Point pairs the fit used."""
    uncertainty: CalibrationUncertainty | None = None
    """What the transform promises (None: the fusion's drift settings give a prior)."""
    residual: ResidualModel | None = None
    """Non-reference sensors: the disagreement with the reference it was left with (None: the
    fusion's drift settings give a prior)."""
    up_in_camera: array_field("float64", 3, unit_rows=True, unit_tol=1e-6) | None = None  # type: ignore[valid-type]
    """The accelerometer's up direction in this sensor's depth camera frame when it was
    calibrated (unit; None: no IMU reading): a sensor whose up has turned since has tilted."""


class Calibration(Message):
    """Every sensor's ``robot_T_camera`` and clock offset: the file ``handover calibrate``
    writes, and what the fusion uses."""

    schema_name = "handover.Calibration"

    calibration_id: str = Field(min_length=1, max_length=64)
    """Names this calibration (in logs and health)."""
    created_ns: TimeNs
    """When it was made (Unix time)."""
    reference_sensor: SensorId
    """The sensor the others were registered to (paper: S1, the top sensor)."""
    sensors: tuple[SensorCalibration, ...] = Field(min_length=1, max_length=16)
    """One entry per sensor."""
    note: str = Field(default="", max_length=500)
    """Free text: where and how it was made."""
    refined_from: str = Field(default="", max_length=64)
    """A refined calibration (online refinement): the ``calibration_id`` it refines."""

    @model_validator(mode="after")
    def _unique(self) -> Self:
        ids = [s.sensor_id for s in self.sensors]
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate sensor ids in calibration: {ids}")
        if self.reference_sensor not in ids:
            raise ValueError(f"reference_sensor {self.reference_sensor!r} not among {ids}")
        return self

    def for_sensor(self, sensor_id: str) -> SensorCalibration:
        for s in self.sensors:
            if s.sensor_id == sensor_id:
                return s
        valid = ", ".join(s.sensor_id for s in self.sensors)
        raise KeyError(f"no calibration for sensor {sensor_id!r}; calibrated sensors: {valid}")
