"""Sweeps: the file is checked when it loads, cells and seeds expand as documented, finished
runs are kept and not run again (after a change of the sweep, and after Ctrl-C).

Runs are real lockstep handovers, kept short by a scenario whose base is fast and whose
time limit is 1 s (a run is ~3 s simulated); the tests run 10 handovers in all.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handover.bench.sweep import (
    SweepError,
    SweepSpec,
    build_sweep,
    load_sweep,
    plan_runs,
    read_results,
    run_sweep,
    wilson,
    write_sweep_tables,
)
from handover.bench.sweep_plots import write_sweep_plots
from handover.bench.table1 import seed_for
from handover.cli import main

REPO = Path(__file__).resolve().parents[2]

#: Short runs: a quick base and a 1 s handover limit (most runs time out: still a verdict).
QUICK = {
    "judge.time_limit_s": 1.0,
    "robot.base_speed_m_s": 1.0,
    "robot.base_accel_m_s2": 2.0,
}


def spec(**kw: object) -> SweepSpec:
    base: dict[str, object] = {
        "name": "t",
        "methods": ("weighted",),
        "experiments": (2,),
        "reps": 1,
        "overrides": dict(QUICK),
    }
    return SweepSpec.model_validate(base | kw)


def sweep_file(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# -- loading ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("grid", "expect"),
    [
        (
            {"sensors.1.pich_deg": [1.0]},
            "no 'pich_deg' at sensors.1; valid keys there: clock_drift_ppm, clock_offset_s, ",
        ),
        ({"sensors.5.pitch_deg": [1.0]}, "valid there: 0..1 or *, or a sensor id: top, bottom"),
        ({"sensor.pitch_deg": [1.0]}, "no 'sensor' at the top level; valid keys there: box,"),
        ({"box.size_m.x": [1.0]}, "box.size_m is a list of 3; valid there: 0..2 or *"),
        ({"judge.tolerance_m.lo": [1.0]}, "judge.tolerance_m is a value, not a table"),
        (
            {"settings.fusion.stale": [1.0]},
            "at settings.fusion; valid keys there: align, confidence, drift, kalman, ",
        ),
        (
            {"settings.fusionx.a": [1.0]},
            "valid keys there: arm_step, fusion, gains, planner, safety",
        ),
        ({"settings.fusion.method": ["top"]}, "the fusion method is the sweep's `methods` list"),
        ({"judge.tolerance_m": 0.05}, "must be a non-empty list of values, got 0.05"),
        ({"judge.tolerance_m": [0.05, -1.0]}, "(judge.tolerance_m=-1.0): judge.tolerance_m: "),
        ({"receiver.height_m": [[1.9, 1.8]]}, "range low 1.9 is above high 1.8"),
        # the planner's box is the scene's: a contradiction is refused before any run
        ({"settings.planner.l_h_m": [0.5]}, "planner.l_h_m = 0.5 m contradicts scenario"),
        ({"box.size_m": [[0.3, 0.3, 0.3]]}, "is not inside the box's width 0.3 m"),
    ],
)
def test_bad_paths_and_values_are_one_line_naming_them(
    grid: dict[str, object], expect: str
) -> None:
    with pytest.raises(SweepError) as e:
        build_sweep(spec(grid=grid), label="s.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("s.toml: ")
    assert expect in msg


def test_unknown_method_experiment_and_file_key(tmp_path: Path) -> None:
    with pytest.raises(SweepError, match=r"method 'side' is unknown .* valid: top, bottom"):
        build_sweep(spec(methods=("side",)))
    with pytest.raises(SweepError, match="experiment 7 is not in scenario 'default'"):
        build_sweep(spec(experiments=(7,)))
    p = sweep_file(tmp_path, 'methods = ["weighted"]\nrepetitions = 3\n')
    with pytest.raises(
        SweepError, match=r"repetitions: Extra inputs .* \(the keys of a sweep file: name, "
    ):
        load_sweep(p)
    assert main(["bench", "sweep", str(p)]) == 2
    assert main(["bench", "sweep"]) == 2


def test_grid_cells_wildcards_and_sensor_ids(tmp_path: Path) -> None:
    p = sweep_file(
        tmp_path,
        """
methods = ["top", "weighted"]
experiments = [1, 3]
reps = 3
seed = 5
[overrides]
sensors.bottom.latency_s = 0.05          # bare dotted keys work too
[grid]
"sensors.*.noise.white_sigma_m" = [0.003, 0.006]
"box.size_m" = [[0.45, 0.35, 0.25], [0.5, 0.35, 0.25]]
[[cells]]
label = "a"
"settings.fusion.staleness_ms" = 80.0
[[cells]]
"judge.tolerance_m" = 0.06
""",
    )
    s = load_sweep(p)
    assert s.name == "s" and len(s.cells) == 2 * 2 * 2
    assert s.param_paths == (
        "settings.fusion.staleness_ms",
        "judge.tolerance_m",
        "sensors.*.noise.white_sigma_m",
        "box.size_m",
    )
    c = s.cells[-1]
    assert dict(c.params) == {
        "judge.tolerance_m": 0.06,
        "sensors.*.noise.white_sigma_m": 0.006,
        "box.size_m": [0.5, 0.35, 0.25],
    }
    assert [x.noise.white_sigma_m for x in c.scenario.sensors] == [0.006, 0.006]
    assert c.scenario.box.size_m == (0.5, 0.35, 0.25)
    assert c.scenario.sensors[1].latency_s == 0.05 and c.scenario.sensors[0].latency_s == 0.045
    assert s.cells[0].settings.fusion.staleness_ms == 80.0
    assert c.settings.fusion.staleness_ms == 100.0  # the default where a cell does not say
    tasks = plan_runs(s, code="c0")
    assert len(tasks) == 8 * 2 * 2 * 3
    # one seed per (experiment, rep), the same for every method and cell
    for t in tasks:
        assert t.seed == seed_for(5, t.experiment, t.rep)
    assert len({t.key for t in tasks}) == len(tasks)
    # the identity follows the code version and nothing cosmetic
    again = plan_runs(load_sweep(p), code="c0")
    assert [t.key for t in again] == [t.key for t in tasks]
    assert not {t.key for t in plan_runs(s, code="c1")} & {t.key for t in tasks}


def test_the_example_sweeps_load() -> None:
    files = sorted((REPO / "docs" / "sweeps").glob("*.toml"))
    assert files
    for f in files:
        s = load_sweep(f)
        assert s.cells and plan_runs(s, code="x")


# -- running, keeping, resuming ---------------------------------------------------------------


def test_a_changed_sweep_runs_only_what_changed(tmp_path: Path) -> None:
    results = tmp_path / "runs.jsonl"
    a = build_sweep(spec(grid={"sensors.bottom.pitch_deg": [55.0]}, reps=2))
    ra = run_sweep(a, results=results, jobs=1)
    assert (ra.ran, ra.reused) == (2, 0)
    b = build_sweep(spec(grid={"sensors.bottom.pitch_deg": [55.0, 45.0]}, reps=2))
    rb = run_sweep(b, results=results, jobs=2)
    assert (rb.ran, rb.reused) == (2, 2)
    rows = rb.rows()
    assert [r["sensors.bottom.pitch_deg"] for r in rows] == [55.0, 55.0, 45.0, 45.0]
    assert [r["seed"] for r in rows] == [seed_for(0, 2, 0), seed_for(0, 2, 1)] * 2
    assert rows[:2] == ra.rows()
    assert len(read_results(results)) == 4
    assert len(results.read_text().splitlines()) == 4  # append-only, nothing run twice
    for r in rows:
        assert r["reason"] and r["sim_time_s"] > 1.0 and r["wall_s"] > 0
        assert r["success"] == (r["reason"] == "delivered")
    # the tidy table and the plots
    written = write_sweep_tables(rb, tmp_path / "out") + write_sweep_plots(rb, tmp_path / "out")
    names = [p.name for p in written]
    assert names == [
        "runs.csv",
        "runs.json",
        "success_bars.png",
        "success_vs_sensors.bottom.pitch_deg.png",
    ]
    csv_lines = (tmp_path / "out" / "runs.csv").read_text().splitlines()
    assert len(csv_lines) == 5 and "sensors.bottom.pitch_deg" in csv_lines[0]
    doc = json.loads((tmp_path / "out" / "runs.json").read_text())
    assert doc["runs"] == 4 and doc["ran_now"] == 2 and doc["reused"] == 2
    assert {(x["cell"], x["n"]) for x in doc["summary"]} == {(0, 2), (1, 2)}
    for p in written[2:]:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --fresh runs everything again and appends
    rf = run_sweep(a, results=results, jobs=1, fresh=True)
    assert (rf.ran, rf.reused) == (2, 0)
    assert [r["reason"] for r in rf.rows()] == [r["reason"] for r in ra.rows()]


def test_a_torn_last_line_is_ignored_and_not_glued_to_the_next(tmp_path: Path) -> None:
    results = tmp_path / "runs.jsonl"
    results.write_text('{"key": "k1", "success": true}\n{"key": "k2", "succ')
    assert list(read_results(results)) == ["k1"]
    s = build_sweep(spec())
    r = run_sweep(s, results=results, jobs=1)
    assert r.ran == 1
    keys = read_results(results)
    assert set(keys) == {"k1", plan_runs(s)[0].key}


def test_ctrl_c_keeps_finished_runs_and_the_same_command_resumes(tmp_path: Path) -> None:
    # 12 quick runs (~0.5 s each): the interrupt after the first lands well before the last
    # even on a loaded machine
    reps = 12
    p = sweep_file(
        tmp_path,
        f'methods = ["weighted"]\nexperiments = [2]\nreps = {reps}\n[overrides]\n'
        + "".join(f'"{k}" = {v}\n' for k, v in QUICK.items()),
    )
    out = tmp_path / "out"
    results = out / "runs.jsonl"
    cmd = [sys.executable, "-m", "handover", "bench", "sweep", str(p), "--jobs", "1"]
    cmd += ["--out", str(out), "--no-plots"]
    # Ctrl-C as at a terminal: a suite started in the background (`cmd &`) inherits SIGINT
    # ignored, a child would too and Python then keeps it ignored (two busy runs failed here
    # on that alone). A handled signal is reset to the default at exec: handle it meanwhile.
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, before)
    try:
        deadline = time.monotonic() + 300
        while not (results.is_file() and results.read_text().count("\n") >= 1):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no run finished in 300 s"
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "run the same command again to resume" in err
    first = read_results(results)
    assert 1 <= len(first) < reps
    assert main(["bench", *cmd[4:]]) == 0
    after = read_results(results)
    assert len(after) == reps and all(after[k] == v for k, v in first.items())
    assert len(results.read_text().splitlines()) == reps
    doc = json.loads((out / "runs.json").read_text())
    assert doc["reused"] == len(first) and doc["ran_now"] == reps - len(first)
    assert [r["rep"] for r in doc["rows"]] == list(range(reps))


@pytest.mark.parametrize("n", [1, 3, 10, 30, 69, 300])
def test_wilson_is_exact_at_none_and_all(n: int) -> None:
    """At 0 of n and n of n the interval reaches 0 and 1 exactly: the plots' error bars are
    the distance to them, and a rounding below 1 (10 of 10 gave 0.9999999999999999) made a
    10-rep sweep's plots raise after every run had finished."""
    assert wilson(0, n)[0] == 0.0 and wilson(n, n)[1] == 1.0
    for k in range(n + 1):
        lo, hi = wilson(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
