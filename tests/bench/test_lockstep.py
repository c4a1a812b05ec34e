"""The lockstep simulation and the Table I runner: determinism, method-blind world, the pattern.

Each handover run takes 1-4 s of wall time (a failing one runs to the 15 s time limit, ~7 s);
runs are cached per (method, experiment, repetition) and shared by the tests: 10 runs in all.
"""

from __future__ import annotations

import inspect
from functools import cache

import numpy as np
import pytest

from handover.bench.lockstep import HandoverResult, SimSettings, run_handover
from handover.bench.table1 import PAPER_TABLE1, run_table1, seed_for
from handover.perception.fusion import FusionParams
from handover.sim.calibration import build_sim_calibration
from handover.sim.scenario import load_scenario
from handover.sim.sensor_model import camera_rotation_in_base
from handover.sim.world import World

SC = load_scenario("default")


def settings(method: str) -> SimSettings:
    return SimSettings(fusion=FusionParams(method=method))


@cache
def run(method: str, experiment: int, rep: int, trace: bool = False) -> HandoverResult:
    return run_handover(SC, experiment, seed_for(0, experiment, rep), settings(method), trace=trace)


# -- seeds and the world --------------------------------------------------------------------------


def test_seed_for_depends_on_experiment_and_repetition_only() -> None:
    assert list(inspect.signature(seed_for).parameters) == ["base_seed", "experiment", "rep"]
    assert seed_for(0, 1, 0) == seed_for(0, 1, 0)
    seeds = {seed_for(b, e, r) for b in (0, 1) for e in (1, 2, 3, 4) for r in range(5)}
    assert len(seeds) == 40  # all distinct
    assert all(0 <= s < 2**32 for s in seeds)


def test_the_world_takes_no_method_and_one_seed_is_one_receiver() -> None:
    assert "method" not in inspect.signature(World).parameters
    for e in (1, 3):
        s = seed_for(0, e, 0)
        a, b = World(SC, e, s), World(SC, e, s)
        assert a.receiver.d == b.receiver.d
        np.testing.assert_array_equal(a.ladder.center, b.ladder.center)
    assert World(SC, 1, seed_for(0, 1, 0)).receiver.d != World(SC, 1, seed_for(0, 1, 1)).receiver.d


def test_two_methods_see_the_same_world_until_their_robots_diverge() -> None:
    # the traced runs of `top` and `weighted` on one seed: during pick-up (the first 0.3 s,
    # before any method-dependent motion) the sensors see exactly the same receiver
    a = run("top", 1, 0, trace=True).trace
    b = run("weighted", 1, 0, trace=True).trace
    assert a is not None and b is not None
    va = [v for v in a.visibility if v[0] < SC.timing.pickup_s]
    vb = [v for v in b.visibility if v[0] < SC.timing.pickup_s]
    assert len(va) > 10 and va == vb
    n = min(len(a.fused_t_s), len(b.fused_t_s))
    early = [i for i in range(n) if a.fused_t_s[i] < SC.timing.pickup_s]
    assert early
    for i in early:
        assert a.fused_t_s[i] == b.fused_t_s[i]
        np.testing.assert_array_equal(a.true_left[i], b.true_left[i])
        np.testing.assert_array_equal(a.sensor_hand["top"][i], b.sensor_hand["top"][i])


# -- determinism ----------------------------------------------------------------------------------


def test_same_seed_twice_gives_the_same_result_and_events() -> None:
    a = run("top", 1, 0)
    b = run("top", 1, 0, trace=True)  # a second run (tracing only observes)
    assert a.as_dict() == b.as_dict()
    assert a.events == b.events and len(a.events) >= 5
    assert a.counters == b.counters


# -- outcomes -------------------------------------------------------------------------------------


def test_weighted_fusion_delivers_in_experiment_1() -> None:
    r = run("weighted", 1, 0, trace=True)
    assert r.success, (r.reason, r.detail)
    assert r.reason == "delivered"
    assert r.duration_s is not None and 0.5 < r.duration_s < SC.judge.time_limit_s
    assert r.error_left_m is not None and r.error_left_m <= SC.judge.tolerance_m
    assert r.error_right_m is not None and r.error_right_m <= SC.judge.tolerance_m
    states = [e[2] for e in r.events]
    assert states[:3] == ["pick_up", "approach", "track"]
    assert states[-2:] == ["deliver", "release"]
    assert r.counters.get("frames_top", 0) > 50 and r.counters.get("frames_bottom", 0) > 50


@pytest.mark.parametrize("rep", [0, 1])
def test_table1_pattern_for_single_sensors(rep: int) -> None:
    """Paper Table I: the top sensor alone succeeds palms down (Exp 1, 96.7 %) and fails palms
    up (Exp 2, 16.7 %); the bottom sensor alone the reverse (26.7 % / 93.3 %). The pattern is
    occlusion: the sensor that sees the hands keeps them and delivers in the right mode, the
    other loses them and times out. Whether the delivery is also within 5 cm is the sensor's
    precision (80-83 % at 30 repetitions with the fitted model, Table I), not the pattern: with
    the 2 s settle of stop 20, rep 0's bottom-only Exp-2 delivers 6.3 cm off. Checked on the
    first two repetitions' seeds."""
    top1, top2 = run("top", 1, rep), run("top", 2, rep)
    bottom1, bottom2 = run("bottom", 1, rep), run("bottom", 2, rep)
    for seeing in (top1, bottom2):
        assert seeing.reason in ("delivered", "wrong_location"), (seeing.reason, seeing.detail)
    assert top1.success or bottom2.success  # at least one of them within the tolerance too
    assert not top2.success and top2.reason.startswith("timeout")
    assert not bottom1.success and bottom1.reason.startswith("timeout")
    assert PAPER_TABLE1["top"][1][0] > 50 > PAPER_TABLE1["top"][2][0]


# -- Table I runner and calibration ---------------------------------------------------------------


def test_run_table1_rejects_unknown_methods_and_experiments() -> None:
    with pytest.raises(ValueError, match="valid: top, bottom, average, weighted, kalman"):
        run_table1(SC, methods=("median",), reps=1, jobs=1)
    with pytest.raises(ValueError, match="experiment 9 is not in scenario"):
        run_table1(SC, methods=("top",), experiments=(9,), reps=1, jobs=1)


def test_sim_calibration_is_the_true_mount_plus_the_drawn_error() -> None:
    from scipy.spatial.transform import Rotation

    exact = SC.model_copy(
        update={
            "calibration_error": SC.calibration_error.model_copy(
                update={"translation_sigma_m": 0.0, "rotation_sigma_deg": 0.0}
            )
        }
    )
    cal = build_sim_calibration(exact, np.random.default_rng(0))
    assert [c.sensor_id for c in cal.sensors] == ["top", "bottom"]
    assert cal.reference_sensor == "top"
    for c, s in zip(cal.sensors, SC.sensors, strict=True):
        np.testing.assert_allclose(c.position_in_robot_m, s.position_in_robot_m, atol=1e-12)
        w, x, y, z = c.orientation_in_robot_wxyz
        np.testing.assert_allclose(
            Rotation.from_quat([x, y, z, w]).as_matrix(),
            camera_rotation_in_base(s.pitch_deg, s.yaw_deg),
            atol=1e-9,
        )
    noisy_a = build_sim_calibration(SC, np.random.default_rng(4))
    noisy_b = build_sim_calibration(SC, np.random.default_rng(4))
    assert noisy_a.model_dump_json() == noisy_b.model_dump_json()  # same rng, same error
    ce = SC.calibration_error
    for c, s in zip(noisy_a.sensors, SC.sensors, strict=True):
        d = np.linalg.norm(np.asarray(c.position_in_robot_m) - s.position_in_robot_m)
        assert 0.0 < d < 6 * ce.translation_sigma_m
