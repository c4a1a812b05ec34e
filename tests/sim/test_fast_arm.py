"""The compiled arm step against the Python reference, on scripted drives, and its fallback.

Each drive runs two copies of one system (the reference ``ArmControlLoop`` + ``SimArmBackend``
and :class:`FastArmControlLoop` on its own ``SimArmBackend``) on the same messages, the fast
one in batches split where a ~30 Hz "sensor" reads the joints, as the lockstep simulation does.
At every planner tick: the joints agree within 1e-9 rad, and every discrete thing agrees
exactly (acceptance of each message, governor status, ``state()``'s status and safety counts,
hard-stop hits, saturations, payload, quiescence).
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pytest

import handover
from handover.msgs import ArmTarget, EStop, PoseTarget
from handover.robot.controller import ControllerGains
from handover.robot.ik import PICKUP_GRIPPER_SEPARATION_M, solve_pickup_q
from handover.robot.loop import ArmControlLoop
from handover.robot.model import (
    DualArmModel,
    attach_payload,
    build_dual_arm_model,
    build_payload_at_grasp,
)
from handover.robot.safety import SafetyLimits
from handover.robot.targets import DualArmTarget
from handover.sim import fast_arm
from handover.sim.arm_dynamics import SimArmBackend, SimBox
from handover.spatial import FloatArray, quaternion_multiply_wxyz

pytestmark = pytest.mark.skipif(
    fast_arm.compiled_step_error() is not None,
    reason=f"compiled step unavailable: {fast_arm.compiled_step_error()}",
)

DT_NS = 1_000_000
PLANNER_EVERY = 10
SENSOR_EVERY = 33
BOX_KG = 2.0
# x >= 0.40 cuts the left part of the circle (it spans x in [0.35, 0.55]): workspace clamps.
LIMITS = SafetyLimits(workspace_min_in_robot_m=(0.40, -1.0, -0.35))


@pytest.fixture(scope="module")
def model() -> DualArmModel:
    return build_dual_arm_model()


@dataclass
class System:
    backend: SimArmBackend
    loop: ArmControlLoop


Messages = Callable[[float, int], list[ArmTarget | EStop]]


def build(
    model: DualArmModel,
    fast: bool,
    *,
    dq0: FloatArray | None = None,
    posture_q: FloatArray | None = None,
    use_posture: bool = True,
    limits: SafetyLimits = LIMITS,
) -> System:
    """The arms holding a 2 kg box at the pickup pose (posture: the pickup configuration)."""
    q0, pickup = solve_pickup_q(model)
    centre = 0.5 * (pickup.left.translation_m + pickup.right.translation_m)
    loaded = attach_payload(model, build_payload_at_grasp(model, q0, BOX_KG, centre))
    box = SimBox(BOX_KG, centre, width_m=PICKUP_GRIPPER_SEPARATION_M)
    backend = SimArmBackend(loaded, q0, dq0, box=box)
    posture = (q0 if posture_q is None else posture_q) if use_posture else None
    cls = fast_arm.FastArmControlLoop if fast else ArmControlLoop
    return System(backend, cls(loaded, backend, ControllerGains(), limits, posture))


def _rot_z(angle: float) -> FloatArray:
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def circle(t: float) -> FloatArray:
    """Offset on a 0.1 m circle of 8 s period, starting at 0.5 s."""
    phase = 2 * math.pi / 8.0 * max(0.0, t - 0.5)
    return np.array([0.1 * (math.cos(phase) - 1.0), 0.1 * math.sin(phase), 0.0])


class Planner:
    """Scripted targets: both grippers shifted by an offset and turned about the vertical."""

    def __init__(self, pickup: DualArmTarget) -> None:
        self.left, self.right = pickup.left.translation_m, pickup.right.translation_m
        self.quat = pickup.left.wxyz
        self.seq = 0

    def target(
        self,
        now_ns: int,
        offset: FloatArray,
        yaw: float,
        mode: Literal["track", "hold"] = "track",
        closed: bool = True,
    ) -> ArmTarget:
        self.seq += 1
        q = quaternion_multiply_wxyz(_rot_z(yaw), self.quat)
        return ArmTarget(
            seq=self.seq,
            stamp_ns=now_ns,
            mode=mode,
            left=PoseTarget(position_in_robot_m=self.left + offset, orientation_in_robot_wxyz=q),
            right=PoseTarget(position_in_robot_m=self.right + offset, orientation_in_robot_wxyz=q),
            gripper_left_closed=closed,
            gripper_right_closed=closed,
        )

    def scenario(self, t: float, now_ns: int) -> list[ArmTarget | EStop]:
        """Circle with a wobble (workspace clamps, speed limits), a jump (refused), a silence
        (watchdog), a hold, an e-stop, the grippers opening and closing on the box again (the
        model replaced twice), then steps the speed limiter spreads out."""
        offset = circle(t)
        yaw = 0.2 * math.sin(2 * math.pi * t / 4.0)
        if 4.0 <= t < 4.5:
            return []
        if 5.0 <= t < 5.5:
            return [self.target(now_ns, offset, yaw, mode="hold")]
        if math.isclose(t, 6.0):
            return [EStop(stamp_ns=now_ns, engaged=True, reason="test")]
        if math.isclose(t, 6.3):
            return [EStop(stamp_ns=now_ns, engaged=False)]
        if math.isclose(t, 2.0):
            return [self.target(now_ns, offset + np.array([0.0, 0.0, 0.15]), yaw)]
        if t < 7.0:
            return [self.target(now_ns, offset, yaw)]
        frozen = circle(7.0)
        if t < 8.5:
            return [self.target(now_ns, frozen, 0.0, closed=t >= 7.5)]
        if t < 10.5:
            k = int((t - 8.5) / 0.5)
            step = np.array([0.0, 0.08 * (k % 2), 0.04 * (k % 2)])
            return [self.target(now_ns, frozen + step, 0.4 * (k % 2))]
        return [self.target(now_ns, frozen, 0.0)]


def drive(
    system: System, duration_s: float, messages: Messages, batch: bool
) -> list[dict[str, Any]]:
    """The lockstep pattern: state, messages, quiescence check, then 10 ticks (in batches cut at
    the sensor reads, or one by one)."""
    loop, backend = system.loop, system.backend
    record: list[dict[str, Any]] = []
    for n in range(round(duration_s * 100)):
        k0 = n * PLANNER_EVERY
        now_ns = k0 * DT_NS
        loop.state(now_ns)
        accepted = []
        for m in messages(n / 100.0, now_ns):
            if isinstance(m, EStop):
                loop.on_estop(m)
            else:
                accepted.append(loop.on_target(now_ns, m))
        state = loop.state(now_ns)
        quiet = loop.quiescent()
        record.append(
            {
                "accepted": accepted,
                "governor": loop.governor.status,
                "status": state.status,
                "counts": dict(state.safety_counts),
                "limit_hits": backend.limit_hits,
                "saturations": backend.saturations,
                "payload": backend.payload is not None,
                "quiescent": quiet,
                "q": np.array(state.q_rad),
                "tau": np.array(state.tau_nm),
                "time_ns": backend.time_ns,
                "watchdog_fired_ns": loop.governor.watchdog_fired_ns,
            }
        )
        cuts = [k for k in range(k0 + 1, k0 + PLANNER_EVERY) if k % SENSOR_EVERY == 0]
        for a, b in zip([k0, *cuts], [*cuts, k0 + PLANNER_EVERY], strict=True):
            backend.read()  # a sensor's read
            if quiet:
                backend.idle(b - a)
            elif batch:
                loop.run(a * DT_NS, b - a, DT_NS)
            else:
                for k in range(a, b):
                    loop.tick(k * DT_NS)
    return record


def compare(ref: list[dict[str, Any]], fast: list[dict[str, Any]]) -> float:
    """The largest joint difference (rad); asserts every discrete field is equal."""
    assert len(ref) == len(fast)
    worst = 0.0
    for i, (a, b) in enumerate(zip(ref, fast, strict=True)):
        for key in ("accepted", "governor", "status", "counts", "limit_hits", "saturations"):
            assert a[key] == b[key], (i, key, a[key], b[key])
        for key in ("payload", "quiescent", "time_ns", "watchdog_fired_ns"):
            assert a[key] == b[key], (i, key, a[key], b[key])
        worst = max(worst, float(np.max(np.abs(a["q"] - b["q"]))))
        assert np.max(np.abs(a["tau"] - b["tau"])) < 1e-6, i
    return worst


def test_scenario_drive_matches_the_reference(model: DualArmModel) -> None:
    ref_sys, fast_sys = build(model, False), build(model, True)
    _, pickup = solve_pickup_q(model)
    ref = drive(ref_sys, 11.0, Planner(pickup).scenario, batch=False)
    fast = drive(fast_sys, 11.0, Planner(pickup).scenario, batch=True)
    assert compare(ref, fast) < 1e-9
    counts = ref[-1]["counts"]
    # the drive exercised what it is meant to
    for kind in ("workspace", "jump", "speed", "watchdog", "estop"):
        assert counts[kind] > 0, kind
    assert {r["governor"] for r in ref} >= {"ok", "holding", "watchdog", "estop"}
    assert [r["payload"] for r in ref].count(False) > 10 and ref[-1]["payload"]
    # the fast governor's state is Python's again after each batch
    st = fast_sys.loop.governor.state
    assert st.status == "ok" and st.goal is not None and st.setpoint is not None


def test_stress_drive_matches_the_reference(model: DualArmModel) -> None:
    """Joints thrown into their stops, torque limits above the motors' (the backend saturates),
    a posture past every upper limit (the joint-limit guard cuts)."""
    base = build(model, False).backend.model
    kw: dict[str, Any] = {
        "dq0": 6.0 * np.tile([1.0, -1.0], 7),
        "posture_q": base.upper_position_limit_rad + 0.5,
        "limits": LIMITS.model_copy(update={"torque_limits_nm": tuple(2.0 * base.effort_limit_nm)}),
    }
    _, pickup = solve_pickup_q(model)
    planner = Planner(pickup)

    def stress(t: float, now_ns: int) -> list[ArmTarget | EStop]:
        return [planner.target(now_ns, np.array([0.0, 0.0, 0.05]), 0.3)]

    ref_sys, fast_sys = build(model, False, **kw), build(model, True, **kw)
    ref = drive(ref_sys, 2.0, stress, batch=False)
    planner.seq = 0
    fast = drive(fast_sys, 2.0, stress, batch=True)
    assert compare(ref, fast) < 1e-9
    assert ref[-1]["limit_hits"] > 10 and ref[-1]["saturations"] > 50
    assert ref[-1]["counts"]["joint_limit"] > 50 and ref[-1]["counts"]["torque"] > 50


def test_a_setpoint_that_reached_its_goal_is_the_goal(model: DualArmModel) -> None:
    """The reference's aliasing survives the hand-back (and nothing is rebuilt needlessly)."""
    sys_ = build(model, True)
    _, pickup = solve_pickup_q(model)
    planner = Planner(pickup)
    loop = sys_.loop
    assert loop.on_target(0, planner.target(0, np.zeros(3), 0.0))
    loop.run(0, 10, DT_NS)
    st = loop.governor.state
    assert st.setpoint is st.goal
    assert loop.state(10 * DT_NS).left.target.position_in_robot_m.tolist() == (
        st.goal.left.translation_m.tolist()
    )


def test_the_fast_loop_needs_a_simulated_backend_stepping_on_command(model: DualArmModel) -> None:
    q0, _ = solve_pickup_q(model)
    backend = SimArmBackend(model, q0, step_on_command=False)
    with pytest.raises(TypeError, match="SimArmBackend"):
        fast_arm.FastArmControlLoop(model, backend, ControllerGains(), LIMITS)
    loop = fast_arm.FastArmControlLoop(model, SimArmBackend(model, q0), ControllerGains(), LIMITS)
    with pytest.raises(ValueError, match="simulation's step"):
        loop.run(0, 5, 2 * DT_NS)


def test_unknown_arm_step_lists_the_valid_ones(model: DualArmModel) -> None:
    q0, _ = solve_pickup_q(model)
    with pytest.raises(ValueError, match="valid: auto, compiled, python"):
        fast_arm.build_control_loop(
            model,
            SimArmBackend(model, q0),
            ControllerGains(),
            LIMITS,
            None,
            "numba",  # type: ignore[arg-type]
        )


def test_without_the_extension_the_python_step_runs_and_says_so_once(
    model: DualArmModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    # An extension that cannot be imported (as with a pin it was not built for).
    monkeypatch.setitem(sys.modules, "handover._fastarm", None)
    # `from handover import _fastarm` takes the package's attribute first
    monkeypatch.delattr(handover, "_fastarm", raising=False)
    for name, value in (
        ("_loaded", False),
        ("_warned", False),
        ("_extension", None),
        ("_error", None),
    ):
        monkeypatch.setattr(fast_arm, name, value)
    q0, _ = solve_pickup_q(model)
    assert "cannot be imported" in (fast_arm.compiled_step_error() or "")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loops = [
            fast_arm.build_control_loop(
                model, SimArmBackend(model, q0), ControllerGains(), LIMITS, None, "auto"
            )
            for _ in range(3)
        ]
    assert all(type(loop) is ArmControlLoop for loop in loops)
    said = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(said) == 1 and "Python arm step" in str(said[0].message)
    with pytest.raises(RuntimeError, match="unavailable"):
        fast_arm.build_control_loop(
            model, SimArmBackend(model, q0), ControllerGains(), LIMITS, None, "compiled"
        )
