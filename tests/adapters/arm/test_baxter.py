"""The Baxter backend by contract: against a stand-in of exactly the ``rospy`` /
``baxter_interface`` / ``std_msgs`` surface it uses (``baxter_standin/``, with the robot behind
it in ``standin_robot.py``), driven at 1 kHz of ROS time by the real control loop and governor.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from handover.adapters.arm import open_arm_backend
from handover.adapters.arm.baxter import BaxterBackend, Settings
from handover.keys import ARM_ESTOP
from handover.msgs import ArmTarget, EStop, PoseTarget
from handover.robot.backend import ArmBackend, BackendFault, PositionHold
from handover.robot.controller import ControllerGains
from handover.robot.loop import ArmControlLoop
from handover.robot.model import ARM_JOINT_NAMES, DualArmModel
from handover.robot.safety import SafetyLimits
from handover.robot.targets import DualArmTarget
from handover.services.arm_ctrl import ArmCtrlService, ArmCtrlSettings
from handover.spatial import FloatArray
from handover.transport.runtime import run_service
from tests.adapters.arm.standin_robot import SIDES, StandinBaxter
from tests.helpers import BusFactory, wait_until

TORQUE_MODE, POSITION_MODE = 3, 1
MS = 1_000_000
NAMES = {side: [n for n in ARM_JOINT_NAMES if n.startswith(side)] for side in SIDES}


class Cell:
    """The control loop on the Baxter backend on the stand-in robot, one tick per robot ms."""

    def __init__(self, robot: StandinBaxter, settings: Settings | None = None) -> None:
        self.robot = robot
        opened = open_arm_backend("baxter", settings or Settings(), 0)
        assert isinstance(opened.backend, BaxterBackend)
        self.backend = opened.backend
        self.loop = ArmControlLoop(
            opened.model,
            opened.backend,
            ControllerGains(),
            SafetyLimits(),
            posture_q=robot.q.copy(),
        )
        #: (robot time, τ) of every command_torque the loop made
        self.sent: list[tuple[int, FloatArray]] = []
        real = self.backend.command_torque

        def spy(tau: Any) -> None:
            self.sent.append((robot.now_ns, np.array(tau)))
            real(tau)

        self.backend.command_torque = spy  # type: ignore[method-assign]
        self._seq = 0

    def run(self, ms: int, targets_every_ms: int = 0, dz_m: float = 0.0) -> None:
        for k in range(ms):
            self.robot.step()
            if targets_every_ms and k % targets_every_ms == 0:
                self.target(dz_m)
            self.loop.tick(self.robot.now_ns)

    def target(self, dz_m: float) -> bool:
        """Both grippers ``dz_m`` above where the first target found them."""
        if not hasattr(self, "_start"):
            self._start = self.loop.state(self.robot.now_ns)
        self._seq += 1
        s = self._start

        def moved(p: PoseTarget) -> PoseTarget:
            return PoseTarget(
                position_in_robot_m=np.asarray(p.position_in_robot_m) + np.array([0.0, 0.0, dz_m]),
                orientation_in_robot_wxyz=p.orientation_in_robot_wxyz,
            )

        msg = ArmTarget(
            seq=self._seq,
            stamp_ns=self.robot.now_ns,
            left=moved(s.left.pose),
            right=moved(s.right.pose),
        )
        return self.loop.on_target(self.robot.now_ns, msg)

    def left_z(self) -> float:
        return float(self.loop.state(self.robot.now_ns).left.pose.position_in_robot_m[2])


def commands_after(
    robot: StandinBaxter, t_ns: int
) -> list[tuple[int, str, int, tuple[str, ...], tuple[float, ...]]]:
    return [c for c in robot.commands if c[0] > t_ns]


@pytest.fixture
def robot(
    standin: Path, model: DualArmModel, pickup: tuple[FloatArray, DualArmTarget]
) -> StandinBaxter:
    return StandinBaxter(model, pickup[0])


@pytest.fixture
def cell(robot: StandinBaxter) -> Cell:
    c = Cell(robot)
    yield c
    c.backend.close()


# -- start ---------------------------------------------------------------------------------


def test_start_enables_the_robot_and_raises_the_joint_state_rate(
    robot: StandinBaxter, cell: Cell
) -> None:
    import rospy

    init = [c for c in rospy.CALLS if c[0] == "init_node"]
    assert init == [
        ("init_node", {"name": "handover_arm", "anonymous": True, "disable_signals": True})
    ]
    assert robot.state.enabled and not robot.state.stopped
    assert robot.joint_state_rates[-1][1] == 800
    assert isinstance(cell.backend, ArmBackend) and isinstance(cell.backend, PositionHold)
    assert robot.commands == []  # nothing is commanded before the loop runs
    cell.run(5)
    reading = cell.backend.read()
    # matched by name: the robot publishes its joints alphabetically, with head and torso
    stamp_ns, q_published = robot.last_joint_state
    np.testing.assert_array_equal(reading.q_rad, q_published)
    assert reading.stamp_ns == stamp_ns and robot.now_ns - stamp_ns < 2 * MS


def test_torques_reach_the_robot_in_order_one_command_per_arm_per_tick(
    robot: StandinBaxter, cell: Cell
) -> None:
    cell.run(500)
    torque = [c for c in robot.commands if c[2] == TORQUE_MODE]
    assert len(torque) == 2 * len(cell.sent) == 1000
    for k, (t_ns, tau) in enumerate(cell.sent):
        left, right = torque[2 * k], torque[2 * k + 1]
        assert (left[0], left[1], list(left[3])) == (t_ns, "left", NAMES["left"])
        assert (right[0], right[1], list(right[3])) == (t_ns, "right", NAMES["right"])
        assert left[4] == tuple(tau[:7]) and right[4] == tuple(tau[7:])  # N·m, unchanged
    assert robot.ignored_commands == 0 and robot.timed_out == []
    # the torques hold the arms where they were: our g(q) alone, the robot's is off
    assert np.abs(robot.q - cell.loop.posture_q).max() < 1e-3


def test_gravity_compensation_is_suppressed_before_the_first_torque_then_at_50_hz(
    robot: StandinBaxter, cell: Cell
) -> None:
    cell.run(1000)
    kinds = [e[1] for e in robot.events]
    first_torque = kinds.index("torque")
    assert set(kinds[:first_torque]) == {"timeout", "suppress_gravity", "suppress_cuff"}
    for side in SIDES:
        for topic in ("suppress_gravity_compensation", "suppress_cuff_interaction"):
            stamps = np.array(robot.suppress[(side, topic)])
            gaps_ms = np.diff(stamps) / MS
            assert 49 <= len(stamps) <= 51  # 1 s at 50 Hz, not 1000
            assert gaps_ms.max() <= 20.0 + 1.0  # > 5 Hz with a wide margin
        assert robot.torque_steps[side] >= 999
        assert robot.torque_steps_with_gravity_comp[side] == 0


def test_the_command_timeout_is_set_and_respected(robot: StandinBaxter, cell: Cell) -> None:
    cell.run(50)
    assert [(s, v) for _, s, v in robot.timeout_settings] == [("left", 0.1), ("right", 0.1)]
    assert robot.timeout_settings[0][0] <= cell.sent[0][0]
    # the loop stalls for 60 ms: under the timeout, the robot stays in torque mode
    for _ in range(60):
        robot.step()
    cell.run(10)
    assert robot.timed_out == []
    # it stalls for 150 ms: 100 ms after the last command the robot holds its position
    last_ns = cell.sent[-1][0]
    q_then = robot.q.copy()
    for _ in range(150):
        robot.step()
    assert [s for _, s in robot.timed_out] == ["left", "right"]
    assert all(abs((t - last_ns) / MS - 100) <= 1 for t, _ in robot.timed_out)
    assert robot.mode == {"left": "position", "right": "position"}
    assert np.abs(robot.q - q_then).max() < 0.05
    cell.run(10)  # the loop is back: torque mode again, the timeout still in force
    assert robot.mode == {"left": "torque", "right": "torque"}


def test_a_command_timeout_under_five_loop_periods_is_refused() -> None:
    with pytest.raises(ValueError, match=r"command_timeout_s = 0\.004 s is 4\.0 periods"):
        ArmCtrlSettings(backend="baxter", baxter={"command_timeout_s": 0.004})
    with pytest.raises(ValueError, match="rate_hz >= 100"):
        ArmCtrlSettings(backend="baxter", rate_hz=50.0)


# -- the governor at the robot -------------------------------------------------------------


def test_targets_move_the_arms_and_the_watchdog_hold_reaches_the_robot(
    robot: StandinBaxter, cell: Cell
) -> None:
    cell.run(20)
    z0 = cell.left_z()
    cell.run(300, targets_every_ms=10, dz_m=0.04)
    assert cell.loop.governor.status == "ok"
    assert cell.left_z() - z0 > 0.02  # on its way up (rate-limited at 0.3 m/s)
    cell.run(250)  # targets stopped: the 200 ms watchdog holds the pose it measured
    assert cell.loop.governor.status == "watchdog"
    z_held = cell.left_z()
    q_held = robot.q.copy()
    cell.run(400)
    assert abs(cell.left_z() - z_held) < 2e-3
    assert np.abs(robot.q - q_held).max() < 0.02
    assert robot.mode == {"left": "torque", "right": "torque"}  # held by our torques
    assert robot.timed_out == []


def test_the_estop_hands_the_arms_to_the_robots_position_hold(
    robot: StandinBaxter, cell: Cell
) -> None:
    cell.run(100, targets_every_ms=10, dz_m=0.02)
    cell.loop.on_estop(EStop(stamp_ns=robot.now_ns, engaged=True, reason="test"))
    t_estop = robot.now_ns
    q_at = robot.q.copy()
    cell.run(300, targets_every_ms=10, dz_m=0.02)  # targets keep coming: refused
    after = commands_after(robot, t_estop)
    assert [(c[1], c[2]) for c in after] == [("left", POSITION_MODE), ("right", POSITION_MODE)]
    for c in after:  # exit_control_mode: the current angles, by name
        idx = [ARM_JOINT_NAMES.index(n) for n in c[3]]
        np.testing.assert_allclose(c[4], q_at[idx], atol=1e-3)
    assert robot.timeout_s == {"left": 0.2, "right": 0.2}  # back to Baxter's default
    assert not any(t > t_estop for s in robot.suppress.values() for t in s)
    assert robot.mode == {"left": "position", "right": "position"}
    assert np.abs(robot.q - q_at).max() < 1e-3
    assert cell.loop.state(robot.now_ns).status == "estop"
    # released, and a fresh target: torque mode again, timeout first
    cell.loop.on_estop(EStop(stamp_ns=robot.now_ns, engaged=False))
    t_release = robot.now_ns
    cell.run(50, targets_every_ms=10, dz_m=0.02)
    kinds = [e[1] for e in robot.events if e[0] > t_release]
    assert kinds[:2] == ["timeout", "timeout"] and "torque" in kinds
    assert robot.timeout_s == {"left": 0.1, "right": 0.1}
    assert cell.loop.governor.status == "ok"


def test_the_robots_estop_button_is_detected_and_commands_stop(
    robot: StandinBaxter, cell: Cell
) -> None:
    cell.run(50)
    robot.press_estop()
    t_press = robot.now_ns
    cell.run(100)
    assert commands_after(robot, t_press) == []
    state = cell.loop.state(robot.now_ns)
    assert state.status == "fault"
    assert "stopped by the e-stop button" in cell.loop.fault
    assert cell.loop.governor.status == "estop" and cell.loop.counters["backend_fault"] == 1
    # the operator releases the button and re-enables the robot: no fault, still e-stopped,
    # the arms in the robot's hold until the e-stop is released
    robot.release_estop_button()
    import baxter_interface

    baxter_interface.RobotEnable().enable()
    t_enabled = robot.now_ns
    cell.run(50)
    assert cell.loop.fault == "" and cell.loop.state(robot.now_ns).status == "estop"
    assert [c[2] for c in commands_after(robot, t_enabled)] == [POSITION_MODE, POSITION_MODE]


def test_a_disabled_robot_and_stale_joint_states_are_faults(
    robot: StandinBaxter, cell: Cell
) -> None:
    cell.run(20)
    robot.disable()
    cell.run(5)
    assert cell.loop.fault.startswith("robot disabled")
    with pytest.raises(BackendFault, match="robot disabled"):
        cell.backend.read()
    import baxter_interface

    baxter_interface.RobotEnable().enable()
    cell.run(5)
    assert cell.loop.fault == ""
    robot.joint_states_paused = True
    ms = 0
    while not cell.loop.fault and ms < 200:
        cell.run(1)
        ms += 1
    assert 100 <= ms <= 102  # joint_state_timeout_s = 0.1, in ROS time
    assert cell.loop.fault.startswith("no joint state on robot/joint_states for 10")
    assert cell.loop.governor.status == "estop"


# -- grippers ------------------------------------------------------------------------------


def test_grippers_are_calibrated_only_when_they_are_not(
    standin: Path, model: DualArmModel, pickup: tuple[FloatArray, DualArmTarget]
) -> None:
    robot = StandinBaxter(model, pickup[0])
    robot.grippers["right"].calibrated = False
    backend = BaxterBackend()
    assert robot.grippers["left"].sweeps == 0  # calibrated already: left alone
    assert robot.grippers["right"].sweeps == 1 and robot.grippers["right"].calibrated
    backend.set_grippers(True, False)
    assert robot.grippers["left"].position == 0.0 and robot.grippers["right"].position == 100.0
    robot.grippers["left"].calibrated = False  # lost its calibration: refuses to move
    with pytest.raises(BackendFault, match="left gripper refused to open"):
        backend.set_grippers(False, False)
    backend.close()


def test_a_gripper_refusal_reaches_the_loop_as_a_fault(robot: StandinBaxter, cell: Cell) -> None:
    cell.run(10)
    robot.grippers["right"].error = True
    robot.grippers["right"].calibrated = False
    state = cell.loop.state(robot.now_ns)
    msg = ArmTarget(
        seq=1,
        stamp_ns=robot.now_ns,
        left=state.left.pose,
        right=state.right.pose,
        gripper_left_closed=False,
        gripper_right_closed=False,
    )
    assert cell.loop.on_target(robot.now_ns, msg) is False
    assert cell.loop.fault.startswith("the right gripper refused to open")
    assert cell.loop.governor.status == "estop"


@pytest.mark.parametrize(
    ("spoil", "message"),
    [
        (lambda r: setattr(r.grippers["left"], "kind", "suction"), "left gripper is 'suction'"),
        (
            lambda r: (
                setattr(r.grippers["left"], "calibrated", False),
                setattr(r.grippers["left"], "error", True),
            ),
            "left gripper did not calibrate",
        ),
        (lambda r: setattr(r.grippers["right"], "firmware_ok", False), "right gripper's firmware"),
        (lambda r: setattr(r, "software_version", "1.1.1"), "robot's software version"),
        (lambda r: r.press_estop(), "cannot enable the robot .*stopped by the e-stop button"),
    ],
)
def test_what_the_sdk_refuses_at_start_is_one_clear_error(
    standin: Path,
    model: DualArmModel,
    pickup: tuple[FloatArray, DualArmTarget],
    spoil: Any,
    message: str,
) -> None:
    robot = StandinBaxter(model, pickup[0])
    spoil(robot)
    with pytest.raises(RuntimeError, match=message):
        BaxterBackend()


def test_no_robot_on_the_network_is_a_clear_error(standin: Path) -> None:
    with pytest.raises(RuntimeError, match=r"no robot state from the robot .*ROS_MASTER_URI"):
        BaxterBackend()


# -- close ---------------------------------------------------------------------------------


def test_close_hands_the_robot_back_once(robot: StandinBaxter, cell: Cell) -> None:
    import rospy

    cell.run(100)
    q_at = robot.q.copy()
    n = len(robot.commands)
    cell.backend.close()
    cell.backend.close()
    after = robot.commands[n:]
    assert [(c[1], c[2]) for c in after] == [("left", POSITION_MODE), ("right", POSITION_MODE)]
    assert robot.timeout_s == {"left": 0.2, "right": 0.2}
    assert robot.joint_state_rates[-1][1] == 100
    assert [c for c in rospy.CALLS if c[0] == "signal_shutdown"] == [
        ("signal_shutdown", "handover arm backend closed")
    ]
    for _ in range(300):  # the robot holds, alone
        robot.step()
    assert np.abs(robot.q - q_at).max() < 1e-3
    assert robot.state.enabled  # left enabled: disabling would let the arms sag
    with pytest.raises(BackendFault, match="closed"):
        cell.backend.read()


def test_the_service_sends_estops_to_the_robot_and_closes_it_on_stop(
    robot: StandinBaxter, bus_factory: BusFactory
) -> None:
    import rospy

    svc = ArmCtrlService(
        ArmCtrlSettings(name="arm_baxter", backend="baxter"), bus_factory("arm_baxter")
    )
    estop = bus_factory("estop_sender").publisher(ARM_ESTOP, EStop, block=True)

    def step() -> None:
        robot.step()
        svc.step(robot.now_ns)

    for _ in range(50):
        step()
    assert robot.mode == {"left": "torque", "right": "torque"}
    estop.put(EStop(stamp_ns=time.time_ns(), engaged=True, reason="operator"))
    wait_until(
        lambda: (step(), robot.mode == {"left": "position", "right": "position"})[1], 10, "hold"
    )
    assert svc.loop.governor.status == "estop"
    # run_service closes the service on stop, which closes the backend
    stop = threading.Event()
    ticks = [0]

    def on_tick() -> None:
        robot.step()
        ticks[0] += 1
        if ticks[0] >= 20:
            stop.set()

    run_service(svc, svc.bus, stop, on_tick=on_tick)
    assert ("signal_shutdown", "handover arm backend closed") in rospy.CALLS


# -- imports -------------------------------------------------------------------------------


PY2_ROBOT_ENABLE = """\
import errno


def reset():
    try:
        pass
    except OSError, e:
        raise
"""


def test_rethinks_python2_sdk_gives_a_clear_error(
    standin: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """baxter_interface 1.2.0's robot_enable.py has Python-2 syntax (``except OSError, e:``):
    importing it raises SyntaxError, which is not an ImportError."""
    pkg = tmp_path / "baxter_interface"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from baxter_interface.robot_enable import reset\n")
    (pkg / "robot_enable.py").write_text(PY2_ROBOT_ENABLE)
    monkeypatch.syspath_prepend(str(tmp_path))  # in front of the stand-in's baxter_interface
    with pytest.raises(RuntimeError) as err:
        BaxterBackend()
    text = str(err.value)
    assert text.startswith(
        f"baxter_interface does not import on Python 3.{sys.version_info.minor}: "
        "multiple exception types must be parenthesized (robot_enable.py, line 7)"
    )
    assert "Python 2 only" in text


def test_without_ros_the_error_names_what_is_missing() -> None:
    with pytest.raises(RuntimeError, match=r"missing: \['rospy', .*'baxter_interface'\]"):
        BaxterBackend()


def test_preflight_passes_where_the_sdk_imports(standin: Path) -> None:
    from handover.adapters.arm import baxter

    baxter.preflight(baxter.Settings())  # the stand-in has every module the backend imports
