"""`handover sim` + `handover calibrate` end to end: the README's calibration walk-through on a
short simulated session recovers the scenario's true sensor mounts."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handover.cli import main
from handover.msgs import Calibration
from handover.sim.scenario import load_scenario
from handover.sim.sensor_model import camera_rotation_in_base


def _truth(sensor_id: str) -> tuple[np.ndarray, Rotation]:
    spec = next(s for s in load_scenario("default").sensors if s.sensor_id == sensor_id)
    return (
        np.asarray(spec.position_in_robot_m),
        Rotation.from_matrix(camera_rotation_in_base(spec.pitch_deg, spec.yaw_deg)),
    )


def _errors(cal: Calibration, sensor_id: str) -> tuple[float, float]:
    c = cal.for_sensor(sensor_id)
    p_true, r_true = _truth(sensor_id)
    w, x, y, z = np.asarray(c.orientation_in_robot_wxyz)
    r = Rotation.from_quat([x, y, z, w])
    pos_err = float(np.linalg.norm(np.asarray(c.position_in_robot_m) - p_true))
    ang_err = float(np.degrees((r_true.inv() * r).magnitude()))
    return pos_err, ang_err


def test_hand_eye_then_sensors_recovers_both_mounts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    session = tmp_path / "session.mcap"
    points = tmp_path / "points.csv"
    cal_file = tmp_path / "calibration.json"
    assert main(["sim", "session", "-o", str(session), "--seconds", "30", "--seed", "4"]) == 0
    assert main(["sim", "hand-eye-points", "-o", str(points), "--seed", "4"]) == 0
    assert len(points.read_text().splitlines()) == 21  # header + the paper's 20 points

    assert main(["calibrate", "hand-eye", str(points), "--sensor", "top", "-o", str(cal_file)]) == 0
    top_only = Calibration.model_validate_json(cal_file.read_text())
    pos, ang = _errors(top_only, "top")
    assert pos < 0.01 and ang < 1.0, (pos, ang)  # 5 mm point noise over 20 points

    rc = main(["calibrate", "sensors", str(session), "--into", str(cal_file), "-o", str(cal_file)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "Horn" in out and "rmse" in out.lower()
    cal = Calibration.model_validate_json(cal_file.read_text())
    assert {s.sensor_id for s in cal.sensors} == {"top", "bottom"}
    assert cal.reference_sensor == "top"
    assert _errors(cal, "top") == pytest.approx((pos, ang))  # the hand-eye entry is kept
    pos_b, ang_b = _errors(cal, "bottom")
    # The bottom mount goes through both fits; Kinect joint noise is ~1-2 cm per frame, averaged
    # over thousands of frames, so a few centimetres / degrees bound it loosely but not vacuously
    # (the two sensors are ~1.4 m and ~70° apart).
    assert pos_b < 0.04 and ang_b < 3.0, (pos_b, ang_b)
    assert cal.for_sensor("bottom").method == "composed"
    # what the drift test will hold the bottom sensor to, measured on the session: the fitted
    # sensor model's torso wander is 4.7 mm per sensor and axis with τ 0.5 s (√2 · 4.7 = 6.6
    # mm between two sensors)
    residual, promise = cal.for_sensor("bottom").residual, cal.for_sensor("bottom").uncertainty
    assert residual is not None and promise is not None and promise.relative_to == "reference"
    assert 0.004 < residual.sigma_m < 0.010, residual.sigma_m
    assert 0.2 < residual.correlation_time_s < 1.0, residual.correlation_time_s
    assert 0.0 < promise.translation_sigma_m < 0.01 and 0.0 < promise.rotation_sigma_rad < 0.02
    assert "drift model" in out and "the fit promises" in out
    # each sensor's accelerometer up, for the tilt check: the mount's up within 0.05°
    assert "accelerometer up recorded" in out
    for sid in ("top", "bottom"):
        up = cal.for_sensor(sid).up_in_camera
        assert up is not None
        true_up = _truth(sid)[1].inv().apply([0.0, 0.0, 1.0])
        assert np.degrees(np.arccos(np.clip(float(np.dot(up, true_up)), -1, 1))) < 0.05


def test_alpha_from_a_session_is_printed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    session = tmp_path / "s.mcap"
    assert main(["sim", "session", "-o", str(session), "--seconds", "15", "--seed", "2"]) == 0
    capsys.readouterr()
    assert main(["calibrate", "alpha", str(session)]) == 0
    out = capsys.readouterr().out
    m = re.search(r"= ([0-9.]+) m/s³", out)
    assert m is not None, out
    alpha = float(m.group(1))
    assert 300 < alpha < 30_000, out  # a jerk scale in m/s³, not a count or a fraction


def test_calibrate_reports_bad_inputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("sensor_x,sensor_y\n1,2\n")
    assert main(["calibrate", "hand-eye", str(bad), "-o", str(tmp_path / "c.json")]) != 0
    assert "expected the header" in capsys.readouterr().err
    assert main(["calibrate", "sensors", str(tmp_path / "missing.mcap")]) != 0
    assert "missing.mcap" in capsys.readouterr().err
    assert main(["sim", "hand-eye-points", "-o", str(bad), "--sensor", "side"]) != 0
    assert "top" in capsys.readouterr().err  # lists the valid sensors


DATA = Path(__file__).resolve().parents[1] / "data"
PAIR = (DATA / "k4abt_pair_top.json", DATA / "k4abt_pair_bottom.json")


def test_sensors_calibrated_directly_from_two_recordings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """No zenoh, no recorder: the two files of a pair, each on its own device clock."""
    import json

    truth = json.loads((DATA / "k4abt_pair_truth.json").read_text())
    out = tmp_path / "c.json"
    rc = main(["calibrate", "sensors", str(PAIR[0]), str(PAIR[1]), "-o", str(out)])
    text = capsys.readouterr()
    assert rc == 0, text.err
    assert "WARNING" not in text.out + text.err
    assert "all " in text.out and "compare with the paper's" in text.out
    assert "inliers only" in text.out
    cal = Calibration.model_validate_json(out.read_text())
    bottom = cal.for_sensor("bottom")
    assert bottom.time_offset_ns == pytest.approx(truth["bottom_time_offset_ns"], abs=3e6)
    top_T_bottom = np.array(truth["top_T_bottom"])
    assert np.asarray(bottom.position_in_robot_m) == pytest.approx(top_T_bottom[:3, 3], abs=0.02)


def test_an_offset_at_its_search_bound_is_refused_unless_forced(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "c.json"
    argv = ["calibrate", "sensors", *map(str, PAIR), "--max-offset-ms", "8", "-o", str(out)]
    assert main(argv) == 1  # the true offset (16 ms) lies beyond ±8 ms
    err = capsys.readouterr().err
    assert "sits at its search bound" in err and "nothing written" in err
    assert not out.exists()
    assert main([*argv, "--force"]) == 0
    assert "WARNING (forced)" in capsys.readouterr().out and out.exists()


def test_too_many_rejected_pairs_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A third of the bottom file's frames from someone else (30 cm away): rejected pairs."""
    import json

    doc = json.loads(PAIR[1].read_text())
    for i, frame in enumerate(doc["frames"]):
        if i % 3 == 0:
            for body in frame["bodies"]:
                body["joint_positions"] = [[x + 300.0, y, z] for x, y, z in body["joint_positions"]]
    bad = tmp_path / "bottom.json"
    bad.write_text(json.dumps(doc))
    assert main(["calibrate", "sensors", str(PAIR[0]), str(bad), "-o", str(tmp_path / "c")]) == 1
    assert "were rejected as outliers (more than 25%)" in capsys.readouterr().err


def test_alpha_and_eq3_separation_from_a_recording_with_low_marks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A simulated session exported as a k4abt-json with its confidence: occluded frames are
    LOW, α comes from the MEDIUM ones, and eq. 3's separation of LOW is reported."""
    from handover.perception.k4abt_json import (
        K4abtBody,
        K4abtFrame,
        K4abtRecording,
        write_k4abt_json,
    )
    from handover.sim.sessions import simulate_tracking_session

    frames = simulate_tracking_session(load_scenario("default"), 3, 20.0)["bottom"]
    rec = K4abtRecording(
        tuple(
            K4abtFrame(
                f.sensor_time_ns,
                i,
                ()
                if f.body is None
                else (
                    K4abtBody(
                        1,
                        np.asarray(f.body.position_in_camera_m, dtype=np.float64),
                        np.asarray(f.body.orientation_in_camera_wxyz, dtype=np.float64),
                        np.asarray(f.body.confidence),
                        True,
                    ),
                ),
            )
            for i, f in enumerate(frames)
        )
    )
    path = tmp_path / "bottom.json"
    path.write_text(write_k4abt_json(rec, include_confidence=True))
    assert main(["calibrate", "alpha", str(path)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"eq\. 3 \(α \d+\) against the SDK's LOW, \d+ LOW", out), out
    assert re.search(r"ROC AUC 0\.\d\d", out) or re.search(r"ROC AUC 1\.00", out), out


def test_a_session_too_short_for_a_drift_model_still_calibrates(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """20 frames: enough for Horn, too few pairs per joint for a residual model. The file is
    written without one (the drift test then runs on its priors), and the fit is not suspect."""
    import json

    short = []
    for p in PAIR:
        doc = json.loads(p.read_text())
        doc["frames"] = doc["frames"][:20]
        short.append(tmp_path / p.name)
        short[-1].write_text(json.dumps(doc))
    out = tmp_path / "c.json"
    rc = main(["calibrate", "sensors", *map(str, short), "-o", str(out)])
    text = capsys.readouterr()
    assert rc == 0, text.err
    assert "no drift model" in text.out and "priors" in text.out
    cal = Calibration.model_validate_json(out.read_text())
    assert cal.for_sensor("bottom").residual is None
