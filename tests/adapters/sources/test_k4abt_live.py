"""The live ``k4abt`` source against the real ``pykinect_azure`` 0.0.4, without the native SDK.

Its ctypes types are the library's own; its native functions are the stand-in of
:mod:`tests.adapters.sources.k4a_native` (C signatures, marshalled by pykinect's wrappers).
"""

from __future__ import annotations

import ctypes
import time

import numpy as np
import pykinect_azure as pk
import pytest

from handover.adapters.sources import SourceContext, open_frame_source
from handover.adapters.sources.base import SourceFailed, SourceUnavailable
from handover.adapters.sources.k4abt_live import (
    DeviceClockMap,
    LiveFrames,
    Settings,
    _joint_dtype,
    skeleton_arrays,
)
from handover.k4abt import NUM_JOINTS, Confidence, Joint
from handover.perception.receiver import ReceiverParams
from handover.services.kinect import KinectService, KinectSettings
from handover.transport.runtime import ServiceStartError
from tests.adapters.sources.k4a_native import FakeBody, FakeCapture, NativeKinect, skeleton_of
from tests.helpers import BusFactory

CTX = SourceContext(sensor_id="top", receiver=ReceiverParams())
WAIT_FAILED_RESULT = 1  # k4a_wait_result_t K4A_WAIT_RESULT_FAILED
FRAME_US = 33_333  # 30 fps


def make_body(body_id: int, chest_mm: tuple[float, float, float], seed: int = 0) -> FakeBody:
    """A body whose joints scatter 0.3 m around ``chest_mm``, random unit quaternions, every
    confidence level."""
    rng = np.random.default_rng(seed)
    pos = np.asarray(chest_mm) + rng.uniform(-300, 300, (NUM_JOINTS, 3))
    pos[Joint.SPINE_CHEST] = chest_mm
    q = rng.normal(size=(NUM_JOINTS, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    conf = (np.arange(NUM_JOINTS) % 4).astype(np.int32)
    return FakeBody(body_id, pos.astype(np.float32), q.astype(np.float32), conf)


@pytest.fixture
def native(monkeypatch: pytest.MonkeyPatch) -> NativeKinect:
    n = NativeKinect()
    n.install(monkeypatch)
    return n


@pytest.fixture
def source(native: NativeKinect) -> LiveFrames:
    src = LiveFrames(Settings(), CTX)
    yield src
    src.close()


# -- the ctypes types ---------------------------------------------------------------------


def test_the_sdk_types_have_the_c_layout_and_a_union_position() -> None:
    assert ctypes.sizeof(pk.k4abt_joint_t) == 32
    assert ctypes.sizeof(pk.k4abt_skeleton_t) == 1024
    assert ctypes.sizeof(pk.k4abt_body_t) == 1028
    body = make_body(7, (100.0, -200.0, 1500.0))
    joint = skeleton_of(body).joints[Joint.HAND_LEFT]
    # What the old source read: the position is a union (xyz / v), the quaternion too (wxyz / v).
    with pytest.raises(AttributeError):
        _ = joint.position.x
    with pytest.raises(AttributeError):
        _ = joint.orientation.w
    assert joint.position.xyz.x == body.positions_mm[Joint.HAND_LEFT, 0]
    assert list(joint.orientation.v) == list(body.orientations_wxyz[Joint.HAND_LEFT])
    assert joint.orientation.wxyz.w == body.orientations_wxyz[Joint.HAND_LEFT, 0]


def test_the_numpy_view_reads_what_the_attribute_paths_and_pykinects_body_read() -> None:
    body = make_body(7, (100.0, -200.0, 1500.0), seed=3)
    sk = skeleton_of(body)
    pos, quat, conf = skeleton_arrays(sk, _joint_dtype(pk))
    by_path = np.array([[j.position.xyz.x, j.position.xyz.y, j.position.xyz.z] for j in sk.joints])
    np.testing.assert_array_equal(pos, by_path / 1000.0)
    by_v = [list(j.orientation.v) for j in sk.joints]
    raw = np.frombuffer(bytes(sk), dtype=_joint_dtype(pk), count=NUM_JOINTS)
    np.testing.assert_array_equal(raw["orientation"], by_v)  # the layout, bit for bit
    np.testing.assert_allclose(quat, by_v, atol=1e-7)  # renormalised in float64
    assert conf.tolist() == [j.confidence_level for j in sk.joints]
    # pykinect's own Body wrapper (the only place where .position.x works) agrees
    wrapped = pk.Body(pk.k4abt_body_t(7, sk))
    assert wrapped.joints[Joint.HAND_RIGHT].position.x / 1000.0 == pos[Joint.HAND_RIGHT, 0]
    np.testing.assert_allclose(wrapped.numpy()[:, 3:7], quat, atol=1e-7)


def test_a_joint_without_an_orientation_gets_the_identity_and_no_confidence() -> None:
    body = make_body(1, (0.0, 0.0, 1500.0))
    body.orientations_wxyz[Joint.FOOT_LEFT] = 0.0
    body.confidence[Joint.FOOT_LEFT] = int(Confidence.MEDIUM)
    _, quat, conf = skeleton_arrays(skeleton_of(body), _joint_dtype(pk))
    assert quat[Joint.FOOT_LEFT].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert conf[Joint.FOOT_LEFT] == Confidence.NONE
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-6)


# -- frames -------------------------------------------------------------------------------


def test_one_body_positions_orientations_confidences_and_id(
    native: NativeKinect, source: LiveFrames
) -> None:
    body = make_body(42, (150.0, -100.0, 1800.0))
    native.arrive(FakeCapture(1_000_000, 5_000_000_000, [body]))
    (frame,) = source.poll(time.time_ns())
    assert frame.sensor_id == "top" and frame.seq == 1 and frame.bodies_in_view == 1
    assert frame.body is not None and frame.body.body_id == 42
    # float32 in the SDK, float32 in the message: exact after the mm → m division
    np.testing.assert_array_equal(
        frame.body.position_in_camera_m,
        (body.positions_mm.astype(np.float64) / 1000.0).astype(np.float32),
    )
    np.testing.assert_allclose(
        frame.body.orientation_in_camera_wxyz, body.orientations_wxyz, atol=1e-6
    )
    assert frame.body.confidence.tolist() == body.confidence.tolist()
    assert set(frame.body.confidence.tolist()) == {0, 1, 2, 3}
    assert native.leaks() == {}


def test_several_bodies_the_receiver_is_the_nearest_in_the_corridor(
    native: NativeKinect, source: LiveFrames
) -> None:
    aside = make_body(1, (2500.0, 0.0, 1500.0), seed=1)  # 2.5 m off the optical axis
    far = make_body(2, (200.0, 0.0, 3000.0), seed=2)
    near = make_body(3, (-100.0, 0.0, 1400.0), seed=3)
    native.arrive(FakeCapture(1_000_000, 5_000_000_000, [aside, far, near]))
    (frame,) = source.poll(time.time_ns())
    assert frame.bodies_in_view == 3
    assert frame.body is not None and frame.body.body_id == 3
    np.testing.assert_allclose(
        frame.body.position_in_camera_m[Joint.SPINE_CHEST], [-0.1, 0.0, 1.4], atol=1e-6
    )


def test_no_body_gives_a_frame_without_a_body(native: NativeKinect, source: LiveFrames) -> None:
    native.arrive(FakeCapture(1_000_000, 5_000_000_000, []))
    (frame,) = source.poll(time.time_ns())
    assert frame.bodies_in_view == 0 and frame.body is None
    assert "k4abt_frame_get_body_skeleton" not in native.names()


def test_a_body_beyond_the_message_bounds_is_counted_not_fatal(
    native: NativeKinect, source: LiveFrames
) -> None:
    body = make_body(5, (0.0, 0.0, 1500.0))
    body.positions_mm[Joint.HAND_LEFT] = (0.0, 0.0, 12_000.0)  # 12 m: out of the Body bounds
    native.arrive(FakeCapture(1_000_000, 5_000_000_000, [body]))
    (frame,) = source.poll(time.time_ns())
    assert frame.bodies_in_view == 1 and frame.body is None
    assert source.counters["bodies_rejected"] == 1


# -- time ---------------------------------------------------------------------------------


def test_device_timestamps_map_onto_host_time_through_one_offset_per_sensor(
    native: NativeKinect, source: LiveFrames
) -> None:
    """sensor_time_ns is the device clock; host_time_ns = device + the smallest
    (SDK host stamp − device) seen, on the wall clock; USB jitter does not enter."""
    rng = np.random.default_rng(0)
    base_us, offset_ns = 7_000_000, 123_456_789_000
    jitter = rng.uniform(0, 4e6, 60).astype(np.int64)  # up to 4 ms late over USB
    jitter[10] = 0  # the one transfer with no extra delay
    caps = [
        FakeCapture(base_us + k * FRAME_US, (base_us + k * FRAME_US) * 1000 + offset_ns + int(j))
        for k, j in enumerate(jitter)
    ]
    frames = []
    for cap in caps:
        native.arrive(cap)
        frames.extend(source.poll(time.time_ns()))
    wall_minus_mono = time.time_ns() - time.monotonic_ns()
    assert [f.sensor_time_ns for f in frames] == [c.device_us * 1000 for c in caps]
    settled = frames[10:]  # from the jitter-free capture on, the offset is the true one
    host_minus_device = np.array([f.host_time_ns - f.sensor_time_ns for f in settled])
    # one offset: equal up to the µs-level re-reading of wall − monotonic at each poll
    assert np.ptp(host_minus_device) < 50_000
    assert abs(host_minus_device.mean() - (offset_ns + wall_minus_mono)) < 5_000_000
    assert np.diff([f.host_time_ns for f in settled]).min() > 0
    assert source.clock.offset_ns == offset_ns


def test_the_stamp_is_the_captures_not_the_end_of_inference(
    native: NativeKinect, source: LiveFrames
) -> None:
    native.auto_infer = False
    native.arrive(FakeCapture(2_000_000, 2_000_000_000 + 10_000_000))
    assert source.poll(time.time_ns()) == []  # enqueued, still inferring
    native.infer()
    (frame,) = source.poll(time.time_ns())
    expected = 2_000_000_000 + 10_000_000 + time.time_ns() - time.monotonic_ns()
    assert abs(frame.host_time_ns - expected) < 5_000_000


def test_the_clock_map_keeps_the_minimum_over_its_window_and_restarts_with_the_device() -> None:
    m = DeviceClockMap(window_ns=1_000_000_000)
    assert m.to_host_ns(5) is None
    m.observe(0, 100)  # offset 100
    m.observe(500_000_000, 500_000_000 + 300)
    assert m.offset_ns == 100
    m.observe(1_200_000_000, 1_200_000_000 + 250)  # the first sample left the window
    assert m.offset_ns == 250
    assert m.to_host_ns(2_000_000_000) == 2_000_000_250
    m.observe(1_000, 1_000 + 7)  # device clock went back: reopened
    assert m.offset_ns == 7 and m.restarts == 1
    with pytest.raises(ValueError, match="window_ns"):
        DeviceClockMap(0)


# -- never blocking, never exiting --------------------------------------------------------


def test_poll_never_waits_and_takes_everything_that_is_ready(
    native: NativeKinect, source: LiveFrames
) -> None:
    assert source.poll(time.time_ns()) == []  # nothing captured yet: returns at once
    native.arrive(
        *(FakeCapture(1_000_000 + k * FRAME_US, 10**9 + k * FRAME_US * 1000) for k in range(3))
    )
    frames = source.poll(time.time_ns())
    assert [f.seq for f in frames] == [1, 2, 3]
    waits = [t for ts in native.timeouts.values() for t in ts]
    assert waits and set(waits) == {0}  # never K4A_WAIT_INFINITE (-1), never a finite wait
    assert set(native.timeouts) == {
        "k4a_device_get_capture",
        "k4a_device_get_imu_sample",
        "k4abt_tracker_enqueue_capture",
        "k4abt_tracker_pop_result",
    }
    assert native.leaks() == {}


def test_a_full_tracker_queue_drops_captures_and_counts_them(
    native: NativeKinect, source: LiveFrames
) -> None:
    native.auto_infer = False
    native.queue_capacity = 2
    native.arrive(
        *(FakeCapture(1_000_000 + k * FRAME_US, 10**9 + k * FRAME_US * 1000) for k in range(5))
    )
    assert source.poll(time.time_ns()) == []
    assert source.counters["captures"] == 5 and source.counters["captures_dropped"] == 3
    native.infer()
    assert len(source.poll(time.time_ns())) == 2
    assert native.leaks() == {}


def test_a_capture_without_depth_is_skipped(native: NativeKinect, source: LiveFrames) -> None:
    native.arrive(FakeCapture(1_000_000, 10**9, has_depth=False))
    assert source.poll(time.time_ns()) == []
    assert source.counters["captures_without_depth"] == 1
    assert "k4abt_tracker_enqueue_capture" not in native.names()
    assert native.leaks() == {}


@pytest.mark.parametrize(
    ("function", "result", "message"),
    [
        ("k4a_device_get_capture", 1, r"device 0 stopped delivering captures"),
        ("k4abt_tracker_enqueue_capture", 1, r"refused a capture"),
        ("k4abt_tracker_pop_result", 1, r"body tracker failed"),
    ],
)
def test_an_sdk_failure_while_running_raises_source_failed(
    native: NativeKinect, source: LiveFrames, function: str, result: int, message: str
) -> None:
    native.arrive(FakeCapture(1_000_000, 10**9))
    native.fail[function] = result
    with pytest.raises(SourceFailed, match=message):
        source.poll(time.time_ns())
    assert native.leaks() == {}


@pytest.mark.parametrize(
    ("break_it", "message", "device_was_open"),
    [
        (
            lambda n: n.missing.add("libk4a.so"),
            r"loading the Azure Kinect libraries failed \(Failed to load library .*libk4a\.so",
            False,
        ),
        (
            lambda n: n.missing.add("libk4abt.so"),
            r"loading the Azure Kinect libraries failed \(Failed to load body tracker library",
            False,
        ),
        (
            lambda n: n.missing.update(
                {"libonnxruntime_providers_cuda.so", "libonnxruntime.so.1.10.0"}
            ),
            r"loading the Azure Kinect libraries failed \(.*libonnxruntime\.so\.1\.10\.0",
            False,
        ),
        (
            lambda n: n.fail.update(k4a_device_open=1),
            r"opening Azure Kinect device 0 failed \(Open K4A Device failed!\)",
            False,
        ),
        (
            lambda n: n.fail.update(k4a_device_start_cameras=1),
            r"starting the cameras of device 0 failed \(Start K4A cameras failed!\)",
            True,
        ),
        (
            lambda n: n.fail.update(k4abt_tracker_create=1),
            r"starting the body tracker failed \(Body tracker initialization failed!\)",
            True,
        ),
    ],
)
def test_an_sdk_failure_at_start_is_a_clear_error_not_an_exit(
    native: NativeKinect, break_it: object, message: str, device_was_open: bool
) -> None:
    """pykinect prints a line and calls sys.exit(1); the source raises SourceUnavailable
    (which the service turns into one line and exit status 2) and closes what it opened."""
    break_it(native)  # type: ignore[operator]
    with pytest.raises(SourceUnavailable, match=message):
        LiveFrames(Settings(), CTX)
    assert ("k4a_device_close" in native.names()) == device_was_open
    if device_was_open:
        assert native.names()[-1] == "k4a_device_close"


# -- configuration ------------------------------------------------------------------------


def test_a_silent_cpu_fallback_is_refused_and_the_cpu_only_when_chosen(
    native: NativeKinect,
) -> None:
    native.missing.add("libonnxruntime_providers_cuda.so")
    with pytest.raises(SourceUnavailable, match=r"would run on the CPU.*LD_LIBRARY_PATH"):
        LiveFrames(Settings(), CTX)
    assert native.tracker_config is None
    src = LiveFrames(Settings(processing="cpu"), CTX)
    src.close()
    assert native.tracker_config is not None
    assert native.tracker_config["processing_mode"] == pk.K4ABT_TRACKER_PROCESSING_MODE_CPU


def test_with_cuda_the_tracker_runs_on_the_gpu(native: NativeKinect, source: LiveFrames) -> None:
    assert native.tracker_config is not None
    assert native.tracker_config["processing_mode"] == pk.K4ABT_TRACKER_PROCESSING_MODE_GPU_CUDA


def test_only_the_depth_camera_runs_standalone(native: NativeKinect, source: LiveFrames) -> None:
    cfg = native.started_config
    assert cfg is not None
    assert cfg["color_resolution"] == pk.K4A_COLOR_RESOLUTION_OFF
    assert cfg["depth_mode"] == pk.K4A_DEPTH_MODE_NFOV_UNBINNED
    assert cfg["camera_fps"] == pk.K4A_FRAMES_PER_SECOND_30
    assert cfg["synchronized_images_only"] == 0
    assert cfg["wired_sync_mode"] == pk.K4A_WIRED_SYNC_MODE_STANDALONE
    # the IMU (for the tilt check) after the cameras, as the SDK requires
    names = native.names()
    assert names.index("k4a_device_start_imu") > names.index("k4a_device_start_cameras")


def test_frames_carry_the_accelerometer_mean_since_the_previous_frame_in_the_depth_frame(
    native: NativeKinect, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the accelerometer's axes against the depth camera's: a quarter turn about z
    native.accel_to_depth = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    src = LiveFrames(Settings(), CTX)
    try:
        # 1.6 kHz samples reading 1 g along the accelerometer's +x, with a ±0.01 alternation
        for k in range(120):
            native.imu.append((1_000_000 + k * 625, (9.81 + (0.01 if k % 2 else -0.01), 0.0, 0.0)))
        native.arrive(
            FakeCapture(1_000_000 + 50 * 625, 10**9, [make_body(1, (0.0, 0.0, 1500.0))]),
            FakeCapture(1_000_000 + 100 * 625, 10**9 + 10**8),
        )
        first, second = src.poll(time.time_ns())
        # the first frame: samples 0-50 (51, mean 9.81 - 0.01/51); the second: 51-100
        assert first.accel_in_camera_mps2 is not None and second.accel_in_camera_mps2 is not None
        np.testing.assert_allclose(
            first.accel_in_camera_mps2, [0.0, 9.81 - 0.01 / 51, 0.0], atol=1e-5
        )
        np.testing.assert_allclose(second.accel_in_camera_mps2, [0.0, 9.81, 0.0], atol=1e-5)
        assert src.counters["imu_samples"] == 120
        native.arrive(FakeCapture(1_000_000 + 200 * 625, 10**9 + 2 * 10**8))
        (third,) = src.poll(time.time_ns())  # the rest: samples 101-119 (10 odd, 9 even)
        assert third.accel_in_camera_mps2 is not None
        np.testing.assert_allclose(
            third.accel_in_camera_mps2, [0.0, 9.81 + 0.01 / 19, 0.0], atol=1e-5
        )
        native.arrive(FakeCapture(1_000_000 + 300 * 625, 10**9 + 3 * 10**8))
        (fourth,) = src.poll(time.time_ns())
        assert fourth.accel_in_camera_mps2 is None  # no sample since the previous frame
    finally:
        src.close()


def test_an_imu_that_fails_is_counted_and_left_off_while_tracking_goes_on(
    native: NativeKinect, source: LiveFrames
) -> None:
    native.imu.append((1_000_000, (9.81, 0.0, 0.0)))
    native.fail["k4a_device_get_imu_sample"] = WAIT_FAILED_RESULT
    native.arrive(FakeCapture(1_000_000, 10**9, [make_body(1, (0.0, 0.0, 1500.0))]))
    (frame,) = source.poll(time.time_ns())
    assert frame.body is not None and frame.accel_in_camera_mps2 is None
    assert source.counters["imu_errors"] == 1
    del native.fail["k4a_device_get_imu_sample"]
    native.arrive(FakeCapture(1_000_000 + FRAME_US, 10**9 + FRAME_US * 1000))
    source.poll(time.time_ns())
    assert source.counters["imu_errors"] == 1  # not asked again


def test_without_the_imu_it_is_not_started_and_frames_carry_no_reading(
    native: NativeKinect,
) -> None:
    src = LiveFrames(Settings(imu=False), CTX)
    try:
        native.imu.append((1_000_000, (9.81, 0.0, 0.0)))
        native.arrive(FakeCapture(1_000_000, 10**9))
        (frame,) = src.poll(time.time_ns())
        assert frame.accel_in_camera_mps2 is None
        assert "k4a_device_start_imu" not in native.names()
    finally:
        src.close()


@pytest.mark.parametrize(
    ("settings", "colour", "mode", "delay"),
    [
        (
            Settings(wired_sync="master"),
            pk.K4A_COLOR_RESOLUTION_720P,
            pk.K4A_WIRED_SYNC_MODE_MASTER,
            0,
        ),
        (
            Settings(wired_sync="subordinate", subordinate_delay_off_master_usec=160),
            pk.K4A_COLOR_RESOLUTION_OFF,
            pk.K4A_WIRED_SYNC_MODE_SUBORDINATE,
            160,
        ),
    ],
)
def test_wired_sync_roles(
    native: NativeKinect, settings: Settings, colour: int, mode: int, delay: int
) -> None:
    LiveFrames(settings, CTX).close()
    cfg = native.started_config
    assert cfg is not None
    assert (cfg["color_resolution"], cfg["wired_sync_mode"]) == (colour, mode)
    assert cfg["subordinate_delay_off_master_usec"] == delay


def test_settings_refuse_what_the_sdk_or_pykinect_cannot_do() -> None:
    with pytest.raises(ValueError, match="wired_sync = 'subordinate' only"):
        Settings(subordinate_delay_off_master_usec=160)
    with pytest.raises(ValueError, match="replacing 'k4a'"):
        Settings(k4a_library="/opt/k4a/lib/libk4a.so")
    with pytest.raises(ValueError, match="depth_mode"):
        Settings(depth_mode="WFOV_UNBINNED")  # type: ignore[arg-type]
    Settings(k4a_library="/opt/azure/lib/libk4a.so.1.4")


def test_custom_library_paths_reach_the_loader(native: NativeKinect) -> None:
    native.missing.add("/usr/lib/x86_64-linux-gnu/libk4a.so")  # pykinect's default is absent
    LiveFrames(
        Settings(k4a_library="/opt/sdk/libk4a.so", k4abt_library="/opt/sdk/libk4abt.so"), CTX
    ).close()
    assert native.loaded[:3] == [
        "/opt/sdk/libk4a.so",
        "/opt/sdk/libk4arecord.so",
        "/opt/sdk/libk4abt.so",
    ]


def test_close_shuts_the_tracker_down_before_the_device_once(
    native: NativeKinect, source: LiveFrames
) -> None:
    native.arrive(FakeCapture(1_000_000, 10**9, [make_body(1, (0.0, 0.0, 1500.0))]))
    source.poll(time.time_ns())
    n = len(native.calls)
    source.close()
    assert native.names()[n:] == [
        "k4abt_tracker_shutdown",
        "k4abt_tracker_destroy",
        "k4a_device_stop_imu",
        "k4a_device_stop_cameras",
        "k4a_device_close",
    ]
    source.close()
    assert len(native.calls) == n + 5
    assert native.leaks() == {}


def test_the_source_table_opens_it(native: NativeKinect) -> None:
    src = open_frame_source("k4abt", Settings(), CTX)
    assert isinstance(src, LiveFrames)
    src.close()


def test_the_sensor_service_runs_the_live_source_and_says_in_one_line_when_it_fails(
    native: NativeKinect, bus_factory: BusFactory
) -> None:
    settings = KinectSettings(name="kinect_live", source="k4abt")
    svc = KinectService(settings, bus_factory("kinect_live"))
    native.arrive(FakeCapture(1_000_000, 10**9, [make_body(9, (0.0, 0.0, 1500.0))]))
    svc.step(time.time_ns())
    assert (svc.published, svc.with_body) == (1, 1)
    _, _, gauges = svc.health()
    assert gauges["source_captures"] == 1.0 and gauges["source_captures_dropped"] == 0.0
    native.fail["k4a_device_get_capture"] = 1
    native.arrive(FakeCapture(1_000_000 + FRAME_US, 10**9 + FRAME_US * 1000))
    with pytest.raises(SystemExit, match=r"^handover run: kinect_live: source 'k4abt': device 0"):
        svc.step(time.time_ns())
    svc.close()
    native.fail["k4a_device_open"] = 1
    with pytest.raises(ServiceStartError, match=r"^kinect_live: source 'k4abt': opening"):
        KinectService(settings, bus_factory("kinect_live2"))
