"""The tilt check: a sensor's accelerometer against the up its calibration recorded."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handover.perception.tilt import TiltMonitor, TiltParams, build_up_in_camera, tilt_gauges
from handover.spatial import STANDARD_GRAVITY_MPS2

#: A camera pitched 15° down: its up, camera frame (+y down, +z forward).
UP = np.array([0.0, -math.cos(math.radians(15.0)), -math.sin(math.radians(15.0))])
#: The accelerometer's noise on one 30 Hz frame (90 µg/√Hz at 1.6 kHz, averaged).
NOISE_MPS2 = 0.0034


def _feed(
    mon: TiltMonitor,
    sensor: str,
    t0_s: float,
    seconds: float,
    force_in_camera: np.ndarray | None = None,
    extra_world: np.ndarray | None = None,
    seed: int = 0,
) -> float:
    """Readings at 30 Hz: ``force_in_camera`` (default: 1 g along UP) plus, per frame, a
    ``extra_world[k]`` acceleration expressed in the camera frame; returns the end time."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 30)
    for k in range(n):
        f = STANDARD_GRAVITY_MPS2 * UP if force_in_camera is None else force_in_camera
        if extra_world is not None:
            f = f + extra_world[k]
        t = t0_s + k / 30.0
        mon.add(sensor, round(t * 1e9), f + rng.normal(0.0, NOISE_MPS2, 3))
    return t0_s + n / 30.0


def _monitor() -> TiltMonitor:
    mon = TiltMonitor(("top", "bottom"), TiltParams())
    mon.set_reference("top", UP)
    return mon


def test_a_sensor_at_rest_where_it_was_calibrated_is_decided_and_not_tilted() -> None:
    mon = _monitor()
    _feed(mon, "top", 0.0, 3.0)
    st = mon.state("top")
    assert st.decided and not st.tilted
    assert st.angle_deg < 0.02  # the noise averages to thousandths of a degree
    assert st.up_in_camera is not None and float(st.up_in_camera @ UP) > 0.99999


@pytest.mark.parametrize(("deg", "tilted"), [(0.15, False), (0.5, True), (3.0, True)])
def test_a_turn_about_a_horizontal_axis_is_a_tilt_beyond_the_allowance(
    deg: float, tilted: bool
) -> None:
    mon = _monitor()
    turned = Rotation.from_rotvec([math.radians(deg), 0.0, 0.0]).apply(UP)
    _feed(mon, "top", 0.0, 3.0, STANDARD_GRAVITY_MPS2 * turned)
    st = mon.state("top")
    assert st.decided and st.tilted is tilted
    assert st.angle_deg == pytest.approx(deg, abs=0.01)


def test_a_turn_about_the_vertical_is_not_a_tilt() -> None:
    """A pure yaw leaves gravity where it was: the check cannot see it (the drift test can)."""
    mon = _monitor()
    yawed = Rotation.from_rotvec(math.radians(3.0) * UP).apply(UP)
    _feed(mon, "top", 0.0, 3.0, STANDARD_GRAVITY_MPS2 * yawed)
    assert mon.state("top").decided and not mon.state("top").tilted


def test_an_accelerating_base_is_not_taken_for_a_tilt() -> None:
    """0.5 m/s² forward for a second (a 3° lean of the reading), then cruising: windows with
    the acceleration in them are unsteady, so the verdict is held, never flipped."""
    mon = _monitor()
    t = _feed(mon, "top", 0.0, 2.5)
    assert mon.state("top").decided and not mon.state("top").tilted
    forward_in_camera = np.array([0.0, 0.0, 1.0])  # roughly: the camera looks forward
    accel = np.zeros((90, 3))
    accel[15:45] = 0.5 * forward_in_camera  # a 1 s push within 3 s
    for _ in range(3):
        t = _feed(mon, "top", t, 3.0, extra_world=accel)
        assert not mon.state("top").tilted


def test_after_a_knock_the_tilt_shows_once_the_jolt_has_left_the_window() -> None:
    mon = _monitor()
    t = _feed(mon, "top", 0.0, 2.5)
    jolt = np.zeros((1, 3)) + np.array([4.0, 0.0, 0.0])  # one frame far from 1 g
    t = _feed(mon, "top", t, 1 / 30, extra_world=jolt)
    turned = Rotation.from_rotvec([0.0, 0.0, math.radians(2.0)]).apply(UP)
    t = _feed(mon, "top", t, 1.0, STANDARD_GRAVITY_MPS2 * turned)
    assert not mon.state("top").tilted  # the jolt is still in the 2 s window
    _feed(mon, "top", t, 1.5, STANDARD_GRAVITY_MPS2 * turned)
    st = mon.state("top")
    expected = math.degrees(math.acos(float(turned @ UP)))  # 2° about the optical axis: 1.93°
    assert st.tilted and st.angle_deg == pytest.approx(expected, abs=0.02)


def test_without_a_recorded_up_or_readings_nothing_is_decided() -> None:
    mon = _monitor()
    _feed(mon, "bottom", 0.0, 3.0)  # bottom has no recorded up
    assert not mon.state("bottom").decided and mon.state("bottom").up_in_camera is not None
    mon.add("top", 0, None)  # a frame without an IMU reading
    assert not mon.state("top").decided
    # a new reference drops the verdict and decides again on the readings it has
    mon.set_reference("bottom", UP)
    assert mon.state("bottom").decided and not mon.state("bottom").tilted


def test_a_new_reference_accepts_the_new_mount() -> None:
    mon = _monitor()
    turned = Rotation.from_rotvec([math.radians(2.0), 0.0, 0.0]).apply(UP)
    _feed(mon, "top", 0.0, 3.0, STANDARD_GRAVITY_MPS2 * turned)
    assert mon.state("top").tilted
    up = mon.state("top").up_in_camera
    mon.set_reference("top", up)
    st = mon.state("top")
    assert st.decided and not st.tilted and st.angle_deg < 0.01


def test_gauges_and_disabled() -> None:
    mon = _monitor()
    _feed(mon, "top", 0.0, 3.0)
    g = tilt_gauges(mon.states())
    assert g["tilt_top_flag"] == 0.0 and g["tilt_top_decided"] == 1.0
    assert g["tilt_bottom_decided"] == 0.0
    off = TiltMonitor(("top",), TiltParams(enabled=False))
    off.set_reference("top", UP)
    _feed(off, "top", 0.0, 3.0)
    assert not off.state("top").decided


def test_what_a_calibration_records_is_the_mean_up_at_rest() -> None:
    rng = np.random.default_rng(3)
    at_rest = [STANDARD_GRAVITY_MPS2 * UP + rng.normal(0.0, NOISE_MPS2, 3) for _ in range(60)]
    pushed = [STANDARD_GRAVITY_MPS2 * UP + np.array([0.0, 0.0, 2.0]) for _ in range(20)]
    up, n, spread = build_up_in_camera([*at_rest, *pushed, None])
    assert up is not None and n == 60 and spread < 0.05  # the pushed readings are left out
    assert math.degrees(math.acos(min(float(up @ UP), 1.0))) < 0.01
    assert build_up_in_camera([None, None]) == (None, 0, 0.0)  # no IMU
    assert build_up_in_camera(at_rest[:10])[0] is None  # too few to record
