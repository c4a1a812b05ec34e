"""The simulated scene, from a TOML scenario file. Every parameter lives in the file.

A scenario states everything it assumes, and a typo or a missing value is an error naming the
field. ``Range`` values are ``[low, high]`` and drawn uniformly per repetition (seeded);
scalars are fixed. The packaged ``default.toml`` documents where each value comes from (sensor
specification, anthropometry, physics, real recordings).

Sensor model files. ``sensor_model = "NAME"`` (a packaged model in ``scenarios/sensors/``, e.g.
``fitted``, the model ``handover sim fit-sensor`` fitted to real recordings, or ``prior``, the
spec-sheet model used before, or a path relative to the scenario file) supplies each sensor's
``[noise]`` and ``[tracker]`` tables; what a sensor states itself wins, key by key. The noise
and tracker fields added with the fitted model (``white_dof``, ``bias_sigma_m``,
``view_bias_m``, ``[noise.hands]``, ``spurious_low_*``) default to "off", so scenario files
written before them mean what they meant.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from handover.config import ConfigError, format_validation_error

__all__ = [
    "BoxSpec",
    "ExperimentSpec",
    "ImuSpec",
    "JointNoiseSpec",
    "JudgeSpec",
    "LadderPart",
    "MoveSpec",
    "NoiseSpec",
    "Range",
    "ReceiverSpec",
    "RobotSpec",
    "Scenario",
    "SensorMoveSpec",
    "SensorSpec",
    "TimingSpec",
    "TrackerSpec",
    "load_scenario",
    "load_sensor_model",
    "packaged_scenarios",
    "packaged_sensor_models",
    "scenario_digest",
    "with_sensor_model",
]

Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Real = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[Real, Real, Real]


class _Spec(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Range(_Spec):
    lo: Real
    hi: Real

    @model_validator(mode="before")
    @classmethod
    def _from_pair(cls, v: object) -> object:
        if isinstance(v, list | tuple):
            if len(v) != 2:
                raise ValueError(f"a range is [low, high], got {v!r}")
            return {"lo": v[0], "hi": v[1]}
        if isinstance(v, int | float):
            return {"lo": v, "hi": v}
        return v

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.hi < self.lo:
            raise ValueError(f"range low {self.lo} is above high {self.hi}")
        return self


class TimingSpec(_Spec):
    #: Arm controller and dynamics integration rate (Baxter's torque loop runs at 1 kHz).
    control_rate_hz: Pos
    planner_rate_hz: Pos
    #: Pick-up (grippers close, grasp transform stored) before the approach starts.
    pickup_s: NonNeg


class BoxSpec(_Spec):
    #: l_h (between the grippers), depth (towards the receiver), l_v (height).
    size_m: tuple[Pos, Pos, Pos]
    mass_kg: Pos


class RobotSpec(_Spec):
    #: Height of Baxter's base frame above the floor on its mobile platform.
    base_height_m: Pos
    #: Gripper approach axis tilted forward from straight down (deg), fixed by the grasp.
    grasp_pitch_deg: Real
    #: Box centre in the robot frame while carried (before and after the handover).
    carry_box_center_m: Vec3
    #: Distance from the robot origin to the receiver (feet centre) when the approach starts.
    start_distance_m: Range
    base_speed_m_s: Pos
    base_accel_m_s2: Pos
    #: Capsule radius (m) of each arm link for occlusion, shoulder to gripper: the segments
    #: between the frames listed in ``handover.sim.world.ARM_LINK_FRAMES`` (8 per arm).
    link_radii_m: tuple[Pos, Pos, Pos, Pos, Pos, Pos, Pos, Pos]


class LadderPart(_Spec):
    """An oriented box in the receiver's feet frame (x towards the robot, y left, z up)."""

    center_m: Vec3
    half_extent_m: tuple[Pos, Pos, Pos]


class ReceiverSpec(_Spec):
    height_m: Range
    step_height_m: Range
    #: Hands' centre: forward reach from the shoulders' plane, spacing (height: per experiment).
    hands_reach_m: Range
    hands_spacing_m: Range
    hands_lateral_offset_m: Range
    #: Left-right tilt of the hands' line (rad): the box follows d_xy.
    hands_yaw_rad: Range
    #: Postural sway (whole body) amplitude and frequency; hand tremor amplitude and frequency.
    sway_amplitude_m: Range
    sway_frequency_hz: Range
    tremor_amplitude_m: NonNeg
    tremor_frequency_hz: Range
    #: Slow wander of the held hands: per axis, a sum of three sinusoids (smooth like real
    #: movement, bounded jerk) with this total std and frequencies drawn from the range.
    hand_wander_amplitude_m: NonNeg
    hand_wander_frequency_hz: Range
    #: Time the receiver takes to raise the hands into place at the start.
    raise_s: Pos
    ladder: tuple[LadderPart, ...]
    #: Radii of body capsules used for self-occlusion: torso, upper arm, forearm, thigh, shank,
    #: head; and the hand (sampled for partial visibility).
    torso_radius_m: Pos
    upper_arm_radius_m: Pos
    forearm_radius_m: Pos
    thigh_radius_m: Pos
    shank_radius_m: Pos
    head_radius_m: Pos
    hand_radius_m: Pos


class MoveSpec(_Spec):
    """The mid-way change of handover location (experiments 3 and 4)."""

    after_s: Range
    duration_s: Range
    #: Magnitudes; x and z take a random sign, y is signed already.
    dx_m: Range
    dy_m: Range
    dz_m: Range


class ExperimentSpec(_Spec):
    palm: Literal["up", "down"]
    move: bool
    #: Height of the hands' centre above the floor for this preference.
    hands_height_m: Range


class JointNoiseSpec(_Spec):
    """How one class of joints is measured when seen (positions in the camera frame, m)."""

    #: Scale of the per-frame jitter (per axis); Student-t with ``white_dof`` degrees of
    #: freedom (heavy tails: the tracker's occasional snaps), Gaussian when infinite.
    white_sigma_m: NonNeg
    white_dof: Annotated[float, Field(gt=2.0)] = float("inf")
    #: Slow wander of the body-model fit, per joint and axis: a Gauss-Markov process of this
    #: standard deviation and time constant. ``correlation_order`` 1 is an Ornstein-Uhlenbeck
    #: process (its per-frame increments are white: it adds jerk); 3 passes white noise
    #: through three first-order lags of ``correlation_time_s / 3`` each (smooth: it wanders
    #: without adding jerk, as real recordings show).
    correlated_sigma_m: NonNeg
    correlation_time_s: Pos
    correlation_order: Literal[1, 3] = 1
    #: Share of that wander's variance common to every joint of the class in a frame (the
    #: body fit moves as a whole): 0 draws it per joint. The body's joints share one
    #: component, each hand's joints another.
    joint_correlation: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.0
    #: A constant offset per joint and axis, drawn per sensor and repetition (σ per axis):
    #: where this tracker puts this joint on this person.
    bias_sigma_m: NonNeg = 0.0
    #: Offset along the viewing ray, towards the camera (m): the depth camera sees the
    #: surface of the hand nearer to it, so each view pulls the joint its own way.
    view_bias_m: Real = 0.0


class NoiseSpec(JointNoiseSpec):
    """The sensor's noise for every joint; ``hands`` overrides it for the hand joints."""

    #: Systematic error bound: constant part + fraction of distance (spec: 11 mm + 0.1 %).
    systematic_const_m: NonNeg
    systematic_fraction: NonNeg
    #: WRIST, HAND, HANDTIP, THUMB of both sides; None: as the other joints.
    hands: JointNoiseSpec | None = None


class TrackerSpec(_Spec):
    """How the body tracker behaves as a joint's line of sight closes (see sensor_model)."""

    #: Visible fraction at or above which a joint is measured normally.
    full_visibility: Annotated[float, Field(gt=0.0, le=1.0)]
    #: At or below this the joint is hidden: its last output is repeated.
    hidden_visibility: Annotated[float, Field(ge=0.0, lt=1.0)]
    #: Per-frame probability, at zero visibility, that a partially seen joint's depth snaps to
    #: the occluder in front of it (mixed pixels); scales with the hidden fraction.
    flicker_probability: Annotated[float, Field(ge=0.0, le=1.0)]
    #: Largest depth snap (m).
    flicker_max_m: NonNeg
    #: How fast a partially seen joint's estimate follows the truth: fraction per frame at full
    #: visibility; it scales with the visible fraction (the tracker leans on its body prior).
    follow_gain: Annotated[float, Field(gt=0.0, le=1.0)]
    #: Random drift of predicted (partially or fully hidden) joints, m/√s.
    drift_sigma_m: NonNeg
    #: The body is lost when fewer than this fraction of torso joints is visible...
    body_min_visible_fraction: Annotated[float, Field(gt=0.0, le=1.0)]
    #: ...for this long, and found again after this long above it.
    body_lost_after_s: NonNeg
    body_found_after_s: NonNeg
    #: Sample points on a sphere around hand joints for the visible fraction.
    hand_samples: Annotated[int, Field(ge=1, le=64)]
    #: Share of a seen hand's frames that the SDK marks LOW anyway (its own doubt, not an
    #: occluder), in spells of ``spurious_low_mean_s`` on average; the position is measured
    #: as usual meanwhile (what real recordings show).
    spurious_low_fraction: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.0
    spurious_low_mean_s: Pos = 0.25


class SensorMoveSpec(_Spec):
    """The sensor knocked on its mount during a run: from ``at_s`` (simulated time since the
    run began) its camera sits displaced by ``translation_m`` (robot frame) and turned by the
    rotation vector ``rotation_deg`` (robot frame axes, about the camera's origin). Moves add
    up in order. With ``random_direction`` only the two magnitudes are kept and each
    repetition draws its own directions (from its seed). The calibration does not move."""

    at_s: NonNeg
    translation_m: Vec3 = (0.0, 0.0, 0.0)
    rotation_deg: Vec3 = (0.0, 0.0, 0.0)
    random_direction: bool = False


class ImuSpec(_Spec):
    """The sensor's accelerometer (Azure Kinect DK: an LSM6DSMUS, read at 1.6 kHz)."""

    #: Noise density (µg/√Hz; the LSM6DSM data sheet, high-performance mode: 90).
    accel_noise_density_ug: NonNeg = 90.0
    #: Output data rate (Hz): the samples averaged into one frame's reading.
    rate_hz: Pos = 1600.0
    #: Full scale (g): readings saturate there (the LSM6DSM's widest range, ±16 g).
    full_scale_g: Pos = 16.0


class SensorSpec(_Spec):
    sensor_id: str = Field(pattern=r"^[a-z][a-z0-9_]{0,31}$")
    #: Mount on the robot (robot frame) and aim: pitch > 0 looks up, yaw > 0 looks left.
    position_in_robot_m: Vec3
    pitch_deg: Real
    yaw_deg: Real
    fov_horizontal_deg: Annotated[float, Field(gt=0.0, lt=180.0)]
    fov_vertical_deg: Annotated[float, Field(gt=0.0, lt=180.0)]
    range_m: tuple[Pos, Pos]
    rate_hz: Pos
    latency_s: NonNeg
    latency_jitter_s: NonNeg
    drop_probability: Annotated[float, Field(ge=0.0, lt=1.0)]
    #: Offset of the sensor host's clock (uniform per repetition); the fusion aligns on host time.
    clock_offset_s: Range
    #: Rate error of the sensor host's clock (ppm, uniform per repetition): its host time runs
    #: ``t (1 + ppm·1e-6) + offset``, so the offset the calibration found drifts away.
    clock_drift_ppm: Range = Field(default_factory=lambda: Range(lo=0.0, hi=0.0))
    noise: NoiseSpec
    tracker: TrackerSpec
    #: Knocks on the mount during a run (none: the sensor stays where it was calibrated).
    moves: tuple[SensorMoveSpec, ...] = ()
    #: The accelerometer (None: a sensor without one; frames then carry no reading).
    imu: ImuSpec | None = Field(default_factory=ImuSpec)


class CalibrationErrorSpec(_Spec):
    """Error of the calibration the fusion is given, drawn per repetition and sensor."""

    translation_sigma_m: NonNeg
    rotation_sigma_deg: NonNeg


class JudgeSpec(_Spec):
    tolerance_m: Pos
    time_limit_s: Pos


class Scenario(_Spec):
    name: str
    description: str
    #: The sensor model file that supplied the sensors' noise and tracker tables (module
    #: docstring); recorded for provenance.
    sensor_model: str | None = None
    timing: TimingSpec
    box: BoxSpec
    robot: RobotSpec
    receiver: ReceiverSpec
    move: MoveSpec
    experiments: dict[str, ExperimentSpec]
    sensors: tuple[SensorSpec, ...] = Field(min_length=1)
    calibration_error: CalibrationErrorSpec
    judge: JudgeSpec

    @model_validator(mode="after")
    def _check(self) -> Self:
        ids = [s.sensor_id for s in self.sensors]
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate sensor ids {ids}")
        for k in self.experiments:
            if k not in {"1", "2", "3", "4"}:
                raise ValueError(f"experiments are keyed '1'..'4', got {k!r}")
        # The receiver reaches for the box it is shown: hands wider apart than the box would
        # hold nothing between them (a second box in a scenario must bring its own spacing).
        width = self.box.size_m[0]
        if self.receiver.hands_spacing_m.hi >= width:
            raise ValueError(
                f"receiver.hands_spacing_m up to {self.receiver.hands_spacing_m.hi:g} m is not "
                f"inside the box's width {width:g} m (box.size_m[0]): give the receiver a "
                "spacing narrower than the box"
            )
        return self

    def experiment(self, n: int) -> ExperimentSpec:
        try:
            return self.experiments[str(n)]
        except KeyError:
            raise ValueError(
                f"experiment {n} is not in scenario {self.name!r}; it defines "
                f"{', '.join(sorted(self.experiments))}"
            ) from None

    @property
    def sensor_ids(self) -> tuple[str, ...]:
        return tuple(s.sensor_id for s in self.sensors)


def scenario_digest(sc: Scenario) -> str:
    """16 hex digits of the scenario's content: two simulated services compare it to know
    they play in the same scene (a name can hide an edited file)."""
    import hashlib

    return hashlib.sha256(sc.model_dump_json().encode()).hexdigest()[:16]


def packaged_scenarios() -> list[str]:
    root = resources.files("handover.scenarios")
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def packaged_sensor_models() -> list[str]:
    root = resources.files("handover.scenarios").joinpath("sensors")
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def load_sensor_model(name: str, relative_to: Path | None = None) -> dict[str, Any]:
    """The ``noise`` and ``tracker`` tables of a sensor model file (packaged or a path)."""
    path = Path(name)
    if relative_to is not None and not path.is_absolute():
        path = relative_to / path
    if name in packaged_sensor_models() and not path.is_file():
        text = resources.files("handover.scenarios").joinpath("sensors", f"{name}.toml").read_text()
        label = f"packaged sensor model {name!r}"
    elif path.is_file():
        text = path.read_text()
        label = str(path)
    else:
        raise ConfigError(
            f"sensor_model {name!r}: no such file; packaged sensor models: "
            f"{', '.join(packaged_sensor_models())}"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{label}: not valid TOML: {exc}") from None
    tables: dict[str, Any] = {k: data[k] for k in ("noise", "tracker") if k in data}
    if not tables:
        raise ConfigError(f"{label}: expected [noise] and/or [tracker] tables")
    return tables


def with_sensor_model(sc: Scenario, name: str) -> Scenario:
    """``sc`` with every sensor's noise and tracker replaced by those of a sensor model file."""
    tables = load_sensor_model(name)
    sensors = []
    for s in sc.sensors:
        update: dict[str, Any] = {}
        if "noise" in tables:
            update["noise"] = NoiseSpec.model_validate(tables["noise"])
        if "tracker" in tables:
            update["tracker"] = TrackerSpec.model_validate(tables["tracker"])
        sensors.append(s.model_copy(update=update))
    return sc.model_copy(update={"sensors": tuple(sensors), "sensor_model": name})


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def apply_sensor_model(data: dict[str, Any], relative_to: Path | None) -> dict[str, Any]:
    """Scenario data with its ``sensor_model`` file's tables under each sensor's own."""
    name = data.get("sensor_model")
    if not isinstance(name, str):
        return data
    model = load_sensor_model(name, relative_to)
    sensors = data.get("sensors")
    if isinstance(sensors, list):
        data = dict(data)
        data["sensors"] = [_merged(model, s) if isinstance(s, dict) else s for s in sensors]
    return data


def load_scenario(
    source: str | Path = "default", overrides: dict[str, Any] | None = None
) -> Scenario:
    """A scenario from a TOML file, or a packaged one by name (``overrides``: nested tables
    merged over the file's, before its sensor model is applied)."""
    src = str(source)
    base_dir: Path | None = None
    if src in packaged_scenarios() and not Path(src).exists():
        text = resources.files("handover.scenarios").joinpath(f"{src}.toml").read_text()
        label = f"packaged scenario {src!r}"
    else:
        path = Path(src)
        if not path.is_file():
            raise ConfigError(
                f"{src!r}: no such scenario file; packaged scenarios: "
                f"{', '.join(packaged_scenarios())}"
            )
        text = path.read_text()
        label = str(path)
        base_dir = path.parent
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{label}: not valid TOML: {exc}") from None
    if overrides:
        data = _merged(data, overrides)
    data = apply_sensor_model(data, base_dir)
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, label)) from None
