"""The real Baxter through ROS 1 and the Rethink SDK (``baxter_interface``), in torque mode.

Imports ROS only when instantiated, and fails with a clear :class:`RuntimeError` without it.
What it does with the SDK (``tests/adapters/arm/test_baxter.py`` holds it to this, against a
stand-in of exactly this API surface, driven at 1 kHz by the real control loop):

- **Start**: ``rospy.init_node(node_name, anonymous=True, disable_signals=True)`` (the service
  handles signals; :meth:`BaxterBackend.close` ends the node); ``RobotEnable(CHECK_VERSION)``
  then ``enable()``; ``Limb("left")`` / ``Limb("right")``; our own subscription to
  ``robot/joint_states``; both grippers ``Gripper(side, CHECK_VERSION)``, which must be Rethink
  electric grippers, calibrated only if ``calibrated()`` is False (``calibrate()`` clears a
  calibration and sweeps the fingers through their travel: it would drop a held box).
  SDK failures become one-line errors: a ``SyntaxError`` from importing Rethink's Python-2
  ``baxter_interface``, the version check's ``sys.exit(1)``, a pressed e-stop (``IOError``),
  topics that never answer (``OSError``).
- **Torques**: each :meth:`BaxterBackend.command_torque` publishes one
  ``baxter_core_msgs/JointCommand`` per arm through ``Limb.set_joint_torques`` (``TORQUE_MODE``,
  the arm's seven joints in :data:`~handover.robot.model.ARM_JOINT_NAMES` order, N·m). Our τ
  contains ``g(q)``, so Baxter's own gravity compensation is suppressed: ``std_msgs/Empty`` on
  ``/robot/limb/<side>/suppress_gravity_compensation`` (and ``suppress_cuff_interaction``, so a
  cuff squeeze does not switch to zero-g), which Rethink requires at > 5 Hz; sent at
  ``suppress_rate_hz`` (50 Hz), before the first torque and then throttled, not with every
  command (that was 4 kHz of messages at 1 kHz). Caveat: the built-in compensation also cancels
  the S1 assist springs (``gravity_model_effort`` / ``hysteresis_model_effort`` in
  ``/robot/limb/<side>/gravity_compensation_torques``); the URDF has no springs, so compare our
  ``g(q)`` with them before the first run.
- **Command timeout**: on entering torque mode ``Limb.set_command_timeout(command_timeout_s)``,
  so that if this loop stops, the robot drops to its own position hold after that long instead
  of Baxter's default 0.2 s with our last torque applied.
- **Joint states**: published by the robot at ``joint_state_rate_hz`` (800 Hz, set on
  ``/robot/joint_state_publish_rate``; 100 Hz again on close), read from
  ``robot/joint_states`` directly (by name; the message is in another
  order and has other joints), one message giving q and q̇ together, stamped with its header;
  ``Limb``'s dicts would mix messages and drop the stamp. The start waits for a complete one
  (``rospy.wait_for_message``); states older than ``joint_state_timeout_s`` are a fault.
- **Faults**: a robot that is disabled or stopped (e-stop button, software stop, fault, brain
  heartbeat) makes :meth:`read` raise :class:`~handover.robot.backend.BackendFault`, which the
  control loop turns into its e-stop; a gripper that refuses a command likewise.
- **E-stop** (the loop's): :meth:`hold_position` hands both arms to the robot's own position
  hold (``Limb.exit_control_mode()``: position mode at the current angles, timeout back to 0.2
  s) and stops the suppression, so Baxter's gravity compensation returns; the next torque
  command takes the arms back.
- **Close**: :meth:`close` does the same hand-over once, then ``rospy.signal_shutdown``. The
  robot stays enabled, holding its position (disabling it would let the arms sag with the box).

Payload: the SDK has no payload model; ``attach_payload`` only records it.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from pydantic import BaseModel, ConfigDict, Field

from handover.adapters.arm import OpenedBackend
from handover.robot.backend import ArmReading, BackendFault, torque_vector
from handover.robot.model import ARM_JOINT_NAMES, Payload, build_dual_arm_model
from handover.spatial import SIDES

__all__ = ["BaxterBackend", "Settings", "open_backend"]

_INDEX = {name: i for i, name in enumerate(ARM_JOINT_NAMES)}


class Settings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    #: ROS node name of the adapter (made unique with ``anonymous=True``).
    node_name: str = "handover_arm"
    #: The robot drops to its own position hold when no torque command arrived for this long
    #: (s; ``Limb.set_command_timeout``; Baxter's default and our upper bound: 0.2 s). Rethink's
    #: torque example uses 20 missed cycles at 1 kHz (0.02 s); 0.1 s is twice the longest gap
    #: between our loop's commands in a first measurement on a loaded 2-core machine (46 ms);
    #: check the robot PC with ``handover bench loop-gaps`` (docs/hardware.md).
    command_timeout_s: float = Field(default=0.1, gt=0.0, le=0.2)
    #: Rate of the suppress_gravity_compensation / suppress_cuff_interaction messages (Hz;
    #: Rethink: > 5 Hz).
    suppress_rate_hz: float = Field(default=50.0, gt=5.0, le=1000.0)
    #: Rate the robot publishes ``robot/joint_states`` at, set on
    #: ``/robot/joint_state_publish_rate`` (Hz). Baxter's default, 100 Hz, holds each state for
    #: 10 ms of the 1 kHz loop, and the controller's damping on the light wrist joints then
    #: oscillates (the contract test shows it); Rethink: "up to 800 Hz reliably".
    joint_state_rate_hz: int = Field(default=800, ge=100, le=1000)
    #: A joint state older than this is a fault (s).
    joint_state_timeout_s: float = Field(default=0.1, gt=0.0, le=1.0)


def _import_sdk(names: tuple[str, ...]) -> dict[str, Any]:
    """The ROS / Baxter SDK modules; RuntimeError saying what is missing or broken."""
    modules: dict[str, Any] = {}
    missing: list[str] = []
    for name in names:
        try:
            modules[name] = importlib.import_module(name)
        except ImportError:
            missing.append(name)
        except SyntaxError as exc:
            raise RuntimeError(
                f"{name} does not import on Python {sys.version_info.major}."
                f"{sys.version_info.minor}: {exc.msg} ({os.path.basename(exc.filename or '?')}, "
                f"line {exc.lineno}). Rethink's baxter_interface 1.2.0 is Python 2 only; put a "
                "Python 3 port of baxter_interface (ROS Noetic) on the path instead"
            ) from None
        except Exception as exc:  # noqa: BLE001 - any import-time failure: report it in one line
            raise RuntimeError(f"{name} failed to import: {type(exc).__name__}: {exc}") from None
    if missing:
        raise RuntimeError(
            "the baxter backend needs ROS 1 and the Rethink Baxter SDK, but these Python "
            f"modules are missing: {missing}. Source the ROS and baxter_ws setup.bash "
            "(rospy, std_msgs, sensor_msgs, baxter_core_msgs, baxter_interface) and set "
            "ROS_MASTER_URI to the robot; or use backend = 'sim'"
        )
    return modules


def preflight(settings: Settings) -> None:
    """ROS and the Baxter SDK import (no node is started): ``ValueError`` saying what is
    missing."""
    try:
        _import_sdk(BaxterBackend.REQUIRED_MODULES)
    except RuntimeError as exc:
        raise ValueError(str(exc)) from None


def _describe(state: Any, msg_cls: Any) -> str:
    """Why an ``AssemblyState`` does not allow motion, in words."""
    sources = {
        msg_cls.ESTOP_SOURCE_USER: "the e-stop button",
        msg_cls.ESTOP_SOURCE_FAULT: "a fault",
        msg_cls.ESTOP_SOURCE_BRAIN: "a lapse of the robot's brain heartbeat",
        msg_cls.ESTOP_SOURCE_UNKNOWN: "an unknown source",
    }
    if state.stopped:
        why = sources.get(state.estop_source, "a software stop")
        return f"robot stopped by {why}: release it and re-enable the robot"
    return "robot disabled: enable it (baxter_tools enable_robot.py -e)"


class BaxterBackend:
    """The real Baxter (see the module docstring). Satisfies
    :class:`~handover.robot.backend.ArmBackend` and
    :class:`~handover.robot.backend.PositionHold`."""

    #: Python modules the adapter needs; checked when instantiated.
    REQUIRED_MODULES: tuple[str, ...] = (
        "rospy",
        "std_msgs.msg",
        "sensor_msgs.msg",
        "baxter_core_msgs.msg",
        "baxter_interface",
    )

    def __init__(self, settings: Settings | None = None) -> None:
        self.settings = settings if settings is not None else Settings()
        mods = _import_sdk(self.REQUIRED_MODULES)
        self._rospy: Any = mods["rospy"]
        self._msgs: Any = mods["std_msgs.msg"]
        self._assembly: Any = mods["baxter_core_msgs.msg"].AssemblyState
        self.payload: Payload | None = None
        self._closed = False
        self._torque_mode = False
        self._last_suppress_ns: int | None = None
        self._suppress_period_ns = round(1e9 / self.settings.suppress_rate_hz)
        self._joint_timeout_ns = round(self.settings.joint_state_timeout_s * 1e9)
        # (q, dq, header stamp ns, arrival ns): replaced as a whole by the subscriber thread
        self._joints: tuple[Any, Any, int, int] | None = None
        self._connect(mods["baxter_interface"], mods["sensor_msgs.msg"])

    def _connect(self, bi: Any, sensor_msgs: Any) -> None:
        rospy = self._rospy
        rospy.init_node(self.settings.node_name, anonymous=True, disable_signals=True)
        try:
            self._enable = bi.RobotEnable(bi.CHECK_VERSION)
        except SystemExit:
            raise RuntimeError(
                "the robot's software version is not one baxter_interface "
                f"{getattr(bi, 'SDK_VERSION', '?')} supports (RobotEnable's version check)"
            ) from None
        except OSError as exc:
            raise RuntimeError(
                f"no robot state from the robot ({exc}): is ROS_MASTER_URI "
                f"({os.environ.get('ROS_MASTER_URI', 'unset')}) the robot, and ROS_IP or "
                "ROS_HOSTNAME set to an address the robot can reach?"
            ) from None
        try:
            self._enable.enable()
        except OSError as exc:
            raise RuntimeError(
                f"cannot enable the robot ({exc}): "
                f"{_describe(self._enable.state(), self._assembly)}"
            ) from None
        try:
            self._limbs = {side: bi.Limb(side) for side in SIDES}
        except OSError as exc:
            raise RuntimeError(f"the arms do not report their state: {exc}") from None
        # latched: reaches the robot whenever it connects (the SDK default is 100 Hz)
        self._rate_pub = rospy.Publisher(
            "/robot/joint_state_publish_rate", self._msgs.UInt16, latch=True, queue_size=1
        )
        self._rate_pub.publish(self._msgs.UInt16(self.settings.joint_state_rate_hz))
        self._subscriber = rospy.Subscriber(
            "robot/joint_states",
            sensor_msgs.JointState,
            self._on_joint_states,
            queue_size=1,
            tcp_nodelay=True,
        )
        # the first control tick must find a complete state (messages may hold some joints)
        for _ in range(10):
            if self._joints is not None and not np.isnan(self._joints[0]).any():
                break
            try:
                msg = rospy.wait_for_message("robot/joint_states", sensor_msgs.JointState, 1.0)
            except rospy.ROSException as exc:
                raise RuntimeError(f"no joint states on robot/joint_states: {exc}") from None
            self._on_joint_states(msg)
        else:
            raise RuntimeError("robot/joint_states never held all 14 arm joints")
        self._grippers = {side: self._gripper(bi, side) for side in SIDES}
        empty = self._msgs.Empty
        self._suppress = [
            rospy.Publisher(f"/robot/limb/{side}/{topic}", empty, queue_size=1)
            for side in SIDES
            for topic in ("suppress_gravity_compensation", "suppress_cuff_interaction")
        ]
        self._empty = empty()

    @staticmethod
    def _gripper(bi: Any, side: str) -> Any:
        try:
            gripper = bi.Gripper(side, bi.CHECK_VERSION)
        except SystemExit:
            raise RuntimeError(
                f"the {side} gripper's firmware is not one baxter_interface supports"
            ) from None
        except OSError as exc:
            raise RuntimeError(f"the {side} gripper does not answer ({exc})") from None
        kind = gripper.type()
        if kind != "electric":
            raise RuntimeError(
                f"the {side} gripper is {kind!r}: the handover needs Rethink electric grippers"
            )
        # calibrate() would clear a calibration and sweep the fingers: only when needed
        if not gripper.calibrated() and gripper.calibrate() is not True:
            raise RuntimeError(f"the {side} gripper did not calibrate")
        return gripper

    def _on_joint_states(self, msg: Any) -> None:
        """Subscriber thread: merge one ``sensor_msgs/JointState`` (any order, any subset)."""
        prev = self._joints
        q = np.array(prev[0]) if prev is not None else np.full(len(ARM_JOINT_NAMES), np.nan)
        dq = np.array(prev[1]) if prev is not None else np.full(len(ARM_JOINT_NAMES), np.nan)
        seen = False
        for i, name in enumerate(msg.name):
            k = _INDEX.get(name)
            if k is not None:
                q[k] = msg.position[i]
                dq[k] = msg.velocity[i]
                seen = True
        if seen:
            self._joints = (q, dq, int(msg.header.stamp.to_nsec()), self._now_ns())

    def _now_ns(self) -> int:
        return int(self._rospy.Time.now().to_nsec())

    def _check_running(self) -> None:
        if self._closed:
            raise BackendFault("the baxter backend is closed")
        if self._rospy.is_shutdown():
            raise BackendFault("the ROS node shut down")
        state = self._enable.state()
        if state.stopped or not state.enabled:
            raise BackendFault(_describe(state, self._assembly))

    def read(self) -> ArmReading:
        self._check_running()
        joints = self._joints
        if joints is None or np.isnan(joints[0]).any():
            raise BackendFault("no complete arm joint state on robot/joint_states yet")
        q, dq, stamp_ns, arrival_ns = joints
        age_ns = self._now_ns() - arrival_ns
        if age_ns > self._joint_timeout_ns:
            raise BackendFault(f"no joint state on robot/joint_states for {age_ns / 1e6:.0f} ms")
        return ArmReading(q, dq, max(stamp_ns, 0))

    def command_torque(self, tau_nm: ArrayLike) -> None:
        tau = torque_vector(tau_nm)
        if self._closed:
            raise BackendFault("the baxter backend is closed")
        now = self._now_ns()
        if not self._torque_mode:
            for limb in self._limbs.values():
                limb.set_command_timeout(self.settings.command_timeout_s)
            self._last_suppress_ns = None  # suppress before the first torque arrives
            self._torque_mode = True
        if self._last_suppress_ns is None or now - self._last_suppress_ns >= (
            self._suppress_period_ns
        ):
            for pub in self._suppress:
                pub.publish(self._empty)
            self._last_suppress_ns = now
        for side in SIDES:
            self._limbs[side].set_joint_torques(
                {
                    name: float(tau[i])
                    for i, name in enumerate(ARM_JOINT_NAMES)
                    if name.startswith(side)
                }
            )

    def hold_position(self) -> None:
        """Both arms to the robot's position hold at their current angles (see the module
        docstring); the suppression stops, the next :meth:`command_torque` takes them back."""
        for limb in self._limbs.values():
            limb.exit_control_mode()
        self._torque_mode = False

    def set_grippers(self, left_closed: bool, right_closed: bool) -> None:
        for side, closed in zip(SIDES, (left_closed, right_closed), strict=True):
            gripper = self._grippers[side]
            # non-blocking (the SDK's default): this runs inside the 1 kHz loop
            done = gripper.close() if closed else gripper.open()
            if done is False:
                raise BackendFault(
                    f"the {side} gripper refused to {'close' if closed else 'open'} "
                    f"(calibrated: {gripper.calibrated()}, error: {gripper.error()})"
                )

    def attach_payload(self, payload: Payload) -> None:
        self.payload = payload

    def detach_payload(self) -> None:
        self.payload = None

    def close(self) -> None:
        """Hand the arms to the robot's position hold, then end the ROS node (once)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._torque_mode:
                self.hold_position()
            self._rate_pub.publish(self._msgs.UInt16(100))  # the SDK's default again
        finally:
            self._rospy.signal_shutdown("handover arm backend closed")


def open_backend(settings: Settings, start_ns: int) -> OpenedBackend:
    backend = BaxterBackend(settings)
    return OpenedBackend(backend, build_dual_arm_model(), None, clock=None)
