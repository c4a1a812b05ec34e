"""One source of truth for the scene: the box, the receiver's hands and the sensors come from
the scenario, and settings that contradict it are refused (``adapters/scene/sim.py``)."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import ValidationError

from handover.adapters.scene.sim import SceneMismatch, reconcile_planner_with
from handover.bench.lockstep import SimSettings, run_handover
from handover.bench.runs import RunTask, run_task
from handover.bench.table1 import seed_for
from handover.planning.strategy import BoxUnset, HandoverPlanner, PlannerParams
from handover.sim.scenario import Scenario, load_scenario

DEFAULT = load_scenario("default")


def _scene(**changes: Any) -> Scenario:
    """The default scenario with top-level sections changed (dicts merge one level deep)."""
    data = DEFAULT.model_dump(mode="json")
    for k, v in changes.items():
        data[k] = {**data[k], **v} if isinstance(v, dict) else v
    return Scenario.model_validate(data)


def test_the_planner_takes_its_box_from_the_scenario() -> None:
    sc = _scene(box={"size_m": [0.60, 0.40, 0.30]})
    p = reconcile_planner_with(PlannerParams(), sc)
    assert (p.l_h_m, p.l_v_m) == (0.60, 0.30)
    # the same box written in the settings is not a contradiction
    same = reconcile_planner_with(PlannerParams(l_h_m=0.6, l_v_m=0.3), sc)
    assert (same.l_h_m, same.l_v_m) == (0.60, 0.30)


def test_a_planner_box_that_contradicts_the_scenario_is_refused() -> None:
    sc = _scene(box={"size_m": [0.60, 0.40, 0.30]})
    with pytest.raises(SceneMismatch, match=r"planner.l_h_m = 0.45 m contradicts .* 0.6 × 0.4"):
        reconcile_planner_with(PlannerParams(l_h_m=0.45), sc)


def test_a_planner_without_a_box_or_scenario_does_not_start() -> None:
    with pytest.raises(BoxUnset, match=r"l_h_m and planner\.l_v_m not set"):
        HandoverPlanner(PlannerParams())
    with pytest.raises(BoxUnset, match=r"planner\.l_v_m not set"):
        HandoverPlanner(PlannerParams(l_h_m=0.45))


def test_settings_that_went_through_a_file_keep_the_box_unset() -> None:
    """A sweep and its workers pass settings as data (dump, then validate): the box stays the
    scene's, so another box in the scenario is not taken for a contradiction (it was)."""
    st = SimSettings.model_validate(SimSettings().model_dump(mode="json"))
    sc = _scene(box={"size_m": [0.60, 0.40, 0.30]})
    assert reconcile_planner_with(st.planner, sc).l_h_m == 0.60


def test_the_receiver_must_hold_its_hands_inside_the_box() -> None:
    with pytest.raises(ValidationError, match=r"not inside the box's width 0\.35"):
        _scene(box={"size_m": [0.35, 0.30, 0.20]})
    _scene(box={"size_m": [0.35, 0.30, 0.20]}, receiver={"hands_spacing_m": [0.20, 0.28]})


# -- whole handovers in changed scenes -----------------------------------------------------------


def _deliver(sc: Scenario, experiment: int, method: str = "weighted", reps: int = 3) -> None:
    """At least one of ``reps`` repetitions delivers within the judge's tolerance (one run can
    miss by the sensors' noise; a box the planner got wrong misses in every run)."""
    st = SimSettings.model_validate({"fusion": {"method": method}})
    outcomes = []
    for rep in range(reps):
        r = run_handover(sc, experiment, seed_for(0, experiment, rep), st)
        outcomes.append(f"{r.reason} ({r.detail})")
        if r.success:
            tol = sc.judge.tolerance_m
            assert r.error_left_m is not None and r.error_left_m < tol
            assert r.error_right_m is not None and r.error_right_m < tol
            return
    raise AssertionError(f"{sc.name}, experiment {experiment}: none delivered: {outcomes}")


def test_a_larger_box_is_delivered_where_the_judge_wants_it() -> None:
    # with the planner's old 45 cm every gripper would be 7.5 cm off (wrong location)
    _deliver(_scene(name="big box", box={"size_m": [0.60, 0.40, 0.30]}), 1)


def test_a_smaller_lighter_box_is_delivered() -> None:
    sc = _scene(
        name="small box",
        box={"size_m": [0.30, 0.25, 0.20], "mass_kg": 1.0},
        receiver={"hands_spacing_m": [0.16, 0.24]},
    )
    _deliver(sc, 2)


def test_renamed_and_moved_sensors_are_the_fusion_s() -> None:
    sensors = [s.model_dump(mode="json") for s in DEFAULT.sensors]
    sensors[0] |= {"sensor_id": "ceiling", "position_in_robot_m": [0.05, 0.05, 0.82]}
    sensors[1] |= {"sensor_id": "floor", "pitch_deg": 50.0}
    sc = _scene(name="renamed sensors", sensors=sensors)
    _deliver(sc, 1)
    with pytest.raises(ValueError, match="valid: ceiling, floor"):
        _deliver(sc, 1, method="top")


def test_a_sweep_over_the_box_runs_in_a_worker() -> None:
    sc = _scene(box={"size_m": [0.60, 0.40, 0.30]})
    row = run_task(
        RunTask(
            key="k", cell=0, method="weighted", experiment=1, rep=0, seed=seed_for(0, 1, 0),
            scenario=sc.model_dump(mode="json"),
            settings=SimSettings().model_dump(mode="json"),
        )
    )  # fmt: skip
    assert row["success"], row
