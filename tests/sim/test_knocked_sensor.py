"""A knocked sensor on a simulated session: the accelerometers name it, and the refinement
moves that one, the reference included (the fusion never sees the true mount)."""

from __future__ import annotations

import numpy as np
import pytest

from handover.perception.fusion import FusionEngine, FusionParams
from handover.perception.refine import RefineParams
from handover.perception.tilt import TiltParams
from handover.sim.calibration import build_sim_calibration
from handover.sim.scenario import Scenario, SensorMoveSpec, load_scenario
from handover.sim.sensor_model import SensorModel
from handover.sim.sessions import simulate_tracking_session
from handover.sim.world import World
from handover.spatial import Pose

KNOCK_AT_S = 15.0
SECONDS = 32.0
AHEAD = np.array([0.0, 0.0, 2.0])  # where the receiver's hands are, in the camera frame


def _knocked(sensor: str) -> Scenario:
    sc = load_scenario("default")
    move = SensorMoveSpec(
        at_s=KNOCK_AT_S, translation_m=(0.05, 0, 0), rotation_deg=(0, 0, 3.0), random_direction=True
    )
    sens = [
        s.model_copy(update={"moves": (move,)}) if s.sensor_id == sensor else s for s in sc.sensors
    ]
    return sc.model_copy(update={"sensors": tuple(sens)})


def _run(sc: Scenario, seed: int, tilt: bool) -> tuple[FusionEngine, list[str], list[str | None]]:
    frames = simulate_tracking_session(sc, seed, SECONDS)
    cal = build_sim_calibration(sc, World(sc, 1, seed).rng_calibration)
    params = FusionParams(
        method="weighted", refine=RefineParams(mode="apply"), tilt=TiltParams(enabled=tilt)
    )
    eng = FusionEngine(sc.sensor_ids, cal, params)
    rows = sorted((f.host_time_ns, sid, f) for sid, fs in frames.items() for f in fs)
    messages: list[str] = []
    moved: list[str | None] = []
    for t, _, f in rows:
        eng.on_frame(f, t + 2_000_000)
        for e in eng.take_events():
            messages.append(f"{e.kind}: {e.message}")
            if e.kind == "applied":
                assert e.sensor_id == "bottom"  # the pair the drift test flagged
                moved.append(e.moved)
    return eng, messages, moved


def _true_mount(sc: Scenario, seed: int, sensor: str) -> Pose:
    """Where the knocked sensor really is (the simulator's own mount; the fusion never sees it)."""
    i = sc.sensor_ids.index(sensor)
    w = World(sc, 1, seed)
    m = SensorModel(sc.sensors[i], w.sensor_rngs[i], sc.receiver.hand_radius_m, w.move_rngs[i])
    R, p = m.mount_at(SECONDS)
    return Pose.from_rotation(p, R)


def _pose(eng: FusionEngine, sensor: str) -> Pose:
    c = eng.calibration.for_sensor(sensor)
    return Pose(c.position_in_robot_m, c.orientation_in_robot_wxyz)


def _same(a: Pose, b: Pose) -> bool:
    """Equal up to the blend's float rounding."""
    return a.distance_to_m(b) < 1e-9 and a.angle_to_rad(b) < 1e-7


def _error_ahead_m(a: Pose, b: Pose) -> float:
    return float(np.linalg.norm(a.apply(AHEAD) - b.apply(AHEAD)))


@pytest.mark.parametrize(("knocked", "other"), [("top", "bottom"), ("bottom", "top")])
def test_the_knocked_sensor_is_the_one_refined(knocked: str, other: str) -> None:
    sc = _knocked(knocked)
    eng, messages, moved = _run(sc, 1, tilt=True)
    applied = [m for m in messages if m.startswith("applied")]
    assert applied, messages
    assert moved and set(moved) == {knocked}  # CalibrationEvent.moved names the one re-registered
    if knocked == "top":  # the reference: named by its accelerometer
        assert all(f"{knocked} is the one that moved" in m for m in applied), applied[0]
    else:
        assert not any("is the one that moved" in m for m in applied), applied[0]
    installed = eng.installed
    # the sensor that did not move keeps its installed calibration exactly
    assert _pose(eng, other) == Pose(
        installed.for_sensor(other).position_in_robot_m,
        installed.for_sensor(other).orientation_in_robot_wxyz,
    )
    true = _true_mount(sc, 1, knocked)
    before = Pose(
        installed.for_sensor(knocked).position_in_robot_m,
        installed.for_sensor(knocked).orientation_in_robot_wxyz,
    )
    after = _pose(eng, knocked)
    # 5 cm / 3° off before (7-14 cm at the hands); back within centimetres
    assert _error_ahead_m(before, true) > 0.05
    assert _error_ahead_m(after, true) < 0.03, (_error_ahead_m(before, true), messages[-1])
    assert np.degrees(after.angle_to_rad(true)) < 1.5
    # the refined sensor's recorded up is its accelerometer's now: no tilt left
    assert not any(st.tilted for st in eng.tilt_states())
    assert all(st.decided for st in eng.tilt_states())
    # the fusion maps the knocked sensor with the refined pose (the blend moved that one)
    assert _same(eng._fronts[eng._index[knocked]].robot_T_camera, after)


def test_after_the_reference_is_re_registered_the_other_sensor_is_still_watched() -> None:
    """The top knocked at 10 s and re-registered onto the bottom; then the bottom shifted 5 cm
    (no tilt) at 28 s: the re-registered pair keeps the refinement's tight promise, so the
    second knock is flagged and the bottom refined (a review found the pair's promise
    inflated by the re-registration, and this knock never flagged)."""
    sc = load_scenario("default")
    first = SensorMoveSpec(
        at_s=10.0, translation_m=(0.05, 0, 0), rotation_deg=(0, 0, 3.0), random_direction=True
    )
    second = SensorMoveSpec(at_s=28.0, translation_m=(0.0, 0.05, 0.0))
    sens = [
        s.model_copy(update={"moves": (first,) if s.sensor_id == "top" else (second,)})
        for s in sc.sensors
    ]
    sc = sc.model_copy(update={"sensors": tuple(sens)})
    frames = simulate_tracking_session(sc, 2, 60.0)
    cal = build_sim_calibration(sc, World(sc, 1, 2).rng_calibration)
    eng = FusionEngine(
        sc.sensor_ids, cal, FusionParams(method="weighted", refine=RefineParams(mode="apply"))
    )
    rows = sorted((f.host_time_ns, sid, f) for sid, fs in frames.items() for f in fs)
    t0 = rows[0][0]
    events: list[tuple[float, str, str | None]] = []
    for t, _, f in rows:
        eng.on_frame(f, t + 2_000_000)
        events += [((e.t_ns - t0) / 1e9, e.kind, e.moved) for e in eng.take_events()]
    early = [m for t, k, m in events if k == "applied" and t < 28.0]
    late = [m for t, k, m in events if k == "applied" and t >= 28.0]
    assert early and set(early) == {"top"}, events
    assert any(k == "flagged" and t >= 28.0 for t, k, _ in events), events
    assert late and set(late) == {"bottom"}, events
    # what the fusion maps with is the calibration in use (the blends ended on it)
    for sid in ("top", "bottom"):
        front = eng._fronts[eng._index[sid]].robot_T_camera
        assert _same(front, _pose(eng, sid)), (sid, front, _pose(eng, sid))
    for sid in ("top", "bottom"):
        true = _true_mount_at(sc, 2, sid, 60.0)
        assert _error_ahead_m(_pose(eng, sid), true) < 0.04, (sid, events)


def _true_mount_at(sc: Scenario, seed: int, sensor: str, t_s: float) -> Pose:
    i = sc.sensor_ids.index(sensor)
    w = World(sc, 1, seed)
    m = SensorModel(sc.sensors[i], w.sensor_rngs[i], sc.receiver.hand_radius_m, w.move_rngs[i])
    R, p = m.mount_at(t_s)
    return Pose.from_rotation(p, R)


def test_without_accelerometers_the_reference_knock_moves_the_wrong_sensor() -> None:
    """What happened before the tilt check (and still does without an IMU): the other sensor
    is refined onto the knocked reference, so both end up wrong in the robot frame."""
    sc = _knocked("top")
    eng, messages, moved = _run(sc, 1, tilt=False)
    assert any(m.startswith("applied") for m in messages), messages
    assert set(moved) == {"bottom"}
    installed = eng.installed.for_sensor("top")
    assert _pose(eng, "top") == Pose(
        installed.position_in_robot_m, installed.orientation_in_robot_wxyz
    )
    true_bottom = _true_mount(sc, 1, "bottom")  # bottom never moved
    assert _error_ahead_m(_pose(eng, "bottom"), true_bottom) > 0.05


def test_a_hard_knock_saturates_the_accelerometer_within_the_message_bounds() -> None:
    """A 30 cm jump between two 30 Hz frames is ~270 m/s² by finite differences: the reading
    saturates at the part's ±16 g, and the frame stays a valid BodyFrame."""
    sc = load_scenario("default")
    spec = sc.sensors[0]
    m = SensorModel(spec, np.random.default_rng(0), sc.receiver.hand_radius_m)
    still = Pose(np.zeros(3), np.array([1.0, 0, 0, 0]))
    jumped = Pose(np.array([0.3, 0.0, 0.0]), np.array([1.0, 0, 0, 0]))
    readings = [
        m._accelerometer(k / 30.0, 1 / 30.0, p) for k, p in enumerate((still, still, jumped))
    ]
    assert readings[1] is not None and abs(float(np.linalg.norm(readings[1])) - 9.81) < 0.05
    hard = readings[2]
    assert hard is not None and np.abs(hard).max() == pytest.approx(16 * 9.80665)
    from handover.msgs import BodyFrame

    BodyFrame(sensor_id="top", seq=1, sensor_time_ns=1, host_time_ns=1, accel_in_camera_mps2=hard)
