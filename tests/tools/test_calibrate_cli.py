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
