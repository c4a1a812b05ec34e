"""The Fig. 9 experiment (bounded, physics-based expectations) and the benchmark's shape."""

from __future__ import annotations

import json
import math

import pytest

from handover.bench.controller_bench import bench_controller, bench_step, main, run_fig9
from handover.robot.controller import ControllerGains


@pytest.fixture(scope="module")
def fig9() -> dict[str, object]:
    return run_fig9(n_turns=1.0)


def test_circle_tracking_error_is_the_predicted_lag(fig9: dict[str, object]) -> None:
    """With derivative on the output only, a PD lags a ramp by (c/k)·v; the circle is a ramp
    of speed v = 2πR/T. The RMSE must sit near that prediction (the controller behaves as
    designed), not near any paper figure."""
    g = ControllerGains()
    speed = 2 * math.pi * float(fig9["radius_m"]) / float(fig9["period_s"])  # type: ignore[arg-type]
    predicted = g.kd_linear / g.kp_position * speed
    for arm in ("leader", "follower"):
        rmse = float(fig9[f"{arm}_rmse_after_ramp_m"])  # type: ignore[arg-type]
        assert rmse == pytest.approx(predicted, rel=0.3)
        assert float(fig9[f"{arm}_max_error_m"]) < 2 * predicted  # type: ignore[arg-type]
        assert float(fig9[f"{arm}_orientation_rms_deg"]) < 0.5  # type: ignore[arg-type]
    leader = float(fig9["leader_rmse_m"])  # type: ignore[arg-type]
    assert float(fig9["follower_rmse_m"]) == pytest.approx(leader, rel=0.2)  # type: ignore[arg-type]
    assert fig9["torque_saturations"] == 0 and fig9["joint_limit_hits"] == 0


def test_grasp_transform_holds_while_circling(fig9: dict[str, object]) -> None:
    assert float(fig9["grasp_rms_m"]) < 2e-3  # type: ignore[arg-type]
    assert float(fig9["grasp_rms_deg"]) < 0.5  # type: ignore[arg-type]
    assert float(fig9["grasp_max_m"]) < 5e-3  # type: ignore[arg-type]


def test_an_unmodelled_box_degrades_the_grasp_but_stays_bounded(fig9: dict[str, object]) -> None:
    blind = run_fig9(n_turns=0.5, controller_knows_payload=False)
    assert float(blind["grasp_rms_m"]) > float(fig9["grasp_rms_m"])  # type: ignore[arg-type]
    assert float(blind["grasp_max_m"]) < 0.03  # type: ignore[arg-type]
    assert float(blind["leader_max_error_m"]) < 0.05  # type: ignore[arg-type]


def test_invalid_fig9_parameters_raise() -> None:
    with pytest.raises(ValueError):
        run_fig9(payload_kg=-1.0)
    with pytest.raises(ValueError):
        run_fig9(radius_m=0.0)


def test_bench_reports_every_call() -> None:
    out = bench_controller(n_steps=50)
    for key in (
        "controller_us",
        "computeJointJacobians_us",
        "updateFramePlacements_us",
        "getFrameJacobian_x2_us",
        "computeGeneralizedGravity_us",
        "aba_us",
        "pinocchio_in_controller_us",
        "loop_step_us",
    ):
        assert out[key] > 0
    # The controller does the pinocchio calls plus its own work: never cheaper than them.
    assert out["controller_us"] > out["pinocchio_in_controller_us"]
    assert out["controller_over_pinocchio"] > 1
    with pytest.raises(ValueError):
        bench_controller(0)


def test_main_prints_both_tables(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from handover.bench import controller_bench as bench

    monkeypatch.setattr(bench, "bench_controller", lambda: {"controller_us": 1.0})
    monkeypatch.setattr(bench, "bench_step", lambda: bench_step(n_steps=20, repeats=1))
    monkeypatch.setattr(bench, "run_fig9", lambda **kw: run_fig9(n_turns=0.1, ramp_s=0.1, **kw))
    figures = main()
    text = capsys.readouterr().out
    assert "controller" in text and "paper" in text and "follower RMSE" in text
    assert "Python reference (ArmControlLoop.tick)" in text and "floor" in text
    # what `bench controller --json` prints: the same figures, JSON-able
    step, fig9 = figures["step"], figures["fig9"]
    assert isinstance(step, dict) and f"{step['python_step_us']:.2f}" in text
    assert figures["controller"] == {"controller_us": 1.0}
    assert isinstance(fig9, list) and len(fig9) == 2
    json.dumps(figures)


def test_step_bench_puts_both_paths_and_the_floors_side_by_side() -> None:
    from handover.sim.fast_arm import compiled_step_error

    out = bench_step(n_steps=200, repeats=2)
    assert out["python_step_us"] > 0 and out["floor_python_us"] > 0
    if compiled_step_error() is None:
        for key in ("compiled_k1_us", "compiled_k10_us", "compiled_k100_us", "floor_cpp_us"):
            assert out[key] > 0, key
        # ~20x apart on any machine: a margin no load can close
        assert out["python_step_us"] > 3 * out["compiled_k10_us"]
    else:
        assert "compiled_error" in out
    with pytest.raises(ValueError):
        bench_step(n_steps=5)
