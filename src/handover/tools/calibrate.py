"""``handover calibrate ...``: sensor-to-sensor (Horn), hand-eye (Nelder-Mead), eq. 3's α.

The calibration file always holds ``robot_T_camera`` per sensor. Either order works:

* ``calibrate hand-eye POINTS.csv --sensor top -o calib.json`` then
  ``calibrate sensors LOG.mcap --into calib.json -o calib.json`` composes eq. 2;
* ``calibrate sensors`` alone writes the other sensors in the reference camera's frame (the
  reference at identity); ``calibrate hand-eye --into`` that file then moves them all into
  the robot frame.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from handover import codec
from handover.k4abt import HAND_JOINTS
from handover.keys import SENSOR_BODY, key
from handover.logs.mcap_io import iter_log
from handover.msgs import (
    BodyFrame,
    Calibration,
    CalibrationUncertainty,
    ResidualModel,
    SensorCalibration,
)
from handover.perception.calibration import (
    BodyTrack,
    CalibrationFit,
    build_calibration,
    build_joint_pairs,
    format_fit_report,
    read_hand_eye_csv,
    solve_hand_eye,
    solve_sensor_to_sensor,
)
from handover.perception.calibration.residual import (
    build_residual_model,
    build_sensor_fit_uncertainty,
)
from handover.perception.confidence import (
    ConfidenceParams,
    HandConfidenceState,
    collect_jerks,
    eq3_separation,
    suggest_alpha,
    update_hand_confidence,
)
from handover.perception.tilt import build_up_in_camera
from handover.spatial import Pose

__all__ = [
    "MAX_REJECTED_FRACTION",
    "CalibrationSuspect",
    "calibrate_alpha",
    "calibrate_hand_eye",
    "calibrate_sensors",
    "check_sensor_fit",
    "read_frames",
    "read_inputs",
    "read_recording_frames",
    "simulate_hand_eye_points",
    "write_calibration",
    "write_session_log",
]


def read_recording_frames(path: Path, sensor_id: str) -> list[BodyFrame]:
    """A recording file's frames as the sensor service would publish them, on the file's own
    device clock (host time = device time): the direct route, no zenoh, no recorder."""
    from handover.adapters.sources import k4abt_csv, k4abt_json
    from handover.adapters.sources.base import SourceContext
    from handover.adapters.sources.recording import RecordingPlayback
    from handover.perception.receiver import ReceiverParams

    ctx = SourceContext(sensor_id=sensor_id, receiver=ReceiverParams())
    if path.suffix.lower() == ".csv":
        settings_csv = k4abt_csv.Settings(file=path, device_origin_us=0)
        playback = k4abt_csv.open_source(settings_csv, ctx)
    else:
        settings_json = k4abt_json.Settings(file=path, device_origin_us=0)
        playback = k4abt_json.open_source(settings_json, ctx)
    rec = RecordingPlayback(playback.rec, playback.settings, ctx, clock_ns=lambda: 0)
    frames: list[BodyFrame] = []
    while (due := rec.next_due_ns()) is not None:
        frames += rec.poll(due)
    return frames


def read_inputs(
    inputs: Sequence[Path], sensor_ids: Sequence[str] | None = None
) -> dict[str, list[BodyFrame]]:
    """Body frames by sensor from one MCAP log, or from recordings (``.json`` / ``.csv``, one
    per sensor, named by ``sensor_ids`` in order: default top, bottom, s3, ...)."""
    if not inputs:
        raise ValueError("expected an MCAP log or recording files")
    for p in inputs:
        if not p.is_file():
            raise ValueError(f"no such file {p}")
    if len(inputs) == 1 and inputs[0].suffix.lower() == ".mcap":
        return read_frames(inputs[0])
    bad = [p for p in inputs if p.suffix.lower() not in (".json", ".csv")]
    if bad:
        raise ValueError(
            f"{bad[0]}: expected one .mcap log or recordings (.json offline_processor-style, "
            ".csv SDK joint exports)"
        )
    ids = list(sensor_ids) if sensor_ids else ["top", "bottom", *[f"s{i + 3}" for i in range(8)]]
    if len(ids) < len(inputs):
        raise ValueError(f"{len(inputs)} recordings but only {len(ids)} sensor ids: {ids}")
    if len(set(ids[: len(inputs)])) < len(inputs):
        raise ValueError(f"sensor ids must differ, got {ids[: len(inputs)]}")
    return {sid: read_recording_frames(p, sid) for sid, p in zip(ids, inputs, strict=False)}


def read_frames(log: Path) -> dict[str, list[BodyFrame]]:
    """Every decodable body frame in a log, by sensor id (in file order)."""
    out: dict[str, list[BodyFrame]] = {}
    for rec in iter_log(log, ["handover/sensors/*/body"]):
        try:
            f = codec.decode(BodyFrame, rec.data)
        except codec.DecodeError:
            continue
        out.setdefault(f.sensor_id, []).append(f)
    if not out:
        raise ValueError(f"{log}: no body frames on handover/sensors/*/body")
    return out


def _track(frames: Sequence[BodyFrame], use_host_time: bool) -> BodyTrack:
    rows = [
        (f.host_time_ns if use_host_time else f.sensor_time_ns, f)
        for f in frames
        if f.body is not None
    ]
    rows.sort(key=lambda r: r[0])
    times, pos, conf = [], [], []
    last = None
    for t, f in rows:
        if last is not None and t <= last:
            continue
        last = t
        assert f.body is not None
        times.append(t)
        pos.append(np.asarray(f.body.position_in_camera_m, dtype=np.float64))
        conf.append(np.asarray(f.body.confidence, dtype=np.uint8))
    if len(times) < 10:
        raise ValueError(f"only {len(times)} frames with a body: record a longer session")
    return BodyTrack(np.array(times, dtype=np.int64), np.array(pos), np.array(conf))


def _load(path: Path) -> Calibration:
    return Calibration.model_validate_json(path.read_text())


def _transform(c: SensorCalibration) -> Pose:
    """``robot_T_camera`` of a calibration file's entry (kept as scipy's matrix of it)."""
    return Pose.from_scipy(
        np.asarray(c.position_in_robot_m),
        Rotation.from_quat(np.asarray(c.orientation_in_robot_wxyz), scalar_first=True),
    )


class CalibrationSuspect(ValueError):
    """The fit ran but its result is doubtful (see :func:`check_sensor_fit`); ``--force``
    writes it anyway."""

    def __init__(self, warnings: list[str], calibration: Calibration, report: list[str]) -> None:
        super().__init__("; ".join(warnings))
        self.warnings = warnings
        self.calibration = calibration
        self.report = report


#: More than this share of joint pairs rejected as outliers makes a fit suspect.
MAX_REJECTED_FRACTION = 0.25


def format_residual_report(residual: ResidualModel, promise: CalibrationUncertainty) -> str:
    """The residual model and the fit's promise, as the report prints them."""
    means = np.linalg.norm(np.asarray(residual.mean_in_reference_m), axis=1) * 1e3
    return (
        f"  drift model ({len(residual.joints)} torso/head joints, {residual.n_frames} frames): "
        f"scatter {residual.sigma_m * 1e3:.1f} mm per axis, correlated "
        f"{residual.joint_correlation:.2f} between joints and over "
        f"{residual.correlation_time_s:.2f} s; per-joint mean disagreement "
        f"{means.min():.1f}-{means.max():.1f} mm, may move {residual.bias_sigma_m * 1e3:.1f} mm; "
        f"the fit promises {math.degrees(promise.rotation_sigma_rad):.2f}° / "
        f"{promise.translation_sigma_m * 1e3:.1f} mm (1 σ)"
    )


def check_sensor_fit(
    fit: CalibrationFit,
    ref: BodyTrack,
    other: BodyTrack,
    max_offset_ns: int | None,
    step_ns: int = 10_000_000,
) -> tuple[list[str], list[str]]:
    """Report lines with the RMSE over *all* pairs (what the paper's figure is: it rejects no
    outliers) beside the inliers', and the warnings: the clock offset at its search bound, or
    more than a quarter of the pairs rejected."""
    pairs = build_joint_pairs(ref, other, time_offset_ns=fit.time_offset_ns)
    res = pairs.points_in_a_m - fit.transform.apply(pairs.points_in_b_m)
    all_xyz = np.sqrt(np.mean(np.square(res), axis=0))
    all_rmse = float(np.sqrt(np.mean(np.sum(np.square(res), axis=1))))
    n_all = len(pairs)
    rejected = 1.0 - fit.n_points / n_all if n_all else 1.0
    lines = [
        f"  all {n_all} pairs: RMSE (x, y, z) = ({all_xyz[0]:.4f}, {all_xyz[1]:.4f}, "
        f"{all_xyz[2]:.4f}) m, Euclidean {all_rmse:.4f} m  <- compare with the paper's "
        "(0.0105, 0.0095, 0.0152) m, 0.0241 m: it rejects no outliers",
        f"  inliers only ({fit.n_points}, {rejected:.1%} rejected): Euclidean {fit.rmse_m:.4f} m "
        "(what the fusion's transform was fitted on)",
    ]
    warnings = []
    if max_offset_ns is not None and abs(fit.time_offset_ns) >= max_offset_ns - step_ns / 2:
        warnings.append(
            f"the clock offset {fit.time_offset_ns / 1e6:+.1f} ms sits at its search bound "
            f"(±{max_offset_ns / 1e6:g} ms): the true offset may lie beyond it (widen "
            "--max-offset-ms, or give both recordings one time base)"
        )
    if rejected > MAX_REJECTED_FRACTION:
        warnings.append(
            f"{rejected:.0%} of the joint pairs were rejected as outliers (more than "
            f"{MAX_REJECTED_FRACTION:.0%}): the sensors disagree beyond noise (wrong clock "
            "offset, a moving mount, or two different people)"
        )
    return lines, warnings


def calibrate_sensors(
    inputs: Path | Sequence[Path],
    reference: str,
    into: Path | None,
    max_offset_ms: float,
    *,
    sensor_ids: Sequence[str] | None = None,
    force: bool = False,
) -> tuple[Calibration, list[str]]:
    """Horn between each sensor and ``reference``, from one MCAP log or from recordings.

    Raises :class:`CalibrationSuspect` (with the calibration and the report) when a fit is
    doubtful, unless ``force``.
    """
    paths = [inputs] if isinstance(inputs, Path) else list(inputs)
    frames = read_inputs(paths, sensor_ids)
    label = paths[0].name if len(paths) == 1 else " + ".join(p.name for p in paths)
    if reference not in frames:
        raise ValueError(
            f"{label}: no frames from reference sensor {reference!r}; "
            f"sensors: {', '.join(sorted(frames))}"
        )
    others = [s for s in sorted(frames) if s != reference]
    if not others:
        raise ValueError(f"{label}: only sensor {reference!r} is there; need two")
    # Host clocks are what the fusion aligns on (device clocks for recordings read directly);
    # the fit estimates what is left between them.
    ref_track = _track(frames[reference], use_host_time=True)
    max_offset_ns = int(max_offset_ms * 1e6) if max_offset_ms > 0 else None
    fits: dict[str, tuple[CalibrationFit, int]] = {}
    upkeep: dict[str, tuple[ResidualModel, CalibrationUncertainty]] = {}
    report = []
    warnings: list[str] = []
    for sid in others:
        track = _track(frames[sid], use_host_time=True)
        fit = solve_sensor_to_sensor(ref_track, track, max_time_offset_ns=max_offset_ns)
        fits[sid] = (fit, fit.time_offset_ns)
        report.append(format_fit_report(fit, f"{reference} ← {sid} (Horn)"))
        lines, warns = check_sensor_fit(fit, ref_track, track, max_offset_ns)
        report += lines
        warnings += [f"{reference} ← {sid}: {w}" for w in warns]
        # what the drift test will hold this sensor to (ResidualModel, CalibrationUncertainty)
        try:
            residual = build_residual_model(ref_track, track, fit)
            promise = build_sensor_fit_uncertainty(ref_track, track, fit, residual)
        except ValueError as exc:
            # not a reason to doubt the fit: the drift test then runs on its priors
            report.append(f"  no drift model: {exc} (the drift test will use its priors)")
        else:
            upkeep[sid] = (residual, promise)
            report.append(format_residual_report(residual, promise))
    if into is not None:
        base = _load(into)
        robot_T_ref: CalibrationFit | Pose = _transform(base.for_sensor(reference))
        note = f"sensors from {label} composed into {into.name}"
    else:
        robot_T_ref = Pose.identity()
        note = (
            f"sensors from {label}; robot frame = {reference} camera frame until "
            "`calibrate hand-eye --into` this file"
        )
    cal = build_calibration(
        reference,
        robot_T_ref,
        fits,
        f"cal-{time.strftime('%Y%m%d-%H%M%S')}",
        time.time_ns(),
        note=note,
    )

    def with_model(entry: SensorCalibration) -> SensorCalibration:
        if entry.sensor_id not in upkeep:
            return entry
        residual, promise = upkeep[entry.sensor_id]
        return entry.model_copy(update={"residual": residual, "uncertainty": promise})

    cal = cal.model_copy(update={"sensors": tuple(with_model(e) for e in cal.sensors)})
    if into is not None:
        # keep what the base had for the reference (its hand-eye fit figures)
        ref_entry = _load(into).for_sensor(reference)
        cal = cal.model_copy(update={"sensors": (ref_entry, *cal.sensors[1:])})
    # each sensor's accelerometer up, for the fusion's tilt check
    ups = {}
    for sid in (reference, *others):
        up, n, spread = build_up_in_camera([f.accel_in_camera_mps2 for f in frames[sid]])
        if up is None:
            report.append(
                f"  {sid}: no accelerometer up recorded ({n} readings at rest): its tilt is "
                "not checked"
            )
            continue
        ups[sid] = up
        report.append(
            f"  {sid}: accelerometer up recorded from {n} readings at rest (spread {spread:.3f}°)"
        )
    cal = cal.model_copy(
        update={
            "sensors": tuple(
                e.model_copy(update={"up_in_camera": ups[e.sensor_id]}) if e.sensor_id in ups else e
                for e in cal.sensors
            )
        }
    )
    if warnings and not force:
        raise CalibrationSuspect(warnings, cal, report)
    report += [f"WARNING (forced): {w}" for w in warnings]
    return cal, report


def calibrate_hand_eye(
    points_csv: Path, sensor: str, into: Path | None
) -> tuple[Calibration, list[str]]:
    samples = read_hand_eye_csv(points_csv.read_text())
    fit = solve_hand_eye(samples.points_in_sensor_m, samples.points_in_robot_m)
    report = [format_fit_report(fit, f"robot ← {sensor} (hand-eye, Nelder-Mead)")]
    others: dict[str, tuple[CalibrationFit | Pose, int]] = {}
    if into is not None:
        base = _load(into)
        if base.reference_sensor != sensor:
            raise ValueError(f"{into} is referenced to {base.reference_sensor!r}, not {sensor!r}")
        ref_old = _transform(base.for_sensor(sensor))
        for c in base.sensors:
            if c.sensor_id != sensor:
                # base stores robot_T_other in its own robot frame: go through the reference
                others[c.sensor_id] = (ref_old.inverse().compose(_transform(c)), c.time_offset_ns)
    cal = build_calibration(
        sensor,
        fit,
        others,
        f"cal-{time.strftime('%Y%m%d-%H%M%S')}",
        time.time_ns(),
        note=f"hand-eye from {points_csv.name}",
    )
    return cal, report


def calibrate_alpha(
    inputs: Path | Sequence[Path],
    quantile: float,
    threshold: float,
    params: ConfidenceParams | None = None,
    *,
    sensor_ids: Sequence[str] | None = None,
) -> tuple[float, list[str]]:
    """α from clean tracking, from an MCAP log or recordings: the hands' jerk where the SDK
    says MEDIUM (or better) in the frame and its three predecessors, so occluded or predicted
    frames do not inflate it. Then, where the data carry LOW marks, how well eq. 3 with that α
    separates the SDK's LOW hands from its MEDIUM ones (precision, recall, ROC AUC)."""
    params = params or ConfidenceParams()
    paths = [inputs] if isinstance(inputs, Path) else list(inputs)
    frames = read_inputs(paths, sensor_ids)
    lines = []
    all_j = []
    series: list[tuple[str, str, np.ndarray, np.ndarray, np.ndarray]] = []
    for sid, fs in sorted(frames.items()):
        t = np.array([f.host_time_ns / 1e9 for f in fs])
        for side in ("left", "right"):
            j = int(HAND_JOINTS[side][0])
            p_all = np.array(
                [
                    np.asarray(f.body.position_in_camera_m[j], dtype=np.float64)
                    if f.body is not None
                    else np.full(3, np.nan)
                    for f in fs
                ]
            )
            level = np.array([int(f.body.confidence[j]) if f.body is not None else 0 for f in fs])
            clean = np.where((level >= 2)[:, None], p_all, np.nan)
            jerks = collect_jerks(t, clean, params)
            all_j.append(jerks)
            series.append((sid, side, t, p_all, level))
            if jerks.size:
                lines.append(
                    f"  {sid:8} {side:5} n={jerks.size:5d}  jerk p50 {np.median(jerks):7.0f}  "
                    f"p99 {np.quantile(jerks, 0.99):7.0f} m/s³"
                )
    jj = np.concatenate(all_j) if all_j else np.zeros(0)
    alpha = suggest_alpha(jj, quantile, threshold)
    lines.append(
        f"α = p{quantile * 100:g}(jerk) / (1 − {threshold}) = {alpha:.0f} m/s³: a clean frame "
        f"keeps w > {threshold} with probability {quantile}"
    )
    # eq. 3 with this α over every tracked frame, against the SDK's own LOW marks
    weights, lows = [], []
    probe = params.model_copy(update={"alpha_m_s3": alpha})
    for _sid, _side, t, p_all, level in series:
        state = HandConfidenceState()
        for ti, pi, li in zip(t, p_all, level, strict=True):
            if np.isnan(pi).any():
                state.reset()
                continue
            c = update_hand_confidence(state, float(ti), pi, probe)
            if len(state.samples) == 4 or c.occluded:
                weights.append(c.weight)
                lows.append(li == 1)
    if weights and any(lows) and not all(lows):
        sep = eq3_separation(np.array(weights), np.array(lows), threshold)
        lines.append(
            f"eq. 3 (α {alpha:.0f}) against the SDK's LOW, {sep.n_low} LOW and {sep.n_medium} "
            f"MEDIUM hand frames: precision {sep.precision:.2f}, recall {sep.recall:.2f}, "
            f"ROC AUC {sep.auc:.2f}; it still trusts {sep.low_trusted:.0%} of LOW frames "
            f"(and {sep.medium_trusted:.0%} of MEDIUM ones)"
        )
    else:
        lines.append("eq. 3 against the SDK's LOW: no LOW marks in these data (not measured)")
    return alpha, lines


def write_calibration(cal: Calibration, out: Path) -> None:
    out.write_text(cal.model_dump_json(indent=2))


def write_session_log(frames: dict[str, list[BodyFrame]], out: Path) -> int:
    """Body frames (e.g. a simulated session) into an MCAP log, in time order."""
    from handover.logs.mcap_io import LogWriter

    rows = sorted((f.host_time_ns, sid, f) for sid, fs in frames.items() for f in fs)
    with LogWriter(out, metadata={"content": "tracking session"}) as w:
        for t, sid, f in rows:
            w.write(key(SENSOR_BODY, sensor_id=sid), codec.encode(f), t, t)
    return len(rows)


def simulate_hand_eye_points(scenario: str, sensor: str, n: int, seed: int, noise_m: float) -> str:
    """CSV of ``n`` gripper positions seen by ``sensor`` (camera frame, with noise) and from
    forward kinematics (robot frame): the paper's 20-point hand-eye session, simulated."""
    from handover.sim.scenario import load_scenario
    from handover.sim.sensor_model import camera_rotation_in_base

    sc = load_scenario(scenario)
    spec = next((s for s in sc.sensors if s.sensor_id == sensor), None)
    if spec is None:
        raise ValueError(
            f"scenario {sc.name!r} has no sensor {sensor!r}; it has {', '.join(sc.sensor_ids)}"
        )
    rng = np.random.default_rng(seed)
    R = camera_rotation_in_base(spec.pitch_deg, spec.yaw_deg)
    t = np.array(spec.position_in_robot_m)
    lines = ["sensor_x,sensor_y,sensor_z,robot_x,robot_y,robot_z"]
    for _ in range(n):
        p_robot = rng.uniform([0.45, -0.45, -0.1], [0.8, 0.45, 0.6])
        p_cam = R.T @ (p_robot - t) + rng.normal(0.0, noise_m, 3)
        lines.append(",".join(f"{v:.5f}" for v in (*p_cam, *p_robot)))
    return "\n".join(lines) + "\n"
