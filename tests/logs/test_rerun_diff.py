"""``handover rerun`` and ``handover diff`` on small logs made here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from handover import codec
from handover.cli import main
from handover.keys import FUSED_HANDS, PLANNER_STATUS, SENSOR_BODY, key
from handover.logs.diff import diff_logs, parse_tolerances
from handover.logs.mcap_io import LogWriter, iter_log
from handover.logs.rerun import load_rerun_settings, rerun_log
from handover.msgs import BaseState
from tests.logs.test_golden import GOLDEN

PAIR = GOLDEN / "k4abt_pair.input.mcap"


def _base_log(path: Path, poses: list[tuple[float, float, float]], moving: bool = False) -> Path:
    with LogWriter(path) as w:
        for i, p in enumerate(poses):
            t = i * 20_000_000
            msg = BaseState(seq=i + 1, stamp_ns=t, pose_in_world=np.array(p), moving=moving)
            w.write("handover/base/state", codec.encode(msg), i * 20_000_000, 0)
    return path


def test_diff_reports_counts_numbers_and_other_fields(tmp_path: Path) -> None:
    a = _base_log(tmp_path / "a.mcap", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
    same = _base_log(tmp_path / "same.mcap", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
    near = _base_log(tmp_path / "near.mcap", [(0.0, 0.0, 0.0), (1.0, 0.002, 0.0)])
    moving = _base_log(tmp_path / "moving.mcap", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)], True)
    short = _base_log(tmp_path / "short.mcap", [(0.0, 0.0, 0.0)])
    assert diff_logs(a, same).passed
    d = diff_logs(a, near)
    (k,) = d.keys
    assert not d.passed and k.fields["pose_in_world"].max_abs == pytest.approx(0.002)
    assert diff_logs(a, near, tol=0.003).passed
    assert not diff_logs(a, near, tol=0.001).passed
    assert diff_logs(a, near, field_tols={"pose_in_world": 0.003}).passed
    d = diff_logs(a, moving, tol=1.0)
    assert not d.passed and d.keys[0].fields["moving"].mismatches == 2
    d = diff_logs(a, short)
    assert not d.passed and (d.keys[0].count_a, d.keys[0].count_b) == (2, 1)
    # a key asked for that neither log has: 0 against 0, no failure
    assert diff_logs(a, same, keys=["handover/base/state", "handover/nope"]).passed


def test_diff_command_exit_status_and_tolerance_syntax(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = _base_log(tmp_path / "a.mcap", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
    near = _base_log(tmp_path / "near.mcap", [(0.0, 0.0, 0.0), (1.0, 0.002, 0.0)])
    assert main(["diff", str(a), str(near)]) == 1
    assert "pose_in_world: max |a-b| 0.002" in capsys.readouterr().out
    assert main(["diff", str(a), str(near), "--tol", "0.01"]) == 0
    assert main(["diff", str(a), str(near), "--tol", "pose_in_world=0.01"]) == 0
    assert main(["diff", str(a), str(near), "--tol", "x=abc"]) == 2
    assert "FIELD=VALUE" in capsys.readouterr().err
    assert main(["diff", str(a), str(tmp_path / "missing.mcap")]) == 2
    assert parse_tolerances(["1e-6", "weights=1e-3"]) == (1e-6, {"weights": 1e-3})


def test_rerun_is_deterministic_and_writes_only_outputs(tmp_path: Path) -> None:
    s = load_rerun_settings(GOLDEN / "settings.toml")
    one, two = tmp_path / "1.mcap", tmp_path / "2.mcap"
    st = rerun_log(PAIR, one, s)
    rerun_log(PAIR, two, s)
    assert diff_logs(one, two).passed
    keys = {r.key for r in iter_log(one)}
    assert FUSED_HANDS in keys and PLANNER_STATUS in keys
    assert not any(k.startswith("handover/sensors/") for k in keys)
    # every frame of both sensors accepted, nothing refused; the real pair's frames are 11 ms
    # apart, and each sensor learns its offsets (fusion.align) against the other's frames
    # interpolated to its moment: 39 updates (with the old rule, frames 11 ms apart compared
    # only while the hand was slower than 0.45 m/s, 5)
    assert st.counters == {"frames_top": 45, "frames_bottom": 45, "offset_updates": 39}
    # every frame fused once (none dropped), plus the heartbeat's
    assert st.written[FUSED_HANDS] >= 90


def test_rerun_with_another_method_differs(tmp_path: Path) -> None:
    s = load_rerun_settings(GOLDEN / "settings.toml")
    a, b = tmp_path / "w.mcap", tmp_path / "top.mcap"
    rerun_log(PAIR, a, s)
    rerun_log(PAIR, b, load_rerun_settings(GOLDEN / "settings.toml", method="top"))
    d = diff_logs(a, b, [FUSED_HANDS])
    assert not d.passed and d.keys[0].fields["method"].mismatches > 0


def test_rerun_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out.mcap"
    given = ["--settings", str(GOLDEN / "settings.toml")]
    assert main(["rerun", str(PAIR), "-o", str(out), "--method", "average", *given]) == 0
    assert '"method": "average"' in capsys.readouterr().out and out.is_file()
    # no settings: no box for the planner (no scenario to take it from), one line, exit 2
    assert main(["rerun", str(PAIR), "-o", str(tmp_path / "z.mcap")]) == 2
    err = capsys.readouterr().err
    assert "planner.l_h_m and planner.l_v_m not set" in err and len(err.strip().splitlines()) == 1
    assert (
        main(["rerun", str(PAIR), "-o", str(tmp_path / "x.mcap"), "--method", "nope", *given]) == 2
    )
    assert "valid:" in capsys.readouterr().err
    # a log without a calibration cannot be rerun: one line, exit 2
    frames_only = tmp_path / "frames.mcap"
    with LogWriter(frames_only) as w:
        for r in iter_log(PAIR, [key(SENSOR_BODY, sensor_id="top")]):
            w.write(r.key, r.data, r.log_ns, r.publish_ns)
    assert main(["rerun", str(frames_only), "-o", str(tmp_path / "y.mcap"), *given]) == 2
    assert "has no calibration" in capsys.readouterr().err
    assert main(["rerun", str(PAIR)]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("planner_rate_hz = -1\n")
    assert main(["rerun", str(PAIR), "-o", str(out), "--settings", str(bad)]) == 2
    assert "planner_rate_hz" in capsys.readouterr().err
