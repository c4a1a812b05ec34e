"""`handover bench table1` on a tiny grid: the table, its JSON and its figures are written, and
a custom scenario file is honoured."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

import handover
from handover.bench.lockstep import HandoverResult
from handover.bench.table1 import (
    PAPER_TABLE1,
    Cell,
    Table1,
    format_table1,
    paired_outcomes,
    run_table1,
    seed_for,
)
from handover.cli import main
from handover.sim.scenario import load_scenario


def test_cli_writes_json_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "t1"
    rc = main(
        [
            "bench", "table1", "--reps", "1", "--methods", "weighted,top",
            "--experiments", "1,3", "--jobs", "1", "--out", str(out), "--quiet",
        ]
    )  # fmt: skip
    assert rc == 0
    printed = capsys.readouterr().out
    assert "weighted" in printed and "paper" in printed.lower()
    doc = json.loads((out / "table1.json").read_text())
    assert doc["reps"] == 1
    assert set(doc["results"]) == {"weighted", "top"}
    for method in ("weighted", "top"):
        for exp in ("1", "3"):
            cell = doc["results"][method][exp]
            assert cell["n"] == 1
            assert cell["success_rate"] in (0.0, 1.0)
            assert (cell["duration_mean_s"] is None) == (cell["success_rate"] == 0.0)
            assert sum(cell["failures"].values()) == 1 - cell["success_rate"]
    assert doc["simulated_time_s"] > 0 and doc["wall_time_s"] > 0
    for png in ("success_bars.png", "fig8_weights.png", "fig10_move.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, png
    # Table I is one sweep: its runs are kept, and the same command runs none of them again
    rows = (out / "runs.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 and rows[0].startswith("sweep,cell,label,method,experiment,")
    assert doc["ran_now"] == 4 and doc["reused"] == 0
    argv = ["bench", "table1", "--reps", "1", "--methods", "weighted,top", "--experiments", "1,3"]
    assert main([*argv, "--out", str(out), "--quiet", "--no-plots"]) == 0
    again = json.loads((out / "table1.json").read_text())
    assert again["ran_now"] == 0 and again["reused"] == 4
    assert again["results"] == doc["results"]
    assert "4 reused from" in capsys.readouterr().out


def test_cli_rejects_bad_grids(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "table1", "--experiments", "7", "--out", str(tmp_path)]) == 2
    assert "it defines 1, 2, 3, 4" in capsys.readouterr().err
    assert main(["bench", "table1", "--methods", "side", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "side" in err and "weighted" in err


def test_the_same_seeds_give_the_same_table() -> None:
    a = run_table1(methods=("weighted",), experiments=(2,), reps=2, jobs=1)
    b = run_table1(methods=("weighted",), experiments=(2,), reps=2, jobs=2)
    ra, rb = a.cells[("weighted", 2)].results, b.cells[("weighted", 2)].results
    assert [r.seed for r in ra] == sorted(seed_for(0, 2, i) for i in range(2))
    assert [(r.success, r.duration_s) for r in ra] == [(r.success, r.duration_s) for r in rb]
    text = format_table1(a)
    paper_rate, paper_duration = PAPER_TABLE1["weighted"][2]
    assert paper_duration is not None
    assert f"[{paper_rate:5.1f}]" in text
    assert f"[{paper_duration[0]:.2f}±{paper_duration[1]:.2f}]" in text


def _cell(method: str, outcomes: dict[int, bool]) -> Cell:
    res = [
        HandoverResult(2, seed, ok, "delivered" if ok else "wrong_location", 3.0 if ok else None, 9)
        for seed, ok in outcomes.items()
    ]
    return Cell(method, 2, res)


def test_paired_outcomes_pair_runs_by_seed_and_test_the_discordant_ones() -> None:
    # seeds listed in different orders: pairing is by seed, not by position
    k = _cell("kalman", {1: True, 2: True, 3: False, 4: True, 5: False, 6: True})
    w = _cell("weighted", {6: True, 5: False, 4: False, 3: True, 2: True, 1: True})
    cells = {("kalman", 2): k, ("weighted", 2): w}
    t = Table1(load_scenario("default"), 6, 0, cells, 1.0, 1.0, 1)
    po = paired_outcomes(t, "kalman", "weighted", 2)
    assert (po.both, po.only_a, po.only_b, po.neither) == (3, 1, 1, 1)
    assert po.p_value == 1.0
    lopsided = _cell("weighted", {s: False for s in range(1, 7)})
    t2 = Table1(
        load_scenario("default"), 6, 0, {("kalman", 2): k, ("weighted", 2): lopsided}, 1, 1, 1
    )
    po2 = paired_outcomes(t2, "kalman", "weighted", 2)
    assert (po2.only_a, po2.only_b) == (4, 0)
    assert po2.p_value == pytest.approx(2 * 0.5**4)  # exact two-sided binomial
    text = format_table1(t2)
    assert "kalman vs weighted: Exp-2 0/4/0/2 p=0.12" in text
    pairs = t2.as_json()["paired"]
    assert pairs == [
        {
            "methods": ["kalman", "weighted"],
            "experiment": 2,
            "both": 0,
            "only_first": 4,
            "only_second": 0,
            "neither": 2,
            "p_value": 0.125,
        }
    ]
    with pytest.raises(KeyError, match="the table has"):
        paired_outcomes(t, "average", "weighted", 2)


def test_a_custom_scenario_file_with_three_sensors(tmp_path: Path) -> None:
    """A scenario from a file, with a third sensor to the receiver's right: the sensor ids come
    from the file (no "top"/"bottom" assumed), and every sensor feeds the fusion."""
    text = (Path(handover.__file__).parent / "scenarios" / "default.toml").read_text()
    block = text[text.index('[[sensors]]\nsensor_id = "bottom"') :]
    # the sensor's table ends at the first line that is not one of its keys
    lines = block.splitlines()
    n = 1 + next(i for i, ln in enumerate(lines[1:]) if not re.match(r"[a-z_]+ = ", ln))
    block = "\n".join(lines[:n])
    side = (
        block.replace('sensor_id = "bottom"', 'sensor_id = "side"')
        .replace(
            "position_in_robot_m = [0.50, 0.0, -0.50]", "position_in_robot_m = [0.6, -0.9, 0.3]"
        )
        .replace("pitch_deg = 55.0", "pitch_deg = 0.0")
        .replace("yaw_deg = 0.0", "yaw_deg = 60.0")
    )
    assert side != block
    custom = tmp_path / "three.toml"
    custom.write_text(text.replace('name = "default"', 'name = "three"') + "\n" + side + "\n")
    sc = load_scenario(custom)
    assert sc.name == "three" and sc.sensor_ids == ("top", "bottom", "side")
    with pytest.raises(ValueError, match="side"):
        run_table1(sc, methods=("front",), experiments=(2,), reps=1, jobs=1)
    t = run_table1(custom, methods=("kalman", "side"), experiments=(2,), reps=1, jobs=1)
    assert t.scenario.name == "three"
    for m in ("kalman", "side"):
        r = t.cells[(m, 2)].results[0]
        assert r.sim_time_s > 0.5, (m, r)
